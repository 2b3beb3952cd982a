"""Metrics against hand-computed cases (paper, "Objective Metrics")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softnash_study.analysis.metrics import balanced_scores, minmax_normalise, trial_metrics
from softnash_study.errors import InputError
from softnash_study.records import FLAG_CLIPPED, FLAG_FADING

DT = 1e-3


def _samples(n, *, p=None, q=None, v=None, f=None, flags=None):
    z = np.zeros((n, 3))
    return {
        "position": z.copy() if p is None else np.asarray(p, float),
        "target": z.copy() if q is None else np.asarray(q, float),
        "velocity": z.copy() if v is None else np.asarray(v, float),
        "force": z.copy() if f is None else np.asarray(f, float),
        "flags": np.zeros(n, np.uint8) if flags is None else np.asarray(flags, np.uint8),
    }


def test_constant_error_gives_its_norm_in_mm():
    n = 500
    q = np.random.default_rng(0).normal(size=(n, 3)) * 0.01
    p = q + np.array([0.003, 0.004, 0.0])  # ||e|| = 5 mm at every sample
    m = trial_metrics(_samples(n, p=p, q=q), dt=DT)
    assert m.rms_mm == pytest.approx(5.0, rel=1e-12)
    assert m.duration_s == pytest.approx(n * DT)
    assert m.n_used == n


def test_rms_of_a_sine_over_whole_periods_is_amplitude_over_root_two():
    # e_x(t) = A sin(2 pi t / P); the rectangle rule is exact over whole periods of a uniform grid
    n, period_samples, a = 4000, 400, 0.002
    t = np.arange(n)
    p = np.zeros((n, 3))
    p[:, 0] = a * np.sin(2 * np.pi * t / period_samples)
    m = trial_metrics(_samples(n, p=p), dt=DT)
    assert m.rms_mm == pytest.approx(a / math.sqrt(2) * 1e3, rel=1e-9)


def test_force_exactly_opposing_motion():
    n, speed, force = 2000, 0.1, 2.0  # 0.1 m/s along +x, 2 N along -x: -F.v = 0.2 W at every sample
    v = np.tile([speed, 0.0, 0.0], (n, 1))
    f = np.tile([-force, 0.0, 0.0], (n, 1))
    m = trial_metrics(_samples(n, v=v, f=f), dt=DT)
    T = n * DT
    assert m.conflict_J == pytest.approx(force * speed * T)  # 0.2 W x 2 s = 0.4 J
    assert m.assist_Ns == pytest.approx(force * T)  # 2 N x 2 s = 4 N s
    assert m.nfi == pytest.approx(speed)  # 0.4 / 4 = 0.1 (m/s)


def test_force_along_or_across_motion_is_no_conflict():
    n = 100
    v = np.tile([0.1, 0.0, 0.0], (n, 1))
    f = np.where(np.arange(n)[:, None] % 2 == 0, [[3.0, 0.0, 0.0]], [[0.0, 4.0, 0.0]])  # aiding, then orthogonal
    m = trial_metrics(_samples(n, v=v, f=f), dt=DT)
    assert m.conflict_J == 0.0
    assert m.assist_Ns == pytest.approx((50 * 3.0 + 50 * 4.0) * DT)
    assert m.nfi == 0.0


def test_only_the_opposing_part_counts():
    # half the samples oppose (F.v = -1 W), half aid (F.v = +1 W): conflict = n/2 * 1 W * dt, not 0
    n = 200
    v = np.tile([0.0, 0.0, 0.5], (n, 1))
    f = np.where(np.arange(n)[:, None] < n // 2, [[0.0, 0.0, -2.0]], [[0.0, 0.0, 2.0]])
    m = trial_metrics(_samples(n, v=v, f=f), dt=DT)
    assert m.conflict_J == pytest.approx(n / 2 * 1.0 * DT)
    assert m.nfi == pytest.approx((n / 2 * DT) / (n * 2.0 * DT))


def test_no_force_gives_zero_energies_and_nan_nfi():
    n = 300
    v = np.random.default_rng(1).normal(size=(n, 3))
    m = trial_metrics(_samples(n, v=v), dt=DT)
    assert m.conflict_J == 0.0 and m.assist_Ns == 0.0
    assert math.isnan(m.nfi)


def test_fade_exclusion_drops_exactly_the_fading_samples():
    n, k = 1000, 100
    p = np.zeros((n, 3))
    p[:k, 1] = 0.05  # 50 mm error inside the fade-in
    p[-k:, 1] = -0.05  # and inside the fade-out
    p[k:-k, 1] = 0.002  # 2 mm in between
    flags = np.zeros(n, np.uint8)
    flags[:k] |= FLAG_FADING
    flags[-k:] |= FLAG_FADING
    flags[k:-k] |= FLAG_CLIPPED  # other bits do not exclude
    v = np.tile([0.1, 0, 0], (n, 1))
    f = np.tile([-1.0, 0, 0], (n, 1))
    s = _samples(n, p=p, v=v, f=f, flags=flags)
    whole = trial_metrics(s, dt=DT)
    core = trial_metrics(s, dt=DT, exclude_fades=True)
    assert whole.rms_mm == pytest.approx(math.sqrt((2 * k * 50.0**2 + (n - 2 * k) * 2.0**2) / n))
    assert core.rms_mm == pytest.approx(2.0)
    assert core.n_fading_excluded == 2 * k and core.n_used == n - 2 * k
    assert core.duration_s == pytest.approx((n - 2 * k) * DT)
    assert core.conflict_J == pytest.approx(0.1 * (n - 2 * k) * DT)
    assert whole.conflict_J == pytest.approx(0.1 * n * DT)


def test_nonfinite_samples_are_dropped_and_counted():
    n = 10
    p = np.zeros((n, 3))
    p[:, 0] = 0.001
    p[-1] = np.nan  # an aborted trial's last sample
    m = trial_metrics(_samples(n, p=p), dt=DT)
    assert m.n_nonfinite == 1 and m.n_used == n - 1
    assert m.rms_mm == pytest.approx(1.0)


def test_bad_samples_name_the_field():
    s = _samples(5)
    del s["force"]
    with pytest.raises(InputError, match="force"):
        trial_metrics(s, dt=DT)
    s = _samples(5)
    s["target"] = np.zeros((4, 3))
    with pytest.raises(InputError, match="target"):
        trial_metrics(s, dt=DT)
    with pytest.raises(InputError, match="dt"):
        trial_metrics(_samples(5), dt=0.0)


def test_balanced_score_by_hand():
    rms = [1.0, 2.0, 3.0]
    conflict = [0.0, 10.0, 5.0]
    # p = [0, 1/2, 1], f = [0, 1, 1/2]; score = 1/2(1-p) + 1/2(1-f)
    expected = [0.5 * 1 + 0.5 * 1, 0.5 * 0.5 + 0.5 * 0, 0.5 * 0 + 0.5 * 0.5]
    np.testing.assert_allclose(balanced_scores(rms, conflict), expected)


def test_balanced_score_degenerate_and_nan():
    assert balanced_scores([4.2], [0.3])[0] == 1.0  # a single trial is at both minima
    np.testing.assert_allclose(balanced_scores([2.0, 2.0], [0.0, 1.0]), [1.0, 0.5])  # RMS max == min -> p = 0
    out = balanced_scores([1.0, np.nan, 3.0], [1.0, 1.0, 0.0])
    assert math.isnan(out[1])
    np.testing.assert_allclose(out[[0, 2]], [0.5, 0.5])  # the NaN trial is not in the min/max
    np.testing.assert_allclose(minmax_normalise([3.0, 1.0, 2.0]), [1.0, 0.0, 0.5])
    with pytest.raises(InputError):
        balanced_scores([1.0, 2.0], [1.0])
