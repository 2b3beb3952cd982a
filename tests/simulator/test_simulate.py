"""`softnash simulate`: whole simulated studies through the same servo step and storage as `run`."""

from __future__ import annotations

import csv
import math

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from softnash_study.analysis.metrics import trial_metrics
from softnash_study.cli import app
from softnash_study.config.protocol import load_protocol
from softnash_study.simulator.study import simulate_study, summary_by_mode
from softnash_study.storage import read_participant, verify_file

runner = CliRunner()


@pytest.fixture(scope="module")
def short_protocol(tmp_path_factory):
    """quick.yaml with 1.5 s trials."""
    text = open("protocols/quick.yaml").read().replace("duration_s: 5 ", "duration_s: 1.5 ")
    assert "duration_s: 1.5" in text
    path = tmp_path_factory.mktemp("proto") / "short.yaml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def study(short_protocol, tmp_path_factory):
    data = tmp_path_factory.mktemp("sim")
    res = simulate_study(load_protocol(short_protocol), participants=4, data_dir=data, workers=2, batch_trials=6)
    return res, data


def test_writes_one_complete_simulated_file_per_participant(study, short_protocol):
    res, data = study
    lp = load_protocol(short_protocol)
    files = sorted(data.glob("*.h5"))
    assert [f.name for f in files] == ["P01.h5", "P02.h5", "P03.h5", "P04.h5"]
    for f in files:
        assert verify_file(f) == []
        d = read_participant(f)
        assert d.simulated and d.protocol_sha256 == lp.sha256
        assert [t.mode for t in d.trials] == [m for m, _ in d.schedule]
        assert all(t.complete for t in d.trials) and all(not t.questionnaires for t in d.trials)
        with h5py.File(f) as h:
            assert h.attrs["simulated"]
            for t in h["trials"].values():
                assert t["position"].shape == (lp.protocol.trial.n_samples, 3)


def test_summary_equals_a_recomputation_from_the_stored_samples(study):
    """The loop sums in float64; metrics.py may sum float32 products: equal to float32 rounding."""
    res, data = study
    for row in res.trials:
        d = read_participant(data / f"{row['participant']}.h5")
        t = d.trial(row["trial"])
        m = trial_metrics(t.load_samples(), dt=1.0 / t.attrs["sample_rate_hz"])
        assert row["mode"] == t.mode
        assert math.isclose(row["rms_mm"], m.rms_mm, rel_tol=1e-6)
        assert math.isclose(row["conflict_J"], m.conflict_J, rel_tol=1e-6, abs_tol=1e-15)
        assert math.isclose(row["assist_Ns"], m.assist_Ns, rel_tol=1e-6, abs_tol=1e-15)
        assert (math.isnan(row["nfi"]) and math.isnan(m.nfi)) or math.isclose(row["nfi"], m.nfi, rel_tol=1e-6)


def test_summary_by_mode_is_the_mean_of_its_trials(study):
    res, _ = study
    rows = summary_by_mode(res.trials, ["CLASSIC", "NASH_2", "NONE"])
    for row in rows:
        mine = [t["rms_mm"] for t in res.trials if t["mode"] == row["mode"]]
        assert row["n"] == len(mine) and math.isclose(row["rms_mm"], float(np.mean(mine)))
    none = next(r for r in rows if r["mode"] == "NONE")
    assert none["conflict_J"] == 0.0 and math.isnan(none["nfi"])  # NONE gives no force


def test_same_seed_same_files_content(short_protocol, tmp_path):
    lp = load_protocol(short_protocol)
    a = simulate_study(lp, participants=1, data_dir=tmp_path / "a", workers=1)
    b = simulate_study(lp, participants=1, data_dir=tmp_path / "b", workers=1)
    assert a.trials == b.trials
    ta = read_participant(tmp_path / "a" / "P01.h5").trials[0].load_samples()
    tb = read_participant(tmp_path / "b" / "P01.h5").trials[0].load_samples()
    assert all(np.array_equal(ta[k], tb[k]) for k in ta)


def test_cli_simulate_export_and_refusal_to_overwrite(short_protocol, tmp_path):
    data = tmp_path / "sim"
    r = runner.invoke(app, ["simulate", str(short_protocol), "--participants", "2", "--data", str(data),
                            "--workers", "1"])
    assert r.exit_code == 0, r.output
    assert "2 participant files" in r.output and "NASH_2" in r.output
    before = (data / "P01.h5").read_bytes()
    r = runner.invoke(app, ["simulate", str(short_protocol), "--participants", "2", "--data", str(data)])
    assert r.exit_code == 2 and "exist already" in r.output
    assert (data / "P01.h5").read_bytes() == before
    out = tmp_path / "trials.csv"
    r = runner.invoke(app, ["export", str(data), "--out", str(out)])
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader(line for line in out.read_text().splitlines() if not line.startswith("#")))
    assert len(rows) == 6 and {x["simulated"] for x in rows} == {"true"}


def test_scripted_answers_are_stored_and_flagged(short_protocol, tmp_path):
    lp = load_protocol(short_protocol)
    simulate_study(lp, participants=1, data_dir=tmp_path, workers=1, answers_path="protocols/answers-example.yaml")
    d = read_participant(tmp_path / "P01.h5")
    for t in d.trials:
        assert set(t.questionnaires) == {"soas", "tlx"} and t.questionnaires["soas"].scripted


@pytest.mark.parametrize("args, word", [(["--participants", "0"], "--participants"),
                                        (["--participants", "1", "--workers", "-1"], "--workers"),
                                        (["--participants", "1", "--compression", "zip"], "--compression")])
def test_bad_options_are_one_line_errors(short_protocol, tmp_path, args, word):
    r = runner.invoke(app, ["simulate", str(short_protocol), "--data", str(tmp_path), *args])
    assert r.exit_code == 2 and word in r.output and "Traceback" not in r.output


def test_export_never_overwrites_without_force_and_never_an_hdf5_file(study, tmp_path):
    _, data = study
    out = tmp_path / "precious.csv"
    out.write_text("precious\n")
    r = runner.invoke(app, ["export", str(data), "--out", str(out)])
    assert r.exit_code == 2 and "--force" in r.output and out.read_text() == "precious\n"
    r = runner.invoke(app, ["export", str(data), "--out", str(out), "--force"])
    assert r.exit_code == 0 and out.read_text() != "precious\n"
    other = tmp_path / "other.h5"
    other.write_bytes((data / "P02.h5").read_bytes())
    before = other.read_bytes()
    r = runner.invoke(app, ["export", str(data / "P01.h5"), "--out", str(other), "--force"])
    assert r.exit_code == 2 and "HDF5" in r.output and other.read_bytes() == before


def test_analyze_refuses_to_replace_an_earlier_analysis(study, tmp_path):
    _, data = study
    out = tmp_path / "analysis"
    assert runner.invoke(app, ["analyze", str(data), "--out", str(out)]).exit_code == 0
    stats = (out / "stats.json").read_bytes()
    r = runner.invoke(app, ["analyze", str(data), "--out", str(out)])
    assert r.exit_code == 2 and "already holds an analysis" in r.output
    assert (out / "stats.json").read_bytes() == stats
    assert runner.invoke(app, ["analyze", str(data), "--out", str(out), "--force"]).exit_code == 0
