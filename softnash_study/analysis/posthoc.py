"""Sphericity and paired post hoc tests for the one-way repeated-measures design (numpy + scipy).

* :func:`sphericity`: Mauchly's test, the Greenhouse-Geisser and Huynh-Feldt epsilons.
* :func:`paired_tests`: paired t tests of every mode against a reference, Holm, Cohen's dz.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np
from scipy import stats as _st

from softnash_study.analysis.stats import greenhouse_geisser_epsilon, holm


class Sphericity(NamedTuple):
    mauchly_W: float
    mauchly_p: float
    eps_gg: float
    eps_hf: float  #: the Huynh-Feldt estimate as computed (may exceed 1; corrections use min(1, eps_hf))
    note: str = ""


def _contrast_cov(x: np.ndarray) -> np.ndarray:
    """``Sigma = M' S M``: the covariance ``S`` of the conditions on ``k - 1`` orthonormal contrasts ``M``."""
    k = x.shape[1]
    qmat, _ = np.linalg.qr(np.column_stack([np.ones(k), np.eye(k)[:, : k - 1]]))
    m = qmat[:, 1:]
    return m.T @ np.cov(x, rowvar=False, ddof=1) @ m


def sphericity(data) -> Sphericity:
    """Mauchly's test and the GG and HF epsilons of an ``n x k`` subjects-by-conditions table.

    With ``p = k - 1``, ``Sigma`` as in :func:`_contrast_cov` and ``d = n - 1`` error df::

        W   = det(Sigma) / (tr(Sigma) / p)^p
        rho = 1 - (2p^2 + p + 2) / (6 p d),   z = -d rho log W,   f = p(p + 1)/2 - 1
        w2  = (p + 2)(p - 1)(p - 2)(2p^3 + 6p^2 + 3k + 2) / (288 (d p rho)^2)
        p_W = P(chi2_f > z) + w2 (P(chi2_{f+4} > z) - P(chi2_f > z))

    exactly as R's ``stats::mauchly.test`` and car/afex compute it (they write ``3k`` in
    ``w2`` where Anderson's second-order term has ``3p``; kept so that the p matches R).
        eps_HF = (n p eps_GG - 2) / (p (d - p eps_GG))                    (Huynh-Feldt, as car and afex)

    Mauchly's W needs ``n - 1 >= k - 1`` (else ``Sigma`` is singular: NaN and a note).
    """
    x = np.asarray(data, dtype=float)
    n, k = x.shape
    nan = float("nan")
    if n < 2 or k < 3:
        why = "two modes: sphericity holds trivially" if k == 2 else "too few participants or modes"
        return Sphericity(nan, nan, 1.0 if k == 2 else nan, 1.0 if k == 2 else nan, why)
    p, d = k - 1, n - 1
    gg = greenhouse_geisser_epsilon(x)
    hf = (n * p * gg - 2) / (p * (d - p * gg)) if math.isfinite(gg) and d > p * gg else nan
    if d < p:
        return Sphericity(nan, nan, gg, hf, f"Mauchly's test needs at least {k} participants with every mode "
                                            f"(has {n})")
    sig = _contrast_cov(x)
    tr = float(np.trace(sig))
    sign, logdet = np.linalg.slogdet(sig)
    if not (sign > 0 and tr > 0):
        return Sphericity(nan, nan, gg, hf, "the contrast covariance is singular; Mauchly's test undefined")
    logw = logdet - p * math.log(tr / p)
    rho = 1 - (2 * p * p + p + 2) / (6 * p * d)
    z = -d * rho * logw
    f = p * (p + 1) / 2 - 1
    w2 = (p + 2) * (p - 1) * (p - 2) * (2 * p**3 + 6 * p**2 + 3 * k + 2) / (288 * (d * p * rho) ** 2)
    pr1, pr2 = _st.chi2.sf(z, f), _st.chi2.sf(z, f + 4)
    return Sphericity(float(math.exp(logw)), float(pr1 + w2 * (pr2 - pr1)), gg, float(hf))


def corrected_p(F: float, df_num: float, df_den: float, eps: float) -> float:
    """``P(F_{e df_num, e df_den} > F)`` with ``e = min(1, eps)`` (NaN if eps is not finite)."""
    if not (math.isfinite(eps) and math.isfinite(F)):
        return float("nan")
    e = min(1.0, eps)
    return float(_st.f.sf(F, e * df_num, e * df_den))


def paired_tests(cells, modes: Sequence[str], reference: str) -> dict:
    """Paired t tests of each mode's cell means against ``reference`` (participants with both), Holm, dz.

    ``cells`` is a participants x modes DataFrame of cell means.  For the differences
    ``d_i = x_i,mode - x_i,reference`` of the ``n`` participants with both::

        t = mean(d) / (sd(d) / sqrt(n)),  df = n - 1,  p two-sided,  dz = mean(d) / sd(d)

    ``p_holm`` is Holm's adjustment over the modes of this metric.
    """
    out = []
    cols = list(cells.columns)
    X = cells.to_numpy(float)  # (numpy, not a DataFrame per mode: a power analysis runs this for every study)
    ref = X[:, cols.index(reference)]
    for m in modes:
        if m == reference:
            continue
        x = X[:, cols.index(m)]
        both = ~(np.isnan(x) | np.isnan(ref))  # the participants with both (dropna)
        dif = x[both] - ref[both]
        n = int(dif.size)
        row = {"mode": m, "n": n, "mean_diff": float(dif.mean()) if n else math.nan, "t": math.nan,
               "df": float(n - 1) if n else math.nan, "p": math.nan, "dz": math.nan}
        sd = float(dif.std(ddof=1)) if n >= 2 else math.nan
        if n >= 2 and sd > 1e-12 * max(float(np.abs(dif).max()), 1e-300):
            row["t"] = row["mean_diff"] / (sd / math.sqrt(n))
            row["p"] = float(2 * _st.t.sf(abs(row["t"]), n - 1))
            row["dz"] = row["mean_diff"] / sd
        out.append(row)
    for row, ph in zip(out, holm([r["p"] for r in out])):
        row["p_holm"] = float(ph)
    return {"reference": reference, "contrasts": out}
