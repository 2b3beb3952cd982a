"""The protocol's optional ``analysis:`` block: the planned contrasts of a study.

::

    analysis:
      reference: CLASSIC                  # default reference mode of the contrasts
      contrasts:
        - {metric: conflict_J, mode: NASH_2, direction: lower}           # NASH_2 has less conflict than CLASSIC
        - {metric: rms_mm, mode: NASH_2, equivalence_margin: 0.5}        # within +-0.5 mm of CLASSIC (TOST)
        - {metric: rms_mm, mode: NASH_8, reference: CLASSIC, direction: higher}

Each contrast compares ``mode`` with ``reference`` (``mode - reference``) on one metric
and states what the study expects: a ``direction`` (``lower`` or ``higher``: the mode's
value is below or above the reference's) or an ``equivalence_margin`` (in the metric's
unit: the difference lies within ``+-margin``, tested with two one-sided tests).
Without the block, ``softnash power`` compares every mode with ``CLASSIC`` (or the first
mode) on every metric, two-sided.  Mode names are checked against the protocol's modes
by :func:`check_against_modes` (called from the protocol's cross-checks).
"""

from __future__ import annotations

import math
from typing import Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

#: metrics a contrast may name (the per-trial metrics of softnash_study.analysis.metrics and BalancedScore)
CONTRAST_METRICS = ("rms_mm", "conflict_J", "nfi", "balanced_score")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class Contrast(_Strict):
    """One planned comparison ``mode - reference`` on ``metric``."""

    metric: Literal["rms_mm", "conflict_J", "nfi", "balanced_score"] = Field(
        description="Metric compared: rms_mm, conflict_J, nfi or balanced_score.")
    mode: str = Field(description="The mode compared with the reference.")
    reference: Optional[str] = Field(None, description="Reference mode (default: analysis.reference).")
    direction: Optional[Literal["lower", "higher"]] = Field(
        None, description="Expected sign of mode - reference: lower (below the reference) or higher.")
    equivalence_margin: Optional[float] = Field(
        None, gt=0, description="Equivalence: |mode - reference| < margin, in the metric's unit (TOST).")

    @field_validator("equivalence_margin")
    @classmethod
    def _finite(cls, v: Optional[float]) -> Optional[float]:
        if v is not None and not math.isfinite(v):
            raise ValueError("must be finite")
        return v

    @model_validator(mode="after")
    def _one_hypothesis(self) -> "Contrast":
        if (self.direction is None) == (self.equivalence_margin is None):
            raise ValueError("give exactly one of direction (lower/higher) or equivalence_margin")
        return self


class Analysis(_Strict):
    """Planned analysis: the reference mode and the contrasts that matter."""

    reference: str = Field("CLASSIC", description="Default reference mode of the contrasts.")
    contrasts: list[Contrast] = Field(min_length=1, description="The planned contrasts.")

    def resolved(self) -> list[Contrast]:
        """The contrasts with every ``reference`` filled in."""
        return [c if c.reference is not None else c.model_copy(update={"reference": self.reference})
                for c in self.contrasts]


def check_against_modes(analysis: Optional[Analysis], modes: list) -> None:
    """Raise ``ValueError`` naming the field when a contrast names an unknown mode or an undefined metric.

    ``modes``: the protocol's :class:`~softnash_study.config.protocol.Mode` list.
    """
    if analysis is None:
        return
    names = [m.name for m in modes]
    kinds = {m.name: m.kind for m in modes}
    for j, (raw, c) in enumerate(zip(analysis.contrasts, analysis.resolved())):
        where = {"mode": f"analysis.contrasts[{j}].mode",
                 "reference": f"analysis.contrasts[{j}].reference" if raw.reference is not None else "analysis.reference"}
        for field, value in (("mode", c.mode), ("reference", c.reference)):
            if value not in names:
                raise ValueError(f"{where[field]}: must be a mode of the protocol ({', '.join(names)})")
        if c.mode == c.reference:
            raise ValueError(f"{where['mode']}: must differ from its reference ({c.reference})")
        for field, value in (("mode", c.mode), ("reference", c.reference)):
            if c.metric == "nfi" and kinds[value] == "none":
                raise ValueError(f"{where[field]}: NFI is undefined for a mode without force (compare conflict_J "
                                 "instead)")
