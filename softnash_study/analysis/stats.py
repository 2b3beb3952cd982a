"""Pure statistics used by :mod:`softnash_study.analysis.analyze` (numpy + scipy only).

* :func:`rm_anova`: one-way repeated-measures ANOVA from sums of squares, with the
  Greenhouse-Geisser epsilon and corrected p.
* :func:`holm`: Holm's step-down adjustment of a family of p-values.
* :func:`mean_ci`: mean with a two-sided Student-t confidence interval.
* :func:`cronbach_alpha`: internal consistency of a set of items.

Every function returns NaN fields and a ``note`` (or raises nothing) when the data
cannot support the statistic, so that a report can say why instead of failing.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
from scipy import stats as _st

from softnash_study.errors import InputError


class RMAnova(NamedTuple):
    """Result of :func:`rm_anova` (conditions = modes, subjects = participants)."""

    F: float
    df_num: float  #: k - 1
    df_den: float  #: (n - 1)(k - 1)
    p: float
    eps_gg: float  #: Greenhouse-Geisser epsilon, in [1/(k-1), 1]
    p_gg: float  #: p with both df multiplied by eps_gg
    n_subjects: int
    n_conditions: int
    ss_conditions: float
    ss_subjects: float
    ss_error: float
    ss_total: float
    note: str = ""

    def as_dict(self) -> dict:
        return {k: _jsonable(v) for k, v in self._asdict().items()}


def _jsonable(v):
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def greenhouse_geisser_epsilon(data: np.ndarray) -> float:
    """Greenhouse-Geisser epsilon of an ``n x k`` subjects-by-conditions table.

    With ``S`` the ``k x k`` sample covariance of the conditions and ``M`` a
    ``k x (k-1)`` matrix of orthonormal contrasts (columns orthogonal to 1)::

        Sigma = M' S M,       eps = tr(Sigma)^2 / ((k - 1) tr(Sigma^2))

    (the eigenvalue form of Box's epsilon: ``(sum l_i)^2 / ((k-1) sum l_i^2)``).
    NaN when ``Sigma`` is zero (no within-subject variance).
    """
    x = np.asarray(data, dtype=float)
    n, k = x.shape
    if k < 2 or n < 2:
        return float("nan")
    s = np.cov(x, rowvar=False, ddof=1)
    # orthonormal basis of the contrasts: the last k-1 columns of a QR of [1, I]
    qmat, _ = np.linalg.qr(np.column_stack([np.ones(k), np.eye(k)[:, : k - 1]]))
    m = qmat[:, 1:]
    sig = m.T @ s @ m
    tr = np.trace(sig)
    tr2 = np.trace(sig @ sig)
    if not tr2 > 0:
        return float("nan")
    return float(min(1.0, tr * tr / ((k - 1) * tr2)))


def rm_anova(data) -> RMAnova:
    """One-way repeated-measures ANOVA of an ``n x k`` table (rows: subjects, columns: conditions).

    With grand mean ``m``, condition means ``m_j`` and subject means ``m_i``::

        SS_total = sum_ij (x_ij - m)^2
        SS_cond  = n sum_j (m_j - m)^2          df_num = k - 1
        SS_subj  = k sum_i (m_i - m)^2
        SS_error = SS_total - SS_cond - SS_subj df_den = (n - 1)(k - 1)
        F = (SS_cond / df_num) / (SS_error / df_den),   p = P(F_{df_num, df_den} > F)

    ``p_gg`` is the same tail probability with both degrees of freedom multiplied by
    :func:`greenhouse_geisser_epsilon`.  Assumptions: complete table (one value per
    subject and condition), normal residuals; sphericity for ``p`` (``p_gg`` relaxes it).

    Returns NaN statistics with a ``note`` when ``n < 2`` or ``k < 2``, when a value is
    not finite, or when there is no residual variance (``SS_error == 0``).
    """
    x = np.asarray(data, dtype=float)
    if x.ndim != 2:
        raise InputError(f"rm_anova: expected a 2-D subjects x conditions table but found shape {x.shape}")
    n, k = x.shape
    nan = float("nan")
    df_num, df_den = float(k - 1), float((n - 1) * (k - 1))

    def empty(note: str, **ss) -> RMAnova:
        return RMAnova(nan, df_num, df_den, nan, nan, nan, n, k, ss.get("c", nan), ss.get("s", nan),
                       ss.get("e", nan), ss.get("t", nan), note)

    if n < 2 or k < 2:
        return empty(f"too few for a repeated-measures ANOVA: {n} participant(s) with complete data, {k} mode(s)"
                     " (need >= 2 of each)")
    if not np.isfinite(x).all():
        return empty("the table has non-finite values")
    m = x.mean()
    ss_t = float(((x - m) ** 2).sum())
    ss_c = float(n * ((x.mean(axis=0) - m) ** 2).sum())
    ss_s = float(k * ((x.mean(axis=1) - m) ** 2).sum())
    ss_e = max(0.0, ss_t - ss_c - ss_s)
    if ss_e <= 1e-12 * max(ss_t, 1e-300):
        return empty("no residual variance (every participant differs between modes by the same amounts); F undefined",
                     c=ss_c, s=ss_s, e=ss_e, t=ss_t)
    F = (ss_c / df_num) / (ss_e / df_den)
    p = float(_st.f.sf(F, df_num, df_den))
    eps = greenhouse_geisser_epsilon(x)
    p_gg = float(_st.f.sf(F, eps * df_num, eps * df_den)) if np.isfinite(eps) else nan
    return RMAnova(float(F), df_num, df_den, p, eps, p_gg, n, k, ss_c, ss_s, ss_e, ss_t, "")


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm's step-down adjusted p-values (family-wise error control).

    Sort the ``m`` finite p-values ascending, ``p_(1) <= ... <= p_(m)``; then::

        p~_(i) = max_{j <= i} min(1, (m - j + 1) p_(j))

    and return them in the input order.  NaN entries stay NaN and do not count in ``m``.
    """
    p = np.asarray(pvalues, dtype=float).ravel()
    out = np.full(p.shape, np.nan)
    idx = np.flatnonzero(np.isfinite(p))
    m = idx.size
    if m == 0:
        return out
    order = idx[np.argsort(p[idx], kind="stable")]
    scaled = np.minimum(1.0, (m - np.arange(m)) * p[order])
    out[order] = np.maximum.accumulate(scaled)
    return out


class MeanCI(NamedTuple):
    n: int
    mean: float
    sd: float
    se: float
    lo: float  #: mean - t_{1-a/2, n-1} se
    hi: float
    level: float

    def as_dict(self) -> dict:
        return {k: _jsonable(v) for k, v in self._asdict().items()}


def mean_ci(values, *, level: float = 0.95) -> MeanCI:
    """Mean and two-sided t confidence interval of the finite values.

    ``mean +- t_{(1+level)/2, n-1} * sd / sqrt(n)``, ``sd`` with ``ddof=1``.  The
    interval is NaN for ``n < 2`` (the mean alone is given for ``n == 1``).
    """
    if not 0 < level < 1:
        raise InputError(f"level: must lie in (0, 1), got {level}")
    x = np.asarray(values, dtype=float).ravel()
    x = x[np.isfinite(x)]
    n = int(x.size)
    nan = float("nan")
    if n == 0:
        return MeanCI(0, nan, nan, nan, nan, nan, level)
    mean = float(x.mean())
    if n == 1:
        return MeanCI(1, mean, nan, nan, nan, nan, level)
    sd = float(x.std(ddof=1))
    se = sd / np.sqrt(n)
    h = float(_st.t.ppf(0.5 + level / 2, n - 1)) * se
    return MeanCI(n, mean, sd, float(se), mean - h, mean + h, level)


def cronbach_alpha(items) -> float:
    """Cronbach's alpha of an ``n_obs x k_items`` table (items already reverse-scored).

    ::

        alpha = k / (k - 1) * (1 - sum_j var(x_j) / var(sum_j x_j))

    variances with ``ddof=1``.  Rows with a non-finite value are dropped.  NaN for
    fewer than 2 rows or 2 items, or when the total score does not vary.
    """
    x = np.asarray(items, dtype=float)
    if x.ndim != 2:
        raise InputError(f"cronbach_alpha: expected a 2-D observations x items table but found shape {x.shape}")
    x = x[np.isfinite(x).all(axis=1)]
    n, k = x.shape
    if n < 2 or k < 2:
        return float("nan")
    var_items = x.var(axis=0, ddof=1).sum()
    var_total = x.sum(axis=1).var(ddof=1)
    if not var_total > 0:
        return float("nan")
    return float(k / (k - 1) * (1.0 - var_items / var_total))


def reverse_items(values, reverse, *, low: float, high: float) -> np.ndarray:
    """Reverse-score the flagged item columns: ``x -> low + high - x``.

    ``values`` is ``n_obs x k_items``; ``reverse`` a length-k boolean sequence.
    (Cronbach's alpha is unchanged by the additive constant, only the sign matters.)
    """
    x = np.asarray(values, dtype=float).copy()
    r = np.asarray(reverse, dtype=bool)
    if x.ndim != 2 or r.shape != (x.shape[1],):
        raise InputError(f"reverse_items: expected {x.shape[-1]} reversal flags but found {r.size}")
    x[:, r] = low + high - x[:, r]
    return x
