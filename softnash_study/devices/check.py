"""``softnash device check``: open a device, report it, stream positions, optionally push gently, close.

The check runs the servo pattern (read, then send a force) at the protocol's sample
rate (1 kHz without a protocol), paced by the servo's :class:`~softnash_study.servo.pacer.Pacer`,
for ``seconds``, sending zero force (which also feeds the SDK watchdog and lets the SDK
measure its communication rate).  With a test force ``N`` it then sends
``F[k] = N w[k] e_z`` for another ``seconds`` (``S``, ``n = S f`` samples), with the servo's
raised-cosine envelope (:func:`~softnash_study.servo.step.fade_envelope`, ``T_f = S / 3``,
``n_f = round(T_f f)``)::

    w[k]         = (1 - cos(pi k / n_f)) / 2      k < n_f
    w[n - 1 - k] = (1 - cos(pi k / n_f)) / 2      k < n_f
    w[k]         = 1                              otherwise,

so the force starts and ends at zero without a jump; ``N`` is at most 2 N.  The device
is healthy when every read is finite and the device clock never runs backwards;
otherwise the check raises a one-line :class:`~softnash_study.errors.DeviceError` (exit 4).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from softnash_study.devices.factory import make_device
from softnash_study.errors import DeviceError, InputError
from softnash_study.servo.pacer import Pacer

__all__ = ["CheckReport", "DEFAULT_MAX_FORCE_N", "TEST_FORCE_MAX_N", "check_device", "run_device_check"]

#: the largest test force, N (a gentle push a participant can always overcome)
TEST_FORCE_MAX_N = 2.0
#: force bound of the device when no protocol gives safety.max_force_N
DEFAULT_MAX_FORCE_N = TEST_FORCE_MAX_N


@dataclass
class CheckReport:
    """What :func:`check_device` measured."""

    n_samples: int
    elapsed_s: float
    position_min: np.ndarray  # (3,) m
    position_max: np.ndarray  # (3,) m
    step_mean_s: float  # mean device-clock step
    step_std_s: float  # jitter: std of the device-clock steps
    step_max_s: float
    com_rate_hz: Optional[float]  # the SDK's rate (omega6), else None
    test_force_N: Optional[float] = None
    test_force_peak_N: float = 0.0
    test_displacement_m: float = 0.0  # along +z during the test force
    notes: list[str] = field(default_factory=list)

    @property
    def loop_rate_hz(self) -> float:
        return self.n_samples / self.elapsed_s if self.elapsed_s > 0 else 0.0


def _stream(device, force_z: np.ndarray, *, rate_hz: float, pos_log: list, t_log: list) -> None:
    """The servo pattern, one step per ``force_z`` sample: read, then send ``force_z[k] e_z``."""
    p, v, f = np.zeros(3), np.zeros(3), np.zeros(3)
    pacer = Pacer(1.0 / rate_hz)
    pacer.start()
    for fz in force_z:
        pacer.wait()
        ts = device.read(p, v)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and math.isfinite(ts)):
            raise DeviceError(f"device check: non-finite reading at sample {len(t_log) + 1} "
                              f"(position {p.tolist()}, velocity {v.tolist()}, time {ts})")
        pos_log.append(p.copy())
        t_log.append(ts)
        f[2] = fz
        device.send_force(f)


def _clock_steps(t_log: list) -> np.ndarray:
    """Device-clock steps; a DeviceError if the clock ran backwards."""
    ts = np.asarray(t_log)
    steps = np.diff(ts)
    if steps.size and np.any(steps < 0):
        k = int(np.argmax(steps < 0)) + 1
        raise DeviceError(f"device check: the device clock ran backwards at sample {k + 1} "
                          f"({ts[k]:.6f} s after {ts[k - 1]:.6f} s)")
    return steps


def check_device(device, *, seconds: float, rate_hz: float = 1000.0,
                 test_force_N: Optional[float] = None) -> CheckReport:
    """Stream an open ``device`` for ``seconds`` (zero force), then optionally apply the test force.

    Raises
    ------
    DeviceError
        On a device error, a non-finite reading or a device clock that runs backwards.
    """
    from softnash_study.servo.step import fade_envelope  # loads the compiled servo kernel

    pos_log: list[np.ndarray] = []
    t_log: list[float] = []
    n = max(1, int(round(seconds * rate_hz)))
    start = time.perf_counter()
    _stream(device, np.zeros(n), rate_hz=rate_hz, pos_log=pos_log, t_log=t_log)
    elapsed = time.perf_counter() - start
    displacement, peak = 0.0, 0.0
    if test_force_N:
        before = pos_log[-1][2]
        force_z = test_force_N * fade_envelope(n, 1.0 / rate_hz, seconds / 3.0, seconds / 3.0)
        peak = float(np.max(np.abs(force_z)))
        _stream(device, force_z, rate_hz=rate_hz, pos_log=pos_log, t_log=t_log)
        zs = np.array([q[2] for q in pos_log[n:]])
        displacement = float(zs[np.argmax(np.abs(zs - before))] - before) if zs.size else 0.0
    steps = _clock_steps(t_log)
    positions = np.asarray(pos_log[:n])
    com = device.com_rate_hz() if callable(getattr(device, "com_rate_hz", None)) else None
    report = CheckReport(
        n_samples=n, elapsed_s=elapsed, position_min=positions.min(axis=0), position_max=positions.max(axis=0),
        step_mean_s=float(steps.mean()) if steps.size else 0.0, step_std_s=float(steps.std()) if steps.size else 0.0,
        step_max_s=float(steps.max()) if steps.size else 0.0, com_rate_hz=com,
        test_force_N=test_force_N, test_force_peak_N=peak, test_displacement_m=displacement)
    if steps.size and report.step_max_s == 0.0:
        report.notes.append("the device clock did not advance")
    return report


def _mm(x: float) -> str:
    return f"{x * 1e3:+.3f}"


def report_lines(report: CheckReport, *, seconds: float) -> list[str]:
    """The check's measurements as the lines ``softnash device check`` prints."""
    lines = []
    if report.com_rate_hz is not None:
        lines.append(f"communication rate (SDK): {report.com_rate_hz:.0f} Hz")
    lines.append(f"read {report.n_samples} samples in {report.elapsed_s:.2f} s ({report.loop_rate_hz:.0f} Hz); "
                 f"device clock step mean {report.step_mean_s * 1e3:.3f} ms, jitter (std) "
                 f"{report.step_std_s * 1e3:.3f} ms, max {report.step_max_s * 1e3:.3f} ms")
    for i, axis in enumerate("xyz"):
        lo, hi = report.position_min[i], report.position_max[i]
        lines.append(f"position {axis}: [{_mm(lo)}, {_mm(hi)}] mm (range {(hi - lo) * 1e3:.3f} mm)")
    if report.test_force_N:
        lines.append(f"test force: {report.test_force_N:g} N along +z for {seconds:g} s (raised-cosine fade "
                     f"{seconds / 3:.2g} s), peak sent {report.test_force_peak_N:.3f} N; z moved "
                     f"{_mm(report.test_displacement_m)} mm")
    return lines


def _check_options(seconds: float, test_force_N: Optional[float]) -> None:
    if not (math.isfinite(seconds) and 0 < seconds <= 600):
        raise InputError(f"--seconds: must be in (0, 600], got {seconds:g}")
    if test_force_N is not None and not (math.isfinite(test_force_N) and 0 < test_force_N <= TEST_FORCE_MAX_N):
        raise InputError(f"--test-force: must be in (0, {TEST_FORCE_MAX_N:g}] N, got {test_force_N:g}")


def run_device_check(*, backend: Optional[str] = None, protocol_path: Optional[Path] = None, seconds: float = 3.0,
                     test_force_N: Optional[float] = None, release_test: Optional[str] = None,
                     out: Callable[[str], None] = print, warn: Callable[[str], None] = print) -> bool:
    """``softnash device check``: build the device (``backend``, else the protocol's, else omega6) from the
    protocol at ``protocol_path`` (or the defaults, with a 2 N force bound), open it, report it through
    ``out``, run :func:`check_device` (or, with ``release_test`` = a mode, the release test of
    :mod:`softnash_study.devices.release`), close it, report the measurements and end with ``healthy``.
    Warnings (e.g. another Force Dimension model) go to ``warn``.  Returns False when a release test
    did not settle (the check's own failures raise DeviceError)."""
    _check_options(seconds, test_force_N)
    if release_test is not None and protocol_path is None:
        raise InputError("--release-test: needs --protocol (the mode's fixture and the safety bounds come from it)")
    proto = None
    if protocol_path is not None:
        from softnash_study.config.protocol import load_protocol

        proto = load_protocol(protocol_path).protocol
    name = backend or (proto.device.backend if proto is not None else "omega6")
    dev = make_device(name, proto, max_force_N=None if proto is not None else DEFAULT_MAX_FORCE_N)
    if test_force_N is not None and test_force_N > dev.max_force_N:
        raise InputError(f"--test-force: {test_force_N:g} N exceeds the force bound of {dev.max_force_N:g} N")
    rate_hz = proto.trial.sample_rate_hz if proto is not None else 1000.0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dev.open()
    for w in caught:
        warn(str(w.message))
    with dev:
        info = dev.info()
        out(f"device: {info.backend}: {info.model}" + (f", serial {info.serial}" if info.serial else "")
            + (" (simulated)" if info.simulated else ""))
        out(f"SDK version: {info.sdk_version or '-'}")
        out(f"force bound: {dev.max_force_N:g} N (device limit {info.max_force_N:g} N)")
        if release_test is not None:
            from softnash_study.devices.release import run_release_check

            return bool(run_release_check(dev, proto, release_test, out=out).settled)
        report = check_device(dev, seconds=seconds, rate_hz=rate_hz, test_force_N=test_force_N)
    for line in report_lines(report, seconds=seconds):
        out(line)
    for note in report.notes:
        warn(note)
    out("healthy")
    return True
