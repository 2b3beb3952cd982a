"""The shortcuts that make the metrics-only fast path fast change no number.

- the passivity observer (``safety.passivity: observe``) never changes the force, so the fast path may
  run the servo step without it;
- the deviation envelope computed at the deviations' samples only equals the one on the whole time axis;
- a target path written into the caller's buffers equals a fresh one, and the Hermite upsampling equals
  its formula evaluated directly.
"""

from __future__ import annotations

import numpy as np
import pytest

from softnash_study.config.protocol import load_protocol, parse_protocol
from softnash_study.config.targets import generate_target, hermite_kernel
from softnash_study.records import FLAG_PASSIVITY_NEGATIVE
from softnash_study.simulator.batch import TrialSpec, simulate_batch
from softnash_study.simulator.fastpath import simulate_metrics
from softnash_study.simulator.participant import Deviation, deviation_signals, draw_deviations, participant_seed

N_STEPS = 6000


def _protocol(passivity: str):
    text = open("protocols/softnash-omega6.yaml").read().replace("safety:\n", f"safety:\n  passivity: {passivity}\n", 1)
    p = parse_protocol(text)
    assert p.safety.passivity_mode == passivity
    return p


def _specs(protocol):
    return [TrialSpec("P07", participant_seed(3, "P07"), i + 1, m, 7000 + 13 * i) for i, m in enumerate(protocol.mode_names)]


def test_the_passivity_observer_never_changes_the_force():
    """Observe books energy and flags samples; force and motion are those of passivity off, bit for bit."""
    off, observe = _protocol("off"), _protocol("observe")
    a = simulate_batch(off, _specs(off), n_samples=N_STEPS, dtype=np.float64)
    b = simulate_batch(observe, _specs(observe), n_samples=N_STEPS, dtype=np.float64)
    for ra, rb in zip(a, b):
        for name in ("force", "force_command", "position", "velocity", "human_force"):
            assert np.array_equal(ra.samples[name], rb.samples[name]), (ra.mode, name)
    # the observer did run (a test of two identical runs would pass trivially)
    assert any(((rb.samples["flags"] & FLAG_PASSIVITY_NEGATIVE) != 0).any() for rb in b)
    assert not any(((ra.samples["flags"] & FLAG_PASSIVITY_NEGATIVE) != 0).any() for ra in a)
    # so the fast path, which runs observe as off, gives exactly the metrics of off
    fast_off = simulate_metrics(off, _specs(off), n_samples=N_STEPS, batch=8)
    fast_obs = simulate_metrics(observe, _specs(observe), n_samples=N_STEPS, batch=8)
    assert fast_obs == fast_off


def deviation_window(dev, t):
    """The samples of ascending ``t`` inside ``dev`` (``t0 <= t <= t1``), its raised-cosine envelope and the
    envelope's derivative, in numpy: the definition the compiled deviations are held to."""
    ramp = min(0.3, dev.duration_s / 2)
    t0, t1 = dev.onset_s, dev.onset_s + dev.duration_s
    w = slice(int(np.searchsorted(t, t0, "left")), int(np.searchsorted(t, t1, "right")))
    up = np.clip((t[w] - t0) / ramp, 0, 1)
    down = np.clip((t1 - t[w]) / ramp, 0, 1)
    e = np.minimum(0.5 * (1 - np.cos(np.pi * up)), 0.5 * (1 - np.cos(np.pi * down)))
    de = np.where(up < 1, 0.5 * np.pi / ramp * np.sin(np.pi * up), 0.0) - np.where(
        down < 1, 0.5 * np.pi / ramp * np.sin(np.pi * down), 0.0)
    return w, e, de


def _envelope_on_the_time_axis(devs, n, dt):
    t = np.arange(n) * dt
    env = np.zeros(n)
    for dev in devs:
        w, e, _ = deviation_window(dev, t)
        env[w] = e
    return env.astype(np.float32)


@pytest.mark.parametrize("seed", range(6))
def test_the_deviations_equal_their_numpy_definition_on_the_whole_time_axis(seed):
    dt, n = 1e-3, 60000
    rng = np.random.default_rng(seed)
    devs = draw_deviations(rng=rng, duration_s=n * dt, rate_per_min=6.0, duration_range=[0.4, 3.0],
                           amplitude_range=[0.01, 0.02])
    assert devs
    # and bounds on the samples themselves, at the start and past the end of the trial
    devs += [Deviation(onset_s=0.0, duration_s=0.25, offset_m=(0.01, 0.0, 0.0)),
             Deviation(onset_s=1234 * dt, duration_s=(1734 - 1234) * dt, offset_m=(0.0, 0.01, 0.0)),
             Deviation(onset_s=59.5, duration_s=2.0, offset_m=(0.0, 0.0, 0.01))]
    d_c, dd_c, env = deviation_signals(devs, n, dt, 10)
    assert env.dtype == np.float32 and env.shape == (n,)
    assert np.array_equal(env, _envelope_on_the_time_axis(devs, n, dt))
    assert env.max() == 1.0 and (env > 0).mean() > 0.05
    # the offset and its derivative at the coarse samples
    t_c = np.minimum(np.arange(n // 10 + 1) * 10, n - 1) * dt
    d, dd = np.zeros((t_c.size, 3)), np.zeros((t_c.size, 3))
    for dev in devs:
        w, e, de = deviation_window(dev, t_c)
        d[w], dd[w] = e[:, None] * np.asarray(dev.offset_m), de[:, None] * np.asarray(dev.offset_m)
    assert np.array_equal(d_c, d) and np.array_equal(dd_c, dd) and np.abs(dd).max() > 0


@pytest.mark.parametrize("dt", [1e-3, 1e-2, 2.5e-4])
def test_a_target_path_written_into_given_buffers_equals_a_fresh_one(dt):
    p = load_protocol("protocols/softnash-omega6.yaml").protocol
    n = int(round(7.0 / dt)) + 3  # not a whole number of coarse samples
    kw = dict(target=p.target, workspace=p.safety.workspace, n_samples=n, dt=dt, seed=41)
    fresh = generate_target(**kw)
    q, qd = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
    into = generate_target(out=(q, qd), **kw)
    assert into.position is q and into.velocity is qd
    assert np.array_equal(q, fresh.position) and np.array_equal(qd, fresh.velocity)
    with pytest.raises(ValueError, match="out"):
        generate_target(out=(np.zeros((n - 1, 3)), np.zeros((n - 1, 3))), **kw)


@pytest.mark.parametrize("n", [100, 97, 91])
def test_hermite_upsampling_equals_its_formula(n):
    """``y(t) = h00 y_i + h h10 y'_i + h01 y_{i+1} + h h11 y'_{i+1}`` and its derivative, s = r / factor."""
    factor, h = 10, 0.01
    rng = np.random.default_rng(n)
    y, dy = rng.standard_normal((12, 3)), rng.standard_normal((12, 3))
    out_y, out_dy = np.empty((n, 3)), np.empty((n, 3))
    hermite_kernel(y, dy, factor, h, n, out_y, out_dy)
    k = np.arange(n)
    i, r = k // factor, k % factor
    s = (r / factor)[:, None]
    y0, d0, y1, d1 = y[i], dy[i], y[i + 1], dy[i + 1]
    ref_y = (2 * s**3 - 3 * s**2 + 1) * y0 + h * (s**3 - 2 * s**2 + s) * d0 + (-2 * s**3 + 3 * s**2) * y1 \
        + h * (s**3 - s**2) * d1
    ref_dy = (6 * s**2 - 6 * s) / h * y0 + (3 * s**2 - 4 * s + 1) * d0 + (-6 * s**2 + 6 * s) / h * y1 \
        + (3 * s**2 - 2 * s) * d1
    np.testing.assert_allclose(out_y, ref_y, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(out_dy, ref_dy, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(out_y[::factor], y[: len(out_y[::factor])])  # the coarse samples themselves


@pytest.mark.parametrize("seed", range(4))
def test_the_compiled_first_order_lowpass_equals_scipys_filter(seed):
    """``y[k] = a y[k-1] + (1 - a) x[k]``, value for value as ``lfilter([1 - a], [1, -a], x, axis=0, zi)``."""
    from scipy.signal import lfilter

    from softnash_study.config.targets import first_order_lowpass

    rng = np.random.default_rng(seed)
    x = rng.standard_normal((int(rng.integers(2, 7000)), 3)) * 10.0 ** rng.uniform(-6, 3)
    a = float(np.exp(-2 * np.pi * rng.uniform(0.05, 5.0) * 0.01))
    assert np.array_equal(first_order_lowpass(x, a), lfilter([1.0 - a], [1.0, -a], x, axis=0))
    ref, _ = lfilter([1 - a], [1, -a], x, axis=0, zi=(a * x[0])[None, :])
    assert np.array_equal(first_order_lowpass(x, a, a * x[0]), ref)
    y = first_order_lowpass(x, a)  # and the recursion itself, on a column
    assert y[0, 0] == (1.0 - a) * x[0, 0] and y[5, 1] == a * y[4, 1] + (1.0 - a) * x[5, 1]
