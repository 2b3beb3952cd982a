"""Filling in the participant information form: at the terminal (re-asking), from a file, simulated."""

from __future__ import annotations

import io

import pytest

from softnash_study.config.participant_info import ParticipantInfoForm, check_value, ineligibility
from softnash_study.questionnaires.info import InfoError, InfoInterrupted, ask_info, load_info_file, simulated_info

FORM = ParticipantInfoForm.model_validate({"title": "About you", "fields": [
    {"name": "handedness", "type": "choice", "choices": ["right", "left", "ambidextrous"], "eligible": ["right"],
     "refusal": "Right-handed participants only."},
    {"name": "age", "type": "integer", "min": 18, "max": 99, "prompt": "How old are you?"},
    {"name": "experience", "type": "choice", "choices": ["none", "some", "regular"]},
    {"name": "initials", "type": "text", "required": False, "identifying": True},
]})


def run(lines: str):
    out = io.StringIO()
    values = ask_info(FORM, stdin=io.StringIO(lines), stdout=out)
    return values, out.getvalue()


def test_invalid_answers_are_refused_and_asked_again():
    values, text = run("left-ish\nright\n17\nforty\n42\n2\n\ny\n")
    assert values == {"handedness": "right", "age": 42, "experience": "some"}
    assert "'left-ish' is not one of the answers" in text
    assert "17 is out of range: enter a whole number from 18 to 99." in text
    assert "'forty' is not a whole number" in text
    assert text.count("2. How old are you?") == 1  # the same field asked again, not the form
    assert "initials" not in values  # optional and left empty


def test_back_and_change_at_the_summary():
    # b at age goes back to handedness; at the summary, 2 changes the age
    values, text = run("left\nb\nright\n30\nnone\nAB\n2\n31\ny\n")
    assert values == {"handedness": "right", "age": 31, "experience": "none", "initials": "AB"}
    assert "(your previous answer: left)" in text and "(your previous answer: 30)" in text


def test_end_of_input_interrupts_without_answers():
    with pytest.raises(InfoInterrupted, match="nothing was stored"):
        run("right\n")


def test_info_file_is_checked_with_one_line_errors(tmp_path):
    p = tmp_path / "info.yaml"
    p.write_text("handedness: right\nage: 30\nexperience: regular\n")
    assert load_info_file(p, FORM) == {"handedness": "right", "age": 30, "experience": "regular"}
    cases = [("handedness: right\nage: 17\nexperience: none\n", "age: must be a whole number from 18 to 99, got 17 (line 2)"),
             ("handedness: right\nage: 30\nexperience: none\nhand: x\n", "hand: unknown field (the form has"),
             ("handedness: right\nexperience: none\n", "age: required"),
             ("- right\n", "must be a mapping of field: value"),
             ("handedness: right\nage: 30\nexperience: lots\n", "experience: must be one of none, some, regular, got 'lots' (line 3)")]
    for text, msg in cases:
        p.write_text(text)
        with pytest.raises(InfoError) as exc:
            load_info_file(p, FORM)
        assert msg in str(exc.value) and str(exc.value).startswith(str(p)) and "\n" not in str(exc.value)


def test_simulated_answers_are_valid_eligible_and_seeded():
    drawn = [simulated_info(FORM, seed=s, participant=f"S{s:02d}") for s in range(200)]
    for d in drawn:
        for f in FORM.fields:
            if f.name in d:
                assert check_value(f, d[f.name]) == d[f.name]
        assert ineligibility(FORM, d) is None
    ages = [d["age"] for d in drawn]
    assert min(ages) >= 18 and max(ages) <= 99 and len(set(ages)) > 30
    assert {d["experience"] for d in drawn} == {"none", "some", "regular"}
    assert simulated_info(FORM, seed=5, participant="S05") == drawn[5]
