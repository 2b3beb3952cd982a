"""Statistics against hand computations, a published example and independent implementations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as st

from softnash_study.analysis.stats import (
    cronbach_alpha,
    greenhouse_geisser_epsilon,
    holm,
    mean_ci,
    reverse_items,
    rm_anova,
)


def test_rm_anova_worked_by_hand():
    # 3 subjects x 3 conditions
    x = np.array([[1.0, 2.0, 6.0],
                  [2.0, 4.0, 6.0],
                  [3.0, 3.0, 9.0]])
    # grand mean = 36 / 9 = 4
    # condition means 2, 3, 7 -> SS_cond = 3 * ((2-4)^2 + (3-4)^2 + (7-4)^2) = 3 * 14 = 42
    # subject means 3, 4, 5   -> SS_subj = 3 * ((3-4)^2 + 0 + (5-4)^2) = 6
    # SS_total = sum (x - 4)^2 = 9+4+4 + 4+0+4 + 1+1+25 = 52
    # SS_error = 52 - 42 - 6 = 4; df = 2, 4; F = (42/2) / (4/4) = 21
    r = rm_anova(x)
    assert (r.ss_total, r.ss_conditions, r.ss_subjects) == pytest.approx((52.0, 42.0, 6.0))
    assert r.ss_error == pytest.approx(4.0)
    assert (r.df_num, r.df_den) == (2.0, 4.0)
    assert r.F == pytest.approx(21.0)
    # F(2, 4) tail: p = (1 + F * 2/4)^(-2) for df_num = 2, df_den = 4  -> (1 + 10.5)^-2
    assert r.p == pytest.approx((1 + 21.0 * 2 / 4) ** -2)


def test_rm_anova_published_example_winer_drugs():
    # Four drugs x five subjects, reaction times: Winer (1971), also the worked example
    # of NCSS chapter 214 "Repeated Measures Analysis of Variance" and Statology's
    # "Repeated Measures ANOVA in R", whose R aov() output reports
    # SS drug 698.2, SS patient 680.8, SS residual 112.8, F(3, 12) = 24.76, p = 1.99e-05.
    x = np.array([[30, 28, 16, 34],
                  [14, 18, 10, 22],
                  [24, 20, 18, 30],
                  [38, 34, 20, 44],
                  [26, 28, 14, 30]], dtype=float)
    r = rm_anova(x)
    assert r.ss_conditions == pytest.approx(698.2)
    assert r.ss_subjects == pytest.approx(680.8)
    assert r.ss_error == pytest.approx(112.8)
    assert (r.df_num, r.df_den) == (3.0, 12.0)
    assert round(r.F, 2) == 24.76
    assert r.p == pytest.approx(1.99e-05, rel=5e-3)


def test_rm_anova_equals_statsmodels_anovarm():
    pd = pytest.importorskip("pandas")
    from statsmodels.stats.anova import AnovaRM

    rng = np.random.default_rng(3)
    n, k = 9, 4
    x = rng.normal(size=(n, 1)) * 2 + rng.normal(size=(1, k)) + rng.normal(size=(n, k))
    df = pd.DataFrame({"subject": np.repeat(np.arange(n), k), "cond": np.tile([f"c{j}" for j in range(k)], n),
                       "y": x.ravel()})
    ref = AnovaRM(df, depvar="y", subject="subject", within=["cond"]).fit().anova_table.iloc[0]
    r = rm_anova(x)
    assert r.F == pytest.approx(ref["F Value"], rel=1e-10)
    assert (r.df_num, r.df_den) == (ref["Num DF"], ref["Den DF"])
    assert r.p == pytest.approx(ref["Pr > F"], rel=1e-8)


def _gg_textbook(x: np.ndarray) -> float:
    """Box / Greenhouse-Geisser epsilon from the covariance entries (Winer's formula)."""
    s = np.cov(x, rowvar=False)
    k = s.shape[0]
    s_diag = np.trace(s) / k
    s_all = s.mean()
    s_rows = s.mean(axis=1)
    num = k**2 * (s_diag - s_all) ** 2
    den = (k - 1) * ((s**2).sum() - 2 * k * (s_rows**2).sum() + k**2 * s_all**2)
    return num / den


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gg_epsilon_equals_the_covariance_formula(seed):
    rng = np.random.default_rng(seed)
    n, k = 12, 5
    x = rng.normal(size=(n, k)) @ rng.normal(size=(k, k)) + 3 * np.arange(k)  # non-spherical, clear effect
    eps = greenhouse_geisser_epsilon(x)
    assert eps == pytest.approx(_gg_textbook(x), rel=1e-10)
    assert 1 / (k - 1) - 1e-12 <= eps <= 1.0
    r = rm_anova(x)
    assert r.eps_gg == pytest.approx(eps)
    assert r.F > 4
    assert r.p_gg >= r.p  # fewer degrees of freedom: a larger p for the same (large) F


def test_gg_epsilon_for_the_published_example_and_spherical_data():
    x = np.array([[30, 28, 16, 34], [14, 18, 10, 22], [24, 20, 18, 30], [38, 34, 20, 44], [26, 28, 14, 30]], float)
    assert greenhouse_geisser_epsilon(x) == pytest.approx(_gg_textbook(x))
    # two conditions: any covariance is spherical, epsilon == 1
    x2 = np.random.default_rng(5).normal(size=(7, 2))
    assert greenhouse_geisser_epsilon(x2) == pytest.approx(1.0)


def test_rm_anova_degenerate_cases_give_notes_not_errors():
    one = rm_anova(np.array([[1.0, 2.0, 3.0]]))
    assert math.isnan(one.F) and "too few" in one.note
    exact = rm_anova(np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]))  # no residual variance
    assert math.isnan(exact.F) and "residual" in exact.note


def test_holm_by_hand():
    p = [0.01, 0.04, 0.03, 0.005]
    # sorted: 0.005*4 = 0.02, 0.01*3 = 0.03, 0.03*2 = 0.06, 0.04*1 = 0.04 -> running max 0.06
    np.testing.assert_allclose(holm(p), [0.03, 0.06, 0.06, 0.02])
    np.testing.assert_allclose(holm([0.5, 0.9]), [1.0, 1.0])  # capped at 1
    out = holm([0.02, np.nan, 0.04])
    assert math.isnan(out[1])
    np.testing.assert_allclose(out[[0, 2]], [0.04, 0.04])  # m = 2 finite p-values


def test_holm_equals_statsmodels():
    from statsmodels.stats.multitest import multipletests

    p = np.random.default_rng(4).uniform(0, 0.2, size=7)
    np.testing.assert_allclose(holm(p), multipletests(p, method="holm")[1])


def test_mean_ci_equals_the_t_interval():
    x = np.array([2.0, 4.0, 4.0, 5.0, 7.0, 9.0])
    ci = mean_ci(x)
    lo, hi = st.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=st.sem(x))
    assert (ci.lo, ci.hi) == pytest.approx((lo, hi))
    assert ci.mean == pytest.approx(31 / 6)
    single = mean_ci([3.0, np.nan])
    assert single.n == 1 and single.mean == 3.0 and math.isnan(single.lo)


def test_cronbach_alpha_by_hand():
    x = np.array([[1.0, 2.0, 2.0],
                  [2.0, 2.0, 3.0],
                  [3.0, 4.0, 3.0],
                  [4.0, 4.0, 4.0]])
    # item variances (ddof=1): 5/3, 4/3, 2/3 -> sum 11/3
    # totals 5, 7, 10, 12 (mean 8.5): squares 12.25+2.25+2.25+12.25 = 29 -> var 29/3
    # alpha = 3/2 * (1 - (11/3)/(29/3)) = 3/2 * 18/29 = 27/29
    assert cronbach_alpha(x) == pytest.approx(27 / 29)
    parallel = np.tile(np.arange(5.0)[:, None], (1, 4))
    assert cronbach_alpha(parallel) == pytest.approx(1.0)
    assert math.isnan(cronbach_alpha(np.ones((5, 3))))


def test_reversal_before_alpha():
    x = np.array([[1.0, 2.0, 2.0], [2.0, 2.0, 3.0], [3.0, 4.0, 3.0], [4.0, 4.0, 4.0]])
    worded_negatively = x.copy()
    worded_negatively[:, 1] = 8 - x[:, 1]  # item 2 asked the other way round on a 1..7 scale
    assert cronbach_alpha(worded_negatively) < 0.5
    fixed = reverse_items(worded_negatively, [False, True, False], low=1, high=7)
    np.testing.assert_allclose(fixed, x)
    assert cronbach_alpha(fixed) == pytest.approx(27 / 29)
