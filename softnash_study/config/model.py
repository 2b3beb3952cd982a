"""The base of every protocol block: a frozen pydantic model that forbids unknown keys and bools as numbers.

A new protocol block is a small ``_Model`` subclass in its own module under ``config/``,
added as one field of :class:`~softnash_study.config.protocol.Protocol`; validation
errors become one line naming the field (:func:`~softnash_study.config.yamlio.format_validation_error`).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, model_validator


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
    """A protocol block: frozen, unknown keys refused, and true/false refused where a number is expected."""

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
