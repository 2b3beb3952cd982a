"""`softnash export` and `softnash analyze` on the files of a short scripted study.

The files are built with the storage API from synthetic samples; every check
recomputes what the CSV or stats.json should hold from the raw samples read back
with h5py (not with the code under test).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from softnash_study.cli import app
from softnash_study.config.protocol import load_protocol
from softnash_study.questionnaires import build_result, builtin_questionnaire
from softnash_study.records import FLAG_FADING, SAMPLE_FIELDS, TrialRecord
from softnash_study.storage import write_participant

pd = pytest.importorskip("pandas")

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "quick.yaml"
RATE = 1000.0
N = 300  # samples per trial
FADE = 40  # samples flagged FLAG_FADING at each end
MODES = ["CLASSIC", "NASH_2", "NONE"]
TAU = {"CLASSIC": math.nan, "NASH_2": 2.0, "NONE": math.nan}
KIND = {"CLASSIC": "classic", "NASH_2": "softnash", "NONE": "none"}
ERR_MM = {"CLASSIC": 2.0, "NASH_2": 3.0, "NONE": 6.0}  # typical tracking error of each mode
FORCE = {"CLASSIC": 3.0, "NASH_2": 1.5, "NONE": 0.0}

runner = CliRunner()


def _samples(rng, mode: str, participant_offset: float) -> dict[str, np.ndarray]:
    t = np.arange(N) / RATE
    q = 0.01 * np.column_stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t), np.sin(np.pi * t)])
    e = rng.normal(size=(N, 3)) * (ERR_MM[mode] + participant_offset) * 1e-3 / math.sqrt(3)
    v = rng.normal(size=(N, 3)) * 0.05
    f = -FORCE[mode] * e / 0.005 + rng.normal(size=(N, 3)) * 0.3 * (FORCE[mode] > 0)
    flags = np.zeros(N, np.uint8)
    flags[:FADE] |= FLAG_FADING
    flags[-FADE:] |= FLAG_FADING
    s = {"time": t, "timestamps": t.copy(), "position": q + e, "velocity": v, "target": q,
         "target_velocity": np.gradient(q, axis=0) * RATE, "force": f, "force_command": f.copy(),
         "human_command": 1.5 * v, "flags": flags}
    assert set(s) == set(SAMPLE_FIELDS)
    return s


def _answers(rng, name: str, mode: str) -> list[int]:
    qn = builtin_questionnaire(name)
    if name == "soas":  # agency highest for NASH_2; negatively worded items answered the other way round
        base = {"CLASSIC": 4, "NASH_2": 6, "NONE": 5}[mode]
        vals = [int(np.clip(base + rng.integers(-1, 2), 1, 7)) for _ in qn.item_ids]
        return [8 - v if r else v for v, r in zip(vals, qn.reverse_flags)]
    base = {"CLASSIC": 50, "NASH_2": 35, "NONE": 70}[mode]
    return [int(np.clip(5 * round((base + rng.integers(-15, 16)) / 5), 0, 100)) for _ in qn.item_ids]


def _write_study(folder: Path, *, n: int, questionnaires: bool, simulated: bool, seed: int = 0,
                 incomplete: tuple[str, int] | None = None) -> dict:
    lp = load_protocol(PROTOCOL)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    answers = {}
    for i in range(n):
        pid = f"P{i + 1:02d}"
        order = MODES[i % 3:] + MODES[: i % 3]
        sched = [(m, 1000 * i + j) for j, m in enumerate(order)]
        trials = []
        for j, (m, s) in enumerate(sched):
            complete = incomplete != (pid, j + 1)
            rec = TrialRecord(trial_index=j + 1, mode=m, kind=KIND[m], tau=TAU[m], seed=s, complete=complete,
                              started="2025-01-01T10:00:00+00:00",
                              ended="2025-01-01T10:00:05+00:00" if complete else "", sample_rate_hz=RATE,
                              samples=_samples(rng, m, participant_offset=0.3 * i))
            qs = {}
            if questionnaires and complete:
                for name in ("soas", "tlx"):
                    vals = _answers(rng, name, m)
                    answers[(pid, j + 1, name)] = vals
                    qs[name] = build_result(builtin_questionnaire(name), vals, scripted=True)
            trials.append((rec, qs))
        write_participant(folder / f"{pid}.h5", participant=pid, loaded_protocol=lp, schedule_trials=sched,
                          schedule_meta={"design": "rotation"}, simulated=simulated,
                          device={"backend": "sim"}, trials=trials)
    return {"answers": answers, "sha256": lp.sha256}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """12 scripted participants x 3 modes with questionnaires, P12's 3rd trial aborted, plus two bad files."""
    folder = tmp_path_factory.mktemp("study") / "data"
    info = _write_study(folder, n=12, questionnaires=True, simulated=False, incomplete=("P12", 3))
    good = (folder / "P01.h5").read_bytes()
    (folder / "P98.h5").write_bytes(good[: len(good) // 3])  # truncated copy: damaged
    (folder / "notes.h5").write_text("not an HDF5 file\n")  # foreign
    info["folder"] = folder
    info["hashes"] = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}
    return info


def _raw(folder: Path, participant: str, trial: int, mode: str) -> dict[str, np.ndarray]:
    with h5py.File(folder / f"{participant}.h5", "r") as f:
        g = f[f"trials/{trial:02d}_{mode}"]
        return {k: g[k][()] for k in ("position", "target", "velocity", "force", "flags")}


def _recompute(raw: dict[str, np.ndarray], *, exclude_fades: bool = False) -> dict[str, float]:
    keep = np.ones(len(raw["flags"]), bool)
    if exclude_fades:
        keep = (raw["flags"] & FLAG_FADING) == 0
    e = (raw["position"] - raw["target"])[keep]
    fv = (raw["force"] * raw["velocity"]).sum(axis=1)[keep]
    dt = 1 / RATE
    conflict = sum(max(0.0, -x) for x in fv) * dt
    assist = sum(math.sqrt((fk**2).sum()) for fk in raw["force"][keep]) * dt
    return {"rms_mm": 1e3 * math.sqrt((e**2).sum() / keep.sum()), "conflict_J": conflict, "assist_Ns": assist,
            "nfi": conflict / assist if assist > 0 else math.nan}


def _read_csv(path: Path):
    return pd.read_csv(path)  # pandas defaults: the first line is the header


@pytest.fixture(scope="module")
def exported(study, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "trials.csv"
    res = runner.invoke(app, ["export", str(study["folder"]), "--out", str(out)])
    return {"out": out, "res": res, "df": _read_csv(out) if out.exists() else None}


def test_export_runs_and_reports_the_bad_files_by_name(exported, study):
    res = exported["res"]
    assert res.exit_code == 0, res.output
    assert "P98.h5" in res.stderr and "notes.h5" in res.stderr
    assert "Traceback" not in res.output
    # inputs untouched
    assert {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in study["folder"].iterdir()} == study["hashes"]


def test_export_columns_in_contract_order(exported):
    df = exported["df"]
    soas = builtin_questionnaire("soas").item_ids
    tlx = builtin_questionnaire("tlx").item_ids
    expected = ["participant", "trial", "mode", "tau", "complete", "rms_mm", "conflict_J", "assist_Ns", "nfi",
                "balanced_score", "soas", "tlx", *soas, *tlx, "scripted", "simulated", "device", "seed"]
    assert list(df.columns) == expected


def test_export_one_row_per_complete_trial(exported):
    df = exported["df"]
    assert len(df) == 12 * 3 - 1  # P12's aborted trial is left out
    assert df["complete"].all()
    assert not ((df["participant"] == "P12") & (df["trial"] == 3)).any()
    assert set(df["participant"]) == {f"P{i:02d}" for i in range(1, 13)}


def test_export_metrics_equal_a_recomputation_from_raw_samples(exported, study):
    df = exported["df"]
    for _, row in df.iterrows():
        ref = _recompute(_raw(study["folder"], row["participant"], int(row["trial"]), row["mode"]))
        for col in ("rms_mm", "conflict_J", "assist_Ns"):
            assert row[col] == pytest.approx(ref[col], rel=1e-9), (row["participant"], row["mode"], col)
        if row["mode"] == "NONE":
            assert math.isnan(row["nfi"]) and row["assist_Ns"] == 0
        else:
            assert row["nfi"] == pytest.approx(ref["nfi"], rel=1e-9)
    # BalancedScore: min-max over the exported rows
    p = (df["rms_mm"] - df["rms_mm"].min()) / (df["rms_mm"].max() - df["rms_mm"].min())
    f = (df["conflict_J"] - df["conflict_J"].min()) / (df["conflict_J"].max() - df["conflict_J"].min())
    np.testing.assert_allclose(df["balanced_score"], 0.5 * (1 - p) + 0.5 * (1 - f), rtol=1e-12)


def test_export_questionnaires_items_and_flags(exported, study):
    df = exported["df"]
    soas = builtin_questionnaire("soas")
    for _, row in df.iterrows():
        vals = study["answers"][(row["participant"], int(row["trial"]), "soas")]
        assert [int(row[i]) for i in soas.item_ids] == vals
        scored = [8 - v if r else v for v, r in zip(vals, soas.reverse_flags)]
        assert row["soas"] == pytest.approx(sum(scored) / len(scored))
        tl = study["answers"][(row["participant"], int(row["trial"]), "tlx")]
        assert row["tlx"] == pytest.approx(sum(tl) / len(tl))
    assert df["scripted"].all() and not df["simulated"].any()
    assert set(df["device"]) == {"sim"}
    assert "protocol_sha256" not in df.columns  # one protocol: its sha256 is in the sidecar
    assert df.loc[df["mode"] == "NASH_2", "tau"].eq(2.0).all()
    assert df.loc[df["mode"] != "NASH_2", "tau"].isna().all()


def test_export_plain_header_and_sidecar(exported, study):
    out = exported["out"]
    first = out.read_text().splitlines()[0]
    assert first.split(",") == list(exported["df"].columns) and not first.startswith("#")
    side = json.loads(out.with_suffix(".json").read_text())
    bs = side["balanced_score"]
    assert bs["n_trials"] == 35 and len(bs["trials"]) == 35
    assert bs["include_incomplete"] is False and bs["exclude_fades"] is False
    assert side["protocol_sha256"] == [study["sha256"]]
    assert {Path(s["path"]).name for s in side["skipped"]} == {"P98.h5", "notes.h5"}
    assert side["n_participants"] == 12 and side["columns"] == list(exported["df"].columns)
    # P12's aborted third trial is named, with what happened to it
    assert [(e["participant"], e["trial"], e["kind"]) for e in side["exclusions"]] == [("P12", 3, "incomplete")]
    assert side["scripted_answers"] is True and side["simulated_participants"] == []


def test_export_include_incomplete_and_exclude_fades(study, tmp_path):
    out = tmp_path / "all.csv"
    res = runner.invoke(app, ["export", str(study["folder"] / "P12.h5"), str(study["folder"] / "P01.h5"),
                              "--out", str(out), "--include-incomplete", "--exclude-fades"])
    assert res.exit_code == 0, res.output
    df = _read_csv(out)
    assert len(df) == 6
    aborted = df[(df["participant"] == "P12") & (df["trial"] == 3)]
    assert len(aborted) == 1 and not aborted["complete"].iloc[0]
    assert np.isnan(aborted["soas"].iloc[0])  # no questionnaire: empty cell
    for _, row in df.iterrows():
        ref = _recompute(_raw(study["folder"], row["participant"], int(row["trial"]), row["mode"]), exclude_fades=True)
        assert row["rms_mm"] == pytest.approx(ref["rms_mm"], rel=1e-9)
        assert row["conflict_J"] == pytest.approx(ref["conflict_J"], rel=1e-9)
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["balanced_score"]["exclude_fades"] is True and side["balanced_score"]["n_trials"] == 6


def test_export_samples_long_format(study, tmp_path):
    sdir = tmp_path / "samples"
    res = runner.invoke(app, ["export", str(study["folder"] / "P03.h5"), "--out", str(tmp_path / "t.csv"),
                              "--samples", str(sdir)])
    assert res.exit_code == 0, res.output
    files = sorted(p.name for p in sdir.iterdir())
    assert len(files) == 3 and all(f.startswith("P03_0") for f in files)
    raw = _raw(study["folder"], "P03", 1, files[0].split("_", 2)[2][:-4])
    s = pd.read_csv(sdir / files[0])
    assert len(s) == N
    assert list(s.columns[:4]) == ["participant", "trial", "mode", "t_s"]
    np.testing.assert_allclose(s[["position_x_m", "position_y_m", "position_z_m"]], raw["position"], rtol=1e-8)
    np.testing.assert_allclose(s[["force_x_N", "force_y_N", "force_z_N"]], raw["force"], rtol=1e-8, atol=1e-12)
    assert s["fading"].sum() == 2 * FADE and (s["participant"] == "P03").all()


def test_export_refuses_to_overwrite_an_input(study, tmp_path):
    target = study["folder"] / "P02.h5"
    before = target.read_bytes()
    res = runner.invoke(app, ["export", str(study["folder"]), "--out", str(target)])
    assert res.exit_code == 2
    assert "P02.h5" in res.stderr and "input" in res.stderr
    assert target.read_bytes() == before


def test_export_fails_when_nothing_is_readable(study, tmp_path):
    res = runner.invoke(app, ["export", str(study["folder"] / "notes.h5"), str(study["folder"] / "P98.h5"),
                              "--out", str(tmp_path / "x.csv")])
    assert res.exit_code != 0
    assert res.stderr.startswith("Error:") and "notes.h5" in res.stderr and "P98.h5" in res.stderr
    assert not (tmp_path / "x.csv").exists()
    res = runner.invoke(app, ["export", str(tmp_path / "nope"), "--out", str(tmp_path / "x.csv")])
    assert res.exit_code == 2 and "nope" in res.stderr


# --------------------------------------------------------------------------- analyze


@pytest.fixture(scope="module")
def analysed(study, exported, tmp_path_factory):
    out = tmp_path_factory.mktemp("analysis")
    res = runner.invoke(app, ["analyze", str(study["folder"]), "--out", str(out)])
    assert res.exit_code == 0, res.output
    return {"out": out, "res": res, "stats": json.loads((out / "stats.json").read_text()), "df": exported["df"]}


def test_analyze_writes_stats_report_and_figures(analysed):
    out, stats = analysed["out"], analysed["stats"]
    assert "P98.h5" in analysed["res"].stderr
    for metric in ("rms_mm", "conflict_J", "nfi", "balanced_score", "soas", "tlx"):
        m = stats["metrics"][metric]
        assert set(m["anova"]) >= {"F", "df_num", "df_den", "p", "eps_gg", "p_gg", "eps_hf", "p_hf"}
        assert m["mixed"]["reference"] == "CLASSIC"
        for stem in (f"fig_{metric}_by_mode", f"fig_{metric}_vs_tau"):
            assert (out / f"{stem}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
            assert (out / f"{stem}.pdf").read_bytes()[:5] == b"%PDF-"
            assert b"<svg" in (out / f"{stem}.svg").read_bytes()[:2000]
    report = (out / "report.md").read_text()
    assert "12 participants" in report and "Repeated-measures ANOVA" in report and "Cronbach" in report
    assert "fig_rms_mm_by_mode.png" in report and "Leading test" in report
    assert "| P12 | 3 | NASH_2 | incomplete |" in report  # the exclusions are listed
    assert "Simulated" not in report.split("\n\n")[1]
    assert stats["mode_order"] == MODES  # CLASSIC, SoftNash by tau, NONE


def _cell_means(df, metric):
    return df.groupby(["participant", "mode"])[metric].mean().unstack("mode")[MODES]


@pytest.mark.parametrize("metric", ["rms_mm", "conflict_J", "balanced_score", "soas", "tlx"])
def test_analyze_anova_equals_an_independent_computation(analysed, metric):
    from statsmodels.stats.anova import AnovaRM

    cells = _cell_means(analysed["df"], metric).dropna()  # P12 lacks its 3rd mode
    if metric == "conflict_J":  # NONE: no assistive force, conflict 0 by construction, not tested
        cells = cells.drop(columns="NONE")
    assert len(cells) == 11
    long = cells.reset_index().melt(id_vars="participant", var_name="mode", value_name="y")
    ref = AnovaRM(long, depvar="y", subject="participant", within=["mode"]).fit().anova_table.iloc[0]
    a = analysed["stats"]["metrics"][metric]["anova"]
    assert a["F"] == pytest.approx(ref["F Value"], rel=1e-8)
    assert (a["df_num"], a["df_den"]) == (ref["Num DF"], ref["Den DF"])
    assert a["p"] == pytest.approx(ref["Pr > F"], rel=1e-6, abs=1e-300)
    assert a["n_participants"] == 11 and a["excluded_participants"] == ["P12"]
    assert 0.5 <= a["eps_gg"] <= 1.0 and a["p_gg"] >= a["p"] * (1 - 1e-12)


def test_analyze_nfi_leaves_out_none(analysed):
    m = analysed["stats"]["metrics"]["nfi"]
    assert m["modes"] == ["CLASSIC", "NASH_2"]
    assert "NONE" in m["note"]
    assert [c["mode"] for c in m["mixed"]["contrasts"]] == ["NASH_2"]


def test_analyze_mixed_model_contrasts_and_holm(analysed):
    import statsmodels.formula.api as smf
    from statsmodels.stats.multitest import multipletests

    df = analysed["df"]
    m = analysed["stats"]["metrics"]["rms_mm"]["mixed"]
    assert [c["mode"] for c in m["contrasts"]] == ["NASH_2", "NONE"]
    ps = [c["p"] for c in m["contrasts"]]
    np.testing.assert_allclose([c["p_holm"] for c in m["contrasts"]], multipletests(ps, method="holm")[1])
    # an independent fit with dummy columns coded by hand gives the same coefficients
    d = df.assign(nash=(df["mode"] == "NASH_2").astype(float), none=(df["mode"] == "NONE").astype(float))
    fit = smf.mixedlm("rms_mm ~ nash + none", d, groups=d["participant"]).fit(reml=True)
    assert m["contrasts"][0]["coef"] == pytest.approx(fit.params["nash"], rel=1e-4)
    assert m["contrasts"][1]["coef"] == pytest.approx(fit.params["none"], rel=1e-4)
    for c in m["contrasts"]:
        assert c["z"] == pytest.approx(c["coef"] / c["se"])
    assert m["contrasts"][1]["coef"] > 0  # NONE tracks worse than CLASSIC by construction


def test_analyze_descriptives_are_t_intervals_over_participants(analysed):
    from scipy import stats as st

    cells = _cell_means(analysed["df"], "rms_mm")
    d = analysed["stats"]["metrics"]["rms_mm"]["descriptives"]
    for mode in MODES:
        x = cells[mode].dropna().to_numpy()
        lo, hi = st.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=st.sem(x))
        assert d[mode]["mean"] == pytest.approx(x.mean())
        assert (d[mode]["lo"], d[mode]["hi"]) == pytest.approx((lo, hi))
        assert d[mode]["n_participants"] == len(x)


def test_analyze_cronbach_alpha_of_soas(analysed):
    df = analysed["df"]
    q = builtin_questionnaire("soas")
    x = df[q.item_ids].to_numpy(float)
    x[:, q.reverse_flags] = 8 - x[:, q.reverse_flags]
    k = x.shape[1]
    alpha = k / (k - 1) * (1 - x.var(axis=0, ddof=1).sum() / x.sum(axis=1).var(ddof=1))
    rel = analysed["stats"]["reliability"]["soas"]
    assert rel["alpha_pooled"] == pytest.approx(alpha)
    assert alpha > 0.5  # the items were built to agree after reversal
    per = []
    for _, g in df.groupby("participant"):
        y = g[q.item_ids].to_numpy(float)
        y[:, q.reverse_flags] = 8 - y[:, q.reverse_flags]
        tot = y.sum(axis=1).var(ddof=1)
        per.append(k / (k - 1) * (1 - y.var(axis=0, ddof=1).sum() / tot) if tot > 0 else math.nan)
    assert rel["alpha_mean_of_participants"] == pytest.approx(np.nanmean(per))


def test_analyze_simulated_study_without_questionnaires(tmp_path):
    data = tmp_path / "sim"
    _write_study(data, n=3, questionnaires=False, simulated=True, seed=5)
    out = tmp_path / "out"
    res = runner.invoke(app, ["analyze", str(data), "--out", str(out)])
    assert res.exit_code == 0, res.output
    stats = json.loads((out / "stats.json").read_text())
    for metric in ("soas", "tlx"):
        assert stats["metrics"][metric]["skipped"] is True
        assert "questionnaire" in stats["metrics"][metric]["note"]
        assert not (out / f"fig_{metric}_by_mode.png").exists()
    assert stats["metrics"]["rms_mm"]["anova"]["F"] is not None
    assert "note: soas" in res.stdout
    assert "Not analysed" in (out / "report.md").read_text()


def test_analyze_one_participant_says_too_few(tmp_path):
    data = tmp_path / "one"
    _write_study(data, n=1, questionnaires=True, simulated=False, seed=6)
    out = tmp_path / "out"
    res = runner.invoke(app, ["analyze", str(data), "--out", str(out)])
    assert res.exit_code == 0, res.output
    stats = json.loads((out / "stats.json").read_text())
    m = stats["metrics"]["rms_mm"]
    assert m["anova"]["F"] is None and "too few" in m["anova"]["note"]
    assert m["mixed"]["contrasts"] == [] and "too few" in m["mixed"]["note"]
    assert (out / "report.md").exists() and (out / "fig_rms_mm_by_mode.png").exists()


def test_analyze_without_the_extra_gives_one_line(monkeypatch, study, tmp_path):
    import sys

    monkeypatch.setitem(sys.modules, "statsmodels", None)  # import statsmodels -> ImportError
    res = runner.invoke(app, ["analyze", str(study["folder"] / "P01.h5"), "--out", str(tmp_path / "o")])
    assert res.exit_code != 0
    assert res.stderr.strip().count("\n") == 0 and "analysis" in res.stderr and "pip install" in res.stderr
