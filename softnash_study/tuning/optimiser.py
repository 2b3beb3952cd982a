"""Bayesian optimisation of tau for one participant: a GP on the objective, acquisition on a grid.

Everything here is a pure function of the ``tuning:`` block, the participant's ID and the
history of (tau, objective) pairs, so a resumed session rebuilds the optimiser from the
trials stored in the participant's file and makes the same choices as an uninterrupted one.

Model (docs/tuning.md).  With x = tau (or log tau with ``log_scale``) mapped to [0, 1] and
the objective standardised, y = (J - mean J) / sd J, the GP prior is

    y ~ GP(0, c * Matern_5/2(x, x'; l) + sigma_n^2 delta(x, x'))

with c, l and sigma_n fitted by maximum marginal likelihood (scikit-learn's
GaussianProcessRegressor, ``restarts`` restarts seeded from the protocol seed and the
participant).  The cost J is minimised, so with posterior mean mu(x) and SD s(x):

    EI(x)  = (y* - mu - xi) Phi(z) + s phi(z),   z = (y* - mu - xi) / s,  y* = min y
    UCB(x) = -(mu - kappa s)                      (the lower confidence bound, negated)

and the next tau is the grid point with the largest acquisition (the first on ties).
The recommended tau is the grid point of the smallest posterior mean.
"""

from __future__ import annotations

import hashlib
import warnings
from typing import NamedTuple, Sequence

import numpy as np
from scipy.stats import norm

from softnash_study.config.tuning import Tuning
from softnash_study.errors import InputError

#: Posterior samples drawn for the uncertainty of the recommended tau.
RECOMMEND_SAMPLES = 400


class Choice(NamedTuple):
    """The optimiser's choice of the next trial's tau."""

    tau: float
    acquisition: float  #: acquisition at tau (NaN for the space-filling initial trials)
    mean: float  #: posterior mean of the objective J at tau (NaN before the GP is used)
    sd: float  #: posterior SD of J at tau (NaN before the GP is used)
    method: str  #: "initial", "ei" or "ucb"


class Recommendation(NamedTuple):
    """The posterior-mean optimum and its uncertainty."""

    tau: float
    mean: float  #: posterior mean of J at tau
    sd: float  #: posterior SD of J at tau
    tau_low: float  #: 2.5 % quantile of the argmin of posterior samples
    tau_high: float  #: 97.5 % quantile of the argmin of posterior samples


def participant_seed(tuning: Tuning, participant: str) -> int:
    """A 31-bit seed from the protocol's tuning seed and the participant ID (stable across runs)."""
    digest = hashlib.sha256(f"softnash-tuning:{tuning.seed}:{participant}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def tau_grid(tuning: Tuning) -> np.ndarray:
    """The fixed grid of tau on which the acquisition is maximised."""
    lo, hi = tuning.parameter.range
    n = tuning.parameter.grid_points
    return np.geomspace(lo, hi, n) if tuning.parameter.log_scale else np.linspace(lo, hi, n)


def _unit(tuning: Tuning, tau: np.ndarray) -> np.ndarray:
    """tau mapped to [0, 1] (linearly, or in log tau with log_scale)."""
    lo, hi = tuning.parameter.range
    tau = np.asarray(tau, dtype=float)
    if tuning.parameter.log_scale:
        return (np.log(tau) - np.log(lo)) / (np.log(hi) - np.log(lo))
    return (tau - lo) / (hi - lo)


def initial_point(tuning: Tuning, k: int) -> float:
    """The k-th space-filling initial tau: the van der Corput points 1/2, 1/4, 3/4, 1/8 ... on the grid."""
    u, f, i = 0.0, 0.5, k + 1
    while i:
        u += f * (i & 1)
        i >>= 1
        f /= 2
    grid = tau_grid(tuning)
    return float(grid[int(round(u * (len(grid) - 1)))])


def _fit(tuning: Tuning, participant: str, taus: Sequence[float], costs: Sequence[float]):
    """The GP fitted to the standardised costs; returns (gp, mean J, sd J)."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    y = np.asarray(costs, dtype=float)
    mu, sd = float(y.mean()), float(y.std())
    sd = sd if sd > 0 else 1.0
    kernel = (ConstantKernel(1.0, (1e-2, 1e2)) * Matern(length_scale=0.3, length_scale_bounds=(0.05, 3.0), nu=2.5)
              + WhiteKernel(0.1, (1e-4, 1.0)))
    gp = GaussianProcessRegressor(kernel=kernel, normalize_y=False, n_restarts_optimizer=tuning.acquisition.restarts,
                                  random_state=participant_seed(tuning, participant))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ConvergenceWarning at a hyperparameter bound is expected, not an error
        gp.fit(_unit(tuning, np.asarray(taus, dtype=float))[:, None], (y - mu) / sd)
    return gp, mu, sd


def _check_history(taus: Sequence[float], costs: Sequence[float]) -> None:
    if len(taus) != len(costs):
        raise InputError(f"tuning history: {len(taus)} taus but {len(costs)} objective values")
    if not np.all(np.isfinite(np.asarray(costs, dtype=float))):
        raise InputError("tuning history: an objective value is not finite")


def acquisition(tuning: Tuning, mean: np.ndarray, sd: np.ndarray, best: float) -> np.ndarray:
    """The acquisition on standardised posterior mean/SD (larger is better; see the module docstring)."""
    a = tuning.acquisition
    if a.method == "ucb":
        return -(mean - a.kappa * sd)
    s = np.maximum(sd, 1e-12)
    improvement = best - mean - a.xi
    z = improvement / s
    return improvement * norm.cdf(z) + s * norm.pdf(z)


def choose_next(tuning: Tuning, participant: str, taus: Sequence[float], costs: Sequence[float]) -> Choice:
    """The next tuning trial's tau from the participant's history (taus[i] gave cost costs[i])."""
    _check_history(taus, costs)
    k = len(taus)
    if k < tuning.acquisition.initial_trials:
        nan = float("nan")
        return Choice(initial_point(tuning, k), nan, nan, nan, "initial")
    gp, mu, sd = _fit(tuning, participant, taus, costs)
    grid = tau_grid(tuning)
    m, s = gp.predict(_unit(tuning, grid)[:, None], return_std=True)
    best = float(np.min((np.asarray(costs, dtype=float) - mu) / sd))
    acq = acquisition(tuning, m, s, best)
    i = int(np.argmax(acq))
    return Choice(float(grid[i]), float(acq[i]), float(mu + sd * m[i]), float(sd * s[i]), tuning.acquisition.method)


def recommend(tuning: Tuning, participant: str, taus: Sequence[float], costs: Sequence[float]) -> Recommendation:
    """The posterior-mean optimum on the grid and the 95 % range of the optimum over posterior samples."""
    _check_history(taus, costs)
    if len(taus) < 2:
        raise InputError(f"tuning history: a recommendation needs at least 2 trials, got {len(taus)}")
    gp, mu, sd = _fit(tuning, participant, taus, costs)
    grid = tau_grid(tuning)
    x = _unit(tuning, grid)[:, None]
    m, s = gp.predict(x, return_std=True)
    i = int(np.argmin(m))
    # Thin the grid for the joint samples (their covariance is n x n).
    sub = np.unique(np.linspace(0, len(grid) - 1, min(len(grid), 101)).round().astype(int))
    draws = gp.sample_y(x[sub], n_samples=RECOMMEND_SAMPLES, random_state=participant_seed(tuning, participant))
    argmins = grid[sub][np.argmin(draws, axis=0)]
    lo, hi = np.quantile(argmins, [0.025, 0.975])
    return Recommendation(float(grid[i]), float(mu + sd * m[i]), float(sd * s[i]), float(lo), float(hi))


def posterior(tuning: Tuning, participant: str, taus: Sequence[float], costs: Sequence[float]):
    """The GP posterior of the objective J on the tau grid: (grid, mean of J, SD of J) (the figures)."""
    _check_history(taus, costs)
    if len(taus) < 2:
        raise InputError(f"tuning history: a posterior needs at least 2 trials, got {len(taus)}")
    gp, mu, sd = _fit(tuning, participant, taus, costs)
    grid = tau_grid(tuning)
    m, s = gp.predict(_unit(tuning, grid)[:, None], return_std=True)
    return grid, mu + sd * m, sd * s
