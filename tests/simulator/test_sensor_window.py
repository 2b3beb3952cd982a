"""The simulated velocity reading is the SDK's windowed estimate (issue 11 item 10).

``dhdGetLinearVelocity`` with DHD_VELOCITY_WINDOWING differences the positions the SDK reads
over the window set by ``dhdConfigLinearVelocity`` (default 20 ms).  The simulated sensor
does the same with the protocol's ``device.velocity_window_ms``::

    v_m[k] = (p_m[k] - p_m[k - W]) / (W T) + n_v,    W = max(1, round(window / T))

(before a full window the first reading stands in for ``p_m[k - W]``).  The references
here index the recorded positions directly; they share no code with the kernel's ring buffer.
"""

from __future__ import annotations

import numpy as np
import pytest

from softnash_study.analysis.metrics import trial_metrics
from softnash_study.config.device import SimSettings
from softnash_study.config.protocol import LoadedProtocol, parse_protocol
from softnash_study.config.targets import generate_target
from softnash_study.control.dynamics import stylus_model
from softnash_study.control.modes import compute_gains
from softnash_study.devices.sim import SimDevice
from softnash_study.simulator.world import SimWorld
from softnash_study.servo.trial import StopFlag, run_trial
from softnash_study.devices.base import TrialContext
from softnash_study.simulator.batch import TrialSpec, simulate_batch, simulate_single
from softnash_study.simulator.fastpath import simulate_metrics
from softnash_study.simulator.participant import OperatorTrial, draw_participant, prepare_operator_trial

QUICK = open("protocols/quick.yaml").read()


def _protocol(window_ms=None, velocity_noise=None, text=QUICK):
    if window_ms is not None:
        text = text.replace("  backend: sim\n", f"  backend: sim\n  velocity_window_ms: {window_ms}\n", 1)
    if velocity_noise is not None:
        text = text.replace("velocity_noise_m_s: 1.0e-4", f"velocity_noise_m_s: {velocity_noise}", 1)
    return parse_protocol(text)


def _reference_estimate(position: np.ndarray, W: int, dt: float) -> np.ndarray:
    """``(p[k] - p[max(k - W, 0)]) / (W T)`` by direct indexing."""
    back = np.maximum(np.arange(len(position)) - W, 0)
    return (position - position[back]) / (W * dt)


@pytest.mark.parametrize("window_ms, W", [(None, 20), (5, 5), (40, 40)])
def test_recorded_velocity_is_the_windowed_estimate_of_the_recorded_positions(window_ms, W):
    """Noisy, quantised positions (as the encoders give them), no extra velocity noise: the recorded
    velocity is the estimate of the recorded positions with the protocol's window, bit for bit."""
    p = _protocol(window_ms, velocity_noise=0.0)
    assert p.device.sim.position_noise_m > 0 and p.device.sim.quantization_m > 0
    s = simulate_single(_loaded(p), mode="NASH_2", duration_s=1.5, trial_seed=3).samples
    ref = _reference_estimate(s["position"], W, p.trial.dt)
    assert np.array_equal(s["velocity"], ref)
    assert np.all(s["velocity"][0] == 0.0)  # a record taken from rest
    # the window matters: the estimate with twice the window differs by far more than rounding
    assert np.max(np.abs(_reference_estimate(s["position"], 2 * W, p.trial.dt) - ref)) > 1e-3


def _loaded(protocol):
    return LoadedProtocol(protocol, text="", path=None)


def test_velocity_noise_adds_to_the_estimate():
    """With velocity noise the reading is the estimate plus ``n_v``, drawn from the trial's own sensor stream."""
    p = _protocol(velocity_noise=1.0e-4)
    mg = compute_gains(p).mode("NASH_2")
    n = 1200
    rec = simulate_batch(p, [TrialSpec("P", 12, 1, "NASH_2", 6)], n_samples=n, dtype=np.float64)[0].samples
    target = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=n, dt=p.trial.dt, seed=6)
    op = prepare_operator_trial(protocol=p, params=draw_participant(p.population, 12), mode=mg, target=target,
                                trial_seed=6)
    z = np.random.default_rng(op.sensor_seed).standard_normal((n, 6))
    n_v = z[:, 3:] * 1.0e-4
    np.testing.assert_allclose(rec["velocity"] - _reference_estimate(rec["position"], 20, p.trial.dt), n_v,
                               rtol=0, atol=1e-15)


def _constant_force_trial(n, dt, mass, force, delay=10) -> OperatorTrial:
    """A 'participant' that pushes with a constant ``force`` on a frictionless mass (no feedback, no lag)."""
    model = stylus_model(mass, 0.0, dt)
    n_c = n // delay + 2
    return OperatorTrial(A=model.A, B=model.B, K_h=np.zeros((3, 6)), delay_steps=delay, prediction_s=0.0, lag_a=0.0,
                         motor_noise=0.0, factor=delay, drive_c=np.tile(force, (n_c, 1)), xi_c=np.zeros((n_c, 3)),
                         offset_c=np.zeros((n_c, 3)), env=np.zeros(n, dtype=np.float32), k_co=0.0, b_co=0.0,
                         deviations=[], sensor_seed=0)


@pytest.mark.parametrize("W", [1, 7, 20])
def test_constant_acceleration_shows_a_lag_of_half_the_window_exactly(W):
    """``p = a t^2 / 2``: the estimate at ``t_k`` is ``a (t_k - W T / 2)``, the velocity half a window ago."""
    dt, mass, force = 1e-3, 0.5, np.array([0.3, -0.2, 0.1])
    a = force / mass
    n = 300
    world = SimWorld(trials=[_constant_force_trial(n, dt, mass, force)], target=np.zeros((1, n, 3)),
                     sensor=SimSettings(), n_samples=n, chunk=10, window=W, dt=dt)
    vel = np.zeros((n, 3))
    for k in range(n):
        vel[k] = world.measure(k)[0, 3:]
        world.advance(k, np.zeros((1, 3)))
    t = np.arange(n) * dt
    full = t >= W * dt
    np.testing.assert_allclose(vel[full], a * (t[full, None] - W * dt / 2), rtol=1e-9, atol=1e-12)
    # before a full window the first reading stands in: (p_k - p_0) / (W T) = a k^2 T / (2 W)
    k = np.arange(n)[~full]
    np.testing.assert_allclose(vel[~full], a * (k[:, None] ** 2) * dt / (2 * W), rtol=1e-9, atol=1e-12)
    # and the true velocity is a t_k: the reading lags it by W T / 2 (a test that ignored the window fails here)
    if W > 1:
        assert np.all(np.abs(vel[full] - a * t[full, None]) > 0.4 * np.abs(a) * W * dt)


def test_unheld_stylus_reads_the_estimate_with_the_protocols_window():
    """The unheld sim stylus (no damping, constant force) also reads the protocol's windowed estimate."""
    p = _protocol(window_ms=12)
    pos, vel = np.zeros(3), np.zeros(3)
    F = np.array([0.0, 0.0, 0.6])
    m = float(np.atleast_1d(p.stylus.mass_kg)[-1])
    with SimDevice(max_force_N=10.0, protocol=p, unheld_damping_Ns_per_m=0.0) as dev:
        for _ in range(100):
            dev.read(pos, vel)
            dev.send_force(F)
        dev.read(pos, vel)  # read 100: p = a (100 T)^2 / 2 from rest
    dt = p.trial.dt
    assert vel[2] == pytest.approx(F[2] / m * (100 - 12 / 2) * dt, rel=1e-9)


def test_after_a_trial_the_released_stylus_reads_rest_not_a_stale_window(gains_quick):
    """Where the simulated participant lets go the stylus is at rest: the first reads after the trial are zero,
    not the difference between the trial's last position and positions from before the trial."""
    p, g = gains_quick
    n = 600
    p_short = p.model_copy(update={"trial": p.trial.model_copy(update={"duration_s": n * p.trial.dt})})
    target = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=n, dt=p.trial.dt, seed=4)
    pos, vel = np.zeros(3), np.zeros(3)
    with SimDevice(max_force_N=p.safety.max_force_N, protocol=p_short, participant_seed=3) as dev:
        for _ in range(30):  # the unheld stylus at rest at the origin, far from the trial's start
            dev.read(pos, vel)
            dev.send_force(np.zeros(3))
        dev.prepare_trial(TrialContext(target=target, mode=g.mode("NONE"), seed=4, n_samples=n))
        out = run_trial(device=dev, protocol=p_short, mode=g.mode("NONE"), target=target, trial_index=1, seed=4,
                        realtime=False, stop=StopFlag())
        assert out.record.complete
        after = []
        for _ in range(25):
            dev.read(pos, vel)
            after.append(vel.copy())
            dev.send_force(np.zeros(3))
    assert np.abs(out.record.samples["velocity"]).max() > 1e-3  # the participant did move
    assert np.all(np.array(after) == 0.0)


@pytest.fixture(scope="module")
def gains_quick():
    p = _protocol()
    return p, compute_gains(p)


def test_fast_path_equals_the_recorded_samples_with_another_window():
    """`softnash power`'s metrics-only path runs the same estimator (a 40 ms window here)."""
    p = parse_protocol(open("protocols/softnash-omega6.yaml").read().replace(
        "\ndevice:\n", "\ndevice:\n  velocity_window_ms: 40\n", 1))
    assert p.device.velocity_window == 40
    specs = [TrialSpec("P", 21, i + 1, m, 700 + i) for i, m in enumerate(p.mode_names[:3])]
    n = 3000
    fast = simulate_metrics(p, specs, n_samples=n, batch=3)
    recs = simulate_batch(p, specs, dtype=np.float64, n_samples=n)
    for f, rec in zip(fast, recs):
        ref = trial_metrics(rec.samples, dt=p.trial.dt)
        for name in ("rms_mm", "conflict_J", "assist_Ns"):
            assert getattr(f, name) == pytest.approx(getattr(ref, name), rel=1e-9), name
    base = simulate_metrics(parse_protocol(open("protocols/softnash-omega6.yaml").read()), specs, n_samples=n, batch=3)
    assert [f.conflict_J for f in fast] != [b.conflict_J for b in base]  # the window changes the result


def test_a_window_below_one_sample_is_a_model_error():
    from softnash_study.errors import ModelError

    with pytest.raises(ModelError, match="velocity window"):
        SimWorld(trials=[_constant_force_trial(50, 1e-3, 0.5, np.zeros(3))], target=np.zeros((1, 50, 3)),
                 sensor=SimSettings(), n_samples=50, chunk=10, window=0, dt=1e-3)
