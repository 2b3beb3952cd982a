"""The Force Dimension Omega.6 backend, through the SDK's C API (:mod:`softnash_study.devices.dhd`).

Lifecycle (docs/omega6.md explains it; every negative SDK return raises
:class:`~softnash_study.errors.DeviceError` carrying ``dhdErrorGetLastStr()``)::

    open       dhdOpen() | dhdOpenID(index) -> ID; identify (type, name, SDK, serial, firmware, com mode,
               handedness, effector mass); dhdSetMaxForce; dhdSetGravityCompensation
    watchdog   dhdEnableExpertMode  dhdSetWatchdog(n)  dhdGetWatchdog (must read n)  dhdDisableExpertMode
    velocity   dhdConfigLinearVelocity(window_ms, DHD_VELOCITY_WINDOWING)
    calibrate  dhdGetStatus: RESET = 1 -> refuse ("calibrate ...") or dhdWaitForReset(timeout)
    enable     dhdEnableForce(ON)  dhdSetForce(0, 0, 0)  then the idle service
    idle       every 1 ms (idle_service.py): dhdGetPositionAndOrientationRad  dhdGetLinearVelocity
               dhdSetForce(0 or the guiding spring); every status_period_s: dhdGetStatus
    servo      servo() hands the device to the trial loop between two idle steps; per step
               [dhdGetStatus every status_period_s and after a stall]  dhdGetPositionAndOrientationRad
               dhdGetLinearVelocity  dhdGetButton(0)  dhdGetTime  dhdSetForce; on exit the idle service resumes
    force-off  dhdGetStatus FORCE = 0: commands stop, ForcesOff carries FORCE_OFF_CAUSE; forces come back
               only through enable_forces() (confirmed by the experimenter after a button or velocity cause)
    close      the idle service stops; dhdSetForce(0, 0, 0); [dhdSetBrakes(ON)]  dhdStop  dhdClose

Per-sample flags (``sample_flags``, set by each read and write; records.py): ``FLAG_LATE`` when the
velocity estimator answered DHD_ERROR_TIMEOUT (fewer than two position updates in its
window: the step sends zero force), ``FLAG_SATURATED`` when dhdSetForce returned
DHD_MOTOR_SATURATED (the force applied was less than the force recorded).

The per-step calls allocate no ctypes objects: their outputs and ``byref`` references
are created once in the constructor.  ctypes.CDLL releases the GIL during each call.
"""

from __future__ import annotations

import ctypes
import time
import warnings
from typing import Any, Callable, Optional

from softnash_study.config.device import CALIBRATION_TIMEOUT_S, STATUS_PERIOD_S
from softnash_study.devices import dhd as _dhd
from softnash_study.devices.base import Device, DeviceInfo, OpenPolicy, force_bound
from softnash_study.devices.omega_runtime import OmegaRuntime
from softnash_study.errors import DeviceError, InputError

#: the SDK's default velocity estimator window, ms (dhdc.h DHD_VELOCITY_WINDOW)
VELOCITY_WINDOW_MS = _dhd.DHD_VELOCITY_WINDOW
#: the longest watchdog dhdSetWatchdog accepts: 255 x 125 us = 31.875 ms
WATCHDOG_MAX_MS = _dhd.DHD_WATCHDOG_MAX_TICKS * _dhd.DHD_WATCHDOG_TICK_S * 1e3
def watchdog_ticks(watchdog_ms: float) -> int:
    """dhdSetWatchdog's argument for ``watchdog_ms``: n = round(watchdog_ms / 0.125 ms), 1 <= n <= 255."""
    return max(1, min(_dhd.DHD_WATCHDOG_MAX_TICKS, int(round(watchdog_ms * 1e-3 / _dhd.DHD_WATCHDOG_TICK_S))))


def _identity(lib: _dhd.Dhd, dev_id: int) -> dict[str, Any]:
    """Provenance of the unit: SDK and firmware versions, serial, com mode, handedness, effector mass."""
    out: dict[str, Any] = {"sdk_version": lib.sdk_version()}
    serial = ctypes.c_ushort()
    if lib.dhdGetSerialNumber(ctypes.byref(serial), dev_id) < 0:
        err_code, _ = lib.last_error()
        if err_code not in (_dhd.DHD_ERROR_NOT_AVAILABLE, _dhd.DHD_ERROR_NOT_IMPLEMENTED):
            raise lib.error("dhdGetSerialNumber")
        out["serial"] = None  # the device has no serial number to report
    else:
        out["serial"] = str(serial.value)
    value = ctypes.c_double()
    if lib.has("dhdGetVersion") and lib.dhdGetVersion(ctypes.byref(value), dev_id) >= 0:
        out["firmware_version"] = f"{value.value:g}"
    if lib.has("dhdGetComMode"):
        mode = int(lib.dhdGetComMode(dev_id))
        if mode >= 0:
            out["com_mode"] = _dhd.COM_MODES.get(mode, f"mode {mode}")
    if lib.has("dhdIsLeftHanded"):
        out["handedness"] = "left" if lib.dhdIsLeftHanded(dev_id) else "right"
    if lib.has("dhdGetEffectorMass") and lib.dhdGetEffectorMass(ctypes.byref(value), dev_id) >= 0:
        out["effector_mass_kg"] = float(value.value)
    return out


class Omega6Device(OmegaRuntime, Device):
    """A Force Dimension Omega.6 through libdhd.

    Parameters
    ----------
    max_force_N
        Bound on ``||F||`` (N), also given to ``dhdSetMaxForce``; at most the device's
        12 N continuous force.
    index
        Device index for ``dhdOpenID``; ``None`` opens the first device (``dhdOpen``).
    gravity_compensation
        ``dhdSetGravityCompensation(DHD_ON)``: the SDK cancels the linkage's weight.
    watchdog_ms
        Firmware watchdog: the device turns its forces off when no force command arrives
        for this long, 1..31 ms (``None``: off).  Set in 125 us steps and read back.
    watchdog_required
        Refuse to open without a working watchdog (a participant session; ``--no-watchdog``
        turns this off); otherwise a missing watchdog is a warning.
    brakes_on_close
        ``dhdSetBrakes(DHD_ON)`` before ``dhdStop`` (which itself leaves the device braked).
    calibration
        An uncalibrated device (``DHD_STATUS_RESET``): ``"refuse"`` (a DeviceError saying how to
        calibrate) or ``"wait"`` (``on_message`` tells the experimenter, then ``dhdWaitForReset``
        for up to ``calibration_timeout_s``).
    velocity_window_ms
        The SDK velocity estimator's window (``dhdConfigLinearVelocity``), default 20 ms.
    status_period_s
        ``dhdGetStatus`` at least this often, in the idle service and in the servo loop.
    idle_service
        Keep zero force (or the guiding spring) going out every ``period_s`` while no servo loop
        owns the device (:mod:`~softnash_study.devices.idle_service`); off only for tests of the
        bare call sequence.
    lib_path
        Full path of libdhd.so; ``None`` searches as :func:`~softnash_study.devices.dhd.find_dhd_library`.
    """

    backend = "omega6"

    @classmethod
    def from_protocol(cls, protocol=None, *, participant=None, display=None, max_force_N=None,
                      opening: Optional[OpenPolicy] = None) -> "Omega6Device":
        """The Omega.6 with the protocol's ``device`` block (the defaults without a protocol), opened as
        ``opening`` asks (a participant session requires the watchdog and waits for or refuses calibration)."""
        opening = opening or OpenPolicy()
        kw: dict[str, Any] = {"watchdog_required": opening.watchdog_required, "calibration": opening.calibration,
                              "on_message": opening.on_message}
        if protocol is not None:
            d = protocol.device
            o = d.omega6
            kw.update(index=o.index, gravity_compensation=o.gravity_compensation, watchdog_ms=o.watchdog_ms,
                      brakes_on_close=o.brakes_on_close, velocity_window_ms=d.velocity_window,
                      calibration_timeout_s=o.calibration_timeout_s or CALIBRATION_TIMEOUT_S,
                      status_period_s=o.status_period_s or STATUS_PERIOD_S, period_s=protocol.trial.dt)
        return cls(max_force_N=force_bound(protocol, max_force_N), **kw)

    def __init__(self, *, max_force_N: float, index: Optional[int] = None, gravity_compensation: bool = True,
                 watchdog_ms: Optional[float] = 20, watchdog_required: bool = False, brakes_on_close: bool = True,
                 calibration: str = "refuse", calibration_timeout_s: float = 120.0,
                 velocity_window_ms: int = VELOCITY_WINDOW_MS, status_period_s: float = 0.05,
                 period_s: float = 0.001, idle_service: bool = True, lib_path: Optional[str] = None,
                 on_message: Optional[Callable[[str], None]] = None):
        super().__init__(max_force_N=max_force_N)
        if index is not None and not (isinstance(index, int) and 0 <= index <= 127):
            raise InputError(f"index: must be a device index 0..127 or None, got {index!r}")
        if watchdog_ms is not None and not (1 <= watchdog_ms <= WATCHDOG_MAX_MS):
            raise InputError(f"watchdog_ms: dhdSetWatchdog accepts 1..{WATCHDOG_MAX_MS:g} ms "
                             f"(255 steps of 125 us) or null, got {watchdog_ms}")
        if calibration not in ("refuse", "wait"):
            raise InputError(f"calibration: must be 'refuse' or 'wait', got {calibration!r}")
        if not (isinstance(velocity_window_ms, int) and 1 <= velocity_window_ms <= 1000):
            raise InputError(f"velocity_window_ms: must be an integer 1..1000 ms, got {velocity_window_ms!r}")
        if not (0 < status_period_s <= 0.1):
            raise InputError(f"status_period_s: must be in (0, 0.1] s (10 Hz or faster), got {status_period_s}")
        self.index = index
        self.gravity_compensation = bool(gravity_compensation)
        self.watchdog_ms = watchdog_ms
        self.watchdog_required = bool(watchdog_required)
        self.brakes_on_close = bool(brakes_on_close)
        self.calibration = calibration
        self.calibration_timeout_s = float(calibration_timeout_s)
        self.velocity_window_ms = velocity_window_ms
        self.status_period_s = float(status_period_s)
        self.period_s = float(period_s)
        self.use_idle_service = bool(idle_service)
        self.lib_path = lib_path
        self.on_message = on_message
        self._lib: Optional[_dhd.Dhd] = None
        self._id = -1
        self._forces_on = False
        self._fault: Optional[str] = None  # the SDK error that ended the run, if any
        self._init_runtime()

    # ----------------------------------------------------------------- open / close
    def _open(self) -> DeviceInfo:
        lib = _dhd.load_dhd(self.lib_path)
        if self.index is None:
            dev_id = lib.dhdOpen()
            what = "dhdOpen()"
        else:
            dev_id = lib.dhdOpenID(self.index)
            what = f"dhdOpenID({self.index})"
        if dev_id < 0:
            code, text = lib.last_error()
            raise DeviceError(f"omega6: {what} failed: {text} (is the Omega.6 powered and on USB, and does the "
                              f"udev rule give you access? see docs/omega6.md)")
        self._lib, self._id, self._fault = lib, dev_id, None
        try:
            return self._configure(lib, dev_id)
        except BaseException:
            self._release(zero_force=self._forces_on, raise_errors=False)
            raise

    def _configure(self, lib: _dhd.Dhd, dev_id: int) -> DeviceInfo:
        code, model, stype = self._identify(lib, dev_id)
        ident = _identity(lib, dev_id)
        if lib.has("dhdSetMaxForce"):
            lib.check(lib.dhdSetMaxForce(self.max_force_N, dev_id), "dhdSetMaxForce")
        else:
            warnings.warn("omega6: this SDK has no dhdSetMaxForce; the force bound is enforced in software only",
                          UserWarning, stacklevel=4)
        on_off = _dhd.DHD_ON if self.gravity_compensation else _dhd.DHD_OFF
        lib.check(lib.dhdSetGravityCompensation(on_off, dev_id), "dhdSetGravityCompensation")
        watchdog_set = self._set_watchdog(lib, dev_id)
        lib.check(lib.dhdConfigLinearVelocity(self.velocity_window_ms, _dhd.DHD_VELOCITY_WINDOWING, dev_id),
                  "dhdConfigLinearVelocity")
        self._wait_calibrated(lib, dev_id)
        self._bind_hot_path(lib)
        lib.check(lib.dhdEnableForce(_dhd.DHD_ON, dev_id), "dhdEnableForce")
        self._forces_on = True
        lib.check(lib.dhdSetForce(0.0, 0.0, 0.0, dev_id), "dhdSetForce")  # the first command at once
        self._last_cmd = time.perf_counter()
        lib.dhdGetComFreq(dev_id)  # resets the SDK's rate counter: com_rate_hz() measures from here
        self._start_service()
        return DeviceInfo(
            backend="omega6", model=model, simulated=False, max_force_N=stype.max_force_N,
            sdk_version=ident.pop("sdk_version"), serial=ident.pop("serial"),
            extra={"system_type": code, "device_id": dev_id, "library": lib.location.path,
                   "gravity_compensation": self.gravity_compensation,
                   "watchdog_ms": watchdog_set if watchdog_set is not None else "off",
                   "velocity_window_ms": self.velocity_window_ms, **ident},
        )

    def _identify(self, lib: _dhd.Dhd, dev_id: int) -> tuple[int, str, _dhd.SystemType]:
        """System type and name; refuses devices that are not a delta/omega."""
        code = lib.check(lib.dhdGetSystemType(dev_id), "dhdGetSystemType")
        stype = _dhd.system_type(code)
        if lib.has("dhdGetSystemName"):
            raw = lib.dhdGetSystemName(dev_id)
            if raw is None:
                raise lib.error("dhdGetSystemName")
            model = raw.decode("utf-8", "replace").strip() or stype.name
        else:
            model = stype.name
        if stype.family == "other":
            raise DeviceError(f"omega6: the connected device is {model} (system type {code}), not a Force Dimension "
                              f"delta/omega; refusing to drive it (use a matching backend)")
        if code not in _dhd.OMEGA6_TYPES:
            warnings.warn(f"omega6: the connected device is {model} (system type {code}), not an Omega.6; the study "
                          f"protocol assumes an Omega.6", UserWarning, stacklevel=5)
        return code, model, stype

    def _set_watchdog(self, lib: _dhd.Dhd, dev_id: int) -> Optional[float]:
        """Arm the firmware watchdog (an expert-SDK call) and read it back; returns the duration in ms, or
        None when the session runs without it (refused when ``watchdog_required``)."""
        if self.watchdog_ms is None or not lib.has("dhdSetWatchdog"):
            why = ("watchdog_ms is null" if self.watchdog_ms is None
                   else "this SDK has no dhdSetWatchdog (added in SDK 3.3.2)")
            return self._no_watchdog(why)
        ticks = watchdog_ticks(self.watchdog_ms)
        lib.check(lib.dhdEnableExpertMode(), "dhdEnableExpertMode")
        try:
            rc = lib.dhdSetWatchdog(ticks, dev_id)
            if rc < 0:
                err_code, text = lib.last_error()
                if err_code in (_dhd.DHD_ERROR_NOT_AVAILABLE, _dhd.DHD_ERROR_NOT_IMPLEMENTED):
                    return self._no_watchdog(f"the device has no watchdog ({text})")
                raise lib.error("dhdSetWatchdog")
            if lib.has("dhdGetWatchdog"):
                back = ctypes.c_ubyte()
                lib.check(lib.dhdGetWatchdog(ctypes.byref(back), dev_id), "dhdGetWatchdog")
                if back.value != ticks:
                    raise DeviceError(f"omega6: dhdSetWatchdog({ticks}) but dhdGetWatchdog reads {back.value}: the "
                                      "device did not take the watchdog duration")
        finally:
            lib.check(lib.dhdDisableExpertMode(), "dhdDisableExpertMode")
        return ticks * _dhd.DHD_WATCHDOG_TICK_S * 1e3

    def _no_watchdog(self, why: str) -> None:
        if self.watchdog_required:
            raise DeviceError(f"omega6: no device watchdog: {why}; a participant session needs it (a host stall "
                              "would leave the last force on); pass --no-watchdog to run without it")
        warnings.warn(f"omega6: running without the device watchdog: {why}", UserWarning, stacklevel=6)
        return None

    def _wait_calibrated(self, lib: _dhd.Dhd, dev_id: int) -> None:
        """DHD_STATUS_RESET = 1: not calibrated; no force until it is (wait with dhdWaitForReset, or refuse)."""
        if not self._status(lib, dev_id)[_dhd.DHD_STATUS_RESET]:
            return
        how = ("calibrate the Omega.6: move the handle into its calibration position (pushed fully in) and "
               "hold it there until the device reports calibration")
        if self.calibration == "refuse" or not lib.has("dhdWaitForReset"):
            raise DeviceError(f"omega6: the device is not calibrated: {how}, then start again")
        if self.on_message is not None:
            self.on_message(f"the device is not calibrated: {how} (waiting up to {self.calibration_timeout_s:g} s)")
        if lib.dhdWaitForReset(int(self.calibration_timeout_s * 1e3), dev_id) < 0:
            raise DeviceError(f"omega6: the device was not calibrated within {self.calibration_timeout_s:g} s: {how}, "
                              "then start again")
        if self._status(lib, dev_id)[_dhd.DHD_STATUS_RESET]:
            raise DeviceError(f"omega6: the device still reports RESET after dhdWaitForReset: {how}")

    def _status(self, lib: _dhd.Dhd, dev_id: int) -> list[int]:
        buf = self._status_buf
        lib.check(lib.dhdGetStatus(buf, dev_id), "dhdGetStatus")
        return buf[:_dhd.DHD_MAX_STATUS]

    def _bind_hot_path(self, lib: _dhd.Dhd) -> None:
        self._get_pos_rot = lib.dhdGetPositionAndOrientationRad if lib.has("dhdGetPositionAndOrientationRad") else None
        self._get_position = lib.dhdGetPosition
        self._get_velocity = lib.dhdGetLinearVelocity
        self._get_time = lib.dhdGetTime
        self._set_force = lib.dhdSetForce
        self._get_status = lib.dhdGetStatus
        self._get_button = lib.dhdGetButton if lib.has("dhdGetButton") else None
        self.has_orientation = self._get_pos_rot is not None

    def _close(self) -> None:
        # Device.close has stopped the idle service (_before_close) and sent the zero force
        # through _write.  After a fault (a read or write failed: typically a disconnect) the
        # release calls fail for the same reason; they are still attempted, but only a
        # healthy device reports them.
        self._release(zero_force=False, raise_errors=self._fault is None)

    def _release(self, *, zero_force: bool, raise_errors: bool) -> None:
        """[dhdSetForce(0, 0, 0)] -> [dhdSetBrakes(ON)] -> dhdStop -> dhdClose, each attempted;
        the first failure is raised afterwards when ``raise_errors``."""
        self._stop_service()
        lib, dev_id = self._lib, self._id
        if lib is None:
            return
        self._lib, self._id = None, -1
        self._unbind_hot_path()
        first: Optional[DeviceError] = None
        steps = []
        if zero_force:  # an open that failed after forces were enabled
            steps.append(("dhdSetForce", lambda: lib.dhdSetForce(0.0, 0.0, 0.0, dev_id)))
        if self.brakes_on_close:
            steps.append(("dhdSetBrakes", lambda: lib.dhdSetBrakes(_dhd.DHD_ON, dev_id)))
        steps.append(("dhdStop", lambda: lib.dhdStop(dev_id)))
        steps.append(("dhdClose", lambda: lib.dhdClose(dev_id)))
        self._forces_on = False
        for name, call in steps:
            if call() < 0 and first is None:
                first = lib.error(name)
        if first is not None and raise_errors:
            raise first

    def clock(self) -> float:
        """``dhdGetTime()``: the SDK's clock, which stamps every reading (s)."""
        return float(self._get_time()) if self.is_open else super().clock()
