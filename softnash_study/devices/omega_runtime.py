"""The running Omega.6: the idle service, the servo hand-over, status polling and force-off.

:class:`OmegaRuntime` is the half of :class:`~softnash_study.devices.omega.Omega6Device`
that runs once forces are on (omega.py opens, configures and closes).  SDK facts used
here (Force Dimension SDK reference, ``dhdc.h``; docs/omega6.md cites the sources):

- the firmware watchdog turns forces off when no force command arrives within its
  duration, so a command goes out every ``period_s`` from enable to close: by the idle
  service (:mod:`~softnash_study.devices.idle_service`) or by the owner of :meth:`servo`;
- ``dhdGetStatus``: ``DHD_STATUS_FORCE`` (5) says whether forces are on and
  ``DHD_STATUS_FORCE_OFF_CAUSE`` (14) why not; polled every ``status_period_s`` and after a
  stall; once forces are off no further force is commanded (:class:`ForcesOff`);
- ``dhdEnableForce(ON)`` overrides the force button, so after a button or velocity-threshold
  force-off forces come back only through :meth:`enable_forces` with ``confirmed=True``;
- ``dhdGetLinearVelocity`` answers ``DHD_ERROR_TIMEOUT`` with fewer than two position updates
  inside the estimator window: the sample is late (zero force), not a device failure;
- ``dhdSetForce`` returning ``DHD_MOTOR_SATURATED`` (2): the force applied was less than
  commanded; the sample is flagged.

Guiding spring (idle only, :meth:`set_hold`): ``F = -k (p - p_hold) - b p'``, scaled to
``||F|| <= hold_max_N <= 2 N``.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import threading
import time
from typing import Any, Iterator, Optional

import numpy as np

from softnash_study.devices import dhd as _dhd
from softnash_study.devices.idle_service import DIRECT, IDLE, SERVO, IdleService
from softnash_study.errors import DeviceError, ForcesOff
from softnash_study.records import FLAG_LATE, FLAG_SATURATED

#: the guiding spring never pushes harder than this (N)
HOLD_MAX_N = 2.0
#: per-sample flag bits
SAMPLE_LATE = FLAG_LATE
SAMPLE_SATURATED = FLAG_SATURATED
#: force-off causes after which forces come back only when the experimenter confirms
CONFIRM_CAUSES = frozenset({_dhd.DHD_FORCE_OFF_BUTTON, _dhd.DHD_FORCE_OFF_VELOCITY})


class OmegaRuntime:
    """Mixin of Omega6Device: everything between enable and close (see the module docstring)."""

    def _init_runtime(self) -> None:
        c = ctypes.c_double
        self._px, self._py, self._pz, self._oa, self._ob, self._og = (c() for _ in range(6))
        self._vx, self._vy, self._vz = c(), c(), c()
        self._rp = tuple(ctypes.byref(x) for x in (self._px, self._py, self._pz))
        self._ro = tuple(ctypes.byref(x) for x in (self._oa, self._ob, self._og))
        self._rv = tuple(ctypes.byref(x) for x in (self._vx, self._vy, self._vz))
        self._status_buf = (ctypes.c_int * _dhd.STATUS_BUFFER)()
        self._lock = threading.Lock()
        self._service: Optional[IdleService] = None
        self._owner = IDLE
        self.sample_flags = 0
        self.orientation = np.zeros(3)
        self.button = 0
        self.has_orientation = False
        self._next_status = 0.0
        self._last_cmd = 0.0
        self._max_cmd_gap = 0.0  # the longest time between two force commands since the last status poll
        self._off: Optional[ForcesOff] = None
        self._service_error: Optional[str] = None
        self._hold: Optional[np.ndarray] = None
        self._hold_k = 100.0  # N/m
        self._hold_b = 5.0  # N s/m
        self._hold_max = HOLD_MAX_N
        self._idle_p = np.full(3, np.nan)
        self._unbind_hot_path()

    def _unbind_hot_path(self) -> None:
        self._get_pos_rot: Any = None
        self._get_position: Any = None
        self._get_velocity: Any = None
        self._get_time: Any = None
        self._set_force: Any = None
        self._get_status: Any = None
        self._get_button: Any = None

    # ----------------------------------------------------------------- the idle service
    def _start_service(self) -> None:
        self._owner = IDLE
        if not self.use_idle_service:
            self._owner = DIRECT
            return
        self._service = IdleService(self._idle_step, period_s=self.period_s, lock=self._lock, name="omega6-idle")
        self._service.start()

    def _stop_service(self) -> None:
        if self._service is not None:
            self._service.stop()
        self._owner = DIRECT

    def close(self) -> None:
        """Stop the idle service, command zero force, release the device (idempotent)."""
        self._stop_service()
        super().close()

    def _idle_step(self) -> bool:
        """One idle-service step (under the lock): read, command zero or the guiding spring, poll status."""
        dev_id = self._id
        try:
            self._read_state(dev_id)
        except DeviceError as exc:
            self._service_error = str(exc)
            return False
        p = self._idle_p
        p[0], p[1], p[2] = self._px.value, self._py.value, self._pz.value
        now = time.perf_counter()
        if now >= self._next_status and not self._poll_quietly(now):
            return True  # forces are off: read on (the cursor), command nothing
        if self._off is not None:
            return True
        fx = fy = fz = 0.0
        hold = self._hold
        if hold is not None and not (self.sample_flags & SAMPLE_LATE):
            fx, fy, fz = _spring(p, hold, (self._vx.value, self._vy.value, self._vz.value), self._hold_k,
                                 self._hold_b, self._hold_max)
        if now - self._last_cmd > self._max_cmd_gap:
            self._max_cmd_gap = now - self._last_cmd
        self._last_cmd = now
        if self._set_force(fx, fy, fz, dev_id) < 0:
            self._service_error = str(self._lib.error("dhdSetForce"))
            return False
        return True

    def _poll_quietly(self, now: float) -> bool:
        try:
            self._poll_status(now)
        except ForcesOff:
            return False
        return True

    # ----------------------------------------------------------------- ownership
    @contextlib.contextmanager
    def servo(self) -> Iterator[None]:
        """The caller's servo loop owns the device inside; the idle service stops between two of its
        steps on entry and resumes at once on exit.  Checks the device status on entry."""
        self._claim(SERVO)
        try:
            self._poll_status(time.perf_counter(), stall_s=0.0)
            yield
        finally:
            self.release()

    def _claim(self, owner: str) -> None:
        if not self.is_open:
            raise DeviceError("omega6: the device is not open")
        if self._service is not None:
            self._service.claim(owner)
            if self._service_error is not None:
                raise DeviceError(self._service_error)
        self._owner = owner

    def release(self) -> None:
        """Hand the device back to the idle service (after a servo loop or direct reads)."""
        if self._service is not None and self.is_open:
            self._owner = IDLE
            self._service.release()

    def idle_position(self) -> np.ndarray:
        """The handle position (m) as last read by the idle service (NaN before the first read)."""
        with self._lock:
            return self._idle_p.copy()

    def set_hold(self, target: Optional[np.ndarray], *, stiffness_N_m: float = 100.0, max_force_N: float = 1.0) -> None:
        """Guide the handle towards ``target`` (m) while idle with a spring of at most ``max_force_N``
        (<= 2 N); ``None`` returns to zero force."""
        if not (0.0 <= max_force_N <= HOLD_MAX_N):
            raise DeviceError(f"omega6: the guiding spring is limited to {HOLD_MAX_N:g} N, got {max_force_N}")
        with self._lock:
            self._hold = None if target is None or max_force_N == 0 else np.array(target, dtype=float)
            self._hold_k, self._hold_max = float(stiffness_N_m), float(max_force_N)

    # ----------------------------------------------------------------- status and force-off
    def _poll_status(self, now: float, *, stall_s: Optional[float] = None) -> None:
        """dhdGetStatus; raises ForcesOff (and commands nothing more) when forces are off."""
        self._next_status = now + self.status_period_s
        if self._off is not None:
            raise self._off
        st = self._status_buf
        if self._get_status(st, self._id) < 0:
            raise self._failed("dhdGetStatus")
        gap = max(self._max_cmd_gap, now - self._last_cmd) if stall_s is None else stall_s
        self._max_cmd_gap = 0.0
        if st[_dhd.DHD_STATUS_FORCE]:
            return
        cause = int(st[_dhd.DHD_STATUS_FORCE_OFF_CAUSE])
        text = f"forces turned off by the device: {_dhd.force_off_cause(cause)}"
        if cause == _dhd.DHD_FORCE_OFF_WATCHDOG and gap > 0:
            text += f" (host stall of {gap * 1e3:.0f} ms)"
        if cause in CONFIRM_CAUSES:
            text += "; forces come back only when the experimenter confirms"
        self._forces_on = False
        self._off = ForcesOff(f"omega6: {text}", cause=_dhd.force_off_cause(cause),
                              needs_confirmation=cause in CONFIRM_CAUSES, detected_at=now)
        raise self._off

    def forces_state(self) -> tuple[bool, str]:
        """``(forces on, cause)`` from dhdGetStatus now (cause "" while on)."""
        with self._lock:
            try:
                self._poll_status(time.perf_counter(), stall_s=0.0)
            except ForcesOff as exc:
                return False, exc.cause
        return True, ""

    def status(self) -> dict[str, int]:
        """``dhdGetStatus`` now, by name (dhdc.h ``DHD_STATUS_*``)."""
        with self._lock:
            st = self._status_buf
            if self._get_status(st, self._id) < 0:
                raise self._failed("dhdGetStatus")
            return {name: int(st[i]) for i, name in enumerate(_dhd.DHD_STATUS_NAMES)}

    def enable_forces(self, *, confirmed: bool = False) -> None:
        """Turn forces back on after a force-off (dhdEnableForce(ON), then zero force at once).
        After a button or velocity-threshold cause only with ``confirmed`` (the experimenter's decision)."""
        with self._lock:
            off = self._off
            if off is not None and off.needs_confirmation and not confirmed:
                raise off
            self._lib.check(self._lib.dhdEnableForce(_dhd.DHD_ON, self._id), "dhdEnableForce")
            self._lib.check(self._set_force(0.0, 0.0, 0.0, self._id), "dhdSetForce")
            self._last_cmd = time.perf_counter()
            self._off = None
            self._forces_on = True

    def prepare_trial(self, context: Any) -> None:
        """Before a trial: status check; after a watchdog or software force-off forces come back on here;
        after a button or velocity-threshold force-off this raises ForcesOff (the experimenter confirms)."""
        if not self.is_open:
            raise DeviceError("omega6: prepare_trial on a closed device")
        if self._service_error is not None:
            raise DeviceError(self._service_error)
        on, _ = self.forces_state()
        if not on:
            self.enable_forces(confirmed=False)

    def service_stats(self, *, reset: bool = False) -> dict[str, Any]:
        """The idle service's steps and its longest gap between two steps (s) since the last reset."""
        svc = self._service
        out = {"idle_steps": 0 if svc is None else svc.steps, "idle_max_gap_s": 0.0 if svc is None else svc.max_gap_s}
        if reset and svc is not None:
            svc.max_gap_s = 0.0
        return out

    def com_rate_hz(self) -> float:
        """The SDK's measured communication rate, Hz (``1000 * dhdGetComFreq()``): the force commands
        since its previous call (it resets its count at each call)."""
        if not self.is_open:
            raise DeviceError("omega6: com_rate_hz on a closed device")
        with self._lock:
            f = float(self._lib.dhdGetComFreq(self._id)) * 1e3
        return f if math.isfinite(f) else 0.0

    # ----------------------------------------------------------------- 1 kHz path
    def _read_state(self, dev_id: int) -> None:
        """Position (+ orientation) and velocity into the ctypes outputs; sets ``sample_flags``."""
        self.sample_flags = 0
        if self._get_pos_rot is not None:
            rp, ro = self._rp, self._ro
            if self._get_pos_rot(rp[0], rp[1], rp[2], ro[0], ro[1], ro[2], dev_id) < 0:
                raise self._failed("dhdGetPositionAndOrientationRad")
        else:
            rp = self._rp
            if self._get_position(rp[0], rp[1], rp[2], dev_id) < 0:
                raise self._failed("dhdGetPosition")
        rv = self._rv
        if self._get_velocity(rv[0], rv[1], rv[2], dev_id) < 0:
            if self._lib.dhdErrorGetLast() != _dhd.DHD_ERROR_TIMEOUT:
                raise self._failed("dhdGetLinearVelocity")
            self.sample_flags = SAMPLE_LATE  # the estimator's window holds < 2 updates: zero force this step

    def _read(self, position_out: np.ndarray, velocity_out: np.ndarray) -> float:
        if self._owner == IDLE:
            self._claim(DIRECT)
        now = time.perf_counter()
        if now >= self._next_status or now - self._last_cmd > 0.5e-3 * (self.watchdog_ms or 20):
            self._poll_status(now)
        dev_id = self._id
        self._read_state(dev_id)
        position_out[0] = self._px.value
        position_out[1] = self._py.value
        position_out[2] = self._pz.value
        velocity_out[0] = self._vx.value
        velocity_out[1] = self._vy.value
        velocity_out[2] = self._vz.value
        o = self.orientation
        o[0], o[1], o[2] = self._oa.value, self._ob.value, self._og.value
        if self._get_button is not None:
            b = self._get_button(0, dev_id)
            if b < 0:
                raise self._failed("dhdGetButton")
            self.button = b
        return self._get_time()

    def _write(self, force: np.ndarray) -> None:
        if self._owner == IDLE:
            self._claim(DIRECT)
        fx, fy, fz = force.item(0), force.item(1), force.item(2)
        if self._off is not None and (fx != 0.0 or fy != 0.0 or fz != 0.0):
            raise self._off  # forces are off: no force command goes out (zero, on close, still does)
        now = time.perf_counter()  # before the call: a stall inside it counts as a gap
        if now - self._last_cmd > self._max_cmd_gap:
            self._max_cmd_gap = now - self._last_cmd
        self._last_cmd = now
        rc = self._set_force(fx, fy, fz, self._id)
        if rc < 0:
            raise self._failed("dhdSetForce")
        if rc == _dhd.DHD_MOTOR_SATURATED:
            self.sample_flags |= SAMPLE_SATURATED

    def _failed(self, call: str) -> DeviceError:
        exc = self._lib.error(call)
        if self._fault is None:
            self._fault = str(exc)
        return exc


def _spring(p: np.ndarray, target: np.ndarray, v: tuple[float, float, float], k: float, b: float,
            f_max: float) -> tuple[float, float, float]:
    """F = -k (p - target) - b v, scaled so that ||F|| <= f_max."""
    f = [-k * (p[i] - target[i]) - b * v[i] for i in range(3)]
    n = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    if not math.isfinite(n):
        return 0.0, 0.0, 0.0
    if n > f_max:
        f = [x * f_max / n for x in f]
    return f[0], f[1], f[2]
