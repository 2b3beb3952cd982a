"""`softnash simulate` on an adaptive protocol writes files that export and analyze read like real sessions.

Correctness here is the optimiser's own definition: every stored choice is what the optimiser
chooses from the history stored before it (rebuilt from the file alone), the stored
recommendation is the optimiser's recommendation from the stored history, the metrics stored
for the objective are those of the stored samples, the comparison order is counterbalanced and
the RECOMMENDED trials ran at the stored recommended tau.
"""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from softnash_study import storage
from softnash_study.analysis.metrics import trial_metrics
from softnash_study.analysis.table import BASE_COLUMNS, TAIL_COLUMNS, TUNING_COLUMNS
from softnash_study.cli import app
from softnash_study.config.protocol import parse_protocol
from softnash_study.errors import InputError, StorageError
from softnash_study.tuning import objective, optimiser
from softnash_study.tuning.history import history, tune_trials

ROOT = Path(__file__).resolve().parents[2]


def small_adaptive(tmp_path: Path, *, tlx: bool = False) -> Path:
    """The shipped adaptive protocol, shortened: 1.5 s trials, 4 tuning trials, 1 comparison pair."""
    text = (ROOT / "protocols" / "softnash-adaptive.yaml").read_text()
    text = re.sub(r"duration_s: 20 ", "duration_s: 1.5 ", text)
    text = re.sub(r"tuning_trials: 10 ", "tuning_trials: 4 ", text)
    text = re.sub(r"comparison_trials: 2 ", "comparison_trials: 1 ", text)
    text = re.sub(r"initial_trials: 3 ", "initial_trials: 2 ", text)
    text = re.sub(r"restarts: 3 ", "restarts: 1 ", text)
    if not tlx:
        text = re.sub(r"\n    tlx: \{weight: 0.5, scale: 50.0\}[^\n]*", "", text)
    path = tmp_path / "adaptive.yaml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("adaptive")
    proto = small_adaptive(tmp)
    data = tmp / "data"
    result = CliRunner().invoke(app, ["simulate", str(proto), "-n", "2", "--data", str(data)])
    assert result.exit_code == 0, result.output
    return proto, data


def test_every_stored_choice_is_the_optimisers_choice_from_the_stored_history(study):
    proto, data = study
    tuning = parse_protocol(proto.read_text()).tuning
    for f in sorted(data.glob("*.h5")):
        d = storage.read_participant(f)
        taus, rows = history(tuning, d.trials)
        assert len(taus) == tuning.tuning_trials
        for k, t in enumerate(tune_trials(d.trials)):
            again = optimiser.choose_next(tuning, d.participant, taus[:k], list(objective.costs(tuning, rows[:k])))
            assert t.tau == again.tau
            assert t.attrs["tuning_method"] == again.method
            for name, want in (("acquisition", again.acquisition), ("posterior_mean", again.mean),
                               ("posterior_sd", again.sd)):
                got = t.attrs[f"tuning_{name}"]
                assert (math.isnan(got) and math.isnan(want)) or got == pytest.approx(want, rel=1e-9)
        rec = optimiser.recommend(tuning, d.participant, taus, list(objective.costs(tuning, rows)))
        assert d.tuning["recommended_tau"] == rec.tau and d.tuning["tuning_trials"] == tuning.tuning_trials
        assert (d.tuning["tau_low"], d.tuning["tau_high"]) == (rec.tau_low, rec.tau_high)


def test_the_stored_objective_metrics_are_those_of_the_stored_samples(study):
    _, data = study
    d = storage.read_participant(sorted(data.glob("*.h5"))[0])
    for t in tune_trials(d.trials):
        m = trial_metrics(t.load_samples(), dt=1.0 / t.attrs["sample_rate_hz"])
        assert t.attrs["tuning_rms_mm"] == pytest.approx(m.rms_mm, rel=1e-5)
        assert t.attrs["tuning_conflict_J"] == pytest.approx(m.conflict_J, rel=1e-4)


def test_comparison_is_counterbalanced_and_runs_at_the_recommended_tau(study):
    _, data = study
    orders = []
    for f in sorted(data.glob("*.h5")):
        d = storage.read_participant(f)
        comp = [t for t in d.trials if t.mode != "TUNE"]
        orders.append([t.mode for t in comp])
        for t in comp:
            if t.mode == "RECOMMENDED":
                assert t.kind == "softnash" and t.tau == d.tuning["recommended_tau"]
            else:
                assert t.mode == "CLASSIC" and math.isnan(t.tau)
        assert storage.verify_file(f) == []
    assert orders == [["CLASSIC", "RECOMMENDED"], ["RECOMMENDED", "CLASSIC"]]


def test_export_appends_the_tuning_columns_at_the_end(study, tmp_path):
    _, data = study
    out = tmp_path / "t.csv"
    result = CliRunner().invoke(app, ["export", str(data), "--out", str(out)])
    assert result.exit_code == 0, result.output
    rows = list(csv.DictReader(out.open()))
    header = out.open().readline().strip().split(",")
    assert header[:len(BASE_COLUMNS)] == BASE_COLUMNS and header[-len(TUNING_COLUMNS):] == TUNING_COLUMNS
    assert header[len(BASE_COLUMNS):len(BASE_COLUMNS) + len(TAIL_COLUMNS)] == TAIL_COLUMNS
    for f in sorted(data.glob("*.h5")):
        d = storage.read_participant(f)
        mine = [r for r in rows if r["participant"] == d.participant]
        assert len(mine) == len(d.schedule)
        tune = [r for r in mine if r["mode"] == "TUNE"]
        assert [int(r["tuning_index"]) for r in tune] == list(range(1, len(tune) + 1))
        assert [float(r["tau"]) for r in tune] == [t.tau for t in tune_trials(d.trials)]
        assert all(r["tuning_index"] == "" for r in mine if r["mode"] != "TUNE")
        assert {float(r["recommended_tau"]) for r in mine} == {d.tuning["recommended_tau"]}


def test_analyze_reports_the_recommendations_and_the_comparison(study, tmp_path):
    _, data = study
    out = tmp_path / "an"
    result = CliRunner().invoke(app, ["analyze", str(data), "--out", str(out)])
    assert result.exit_code == 0, result.output
    stats = json.loads((out / "stats.json").read_text())
    assert stats["mode_order"] == ["CLASSIC", "RECOMMENDED"]  # the tuning trials are not a mode of the tests
    recs = {}
    for f in sorted(data.glob("*.h5")):
        d = storage.read_participant(f)
        recs[d.participant] = d.tuning["recommended_tau"]
    people = {p["participant"]: p for p in stats["tuning"]["participants"]}
    assert {k: p["recommendation"]["recommended_tau"] for k, p in people.items()} == recs
    assert stats["tuning"]["recommended_tau"]["median"] == pytest.approx(float(np.median(list(recs.values()))))
    for p in people.values():  # the posterior rebuilt from the file has its minimum at the stored recommendation
        assert p["grid"][int(np.argmin(p["post_mean"]))] == p["recommendation"]["recommended_tau"]
    # the paired test of RECOMMENDED against CLASSIC, recomputed with scipy from the exported cell means
    from scipy.stats import ttest_rel

    csv_out = tmp_path / "t.csv"
    assert CliRunner().invoke(app, ["export", str(data), "--out", str(csv_out)]).exit_code == 0
    rows = list(csv.DictReader(csv_out.open()))
    cell = {m: [np.mean([float(r["rms_mm"]) for r in rows if r["participant"] == p and r["mode"] == m])
                for p in sorted(recs)] for m in ("CLASSIC", "RECOMMENDED")}
    want = ttest_rel(cell["RECOMMENDED"], cell["CLASSIC"])
    (c,) = stats["metrics"]["rms_mm"]["paired"]["contrasts"]
    assert c["mode"] == "RECOMMENDED" and c["n"] == len(recs)
    assert c["t"] == pytest.approx(want.statistic, rel=1e-9) and c["p"] == pytest.approx(want.pvalue, rel=1e-9)
    assert (out / "fig_tuning_tau_by_trial.png").exists() and (out / "fig_tuning_posterior.png").exists()
    assert "## Adaptive tuning" in (out / "report.md").read_text()


def test_a_rating_objective_needs_scripted_answers(tmp_path):
    proto = small_adaptive(tmp_path, tlx=True)
    result = CliRunner().invoke(app, ["simulate", str(proto), "-n", "1", "--data", str(tmp_path / "d")])
    assert result.exit_code == 2
    assert result.stderr.startswith("Error: tuning.objective:") and result.stderr.count("\n") == 1
    assert "--answers" in result.stderr and not (tmp_path / "d").exists()


def test_a_recommendation_is_stored_once(study, tmp_path):
    import shutil

    _, data = study
    f = tmp_path / "P01.h5"
    shutil.copy(sorted(data.glob("*.h5"))[0], f)
    before = storage.read_participant(f).tuning
    again = dict(before, recommended_tau=1.0)
    with pytest.raises(StorageError, match="never replaced"):
        storage.commit_recommendation(f, again)
    assert storage.read_participant(f).tuning == before
    with pytest.raises(InputError, match="recommendation.recommended_tau"):
        storage.commit_recommendation(f, dict(before, recommended_tau=float("nan")))



def test_scripted_ratings_enter_the_objective_and_the_stored_history(tmp_path):
    proto = small_adaptive(tmp_path, tlx=True)
    answers = tmp_path / "answers.yaml"
    answers.write_text("soas: [5, 5, 3, 6, 3, 5, 3, 2, 5, 3]\ntlx: [35, 20, 30, 25, 40, 20]\n"
                       "trials:\n  2: {tlx: [90, 90, 90, 90, 90, 90]}\n  3: {tlx: [0, 0, 0, 0, 0, 0]}\n")
    data = tmp_path / "d"
    result = CliRunner().invoke(app, ["simulate", str(proto), "-n", "1", "--data", str(data), "--answers", str(answers)])
    assert result.exit_code == 0, result.output
    tuning = parse_protocol(proto.read_text()).tuning
    d = storage.read_participant(data / "P01.h5")
    taus, rows = history(tuning, d.trials)
    assert [r["tlx"] for r in rows[:3]] == pytest.approx([170 / 6, 90.0, 0.0])  # Raw TLX: the mean of the six answers
    for k, t in enumerate(tune_trials(d.trials)):
        again = optimiser.choose_next(tuning, d.participant, taus[:k], list(objective.costs(tuning, rows[:k])))
        assert t.tau == again.tau
    rec = optimiser.recommend(tuning, d.participant, taus, list(objective.costs(tuning, rows)))
    assert d.tuning["recommended_tau"] == rec.tau


def test_status_shows_the_recommendation_but_not_for_a_blind_file(study, tmp_path):
    import shutil

    import h5py

    from softnash_study.session.status import participant_status

    _, data = study
    src = sorted(data.glob("*.h5"))[0]
    d = storage.read_participant(src)
    st = participant_status(src)
    assert st.recommended_tau == d.tuning["recommended_tau"] and st.tuning_done == 4
    assert st.recommended_range == [d.tuning["tau_low"], d.tuning["tau_high"]]
    result = CliRunner().invoke(app, ["status", str(data)])
    assert result.exit_code == 0 and "recommended tau" in result.output
    blind = tmp_path / src.name
    shutil.copy(src, blind)
    with h5py.File(blind, "r+") as f:  # as a blind session records it
        f.attrs["blind"] = True
    st = participant_status(blind)
    assert st.recommended_tau is None and st.recommended_range is None and st.tuning_done == 4
