"""The study procedure around the measured trials: a familiarization block and breaks.

The paper: "Participants completed a short familiarization block before data
collection. [...] Short breaks were provided between trials to reduce fatigue."

``familiarization:`` lists practice trials run before the first measured trial,
through the same servo loop and safety layer, each with a mode (a mode name, or
``first_scheduled``: the mode of the participant's first scheduled trial), a
duration and an optional instruction for the participant::

    familiarization:
      instruction: Get to know the handle. Nothing of this block is analysed.
      questionnaires: false          # practice trials ask no questionnaires (default)
      trials:
        - {mode: NONE, duration_s: 60, instruction: Move freely and follow the target.}
        - {mode: first_scheduled, duration_s: 30}

``breaks:`` sets the rest after a measured trial (after its questionnaires)::

    breaks:
      after_each_trial_s: 30         # every trial but the last
      every_n_trials: 4              # and after trials 4, 8, ...
      duration_s: 120                # a long break of 120 s instead

The break after measured trial ``k`` of ``n`` (1-based) lasts

    b(k) = 0                                   if k >= n
    b(k) = max(after_each_trial_s, duration_s)  if every_n_trials divides k
    b(k) = after_each_trial_s                   otherwise.
"""

from __future__ import annotations

from typing import NamedTuple, Optional, Sequence

import numpy as np
from pydantic import Field, model_validator

from softnash_study.config.protocol_base import _Model

__all__ = ["FIRST_SCHEDULED", "Breaks", "Familiarization", "PracticeTrial", "PlannedPractice", "check_practice_modes",
           "practice_plan", "practice_protocol", "practice_samples", "practice_seed"]

#: ``mode:`` of a practice trial that takes the participant's first scheduled mode
FIRST_SCHEDULED = "first_scheduled"
#: what the rest screen says when the protocol gives no ``breaks.message``
DEFAULT_BREAK_MESSAGE = "Take a short rest. The next trial follows after the break."


class PracticeTrial(_Model):
    """One practice trial: a mode, a duration and an optional instruction for the participant."""

    mode: str = Field(description=f"A mode name, or '{FIRST_SCHEDULED}': the participant's first scheduled mode.")
    duration_s: float = Field(gt=0, le=3600, description="Length of the practice trial, seconds.")
    instruction: Optional[str] = Field(None, description="Text shown to the participant before this practice trial.")


class Familiarization(_Model):
    """Practice trials before the first measured trial (stored under /practice, never analysed)."""

    instruction: Optional[str] = Field(None, description="Text shown to the participant before the first practice trial.")
    questionnaires: bool = Field(False, description="Ask the protocol's questionnaires after each practice trial.")
    trials: list[PracticeTrial] = Field(min_length=1, description="The practice trials, in order.")

    @property
    def duration_s(self) -> float:
        """Sum of the practice trials' durations (countdowns not included), seconds."""
        return float(sum(t.duration_s for t in self.trials))


class Breaks(_Model):
    """Rests between measured trials: a minimum after each trial and optional long breaks."""

    after_each_trial_s: float = Field(0.0, ge=0, le=3600, description="Rest after every measured trial but the last, s.")
    every_n_trials: Optional[int] = Field(None, ge=1, description="A long break after every n-th measured trial.")
    duration_s: Optional[float] = Field(None, gt=0, le=7200, description="Length of a long break, s.")
    extend_s: float = Field(30.0, gt=0, le=600, description="What one 'extend' of the experimenter adds to a break, s.")
    message: str = Field(DEFAULT_BREAK_MESSAGE, min_length=1, description="Text of the participant's rest screen.")

    @model_validator(mode="after")
    def _long_break_complete(self) -> "Breaks":
        if (self.every_n_trials is None) != (self.duration_s is None):
            given = "every_n_trials" if self.every_n_trials is not None else "duration_s"
            other = "duration_s" if given == "every_n_trials" else "every_n_trials"
            raise ValueError(f"{other}: required with {given} (a long break needs both)")
        return self

    def after_trial(self, k: int, n: int) -> float:
        """b(k): the break after measured trial ``k`` of ``n`` (1-based), seconds; 0 after the last."""
        if k >= n:
            return 0.0
        if self.every_n_trials is not None and k % self.every_n_trials == 0:
            return float(max(self.after_each_trial_s, self.duration_s))
        return float(self.after_each_trial_s)

    def total_s(self, n: int) -> float:
        """Sum of b(k) over k = 1..n, seconds."""
        return float(sum(self.after_trial(k, n) for k in range(1, n + 1)))


def check_practice_modes(familiarization: Optional[Familiarization], mode_names: Sequence[str], *,
                         fade_s: float) -> None:
    """Cross-checks against the protocol: every practice mode exists and every practice
    trial is at least as long as the fades (``fade_s`` = fade_in_s + fade_out_s).

    Raises ``ValueError`` starting with the field's path, e.g.
    ``familiarization.trials[1].mode: must be a mode of the protocol (CLASSIC, NONE) or first_scheduled``.
    """
    if familiarization is None:
        return
    for i, t in enumerate(familiarization.trials):
        if t.mode != FIRST_SCHEDULED and t.mode not in mode_names:
            raise ValueError(f"familiarization.trials[{i}].mode: must be a mode of the protocol "
                             f"({', '.join(mode_names)}) or {FIRST_SCHEDULED}")
        if t.duration_s < fade_s:
            raise ValueError(f"familiarization.trials[{i}].duration_s: must be at least the fades "
                             f"(trial.fade_in_s + trial.fade_out_s = {fade_s:g} s), got {t.duration_s:g}")


class PlannedPractice(NamedTuple):
    """One planned practice trial; ``index`` is 1-based (``/practice/<NN>_<MODE>``)."""

    index: int
    mode: str
    duration_s: float
    seed: int
    instruction: Optional[str]


def practice_seed(study_seed: int, participant: str, index: int) -> int:
    """Seed of practice trial ``index`` of a participant (target path, simulated participant).

    Derived from the study seed, the ID and the index, with a tag that keeps it apart
    from every scheduled trial seed.
    """
    ss = np.random.SeedSequence([int(study_seed), 0x50524143, int(index), *participant.encode("utf-8")])
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def practice_plan(familiarization: Optional[Familiarization], *, study_seed: int, participant: str,
                  first_mode: str) -> list[PlannedPractice]:
    """The participant's practice trials, with ``first_scheduled`` resolved to ``first_mode``."""
    if familiarization is None:
        return []
    return [PlannedPractice(i, first_mode if t.mode == FIRST_SCHEDULED else t.mode, float(t.duration_s),
                            practice_seed(study_seed, participant, i), t.instruction)
            for i, t in enumerate(familiarization.trials, start=1)]


def practice_protocol(protocol, duration_s: float):
    """The protocol with ``trial.duration_s`` set to a practice trial's duration (nothing else changed)."""
    if duration_s == protocol.trial.duration_s:
        return protocol
    return protocol.model_copy(update={"trial": protocol.trial.model_copy(update={"duration_s": float(duration_s)})})


def practice_samples(familiarization: Optional[Familiarization], sample_rate_hz: float) -> int:
    """Number of samples of all practice trials together."""
    if familiarization is None:
        return 0
    return sum(int(round(t.duration_s * sample_rate_hz)) for t in familiarization.trials)
