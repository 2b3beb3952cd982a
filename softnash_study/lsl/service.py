"""The session's handle on the LSL process (:class:`LslStreams`).

Servo side (1 kHz loop): :meth:`LslStreams.push_block` copies the rows of steps
``k0 .. k1-1`` from the trial's record arrays into the shared-memory ring (a few
slice copies every ``PUSH_EVERY`` steps; no allocation, no system call, no lock).
Everything else (markers, recording external streams) happens between steps or
between trials and goes through a pipe to :mod:`softnash_study.lsl.process`.

Time stamps: the device stamps each reading on its own clock (``Device.clock``);
at each trial start the offset to the LSL clock is measured (both clocks are read
back to back, the reading bracketed by two LSL readings)::

    t_lsl = t_device + (lsl_clock() - device_clock())

On Linux ``time.monotonic()`` (the simulator's and mouse backend's clock) *is*
``lsl_local_clock()`` (both CLOCK_MONOTONIC), so the offset is 0 to within a microsecond.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import time
import uuid
import weakref
from typing import Callable, Optional, Sequence

import numpy as np

from softnash_study.errors import InputError, SoftNashError
from softnash_study.lsl.recorder import ExternalTrialData, StreamSpec
from softnash_study.lsl.ring import SampleRing
from softnash_study.lsl.streams import ROW_WIDTH, load_pylsl

PUSH_EVERY = 10  # servo steps per ring write
START_TIMEOUT_S = 30.0
REPLY_TIMEOUT_S = 30.0


class LslUnavailable(SoftNashError, OSError):
    """pylsl is not installed or its process did not start (exit 4, like a device that does not open)."""

    exit_code = 4


class StreamsNotFound(InputError):
    """External streams named in the protocol's ``lsl.record`` were not found on the network."""


def lsl_clock() -> Callable[[], float]:
    """``pylsl.local_clock`` (imports pylsl, which loads liblsl)."""
    try:
        pylsl = load_pylsl()
    except Exception as exc:
        raise LslUnavailable(f"--lsl needs pylsl (pip install 'softnash-study[lsl]'): {exc}") from None
    return pylsl.local_clock


def measure_offset(lsl_now: Callable[[], float], device_now: Callable[[], float], *, tries: int = 5) -> float:
    """``lsl_clock - device_clock``, from the tightest of ``tries`` bracketed readings."""
    best, width = 0.0, math.inf
    for _ in range(tries):
        a = lsl_now()
        d = device_now()
        b = lsl_now()
        if b - a < width:
            best, width = 0.5 * (a + b) - d, b - a
    return best


class LslStreams:
    """The two outlets (``softnash-samples``, ``softnash-markers``) and the recorded inlets of one session."""

    def __init__(self, *, ring: SampleRing, process, conn, library_version: int):
        self._ring = ring
        self._process = process
        self._conn = conn
        self.library_version = library_version
        self._lsl_now = lsl_clock()
        self._offset = 0.0
        self._tsl = np.zeros(0)
        self.recorded: list[str] = []
        self._closed = False
        self._finalizer = weakref.finalize(self, _shutdown, process, conn, ring)

    # ------------------------------------------------------------------ creation
    @classmethod
    def start(cls, *, rate_hz: float, study: str, participant: str, blind: bool,
              capacity: int = 16384) -> "LslStreams":
        """Start the LSL process and create the outlets; they exist until :meth:`close`."""
        lsl_clock()  # fail here, in the session process, with a clear message when pylsl is missing
        ring = SampleRing(width=ROW_WIDTH, capacity=capacity)
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        options = {"rate_hz": float(rate_hz), "study": study, "participant": participant, "blind": bool(blind),
                   "source_id": f"softnash-{participant}-{uuid.uuid4().hex[:8]}"}
        from softnash_study.lsl.process import lsl_main

        proc = ctx.Process(target=lsl_main, args=(ring.name, capacity, child, options), name="softnash-lsl",
                           daemon=True)
        try:
            proc.start()
        except OSError as exc:
            ring.close()
            raise LslUnavailable(f"could not start the LSL process: {exc}") from None
        child.close()
        msg = parent.recv() if parent.poll(START_TIMEOUT_S) else ("error", "the LSL process did not start in time")
        if msg[0] != "ready":
            _shutdown(proc, parent, ring)
            raise LslUnavailable(msg[1])
        return cls(ring=ring, process=proc, conn=parent, library_version=int(msg[1]))

    def _ask(self, *msg):
        self._conn.send(msg)
        if not self._conn.poll(REPLY_TIMEOUT_S):
            raise LslUnavailable(f"the LSL process did not answer {msg[0]!r} within {REPLY_TIMEOUT_S:g} s")
        return self._conn.recv()

    # ------------------------------------------------------------------ inlets
    def record(self, specs: Sequence[StreamSpec], *, timeout_s: float, wait: bool = True) -> list[str]:
        """Resolve the external streams to record; raise :class:`StreamsNotFound` for required ones not found.

        With ``wait=False`` (``--no-lsl-wait``) missing streams are returned, not raised.
        Returns the labels of the streams that were not found.
        """
        if not specs:
            return []
        reply = self._ask("resolve", list(specs), float(timeout_s) if wait else 0.5)
        self.recorded = list(reply[1])
        missing = [s for s in reply[2] if s.required]
        if missing and wait:
            names = ", ".join(s.label for s in missing)
            raise StreamsNotFound(f"lsl.record: no LSL stream found within {timeout_s:g} s for {names} "
                                  "(start the stream, or run with --no-lsl-wait to go on without it)")
        return [s.label for s in reply[2]]

    # ------------------------------------------------------------------ trial
    def begin_trial(self, n_steps: int, device_now: Callable[[], float]) -> None:
        """Before step 0: measure the device -> LSL clock offset, empty the inlet buffers."""
        self._offset = measure_offset(self._lsl_now, device_now)
        if self._tsl.shape[0] < n_steps:
            self._tsl = np.zeros(n_steps)
        if self.recorded:
            self._ask("begin")

    def push_block(self, k0: int, k1: int, timestamps, position, velocity, target, force, human, flags) -> None:
        """Servo side: rows ``k0 .. k1-1`` of the trial's record arrays into the ring (the LSL process pushes them)."""
        tsl = self._tsl[k0:k1]
        np.add(timestamps[k0:k1], self._offset, out=tsl)
        self._ring.write_columns((self._tsl, position, velocity, target, force, human, flags), k0, k1)

    def lsl_time(self, device_timestamp: float) -> float:
        """A device time stamp on the LSL clock (with this trial's offset)."""
        return float(device_timestamp) + self._offset

    def end_trial(self, t0_device: float, t1_device: float) -> list[ExternalTrialData]:
        """After the trial: the recorded streams' samples in ``[t0, t1]`` (device clock), on the trial clock."""
        if not self.recorded:
            return []
        return self._ask("collect", self.lsl_time(t0_device), self.lsl_time(t1_device))[1]

    # ------------------------------------------------------------------ markers
    def marker(self, event: str, *, at: Optional[float] = None, **fields) -> None:
        """Push ``{"event": event, **fields}`` as a JSON string, stamped ``at`` (LSL clock; default now)."""
        if self._closed:
            return
        text = json.dumps({"event": event, **fields}, separators=(",", ":"), default=str)
        self._conn.send(("marker", text, self._lsl_now() if at is None else float(at)))

    def recorder_connected(self) -> bool:
        """Whether a consumer (LabRecorder, the lab's own inlet) is connected to ``softnash-markers``.

        liblsl delivers a sample only to inlets connected when it is pushed: a marker sent before
        the recorder connects is not in its recording.
        """
        return bool(self._ask("consumers")[1])

    def wait_for_recorder(self, timeout_s: float, *, poll_s: float = 0.05) -> bool:
        """Wait up to ``timeout_s`` for :meth:`recorder_connected`; whether one connected."""
        deadline = time.monotonic() + max(0.0, float(timeout_s))
        while not self.recorder_connected():
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)
        return True

    def sync(self) -> dict:
        """Wait until every row written so far has been pushed; the ring's counters."""
        return self._ask("sync")[1]

    # ------------------------------------------------------------------ close
    def close(self) -> dict:
        """Push what is left, close the outlets and end the process. Idempotent."""
        if self._closed:
            return {}
        self._closed = True
        stats: dict = {}
        try:
            stats = self._ask("close")[1]
        except (LslUnavailable, EOFError, OSError):
            pass
        self._finalizer()
        return stats

    def __enter__(self) -> "LslStreams":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _shutdown(process, conn, ring: SampleRing) -> None:
    try:
        conn.close()
    except Exception:
        pass
    process.join(3.0)
    if process.is_alive():
        process.terminate()
        process.join(2.0)
    try:
        ring.close()
    except Exception:
        pass
