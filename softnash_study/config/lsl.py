"""The protocol's optional ``lsl:`` block (Lab Streaming Layer; docs/lsl.md)."""

from __future__ import annotations

from typing import Optional

from pydantic import Field, model_validator

from softnash_study.config.protocol_base import _Model


class LslRecord(_Model):
    """An external LSL stream to record into every trial, found by name and/or type."""

    name: Optional[str] = Field(None, min_length=1, max_length=128,
                                description="The stream's name (LSL 'name'), e.g. the amplifier's stream.")
    type: Optional[str] = Field(None, min_length=1, max_length=128,
                                description="The stream's content type (LSL 'type'), e.g. EMG, EEG, Gaze.")
    required: bool = Field(True, description="Refuse to start the session when the stream is not found "
                                             "(false: record it when present, never wait for it).")

    @model_validator(mode="after")
    def _one_key(self) -> "LslRecord":
        if self.name is None and self.type is None:
            raise ValueError("give the stream's name, its type, or both")
        for field in ("name", "type"):
            v = getattr(self, field)
            if v is not None and ("'" in v or "/" in v):
                raise ValueError(f"{field} must not contain a quote or '/', got {v!r}")
        return self


class Lsl(_Model):
    """Publish servo samples and session markers on LSL, and record external streams (docs/lsl.md)."""

    enabled: bool = Field(True, description="Stream every session of this protocol (run --no-lsl turns it off once).")
    wait_s: float = Field(10.0, gt=0, le=600, description="How long to wait for the recorded streams before the "
                                                          "first trial, s.")
    record: list[LslRecord] = Field(default_factory=list, description="External streams recorded into each trial.")
