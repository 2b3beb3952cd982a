"""Closed forms for balanced data against statsmodels and scipy; the per-study planned tests; Wilson intervals."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
import pytest
import statsmodels.formula.api as smf
from scipy import stats as st
from statsmodels.regression.mixed_linear_model import MixedLMParams
from statsmodels.stats.proportion import proportion_confint
from statsmodels.stats.weightstats import ttost_paired

from softnash_study.analysis.balanced import mixed_contrasts, tost_p, wilson_interval
from softnash_study.analysis.planned import PlannedContrast, study_tests
from softnash_study.analysis.stats import holm


def _frame(y):
    n, k, r = y.shape
    rows = [(f"P{i:02d}", f"M{j}", y[i, j, t]) for i in range(n) for j in range(k) for t in range(r)]
    return pd.DataFrame(rows, columns=["participant", "mode", "y"])


def _statsmodels_fit(y, ref=0):
    """statsmodels' REML fit, at tight tolerance; the higher likelihood of its BFGS and CG optimisers."""
    df = _frame(y)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = smf.mixedlm(f"y ~ C(mode, Treatment('M{ref}'))", df, groups=df["participant"])
        fits = [model.fit(reml=True, method=m, gtol=1e-12, maxiter=5000) for m in ("bfgs", "cg")]
        return model, max(fits, key=lambda f: f.llf)


def _table(seed, n, k, r, sd_subject):
    rng = np.random.default_rng(seed)
    u = rng.normal(0.0, sd_subject, n)
    effect = np.linspace(0.0, 0.8, k)
    return rng.normal(0.0, 1.0, (n, k, r)) + u[:, None, None] + effect[None, :, None]


@pytest.mark.parametrize("seed,n,k,r,sd,ref", [(1, 12, 4, 1, 1.0, 0), (2, 8, 3, 2, 0.5, 1), (3, 12, 8, 1, 0.2, 0),
                                               (4, 6, 5, 3, 2.0, 4)])
def test_balanced_mixed_model_equals_statsmodels_reml(seed, n, k, r, sd, ref):
    y = _table(seed, n, k, r, sd)
    res = mixed_contrasts(y, ref)
    assert not res.boundary
    _, fit = _statsmodels_fit(y, ref)
    names = [f"C(mode, Treatment('M{ref}'))[T.M{j}]" for j in range(k) if j != ref]
    np.testing.assert_allclose(res.contrasts.estimate, fit.fe_params[names].to_numpy(), rtol=1e-8)
    np.testing.assert_allclose(res.contrasts.se, fit.bse_fe[names].to_numpy(), rtol=1e-8)
    np.testing.assert_allclose(res.contrasts.p, fit.pvalues[names].to_numpy(), rtol=1e-8)
    assert res.var_residual == pytest.approx(fit.scale, rel=1e-8)
    assert res.var_participant == pytest.approx(float(fit.cov_re.iloc[0, 0]), rel=1e-7)


def test_on_the_boundary_the_closed_form_has_the_higher_reml_likelihood():
    """Subject means shrunk below the residual scale: the optimum has no participant variance.

    statsmodels' optimiser stops short of the boundary; its own REML log-likelihood is higher at the
    closed form's parameters, and its estimates do not change the contrasts.
    """
    y = _table(5, 10, 3, 1, 0.0)
    y -= 0.9 * y.mean(axis=(1, 2), keepdims=True)
    res = mixed_contrasts(y)
    assert res.boundary and res.var_participant == 0.0
    model, fit = _statsmodels_fit(y)
    fe = np.concatenate([[y[:, 0].mean()], res.contrasts.estimate])
    params = MixedLMParams.from_components(fe_params=fe, cov_re=np.zeros((1, 1)))
    assert model.loglike(params, profile_fe=False) >= fit.llf - 1e-12
    np.testing.assert_allclose(res.contrasts.estimate, fit.fe_params.to_numpy()[1:], rtol=1e-8)


def test_tost_equals_statsmodels_ttost_paired():
    rng = np.random.default_rng(7)
    a = rng.normal(0, 1, 15)
    b = a + rng.normal(0.1, 0.3, 15)
    margin = 0.4
    ref_p, _, _ = ttost_paired(b, a, -margin, margin)
    dif = b - a
    p = tost_p(dif.mean(), dif.std(ddof=1) / np.sqrt(dif.size), dif.size - 1, margin)
    assert float(p) == pytest.approx(ref_p, rel=1e-10)
    # normal version: p = max(1 - Phi((d + M)/se), Phi((d - M)/se))
    d, se = 0.1, 0.2
    want = max(st.norm.sf((d + margin) / se), st.norm.cdf((d - margin) / se))
    assert float(tost_p(d, se, math.inf, margin)) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("k,m", [(0, 40), (3, 40), (20, 40), (40, 40), (412, 500)])
def test_wilson_interval_equals_statsmodels(k, m):
    lo, hi = wilson_interval(k, m)
    ref = proportion_confint(k, m, alpha=0.05, method="wilson")
    assert lo == pytest.approx(ref[0], abs=1e-12) and hi == pytest.approx(ref[1], abs=1e-12)


def test_wilson_interval_holds_its_estimate():
    """lo <= k/m <= hi, with the bounds exactly 0 and 1 at k = 0 and k = m, for m up to 1000 (at m = 60 the upper
    bound of k = 60 came out 0.9999999999999998, and the power figure's error bar was negative)."""
    for m in range(1, 1001):
        for k in {0, 1, m // 2, m - 1, m}:
            lo, hi = wilson_interval(k, m)
            assert 0.0 <= lo <= k / m <= hi <= 1.0, (k, m, lo, hi)
        assert wilson_interval(0, m)[0] == 0.0 and wilson_interval(m, m)[1] == 1.0, m


def _trials(y, modes):
    n, k, r = y.shape
    return [{"participant": f"P{i:02d}", "mode": modes[j], "complete": True, "rms_mm": float(y[i, j, t]),
             "conflict_J": float(abs(y[i, j, t]) + 1), "nfi": math.nan if modes[j] == "NONE" else 0.1 * (j + 1)}
            for i in range(n) for j in range(k) for t in range(r)]


def test_study_tests_balanced_and_statsmodels_fallback_agree():
    """Dropping one trial forces the statsmodels path; on the full data both paths give the same tests."""
    modes = ["CLASSIC", "NASH_1", "NASH_2"]
    y = _table(8, 10, 3, 1, 1.0)
    cs = [PlannedContrast("rms_mm", "NASH_1", "CLASSIC", "higher", None, "planned"),
          PlannedContrast("rms_mm", "NASH_2", "CLASSIC", None, 1.0, "planned")]
    trials = _trials(y, modes)
    fast = study_tests(trials, modes=modes, contrasts=cs)
    assert fast["fallback"] == []
    from softnash_study.analysis import planned

    slow = planned._tests_fallback(trials, "rms_mm", modes, sorted({t["participant"] for t in trials}),
                                   [("NASH_1", "CLASSIC"), ("NASH_2", "CLASSIC")])
    bal = planned._tests_balanced(y, modes, sorted({t["participant"] for t in trials}),
                                  [("NASH_1", "CLASSIC"), ("NASH_2", "CLASSIC")])
    for key in bal:  # the fallback is softnash analyze's REML fit (optimisers + Newton polish)
        np.testing.assert_allclose(np.array(slow[key], dtype=float), np.array(bal[key], dtype=float), rtol=1e-6)
    # the paired columns are scipy's paired t test
    ref = st.ttest_rel(y[:, 1, 0], y[:, 0, 0])
    assert bal[("NASH_1", "CLASSIC")][6] == pytest.approx(ref.pvalue, rel=1e-10)
    # Holm over the planned family, the equivalence contrast through TOST
    d2, se2 = bal[("NASH_2", "CLASSIC")][0], bal[("NASH_2", "CLASSIC")][1]
    p = [bal[("NASH_1", "CLASSIC")][3], float(tost_p(d2, se2, math.inf, 1.0))]
    np.testing.assert_allclose([r[2] for r in fast["contrasts"]], holm(p), rtol=1e-12)
    incomplete = study_tests(trials[1:], modes=modes, contrasts=cs)
    assert incomplete["fallback"] == ["rms_mm"]
