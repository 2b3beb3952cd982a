"""The optional ``tuning:`` protocol block: tune the softness tau per participant online.

An adaptive protocol runs, for every participant, ``tuning_trials`` trials whose tau is
chosen after each trial by Bayesian optimisation (a Gaussian process on the objective,
maximising an acquisition function on a fixed grid of tau), then ``comparison_trials``
trials of the comparison mode (CLASSIC) and as many at the recommended tau, in an order
counterbalanced across participants.  The algorithm lives in
:mod:`softnash_study.tuning`; docs/tuning.md documents it.

The objective is a cost, minimised:

    J = sum_k  w_k * m_k / s_k

over the named per-trial metrics and questionnaire scores ``m_k`` (rms_mm, conflict_J,
nfi, soas, tlx).  A positive weight penalises a larger value; a negative weight rewards it
(e.g. ``soas: {weight: -1}`` for a higher sense of agency).  Each term is normalised by
``s_k``: the protocol's ``scale`` (``normalise: scale``), or the mean of |m_k| over the
participant's first ``baseline_trials`` tuning trials (``normalise: baseline``).
"""

from __future__ import annotations

import math
from typing import Literal, Optional

from pydantic import Field, field_validator, model_validator

from softnash_study.config.protocol_base import Range, _Model, _ordered_range

#: The quantities an objective may weigh: per-trial metrics and questionnaire scores.
OBJECTIVE_METRICS = ("rms_mm", "conflict_J", "nfi")
OBJECTIVE_RATINGS = ("soas", "tlx")
OBJECTIVE_NAMES = OBJECTIVE_METRICS + OBJECTIVE_RATINGS
#: The schedule's name of a tuning trial (tau chosen by the optimiser) and of a comparison
#: trial at the recommended tau; both run an ad-hoc softnash mode with the protocol's weights.
TUNE_MODE = "TUNE"
RECOMMENDED_MODE = "RECOMMENDED"
ADAPTIVE_MODES = (TUNE_MODE, RECOMMENDED_MODE)


class TunedParameter(_Model):
    """The tuned parameter and its search grid."""

    name: Literal["tau"] = Field("tau", description="The tuned parameter (the softness tau of a NASH mode).")
    range: Range = Field(description="[low, high] of tau searched; low >= 0 (low > 0 with log_scale).")
    log_scale: bool = Field(False, description="Search and model tau on a log scale (needs low > 0).")
    grid_points: int = Field(201, ge=11, le=5001, description="Points of the fixed grid on which the acquisition is maximised.")

    _ordered = field_validator("range")(lambda cls, v: _ordered_range(v))

    @model_validator(mode="after")
    def _bounds(self) -> "TunedParameter":
        lo, hi = self.range
        if lo < 0:
            raise ValueError(f"range must have low >= 0, got {self.range}")
        if not hi > lo:
            raise ValueError(f"range must have high > low, got {self.range}")
        if self.log_scale and lo <= 0:
            raise ValueError(f"range must have low > 0 with log_scale, got {self.range}")
        return self


class ObjectiveTerm(_Model):
    """One weighted, normalised term of the objective."""

    weight: float = Field(description="Weight w_k of the term (cost: > 0 penalises a larger value).")
    normalise: Literal["scale", "baseline"] = Field(
        "scale", description="Divide by `scale`, or by the mean |value| over the participant's first baseline_trials trials.")
    scale: Optional[float] = Field(None, gt=0, description="Normalising scale s_k, in the unit of the quantity (normalise: scale).")

    @field_validator("weight")
    @classmethod
    def _weight(cls, v: float) -> float:
        if not math.isfinite(v) or v == 0:
            raise ValueError("must be finite and non-zero")
        return v

    @model_validator(mode="after")
    def _scale_given(self) -> "ObjectiveTerm":
        if self.normalise == "scale" and self.scale is None:
            raise ValueError("scale is required with normalise: scale")
        if self.normalise == "baseline" and self.scale is not None:
            raise ValueError("scale applies only to normalise: scale")
        return self


class Acquisition(_Model):
    """The acquisition function, maximised on the parameter grid."""

    method: Literal["ei", "ucb"] = Field("ei", description="Expected improvement (ei) or lower confidence bound (ucb).")
    xi: float = Field(0.01, ge=0, description="EI exploration margin, in units of the standardised objective.")
    kappa: float = Field(2.0, gt=0, description="UCB: the posterior SDs subtracted from the mean (cost: mu - kappa sd).")
    initial_trials: int = Field(3, ge=1, description="First tuning trials at fixed space-filling points before the GP is used.")
    restarts: int = Field(3, ge=0, le=50, description="Restarts of the kernel-hyperparameter fit (seeded).")

    @field_validator("xi", "kappa")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError("must be finite")
        return v


class Tuning(_Model):
    """Online tuning of tau per participant (see docs/tuning.md)."""

    parameter: TunedParameter
    tuning_trials: int = Field(10, ge=2, le=200, description="Trials whose tau is chosen by the optimiser.")
    comparison_trials: int = Field(2, ge=0, le=50, description="Trials of each comparison condition at the end (comparison mode, recommended tau).")
    comparison_mode: str = Field("CLASSIC", description="The protocol mode compared with the recommended tau.")
    objective: dict[str, ObjectiveTerm] = Field(min_length=1, description="Named terms: " + ", ".join(OBJECTIVE_NAMES) + ".")
    baseline_trials: int = Field(2, ge=1, description="Trials averaged for normalise: baseline.")
    acquisition: Acquisition = Acquisition()
    seed: int = Field(0, ge=0, le=2**31 - 1, description="Seed of the optimiser (combined with the participant ID).")

    @field_validator("objective")
    @classmethod
    def _names(cls, v: dict) -> dict:
        for name in v:
            if name not in OBJECTIVE_NAMES:
                raise ValueError(f"unknown objective term {name!r} (known: {', '.join(OBJECTIVE_NAMES)})")
        return v

    @model_validator(mode="after")
    def _counts(self) -> "Tuning":
        if self.acquisition.initial_trials > self.tuning_trials:
            raise ValueError(f"acquisition.initial_trials must not exceed tuning_trials ({self.tuning_trials}), "
                             f"got {self.acquisition.initial_trials}")
        uses_baseline = any(t.normalise == "baseline" for t in self.objective.values())
        if uses_baseline and self.baseline_trials > self.tuning_trials:
            raise ValueError(f"baseline_trials must not exceed tuning_trials ({self.tuning_trials}), got {self.baseline_trials}")
        return self

    def check_against(self, *, mode_names: list[str], questionnaires: list[str], practice_modes=()) -> None:
        """Cross-checks with the rest of the protocol (called by Protocol's validator)."""
        from softnash_study.config.procedure import FIRST_SCHEDULED

        for i, mode in enumerate(practice_modes):
            if mode == FIRST_SCHEDULED:
                raise ValueError(f"familiarization.trials[{i}].mode: first_scheduled is a tuning trial in an adaptive "
                                 "protocol (its tau is chosen during the session); name one of the modes")
        for name in ADAPTIVE_MODES:
            if name in mode_names:
                raise ValueError(f"modes: {name} is the name of the adaptive trials (tuning); rename the mode")
        if self.comparison_trials > 0 and self.comparison_mode not in mode_names:
            raise ValueError(f"tuning.comparison_mode must name one of the modes ({', '.join(mode_names)}), "
                             f"got {self.comparison_mode!r}")
        for name in self.ratings:
            if name not in questionnaires:
                raise ValueError(f"tuning.objective.{name}: needs the questionnaire {name!r} in questionnaires")

    @property
    def ratings(self) -> list[str]:
        """The questionnaire scores the objective needs."""
        return [n for n in self.objective if n in OBJECTIVE_RATINGS]


def schedule_mode_names(protocol) -> list[str]:
    """The mode names a schedule row may hold: the protocol's modes, and the adaptive trials' with a tuning block."""
    names = list(protocol.mode_names)
    return names + list(ADAPTIVE_MODES) if getattr(protocol, "tuning", None) is not None else names


def adaptive_order(tuning: Tuning, k: int) -> list[str]:
    """The trial modes of participant ``k`` (0-based) of an adaptive protocol, in order.

    ``tuning_trials`` x TUNE, then ``comparison_trials`` pairs of the comparison mode (A) and
    RECOMMENDED (B): pair j is (A, B) for even j and (B, A) for odd j (ABBA...), and the whole
    comparison block is mirrored (BAAB...) for odd k, so that across each two participants both
    conditions hold every comparison position equally often.
    """
    a, b = (tuning.comparison_mode, RECOMMENDED_MODE) if k % 2 == 0 else (RECOMMENDED_MODE, tuning.comparison_mode)
    pairs = [(a, b) if j % 2 == 0 else (b, a) for j in range(tuning.comparison_trials)]
    return [TUNE_MODE] * tuning.tuning_trials + [m for pair in pairs for m in pair]
