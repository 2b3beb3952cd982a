"""The released-stylus worst case (control/release.py) against a direct time simulation of the servo law.

The defining property: the spectral radius of the augmented matrix M(b, W) predicts whether a
released stylus (nobody holding it, target at rest, device damping b, velocity from the SDK's
window of W samples) grows or decays, and how fast.  The simulation here is independent of
M: the compiled servo step computes the force from the measured position and the windowed
velocity estimate (kept from a position history), and the plant is integrated in closed form.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from softnash_study.cli import app
from softnash_study.config.protocol import Protocol, load_protocol
from softnash_study.control import compute_gains
from softnash_study.control.estimator import window_samples, windowed_velocity
from softnash_study.control.release import released_matrix
from softnash_study.servo.step import ServoStep

ROOT = Path(__file__).resolve().parents[2]
OMEGA6 = ROOT / "protocols" / "softnash-omega6.yaml"
runner = CliRunner()


def with_modes(extra: list[dict]) -> Protocol:
    data = load_protocol(OMEGA6).protocol.model_dump()
    data["modes"] += extra
    return Protocol.model_validate(data)


@pytest.fixture(scope="module")
def gains():
    return compute_gains(with_modes([{"name": f"NASH_{t}", "kind": "softnash", "tau": t} for t in (12, 20, 50)]))


def zoh_step(p, v, F, m, b, dt):
    """Exact ZOH of m p'' = F - b p' per axis over one period (b = 0: the free mass)."""
    if b == 0:
        return p + v * dt + F * dt * dt / (2 * m), v + F * dt / m
    a = b / m
    g = 1.0 - np.exp(-a * dt)
    return p + v * g / a + F * (dt - g / a) / b, v * (1 - g) + F * g / b


def simulate_release(mode, *, m, dt, W, b=0.0, steps=4000, p0=(0.01, -0.006, 0.004)):
    """Positions of a stylus released at rest at ``p0`` (target at 0, at rest), the servo law seeing
    ``v_hat_k = (p_k - p_{k-W}) / (W T)``; no clip, no fade, no fault bound (the linear loop)."""
    n = steps
    zeros = np.zeros((n, 3))
    servo = ServoStep(G=mode.G[None], k_uh=mode.k_uh, target=zeros, target_velocity=zeros, max_force_N=1e100,
                      max_velocity_m_s=1e100, fade=np.ones(n), fade_in_samples=0, fade_out_samples=0)
    p, v = np.array(p0, dtype=float), np.zeros(3)
    hist = deque([p.copy()] * W, maxlen=W)  # held at p0 before the release: p_{k-W} .. p_{k-1}
    out = np.empty((n, 3))
    s = np.zeros((1, 6))
    for k in range(n):
        s[0, :3] = p
        s[0, 3:] = (p - hist[0]) / (W * dt)
        F = servo.step(k, s)[0].copy()
        hist.append(p.copy())
        out[k] = p
        p, v = zoh_step(p, v, F, m, b, dt)
    return out


def measured_rate(traj, dt, span=0.3):
    """Per-step growth factor of the motion from the peak |p| in a window of ``span`` s near the
    middle and near the end of the record (the envelope of an oscillating decay or growth)."""
    L = int(span / dt)
    env = np.abs(traj).max(axis=1)
    i1, i2 = len(env) // 2, len(env)
    a, c = env[i1 - L:i1].max(), env[i2 - L:i2].max()
    return (c / a) ** (1.0 / (i2 - i1))


@pytest.mark.parametrize("name", ["CLASSIC", "NASH_0", "NASH_2", "NASH_8", "NASH_12", "NASH_20", "NASH_50", "NONE"])
def test_the_augmented_spectral_radius_is_the_growth_of_the_simulated_release(gains, name):
    g = gains.mode(name)
    m, dt = float(gains.model.mass[0]), gains.model.dt
    r = g.release
    assert r.window_samples == 20
    traj = simulate_release(g, m=m, dt=dt, W=r.window_samples, steps=16000)
    rate = measured_rate(traj, dt)
    if name == "NONE":  # no force: the handle released at rest stays where it is
        np.testing.assert_array_equal(traj, traj[:1].repeat(len(traj), axis=0))
        assert not r.grows
        return
    assert np.log(rate) == pytest.approx(np.log(r.spectral_radius), rel=0.05, abs=2e-6)
    assert (rate > 1) == r.grows
    # today's figure sees neither: with the modelled damping and the true velocity every mode settles
    assert g.spectral_radius < 1


def test_tau_50_grows_released_and_settles_with_the_damping_it_needs(gains):
    g = gains.mode("NASH_50")
    m, dt, W = float(gains.model.mass[0]), gains.model.dt, g.release.window_samples
    assert g.release.grows and g.release.spectral_radius > 1
    # the net velocity gain is negative: the pass-through outweighs the fixture's damping
    assert np.all(g.release.net_velocity_gain == pytest.approx(np.diag(g.K[:, 3:]) - g.k_uh * np.diag(g.alpha_tau)))
    assert np.all(g.release.net_velocity_gain < 0)
    b = g.release.damping_needed
    assert 0 < b < float(gains.model.damping[0])
    assert measured_rate(simulate_release(g, m=m, dt=dt, W=W, b=0.95 * b, steps=8000), dt, span=1.0) > 1
    assert measured_rate(simulate_release(g, m=m, dt=dt, W=W, b=1.05 * b, steps=8000), dt, span=1.0) < 1


@pytest.mark.parametrize("W", [1, 5, 40])
def test_the_window_enters_the_model(gains, W):
    g = gains.mode("NASH_20")
    m, dt = float(gains.model.mass[0]), gains.model.dt
    rho = float(np.max(np.abs(np.linalg.eigvals(released_matrix(gains.model.mass, np.zeros(3), dt, g.K_eff, W)))))
    rate = measured_rate(simulate_release(g, m=m, dt=dt, W=W, steps=6000), dt)
    assert np.log(rate) == pytest.approx(np.log(rho), rel=0.05)


def test_the_window_in_samples_and_the_reference_estimator():
    assert window_samples(0.020, 1e-3) == 20
    assert window_samples(0.020, 1 / 500) == 10
    assert window_samples(0.0001, 1e-3) == 1
    t = np.arange(100) * 1e-3
    p = np.stack([0.3 * t, -2 * t, t * 0 + 1], axis=1)  # constant speed: the estimate is exact after one window
    v = windowed_velocity(p, 20, 1e-3)
    np.testing.assert_allclose(v[20:], np.tile([0.3, -2.0, 0.0], (80, 1)), atol=1e-12)
    np.testing.assert_allclose(v[5], (p[5] - p[0]) / 0.020)


def test_the_bundled_modes_settle_released_and_tau_50_is_flagged(gains):
    assert gains.active_modes == ("NASH_20", "NASH_50")
    for name in ("NASH_20", "NASH_50"):
        assert any("puts energy into a released stylus with zero device damping" in w for w in gains.mode(name).warnings)
    assert compute_gains(load_protocol(OMEGA6).protocol).active_modes == ()


def test_gains_and_validate_warn_about_tau_50_with_the_margin(tmp_path):
    data = yaml.safe_load(OMEGA6.read_text())
    data["modes"].append({"name": "NASH_50", "kind": "softnash", "tau": 50})
    path = tmp_path / "p50.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    need = compute_gains(Protocol.model_validate(data)).mode("NASH_50").release.damping_needed
    for cmd in (["gains", str(path)], ["validate", str(path)]):
        res = runner.invoke(app, cmd)
        assert res.exit_code == 0, res.output
        lines = [ln for ln in res.stderr.splitlines() if "released stylus" in ln]
        assert len(lines) == 1 and lines[0].startswith("Warning: NASH_50: puts energy into a released stylus "
                                                       "with zero device damping")
        assert f"at least {need:.3g} N s/m of device damping" in lines[0]
    doc = runner.invoke(app, ["gains", str(path), "--json"])
    worst = {m["name"]: m["released_worst_case"] for m in __import__("json").loads(doc.stdout)["modes"]}
    assert worst["NASH_50"]["grows"] and not worst["NASH_8"]["grows"]
    assert worst["NASH_50"]["velocity_window_samples"] == 20
    res = runner.invoke(app, ["gains", str(OMEGA6)])
    assert "released stylus" not in res.stderr and "GROWS" not in res.stdout
