"""The Force Dimension Omega.6 backend, through the SDK's C API (:mod:`softnash_study.devices.dhd`).

Call order (every negative SDK return raises :class:`~softnash_study.errors.DeviceError`
carrying ``dhdErrorGetLastStr()``)::

    open   dhdOpen() | dhdOpenID(index)        -> device ID
           dhdGetSystemType(ID)                  omega.6 (34, 36) accepted; other delta/omega: warning;
                                                 anything else: refused (the device is closed again)
           dhdGetSystemName(ID)  dhdGetSDKVersion(...)  dhdGetSerialNumber(&sn, ID)
           dhdSetMaxForce(max_force_N, ID)       the SDK's own bound, below ours
           dhdSetGravityCompensation(ON|OFF, ID)
           dhdEnableExpertMode()  dhdSetWatchdog(round(watchdog_ms / 0.125), ID)  dhdDisableExpertMode()
           dhdConfigLinearVelocity(20, DHD_VELOCITY_WINDOWING, ID)
           dhdEnableForce(DHD_ON, ID)
           dhdGetComFreq(ID)
    step   dhdGetPosition(&x, &y, &z, ID)  dhdGetLinearVelocity(&vx, &vy, &vz, ID)  dhdGetTime()
           dhdSetForce(fx, fy, fz, ID)
    trial  dhdEnableForce(DHD_ON, ID)            (prepare_trial: re-arms forces after a watchdog trip)
    close  dhdSetForce(0, 0, 0, ID)              (by Device.close)
           [dhdSetBrakes(DHD_ON, ID)]  dhdStop(ID)  dhdClose(ID)

The per-step calls allocate no ctypes objects: the six ``c_double`` outputs and
their ``byref`` references are created once in the constructor.  ctypes.CDLL
releases the GIL during each call.
"""

from __future__ import annotations

import ctypes
import math
import warnings
from typing import Any, Optional

import numpy as np

from softnash_study.devices import dhd as _dhd
from softnash_study.devices.base import Device, DeviceInfo, force_bound
from softnash_study.errors import DeviceError, InputError

#: the SDK's velocity estimator window, ms (dhdc.h DHD_VELOCITY_WINDOW)
VELOCITY_WINDOW_MS = _dhd.DHD_VELOCITY_WINDOW
#: the longest watchdog dhdSetWatchdog accepts: 255 x 125 us = 31.875 ms
WATCHDOG_MAX_MS = _dhd.DHD_WATCHDOG_MAX_TICKS * _dhd.DHD_WATCHDOG_TICK_S * 1e3


def watchdog_ticks(watchdog_ms: float) -> int:
    """dhdSetWatchdog's argument for ``watchdog_ms``: n = round(watchdog_ms / 0.125 ms), 1 <= n <= 255."""
    return max(1, min(_dhd.DHD_WATCHDOG_MAX_TICKS, int(round(watchdog_ms * 1e-3 / _dhd.DHD_WATCHDOG_TICK_S))))


class Omega6Device(Device):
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
        SDK watchdog: the controller drops forces when no force arrives for this long,
        1..31 ms (``None``: off).  Set in 125 us steps where the SDK has ``dhdSetWatchdog``.
    brakes_on_close
        ``dhdSetBrakes(DHD_ON)`` before ``dhdStop`` (which itself leaves the device braked).
    lib_path
        Full path of libdhd.so; ``None`` searches as :func:`~softnash_study.devices.dhd.find_dhd_library`.
    """

    backend = "omega6"

    @classmethod
    def from_protocol(cls, protocol=None, *, participant=None, display=None, max_force_N=None) -> "Omega6Device":
        """The Omega.6 with the protocol's ``device.omega6`` settings (the defaults without a protocol)."""
        if protocol is None:
            return cls(max_force_N=force_bound(protocol, max_force_N))
        o = protocol.device.omega6
        return cls(max_force_N=force_bound(protocol, max_force_N), index=o.index,
                   gravity_compensation=o.gravity_compensation, watchdog_ms=o.watchdog_ms,
                   brakes_on_close=o.brakes_on_close)

    def __init__(self, *, max_force_N: float, index: Optional[int] = None, gravity_compensation: bool = True,
                 watchdog_ms: Optional[int] = 20, brakes_on_close: bool = True, lib_path: Optional[str] = None):
        super().__init__(max_force_N=max_force_N)
        if index is not None and not (isinstance(index, int) and 0 <= index <= 127):
            raise InputError(f"index: must be a device index 0..127 or None, got {index!r}")
        if watchdog_ms is not None and not (1 <= watchdog_ms <= WATCHDOG_MAX_MS):
            raise InputError(f"watchdog_ms: dhdSetWatchdog accepts 1..{WATCHDOG_MAX_MS:g} ms "
                             f"(255 steps of 125 us) or null, got {watchdog_ms}")
        self.index = index
        self.gravity_compensation = bool(gravity_compensation)
        self.watchdog_ms = watchdog_ms
        self.brakes_on_close = bool(brakes_on_close)
        self.lib_path = lib_path
        self._lib: Optional[_dhd.Dhd] = None
        self._id = -1
        self._forces_on = False
        self._fault: Optional[str] = None  # the SDK error that ended the run, if any
        # Outputs of the per-step calls and their byref() references, created once:
        # the 1 kHz path makes no ctypes objects.
        self._px, self._py, self._pz = ctypes.c_double(), ctypes.c_double(), ctypes.c_double()
        self._vx, self._vy, self._vz = ctypes.c_double(), ctypes.c_double(), ctypes.c_double()
        self._rp = (ctypes.byref(self._px), ctypes.byref(self._py), ctypes.byref(self._pz))
        self._rv = (ctypes.byref(self._vx), ctypes.byref(self._vy), ctypes.byref(self._vz))
        self._get_position: Any = None
        self._get_velocity: Any = None
        self._get_time: Any = None
        self._set_force: Any = None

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
                          f"protocol assumes an Omega.6", UserWarning, stacklevel=4)
        sdk_version = lib.sdk_version()
        serial = ctypes.c_ushort()
        if lib.dhdGetSerialNumber(ctypes.byref(serial), dev_id) < 0:
            err_code, _ = lib.last_error()
            if err_code not in (_dhd.DHD_ERROR_NOT_AVAILABLE, _dhd.DHD_ERROR_NOT_IMPLEMENTED):
                raise lib.error("dhdGetSerialNumber")
            serial_text = None  # the device has no serial number to report
        else:
            serial_text = str(serial.value)
        if lib.has("dhdSetMaxForce"):
            lib.check(lib.dhdSetMaxForce(self.max_force_N, dev_id), "dhdSetMaxForce")
        else:
            warnings.warn("omega6: this SDK has no dhdSetMaxForce; the force bound is enforced in software only",
                          UserWarning, stacklevel=4)
        on_off = _dhd.DHD_ON if self.gravity_compensation else _dhd.DHD_OFF
        lib.check(lib.dhdSetGravityCompensation(on_off, dev_id), "dhdSetGravityCompensation")
        watchdog_set = self._set_watchdog(lib, dev_id)
        lib.check(lib.dhdConfigLinearVelocity(VELOCITY_WINDOW_MS, _dhd.DHD_VELOCITY_WINDOWING, dev_id),
                  "dhdConfigLinearVelocity")
        lib.check(lib.dhdEnableForce(_dhd.DHD_ON, dev_id), "dhdEnableForce")
        self._forces_on = True
        com_khz = float(lib.dhdGetComFreq(dev_id))
        self._get_position = lib.dhdGetPosition
        self._get_velocity = lib.dhdGetLinearVelocity
        self._get_time = lib.dhdGetTime
        self._set_force = lib.dhdSetForce
        return DeviceInfo(
            backend="omega6", model=model, simulated=False, max_force_N=stype.max_force_N,
            sdk_version=sdk_version, serial=serial_text,
            extra={"com_rate_hz": com_khz * 1e3, "system_type": code, "device_id": dev_id,
                   "library": lib.location.path, "gravity_compensation": self.gravity_compensation,
                   "watchdog_ms": watchdog_set if watchdog_set is not None else "off"},
        )

    def _set_watchdog(self, lib: _dhd.Dhd, dev_id: int) -> Optional[float]:
        """Arm the SDK watchdog (an expert-SDK call); returns the duration set in ms, or None."""
        if self.watchdog_ms is None:
            return None
        if not lib.has("dhdSetWatchdog"):
            warnings.warn("omega6: this SDK has no dhdSetWatchdog (added in SDK 3.3.2); running without the "
                          "device watchdog", UserWarning, stacklevel=5)
            return None
        ticks = watchdog_ticks(self.watchdog_ms)
        lib.check(lib.dhdEnableExpertMode(), "dhdEnableExpertMode")
        try:
            rc = lib.dhdSetWatchdog(ticks, dev_id)
            if rc < 0:
                err_code, text = lib.last_error()
                if err_code in (_dhd.DHD_ERROR_NOT_AVAILABLE, _dhd.DHD_ERROR_NOT_IMPLEMENTED):
                    warnings.warn(f"omega6: the device has no watchdog ({text}); running without it",
                                  UserWarning, stacklevel=5)
                    return None
                raise lib.error("dhdSetWatchdog")
        finally:
            lib.check(lib.dhdDisableExpertMode(), "dhdDisableExpertMode")
        return ticks * _dhd.DHD_WATCHDOG_TICK_S * 1e3

    def _close(self) -> None:
        # Device.close has just sent the zero force through _write.  After a fault (a
        # read or write failed: typically a disconnect) the release calls fail for the
        # same reason; they are still attempted, but only a healthy device reports them.
        self._release(zero_force=False, raise_errors=self._fault is None)

    def _release(self, *, zero_force: bool, raise_errors: bool) -> None:
        """[dhdSetForce(0, 0, 0)] -> [dhdSetBrakes(ON)] -> dhdStop -> dhdClose, each attempted;
        the first failure is raised afterwards when ``raise_errors``."""
        lib, dev_id = self._lib, self._id
        if lib is None:
            return
        self._lib, self._id = None, -1
        self._get_position = self._get_velocity = self._get_time = self._set_force = None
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

    # ----------------------------------------------------------------- 1 kHz path
    def _read(self, position_out: np.ndarray, velocity_out: np.ndarray) -> float:
        rp, rv, dev_id = self._rp, self._rv, self._id
        if self._get_position(rp[0], rp[1], rp[2], dev_id) < 0:
            raise self._failed("dhdGetPosition")
        if self._get_velocity(rv[0], rv[1], rv[2], dev_id) < 0:
            raise self._failed("dhdGetLinearVelocity")
        position_out[0] = self._px.value
        position_out[1] = self._py.value
        position_out[2] = self._pz.value
        velocity_out[0] = self._vx.value
        velocity_out[1] = self._vy.value
        velocity_out[2] = self._vz.value
        return self._get_time()

    def _write(self, force: np.ndarray) -> None:
        if self._set_force(force.item(0), force.item(1), force.item(2), self._id) < 0:
            raise self._failed("dhdSetForce")

    def _failed(self, call: str) -> DeviceError:
        exc = self._lib.error(call)
        if self._fault is None:
            self._fault = str(exc)
        return exc

    # ----------------------------------------------------------------- extras
    def prepare_trial(self, context: Any) -> None:
        """Re-enable forces before a trial (``dhdEnableForce(DHD_ON)``): between trials no
        force is sent, so the SDK watchdog will have dropped them."""
        if not self.is_open:
            raise DeviceError("omega6: prepare_trial on a closed device")
        self._lib.check(self._lib.dhdEnableForce(_dhd.DHD_ON, self._id), "dhdEnableForce")
        self._forces_on = True

    def com_rate_hz(self) -> float:
        """The SDK's measured communication rate, Hz (``1000 * dhdGetComFreq()``; the SDK counts force calls)."""
        if not self.is_open:
            raise DeviceError("omega6: com_rate_hz on a closed device")
        f = float(self._lib.dhdGetComFreq(self._id)) * 1e3
        return f if math.isfinite(f) else 0.0
