"""One interface for every haptic backend (simulator, Omega.6, mouse).

The base class does the shared work once: the lifecycle (context manager,
idempotent :meth:`Device.close` that commands zero force before releasing, a
``ResourceWarning`` for a device never closed), the last-line force bound and the
bookkeeping.  Backends implement four small private methods::

    _open() -> DeviceInfo      _close() -> None
    _read(pos_out, vel_out) -> float (device timestamp, s)
    _write(force) -> None

In the 1 kHz path, :meth:`read` and :meth:`send_force` are explicit calls that
fill caller-owned arrays and allocate nothing.  Backends are chosen by name and
imported lazily through the one registry (:mod:`softnash_study.devices.factory`), so
no vendor SDK is loaded unless chosen; each builds itself from a protocol
(:meth:`Device.from_protocol`).
"""

from __future__ import annotations

import contextlib
import math
import time
import warnings
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from softnash_study.errors import DeviceError, InputError

@dataclass
class DeviceInfo:
    backend: str
    model: str
    simulated: bool  # True when no physical device renders the force (sim, mouse)
    max_force_N: float  # the hardware (or backend) limit
    sdk_version: Optional[str] = None
    serial: Optional[str] = None
    extra: dict[str, Any] = field(default_factory=dict)

    def as_attrs(self) -> dict[str, Any]:
        """Flat dict for HDF5 attributes (None becomes '')."""
        out = {"backend": self.backend, "model": self.model, "simulated": bool(self.simulated),
               "max_force_N": float(self.max_force_N), "sdk_version": self.sdk_version or "", "serial": self.serial or ""}
        for k, v in self.extra.items():
            out[f"extra_{k}"] = v if isinstance(v, (int, float, str, bool)) else str(v)
        return out


class Device(ABC):
    """A haptic device: open it, read its state, send forces, close it.

    Parameters
    ----------
    max_force_N
        Bound on ``||F||`` applied in :meth:`send_force` as the last line of defence
        (the servo step's safety layer clips first and records that it did).
    """

    backend: str = "base"

    def __init__(self, *, max_force_N: float):
        if not (max_force_N > 0 and math.isfinite(max_force_N)):
            raise InputError(f"max_force_N: must be > 0, got {max_force_N}")
        self.max_force_N = float(max_force_N)
        self._open_flag = False
        self._info: Optional[DeviceInfo] = None
        self._fbuf = np.zeros(3)
        #: flag bits (records.FLAG_*) the last read and write raised for the sample (a late velocity
        #: estimate, a saturated command); devices that report none leave it 0
        self.sample_flags = 0
        #: True when read() also fills ``orientation`` (rad, (3,)) and ``button`` (0/1)
        self.has_orientation = False
        self.orientation = np.zeros(3)
        self.button = 0

    @classmethod
    def from_protocol(cls, protocol: Any = None, *, participant: Optional[str] = None, display: Any = None,
                      max_force_N: Optional[float] = None, opening: Optional["OpenPolicy"] = None) -> "Device":
        """An unopened device configured from ``protocol``: its ``safety.max_force_N`` unless ``max_force_N``
        is given, and its ``device.<backend>`` block.  ``participant``, ``display`` and ``opening`` serve the
        backends that need them (the simulated participant, the mouse window, the Omega.6's watchdog and
        calibration); others ignore them."""
        return cls(max_force_N=force_bound(protocol, max_force_N))

    # ----------------------------------------------------------------- lifecycle
    def open(self) -> "Device":
        if self._open_flag:
            return self
        info = self._open()
        self._open_flag = True
        self._info = info
        if self.max_force_N > info.max_force_N:
            self.close()
            raise DeviceError(f"max_force_N {self.max_force_N:g} N exceeds the {info.model}'s limit of {info.max_force_N:g} N")
        return self

    def close(self) -> None:
        """Command zero force, then release the device. Safe to call any number of times."""
        if not self._open_flag:
            return
        self._open_flag = False
        try:
            self._fbuf[:] = 0.0
            self._write(self._fbuf)
        except Exception:  # releasing matters more than reporting a failed last write
            pass
        finally:
            self._close()

    @property
    def is_open(self) -> bool:
        return self._open_flag

    def __enter__(self) -> "Device":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_open_flag", False):
            warnings.warn(f"{type(self).__name__} was not closed; closing it now (zero force)", ResourceWarning, stacklevel=2)
            try:
                self.close()
            except Exception:
                pass

    # ----------------------------------------------------------------- 1 kHz path
    def read(self, position_out: np.ndarray, velocity_out: np.ndarray) -> float:
        """Fill ``position_out`` (m) and ``velocity_out`` (m/s), shape (3,); return the device timestamp (s)."""
        if not self._open_flag:
            raise DeviceError(f"{self.backend}: read on a closed device")
        return self._read(position_out, velocity_out)

    def send_force(self, force: np.ndarray) -> None:
        """Send ``force`` (N, shape (3,)), clipped to ``max_force_N``; non-finite values send zero force."""
        if not self._open_flag:
            raise DeviceError(f"{self.backend}: force sent to a closed device")
        f = self._fbuf
        f[:] = force
        n = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        if not math.isfinite(n):
            f[:] = 0.0
        elif n > self.max_force_N:
            f *= self.max_force_N / n
        self._write(f)

    def clock(self) -> float:
        """Now, on the clock that :meth:`read` stamps its readings with (s).

        The default is ``time.monotonic()`` (Linux CLOCK_MONOTONIC, which is also the
        Lab Streaming Layer's ``local_clock``); a backend with a clock of its own overrides it.
        """
        return time.monotonic()

    def info(self) -> DeviceInfo:
        if self._info is None:
            raise DeviceError(f"{self.backend}: device is not open")
        return self._info

    def prepare_trial(self, context: Optional["TrialContext"]) -> None:
        """Hook called before each trial with the trial's :class:`TrialContext` (target path, mode gains, seed).

        The simulator uses it to brief its simulated participant; the Omega.6 checks its status
        and turns forces back on after a watchdog force-off.
        """

    def servo(self) -> "contextlib.AbstractContextManager[None]":
        """The caller's servo loop owns the device inside (the Omega.6 hands over from its idle
        service, see devices/idle_service.py); a no-op for devices without one."""
        return contextlib.nullcontext()

    def idle_position(self) -> Optional[np.ndarray]:
        """The handle position outside trials (m), where the device tracks it (the Omega.6's idle
        service); None elsewhere."""
        return None

    def set_hold(self, target: Optional[np.ndarray], **kw: Any) -> None:
        """A guiding spring towards ``target`` outside trials, where the device has one; else nothing."""

    def forces_state(self) -> tuple[bool, str]:
        """``(forces on, cause)``; devices without a force-off state are always on."""
        return True, ""

    def enable_forces(self, *, confirmed: bool = False) -> None:
        """Turn forces back on after the device turned them off (the Omega.6); else nothing."""

    # ----------------------------------------------------------------- backends
    @abstractmethod
    def _open(self) -> DeviceInfo: ...

    @abstractmethod
    def _close(self) -> None: ...

    @abstractmethod
    def _read(self, position_out: np.ndarray, velocity_out: np.ndarray) -> float: ...

    @abstractmethod
    def _write(self, force: np.ndarray) -> None: ...


@dataclass(frozen=True)
class TrialContext:
    """What a device is told before a trial (:meth:`Device.prepare_trial`): the trial's target path
    (:class:`~softnash_study.config.targets.TargetPath`), the mode's gains
    (:class:`~softnash_study.control.modes.ModeGains`), the trial seed and its length.  The session
    hands every device only this; the sim device builds its simulated participant's trial from it."""

    target: Any
    mode: Any
    seed: int
    n_samples: int


@dataclass(frozen=True)
class OpenPolicy:
    """What a participant session asks of a physical device when it opens it (:meth:`Device.from_protocol`).

    ``watchdog_required``: refuse to open without a working firmware watchdog; ``calibration``: an
    uncalibrated device is refused (``"refuse"``) or waited for (``"wait"``); ``on_message`` tells the
    experimenter what the device needs.  Devices without a watchdog or a calibration ignore it.
    """

    watchdog_required: bool = False
    calibration: str = "refuse"
    on_message: Optional[Callable[[str], None]] = None


def force_bound(protocol: Any, max_force_N: Optional[float]) -> float:
    """``max_force_N`` if given, else the protocol's ``safety.max_force_N``."""
    if max_force_N is not None:
        return float(max_force_N)
    if protocol is None:
        raise InputError("max_force_N: give a force bound or a protocol")
    return float(protocol.safety.max_force_N)
