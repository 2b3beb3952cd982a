"""The base of every protocol model: unknown keys forbidden, frozen, no true/false for numbers.

Shared by :mod:`softnash_study.config.protocol` and the optional blocks in their own
modules (e.g. :mod:`softnash_study.config.tuning`), which :class:`Protocol` imports.
"""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

#: A [low, high] pair.
Range = Annotated[list[float], Field(min_length=2, max_length=2)]


def _is_numeric(annotation) -> bool:
    """True for float/int annotations and unions or lists of them (not bool)."""
    import typing

    if annotation in (float, int):
        return True
    args = typing.get_args(annotation)
    return bool(args) and any(_is_numeric(a) for a in args if a is not type(None))


def _no_bools(value):
    """YAML's true/false must not pass for 1/0 in a number field."""
    if isinstance(value, bool):
        raise ValueError("must be a number, not true/false")
    if isinstance(value, list):
        for v in value:
            _no_bools(v)
    return value


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    @model_validator(mode="before")
    @classmethod
    def _refuse_bools_for_numbers(cls, data):
        if isinstance(data, dict):
            for name, field in cls.model_fields.items():
                if name in data and isinstance(data[name], (bool, list)) and _is_numeric(field.annotation):
                    try:
                        _no_bools(data[name])
                    except ValueError as exc:
                        raise ValueError(f"{name}: {exc}") from None
        return data


def _ordered_range(value: list[float]) -> list[float]:
    lo, hi = value
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError("must be finite")
    if lo > hi:
        raise ValueError("must be [low, high] with low <= high")
    return value
