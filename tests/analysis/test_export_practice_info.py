"""Practice trials and participant information in export and analyze (issue 20): out by
default, in with --include-practice / --with-info, identifying fields never; simulated
participants run the familiarization and fill the form from the population."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from typer.testing import CliRunner

from softnash_study import storage
from softnash_study.analysis.metrics import balanced_scores
from softnash_study.cli import app
from softnash_study.config.participant_info import check_value, ineligibility
from softnash_study.config.procedure import practice_seed
from softnash_study.config.protocol import load_protocol
from softnash_study.config.targets import generate_target

runner = CliRunner()
BLOCKS = """
participant_info:
  fields:
    - {name: handedness, type: choice, choices: [right, left, ambidextrous], eligible: [right],
       refusal: "Right-handed participants only."}
    - {name: age, type: integer, min: 18, max: 99, simulated_range: [20, 35]}
    - {name: initials, type: text, identifying: true}
familiarization:
  trials:
    - {mode: NONE, duration_s: 1.2}
    - {mode: first_scheduled, duration_s: 1.0}
"""


@pytest.fixture(scope="module")
def study(tmp_path_factory, quick_yaml):
    work = tmp_path_factory.mktemp("practice_export")
    text = quick_yaml.read_text().replace("  duration_s: 5 ", "  duration_s: 1.5 ", 1)
    assert "duration_s: 1.5" in text
    (work / "proc.yaml").write_text(text + BLOCKS)
    res = runner.invoke(app, ["simulate", str(work / "proc.yaml"), "-n", "3", "--data", str(work / "data"),
                              "--workers", "1"])
    assert res.exit_code == 0, res.output
    return work


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_simulated_files_hold_the_familiarization_and_simulated_information(study):
    p = load_protocol(study / "proc.yaml").protocol
    for path in sorted((study / "data").glob("*.h5")):
        d = storage.read_participant(path)
        assert storage.verify_file(path) == []
        first = d.schedule[0][0]
        assert [(s.mode, s.seed, s.duration_s) for s in d.practice_plan] == [
            ("NONE", practice_seed(p.study.seed, d.participant, 1), 1.2),
            (first, practice_seed(p.study.seed, d.participant, 2), 1.0)]
        assert [t.key for t in d.practice] == ["01_NONE", f"02_{first}"] and all(t.complete for t in d.practice)
        for t, slot in zip(d.practice, d.practice_plan):
            assert t.n_samples == round(slot.duration_s * p.trial.sample_rate_hz)
            tgt = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=t.n_samples,
                                  dt=p.trial.dt, seed=slot.seed)
            # the practice seed drives the target path (the batch simulator runs in float32)
            np.testing.assert_allclose(t.load_samples(["target"])["target"], tgt.position, rtol=1e-5, atol=1e-9)
        info = d.info
        assert info.source == "simulated" and info.simulated and info.identifying == ["initials"]
        form = p.participant_info
        assert ineligibility(form, info.values) is None  # only eligible answers: right-handed
        for f in form.fields:
            assert check_value(f, info.values[f.name]) == info.values[f.name]
        assert 20 <= info.values["age"] <= 35


def test_export_leaves_practice_and_information_out_by_default(study):
    out = study / "plain.csv"
    res = runner.invoke(app, ["export", str(study / "data"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    rows = read_csv(out)
    assert len(rows) == 3 * 3 and "practice" not in rows[0] and not any(c.startswith("info_") for c in rows[0])


def test_export_with_practice_and_information(study):
    plain = {(r["participant"], r["trial"]): r for r in read_csv(_export(study, "plain2.csv"))}
    rows = read_csv(_export(study, "all.csv", "--include-practice", "--with-info"))
    practice = [r for r in rows if r["practice"] == "true"]
    measured = [r for r in rows if r["practice"] == "false"]
    assert len(practice) == 3 * 2 and len(measured) == 3 * 3
    assert [r["trial"] for r in rows[:5]] == ["1", "2", "1", "2", "3"]  # each participant: practice first
    # BalancedScore: normalised over the measured trials alone, recomputed here from their rms and conflict
    bs = balanced_scores([float(r["rms_mm"]) for r in measured], [float(r["conflict_J"]) for r in measured])
    np.testing.assert_allclose([float(r["balanced_score"]) for r in measured], bs, rtol=1e-12)
    assert all(r["balanced_score"] == "" for r in practice)
    for r in measured:
        assert r["balanced_score"] == plain[(r["participant"], r["trial"])]["balanced_score"]
    for r in rows:
        d = storage.read_participant(study / "data" / f"{r['participant']}.h5")
        assert r["info_handedness"] == d.info.values["handedness"] and r["info_age"] == str(d.info.values["age"])
    assert not any("initials" in c for c in rows[0])  # identifying: never exported
    assert not any(r["info_handedness"] == "" for r in rows)


def test_analyze_never_reads_practice(study):
    from softnash_study.analysis.export import load_study

    table = load_study([study / "data"])
    assert len(table.rows) == 9 and not any(r["practice"] for r in table.rows)
    assert not table.include_practice and table.info_columns == []


def _export(study, name, *extra):
    out = study / name
    res = runner.invoke(app, ["export", str(study / "data"), "-o", str(out), *extra])
    assert res.exit_code == 0, res.output
    return out
