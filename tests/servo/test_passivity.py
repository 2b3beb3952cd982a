"""Time-domain passivity in the compiled servo step, against its definition recomputed from the samples.

Observer (per axis i, e = p - q, docs/controller.md section 10)::

    E_k = E_{k-1} - F_{k-1,i} (e_{k,i} - e_{k-1,i})        flag 64 where some E_k,i < 0

Controller: where ``E_k,i < 0`` it adds ``-s min(-E_k,i / (T v_i^2), alpha_max) v_i``, ``v = p' - q'`` as
measured, with the largest ``s <= 1`` keeping ``||F|| <= F_max`` (flag 128).  The motion here is scripted (no plant), so the controller's
output is the same in every run and the added force is ``F(control) - F(observe)``.
"""

from __future__ import annotations

import numpy as np
import pytest

from softnash_study.config.protocol import load_protocol
from softnash_study.control import compute_gains
from softnash_study.records import FLAG_PASSIVITY_ACTIVE, FLAG_PASSIVITY_NEGATIVE
from softnash_study.servo.step import ServoStep
from softnash_study.simulator.batch import TrialSpec, simulate_batch

N, DT, F_MAX, ALPHA_MAX = 3000, 1e-3, 4.0, 10.0


@pytest.fixture(scope="module")
def gains(omega6_yaml):
    return compute_gains(load_protocol(omega6_yaml).protocol)


def scripted(n=N):
    """A growing oscillation about a target that drifts slowly (positions and a windowed velocity)."""
    t = np.arange(n) * DT
    q = np.stack([0.002 * np.sin(0.5 * t), 0.001 * t, np.zeros(n)], axis=1)
    amp = 0.005 * np.exp(0.8 * t)
    p = q + np.stack([amp * np.sin(9 * t), amp * np.cos(7 * t), 0.5 * amp * np.sin(5 * t + 1)], axis=1)
    W = 20
    past = np.concatenate([np.repeat(p[:1], W, axis=0), p[:-W]])
    v = (p - past) / (W * DT)
    qd = np.gradient(q, DT, axis=0)
    return p, v, q, qd


def drive(mode, passivity, late_at=()):
    p, v, q, qd = scripted()
    servo = ServoStep(G=mode.G[None], k_uh=mode.k_uh, target=q, target_velocity=qd, max_force_N=F_MAX,
                      max_velocity_m_s=10.0, fade=np.ones(N), fade_in_samples=0, fade_out_samples=0,
                      passivity=passivity, dt=DT, passivity_max_damping=ALPHA_MAX)
    F = np.zeros((N, 3))
    flags = np.zeros(N, dtype=np.uint8)
    s = np.zeros((1, 6))
    for k in range(N):
        s[0, :3], s[0, 3:] = p[k], v[k]
        F[k] = servo.step(k, s, k in late_at)[0]
        flags[k] = servo.flags[0]
    return F, flags, servo, (p, q, v - qd)


def observer(F, p, q):
    """E before the controller acts at each step, from the forces actually sent."""
    e = p - q
    dE = np.zeros_like(e)
    dE[1:] = -F[:-1] * np.diff(e, axis=0)
    return np.cumsum(dE, axis=0)


@pytest.mark.parametrize("name", ["NASH_8", "CLASSIC"])
def test_observe_leaves_the_forces_alone_and_flags_exactly_where_the_observer_is_negative(gains, name):
    F_off, fl_off, _, _ = drive(gains.mode(name), "off")
    F_obs, fl_obs, servo, (p, q, _) = drive(gains.mode(name), "observe")
    np.testing.assert_array_equal(F_obs, F_off)  # bit for bit
    np.testing.assert_array_equal(fl_obs & ~np.uint8(FLAG_PASSIVITY_NEGATIVE), fl_off)
    assert not np.any(fl_off & (FLAG_PASSIVITY_NEGATIVE | FLAG_PASSIVITY_ACTIVE))
    E = observer(F_obs, p, q)
    neg = (E < 0).any(axis=1)
    assert neg.any() and not neg.all()  # the scripted motion makes both happen
    np.testing.assert_array_equal((fl_obs & FLAG_PASSIVITY_NEGATIVE) != 0, neg)
    attrs = servo.passivity_attrs(0, fl_obs)
    np.testing.assert_allclose(attrs["passivity_observer_J"], E[-1], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(attrs["passivity_observer_min_J"], np.minimum(E.min(axis=0), 0), rtol=1e-9, atol=1e-15)
    W_dev = float((F_obs[:-1] * np.diff(p, axis=0)).sum())
    assert attrs["passivity_energy_into_device_J"] == pytest.approx(W_dev, rel=1e-9, abs=1e-15)
    assert attrs["passivity_negative_samples"] == int(neg.sum())


def test_control_adds_the_damping_that_dissipates_the_deficit_within_the_force_bound(gains):
    mode = gains.mode("NASH_8")
    F_obs, _, _, _ = drive(mode, "observe")
    F_pc, fl, servo, (p, q, v_rel) = drive(mode, "control")
    E = observer(F_pc, p, q)  # E before the controller's own force of step k
    added = F_pc - F_obs
    active = (fl & FLAG_PASSIVITY_ACTIVE) != 0
    assert active.sum() > 100
    np.testing.assert_array_equal(added[~active], 0.0)
    capped = 0
    for k in np.flatnonzero(active):
        v = v_rel[k]
        alpha = np.where(E[k] < 0, -E[k] / (DT * np.where(v != 0, v, 1) ** 2), 0.0)
        capped += int(np.any(alpha > ALPHA_MAX))
        d = -np.minimum(alpha, ALPHA_MAX) * v
        # the added force is s d with one s in (0, 1] per step: 1 unless the force bound binds
        s = np.dot(added[k], d) / np.dot(d, d)
        assert 0 < s <= 1 + 1e-12
        np.testing.assert_allclose(added[k], s * d, rtol=1e-9, atol=1e-12)
        if s < 1 - 1e-9:
            assert np.linalg.norm(F_pc[k]) == pytest.approx(F_MAX, rel=1e-9)
        assert np.linalg.norm(F_pc[k]) <= F_MAX * (1 + 1e-12)
        assert np.all(added[k] * v <= 0)  # a damper: it opposes the motion relative to the target
    assert 0 < capped < active.sum()  # both the exact damping and the cap occur
    # what it dissipated, booked one period later from the motion that followed
    attrs = servo.passivity_attrs(0, fl)
    dissipated = -(added[:-1] * np.diff(p - q, axis=0)).sum(axis=0)
    np.testing.assert_allclose(attrs["passivity_dissipated_J"], dissipated, rtol=1e-9, atol=1e-15)
    assert attrs["passivity_control_samples"] == int(active.sum())
    # with control the fixture gives out less than with observe (the observer ends higher on every axis)
    assert np.all(E[-1] > observer(F_obs, p, q)[-1])


def test_a_late_step_sends_nothing_and_books_nothing(gains):
    F, fl, servo, (p, q, _) = drive(gains.mode("NASH_8"), "observe", late_at={500, 501, 1700})
    assert np.all(F[[500, 501, 1700]] == 0)
    E = observer(F, p, q)
    np.testing.assert_allclose(servo.po[0, 0], E[-1], rtol=1e-9, atol=1e-15)


def test_off_observe_and_control_in_a_simulated_batch(omega6_yaml):
    """Off and observe give bit-identical samples (flags apart); the attrs follow the protocol's setting."""
    lp = load_protocol(omega6_yaml)
    specs = [TrialSpec("P01", 11, 1, "NASH_8", 101), TrialSpec("P02", 12, 2, "CLASSIC", 102)]
    runs = {}
    for mode in ("off", "observe", "control"):
        data = lp.protocol.model_dump()
        data["safety"]["passivity"] = mode
        data["trial"]["duration_s"] = 4.0
        proto = type(lp.protocol).model_validate(data)
        runs[mode] = simulate_batch(proto, specs, dtype=np.float64)
    for a, b in zip(runs["off"], runs["observe"]):
        for key in ("position", "velocity", "force", "force_command"):
            np.testing.assert_array_equal(a.samples[key], b.samples[key])
        np.testing.assert_array_equal(a.samples["flags"], b.samples["flags"] & ~np.uint8(FLAG_PASSIVITY_NEGATIVE))
        assert a.attrs["passivity"] == "off" and "passivity_observer_J" not in a.attrs
        assert b.attrs["passivity"] == "observe" and b.attrs["passivity_observer_J"].shape == (3,)
        S = b.samples
        E = observer(S["force"], S["position"], S["target"])
        np.testing.assert_allclose(b.attrs["passivity_observer_J"], E[-1], rtol=1e-9, atol=1e-15)
    for r in runs["control"]:
        active = (r.samples["flags"] & FLAG_PASSIVITY_ACTIVE) != 0
        assert r.attrs["passivity_control_samples"] == int(active.sum())


def test_passivity_setting_in_yaml(omega6_yaml, tmp_path):
    """``passivity: off`` unquoted is YAML's false, read as off; null is observe; a wrong value is one line."""
    from softnash_study.errors import ProtocolError

    text = omega6_yaml.read_text()
    for written, expected in (("off", "off"), ("'off'", "off"), ("control", "control"), ("null", "observe")):
        path = tmp_path / "p.yaml"
        path.write_text(text.replace("\nsafety:\n", f"\nsafety:\n  passivity: {written}\n", 1))
        assert load_protocol(path).protocol.safety.passivity_mode == expected
    path.write_text(text.replace("\nsafety:\n", "\nsafety:\n  passivity: on\n", 1))
    with pytest.raises(ProtocolError, match=r"safety\.passivity: .*'off', 'observe' or 'control', got true"):
        load_protocol(path)
