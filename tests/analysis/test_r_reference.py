"""`softnash analyze`'s statistics against R (lme4 1.1-31, lmerTest 3.1-3, afex 1.2-1).

tests/reference/make_reference.R computed the references from the CSVs in tests/data
with R alone; R is not needed here.  Every number of the mixed model (estimate, SE,
Satterthwaite df, t, p, both Holm families, intercept, variance components, REML
log-likelihood), of the RM-ANOVA (F, p, SS, Mauchly's W and p, GG and HF epsilon and
p) and of the paired t tests (mean difference, t, df, p, Holm, dz) must match.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

pd = pytest.importorskip("pandas")
pytest.importorskip("statsmodels")

from softnash_study.analysis.inference import metric_stats  # noqa: E402

HERE = Path(__file__).resolve().parent
DATA, REF = HERE / "data", HERE / "reference"
MODES = ["CLASSIC", "NASH_0", "NASH_1", "NASH_2", "NASH_3", "NASH_5", "NASH_8", "NONE"]
KIND = {m: ("classic" if m == "CLASSIC" else "none" if m == "NONE" else "softnash") for m in MODES}
RTOL = 1e-4  # the tolerance; measured deviations are below 1e-5
DATASETS = ["reference_trials", "sim12_trials"]


def _cases():
    for name in DATASETS:
        ref = json.loads((REF / f"{name}.json").read_text())
        for metric, r in ref["metrics"].items():
            yield pytest.param(name, metric, r, id=f"{name}-{metric}")


@pytest.fixture(scope="module")
def frames():
    return {name: pd.read_csv(DATA / f"{name}.csv") for name in DATASETS}


_CACHE: dict = {}


def _ours(frames, name, metric):
    if (name, metric) not in _CACHE:
        _CACHE[name, metric] = metric_stats(frames[name], metric=metric, mode_order=MODES, reference="CLASSIC",
                                            mode_kind=KIND)
    return _CACHE[name, metric]


def _close(ours, theirs, key, rtol=RTOL):
    a, b = np.asarray(ours, float), np.asarray(theirs, float)
    np.testing.assert_allclose(a, b, rtol=rtol, atol=0, err_msg=key)


@pytest.mark.parametrize("name,metric,r", list(_cases()))
def test_tested_modes_and_constant_metrics_as_r(frames, name, metric, r):
    ms = _ours(frames, name, metric)
    assert ms["tested_modes"] == r["modes"]
    assert bool(ms.get("constant")) == bool(r.get("constant"))
    if r.get("constant"):
        assert "does not vary" in ms["note"] and "mixed" not in ms and "anova" not in ms
    else:
        assert ms["anova"].get("excluded_participants", []) == list(np.atleast_1d(r["excluded_participants"]))


@pytest.mark.parametrize("name,metric,r", [c for c in _cases() if not c.values[2].get("constant")])
def test_mixed_model_matches_lme4_and_lmertest(frames, name, metric, r):
    mx = _ours(frames, name, metric)["mixed"]
    R = r["mixed"]
    assert [c["mode"] for c in mx["contrasts"]] == [c["mode"] for c in R["contrasts"]]
    assert (mx["n_obs"], mx["n_participants"]) == (R["n_obs"], R["n_participants"])
    for key in ("coef", "se", "df_satterthwaite", "t", "p_satterthwaite", "p_satterthwaite_holm", "p", "p_holm"):
        _close([c[key] for c in mx["contrasts"]], [c[key] for c in R["contrasts"]], key)
    for key in ("intercept", "participant_variance", "residual_variance", "reml_loglik"):
        _close(mx[key], R[key], key)
    assert mx["optimizer"] in {a["optimizer"] for a in mx["optimizers_tried"]}
    tried = {a["optimizer"]: a["reml_loglik"] for a in mx["optimizers_tried"] if "reml_loglik" in a}
    assert tried[mx["optimizer"]] == max(tried.values())  # the optimiser with the highest REML log-likelihood won
    assert mx["reml_loglik"] >= max(tried.values()) - 1e-12 * abs(mx["reml_loglik"])  # polishing never lowers it
    assert "note" not in mx  # regular fits: no warning text


@pytest.mark.parametrize("name,metric,r", [c for c in _cases() if not c.values[2].get("constant")])
def test_anova_and_sphericity_match_afex(frames, name, metric, r):
    a = _ours(frames, name, metric)["anova"]
    R = r["anova"]
    assert (a["df_num"], a["df_den"], a["n_participants"]) == (R["df_num"], R["df_den"], R["n_participants"])
    for key in ("F", "p", "ss_mode", "ss_error", "mauchly_W", "mauchly_p", "eps_gg", "p_gg", "eps_hf", "p_hf"):
        _close(a[key], R[key], key, rtol=1e-9)
    _close(a["mauchly_p"], R["mauchly_p_stats"], "stats::mauchly.test", rtol=1e-9)


@pytest.mark.parametrize("name,metric,r", [c for c in _cases() if not c.values[2].get("constant")])
def test_paired_t_tests_match_r(frames, name, metric, r):
    pt = _ours(frames, name, metric)["paired"]
    assert pt["reference"] == "CLASSIC"
    assert [c["mode"] for c in pt["contrasts"]] == [c["mode"] for c in r["paired"]]
    for key in ("n", "mean_diff", "t", "df", "p", "p_holm", "dz"):
        _close([c[key] for c in pt["contrasts"]], [c[key] for c in r["paired"]], key, rtol=1e-9)


def test_the_reference_dataset_has_the_awkward_cases(frames):
    """The fixed dataset holds what the references are meant to cover (missing cells, repeats, zeros)."""
    d = frames["reference_trials"]
    assert set(d["mode"]) == set(MODES)
    assert not ((d["participant"] == "P04") & (d["mode"] == "NASH_5")).any()
    assert d[(d["participant"] == "P09") & (d["mode"] == "NONE")]["tlx"].isna().all()
    assert ((d["participant"] == "P02") & (d["mode"] == "NASH_2")).sum() == 2
    none = d[d["mode"] == "NONE"]
    assert (none["conflict_J"] == 0).all() and none["nfi"].isna().all()
    assert 0 < d["soas"].var() < 1e-25  # near-constant
    ref = json.loads((REF / "reference_trials.json").read_text())
    assert ref["metrics"]["rms_mm"]["anova"]["mauchly_p"] < 0.05  # not spherical


def test_structural_zero_kept_in_descriptives(frames):
    ms = _ours(frames, "reference_trials", "conflict_J")
    assert "NONE" in ms["modes"] and "NONE" not in ms["tested_modes"]
    assert ms["descriptives"]["NONE"]["mean"] == 0
    assert "NONE left out of the tests" in ms["note"]


def test_r_script_regenerates_the_references(tmp_path):
    """Where R is installed, the script reproduces the stored references."""
    if shutil.which("Rscript") is None:
        pytest.skip("R is not installed")
    probe = subprocess.run(["Rscript", "-e", "library(afex); library(lmerTest); library(jsonlite)"],
                           capture_output=True)
    if probe.returncode != 0:
        pytest.skip("R packages afex, lmerTest or jsonlite missing")
    work = tmp_path / "tests"
    shutil.copytree(DATA, work / "data")
    (work / "reference").mkdir()
    shutil.copy(REF / "make_reference.R", work / "reference")
    subprocess.run(["Rscript", str(work / "reference" / "make_reference.R")], check=True, capture_output=True)
    for name in DATASETS:
        new = json.loads((work / "reference" / f"{name}.json").read_text())
        old = json.loads((REF / f"{name}.json").read_text())
        _same(new["metrics"], old["metrics"])


def _same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k])
    elif isinstance(a, list):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y)
    elif isinstance(a, float) and isinstance(b, float):
        assert math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-300)
    else:
        assert a == b
