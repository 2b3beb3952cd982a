"""The session's Lab Streaming Layer (``run --lsl`` or the protocol's ``lsl:`` block), or nothing.

:class:`SessionStreams` wraps :class:`softnash_study.lsl.LslStreams` so that the runner
calls the same few methods whether LSL is on or off (off: every method does nothing and
pylsl is never imported).  Marker events and their fields are listed in docs/lsl.md; in a
blind session no marker names the mode.
"""

from __future__ import annotations

from typing import Any, Callable, Optional

from softnash_study.records import ExternalStream, TrialRecord


class _TrialStream:
    """What ``servo.trial.run_trial`` gets as ``stream``: ring pushes and the trial_start marker at step 0."""

    def __init__(self, owner: "SessionStreams", fields: dict[str, Any]):
        self._owner = owner
        self._lsl = owner._lsl
        self.every = owner.push_every
        self._fields = fields
        self.push_block = self._lsl.push_block  # bound once: the servo path makes a single call

    def first_sample(self, timestamp: float) -> None:
        self._owner.marker("trial_start", at=self._lsl.lsl_time(timestamp), **self._fields)


class SessionStreams:
    """LSL outlets and recorded inlets of one session (all no-ops when ``lsl`` is None)."""

    def __init__(self, lsl=None, *, participant: str = "", blind: bool = False):
        self._lsl = lsl
        self.participant = participant
        self.blind = blind
        self.push_every = 10
        self.missing: list[str] = []

    @property
    def enabled(self) -> bool:
        return self._lsl is not None

    @classmethod
    def start(cls, *, enabled: bool, protocol, participant: str, blind: bool, wait: bool,
              say: Callable[[str], None]) -> "SessionStreams":
        """Create the outlets and resolve the protocol's ``lsl.record`` streams (or do nothing).

        Raises :class:`~softnash_study.lsl.StreamsNotFound` (exit 2) when a required
        stream is not found and ``wait`` is true; the outlets are closed again then.
        """
        if not enabled:
            return cls(None)
        from softnash_study.lsl import LslStreams, StreamSpec
        from softnash_study.lsl.service import PUSH_EVERY

        block = protocol.lsl
        lsl = LslStreams.start(rate_hz=protocol.trial.sample_rate_hz, study=protocol.study.name,
                               participant=participant, blind=blind)
        out = cls(lsl, participant=participant, blind=blind)
        out.push_every = PUSH_EVERY
        specs = [StreamSpec(name=r.name, type=r.type, required=r.required) for r in (block.record if block else [])]
        try:
            out.missing = lsl.record(specs, timeout_s=block.wait_s if block else 10.0, wait=wait)
        except BaseException:
            lsl.close()
            raise
        rec = f"; recording {', '.join(lsl.recorded)}" if lsl.recorded else ""
        say(f"LSL: streaming softnash-samples and softnash-markers (liblsl {lsl.library_version}){rec}")
        if out.missing:
            say(f"Warning: LSL streams not found, not recorded: {', '.join(out.missing)}")
        # liblsl delivers a marker only to inlets already connected: session_start waits (up to
        # wait_s) for the lab's recorder on softnash-markers, and says when none came
        wait_s = block.wait_s if block else 10.0
        if not lsl.recorder_connected():
            if wait:
                say(f"LSL: waiting up to {wait_s:g} s for a recorder on softnash-markers ...")
            if not (wait and lsl.wait_for_recorder(wait_s)):
                say("Warning: no LSL recorder is connected to softnash-markers; markers sent before one "
                    "connects are not in its recording")
        return out

    # ------------------------------------------------------------------ markers
    def marker(self, event: str, *, at: Optional[float] = None, **fields: Any) -> None:
        """Send ``event`` with ``fields`` (``mode`` is dropped in a blind session)."""
        if self._lsl is None:
            return
        if self.blind:
            fields.pop("mode", None)
        self._lsl.marker(event, at=at, participant=self.participant, **fields)

    # ------------------------------------------------------------------ trials
    def trial(self, device, *, n_samples: int, trial: int, mode: str, seed: int) -> Optional[_TrialStream]:
        """Before step 0: the clock offset measured, the inlets emptied; the ``stream`` for run_trial."""
        if self._lsl is None:
            return None
        self._lsl.begin_trial(n_samples, device.clock)
        return _TrialStream(self, {"trial": trial, "mode": mode, "seed": seed})

    def finish_trial(self, record: TrialRecord) -> None:
        """After the trial: the trial_end marker, the offset and the recorded streams into ``record``."""
        if self._lsl is None:
            return
        ts = record.samples["timestamps"]
        record.attrs["lsl_clock_offset_s"] = self._lsl.lsl_time(0.0)
        end_at = self._lsl.lsl_time(ts[-1]) if len(ts) else None
        self.marker("trial_end", at=end_at, trial=record.trial_index, mode=record.mode, complete=bool(record.complete),
                    reason=str(record.attrs.get("abort_reason", "")))
        if len(ts) == 0:
            return
        for ext in self._lsl.end_trial(float(ts[0]), float(ts[-1])):
            record.external[ext.name] = ExternalStream(
                data=ext.data, time=ext.time, timestamps=ext.local_timestamps,
                source_timestamps=ext.source_timestamps, clock_offsets=ext.clock_offsets,
                attrs={**ext.attrs(), "info_xml": ext.info_xml})

    def close(self, status: str) -> None:
        if self._lsl is None:
            return
        self.marker("session_end", status=status)
        self._lsl.close()
        self._lsl = None
