"""The compiled parts of a trial's set-up give numpy's numbers, value for value (so a target path, a simulated
participant's trial and every simulated sample are what they were before they were compiled)."""

from __future__ import annotations

import numpy as np
import pytest

from softnash_study.config.protocol import as_vector3, load_protocol
from softnash_study.config.targets import (column_mean_std, first_order_lowpass, generate_target, hermite_upsample,
                                           raised_cosine_ramp, standard_normal_kernel, upsample_factor)
from softnash_study.control.modes import compute_gains
from softnash_study.simulator.participant import (draw_participant, human_gains, prepare_operator_trial, ramps_kernel,
                                                  true_plant)
from test_fastpath_shortcuts import deviation_window


@pytest.mark.parametrize("shape", [(6001, 3), (17, 3), (1, 3), (250, 6)])
def test_normals_are_numpys_stream(shape):
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    out = np.empty(shape)
    standard_normal_kernel(a, out)
    assert np.array_equal(out, b.standard_normal(shape))
    assert np.array_equal(a.standard_normal(7), b.standard_normal(7))  # and the generator is where numpy leaves it
    assert a.integers(0, 2**31 - 1) == b.integers(0, 2**31 - 1)


@pytest.mark.parametrize("seed", range(5))
def test_column_mean_and_std_are_numpys(seed):
    rng = np.random.default_rng(seed)
    y = rng.standard_normal((6001, 3)) * np.array([1e-3, 2.0, 5e2]) + np.array([0.01, -3.0, 7.0])
    mean, std = column_mean_std(y)
    assert np.array_equal(mean, y.mean(axis=0)) and np.array_equal(std, y.std(axis=0))


def test_ramps_are_the_numpy_formula():
    t0, t1, ramp = 2.137, 4.01, 0.3
    tt = np.arange(1500, 4500) * 1e-3
    e, de = np.empty_like(tt), np.empty_like(tt)
    ramps_kernel(t0, t1, ramp, tt, e, de)
    up = np.clip((tt - t0) / ramp, 0, 1)
    down = np.clip((t1 - tt) / ramp, 0, 1)
    e_ref = np.minimum(0.5 * (1 - np.cos(np.pi * up)), 0.5 * (1 - np.cos(np.pi * down)))
    de_ref = np.where(up < 1, 0.5 * np.pi / ramp * np.sin(np.pi * up), 0.0) - np.where(
        down < 1, 0.5 * np.pi / ramp * np.sin(np.pi * down), 0.0)
    assert np.array_equal(e, e_ref) and np.array_equal(de, de_ref)
    assert 0 < e.max() == 1.0 and (de > 0).any() and (de < 0).any()


def _target_in_numpy(target, workspace, n, dt, seed):
    """generate_target's steps in plain numpy (config/targets.py's module docstring)."""
    rng = np.random.default_rng(seed)
    M = upsample_factor(dt)
    hc = dt * M
    n_c = -(-n // M) + 1
    wc = 2.0 * np.pi * target.bandwidth_hz
    a = np.exp(-wc * hc)
    warm = int(np.ceil(5.0 * (target.filter_order + 1) / wc / hc))
    y = first_order_lowpass(rng.standard_normal((n_c + warm, 3)), a)
    inp = y
    for _ in range(target.filter_order):
        inp, y = y, first_order_lowpass(y, a)
    dy = wc * (inp - y)
    y, dy = y[warm:], dy[warm:]
    scale = as_vector3(target.amplitude_m) / np.maximum(y.std(axis=0), 1e-12)
    y = (y - y.mean(axis=0)) * scale
    half = np.maximum(workspace.half_size - target.margin_m, 1e-6)
    th = np.tanh(y / half)
    q, dq = hermite_upsample(workspace.center + half * th, (1.0 - th * th) * (dy * scale), M, hc, n)
    m = min(n, int(np.ceil(target.start_at_center_s / dt)) + 1)
    s_, ds_ = raised_cosine_ramp(np.arange(m) * dt, target.start_at_center_s)
    off = q[:m] - workspace.center
    dq[:m] = ds_[:, None] * off + s_[:, None] * dq[:m]
    q[:m] = workspace.center + s_[:, None] * off
    return q, dq


@pytest.mark.parametrize("seed", [1, 77, 2024])
def test_the_target_path_is_the_numpy_one(seed):
    p = load_protocol("protocols/softnash-omega6.yaml").protocol
    assert p.target.start_at_center_s > 0
    path = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=20000, dt=p.trial.dt, seed=seed)
    q, dq = _target_in_numpy(p.target, p.safety.workspace, 20000, p.trial.dt, seed)
    assert np.array_equal(path.position, q) and np.array_equal(path.velocity, dq)


def _trial_in_numpy(protocol, prm, mode, path, seed, plant, K_h):
    """prepare_operator_trial's drive, offset, envelope and motor noise in plain numpy (simulator/participant.py)."""
    op_rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(prm.seed), 0x0FE1]))
    from softnash_study.simulator.participant import draw_deviations
    pop = protocol.population
    dt, n = protocol.trial.dt, path.position.shape[0]
    devs = draw_deviations(rng=op_rng, duration_s=n * dt, rate_per_min=prm.deviation_rate_per_min,
                           duration_range=pop.deviation_duration_s, amplitude_range=pop.deviation_amplitude_m)
    M = upsample_factor(dt)
    hc = M * dt
    n_c = -(-n // M) + 1
    idx_c = np.minimum(np.arange(n_c) * M, n - 1)
    d_c, dd_c = np.zeros((n_c, 3)), np.zeros((n_c, 3))
    env = np.zeros(n)
    for dev in devs:
        w, e, de = deviation_window(dev, idx_c * dt)
        d_c[w], dd_c[w] = e[:, None] * np.asarray(dev.offset_m), de[:, None] * np.asarray(dev.offset_m)
        w, e, _ = deviation_window(dev, np.arange(n) * dt)
        env[w] = e
    gd_c = path.velocity[idx_c] + dd_c
    af = np.exp(-2 * np.pi * prm.anticipation_bandwidth_hz * hc)
    gd_f = first_order_lowpass(gd_c, af, af * gd_c[0])
    g_hat = path.position[idx_c] + d_c + prm.anticipation * prm.delay_s * gd_f
    comp = d_c @ np.ascontiguousarray(np.asarray(mode.K_eff)[:, :3].T)
    cn = np.sqrt(np.add.reduce(comp * comp, axis=1, keepdims=True))
    comp *= np.minimum(1.0, protocol.safety.max_force_N / np.maximum(cn, 1e-12))
    drive = (g_hat @ np.ascontiguousarray(K_h[:, :3].T) + gd_f @ np.ascontiguousarray(K_h[:, 3:].T)
             + gd_f * plant[2] + comp)
    u = op_rng.standard_normal((n_c, 3))
    rem = first_order_lowpass(u, np.exp(-2 * np.pi * hc), np.exp(-2 * np.pi * hc) * u[0])
    rem *= prm.remnant_N / max(rem.std(), 1e-12)
    return drive + rem, d_c, env.astype(np.float32), op_rng.standard_normal((n_c, 3)), int(op_rng.integers(0, 2**31 - 1))


@pytest.mark.parametrize("seed", [3, 8])
def test_the_participants_trial_is_the_numpy_one(seed):
    """With deliberate deviations (many, to be sure some fall inside a short trial) and every mode's gains."""
    text = open("protocols/softnash-omega6.yaml").read().replace("population: {}", "population: {deviation_rate_per_min: [40.0, 50.0]}")
    from softnash_study.config.protocol import parse_protocol
    p = parse_protocol(text)
    prm = draw_participant(p.population, seed)
    plant = true_plant(p, prm)
    for i, mode in enumerate(compute_gains(p).modes):
        path = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=12000, dt=p.trial.dt, seed=50 + i)
        K_h = human_gains(p, prm, mode, plant=plant)
        op = prepare_operator_trial(protocol=p, params=prm, mode=mode, target=path, trial_seed=50 + i, plant=plant, K_h=K_h)
        drive, d_c, env, xi, sensor_seed = _trial_in_numpy(p, prm, mode, path, 50 + i, plant, K_h)
        assert np.array_equal(op.drive_c, drive) and np.array_equal(op.offset_c, d_c), mode.name
        assert np.array_equal(op.env, env) and np.array_equal(op.xi_c, xi) and op.sensor_seed == sensor_seed
        assert op.deviations and np.abs(d_c).max() > 0
