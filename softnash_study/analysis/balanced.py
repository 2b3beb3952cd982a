"""Closed forms for balanced, complete within-subject data (numpy + scipy only).

``softnash power`` analyses thousands of simulated studies; a statsmodels fit per study
and metric would dominate its run time.  When every participant has the same number
``r`` of finite trials in every mode, the paper's tests have exact closed forms:

* :func:`mixed_contrasts`: the REML fit of ``y ~ C(mode, Treatment(ref)) + (1 | participant)``;
* :func:`tost_p`: the two one-sided tests (TOST) of equivalence within a margin;
* :func:`wilson_interval`: the score interval of a power estimate.

The RM-ANOVA on the cell means is :func:`softnash_study.analysis.stats.rm_anova` and the paired
t tests are :func:`softnash_study.analysis.posthoc.paired_tests` (both closed forms already);
Holm is :func:`softnash_study.analysis.stats.holm`.

Balanced random-intercept model
-------------------------------
Data ``y[i, j, t]``: participant ``i = 1..n``, mode ``j = 1..k``, replicate ``t = 1..r``,
``N = n k r``; model ``y = mu_j + u_i + e`` with ``u_i ~ N(0, s2_u)``, ``e ~ N(0, s2_e)``.
With subject means ``m_i``, mode means ``m_j`` and grand mean ``m``::

    SS_subj = k r sum_i (m_i - m)^2                  df_s = n - 1
    SS_res  = sum_ijt (y_ijt - m_i - m_j + m)^2      df_e = N - n - k + 1

The REML log-likelihood separates into the subject stratum (expected mean square
``l_1 = s2_e + k r s2_u``) and the residual stratum (``s2_e``)::

    -2 l_REML = df_s log l_1 + SS_subj / l_1 + df_e log s2_e + SS_res / s2_e + const

so ``s2_e = SS_res / df_e`` and ``l_1 = SS_subj / df_s`` when ``l_1 >= s2_e``; otherwise
the optimum is on the boundary ``s2_u = 0``, ``s2_e = (SS_subj + SS_res) / (df_s + df_e)``.
The design is orthogonal, so the GLS estimates are the mode means and each contrast
``d_j = m_j - m_ref`` has ``Var(d_j) = 2 s2_e / (n r)`` (the intercept cancels);
``z = d / se``, ``p = 2 Phi(-|z|)`` (a Wald test, as ``softnash analyze`` reports).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import special

_SQRT2 = np.sqrt(2.0)


def _norm_sf(z):
    """``1 - Phi(z)`` (upper normal tail), accurate in the tails."""
    return 0.5 * special.erfc(np.asarray(z, dtype=float) / _SQRT2)


class Contrasts(NamedTuple):
    """Each non-reference mode minus the reference (arrays over those modes, in the given order)."""

    estimate: np.ndarray  #: d_j = mean_j - mean_ref, in the metric's unit
    se: np.ndarray
    stat: np.ndarray  #: z
    p: np.ndarray  #: two-sided
    df: np.ndarray  #: degrees of freedom (inf for a z test)


class BalancedMixed(NamedTuple):
    contrasts: Contrasts
    var_participant: float  #: s2_u (0 on the boundary)
    var_residual: float  #: s2_e
    boundary: bool  #: the REML optimum has s2_u = 0


def is_balanced(y: np.ndarray) -> bool:
    """True when ``y`` (n, k, r) is a complete table of finite values with n >= 2, k >= 2."""
    y = np.asarray(y, dtype=float)
    return y.ndim == 3 and y.shape[0] >= 2 and y.shape[1] >= 2 and y.shape[2] >= 1 and bool(np.isfinite(y).all())


def mixed_contrasts(y, ref: int = 0) -> BalancedMixed:
    """Closed-form REML random-intercept fit of a balanced table ``y`` (n, k, r); contrasts against mode ``ref``.

    See the module docstring for the equations.  The contrasts are returned for the
    modes ``j != ref`` in increasing ``j``.
    """
    y = np.asarray(y, dtype=float)
    n, k, r = y.shape
    N = n * k * r
    m = y.mean()
    m_i = y.mean(axis=(1, 2))
    m_j = y.mean(axis=(0, 2))
    ss_subj = k * r * float(((m_i - m) ** 2).sum())
    resid = y - m_i[:, None, None] - m_j[None, :, None] + m
    ss_res = float((resid ** 2).sum())
    df_s, df_e = n - 1, N - n - k + 1
    s2_e = ss_res / df_e
    l1 = ss_subj / df_s
    boundary = l1 < s2_e
    if boundary:
        s2_e = (ss_subj + ss_res) / (df_s + df_e)
        s2_u = 0.0
    else:
        s2_u = (l1 - s2_e) / (k * r)
    others = [j for j in range(k) if j != ref]
    d = m_j[others] - m_j[ref]
    se = np.full(d.shape, np.sqrt(2.0 * s2_e / (n * r)))
    with np.errstate(divide="ignore", invalid="ignore"):
        z = d / se
    p = 2.0 * _norm_sf(np.abs(z))
    return BalancedMixed(Contrasts(d, se, z, p, np.full(d.shape, np.inf)), float(s2_u), float(s2_e), bool(boundary))


def tost_p(estimate, se, df, margin):
    """p-value of the two one-sided tests of ``-margin < delta < margin``.

    ``p = max(P(T > (d + M) / se), P(T < (d - M) / se))`` with ``T`` Student-t on ``df``
    degrees of freedom (normal for ``df = inf``); small p: the difference lies within the margin.
    """
    from scipy import stats as st

    d = np.asarray(estimate, dtype=float)
    s = np.asarray(se, dtype=float)
    dfa = np.broadcast_to(np.asarray(df, dtype=float), d.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = (d + margin) / s
        hi = (d - margin) / s
    p_lo = np.where(np.isinf(dfa), _norm_sf(lo), st.t.sf(lo, np.where(np.isinf(dfa), 1.0, dfa)))
    p_hi = np.where(np.isinf(dfa), _norm_sf(-hi), st.t.cdf(hi, np.where(np.isinf(dfa), 1.0, dfa)))
    return np.maximum(p_lo, p_hi)


def wilson_interval(successes: int, trials: int, *, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for the default ``z``).

    ::

        c = (p + z^2 / 2m) / (1 + z^2 / m),  h = z / (1 + z^2 / m) sqrt(p (1 - p) / m + z^2 / 4m^2)

    with ``p = successes / trials``; ``(c - h, c + h)``.  NaN for ``trials == 0``.  At ``p = 0`` the lower
    bound is exactly 0 and at ``p = 1`` the upper bound exactly 1 (``c = h`` and ``c + h = 1`` there; in floating
    point they came out ~1e-16 inside, so the interval missed its own estimate).
    """
    if trials <= 0:
        return float("nan"), float("nan")
    p = successes / trials
    z2 = z * z
    den = 1.0 + z2 / trials
    c = (p + z2 / (2 * trials)) / den
    h = z / den * np.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials))
    lo = 0.0 if successes <= 0 else max(0.0, min(p, c - h))
    hi = 1.0 if successes >= trials else min(1.0, max(p, c + h))
    return float(lo), float(hi)
