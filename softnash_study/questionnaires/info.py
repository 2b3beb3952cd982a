"""Filling in the participant information form: at the terminal, from a file (``--info``), or simulated.

:func:`ask_info` asks the fields one by one as the questionnaires do: an invalid
answer is refused with the reason and the field asked again, ``b`` goes back one
field, and a summary is confirmed with ``y`` (or a field number changes that field).
End of input or Ctrl-C raises :class:`InfoInterrupted` and nothing is returned.

:func:`load_info_file` reads a YAML mapping ``<field>: <value>`` and checks every
value against the form; errors are one line naming the file, the field and the line,
e.g. ``info.yaml: age: must be a whole number from 18 to 99, got 17 (line 2)``.

:func:`simulated_info` draws a simulated participant's answers (uniformly over each
field's allowed answers, eligible ones only), seeded per participant.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, TextIO, Union

import numpy as np

from softnash_study.config.participant_info import (
    InfoField,
    Invalid,
    ParticipantInfoForm,
    check_value,
    describe,
    parse_answer,
)
from softnash_study.errors import InputError, SessionInterrupted
from softnash_study.questionnaires._yaml import line_suffix
from softnash_study.config.yamlio import parse_yaml, read_text_file

__all__ = ["InfoError", "InfoInterrupted", "ask_info", "load_info_file", "simulated_info"]

WIDTH = 78
_BACK = object()


class InfoError(InputError):
    """A participant information file (``--info``) that is malformed or does not fit the form."""


class InfoInterrupted(SessionInterrupted):
    """End of input or Ctrl-C while the form was being filled in; nothing was stored."""


class _EndOfInput(Exception):
    pass


def _shown(value: Any) -> str:
    if value is None:
        return "(no answer)"
    return ("yes" if value else "no") if isinstance(value, bool) else str(value)


class _Form:
    def __init__(self, form: ParticipantInfoForm, stdin: TextIO, stdout: TextIO):
        self.form, self.stdin, self.stdout = form, stdin, stdout
        self.values: dict[str, Any] = {}

    def write(self, text: str = "") -> None:
        self.stdout.write(text + "\n")

    def read(self, prompt: str) -> str:
        self.stdout.write(prompt)
        self.stdout.flush()
        line = self.stdin.readline()
        if not line:
            self.stdout.write("\n")
            raise _EndOfInput
        return line

    def ask(self, i: int, *, back_hint: str) -> object:
        f: InfoField = self.form.fields[i]
        self.write()
        self.write(f"{i + 1}. {f.question}")
        if f.type == "choice":
            self.write("    " + "   ".join(f"{k} = {c}" for k, c in enumerate(f.choices, start=1)))
        if f.name in self.values:
            self.write(f"  (your previous answer: {_shown(self.values[f.name])})")
        optional = "" if f.required else ", Enter = no answer"
        while True:
            line = self.read(f"  Your answer ({describe(f)}{optional}; b = {back_hint}): ")
            if line.strip().lower() == "b":
                return _BACK
            value = parse_answer(f, line)
            if isinstance(value, Invalid):
                self.write(f"  {value}")
                continue
            self.values[f.name] = value
            return value

    def run(self) -> None:
        form = self.form
        n = len(form.fields)
        self.write(f"== {form.title}: {n} question{'s' if n != 1 else ''} ==")
        if form.instructions.strip():
            self.write(" ".join(form.instructions.split()))
        i = 0
        while i < n:
            if self.ask(i, back_hint="back") is _BACK:
                if i == 0:
                    self.write("  This is the first question; there is nothing to go back to.")
                else:
                    i -= 1
                continue
            i += 1
        while True:
            self.write()
            self.write(f"Your answers ({form.title}):")
            for k, f in enumerate(form.fields, start=1):
                self.write(f"  {k:>2}  {f.question[:44]:<44}  {_shown(self.values.get(f.name))}")
            s = self.read(f"Enter y to accept these answers, or a question number (1-{n}) to change it: ").strip().lower()
            if s in ("y", "yes"):
                return
            if s.isdigit() and 1 <= int(s) <= n:
                self.ask(int(s) - 1, back_hint="keep the answer")
                continue
            self.write(f"  Please enter y or a question number from 1 to {n}.")


def ask_info(form: ParticipantInfoForm, *, stdin: TextIO, stdout: TextIO) -> dict[str, Any]:
    """Ask the form at a terminal; returns ``{field: value}`` (optional fields left empty are absent).

    Raises :class:`InfoInterrupted` on end of input or Ctrl-C.
    """
    session = _Form(form, stdin, stdout)
    try:
        session.run()
    except (_EndOfInput, KeyboardInterrupt) as exc:
        why = "end of input" if isinstance(exc, _EndOfInput) else "Ctrl-C"
        raise InfoInterrupted(f"participant information interrupted ({why}); nothing was stored") from None
    stdout.flush()
    return {k: v for k, v in session.values.items() if v is not None}


def load_info_file(path: Union[str, Path], form: ParticipantInfoForm) -> dict[str, Any]:
    """Read and check a participant information file against ``form`` (raises :class:`InfoError`)."""
    path = Path(path)
    text = read_text_file(path, what="participant information file", error=InfoError)
    data, root = parse_yaml(text, source=str(path), error=InfoError)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise InfoError(f"{path}: must be a mapping of field: value, got {type(data).__name__}{line_suffix(root, [])}")
    names = [f.name for f in form.fields]
    for key in data:
        if str(key) not in names:
            raise InfoError(f"{path}: {key}: unknown field (the form has {', '.join(names)}){line_suffix(root, [key])}")
    out: dict[str, Any] = {}
    for f in form.fields:
        value = check_value(f, data.get(f.name))
        if isinstance(value, Invalid):
            where = line_suffix(root, [f.name]) if f.name in data else ""
            raise InfoError(f"{path}: {f.name}: {value}{where}")
        if value is not None:
            out[f.name] = value
    return out


def _draw(f: InfoField, rng: np.random.Generator, participant: str) -> Optional[Any]:
    if f.eligible is not None:
        return f.eligible[int(rng.integers(len(f.eligible)))]
    if f.type == "choice":
        return f.choices[int(rng.integers(len(f.choices)))]
    if f.type == "boolean":
        return bool(rng.integers(2))
    if f.type == "integer":
        if f.simulated_range is not None:
            lo, hi = f.simulated_range
        else:
            lo = f.min if f.min is not None else (f.max - 20 if f.max is not None else 18)
            hi = f.max if f.max is not None else lo + 20
        return int(rng.integers(lo, hi + 1))
    return f"simulated {participant}"[: f.max_length] if f.required else None


def simulated_info(form: ParticipantInfoForm, *, seed: int, participant: str) -> dict[str, Any]:
    """A simulated participant's answers: each field uniform over its allowed (eligible) answers.

    Integers are drawn from ``simulated_range`` when the field has one, else from
    ``min..max`` (a missing bound: 20 years from the other, or 18..38); optional text
    fields are left out, required ones get ``simulated <ID>``.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x494E464F]))
    out = {f.name: _draw(f, rng, participant) for f in form.fields}
    return {k: v for k, v in out.items() if v is not None}
