"""The fake Force Dimension SDK for tests: compile ``tests/fake_dhd/fake_dhd.c`` once per session.

``library_path()`` compiles the fake ``libdhd.so`` with gcc into a temporary folder (once
per test session, removed at exit) and returns its path.  Without gcc it raises, so the
tests that need it fail loudly instead of being skipped.  :class:`FakeDhd` reads the
fake's call log and last force; the pytest fixture :func:`fake_dhd` points
``SOFTNASH_DHD_LIB`` at the fake, clears every ``FAKE_DHD_*`` variable and resets the
fake (``tests/conftest.py`` makes it available to every test).

The fake models the SDK's documented firmware behaviour (the watchdog, the velocity
estimator's window, RESET mode, force-off causes, motor saturation, a host stall on
request); :class:`FakeDhd` reads that state back (:meth:`FakeDhd.force_stats`,
:meth:`FakeDhd.force_off_info`) and drives it (:meth:`FakeDhd.force_off`,
:meth:`FakeDhd.calibrate`, :meth:`FakeDhd.stall_next`).  See the comment at the top of
``tests/fake_dhd/fake_dhd.c`` for the model and its sources.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import NamedTuple, Optional

import numpy as np
import pytest

SOURCE_DIR = Path(__file__).parent / "fake_dhd"
SOURCE = SOURCE_DIR / "fake_dhd.c"
HEADER = SOURCE_DIR / "dhdc_subset.h"

_built: dict[str, str] = {}
_tmpdir: Optional[str] = None


def library_path(variant: str = "default") -> str:
    """Path of the compiled fake libdhd.so; ``variant="no_watchdog"`` lacks dhdSetWatchdog (an old SDK)."""
    global _tmpdir
    if variant in _built:
        return _built[variant]
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("gcc not found: the Omega.6 tests compile a fake libdhd.so from tests/fake_dhd/fake_dhd.c "
                           "and need gcc (apt install gcc)")
    if _tmpdir is None:
        _tmpdir = tempfile.mkdtemp(prefix="softnash-fakedhd-")
        atexit.register(shutil.rmtree, _tmpdir, True)
    out_dir = Path(_tmpdir) / variant
    out_dir.mkdir()
    out = out_dir / "libdhd.so"
    flags = {"default": [], "no_watchdog": ["-DFAKE_DHD_NO_WATCHDOG"]}[variant]
    cmd = [gcc, "-shared", "-fPIC", "-O1", "-Wall", "-std=c11", *flags, f"-I{SOURCE_DIR}", "-o", str(out),
           str(SOURCE), "-lm", "-lpthread"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"compiling the fake libdhd failed ({' '.join(cmd)}):\n{res.stderr}")
    _built[variant] = str(out)
    return str(out)


class Call(NamedTuple):
    """One logged call: ``name args... -> rc``."""

    name: str
    args: tuple[str, ...]
    rc: Optional[str]

    def floats(self) -> tuple[float, ...]:
        return tuple(float(a) for a in self.args)


def parse_log(text: str) -> list[Call]:
    calls = []
    for line in text.splitlines():
        head, sep, rc = line.partition(" -> ")
        name, *args = head.split()
        calls.append(Call(name, tuple(args), rc if sep else None))
    return calls


#: the fake watchdog's tolerance in tests (FAKE_DHD_WATCHDOG_SLACK_MS), ms
WATCHDOG_SLACK_MS = 200


class ForceStats(NamedTuple):
    applied: int
    dropped: int
    saturated: int
    max_gap_s: float


#: DHD_FORCE_OFF_* (dhdc.h)
FORCE_OFF_NONE, FORCE_OFF_BUTTON, FORCE_OFF_VELOCITY, FORCE_OFF_WATCHDOG = 0, 1, 2, 3
FORCE_OFF_SOFTWARE, FORCE_OFF_USBDISCN, FORCE_OFF_DEADMAN = 4, 5, 6


class FakeDhd:
    """Handle on the fake library (the same dlopen handle the backend gets for the same path)."""

    def __init__(self, path: str):
        self.path = path
        self.lib = ctypes.CDLL(path)
        self.lib.fakeDhdLog.restype = ctypes.c_char_p
        self.lib.fakeDhdLog.argtypes = []
        self.lib.fakeDhdReset.restype = None
        self.lib.fakeDhdLastForce.restype = ctypes.c_int
        self.lib.fakeDhdLastForce.argtypes = [ctypes.POINTER(ctypes.c_double)]
        self.lib.fakeDhdIsOpen.restype = ctypes.c_int
        c_long_p, c_double_p, c_int_p = (ctypes.POINTER(t) for t in (ctypes.c_long, ctypes.c_double, ctypes.c_int))
        self.lib.fakeDhdForceStats.restype = None
        self.lib.fakeDhdForceStats.argtypes = [c_long_p, c_long_p, c_long_p, c_double_p]
        self.lib.fakeDhdForceOffInfo.restype = ctypes.c_int
        self.lib.fakeDhdForceOffInfo.argtypes = [c_int_p, c_double_p]
        self.lib.fakeDhdForceOff.restype = None
        self.lib.fakeDhdForceOff.argtypes = [ctypes.c_int]
        self.lib.fakeDhdCalibrate.restype = None
        self.lib.fakeDhdStallNext.restype = None
        self.lib.fakeDhdStallNext.argtypes = [ctypes.c_double]
        self.lib.fakeDhdSetButton.restype = None
        self.lib.fakeDhdSetButton.argtypes = [ctypes.c_uint]
        self.lib.fakeDhdNow.restype = ctypes.c_double

    def reset(self) -> None:
        self.lib.fakeDhdReset()

    def log_text(self) -> str:
        return self.lib.fakeDhdLog().decode()

    def calls(self) -> list[Call]:
        return parse_log(self.log_text())

    def names(self) -> list[str]:
        return [c.name for c in self.calls()]

    def forces(self) -> list[np.ndarray]:
        """Every force dhdSetForce received, in order (N)."""
        return [np.array(c.floats()[:3]) for c in self.calls() if c.name == "dhdSetForce"]

    def last_force(self) -> np.ndarray:
        buf = (ctypes.c_double * 3)()
        self.lib.fakeDhdLastForce(buf)
        return np.array(buf[:])

    def is_open(self) -> bool:
        return bool(self.lib.fakeDhdIsOpen())

    def force_stats(self) -> ForceStats:
        """Force commands since the open: applied, dropped (forces off), saturated, and the
        longest gap between two commands while forces were on (s)."""
        a, d, s = ctypes.c_long(), ctypes.c_long(), ctypes.c_long()
        g = ctypes.c_double()
        self.lib.fakeDhdForceStats(ctypes.byref(a), ctypes.byref(d), ctypes.byref(s), ctypes.byref(g))
        return ForceStats(a.value, d.value, s.value, g.value)

    def force_off_info(self) -> tuple[bool, int, float]:
        """``(forces on, DHD_FORCE_OFF_* cause, monotonic time forces went off)``."""
        cause, t = ctypes.c_int(), ctypes.c_double()
        on = self.lib.fakeDhdForceOffInfo(ctypes.byref(cause), ctypes.byref(t))
        return bool(on), cause.value, t.value

    def force_off(self, cause: int) -> None:
        """Forces off now, for ``cause`` (1 button, 2 velocity threshold, 5 USB disconnect, ...)."""
        self.lib.fakeDhdForceOff(cause)

    def calibrate(self) -> None:
        """The experimenter puts the handle into its calibration position (RESET mode ends)."""
        self.lib.fakeDhdCalibrate()

    def stall_next(self, ms: float) -> None:
        """The next dhdSetForce returns only after ``ms`` (a host stall)."""
        self.lib.fakeDhdStallNext(ms)

    def set_button(self, mask: int) -> None:
        self.lib.fakeDhdSetButton(mask)

    def now(self) -> float:
        """The fake's clock (CLOCK_MONOTONIC), comparable with time.monotonic()."""
        return self.lib.fakeDhdNow()


@pytest.fixture
def fake_dhd(monkeypatch) -> FakeDhd:
    """The fake libdhd, reset, with ``SOFTNASH_DHD_LIB`` pointing at it and no ``FAKE_DHD_*`` settings but
    the watchdog tolerance :data:`WATCHDOG_SLACK_MS`."""
    for key in list(os.environ):
        if key.startswith("FAKE_DHD_") or key == "FDSDK":
            monkeypatch.delenv(key)
    fake = FakeDhd(library_path())
    monkeypatch.setenv("SOFTNASH_DHD_LIB", fake.path)
    # the test machines are shared and loaded: the OS alone can hold a thread for 20+ ms, past the 20 ms
    # watchdog the sessions arm; tests of the watchdog's own timing set this to 0
    monkeypatch.setenv("FAKE_DHD_WATCHDOG_SLACK_MS", str(WATCHDOG_SLACK_MS))
    fake.reset()
    yield fake
    fake.reset()
