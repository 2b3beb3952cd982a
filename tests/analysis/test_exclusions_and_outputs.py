"""Exclusions, mixed protocols, the plain CSV, simulated-data labels and the paper figures.

Participant files are written with the storage API (as a session would: commit,
repeat, skip); a simulated study comes from ``softnash simulate``.  Checks read the
outputs back with pandas, R (if installed) and the PNG/PDF/SVG headers.
"""

from __future__ import annotations

import json
import math
import shutil
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from softnash_study.cli import app
from softnash_study.config.protocol import load_protocol
from softnash_study.questionnaires import build_result, builtin_questionnaire
from softnash_study.records import SAMPLE_FIELDS, TrialRecord
from softnash_study.storage import Event, append_events, commit_trial, create_participant_file, retire_trial

pd = pytest.importorskip("pandas")
runner = CliRunner()
N, RATE = 200, 1000.0


def _record(index: int, mode: str, seed: int, *, rng, complete: bool = True) -> TrialRecord:
    t = np.arange(N) / RATE
    q = 0.01 * np.column_stack([np.sin(t), np.cos(t), t])
    e = rng.normal(size=(N, 3)) * 1e-3
    v = rng.normal(size=(N, 3)) * 0.05
    f = -3.0 * e / 0.005 if mode != "NONE" else np.zeros((N, 3))
    s = {"time": t, "timestamps": t.copy(), "position": q + e, "velocity": v, "target": q,
         "target_velocity": np.gradient(q, axis=0) * RATE, "force": f, "force_command": f.copy(),
         "human_command": 1.5 * v, "flags": np.zeros(N, np.uint8)}
    assert set(s) == set(SAMPLE_FIELDS)
    return TrialRecord(trial_index=index, mode=mode, kind={"CLASSIC": "classic", "NONE": "none"}.get(mode, "softnash"),
                       tau=2.0 if mode == "NASH_2" else math.nan, seed=seed, complete=complete,
                       started="2025-01-01T10:00:00+00:00", ended="2025-01-01T10:00:05+00:00" if complete else "",
                       sample_rate_hz=RATE, samples=s)


def _answers(rng):
    return {n: build_result(builtin_questionnaire(n), [int(rng.integers(1, 8)) if n == "soas" else 5 * int(
        rng.integers(0, 21)) for _ in builtin_questionnaire(n).item_ids], scripted=True) for n in ("soas", "tlx")}


def _participant(path: Path, pid: str, protocol: Path, *, rng, run=("CLASSIC", "NASH_2", "NONE")):
    lp = load_protocol(protocol)
    sched = [("CLASSIC", 1), ("NASH_2", 2), ("NONE", 3)]
    create_participant_file(path, participant=pid, loaded_protocol=lp, schedule_trials=sched,
                            schedule_meta={"design": "fixed"}, simulated=False, device={"backend": "sim"})
    for i, (mode, seed) in enumerate(sched, start=1):
        if mode in run:
            commit_trial(path, _record(i, mode, seed, rng=rng), questionnaires=_answers(rng))


@pytest.fixture(scope="module")
def session_files(tmp_path_factory, quick_yaml):
    """Four participants; P01 repeated trial 1, skipped trial 2 and never ran trial 3."""
    folder = tmp_path_factory.mktemp("sessions")
    rng = np.random.default_rng(4)
    for k in (2, 3, 4):
        _participant(folder / f"P0{k}.h5", f"P0{k}", quick_yaml, rng=rng)
    p1 = folder / "P01.h5"
    _participant(p1, "P01", quick_yaml, rng=rng, run=("CLASSIC",))
    retire_trial(p1, 1, reason="stylus slipped out of the hand", time="2025-01-01T10:01:00+00:00")
    commit_trial(p1, _record(1, "CLASSIC", 1, rng=rng), questionnaires=_answers(rng))
    append_events(p1, [Event("2025-01-01T10:02:00+00:00", "skip", 2, "participant asked to stop")])
    return folder


def test_exclusions_are_named_in_sidecar_report_and_output(session_files, tmp_path):
    out = tmp_path / "trials.csv"
    res = runner.invoke(app, ["export", str(session_files), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "3 scheduled trial(s) excluded or replaced" in res.stdout
    side = json.loads(out.with_suffix(".json").read_text())
    got = [(e["participant"], e["trial"], e["mode"], e["kind"], e["reason"]) for e in side["exclusions"]]
    assert got == [("P01", 1, "CLASSIC", "repeated", "repeat: stylus slipped out of the hand"),
                   ("P01", 2, "NASH_2", "skipped", "participant asked to stop"),
                   ("P01", 3, "NONE", "unfinished", "scheduled but not run")]
    df = pd.read_csv(out)
    assert len(df[df["participant"] == "P01"]) == 1  # only the repeat's later attempt
    rep = tmp_path / "an"
    res = runner.invoke(app, ["analyze", str(session_files), "--out", str(rep)])
    assert res.exit_code == 0, res.output
    report = (rep / "report.md").read_text()
    section = report.split("## Exclusions")[1].split("## Methods")[0]
    assert "| P01 | 2 | NASH_2 | skipped | participant asked to stop |" in section
    assert "| P01 | 1 | CLASSIC | repeated |" in section and "| P01 | 3 | NONE | unfinished |" in section
    assert "left out of the repeated-measures ANOVA" in section and "P01" in section.split("ANOVA")[-1]
    stats = json.loads((rep / "stats.json").read_text())
    assert stats["metrics"]["rms_mm"]["anova"]["excluded_participants"] == ["P01"]
    assert len(stats["data"]["exclusions"]) == 3


def test_files_of_different_protocols_are_refused_unless_allowed(session_files, tmp_path, quick_yaml):
    other = tmp_path / "other.yaml"
    other.write_text(quick_yaml.read_text().replace("duration_s: 5 ", "duration_s: 6 ", 1))  # another protocol
    assert load_protocol(other).sha256 != load_protocol(quick_yaml).sha256
    data = tmp_path / "mixed"
    shutil.copytree(session_files, data)
    _participant(data / "P09.h5", "P09", other, rng=np.random.default_rng(1))
    res = runner.invoke(app, ["export", str(data), "--out", str(tmp_path / "t.csv")])
    assert res.exit_code == 2
    assert res.stderr.startswith("Error: DATA: the files come from 2 different protocols")
    assert "--allow-mixed" in res.stderr
    assert res.stderr.count("\n") == 1 and not (tmp_path / "t.csv").exists()
    res = runner.invoke(app, ["analyze", str(data), "--out", str(tmp_path / "a")])
    assert res.exit_code == 2 and "--allow-mixed" in res.stderr
    res = runner.invoke(app, ["export", str(data), "--out", str(tmp_path / "t.csv"), "--allow-mixed"])
    assert res.exit_code == 0, res.output
    df = pd.read_csv(tmp_path / "t.csv")
    sha = {load_protocol(quick_yaml).sha256, load_protocol(other).sha256}
    assert df.columns[-1] == "protocol_sha256" and set(df["protocol_sha256"]) == sha
    assert set(df.loc[df["participant"] == "P09", "protocol_sha256"]) == {load_protocol(other).sha256}


@pytest.fixture(scope="module")
def simulated(tmp_path_factory, quick_yaml):
    root = tmp_path_factory.mktemp("sim")
    res = runner.invoke(app, ["simulate", str(quick_yaml), "-n", "4", "--data", str(root / "data"), "--workers", "1"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["export", str(root / "data"), "--out", str(root / "trials.csv")])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["analyze", str(root / "data"), "--out", str(root / "an")])
    assert res.exit_code == 0, res.output
    return root


def test_trials_csv_reads_with_pandas_and_r_defaults(simulated):
    csv = simulated / "trials.csv"
    df = pd.read_csv(csv)  # defaults: no comment=, no skiprows=
    assert list(df.columns[:5]) == ["participant", "trial", "mode", "tau", "complete"]
    assert len(df) == 12 and df["rms_mm"].dtype == float and set(df["participant"]) == {"P01", "P02", "P03", "P04"}
    if shutil.which("Rscript") is None:
        pytest.skip("R is not installed: read.csv not checked")
    expr = f"d <- read.csv('{csv}'); cat(nrow(d), ncol(d), class(d$rms_mm), format(sum(d$rms_mm), digits = 17))"
    r = subprocess.run(["Rscript", "-e", expr], capture_output=True, text=True, check=True)
    n, k, cls, total = r.stdout.split()
    assert (int(n), int(k), cls) == (len(df), df.shape[1], "numeric")
    assert float(total) == pytest.approx(df["rms_mm"].sum(), rel=1e-12)


def _png_dpi(path: Path) -> float:
    data = path.read_bytes()
    i = data.index(b"pHYs")
    ppm_x, _, unit = struct.unpack(">IIB", data[i + 4:i + 13])
    assert unit == 1 and zlib.crc32(data[i:i + 13]) == struct.unpack(">I", data[i + 13:i + 17])[0]
    return ppm_x * 0.0254


def test_simulated_data_labelled_and_figures_for_a_paper(simulated):
    an = simulated / "an"
    report = (an / "report.md").read_text()
    first = report.split("\n\n")[1]
    assert first.startswith("**Simulated data.**") and "All 4 participants" in first
    figs = (an / "figures.md").read_text()
    stats = json.loads((an / "stats.json").read_text())
    stems = sorted({Path(n).stem for names in stats["figures"].values() for n in names})
    assert stems and len(stems) == 2 * len(stats["figures"])
    for stem in stems:
        assert {p.suffix for p in an.glob(f"{stem}.*")} == {".pdf", ".svg", ".png"}
        assert _png_dpi(an / f"{stem}.png") == pytest.approx(300, abs=0.5)
        caption = figs.split(f"## {stem}\n")[1].split("\n## ")[0]
        assert "Simulated participants" in caption and "Cousineau-Morey within-subject 95 % CIs" in caption
        assert "n = 4 participants" in caption
    assert stats["interval"] == "within"
    d = stats["metrics"]["rms_mm"]["descriptives"]["CLASSIC"]
    assert d["ws_lo"] < d["mean"] < d["ws_hi"] and d["ws_n_participants"] == 4
