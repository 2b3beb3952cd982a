"""ctypes bindings of the Force Dimension SDK's C API (``libdhd``, header ``dhdc.h``).

Only the calls the Omega.6 backend needs are bound, with the exact prototypes of
``dhdc.h`` (SDK 3.17.5, as published in the chai3d repository,
``chai3d/chai3d: externals/DHD/include/dhdc.h``; identical in SDK 3.10.0).  The
header's C++ default arguments (``char ID = -1``) are not part of the C ABI, so
every call passes the device ID explicitly.

Return convention of the SDK: functions returning ``int`` give ``0`` (or a small
positive status such as ``DHD_TIMEGUARD`` = 1, ``DHD_MOTOR_SATURATED`` = 2) on
success and ``-1`` on error, after which :func:`dhdErrorGetLastStr` describes the
error; ``dhdOpen``/``dhdOpenID`` return the device ID (>= 0) or ``-1``.
:meth:`Dhd.check` turns every negative return into a
:class:`~softnash_study.errors.DeviceError` carrying that string.

The library is loaded with :class:`ctypes.CDLL`, which releases the GIL for the
duration of every foreign call (``ctypes.PyDLL`` would keep it), so a blocking
USB transfer never stalls other Python threads.

Library lookup (:func:`find_dhd_library`), first match wins:

1. ``$SOFTNASH_DHD_LIB``: a full path to ``libdhd.so``;
2. ``$FDSDK/lib/release/lin-<arch>-gcc/libdhd.so*`` (the SDK's own layout; ``<arch>``
   is :func:`platform.machine`, e.g. ``x86_64`` or ``aarch64``);
3. the system's ``libdhd.so`` (:func:`ctypes.util.find_library`, then the dynamic
   loader's search path, e.g. ``/usr/local/lib`` after ``ldconfig``).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import glob
import os
import platform
import re
from typing import Any, Callable, Mapping, NamedTuple, Optional

from softnash_study.errors import DeviceError

# --------------------------------------------------------------------------- constants (dhdc.h)

DHD_ON = 1
DHD_OFF = 0

#: velocity estimator: window mode and the SDK's default window, ms
DHD_VELOCITY_WINDOWING = 0
DHD_VELOCITY_INSTANT = 2
DHD_VELOCITY_WINDOW = 20

#: dhdSetWatchdog counts in multiples of 125 us (``unsigned char``: at most 255 x 125 us = 31.875 ms;
#: 0 disables it).  Source: the docstrings of the Force Dimension Python bindings,
#: EmDash00/forcedimension_core-python: forcedimension_core/dhd/expert.py (setWatchdog).
DHD_WATCHDOG_TICK_S = 125e-6
DHD_WATCHDOG_MAX_TICKS = 255

#: enum dhd_errors, in order (dhdc.h)
DHD_ERROR_NAMES = (
    "DHD_NO_ERROR", "DHD_ERROR", "DHD_ERROR_COM", "DHD_ERROR_DHC_BUSY", "DHD_ERROR_NO_DRIVER_FOUND",
    "DHD_ERROR_NO_DEVICE_FOUND", "DHD_ERROR_NOT_AVAILABLE", "DHD_ERROR_TIMEOUT", "DHD_ERROR_GEOMETRY",
    "DHD_ERROR_EXPERT_MODE_DISABLED", "DHD_ERROR_NOT_IMPLEMENTED", "DHD_ERROR_OUT_OF_MEMORY",
    "DHD_ERROR_DEVICE_NOT_READY", "DHD_ERROR_FILE_NOT_FOUND", "DHD_ERROR_CONFIGURATION",
    "DHD_ERROR_INVALID_INDEX", "DHD_ERROR_DEPRECATED", "DHD_ERROR_NULL_ARGUMENT", "DHD_ERROR_REDUNDANT_FAIL",
    "DHD_ERROR_NOT_ENABLED", "DHD_ERROR_DEVICE_IN_USE", "DHD_ERROR_INVALID", "DHD_ERROR_NO_REGULATION",
)
DHD_ERROR_NOT_AVAILABLE = 6
DHD_ERROR_TIMEOUT = 7
DHD_ERROR_NOT_IMPLEMENTED = 10

#: positive, non-error returns: the TimeGuard skipped a needless transfer; the force was
#: scaled down to what the motors can give (the force applied is less than commanded)
DHD_TIMEGUARD = 1
DHD_MOTOR_SATURATED = 2

#: dhdGetStatus: the buffer is DHD_MAX_STATUS ints (17 in SDK 3.17; sized generously
#: here, since newer SDKs add entries) and these indices (dhdc.h "status codes")
DHD_MAX_STATUS = 17
STATUS_BUFFER = 32
DHD_STATUS_NAMES = ("power", "connected", "started", "reset", "idle", "force", "brake", "torque",
                    "wrist_detected", "error", "gravity", "timeguard", "wrist_init", "redundancy",
                    "force_off_cause", "locks", "axis_checked")
DHD_STATUS_RESET = 3
DHD_STATUS_FORCE = 5
DHD_STATUS_BRAKE = 6
DHD_STATUS_FORCE_OFF_CAUSE = 14

#: causes for the FORCE OFF state (dhdc.h DHD_FORCE_OFF_*), by value
FORCE_OFF_CAUSES = ("none", "button", "velocity threshold", "watchdog", "software", "USB disconnect",
                    "dead-man switch")
DHD_FORCE_OFF_BUTTON = 1
DHD_FORCE_OFF_VELOCITY = 2
DHD_FORCE_OFF_WATCHDOG = 3

#: USB operation modes (dhdGetComMode), by value
COM_MODES = {0: "sync", 1: "async", 3: "virtual", 4: "network"}


def force_off_cause(code: int) -> str:
    """The name of a ``DHD_FORCE_OFF_*`` code."""
    return FORCE_OFF_CAUSES[code] if 0 <= code < len(FORCE_OFF_CAUSES) else f"cause {code}"


class SystemType(NamedTuple):
    """One ``DHD_DEVICE_*`` code of ``dhdc.h``."""

    code: int
    name: str
    family: str  # "omega", "delta" or "other"
    max_force_N: float  # continuous translational force (data sheets, as tabulated by chai3d's CDeltaDevices.cpp)


def _types(*rows: tuple[int, str, str, float]) -> dict[int, SystemType]:
    return {r[0]: SystemType(*r) for r in rows}


#: DHD_DEVICE_* codes of dhdc.h 3.17.5 (current names; deprecated aliases share codes:
#: OMEGA33 = OMEGA6_RIGHT = 34, OMEGA33_LEFT = OMEGA6_LEFT = 36, OMEGA331(_LEFT) = OMEGA7 = 35/37)
SYSTEM_TYPES: dict[int, SystemType] = _types(
    (31, "delta.3 (DHD_DEVICE_3DOF, deprecated)", "delta", 20.0),
    (32, "omega (DHD_DEVICE_OMEGA, deprecated)", "omega", 12.0),
    (33, "omega.3", "omega", 12.0),
    (34, "omega.6", "omega", 12.0),
    (35, "omega.7", "omega", 12.0),
    (36, "omega.6 (left)", "omega", 12.0),
    (37, "omega.7 (left)", "omega", 12.0),
    (61, "delta.6 (DHD_DEVICE_6DOF, deprecated)", "delta", 20.0),
    (62, "delta.6 (DHD_DEVICE_6DOF_500, deprecated)", "delta", 20.0),
    (63, "delta.3", "delta", 20.0),
    (64, "delta.6", "delta", 20.0),
    (60, "Novint Falcon", "other", 8.0),
    (81, "controller", "other", 0.0),
    (82, "controller (HR)", "other", 0.0),
    (91, "custom", "other", 0.0),
    (104, "sigma.7", "other", 20.0),
    (105, "sigma.7 (left)", "other", 20.0),
    (106, "sigma.6 (DHD_DEVICE_SIGMA33P, deprecated)", "other", 20.0),
    (107, "sigma.6 left (DHD_DEVICE_SIGMA33P_LEFT, deprecated)", "other", 20.0),
    (108, "lambda.7", "other", 20.0),
    (109, "lambda.7 (left)", "other", 20.0),
    (131, "lambda.6", "other", 20.0),
    (132, "lambda.6 (left)", "other", 20.0),
    (203, "lambda.3", "other", 20.0),
    (206, "sigma.3", "other", 20.0),
)
#: DHD_DEVICE_OMEGA6_RIGHT, DHD_DEVICE_OMEGA6_LEFT
OMEGA6_TYPES = frozenset({34, 36})


def system_type(code: int) -> SystemType:
    """The :class:`SystemType` of a ``dhdGetSystemType`` code (family "other" when unknown)."""
    return SYSTEM_TYPES.get(code, SystemType(code, f"unknown device (system type {code})", "other", 0.0))


# --------------------------------------------------------------------------- prototypes (dhdc.h)

_c = ctypes
_P = ctypes.POINTER
_ID = ctypes.c_byte  # `char ID`: signed on x86; the IDs used (0..127) fit either signedness

#: name -> (restype, argtypes), exactly as declared in dhdc.h
PROTOTYPES: dict[str, tuple[Any, tuple[Any, ...]]] = {
    # error reporting
    "dhdErrorGetLast": (_c.c_int, ()),                                        # int dhdErrorGetLast ()
    "dhdErrorGetLastStr": (_c.c_char_p, ()),                                  # const char* dhdErrorGetLastStr ()
    # standard SDK
    "dhdOpen": (_c.c_int, ()),                                                # int dhdOpen ()
    "dhdOpenID": (_c.c_int, (_ID,)),                                          # int dhdOpenID (char ID)
    "dhdClose": (_c.c_int, (_ID,)),                                           # int dhdClose (char ID)
    "dhdStop": (_c.c_int, (_ID,)),                                            # int dhdStop (char ID)
    "dhdGetSystemType": (_c.c_int, (_ID,)),                                   # int dhdGetSystemType (char ID)
    "dhdGetSystemName": (_c.c_char_p, (_ID,)),                                # const char* dhdGetSystemName (char ID)
    "dhdGetSDKVersion": (None, (_P(_c.c_int),) * 4),                          # void dhdGetSDKVersion (int*, int*, int*, int*)
    "dhdGetSerialNumber": (_c.c_int, (_P(_c.c_ushort), _ID)),                 # int dhdGetSerialNumber (ushort *sn, char ID)
    "dhdGetComMode": (_c.c_int, (_ID,)),                                      # int dhdGetComMode (char ID)
    "dhdGetVersion": (_c.c_int, (_P(_c.c_double), _ID)),                      # int dhdGetVersion (double *ver, char ID)
    "dhdGetStatus": (_c.c_int, (_P(_c.c_int), _ID)),                          # int dhdGetStatus (int status[DHD_MAX_STATUS], char ID)
    "dhdGetEffectorMass": (_c.c_int, (_P(_c.c_double), _ID)),                 # int dhdGetEffectorMass (double *mass, char ID)
    "dhdGetButton": (_c.c_int, (_c.c_int, _ID)),                              # int dhdGetButton (int index, char ID)
    "dhdIsLeftHanded": (_c.c_bool, (_ID,)),                                   # bool dhdIsLeftHanded (char ID)
    "dhdWaitForReset": (_c.c_int, (_c.c_int, _ID)),                           # int dhdWaitForReset (int timeout, char ID)  [ms]
    "dhdEnableForce": (_c.c_int, (_c.c_ubyte, _ID)),                          # int dhdEnableForce (uchar val, char ID)
    "dhdSetGravityCompensation": (_c.c_int, (_c.c_int, _ID)),                 # int dhdSetGravityCompensation (int val, char ID)
    "dhdSetBrakes": (_c.c_int, (_c.c_int, _ID)),                              # int dhdSetBrakes (int val, char ID)
    "dhdSetMaxForce": (_c.c_int, (_c.c_double, _ID)),                         # int dhdSetMaxForce (double f, char ID)
    "dhdConfigLinearVelocity": (_c.c_int, (_c.c_int, _c.c_int, _ID)),         # int dhdConfigLinearVelocity (int ms, int mode, char ID)
    "dhdGetPosition": (_c.c_int, (_P(_c.c_double),) * 3 + (_ID,)),            # int dhdGetPosition (double*, double*, double*, char ID)
    "dhdGetLinearVelocity": (_c.c_int, (_P(_c.c_double),) * 3 + (_ID,)),      # int dhdGetLinearVelocity (double*, double*, double*, char ID)
    "dhdGetPositionAndOrientationRad": (_c.c_int, (_P(_c.c_double),) * 6 + (_ID,)),  # int (double *px, *py, *pz, *oa, *ob, *og, char ID)
    "dhdSetForce": (_c.c_int, (_c.c_double,) * 3 + (_ID,)),                   # int dhdSetForce (double, double, double, char ID)
    "dhdGetComFreq": (_c.c_double, (_ID,)),                                   # double dhdGetComFreq (char ID)  [kHz]
    # expert SDK
    "dhdEnableExpertMode": (_c.c_int, ()),                                    # int dhdEnableExpertMode ()
    "dhdDisableExpertMode": (_c.c_int, ()),                                   # int dhdDisableExpertMode ()
    "dhdSetWatchdog": (_c.c_int, (_c.c_ubyte, _ID)),                          # int dhdSetWatchdog (unsigned char val, char ID)
    "dhdGetWatchdog": (_c.c_int, (_P(_c.c_ubyte), _ID)),                      # int dhdGetWatchdog (unsigned char *val, char ID)
    # OS independent utilities
    "dhdGetTime": (_c.c_double, ()),                                          # double dhdGetTime ()  [s]
}

#: calls an older SDK may lack (the backend then does without them):
#: dhdSetWatchdog and dhdGetWatchdog (added in 3.3.2), dhdGetSystemName (3.2), dhdSetMaxForce (absent from
#: 3.7.1, present in 3.10.0); the identification calls and dhdGetPositionAndOrientationRad are optional too
#: (the backend then reports less, or reads dhdGetPosition)
OPTIONAL = frozenset({"dhdSetWatchdog", "dhdGetWatchdog", "dhdGetSystemName", "dhdSetMaxForce", "dhdGetComMode",
                      "dhdGetVersion", "dhdGetEffectorMass", "dhdIsLeftHanded", "dhdGetButton",
                      "dhdGetPositionAndOrientationRad"})


# --------------------------------------------------------------------------- library lookup

ENV_LIB = "SOFTNASH_DHD_LIB"
ENV_SDK = "FDSDK"

INSTALL_HINT = (
    "install the Force Dimension SDK (https://www.forcedimension.com/software), then set "
    f"{ENV_SDK}=<SDK folder> or {ENV_LIB}=<full path of libdhd.so>, and add the udev rule "
    'SUBSYSTEM=="usb", ATTRS{idVendor}=="1451", MODE="0666" (see docs/omega6.md)'
)


class LibraryLocation(NamedTuple):
    path: str  # what to pass to ctypes.CDLL
    source: str  # "SOFTNASH_DHD_LIB", "FDSDK" or "system"


def _version_key(path: str) -> tuple:
    """Sort key of ``libdhd.so[.X.Y.Z]``: the unversioned link first, then the newest version."""
    suffix = os.path.basename(path)[len("libdhd.so"):]
    nums = tuple(int(n) for n in re.findall(r"\d+", suffix))
    return (0,) if not nums else (1, tuple(-n for n in nums))


def sdk_library_dir(sdk: str, *, machine: Optional[str] = None) -> str:
    """``<sdk>/lib/release/lin-<arch>-gcc``: where the SDK keeps its Linux libraries."""
    return os.path.join(sdk, "lib", "release", f"lin-{machine or platform.machine()}-gcc")


def _system_library() -> Optional[str]:
    """The system's libdhd: a name the dynamic loader resolves, or None."""
    name = ctypes.util.find_library("dhd")
    if name:
        return name
    try:
        ctypes.CDLL("libdhd.so")
    except OSError:
        return None
    return "libdhd.so"


def find_dhd_library(*, environ: Optional[Mapping[str, str]] = None,
                     system_lookup: Optional[Callable[[], Optional[str]]] = None) -> LibraryLocation:
    """Locate ``libdhd.so``: ``$SOFTNASH_DHD_LIB``, else ``$FDSDK/lib/release/lin-<arch>-gcc/libdhd.so*``,
    else the system's.

    Raises
    ------
    DeviceError
        When ``SOFTNASH_DHD_LIB`` names a missing file, or when no library is found
        (the message says how to install the SDK and the udev rule).
    """
    env = os.environ if environ is None else environ
    explicit = env.get(ENV_LIB)
    if explicit:
        if not os.path.isfile(explicit):
            raise DeviceError(f"{ENV_LIB}={explicit}: no such file; {INSTALL_HINT}")
        return LibraryLocation(explicit, ENV_LIB)
    sdk = env.get(ENV_SDK)
    if sdk:
        libdir = sdk_library_dir(sdk)
        found = sorted((p for p in glob.glob(os.path.join(libdir, "libdhd.so*")) if os.path.isfile(p)), key=_version_key)
        if found:
            return LibraryLocation(found[0], ENV_SDK)
    name = (system_lookup or _system_library)()
    if name:
        return LibraryLocation(name, "system")
    tried = f"{ENV_LIB} (unset), " + (f"{sdk_library_dir(sdk)}/libdhd.so* (none)" if sdk else f"{ENV_SDK} (unset)")
    raise DeviceError(f"Force Dimension SDK library libdhd.so not found (tried {tried}, the system library path): "
                      f"{INSTALL_HINT}")


# --------------------------------------------------------------------------- the bound library


class Dhd:
    """A loaded ``libdhd`` with its functions bound to the :data:`PROTOTYPES`.

    Each bound function is an attribute of the same name (``dhd.dhdGetPosition``);
    an optional call the library lacks is ``None`` (see :meth:`has`).
    """

    def __init__(self, cdll: ctypes.CDLL, *, location: LibraryLocation):
        self.cdll = cdll
        self.location = location
        missing = []
        for name, (restype, argtypes) in PROTOTYPES.items():
            try:
                fn = getattr(cdll, name)
            except AttributeError:
                if name not in OPTIONAL:
                    missing.append(name)
                setattr(self, name, None)
                continue
            fn.restype = restype
            fn.argtypes = argtypes
            setattr(self, name, fn)
        if missing:
            raise DeviceError(f"{location.path} is not a usable libdhd: it lacks {', '.join(missing)} "
                              f"(an SDK older than 3.7?); {INSTALL_HINT}")

    def has(self, name: str) -> bool:
        return getattr(self, name, None) is not None

    def last_error(self) -> tuple[int, str]:
        """``(dhdErrorGetLast(), dhdErrorGetLastStr())`` with the string on one line."""
        code = int(self.dhdErrorGetLast())
        raw = self.dhdErrorGetLastStr()
        text = raw.decode("utf-8", "replace") if raw else ""
        return code, " ".join(text.split()) or "no error string"

    def error(self, call: str, *, prefix: str = "omega6") -> DeviceError:
        """A DeviceError for the failed ``call``, carrying ``dhdErrorGetLastStr()``."""
        code, text = self.last_error()
        name = DHD_ERROR_NAMES[code] if 0 <= code < len(DHD_ERROR_NAMES) else f"error {code}"
        return DeviceError(f"{prefix}: {call} failed: {text} ({name})")

    def check(self, rc: int, call: str) -> int:
        """Return ``rc``; raise :meth:`error` when it is negative (the SDK's error return)."""
        if rc < 0:
            raise self.error(call)
        return rc

    def sdk_version(self) -> str:
        """``dhdGetSDKVersion`` as ``major.minor.release-revision``."""
        v = [ctypes.c_int() for _ in range(4)]
        self.dhdGetSDKVersion(*(ctypes.byref(x) for x in v))
        return f"{v[0].value}.{v[1].value}.{v[2].value}-{v[3].value}"


def load_dhd(lib_path: Optional[str] = None) -> Dhd:
    """Load and bind libdhd from ``lib_path`` or from :func:`find_dhd_library`."""
    location = LibraryLocation(lib_path, "lib_path") if lib_path else find_dhd_library()
    if lib_path and not os.path.isfile(lib_path):
        raise DeviceError(f"lib_path {lib_path}: no such file; {INSTALL_HINT}")
    try:
        cdll = ctypes.CDLL(location.path)  # CDLL: the GIL is released during every call
    except OSError as exc:
        raise DeviceError(f"cannot load {location.path} (from {location.source}): {' '.join(str(exc).split())}; "
                          f"the SDK needs libusb-1.0 (apt install libusb-1.0-0)") from None
    return Dhd(cdll, location=location)
