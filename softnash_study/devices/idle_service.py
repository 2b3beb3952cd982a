"""The idle service: keeps a force command going out while no servo loop drives the device.

A device whose firmware watchdog is armed (the Force Dimension SDK's ``dhdSetWatchdog``)
turns its forces off when no force command arrives within the watchdog duration.  A
session spends most of its time outside the 1 kHz trial loop (instructions, go-to-start,
countdown, questionnaires, the experimenter's menu), so something must keep commanding
zero force (or a gentle guiding spring) there: this thread.

Ownership, one at a time (the SDK is never called from two threads at once)::

    IDLE     the service calls ``step()`` every ``period_s`` under ``lock``
    SERVO    a servo loop owns the device (``claim(SERVO)`` ... ``release()``)
    DIRECT   a caller reads and writes by hand (an implicit claim, until ``release()``)

``claim`` takes the lock, so it returns between two service steps and the caller's first
command follows the service's last one without a gap; ``release`` wakes the service,
which commands at once.  While not IDLE the service sleeps on a condition (no wake-ups, so
it costs the servo loop nothing).  A ``step()`` that returns False (a fault) stops the
service's commands; the owner of the device finds out through its own status checks.

Pacing: deadline ``t0 + k period_s`` with ``time.sleep`` (no spin: the service must not
take a core from the servo loop's process); after a stall the schedule re-anchors to now.
The thread raises itself to SCHED_FIFO where the OS allows, and the GIL switch interval
is shortened to 0.5 ms while it runs, so a busy main thread hands the GIL over within
that time (Python's default is 5 ms).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from typing import Callable, Optional

IDLE, SERVO, DIRECT = "idle", "servo", "direct"
SWITCH_INTERVAL_S = 0.0005


class IdleService:
    """Runs ``step()`` every ``period_s`` while the device is IDLE (see the module docstring)."""

    def __init__(self, step: Callable[[], bool], *, period_s: float, lock: threading.Lock, name: str = "idle-service"):
        self._step = step
        self.period = float(period_s)
        self.lock = lock
        self.owner = IDLE
        self._cond = threading.Condition(lock)
        self._stop = False
        self._thread: Optional[threading.Thread] = None
        self._old_switch: Optional[float] = None
        self.name = name
        self.steps = 0
        self.max_gap_s = 0.0  # longest time between two service steps while IDLE
        self.stopped_on_fault = False

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> None:
        self._old_switch = sys.getswitchinterval()
        sys.setswitchinterval(min(self._old_switch, SWITCH_INTERVAL_S))
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop and join the thread (idempotent); the caller then owns the device."""
        with self._cond:
            self._stop = True
            self.owner = DIRECT
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._thread = None
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
            self._old_switch = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive() and not self.stopped_on_fault

    # ----------------------------------------------------------------- ownership
    def claim(self, owner: str) -> None:
        """Take the device from the service (returns between two service steps)."""
        with self._cond:
            self.owner = owner

    def release(self) -> None:
        """Hand the device back: the service commands at once."""
        with self._cond:
            if self._stop:
                return
            self.owner = IDLE
            self._cond.notify_all()

    # ----------------------------------------------------------------- the thread
    def _run(self) -> None:
        _try_realtime_priority()
        next_t = time.perf_counter()
        last: Optional[float] = None
        while True:
            with self._cond:
                if self._stop:
                    return
                if self.owner != IDLE:
                    self._cond.wait_for(lambda: self._stop or self.owner == IDLE)
                    if self._stop:
                        return
                    next_t = time.perf_counter()
                    last = None
                now = time.perf_counter()
                if last is not None and now - last > self.max_gap_s:
                    self.max_gap_s = now - last
                last = now
                ok = self._step()
                self.steps += 1
                if not ok:
                    self.stopped_on_fault = True
                    return
            next_t += self.period
            remaining = next_t - time.perf_counter()
            if remaining > 0:
                time.sleep(remaining)
            elif remaining < -2 * self.period:
                next_t = time.perf_counter()  # re-anchor after a stall instead of a burst


def _try_realtime_priority() -> None:
    try:
        prio = max(1, os.sched_get_priority_max(os.SCHED_FIFO) - 20)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except (AttributeError, PermissionError, OSError):
        pass
