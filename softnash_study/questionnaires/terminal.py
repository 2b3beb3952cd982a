"""Administering a questionnaire at the terminal (plain text on any ``stdin``/``stdout`` pair).

Flow of :func:`administer`:

1. the optional ``header`` (e.g. ``Trial 3 of 8``), the title, the instructions and
   how to answer;
2. one prompt per item: the item's text, its labelled scale points and the allowed
   values.  A line that is empty, not a number, not a whole number, out of range or
   not on the scale's step is refused with the reason and the item is asked again;
   ``b`` goes back one item; at an item answered before ("your previous answer: 3")
   Enter keeps that answer;
3. a summary table (number, item, answer) and a confirmation: ``y`` accepts, an
   item number asks that item again (there ``b`` returns to the summary unchanged),
   ``b`` asks the last item again.

Response time of an item: clock time from the first showing of the prompt whose
answer is kept to that valid answer (invalid attempts in between count; an answer
later changed gets the time of the prompt that changed it).

End of input (EOF, Ctrl-D at a terminal) or Ctrl-C raises
:class:`QuestionnaireInterrupted` (a :class:`~softnash_study.errors.SessionInterrupted`):
nothing of the questionnaire is returned, the caller keeps the trial and asks the
questionnaire again on resume.  Nothing shown mentions the assistance mode.
"""

from __future__ import annotations

import math
import textwrap
import time
from typing import Callable, Optional, TextIO, Union

from softnash_study.errors import SessionInterrupted
from softnash_study.questionnaires.items import Item, Questionnaire, build_result
from softnash_study.records import QuestionnaireResult

WIDTH = 78
_BACK = object()


class QuestionnaireInterrupted(SessionInterrupted):
    """End of input or Ctrl-C during a questionnaire.

    Attributes
    ----------
    questionnaire : str
        Name of the interrupted questionnaire.
    item_index : int
        0-based index of the item being asked (``n_items`` at the confirmation).
    answers : dict[str, int]
        Answers given so far (item id -> value); not a result, never scored.
    """

    def __init__(self, message: str, *, questionnaire: str, item_index: int, answers: dict[str, int]):
        super().__init__(message)
        self.questionnaire = questionnaire
        self.item_index = item_index
        self.answers = answers


class _EndOfInput(Exception):
    pass


def _wrap(text: str, indent: str = "") -> str:
    return textwrap.fill(" ".join(text.split()), width=WIDTH, initial_indent=indent, subsequent_indent=indent)


def anchor_line(questionnaire: Questionnaire, item: Item) -> str:
    """The labelled scale points: ``0 = Perfect  ...  100 = Failure`` or ``1 Strongly disagree  2 Disagree ...``."""
    anchors = questionnaire.anchors(item)
    if len(anchors) == 2:
        (lo, lo_text), (hi, hi_text) = anchors.items()
        return f"    {lo} = {lo_text}   ...   {hi} = {hi_text}"
    parts = [f"{v} = {t}" for v, t in anchors.items()]
    lines, current = [], "    "
    for part in parts:
        if len(current) + len(part) + 3 > WIDTH and current.strip():
            lines.append(current.rstrip())
            current = "    "
        current += part + "   "
    lines.append(current.rstrip())
    return "\n".join(lines)


def parse_answer(questionnaire: Questionnaire, text: str) -> Union[int, str]:
    """The value typed in ``text``, or the reason it is refused (a ``str``)."""
    s = text.strip()
    scale = questionnaire.scale
    allowed = f"enter {scale.describe()}"
    if not s:
        return f"No answer given: {allowed}."
    try:
        value = int(s)
    except ValueError:
        try:
            f = float(s)
        except ValueError:
            return f"{s!r} is not a number: {allowed}."
        if not math.isfinite(f):
            return f"{s!r} is not a number: {allowed}."
        if f != int(f):
            return f"{s} is not a whole number: {allowed}."
        value = int(f)
    if not scale.min <= value <= scale.max:
        return f"{value} is out of range: {allowed}."
    if (value - scale.min) % scale.step:
        return f"{value} is not a step of {scale.step}: {allowed}."
    return value


class _Session:
    def __init__(self, q: Questionnaire, stdin: TextIO, stdout: TextIO, clock: Callable[[], float]):
        self.q, self.stdin, self.stdout, self.clock = q, stdin, stdout, clock
        self.values: list[Optional[int]] = [None] * q.n_items
        self.times: list[float] = [math.nan] * q.n_items
        self.changes = 0
        self.current = 0  # item being asked; n_items at the confirmation

    def write(self, text: str = "") -> None:
        self.stdout.write(text + "\n")

    def read(self, prompt: str) -> str:
        self.stdout.write(prompt)
        self.stdout.flush()
        line = self.stdin.readline()
        if not line:
            self.stdout.write("\n")
            self.stdout.flush()
            raise _EndOfInput
        return line

    def ask(self, i: int, *, back_hint: str) -> object:
        """Ask item ``i`` until a valid answer (returned) or ``b`` (:data:`_BACK`)."""
        q, item = self.q, self.q.items[i]
        self.current = i
        self.write()
        self.write(f"Question {i + 1} of {q.n_items}")
        self.write(_wrap(item.text, "  "))
        self.write(anchor_line(q, item))
        previous = self.values[i]
        if previous is not None:
            self.write(f"  (your previous answer: {previous})")
        keep = "" if previous is None else f"; Enter keeps {previous}"
        prompt = f"  Your answer ({q.scale.short()}{keep}; b = {back_hint}): "
        t0 = self.clock()
        while True:
            line = self.read(prompt)
            if line.strip().lower() == "b":
                return _BACK
            if previous is not None and not line.strip():
                return previous  # Enter keeps the previous answer (and its response time)
            value = parse_answer(q, line)
            if isinstance(value, int):
                if self.values[i] is not None and self.values[i] != value:
                    self.changes += 1
                self.values[i] = value
                self.times[i] = self.clock() - t0
                return value
            self.write(f"  {value}")

    def summary(self) -> None:
        q = self.q
        self.write()
        self.write(f"Your answers ({q.title}):")
        width = max(len(str(q.n_items)), 1)
        for i, item in enumerate(q.items):
            label = item.label or item.text
            if len(label) > 44:
                label = label[:43] + "~"
            value = self.values[i]
            anchor = q.anchors(item).get(value, "")
            self.write(f"  {i + 1:>{width}}  {label:<44}  {value:>4}  {anchor}".rstrip())

    def run(self, header: Optional[str]) -> None:
        q = self.q
        if header:
            self.write(header)
        self.write(f"== {q.title}: {q.n_items} questions ==")
        if q.instructions.strip():
            self.write(_wrap(q.instructions))
        self.write(_wrap(f"Type your answer ({q.scale.short()}) and press Enter; type b to go back one question."))
        i = 0
        while i < q.n_items:
            if self.ask(i, back_hint="back") is _BACK:
                if i == 0:
                    self.write("  This is the first question; there is nothing to go back to.")
                else:
                    i -= 1
                continue
            i += 1
        n = q.n_items
        while True:
            self.current = n
            self.summary()
            line = self.read(f"Enter y to accept these answers, or a question number (1-{n}) to change it: ")
            s = line.strip().lower()
            if s in ("y", "yes"):
                return
            if s == "b":
                self.ask(n - 1, back_hint="keep the answer")
                continue
            try:
                k = int(s)
            except ValueError:
                k = 0
            if 1 <= k <= n:
                self.ask(k - 1, back_hint="keep the answer")
                continue
            self.write(f"  Please enter y or a question number from 1 to {n}.")


def administer(
    questionnaire: Questionnaire,
    *,
    stdin: TextIO,
    stdout: TextIO,
    clock: Callable[[], float] = time.monotonic,
    header: Optional[str] = None,
) -> QuestionnaireResult:
    """Ask ``questionnaire`` item by item at a terminal and return the confirmed, scored answers.

    Parameters
    ----------
    questionnaire
        The definition (:func:`~softnash_study.questionnaires.load_questionnaires`).
    stdin, stdout
        Text streams; a real terminal or e.g. ``io.StringIO`` for piped input.
    clock
        Seconds, monotonic; response times are differences of its readings.
    header
        A line shown first (e.g. ``Trial 3 of 8``); must not name the assistance mode.

    Returns
    -------
    QuestionnaireResult
        ``scripted=False``, values in item order (before reversal), response times in
        seconds, ``score`` as in :func:`~softnash_study.questionnaires.score`, and
        ``attrs``: ``duration_s`` (start to confirmation), ``changes`` (answers changed
        with ``b`` or at the confirmation), ``definition_sha256``.

    Raises
    ------
    QuestionnaireInterrupted
        On end of input or Ctrl-C (a ``SessionInterrupted``, exit 130).
    """
    session = _Session(questionnaire, stdin, stdout, clock)
    start = clock()
    try:
        session.run(header)
    except (_EndOfInput, KeyboardInterrupt) as exc:
        why = "end of input" if isinstance(exc, _EndOfInput) else "Ctrl-C"
        answered = {it.id: v for it, v in zip(questionnaire.items, session.values) if v is not None}
        where = session.current
        at = f"question {where + 1} of {questionnaire.n_items}" if where < questionnaire.n_items else "the confirmation"
        raise QuestionnaireInterrupted(
            f"questionnaire {questionnaire.name} interrupted ({why}) at {at}; its answers were not recorded",
            questionnaire=questionnaire.name, item_index=where, answers=answered,
        ) from None
    stdout.flush()
    values = [int(v) for v in session.values]  # all set once run() returns
    return build_result(
        questionnaire, values, response_times_s=session.times, scripted=False,
        attrs={"duration_s": clock() - start, "changes": session.changes},
    )
