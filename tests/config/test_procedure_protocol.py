"""The procedure blocks in a protocol file: one-line errors with lines, what validate prints, the shipped paper protocol, stable hashes."""

from __future__ import annotations

import hashlib
import json

import pytest
from typer.testing import CliRunner

from softnash_study.cli import app
from softnash_study.config.participant_info import ineligibility
from softnash_study.config.protocol import canonical_json, load_protocol, parse_protocol
from softnash_study.config.schedule import check_schedule_matches, load_schedule
from softnash_study.errors import ProtocolError

runner = CliRunner()

CASES = [
    ("familiarization:\n  trials:\n    - {mode: NONE, duration_s: 10}\n    - {mode: NASH_9, duration_s: 10}\n",
     "familiarization.trials[1].mode: must be a mode of the protocol (CLASSIC, NASH_2, NONE) or first_scheduled, "
     "got NASH_9", 4),
    ("familiarization:\n  trials:\n    - {mode: NONE, duration_s: 0.5}\n",
     "familiarization.trials[0].duration_s: must be at least the fades", 3),
    ("familiarization:\n  trials:\n    - {mode: NONE, duration: 10}\n",
     "familiarization.trials[0].duration: unknown key", 3),
    ("breaks:\n  after_each_trial_s: -3\n", "breaks.after_each_trial_s: must be >= 0, got -3", 2),
    ("breaks:\n  every_n_trials: 2\n", "breaks: duration_s: required with every_n_trials", 1),
    ("participant_info:\n  fields:\n    - {name: age, type: integer, min: 18, max: 5}\n",
     "participant_info.fields[0].max: must be >= min (18), got 5", 3),
    ("participant_info:\n  fields:\n    - name: hand\n      type: choice\n      choices: [right, left]\n"
     "      eligible: [rigth]\n", "participant_info.fields[0].eligible[0]: must be one of the choices (right, left)", 6),
    ("participant_info:\n  fields:\n    - {name: hand, type: date}\n",
     "participant_info.fields[0].type: must be 'integer', 'choice', 'text' or 'boolean', got date", 3),
]


@pytest.mark.parametrize("extra, message, line_in_block", CASES)
def test_bad_blocks_give_one_line_naming_field_value_and_line(tmp_path, quick_yaml, extra, message, line_in_block):
    base = quick_yaml.read_text()
    line = base.count("\n") + line_in_block
    path = tmp_path / "p.yaml"
    path.write_text(base + extra)
    with pytest.raises(ProtocolError) as exc:
        load_protocol(path)
    text = str(exc.value)
    assert message in text and f"(line {line})" in text and "\n" not in text
    res = runner.invoke(app, ["validate", str(path)])
    assert res.exit_code == 2 and res.output.count("Error:") == 1 and message in res.output


def test_validate_prints_the_procedure_and_the_planned_length(tmp_path, quick_yaml):
    from softnash_study.config.duration import CONFIRM_S, INFO_FIELD_S, ITEM_S, format_duration

    blocks = ("participant_info:\n  fields:\n"
              "    - {name: handedness, type: choice, choices: [right, left], eligible: [right]}\n"
              "    - {name: age, type: integer, min: 18, max: 99}\n"
              "familiarization:\n  trials:\n    - {mode: NONE, duration_s: 20}\n"
              "    - {mode: first_scheduled, duration_s: 10}\n"
              "breaks:\n  after_each_trial_s: 30\n  every_n_trials: 2\n  duration_s: 100\n")
    path = tmp_path / "p.yaml"
    path.write_text(quick_yaml.read_text() + blocks)
    res = runner.invoke(app, ["validate", str(path)])
    assert res.exit_code == 0, res.output
    assert "practice       2 trials: NONE 20 s, first scheduled mode 10 s" in res.output
    assert "breaks         30 s after each trial, 100 s after every 2 trials" in res.output
    assert "participant    2 fields (handedness, age); admits only handedness right" in res.output
    # 3 modes: countdown 3 s + 5 s each; SoAS 10 and TLX 6 items; breaks b(1) = 30, b(2) = 100, none after 3
    t_q = (10 + 6) * ITEM_S + 2 * CONFIRM_S
    total = 2 * INFO_FIELD_S + (3 + 20) + (3 + 10) + 3 * (3 + 5) + 3 * t_q + 30 + 100

    line = [ln for ln in res.output.splitlines() if ln.strip().startswith("total")]
    assert line and line[0].split(None, 1)[1].strip() == format_duration(total)
    assert "breaks" in res.output and format_duration(130) in res.output


def test_the_paper_protocol_declares_the_whole_procedure(omega6_yaml, repo_root):
    p = load_protocol(omega6_yaml).protocol
    assert [f.name for f in p.participant_info.fields] == ["handedness", "age", "haptic_experience"]
    form = p.participant_info
    ok = {"handedness": "right", "age": 30, "haptic_experience": "none"}
    assert ineligibility(form, ok) is None
    why = ineligibility(form, {**ok, "handedness": "left"})
    assert why.startswith("handedness is 'left'; this protocol admits only: right.") and "right-handed" in why
    assert ineligibility(form, {**ok, "handedness": "ambidextrous"}) is not None
    assert p.familiarization.trials and all(t.mode in p.mode_names for t in p.familiarization.trials)
    assert p.familiarization.questionnaires is False
    assert p.breaks.after_each_trial_s > 0 and p.breaks.every_n_trials == 4
    # the shipped schedule was made for this protocol as it is now
    lp = load_protocol(omega6_yaml)
    check_schedule_matches(load_schedule(repo_root / "schedules" / "softnash-omega6-n12.yaml"), lp)
    res = runner.invoke(app, ["validate", str(omega6_yaml)])
    assert res.exit_code == 0
    assert "admits only handedness right" in res.output and "breaks         30 s after each trial" in res.output
    assert "familiarization (1 practice trial)" in res.output and "total" in res.output


def test_absent_blocks_are_not_in_the_hash_and_given_ones_are(quick_yaml):
    blocks = ("participant_info", "familiarization", "breaks")
    lp = load_protocol(quick_yaml)
    assert all(getattr(lp.protocol, b) is None for b in blocks)
    assert not any(b in json.loads(canonical_json(lp.protocol)) for b in blocks)
    text = quick_yaml.read_text() + "breaks:\n  after_each_trial_s: 30\n"
    withb = parse_protocol(text)
    assert json.loads(canonical_json(withb))["breaks"]["after_each_trial_s"] == 30
    assert load_protocol(quick_yaml).sha256 == hashlib.sha256(canonical_json(lp.protocol).encode()).hexdigest()
    assert hashlib.sha256(canonical_json(withb).encode()).hexdigest() != lp.sha256
