"""The mixed model, the within-subject CI and the sphericity tests against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as st

pd = pytest.importorskip("pandas")
pytest.importorskip("statsmodels")

from softnash_study.analysis.inference import within_subject_ci  # noqa: E402
from softnash_study.analysis.models import is_constant, mixed_model  # noqa: E402
from softnash_study.analysis.posthoc import sphericity  # noqa: E402
from softnash_study.analysis.stats import rm_anova  # noqa: E402

MODES = ["CLASSIC", "A", "B", "C"]


def _balanced(n=10, seed=3, offsets=(0.0, 0.5, -0.3, 1.2)):
    rng = np.random.default_rng(seed)
    a = rng.normal(0, 1.0, n)
    y = a[:, None] + np.asarray(offsets)[None, :] + rng.normal(0, 0.4, (n, len(offsets)))
    rows = [{"participant": f"P{i:02d}", "mode": m, "y": y[i, j]} for i in range(n) for j, m in enumerate(MODES)]
    return pd.DataFrame(rows), y


def test_balanced_complete_data_give_the_anova_closed_form():
    """One trial per cell, no missing: REML = ANOVA estimators, SE = sqrt(2 MS_e / n), df = (n-1)(k-1)."""
    df, y = _balanced()
    n, k = y.shape
    res = rm_anova(y)
    ms_e = res.ss_error / res.df_den
    ms_s = res.ss_subjects / (n - 1)
    mx = mixed_model(df, metric="y", modes=MODES, reference="CLASSIC")
    assert mx["residual_variance"] == pytest.approx(ms_e, rel=1e-9)
    assert mx["participant_variance"] == pytest.approx((ms_s - ms_e) / k, rel=1e-9)
    assert mx["intercept"] == pytest.approx(y[:, 0].mean(), rel=1e-12)  # the reference mode's mean
    for j, c in enumerate(mx["contrasts"], start=1):
        d = y[:, j].mean() - y[:, 0].mean()
        se = math.sqrt(2 * ms_e / n)
        assert c["coef"] == pytest.approx(d, rel=1e-9)
        assert c["se"] == pytest.approx(se, rel=1e-9)
        assert c["df_satterthwaite"] == pytest.approx((n - 1) * (k - 1), rel=1e-8)
        assert c["p_satterthwaite"] == pytest.approx(2 * st.t.sf(abs(d / se), (n - 1) * (k - 1)), rel=1e-7)
        assert c["p"] == pytest.approx(2 * st.norm.sf(abs(d / se)), rel=1e-7)
    assert "note" not in mx


def test_near_constant_metric_is_not_fitted():
    df, _ = _balanced()
    df["y"] = 5.2 + np.where(np.arange(len(df)) % 3 == 0, 8.881784197001252e-16, 0.0)  # rounding of scripted answers
    assert is_constant(df["y"]) and df["y"].var() > 0
    mx = mixed_model(df, metric="y", modes=MODES, reference="CLASSIC")
    assert mx["contrasts"] == [] and "does not vary" in mx["note"]
    assert not is_constant([1.0, 1.0 + 1e-6])


def test_within_subject_ci_pools_to_the_anova_error():
    """Cousineau-Morey: mean over modes of (half-width / t)^2 n equals MS_error of the RM-ANOVA."""
    df, y = _balanced(n=12, seed=8)
    n, k = y.shape
    cells = pd.DataFrame(y, columns=MODES)
    ci = within_subject_ci(cells)
    t = st.t.ppf(0.975, n - 1)
    half = np.array([(ci[m][1] - ci[m][0]) / 2 for m in MODES])
    res = rm_anova(y)
    assert np.mean((half / t) ** 2 * n) == pytest.approx(res.ss_error / res.df_den, rel=1e-12)
    for j, m in enumerate(MODES):
        assert (ci[m][0] + ci[m][1]) / 2 == pytest.approx(y[:, j].mean())
    # pure participant offsets: no within-subject spread at all
    flat = pd.DataFrame(np.arange(12.0)[:, None] + np.array([0.0, 1, 2, 3])[None, :], columns=MODES)
    assert all(abs(hi - lo) < 1e-12 for lo, hi, _ in within_subject_ci(flat).values())


def test_sphericity_of_a_spherical_and_of_a_compound_symmetric_table():
    """Compound symmetry (equal variances and covariances) is spherical: W = 1, eps = 1."""
    rng = np.random.default_rng(1)
    n, k = 40, 4
    y = rng.normal(size=(n, 1)) + rng.normal(size=(n, k))
    s = sphericity(y)
    assert 0 < s.mauchly_W <= 1 and 0 <= s.mauchly_p <= 1 and 1 / (k - 1) <= s.eps_gg <= 1
    # a table whose contrast covariance is exactly a multiple of I
    q, _ = np.linalg.qr(np.column_stack([np.ones(k), np.eye(k)[:, : k - 1]]))
    z = rng.normal(size=(n, k - 1))
    z -= z.mean(axis=0)
    u, _, _ = np.linalg.svd(z, full_matrices=False)
    z = u * math.sqrt(n - 1)  # z'z = (n - 1) I exactly
    yy = 3.0 + z @ q[:, 1:].T
    s = sphericity(yy)
    assert s.mauchly_W == pytest.approx(1.0, rel=1e-12) and s.eps_gg == pytest.approx(1.0, rel=1e-12)
    assert s.mauchly_p == pytest.approx(1.0, abs=1e-9)
    # Huynh-Feldt from GG: (n p eps - 2) / (p (n - 1 - p eps))
    p = k - 1
    assert s.eps_hf == pytest.approx((n * p - 2) / (p * (n - 1 - p)), rel=1e-12)
    few = sphericity(y[:3])
    assert math.isnan(few.mauchly_W) and "at least 4 participants" in few.note
