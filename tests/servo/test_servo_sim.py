"""The servo step, the safety layer, target paths and the simulated stylus/participant."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softnash_study.config.protocol import load_protocol
from softnash_study.config.targets import generate_target
from softnash_study.control import compute_gains
from softnash_study.devices.sim import SimDevice
from softnash_study.records import FLAG_CLIPPED, FLAG_DEVIATING, FLAG_FADING, FLAG_FAULT
from softnash_study.servo.step import ServoStep, clip_force, fade_envelope
from softnash_study.servo.trial import StopFlag, run_trial
from softnash_study.devices.base import TrialContext
from softnash_study.simulator.batch import TrialSpec, simulate_batch, simulate_single
from softnash_study.simulator.participant import draw_participant


@pytest.fixture(scope="module")
def quick():
    return load_protocol("protocols/quick.yaml")


@pytest.fixture(scope="module")
def gains(quick):
    return compute_gains(quick.protocol)


def _servo(G, n=10, max_force=10.0, fade=None, vmax=1.5, B=None):
    G = np.asarray(G, dtype=float)
    B = G.shape[0]
    q = np.zeros((B, n, 3))
    return ServoStep(G=G, k_uh=np.ones(B), target=q, target_velocity=q, max_force_N=max_force, max_velocity_m_s=vmax,
                     fade=np.ones(n) if fade is None else fade, fade_in_samples=0, fade_out_samples=0)


# --------------------------------------------------------------------------- safety

@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4), min_size=3, max_size=3), st.floats(0.1, 20.0))
def test_clipped_force_never_exceeds_the_bound_and_keeps_direction(f, fmax):
    G = np.zeros((1, 3, 9))
    G[0, :, :3] = np.eye(3)  # F = p - q = p
    servo = _servo(G, max_force=fmax, vmax=1e9)
    s = np.zeros((1, 6))
    s[0, :3] = f
    F = servo.step(0, s)
    assert np.linalg.norm(F[0]) <= fmax * (1 + 1e-12)
    ref, clipped = clip_force(np.array(f)[None], fmax)
    np.testing.assert_allclose(F[0], ref[0], rtol=1e-12, atol=1e-12)
    # the flag says whether the bound was exceeded; within a rounding error of the bound (||f||^2 in
    # the kernel against ||f|| in the reference) either answer is right, and the force is the same
    if abs(np.linalg.norm(f) - fmax) > 1e-12 * fmax:
        assert bool(servo.flags[0] & FLAG_CLIPPED) == bool(clipped[0])


def test_servo_law_equals_G_times_error_state(gains):
    rng = np.random.default_rng(0)
    G = np.stack([m.G for m in gains.modes])
    B, n = G.shape[0], 50
    q = rng.normal(0, 0.01, (B, n, 3))
    qd = rng.normal(0, 0.05, (B, n, 3))
    servo = ServoStep(G=G, k_uh=[m.k_uh for m in gains.modes], target=q, target_velocity=qd, max_force_N=1e6,
                      max_velocity_m_s=1e6, fade=np.ones(n), fade_in_samples=0, fade_out_samples=0, chunk=7)
    for k in range(n):
        s = np.ascontiguousarray(rng.normal(0, 0.01, (B, 6)))
        F = servo.step(k, s).copy()
        z = np.concatenate([s[:, :3] - q[:, k], s[:, 3:] - qd[:, k], s[:, 3:]], axis=1)
        np.testing.assert_allclose(F, np.einsum("bij,bj->bi", G, z), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(servo.human_command, np.array([m.k_uh for m in gains.modes])[:, None] * s[:, 3:])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_state_gives_zero_force_and_a_fault(bad):
    G = np.ones((2, 3, 9))
    servo = _servo(G)
    s = np.full((2, 6), 0.001)
    s[1, 2] = bad
    F = servo.step(0, s)
    assert np.all(F[1] == 0.0) and np.all(np.isfinite(F))
    assert servo.fault.tolist() == [False, True] and servo.flags[1] & FLAG_FAULT
    assert np.all(F[0] != 0.0)  # the healthy trial is untouched


def test_runaway_velocity_is_a_fault():
    servo = _servo(np.zeros((1, 3, 9)), vmax=1.0)
    s = np.zeros((1, 6))
    s[0, 3] = 1.01
    servo.step(0, s)
    assert servo.fault[0] and servo.any_fault


def test_watchdog_late_step_gets_zero_force():
    G = np.ones((1, 3, 9))
    servo = _servo(G)
    s = np.full((1, 6), 0.001)
    assert np.all(servo.step(0, s, late=True) == 0.0) and servo.flags[0] & 2
    assert np.all(servo.step(1, s) != 0.0) and servo.flags[0] == 0  # the next, timely step is normal again


@settings(max_examples=50, deadline=None)
@given(st.integers(10, 5000), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_fade_is_continuous_and_starts_and_ends_at_zero(n, a, b):
    dt = 1e-3
    total = (n - 1) * dt
    fin, fout = a * total / 2, b * total / 2
    w = fade_envelope(n, dt, fin, fout)
    assert np.all((w >= 0) & (w <= 1))
    n_in, n_out = round(fin / dt), round(fout / dt)
    if n_in > 0:
        assert w[0] == 0.0
    if n_out > 0:
        assert w[-1] == 0.0
    fades = [f for f in (n_in, n_out) if f > 0]
    if not fades:
        assert np.all(w == 1.0)
    else:  # no jump: a raised cosine over m samples changes by at most pi / (2 m) per sample
        assert np.max(np.abs(np.diff(w))) <= np.pi / (2 * min(fades)) + 1e-12


def test_fade_window_flags_and_force_scaled(quick):
    rec = simulate_single(quick, mode="CLASSIC", duration_s=2.0, trial_seed=3)
    s = rec.samples
    n_in = int(round(quick.protocol.trial.fade_in_s * rec.sample_rate_hz))
    assert np.all(s["flags"][:n_in] & FLAG_FADING) and not np.any(s["flags"][n_in:-n_in] & FLAG_FADING)
    assert np.all(s["force"][0] == 0.0)  # no jump at the start
    w = fade_envelope(rec.n_samples, 1 / rec.sample_rate_hz, quick.protocol.trial.fade_in_s,
                      quick.protocol.trial.fade_out_s)
    unclipped = (s["flags"] & FLAG_CLIPPED) == 0
    np.testing.assert_allclose(s["force"][unclipped], (s["force_command"] * w[:, None])[unclipped], rtol=1e-9,
                               atol=1e-12)


# --------------------------------------------------------------------------- one code path

def test_trial_alone_and_in_a_batch_give_identical_samples(quick):
    p = quick.protocol
    specs = [TrialSpec("P1", 11, 1, "CLASSIC", 5), TrialSpec("P2", 12, 2, "NASH_2", 6), TrialSpec("P1", 11, 3, "NONE", 7)]
    batch = simulate_batch(p, specs, n_samples=1500, dtype=np.float32)
    for i in range(3):
        alone = simulate_batch(p, [specs[i]], n_samples=1500, dtype=np.float32)[0]
        for k, v in alone.samples.items():
            assert np.array_equal(batch[i].samples[k], v), k


def test_device_path_equals_batch_simulator(quick, gains):
    """`softnash run --device sim` (SimDevice + run_trial) and the study simulator are one code path."""
    p = quick.protocol
    n = 1500
    p_short = p.model_copy(update={"trial": p.trial.model_copy(update={"duration_s": n / p.trial.sample_rate_hz})})
    mg = gains.mode("NASH_2")
    ref = simulate_batch(p, [TrialSpec("P", 12, 2, "NASH_2", 6)], n_samples=n, dtype=np.float64)[0]
    target = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=n, dt=p.trial.dt, seed=6)
    with SimDevice(max_force_N=p.safety.max_force_N, protocol=p_short, participant_seed=12) as dev:
        dev.prepare_trial(TrialContext(target=target, mode=mg, seed=6, n_samples=n))  # the device draws participant 12
        out = run_trial(device=dev, protocol=p_short, mode=mg, target=target, trial_index=2, seed=6, realtime=False,
                        stop=StopFlag())
    for k in ("position", "velocity", "force", "force_command", "human_command", "flags", "target"):
        assert np.array_equal(out.record.samples[k], ref.samples[k]), k


def test_stop_flag_ends_the_trial_with_zero_force(quick, gains):
    p = quick.protocol
    target = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=2000, dt=p.trial.dt, seed=1)
    stop = StopFlag()
    calls = []

    def progress(k, e, f):
        calls.append(k)
        if k >= 700:
            stop.set("test stop")

    dev = SimDevice(max_force_N=10.0, protocol=p)
    with dev:
        out = run_trial(device=dev, protocol=p, mode=gains.mode("CLASSIC"), target=target, trial_index=1, seed=1,
                        realtime=False, stop=stop, on_progress=progress)
        assert np.all(dev.last_force == 0.0)
    assert not out.record.complete and out.record.attrs["abort_reason"] == "test stop"
    assert out.record.n_samples == 702  # the flag set during step 700 ends the trial after step 701


# --------------------------------------------------------------------------- target paths

def test_target_path_is_deterministic_bounded_and_consistent(quick):
    p = quick.protocol
    kw = dict(target=p.target, workspace=p.safety.workspace, n_samples=20000, dt=p.trial.dt)
    a, b, c = generate_target(seed=5, **kw), generate_target(seed=5, **kw), generate_target(seed=6, **kw)
    assert np.array_equal(a.position, b.position) and not np.allclose(a.position, c.position)
    lo = np.asarray(p.safety.workspace.min_m) + p.target.margin_m
    hi = np.asarray(p.safety.workspace.max_m) - p.target.margin_m
    assert np.all(a.position >= lo) and np.all(a.position <= hi)
    np.testing.assert_allclose(a.position[0], p.safety.workspace.center, atol=1e-12)  # starts at the centre
    # the velocity is the path's derivative: integrating it reproduces the path
    integ = a.position[0] + np.concatenate([[0 * a.velocity[0]], np.cumsum(0.5 * (a.velocity[1:] + a.velocity[:-1]),
                                                                              axis=0) * p.trial.dt])
    span = a.position.max(0) - a.position.min(0)
    assert np.max(np.abs(integ - a.position) / span) < 0.02


# --------------------------------------------------------------------------- simulated participant

def _with_population(loaded, **pop):
    d = loaded.protocol.model_dump()
    d["population"].update(pop)
    return type(loaded.protocol).model_validate(d)


def test_participant_without_assistance_lags_by_about_its_delay(quick):
    p = _with_population(quick, anticipation=[0.0, 0.0], deviation_rate_per_min=[0.0, 0.0], delay_s=[0.2, 0.2],
                         motor_noise_ratio=[0.0, 0.0], remnant_N=[0.0, 0.0])
    n = 20000
    rec = simulate_batch(p, [TrialSpec("P", 3, 1, "NONE", 9)], n_samples=n, dtype=np.float64)[0]
    pos, tgt = rec.samples["position"][2000:], rec.samples["target"][2000:]
    lags = np.arange(0, 800)
    err = [np.mean((pos[lag:] - tgt[: len(tgt) - lag]) ** 2) for lag in lags]
    best = lags[int(np.argmin(err))] * p.trial.dt
    assert 0.1 <= best <= 0.45, best  # perception delay 0.2 s plus the neuromuscular and plant lag


def test_deviations_produce_force_opposing_the_fixture(quick):
    p = _with_population(quick, deviation_rate_per_min=[8.0, 8.0])
    rec = simulate_batch(p, [TrialSpec("P", 4, 1, "CLASSIC", 2)], n_samples=30000, dtype=np.float64)[0]
    s = rec.samples
    dev = (s["flags"] & FLAG_DEVIATING) != 0
    assert dev.mean() > 0.05
    dot = np.einsum("ij,ij->i", s["human_force"], s["force"])
    assert dot[dev].mean() < 0 and dot[dev].mean() < dot[~dev].mean()


def test_weaker_assistance_means_more_human_effort(quick, gains):
    from softnash_study.simulator.participant import human_gains

    params = draw_participant(quick.protocol.population, 1)
    k = {m.name: np.linalg.norm(human_gains(quick.protocol, params, m)) for m in gains.modes}
    assert k["CLASSIC"] < k["NASH_2"] < k["NONE"]


def test_drawn_participants_honour_the_population_ranges(quick):
    pop = quick.protocol.population
    for seed in range(50):
        params = draw_participant(pop, seed)
        for name, value in params.__dict__.items():
            if name == "seed":
                continue
            lo, hi = getattr(pop, name)
            assert lo <= value <= hi, name


def test_deviation_rate_is_honoured(quick):
    from softnash_study.simulator.participant import draw_deviations

    rng = np.random.default_rng(0)
    counts = [len(draw_deviations(rng=rng, duration_s=600.0, rate_per_min=4.0, duration_range=[1.0, 3.0],
                                  amplitude_range=[0.01, 0.02])) for _ in range(20)]
    # onsets: a Poisson process at 4/min over the time not spent deviating (+0.5 s refractory)
    expected = (600 - 3) / (60 / 4 + 2.0 + 0.5)
    assert abs(np.mean(counts) - expected) < 0.15 * expected


def test_sim_device_contract_basics(quick):
    dev = SimDevice(max_force_N=10.0, protocol=quick.protocol)
    pos, vel = np.zeros(3), np.zeros(3)
    with dev:
        t0 = dev.read(pos, vel)
        dev.send_force(np.array([100.0, 0, 0]))
        assert math.isclose(np.linalg.norm(dev.last_force), 10.0)
        assert dev.read(pos, vel) >= t0
    assert np.all(dev.last_force == 0.0)


def test_unheld_sim_stylus_is_the_bare_mass_damper(quick):
    """Without a trial, forces move the bare stylus model: terminal velocity F / b."""
    p = quick.protocol
    pos, vel = np.zeros(3), np.zeros(3)
    with SimDevice(max_force_N=10.0, protocol=p) as dev:
        for _ in range(3000):  # 3 s, many time constants m/b = 0.15 s
            dev.read(pos, vel)
            dev.send_force(np.array([0.0, 0.0, 1.0]))
        dev.read(pos, vel)
    b = float(np.atleast_1d(p.stylus.damping_Ns_per_m)[0])
    assert abs(vel[2] - 1.0 / b) < 1e-6 and abs(vel[0]) < 1e-12 and pos[2] > 0
