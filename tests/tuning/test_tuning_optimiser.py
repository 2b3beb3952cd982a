"""The tau optimiser: deterministic, rebuilt from a stored history, finds a known optimum, EI is EI."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softnash_study.config.tuning import Tuning
from softnash_study.errors import InputError
from softnash_study.tuning import objective, optimiser


def _tuning(**over) -> Tuning:
    data = {"parameter": {"range": [0.1, 10.0], "log_scale": True, "grid_points": 201}, "tuning_trials": 10,
            "objective": {"rms_mm": {"weight": 1.0, "scale": 1.0}}, "seed": 3,
            "acquisition": {"initial_trials": 3, "restarts": 2}}
    data.update(over)
    return Tuning.model_validate(data)


def _cost(tau: float, rng=None) -> float:
    """A smooth cost with its minimum at tau = 2.5 (log-quadratic), optionally noisy."""
    c = (math.log(tau) - math.log(2.5)) ** 2 + 1.0
    return c + (0.02 * rng.standard_normal() if rng is not None else 0.0)


def _run(t: Tuning, who: str, n: int, noise_seed=None):
    rng = None if noise_seed is None else np.random.default_rng(noise_seed)
    taus, ys, choices = [], [], []
    for _ in range(n):
        c = optimiser.choose_next(t, who, taus, ys)
        choices.append(c)
        taus.append(c.tau)
        ys.append(_cost(c.tau, rng))
    return taus, ys, choices


def test_same_seed_and_history_give_the_same_choices():
    t = _tuning()
    a = _run(t, "P01", 8, noise_seed=1)
    b = _run(t, "P01", 8, noise_seed=1)
    assert [c.tau for c in a[2]] == [c.tau for c in b[2]]
    np.testing.assert_array_equal([c.acquisition for c in a[2]], [c.acquisition for c in b[2]])


def test_rebuilding_from_the_stored_history_reproduces_every_choice():
    """A resumed session recomputes choice k from trials 0..k-1 only: it must equal the original."""
    t = _tuning()
    taus, ys, choices = _run(t, "P07", 8, noise_seed=2)
    for k in range(len(taus)):
        again = optimiser.choose_next(t, "P07", list(taus[:k]), list(ys[:k]))
        assert again.tau == choices[k].tau
        assert (math.isnan(again.mean) and math.isnan(choices[k].mean)) or again.mean == choices[k].mean


def test_initial_points_are_distinct_grid_points_in_range():
    t = _tuning(acquisition={"initial_trials": 5})
    grid = optimiser.tau_grid(t)
    pts = [optimiser.initial_point(t, k) for k in range(5)]
    assert len(set(pts)) == 5 and all(p in grid for p in pts)
    assert pts[0] == pytest.approx(math.sqrt(0.1 * 10.0), rel=0.03)  # the log-scale middle


def test_log_grid_is_geometric_and_linear_grid_is_even():
    g = optimiser.tau_grid(_tuning())
    np.testing.assert_allclose(g[1:] / g[:-1], (g[1] / g[0]))
    lin = optimiser.tau_grid(_tuning(parameter={"range": [0.0, 8.0], "grid_points": 81}))
    np.testing.assert_allclose(np.diff(lin), 0.1)


@pytest.mark.parametrize("method", ["ei", "ucb"])
def test_finds_a_known_optimum_in_ten_trials(method):
    t = _tuning(acquisition={"method": method, "initial_trials": 3, "restarts": 2})
    taus, ys, _ = _run(t, "P02", 10)
    rec = optimiser.recommend(t, "P02", taus, ys)
    assert abs(math.log(rec.tau) - math.log(2.5)) < math.log(1.3), rec
    assert rec.tau_low <= rec.tau <= rec.tau_high
    assert rec.mean == pytest.approx(1.0, abs=0.05)


def test_expected_improvement_matches_monte_carlo():
    """EI(x) = E[max(y* - xi - Y, 0)] for Y ~ N(mu, s^2)."""
    t = _tuning(acquisition={"method": "ei", "xi": 0.05, "initial_trials": 3})
    mu, s, best = np.array([0.3, -0.2, 0.0]), np.array([0.5, 0.1, 1.0]), 0.1
    ei = optimiser.acquisition(t, mu, s, best)
    rng = np.random.default_rng(0)
    y = mu[:, None] + s[:, None] * rng.standard_normal((3, 400_000))
    mc = np.maximum(best - 0.05 - y, 0).mean(axis=1)
    np.testing.assert_allclose(ei, mc, rtol=0.02, atol=1e-4)


def test_history_errors_are_one_line():
    t = _tuning()
    with pytest.raises(InputError, match="not finite"):
        optimiser.choose_next(t, "P", [1.0, 2.0, 3.0], [1.0, float("nan"), 2.0])
    with pytest.raises(InputError, match="2 taus but 1"):
        optimiser.choose_next(t, "P", [1.0, 2.0], [1.0])


def test_objective_is_the_weighted_normalised_sum():
    t = _tuning(objective={"rms_mm": {"weight": 1.0, "normalise": "baseline"},
                           "conflict_J": {"weight": 2.0, "scale": 0.5},
                           "soas": {"weight": -1.0, "scale": 7.0}}, baseline_trials=2)
    rows = [{"rms_mm": 4.0, "conflict_J": 0.1, "soas": 5.0}, {"rms_mm": 6.0, "conflict_J": 0.2, "soas": 3.0},
            {"rms_mm": 2.0, "conflict_J": 0.0, "soas": 7.0}]
    j = objective.costs(t, rows)
    want = [r["rms_mm"] / 5.0 + 2.0 * r["conflict_J"] / 0.5 - r["soas"] / 7.0 for r in rows]
    np.testing.assert_allclose(j, want)
    with pytest.raises(InputError, match="tuning trial 1: soas"):
        objective.costs(t, [rows[0], {"rms_mm": 1.0, "conflict_J": 0.0}])
