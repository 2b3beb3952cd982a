"""Shared-memory feeds between the servo loop and the display process (seqlocks).

Two small ``multiprocessing.shared_memory`` segments, created by the servo side:

* :class:`DisplayFeed` (servo -> display): the *motion* block (stylus position,
  target, trial progress) written by :meth:`DisplayFeed.publish` at every servo step,
  and the *control* block (phase, countdown, message text) written by the
  ``show_*`` calls.
* :class:`InputFeed` (display -> servo): the *pointer* block (mouse pointer and
  depth command, for the mouse backend), written only when an input event arrives,
  and the *status* block (frames rendered, frame rate, window size, quit request),
  written once per frame.

Each block is a seqlock with a single writer: a ``uint64`` sequence counter ``s``
followed by a few ``float64`` values.  The writer makes ``s`` odd, writes the
values, makes ``s`` even again::

    writer:  s <- s + 1 ; write values ; s <- s + 1
    reader:  repeat { s1 <- s ; if s1 odd: retry ; copy values ; s2 <- s } until s1 == s2

The writer never waits and never locks; a reader that overlaps a write sees
``s1`` odd or ``s1 != s2`` and copies again, so it never returns a torn state.
``publish`` writes into preallocated numpy views with ``np.copyto`` and bumps the
counter through a ``uint64`` memoryview: no array is allocated, no lock taken, no
system call made (the only objects created are the counter's transient Python ints).  The frame id is the
publish count ``s // 2``.

Ordering: x86-64 keeps stores in program order and loads in program order, which is
all a seqlock needs.  On weakly ordered CPUs (ARM) a rare torn read is possible in
principle; the display only draws it, so the worst case is one wrong frame.
Each block must have one writer at a time: ``publish`` from the servo thread, the
``show_*`` calls from one (other) thread.
"""

from __future__ import annotations

import math
import time
import weakref
from enum import IntEnum
from multiprocessing import shared_memory
from typing import NamedTuple, Optional

import numpy as np

from softnash_study.errors import InputError

MESSAGE_BYTES = 1024  # UTF-8 capacity of the message text


class Phase(IntEnum):
    """What the participant window shows."""

    IDLE = 0  # the empty workspace box
    COUNTDOWN = 1  # scene + a big countdown number
    TRACKING = 2  # scene + progress bar
    MESSAGE = 3  # a text screen (instructions, "trial complete")
    CLOSING = 4  # the display process exits
    REST = 5  # a break: a calm screen with the message text and the time left


class DisplayState(NamedTuple):
    """One consistent snapshot of the servo -> display feed."""

    phase: Phase
    position: np.ndarray  # (3,) m, NaN: no cursor
    target: np.ndarray  # (3,) m, NaN: no target
    progress: float  # 0..1 trial progress, NaN: no bar
    countdown_s: float  # seconds left, NaN: none
    message: str
    frame: int  # number of publish() calls so far


class PointerState(NamedTuple):
    """The mouse pointer in the participant window (written by the display process)."""

    x_px: float
    y_px: float
    width: int
    height: int
    depth_m: float  # commanded x (device frame), m
    time_s: float  # time.monotonic() of the last pointer event
    valid: bool  # False until the first pointer event
    updates: int  # number of pointer writes so far


class DisplayStatus(NamedTuple):
    """The display process's own report (written once per frame)."""

    frames: int
    fps: float  # measured over the last second
    width: int
    height: int
    quit_requested: bool  # the window's close button or Esc was pressed
    time_s: float  # time.monotonic() of the last frame


class SeqBlock:
    """A seqlock over ``n`` float64 values at ``offset`` in a buffer (plus ``extra_bytes`` raw bytes after them).

    Layout: ``uint64 seq | float64 values[n] | uint8 extra[extra_bytes]``.
    """

    def __init__(self, buf, offset: int, n: int, extra_bytes: int = 0):
        self.seq = buf[offset:offset + 8].cast("Q")  # one uint64; item access is a plain 8-byte load/store
        self.values = np.ndarray((n,), dtype=np.float64, buffer=buf, offset=offset + 8)
        self.extra = np.ndarray((extra_bytes,), dtype=np.uint8, buffer=buf, offset=offset + 8 + 8 * n)
        self.torn_reads = 0  # reads that had to retry (diagnostics)

    @staticmethod
    def size(n: int, extra_bytes: int = 0) -> int:
        return 8 + 8 * n + ((extra_bytes + 7) // 8) * 8

    def begin(self) -> None:
        """Mark the block as being written (``s`` odd)."""
        self.seq[0] = self.seq[0] + 1

    def end(self) -> None:
        """Mark the block consistent again (``s`` even)."""
        self.seq[0] = self.seq[0] + 1

    def release(self) -> None:
        """Drop the views into the shared buffer (needed before the segment can be closed)."""
        self.seq.release()
        self.values = self.extra = None  # type: ignore[assignment]

    def read_into(self, out: np.ndarray, extra_out: Optional[np.ndarray] = None, *, max_tries: int = 10000) -> int:
        """Copy a consistent snapshot into ``out`` (and ``extra_out``); return its ``s`` or -1 after ``max_tries`` torn tries."""
        for attempt in range(max_tries):
            s1 = self.seq[0]
            if s1 & 1:
                self.torn_reads += 1
                if attempt > 100:
                    time.sleep(0)
                continue
            np.copyto(out, self.values)
            if extra_out is not None:
                np.copyto(extra_out, self.extra)
            if self.seq[0] == s1:
                return s1
            self.torn_reads += 1
        return -1


class _SharedMemory(shared_memory.SharedMemory):
    """``SharedMemory`` whose garbage collection never raises (``BufferError`` while numpy views are alive)."""

    def __del__(self) -> None:
        try:
            self.close()
        except (OSError, BufferError):
            pass


class Segment:
    """A shared-memory segment, created (and unlinked on close) or attached (closed only)."""

    def __init__(self, size: int, name: Optional[str]):
        if name is None:
            self.shm = _SharedMemory(create=True, size=size)
            self.owner = True
        else:
            try:
                self.shm = _SharedMemory(name=name)
            except FileNotFoundError:
                raise InputError(f"shared memory block {name!r} does not exist") from None
            self.owner = False
            if self.shm.size < size:
                raise InputError(f"shared memory block {name!r} has {self.shm.size} bytes, expected {size}")
        if self.owner:
            self.shm.buf[:size] = bytes(size)
        self._finalizer = weakref.finalize(self, _release, self.shm, self.owner)

    @property
    def name(self) -> str:
        return self.shm.name

    def close(self) -> None:
        self._finalizer()


def _release(shm: shared_memory.SharedMemory, owner: bool) -> None:
    try:
        shm.close()
    except BufferError:  # a numpy view is still alive somewhere; the mapping goes with the process
        pass
    if owner:
        try:
            shm.unlink()
        except FileNotFoundError:
            pass


# ----------------------------------------------------------------------------- servo -> display

_M_POS, _M_TGT, _M_PROGRESS, _M_N = 0, 3, 6, 8
_C_PHASE, _C_COUNTDOWN, _C_MSGLEN, _C_N = 0, 1, 2, 4


class DisplayFeed:
    """The servo -> display segment: motion block (``publish``) and control block (phase, countdown, message).

    Create it on the servo side with ``DisplayFeed()``; attach in the display process
    with ``DisplayFeed(name=...)``.  Only the creator unlinks the segment.
    """

    SIZE = SeqBlock.size(_M_N) + SeqBlock.size(_C_N, MESSAGE_BYTES)

    def __init__(self, *, name: Optional[str] = None):
        self._seg = Segment(self.SIZE, name)
        buf = self._seg.shm.buf
        self.motion = SeqBlock(buf, 0, _M_N)
        self.control = SeqBlock(buf, SeqBlock.size(_M_N), _C_N, MESSAGE_BYTES)
        self._pos = self.motion.values[_M_POS:_M_POS + 3]
        self._tgt = self.motion.values[_M_TGT:_M_TGT + 3]
        self._mvals = self.motion.values
        self._mseq = self.motion.seq
        # reader scratch (allocated once)
        self._m_out = np.empty(_M_N)
        self._c_out = np.empty(_C_N)
        self._t_out = np.empty(MESSAGE_BYTES, dtype=np.uint8)
        self._last = DisplayState(Phase.IDLE, np.full(3, np.nan), np.full(3, np.nan), math.nan, math.nan, "", 0)
        if self._seg.owner:
            self._mvals[:] = np.nan  # before anyone attaches: no seqlock needed, the frame count stays 0
            self.set_phase(Phase.IDLE)

    @property
    def name(self) -> str:
        return self._seg.name

    # -- writer (servo side) -------------------------------------------------------
    def publish(self, position, target, progress: float = math.nan) -> None:
        """Write the stylus ``position`` (3,) and ``target`` (3,), m, and the trial ``progress`` (0..1 or NaN).

        Seqlock write into preallocated views: no allocation, no lock, no system call.
        Pass float64 arrays (a list would be converted, which allocates).
        """
        seq = self._mseq
        if seq is None:  # closed: a publish captured earlier (e.g. by the servo loop) is a no-op
            return
        seq[0] = seq[0] + 1  # odd: writing
        np.copyto(self._pos, position)
        np.copyto(self._tgt, target)
        self._mvals[_M_PROGRESS] = progress
        seq[0] = seq[0] + 1  # even: consistent

    def set_phase(self, phase: Phase, *, countdown_s: float = math.nan, message: Optional[str] = None) -> None:
        """Write the control block: ``phase``, ``countdown_s`` and (when given) the ``message`` text (UTF-8, <= 1024 bytes)."""
        blk = self.control
        if blk is None:
            return
        data = None
        if message is not None:
            data = message.encode("utf-8")
            if len(data) > MESSAGE_BYTES:
                data = data[:MESSAGE_BYTES].decode("utf-8", errors="ignore").encode("utf-8")
        blk.begin()
        blk.values[_C_PHASE] = float(int(phase))
        blk.values[_C_COUNTDOWN] = countdown_s
        if data is not None:
            blk.extra[:len(data)] = np.frombuffer(data, dtype=np.uint8)
            blk.values[_C_MSGLEN] = len(data)
        blk.end()

    # -- reader (display side) -----------------------------------------------------
    def read(self) -> DisplayState:
        """The latest consistent :class:`DisplayState` (the previous one if the writer kept the blocks busy)."""
        s = self.motion.read_into(self._m_out)
        c = self.control.read_into(self._c_out, self._t_out)
        last = self._last
        if s >= 0:
            pos, tgt, progress, frame = self._m_out[0:3].copy(), self._m_out[3:6].copy(), float(self._m_out[6]), s // 2
        else:
            pos, tgt, progress, frame = last.position, last.target, last.progress, last.frame
        if c >= 0:
            try:
                phase = Phase(int(self._c_out[_C_PHASE]))
            except ValueError:
                phase = Phase.IDLE
            n = int(self._c_out[_C_MSGLEN])
            message = bytes(self._t_out[:max(0, min(n, MESSAGE_BYTES))]).decode("utf-8", errors="replace")
            countdown = float(self._c_out[_C_COUNTDOWN])
        else:
            phase, message, countdown = last.phase, last.message, last.countdown_s
        self._last = DisplayState(phase, pos, tgt, progress, countdown, message, int(frame))
        return self._last

    def close(self) -> None:
        """Release the mapping (and unlink the segment if this side created it). Idempotent."""
        if self.motion is None:
            return
        self._pos = self._tgt = self._mvals = self._mseq = None  # type: ignore[assignment]
        self.motion.release()
        self.control.release()
        self.motion = self.control = None  # type: ignore[assignment]
        self._seg.close()


# ----------------------------------------------------------------------------- display -> servo

_P_X, _P_Y, _P_W, _P_H, _P_DEPTH, _P_TIME, _P_VALID, _P_N = 0, 1, 2, 3, 4, 5, 6, 8
_S_FRAMES, _S_FPS, _S_W, _S_H, _S_QUIT, _S_TIME, _S_N = 0, 1, 2, 3, 4, 5, 8


class InputFeed:
    """The display -> servo segment: pointer block (mouse backend) and status block (frames, fps, quit)."""

    SIZE = SeqBlock.size(_P_N) + SeqBlock.size(_S_N)

    def __init__(self, *, name: Optional[str] = None):
        self._seg = Segment(self.SIZE, name)
        buf = self._seg.shm.buf
        self.pointer = SeqBlock(buf, 0, _P_N)
        self.status = SeqBlock(buf, SeqBlock.size(_P_N), _S_N)
        self._p_out = np.empty(_P_N)
        self._s_out = np.empty(_S_N)
        self._p_in = np.zeros(_P_N)
        self._s_in = np.zeros(_S_N)

    @property
    def name(self) -> str:
        return self._seg.name

    def write_pointer(self, *, x_px: float, y_px: float, width: int, height: int, depth_m: float,
                      time_s: Optional[float] = None) -> None:
        """Write the pointer at ``(x_px, y_px)`` in a ``width`` x ``height`` window and the depth command ``depth_m``.

        The display process calls it on input events; headless tests call it to inject a pointer.
        """
        v = self._p_in
        v[_P_X], v[_P_Y], v[_P_W], v[_P_H], v[_P_DEPTH] = x_px, y_px, width, height, depth_m
        v[_P_TIME] = time.monotonic() if time_s is None else time_s
        v[_P_VALID] = 1.0
        blk = self.pointer
        blk.begin()
        np.copyto(blk.values, v)
        blk.end()

    def read_pointer(self) -> PointerState:
        s = self.pointer.read_into(self._p_out)
        v = self._p_out
        if s < 0 or v[_P_VALID] != 1.0:
            return PointerState(math.nan, math.nan, 0, 0, math.nan, math.nan, False, max(s, 0) // 2)
        return PointerState(float(v[_P_X]), float(v[_P_Y]), int(v[_P_W]), int(v[_P_H]), float(v[_P_DEPTH]),
                            float(v[_P_TIME]), True, s // 2)

    def write_status(self, *, frames: int, fps: float, width: int, height: int, quit_requested: bool) -> None:
        v = self._s_in
        v[_S_FRAMES], v[_S_FPS], v[_S_W], v[_S_H] = frames, fps, width, height
        v[_S_QUIT], v[_S_TIME] = 1.0 if quit_requested else 0.0, time.monotonic()
        blk = self.status
        blk.begin()
        np.copyto(blk.values, v)
        blk.end()

    def read_status(self) -> DisplayStatus:
        s = self.status.read_into(self._s_out)
        v = self._s_out if s >= 0 else np.zeros(_S_N)
        return DisplayStatus(int(v[_S_FRAMES]), float(v[_S_FPS]), int(v[_S_W]), int(v[_S_H]), bool(v[_S_QUIT] == 1.0),
                             float(v[_S_TIME]))

    def close(self) -> None:
        if self.pointer is None:
            return
        self.pointer.release()
        self.status.release()
        self.pointer = self.status = None  # type: ignore[assignment]
        self._seg.close()
