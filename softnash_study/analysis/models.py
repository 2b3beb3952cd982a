"""The linear mixed model of ``softnash analyze``: REML fit, Wald z and Satterthwaite t tests.

Model (one metric, trial-level values ``y`` of participant ``i`` in mode ``j``)::

    y = X beta + Z b + e,   b ~ N(0, s2_b I_groups),   e ~ N(0, s2_e I_n)
    V = Var(y) = s2_b Z Z' + s2_e I                       (random intercept per participant)

``X`` is treatment-coded against the reference mode, so ``beta_0`` is the reference
mode's mean and ``beta_j`` the difference of mode ``j`` from it.  statsmodels'
``MixedLM`` is fitted by REML with every optimiser it offers for this model
(:data:`OPTIMIZERS`) and the fit with the highest REML log-likelihood is kept; its
variance components give, in closed form (symbols as in the code)::

    C = (X' V^-1 X)^-1                       covariance of beta_hat; se_j = sqrt(C_jj)
    P = V^-1 - V^-1 X C X' V^-1
    dl/dth_r       = -1/2 tr(P V_r) + 1/2 y'P V_r P y           (V_b = Z Z', V_e = I)
    d2l/dth_r dth_s = 1/2 tr(P V_r P V_s) - y'P V_r P V_s P y   (observed REML Hessian)
    A = (-d2l/dth2)^-1                        asymptotic covariance of th_hat = (s2_b, s2_e)
    g_r = dC_jj/dth_r = [C X'V^-1 V_r V^-1 X C]_jj
    df_j = 2 C_jj^2 / (g' A g)                Satterthwaite (as lmerTest), t_j = beta_j / se_j

The df are invariant to the parametrisation of the variance components at the
optimum, so they equal lmerTest's, which differentiates in (theta, sigma).  Dense
``n x n`` matrices: meant for studies of up to a few thousand trials.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
from scipy import stats as _st

from softnash_study.analysis.stats import holm

#: the optimisers of statsmodels' MixedLM.fit that work for this model, all tried
OPTIMIZERS = ("lbfgs", "bfgs", "cg", "powell", "nm")
#: relative range below which a metric counts as constant (float rounding of scripted answers)
CONSTANT_RTOL = 1e-9


def is_constant(y) -> bool:
    """True if ``max(y) - min(y) <= CONSTANT_RTOL * max|y|`` (or no finite value): no test can use it."""
    y = np.asarray(y, float)
    y = y[np.isfinite(y)]
    if y.size == 0:
        return True
    return bool(np.ptp(y) <= CONSTANT_RTOL * np.max(np.abs(y)))


def design(modes_of_rows, participants_of_rows, modes: list[str], reference: str):
    """Treatment-coded ``X`` (intercept, then one column per non-reference mode) and the group indicator ``Z``."""
    m = np.asarray(modes_of_rows, dtype=object)
    others = [x for x in modes if x != reference]
    X = np.column_stack([np.ones(len(m))] + [(m == x).astype(float) for x in others])
    groups, g = np.unique(np.asarray(participants_of_rows, dtype=object).astype(str), return_inverse=True)
    Z = np.zeros((len(m), len(groups)))
    Z[np.arange(len(m)), g] = 1.0
    return X, Z, others


def reml_terms(X: np.ndarray, Z: np.ndarray, y: np.ndarray, s2_b: float, s2_e: float) -> dict[str, Any]:
    """REML log-likelihood, its gradient and observed Hessian in (s2_b, s2_e), beta_hat and C (module docstring)."""
    n, p = X.shape
    ZZ = Z @ Z.T
    V = s2_b * ZZ + s2_e * np.eye(n)
    Vi = np.linalg.inv(V)
    XtVi = X.T @ Vi
    C = np.linalg.inv(XtVi @ X)
    beta = C @ (XtVi @ y)
    P = Vi - XtVi.T @ C @ XtVi
    Vr = (ZZ, np.eye(n))
    Py = P @ y
    PV = [P @ v for v in Vr]
    grad = np.array([-0.5 * np.trace(PV[r]) + 0.5 * Py @ Vr[r] @ Py for r in range(2)])
    hess = np.array([[0.5 * np.trace(PV[r] @ PV[s]) - Py @ Vr[r] @ PV[s] @ Py for s in range(2)] for r in range(2)])
    # l_R = -1/2 [(n - p) log 2 pi + log|V| + log|X'V^-1 X| + y'P y]
    loglik = -0.5 * ((n - p) * math.log(2 * math.pi) + np.linalg.slogdet(V)[1] - np.linalg.slogdet(C)[1] + y @ Py)
    return {"loglik": float(loglik), "grad": grad, "hess": hess, "beta": beta, "cov": C, "W": Vi @ X @ C, "Vr": Vr}


def satterthwaite(terms: dict[str, Any]) -> np.ndarray:
    """Satterthwaite df of each fixed effect from :func:`reml_terms` at the REML optimum."""
    A = np.linalg.inv(-terms["hess"])  # asymptotic covariance of (s2_b, s2_e)
    W = terms["W"]
    grads = np.array([np.einsum("ij,ij->j", W, v @ W) for v in terms["Vr"]])  # dC_jj/dth_r, 2 x p
    denom = np.einsum("rj,rs,sj->j", grads, A, grads)
    var = np.diag(terms["cov"])
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(denom > 0, 2.0 * var**2 / denom, np.nan)


def newton_polish(X, Z, y, s2_b: float, s2_e: float, *, steps: int = 4) -> tuple[dict[str, Any], float, float, int]:
    """Newton steps on the REML log-likelihood from an optimiser's optimum, kept only while they raise it."""
    terms = reml_terms(X, Z, y, s2_b, s2_e)
    taken = 0
    for _ in range(steps):
        try:
            step = np.linalg.solve(terms["hess"], terms["grad"])
        except np.linalg.LinAlgError:
            break
        nb, ne = s2_b - step[0], s2_e - step[1]
        if not (nb > 0 and ne > 0):
            break
        cand = reml_terms(X, Z, y, nb, ne)
        if not cand["loglik"] > terms["loglik"]:
            break
        terms, s2_b, s2_e, taken = cand, nb, ne, taken + 1
    return terms, s2_b, s2_e, taken


def _fit_all(formula: str, d, groups) -> tuple[Any, str, list[dict], list[str]]:
    """Fit with each optimiser; return the best fit (highest REML log-likelihood), its name, the attempts, warnings."""
    import statsmodels.formula.api as smf

    best, best_name, attempts, caught = None, "", [], []
    for method in OPTIMIZERS:
        try:
            with warnings.catch_warnings(record=True) as wlist:
                warnings.simplefilter("always")
                fit = smf.mixedlm(formula, d, groups=groups).fit(reml=True, method=method)
        except (np.linalg.LinAlgError, ValueError, ArithmeticError, IndexError) as exc:
            attempts.append({"optimizer": method, "error": f"{type(exc).__name__}: {' '.join(str(exc).split())}"})
            continue
        ok = math.isfinite(fit.llf) and np.all(np.isfinite(np.asarray(fit.bse)))
        attempts.append({"optimizer": method, "reml_loglik": float(fit.llf), "converged": bool(fit.converged)})
        if ok and (best is None or fit.llf > best.llf):
            best, best_name = fit, method
            caught = sorted({" ".join(str(w.message).split()) for w in wlist})
    return best, best_name, attempts, caught


def mixed_model(df, *, metric: str, modes: list[str], reference: str) -> dict:
    """REML fit of ``metric ~ C(mode, Treatment(reference)) + (1 | participant)`` on trial-level rows ``df``.

    Each non-reference mode gets ``coef`` (its difference from the reference, in the metric's
    unit), ``se``, the Wald ``z = coef / se`` with normal ``p`` and Holm's ``p_holm``, and the
    Satterthwaite ``df_satterthwaite``, ``t`` (= z), ``p_satterthwaite`` (t distribution) and
    ``p_satterthwaite_holm``.  ``intercept`` is the reference mode's estimated mean.
    """
    import pandas as pd

    out: dict[str, Any] = {"reference": reference, "contrasts": [], "method": "REML",
                           "formula": f"{metric} ~ C(mode, Treatment('{reference}')) + (1 | participant)"}
    d = df[["participant", "mode", metric]].dropna().rename(columns={metric: "y"})
    d = d[d["mode"].isin(modes)]
    n_groups = d["participant"].nunique()
    out["n_obs"], out["n_participants"] = int(len(d)), int(n_groups)
    if reference not in modes:
        out["note"] = f"reference mode {reference} has no data for this metric; no contrasts"
        return out
    if len(modes) < 2:
        out["note"] = "only one mode has data; no contrasts"
        return out
    if n_groups < 2:
        out["note"] = f"too few participants for a mixed model ({n_groups}; need >= 2)"
        return out
    if is_constant(d["y"]):
        out["note"] = "the metric does not vary (to 1e-9 relative); no mixed model"
        return out
    # Fit on y standardised to mean 0, SD 1: the model is affine-equivariant (coefficients and SEs
    # scale back by the SD, z, t, df and p are unchanged), and the optimisers stay well conditioned.
    loc, sd = float(d["y"].mean()), float(d["y"].std(ddof=1))
    d = d.assign(mode=pd.Categorical(d["mode"], categories=modes), y=(d["y"] - loc) / sd)
    term = f"C(mode, Treatment({reference!r}))"
    res, method, attempts, caught = _fit_all(f"y ~ {term}", d, d["participant"])
    jac = (len(d) - len(modes)) * math.log(sd)  # REML likelihood of y/sd vs y: Jacobian sd^-(n - p)
    for a in attempts:
        if "reml_loglik" in a:
            a["reml_loglik"] -= jac
    out["optimizers_tried"] = attempts
    if res is None:
        out["note"] = "mixed model could not be fitted (" + "; ".join(
            f"{a['optimizer']}: {a.get('error', 'non-finite fit')}" for a in attempts) + ")"
        return out
    out["optimizer"] = method
    X, Z, others = design(d["mode"].astype(str), d["participant"], modes, reference)
    yv = d["y"].to_numpy(float)
    s2_b, s2_e = float(np.asarray(res.cov_re)[0, 0]), float(res.scale)
    boundary = s2_b <= 1e-8 * s2_e
    if boundary:
        terms, polish = reml_terms(X, Z, yv, max(s2_b, 0.0), s2_e), 0
    else:  # a few Newton steps from the best optimiser's point to the optimum (lme4 precision)
        terms, s2_b, s2_e, polish = newton_polish(X, Z, yv, s2_b, s2_e)
    out["newton_steps"] = polish
    df_sat = satterthwaite(terms) if not boundary else np.full(X.shape[1], np.nan)
    # beta and C = (X'V^-1 X)^-1 at the REML variance components, as lme4 reports them (statsmodels'
    # bse come from the joint Hessian with the variance parameters and differ for unbalanced data)
    contrasts = []
    for j, m in enumerate(others, start=1):
        coef, se = float(terms["beta"][j]) * sd, math.sqrt(float(terms["cov"][j, j])) * sd
        z = coef / se
        c = {"mode": m, "coef": coef, "se": se, "z": z, "p": float(2 * _st.norm.sf(abs(z)))}
        dfj = float(df_sat[j])
        c.update(df_satterthwaite=dfj, t=z, p_satterthwaite=float(2 * _st.t.sf(abs(z), dfj)) if dfj > 0 else math.nan)
        contrasts.append(c)
    for key in ("p", "p_satterthwaite"):
        for c, ph in zip(contrasts, holm([c[key] for c in contrasts])):
            c[key + "_holm"] = float(ph)
    out["contrasts"] = contrasts
    out["intercept"] = float(terms["beta"][0]) * sd + loc
    out["participant_variance"] = s2_b * sd**2
    out["residual_variance"] = s2_e * sd**2
    out["reml_loglik"] = terms["loglik"] - jac
    out["converged"] = bool(res.converged)
    notes = []
    if boundary:
        notes.append("participant variance estimated at 0 (boundary fit): no Satterthwaite df; use the z tests "
                     "with care")
    if not out["converged"]:
        notes.append(f"the best optimiser ({method}) did not report convergence")
    if caught and (boundary or not out["converged"]):
        notes.append("statsmodels warned: " + "; ".join(caught))
    if notes:
        out["note"] = "; ".join(notes)
    return out
