"""The participant information form: the field schema, typed answers, file values and eligibility."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from softnash_study.config.participant_info import (
    InfoField,
    Invalid,
    ParticipantInfoForm,
    check_value,
    ineligibility,
    parse_answer,
)

PAPER = {"fields": [
    {"name": "handedness", "type": "choice", "choices": ["right", "left", "ambidextrous"], "eligible": ["right"],
     "refusal": "The paper tested right-handed participants only."},
    {"name": "age", "type": "integer", "min": 18, "max": 99},
    {"name": "haptic_experience", "type": "choice", "choices": ["none", "some", "regular"]},
    {"name": "consent", "type": "boolean", "eligible": [True]},
    {"name": "initials", "type": "text", "required": False, "identifying": True, "max_length": 4},
]}


@pytest.fixture
def form():
    return ParticipantInfoForm.model_validate(PAPER)


def test_typed_answers_are_parsed_or_refused_with_the_reason(form):
    age, hand, consent, initials = (form.field(n) for n in ("age", "handedness", "consent", "initials"))
    assert parse_answer(age, " 42 ") == 42
    for text, reason in [("17", "out of range"), ("100", "out of range"), ("4.5", "not a whole number"),
                         ("", "required"), ("abc", "not a whole number")]:
        got = parse_answer(age, text)
        assert isinstance(got, Invalid) and reason in got and "18 to 99" in got
    assert parse_answer(hand, "Left") == "left" and parse_answer(hand, "3") == "ambidextrous"
    assert isinstance(parse_answer(hand, "4"), Invalid) and isinstance(parse_answer(hand, "sinister"), Invalid)
    assert parse_answer(consent, "YES") is True and parse_answer(consent, "n") is False
    assert isinstance(parse_answer(consent, "maybe"), Invalid)
    assert parse_answer(initials, "") is None  # optional: no answer
    assert parse_answer(initials, "AB") == "AB" and isinstance(parse_answer(initials, "ABCDE"), Invalid)


def test_file_values_keep_their_yaml_type(form):
    age, hand, consent = form.field("age"), form.field("handedness"), form.field("consent")
    assert check_value(age, 30) == 30 and check_value(age, 30.0) == 30
    for bad in (True, "30", 30.5, 17, None):
        assert isinstance(check_value(age, bad), Invalid), bad
    assert check_value(hand, "RIGHT") == "right" and isinstance(check_value(hand, 1), Invalid)
    assert check_value(consent, True) is True and isinstance(check_value(consent, "yes"), Invalid)
    assert check_value(form.field("initials"), None) is None


def test_eligibility_names_the_field_the_answer_and_the_note(form):
    ok = {"handedness": "right", "age": 30, "haptic_experience": "none", "consent": True}
    assert ineligibility(form, ok) is None
    why = ineligibility(form, {**ok, "handedness": "left"})
    assert why.startswith("handedness is 'left'; this protocol admits only: right.") and "right-handed" in why
    assert ineligibility(form, {**ok, "consent": False}).startswith("consent is 'no'")
    assert form.exported == ["handedness", "age", "haptic_experience", "consent"]


@pytest.mark.parametrize("field, match", [
    ({"name": "Age", "type": "integer"}, "lower case"),
    ({"name": "source", "type": "text"}, "reserved"),
    ({"name": "x", "type": "choice"}, "choices: required"),
    ({"name": "x", "type": "text", "choices": ["a", "b"]}, "applies only to choice"),
    ({"name": "x", "type": "choice", "choices": ["a", "A"]}, "unique"),
    ({"name": "x", "type": "choice", "choices": ["a", "2"]}, "must not be a number"),
    ({"name": "x", "type": "integer", "min": 5, "max": 1}, "max: must be >= min"),
    ({"name": "x", "type": "integer", "min": 1.5}, "must be an integer"),
    ({"name": "x", "type": "integer", "min": True}, "not true/false"),
    ({"name": "x", "type": "text", "min": 1}, "applies only to integer"),
    ({"name": "x", "type": "integer", "eligible": ["1"]}, "only to choice and boolean"),
    ({"name": "x", "type": "choice", "choices": ["a", "b"], "eligible": ["c"]}, "must be one of the choices"),
    ({"name": "x", "type": "boolean", "eligible": ["yes"]}, "must be true or false"),
    ({"name": "x", "type": "boolean", "eligible": [True], "required": False}, "needs required: true"),
    ({"name": "x", "type": "boolean", "refusal": "no"}, "applies only with eligible"),
    ({"name": "x", "type": "date"}, "Input should be"),
])
def test_bad_fields_are_refused(field, match):
    with pytest.raises(ValidationError, match=match):
        InfoField.model_validate(field)


def test_field_names_are_unique():
    with pytest.raises(ValidationError, match=r"fields\[1\].name: must be unique"):
        ParticipantInfoForm.model_validate({"fields": [{"name": "a", "type": "text"}, {"name": "a", "type": "text"}]})
