"""The participant information form (``participant_info:`` in a protocol) and its answer rules.

A form declares fields, each with a type and its constraint::

    participant_info:
      title: About you
      fields:
        - {name: handedness, type: choice, choices: [right, left, ambidextrous],
           eligible: [right], refusal: "This study includes right-handed participants only."}
        - {name: age, type: integer, min: 18, max: 99}
        - {name: haptic_experience, type: choice, choices: [none, some, regular]}
        - {name: initials, type: text, required: false, identifying: true}

Types: ``integer`` (optional ``min``/``max``), ``choice`` (``choices``), ``text``
(one line, at most ``max_length`` characters) and ``boolean`` (yes/no).
``required`` (default true) refuses an empty answer.  ``eligible`` (choice and
boolean fields) lists the answers that admit a participant; any other answer ends
the session before anything is stored, with ``refusal`` as the note.  Fields marked
``identifying: true`` are stored in the participant file but never exported.

:func:`parse_answer` reads one typed line (the terminal), :func:`check_value` one
value from a YAML file (``--info``); both return the value or the reason it is
refused.  :func:`ineligibility` says why a complete set of answers excludes the
participant.
"""

from __future__ import annotations

import math
import re
from typing import Any, Literal, Optional, Union

from pydantic import Field, field_validator, model_validator

from softnash_study.config.protocol_base import _Model

__all__ = ["InfoField", "Invalid", "ParticipantInfoForm", "RESERVED_ATTRS", "check_value", "describe", "ineligibility", "ineligible_field",
           "parse_answer"]

FIELD_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
#: attributes of /participant that describe the form's answers, not answers: no field may take these names
RESERVED_ATTRS = ("fields", "identifying", "source", "recorded", "simulated")
TRUE_WORDS = ("y", "yes", "true")
FALSE_WORDS = ("n", "no", "false")


class Invalid(str):
    """The reason an answer is refused (a ``str``; a valid answer is returned as its value instead)."""


class InfoField(_Model):
    """One field of the participant information form."""

    name: str = Field(description="Field id, lower case (an attribute of /participant, column info_<name> in exports).")
    type: Literal["integer", "choice", "text", "boolean"]
    prompt: Optional[str] = Field(None, description="Question shown at the terminal (default: the name in words).")
    min: Optional[int] = Field(None, description="Smallest allowed value (integer fields).")
    max: Optional[int] = Field(None, description="Largest allowed value (integer fields).")
    choices: Optional[list[str]] = Field(None, min_length=2, description="Allowed answers (choice fields).")
    max_length: int = Field(200, ge=1, le=10000, description="Longest allowed answer, characters (text fields).")
    required: bool = Field(True, description="An empty answer is refused.")
    identifying: bool = Field(False, description="Stored in the file but never exported (names, initials, ...).")
    eligible: Optional[list[Union[bool, str]]] = Field(
        None, min_length=1, description="Answers that admit a participant (choice and boolean fields).")
    refusal: Optional[str] = Field(None, description="Note shown when an answer is not eligible.")
    simulated_range: Optional[list[int]] = Field(
        None, min_length=2, max_length=2, description="[low, high] simulated participants draw from (integer fields).")

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not FIELD_NAME.match(v):
            raise ValueError("must be lower case letters, digits and '_', starting with a letter")
        if v in RESERVED_ATTRS:
            raise ValueError(f"is reserved ({', '.join(RESERVED_ATTRS)} describe the form in the file)")
        return v

    @field_validator("min", "max", mode="before")
    @classmethod
    def _integer_bound(cls, v):
        if isinstance(v, bool) or (v is not None and not isinstance(v, int)):
            raise ValueError("must be an integer")
        return v

    @field_validator("choices")
    @classmethod
    def _choices(cls, v: Optional[list[str]]) -> Optional[list[str]]:
        if v is None:
            return v
        seen: dict[str, int] = {}
        for i, c in enumerate(v):
            if not c.strip() or c != c.strip():
                raise ValueError(f"[{i}]: must be a non-empty word without leading or trailing spaces, got {c!r}")
            if c.isdigit():
                raise ValueError(f"[{i}]: must not be a number (numbers pick a choice at the terminal), got {c!r}")
            if c.lower() in seen:
                raise ValueError(f"[{i}]: must be unique (ignoring case; also [{seen[c.lower()]}]), got {c!r}")
            seen[c.lower()] = i
        return v

    @model_validator(mode="after")
    def _settings_fit_type(self) -> "InfoField":
        t = self.type
        if t != "integer" and (self.min is not None or self.max is not None):
            raise ValueError(f"min: applies only to integer fields, not to type {t}")
        if self.min is not None and self.max is not None and self.min > self.max:
            raise ValueError(f"max: must be >= min ({self.min}), got {self.max}")
        if self.simulated_range is not None:
            self._check_simulated_range()
        if (t == "choice") != (self.choices is not None):
            raise ValueError("choices: required for a choice field" if t == "choice"
                             else f"choices: applies only to choice fields, not to type {t}")
        if self.eligible is not None:
            self._check_eligible()
        elif self.refusal is not None:
            raise ValueError("refusal: applies only with eligible (the answers that admit a participant)")
        return self

    def _check_simulated_range(self) -> None:
        lo, hi = self.simulated_range
        if self.type != "integer":
            raise ValueError(f"simulated_range: applies only to integer fields, not to type {self.type}")
        if lo > hi or (self.min is not None and lo < self.min) or (self.max is not None and hi > self.max):
            raise ValueError(f"simulated_range: must be [low, high] with low <= high inside min..max, got {[lo, hi]}")

    def _check_eligible(self) -> None:
        if self.type not in ("choice", "boolean"):
            raise ValueError(f"eligible: applies only to choice and boolean fields, not to type {self.type}")
        if not self.required:
            raise ValueError("eligible: needs required: true (an empty answer would pass the check)")
        for i, e in enumerate(self.eligible):
            if self.type == "boolean" and not isinstance(e, bool):
                raise ValueError(f"eligible[{i}]: must be true or false, got {e!r}")
            if self.type == "choice" and (isinstance(e, bool) or e not in self.choices):
                raise ValueError(f"eligible[{i}]: must be one of the choices ({', '.join(self.choices)}), got {e!r}")

    @property
    def question(self) -> str:
        """The prompt shown at the terminal."""
        return self.prompt or self.name.replace("_", " ").capitalize()


class ParticipantInfoForm(_Model):
    """The participant information form, asked once at the start of a new session."""

    title: str = Field("About you", min_length=1, description="Heading shown above the form.")
    instructions: str = Field("", description="Text shown before the first field.")
    fields: list[InfoField] = Field(min_length=1, description="The fields, in the order asked.")

    @model_validator(mode="after")
    def _unique_names(self) -> "ParticipantInfoForm":
        names = [f.name for f in self.fields]
        for j, name in enumerate(names):
            if name in names[:j]:
                raise ValueError(f"fields[{j}].name: must be unique (also fields[{names.index(name)}].name)")
        return self

    def field(self, name: str) -> InfoField:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)

    @property
    def exported(self) -> list[str]:
        """Names of the fields that exports may show (not identifying), in form order."""
        return [f.name for f in self.fields if not f.identifying]


def describe(field: InfoField) -> str:
    """What an answer must be, in words: ``a whole number from 18 to 99``, ``right, left, ambidextrous or 1-3``."""
    if field.type == "integer":
        if field.min is not None and field.max is not None:
            return f"a whole number from {field.min} to {field.max}"
        if field.min is not None:
            return f"a whole number of at least {field.min}"
        if field.max is not None:
            return f"a whole number of at most {field.max}"
        return "a whole number"
    if field.type == "choice":
        c = field.choices
        return ", ".join(c) + f" or 1-{len(c)}"
    if field.type == "boolean":
        return "y or n"
    return f"one line of at most {field.max_length} characters"


def _check_integer(field: InfoField, value: int) -> Union[int, Invalid]:
    if (field.min is not None and value < field.min) or (field.max is not None and value > field.max):
        return Invalid(f"{value} is out of range: enter {describe(field)}.")
    return value


def parse_answer(field: InfoField, text: str) -> Union[int, str, bool, None, Invalid]:
    """The value typed in ``text``: int, str or bool; None for an empty optional answer;
    an :class:`Invalid` (the reason, one sentence) when it is refused."""
    s = text.strip()
    if not s:
        return None if not field.required else Invalid(f"An answer is required: enter {describe(field)}.")
    if field.type == "integer":
        try:
            return _check_integer(field, int(s))
        except ValueError:
            return Invalid(f"{s!r} is not a whole number: enter {describe(field)}.")
    if field.type == "choice":
        if s.isdigit() and 1 <= int(s) <= len(field.choices):
            return field.choices[int(s) - 1]
        for c in field.choices:
            if c.lower() == s.lower():
                return c
        return Invalid(f"{s!r} is not one of the answers: enter {describe(field)}.")
    if field.type == "boolean":
        if s.lower() in TRUE_WORDS:
            return True
        if s.lower() in FALSE_WORDS:
            return False
        return Invalid(f"{s!r} is not yes or no: enter {describe(field)}.")
    if len(s) > field.max_length:
        return Invalid(f"The answer has {len(s)} characters: enter {describe(field)}.")
    return s


def check_value(field: InfoField, value: Any) -> Union[int, str, bool, None, Invalid]:
    """A value as given in a YAML file: the value, None (absent optional), or an :class:`Invalid`."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return None if not field.required else Invalid(f"required: must be {describe(field)}")
    if field.type == "integer":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                (isinstance(value, float) and not (math.isfinite(value) and value == int(value))):
            return Invalid(f"must be {describe(field)}, got {value!r}")
        checked = _check_integer(field, int(value))
        return checked if not isinstance(checked, Invalid) else Invalid(f"must be {describe(field)}, got {value}")
    if field.type == "boolean":
        return value if isinstance(value, bool) else Invalid(f"must be true or false, got {value!r}")
    if field.type == "choice":
        match = [c for c in field.choices if isinstance(value, str) and c.lower() == value.strip().lower()]
        return match[0] if match else Invalid(f"must be one of {', '.join(field.choices)}, got {value!r}")
    if not isinstance(value, str) or "\n" in value.strip() or len(value.strip()) > field.max_length:
        return Invalid(f"must be {describe(field)}, got {value!r}")
    return value.strip()


def _shown(value: Any) -> str:
    return ("yes" if value else "no") if isinstance(value, bool) else str(value)


def ineligible_field(form: ParticipantInfoForm, values: dict[str, Any]) -> Optional[InfoField]:
    """The first field whose answer the protocol does not admit (``eligible``), or None."""
    for f in form.fields:
        if f.eligible is not None and f.name in values and values[f.name] not in f.eligible:
            return f
    return None


def ineligibility(form: ParticipantInfoForm, values: dict[str, Any]) -> Optional[str]:
    """Why the answers exclude the participant (the first failing field), or None.

    E.g. ``handedness is 'left'; this protocol admits only: right. This study includes
    right-handed participants only.``
    """
    f = ineligible_field(form, values)
    if f is None:
        return None
    allowed = ", ".join(_shown(e) for e in f.eligible)
    note = f" {' '.join(f.refusal.split())}" if f.refusal else ""
    return f"{f.name} is {_shown(values[f.name])!r}; this protocol admits only: {allowed}.{note}"
