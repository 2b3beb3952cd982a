"""Real-time pacing of the servo loop on a monotonic clock.

:class:`Pacer` waits for each step's deadline ``t0 + k T`` with a hybrid
sleep-then-spin: ``time.sleep`` until ``spin_s`` before the deadline (cheap, but
the OS may wake us late), then a busy-wait on ``time.perf_counter`` to the
deadline.  After a stall (the step starts more than ``reanchor_s`` late) the
schedule re-anchors to the clock, ``t0 <- now - k T``, instead of bursting through
the missed deadlines to catch up; the late steps are reported so the safety layer
zeroes their force and flags them.

:func:`realtime_section` freezes and disables the garbage collector for the
duration of a trial (a heap frozen before, as a session's is, stays frozen) and, where the OS allows, raises the thread to SCHED_FIFO and
pins it to one CPU (silently skipped when not permitted).
"""

from __future__ import annotations

import contextlib
import gc
import os
import time
from typing import Iterator, NamedTuple

import numpy as np


class Pacer:
    """Deadline scheduler for a loop of period ``period_s``.

    ``wait()`` returns the lateness of this step in seconds (0 when on time).
    """

    def __init__(self, period_s: float, *, spin_s: float = 0.0006, reanchor_s: float = 0.002, clock=time.perf_counter):
        self.period = float(period_s)
        self.spin = float(spin_s)
        self.reanchor = float(reanchor_s)
        self.clock = clock
        self.k = 0
        self.t0 = 0.0
        self.reanchors = 0

    def start(self) -> None:
        self.t0 = self.clock()
        self.k = 0

    def wait(self) -> float:
        clock = self.clock
        deadline = self.t0 + self.k * self.period
        now = clock()
        remaining = deadline - now
        if remaining > self.spin:
            time.sleep(remaining - self.spin)
        while True:
            now = clock()
            if now >= deadline:
                break
        late = now - deadline
        if late > self.reanchor:
            # re-anchor: the next deadline is one period from now, not a burst of missed ones
            self.t0 = now - self.k * self.period
            self.reanchors += 1
        self.k += 1
        return late


class TimingSummary(NamedTuple):
    period_p50_us: float
    period_p99_us: float
    period_max_us: float
    late_count: int
    over_2ms_share: float
    n_periods: int

    def as_attrs(self) -> dict:
        return {f"timing_{k}": (float(v) if isinstance(v, float) else int(v)) for k, v in self._asdict().items()}

    def line(self) -> str:
        return (f"period p50 {self.period_p50_us:.0f} us, p99 {self.period_p99_us:.0f} us, max {self.period_max_us:.0f} us, "
                f"late {self.late_count}, >2 ms {100 * self.over_2ms_share:.2f}%")


def timing_summary(timestamps: np.ndarray, late_mask: np.ndarray) -> TimingSummary:
    """Period statistics from the read timestamps (s) of a trial."""
    ts = np.asarray(timestamps, dtype=float)
    if ts.shape[0] < 2:
        return TimingSummary(float("nan"), float("nan"), float("nan"), int(np.count_nonzero(late_mask)), 0.0, 0)
    d = np.diff(ts) * 1e6
    return TimingSummary(period_p50_us=float(np.percentile(d, 50)), period_p99_us=float(np.percentile(d, 99)),
                         period_max_us=float(d.max()), late_count=int(np.count_nonzero(late_mask)),
                         over_2ms_share=float(np.mean(d > 2000.0)), n_periods=int(d.shape[0]))


_heap_frozen = False


def freeze_heap() -> None:
    """Collect once, then move every object into the permanent generation (``gc.freeze``), so that later
    collections (automatic ones, and the one before each trial) walk only objects made since: a session
    does it at start-up, before the device's idle service runs, because a full collection of its heap
    holds the GIL for ~0.5 s.  (``gc.get_freeze_count()`` walks that generation: never in the loop.)"""
    global _heap_frozen
    gc.collect()
    gc.freeze()
    _heap_frozen = True


def servo_cpu() -> int | None:
    """The CPU :func:`realtime_section` pins the servo thread to: the highest one allowed."""
    try:
        return max(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None


def _try_sched_fifo() -> bool:
    try:
        prio = max(1, os.sched_get_priority_max(os.SCHED_FIFO) - 10)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        return True
    except (AttributeError, PermissionError, OSError):
        return False


@contextlib.contextmanager
def realtime_section(*, enabled: bool = True, cpu: int | None = None) -> Iterator[dict]:
    """Real-time settings for the duration of a trial; yields what was applied."""
    applied = {"gc_frozen": False, "sched_fifo": False, "cpu_affinity": None}
    if not enabled:
        yield applied
        return
    old_aff = None
    old_sched = None
    was_frozen = _heap_frozen  # a session freezes its start-up heap once (freeze_heap)
    was_frozen = _heap_frozen  # a session freezes its start-up heap once (freeze_heap)
    try:
        gc.collect()
        gc.freeze()
        gc.disable()
        applied["gc_frozen"] = True
        try:
            old_aff = os.sched_getaffinity(0)
            target = cpu if cpu is not None else servo_cpu()
            os.sched_setaffinity(0, {target})
            applied["cpu_affinity"] = target
        except (AttributeError, OSError):
            old_aff = None
        try:
            old_sched = (os.sched_getscheduler(0), os.sched_getparam(0))
        except (AttributeError, OSError):
            old_sched = None
        applied["sched_fifo"] = _try_sched_fifo()
        yield applied
    finally:
        if applied["sched_fifo"] and old_sched is not None:
            try:
                os.sched_setscheduler(0, old_sched[0], old_sched[1])
            except OSError:
                pass
        if old_aff is not None:
            try:
                os.sched_setaffinity(0, old_aff)
            except OSError:
                pass
        if applied["gc_frozen"]:
            gc.enable()
            if not was_frozen:  # unfreezing a session's heap would make the next full collection long again
                gc.unfreeze()
