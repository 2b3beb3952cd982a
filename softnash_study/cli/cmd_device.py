"""``softnash device check``: open a device, report it, stream positions, optionally push gently, close.

The check runs the servo pattern (read, then send a force) at the protocol's sample
rate (1 kHz without a protocol) for ``--seconds``, sending zero force (which also
feeds the SDK watchdog and lets the SDK measure its communication rate).  With
``--test-force N`` it then sends ``F(t) = N w(t) e_z`` for another ``--seconds``, with
the raised-cosine window

    w(t) = 1/2 (1 - cos(pi t / T_f))          0 <= t < T_f
         = 1                                   T_f <= t < S - T_f
         = 1/2 (1 - cos(pi (S - t) / T_f))     S - T_f <= t <= S,    T_f = S / 3,

so the force starts and ends at zero without a jump; N is at most 2 N.  The device is
healthy when every read is finite and the device clock never runs backwards; otherwise
the command fails with a one-line DeviceError (exit 4).

On the Omega.6 it also prints the device status before and after streaming
(:func:`~softnash_study.devices.check.status_lines`: the ``dhdGetStatus`` bits, calibration,
forces on/off with the cause, the com mode); the communication rate is read after the
stream, i.e. under a force loop.  ``--axis-test N`` pushes +-N along each axis and checks
the sign of each displacement, ``--sweep`` asks the experimenter to visit the protocol
box's corners (:mod:`softnash_study.devices.check`).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Optional

import numpy as np
import typer

from softnash_study.cli import app, handle_errors, warn
from softnash_study.cli.options import DeviceOpt
from softnash_study.devices import check as checks
from softnash_study.devices.check import raised_cosine_window
from softnash_study.errors import DeviceError, InputError

#: the largest --test-force, N (a gentle push a participant can always overcome)
TEST_FORCE_MAX_N = 2.0
#: force bound of the device when no protocol gives safety.max_force_N
DEFAULT_MAX_FORCE_N = TEST_FORCE_MAX_N

device_app = typer.Typer(name="device", help="Haptic device utilities.", no_args_is_help=True,
                         add_completion=False, pretty_exceptions_enable=False, rich_markup_mode=None)
app.add_typer(device_app, name="device")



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


def _run(device, *, seconds: float, rate_hz: float, force_N: float, fade_s: float, pos_log: list, t_log: list,
         peak: list) -> int:
    """Servo-pattern loop for ``seconds``: read, then send ``force_N * w(t) e_z``; returns the sample count."""
    p, v, f = np.zeros(3), np.zeros(3), np.zeros(3)
    dt = 1.0 / rate_hz
    n = max(1, int(round(seconds * rate_hz)))
    t0 = time.perf_counter()
    for k in range(n):
        deadline = t0 + k * dt
        while True:
            left = deadline - time.perf_counter()
            if left <= 0:
                break
            if left > 0.002:
                time.sleep(left - 0.001)
        ts = device.read(p, v)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and math.isfinite(ts)):
            raise DeviceError(f"device check: non-finite reading at sample {len(t_log) + 1} "
                              f"(position {p.tolist()}, velocity {v.tolist()}, time {ts})")
        pos_log.append(p.copy())
        t_log.append(ts)
        f[2] = force_N * raised_cosine_window(k * dt, duration_s=n * dt, fade_s=fade_s) if force_N else 0.0
        peak[0] = max(peak[0], abs(f[2]))
        device.send_force(f)
    return n


def check_device(device, *, seconds: float, rate_hz: float = 1000.0,
                 test_force_N: Optional[float] = None) -> CheckReport:
    """Stream an open ``device`` for ``seconds`` (zero force), then optionally apply the test force.

    Raises
    ------
    DeviceError
        On a device error, a non-finite reading or a device clock that runs backwards.
    """
    pos_log: list[np.ndarray] = []
    t_log: list[float] = []
    peak = [0.0]
    start = time.perf_counter()
    n = _run(device, seconds=seconds, rate_hz=rate_hz, force_N=0.0, fade_s=0.0, pos_log=pos_log, t_log=t_log,
             peak=peak)
    elapsed = time.perf_counter() - start
    displacement = 0.0
    if test_force_N:
        before = pos_log[-1][2]
        _run(device, seconds=seconds, rate_hz=rate_hz, force_N=test_force_N, fade_s=seconds / 3.0,
             pos_log=pos_log, t_log=t_log, peak=peak)
        zs = np.array([q[2] for q in pos_log[n:]])
        displacement = float(zs[np.argmax(np.abs(zs - before))] - before) if zs.size else 0.0
    ts = np.asarray(t_log)
    steps = np.diff(ts)
    if steps.size and np.any(steps < 0):
        k = int(np.argmax(steps < 0)) + 1
        raise DeviceError(f"device check: the device clock ran backwards at sample {k + 1} "
                          f"({ts[k]:.6f} s after {ts[k - 1]:.6f} s)")
    positions = np.asarray(pos_log[:n])
    com = device.com_rate_hz() if callable(getattr(device, "com_rate_hz", None)) else None
    report = CheckReport(
        n_samples=n, elapsed_s=elapsed, position_min=positions.min(axis=0), position_max=positions.max(axis=0),
        step_mean_s=float(steps.mean()) if steps.size else 0.0, step_std_s=float(steps.std()) if steps.size else 0.0,
        step_max_s=float(steps.max()) if steps.size else 0.0, com_rate_hz=com,
        test_force_N=test_force_N, test_force_peak_N=peak[0], test_displacement_m=displacement)
    if steps.size and report.step_max_s == 0.0:
        report.notes.append("the device clock did not advance")
    return report


def _device_settings(name: str, protocol) -> dict[str, Any]:
    """Constructor settings of backend ``name`` from the protocol (or the check's defaults)."""
    max_force = protocol.safety.max_force_N if protocol is not None else DEFAULT_MAX_FORCE_N
    settings: dict[str, Any] = {"max_force_N": max_force}
    if name == "omega6" and protocol is not None:
        o = protocol.device.omega6
        settings.update(index=o.index, gravity_compensation=o.gravity_compensation, watchdog_ms=o.watchdog_ms,
                        brakes_on_close=o.brakes_on_close)
    elif name == "sim":
        settings["protocol"] = protocol
    return settings


def _fmt_mm(x: float) -> str:
    return f"{x * 1e3:+.3f}"


@device_app.command("check")
@handle_errors
def check(
    device: DeviceOpt = None,
    protocol: Annotated[Optional[Path], typer.Option("--protocol", help="Protocol YAML: device settings, force "
                                                     "bound and sample rate.")] = None,
    seconds: Annotated[float, typer.Option("--seconds", help="How long to stream positions (and, with "
                                           "--test-force, how long to push), s.")] = 3.0,
    test_force: Annotated[Optional[float], typer.Option("--test-force", help=f"Also push along +z with this "
                                                        f"force, N (at most {TEST_FORCE_MAX_N:g}), faded in and "
                                                        f"out.")] = None,
    release_test: Annotated[Optional[str], typer.Option("--release-test", metavar="MODE", help="Run MODE's fixture "
                                                        "with a stationary target: move the handle off, let go; "
                                                        "reports whether it settles (needs --protocol; exit 1 if "
                                                        "not).")] = None,
    axis_test: Annotated[Optional[float], typer.Option("--axis-test", help=f"Also push +-N along each axis "
                                                       f"(at most {TEST_FORCE_MAX_N:g} N; hold the handle "
                                                       f"lightly) and check the sign of each displacement.")] = None,
    sweep: Annotated[bool, typer.Option("--sweep", help="Also visit the corners of the protocol's workspace box "
                                        "and report which are reachable (needs --protocol).")] = False,
    sweep_seconds: Annotated[float, typer.Option("--sweep-seconds", help="Time to reach each corner, s.")] = 15.0,
) -> None:
    """Open the device, report its type, SDK version and communication rate, stream positions, close."""
    from softnash_study.devices.base import open_device

    if not (math.isfinite(seconds) and 0 < seconds <= 600):
        raise InputError(f"--seconds: must be in (0, 600], got {seconds:g}")
    if test_force is not None and not (math.isfinite(test_force) and 0 < test_force <= TEST_FORCE_MAX_N):
        raise InputError(f"--test-force: must be in (0, {TEST_FORCE_MAX_N:g}] N, got {test_force:g}")
    if release_test is not None and protocol is None:
        raise InputError("--release-test: needs --protocol (the mode's fixture and the safety bounds come from it)")
    if axis_test is not None and not (math.isfinite(axis_test) and 0 < axis_test <= TEST_FORCE_MAX_N):
        raise InputError(f"--axis-test: must be in (0, {TEST_FORCE_MAX_N:g}] N, got {axis_test:g}")
    if sweep and protocol is None:
        raise InputError("--sweep: needs --protocol (the workspace box to visit)")
    if not (math.isfinite(sweep_seconds) and 0 < sweep_seconds <= 600):
        raise InputError(f"--sweep-seconds: must be in (0, 600], got {sweep_seconds:g}")
    proto = None
    if protocol is not None:
        from softnash_study.config.protocol import load_protocol

        proto = load_protocol(protocol).protocol
    name = device or (proto.device.backend if proto is not None else "omega6")
    settings = _device_settings(name, proto)
    if test_force is not None and test_force > settings["max_force_N"]:
        raise InputError(f"--test-force: {test_force:g} N exceeds the force bound of {settings['max_force_N']:g} N")
    rate_hz = proto.trial.sample_rate_hz if proto is not None else 1000.0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dev = open_device(name, **settings)
    for w in caught:
        warn(str(w.message))
    with dev:
        info = dev.info()
        typer.echo(f"device: {info.backend}: {info.model}" + (f", serial {info.serial}" if info.serial else "")
                   + (" (simulated)" if info.simulated else ""))
        typer.echo(f"SDK version: {info.sdk_version or '-'}")
        typer.echo(f"force bound: {dev.max_force_N:g} N (device limit {info.max_force_N:g} N)")
        if release_test is not None:
            from softnash_study.devices.release import run_release_check

            if not run_release_check(dev, proto, release_test, out=typer.echo).settled:
                raise typer.Exit(1)
            return
        for line in checks.status_lines(dev):
            typer.echo(line)
        with dev.servo():  # the stream owns the device (the Omega.6's idle service hands over, then back)
            report = check_device(dev, seconds=seconds, rate_hz=rate_hz, test_force_N=test_force)
        after = checks.status_lines(dev)
        axes = checks.axis_sign_test(dev, force_N=axis_test, rate_hz=rate_hz) if axis_test else []
        corners = (checks.workspace_sweep(dev, proto.safety.workspace.min_m, proto.safety.workspace.max_m,
                                          prompt=lambda text: typer.echo(text, err=True), rate_hz=rate_hz,
                                          seconds_per_corner=sweep_seconds)
                   if sweep else [])
    if report.com_rate_hz is not None:
        typer.echo(f"communication rate (SDK): {report.com_rate_hz:.0f} Hz")
    typer.echo(f"read {report.n_samples} samples in {report.elapsed_s:.2f} s ({report.loop_rate_hz:.0f} Hz); device "
               f"clock step mean {report.step_mean_s * 1e3:.3f} ms, jitter (std) {report.step_std_s * 1e3:.3f} ms, "
               f"max {report.step_max_s * 1e3:.3f} ms")
    for i, axis in enumerate("xyz"):
        lo, hi = report.position_min[i], report.position_max[i]
        typer.echo(f"position {axis}: [{_fmt_mm(lo)}, {_fmt_mm(hi)}] mm (range {(hi - lo) * 1e3:.3f} mm)")
    if report.test_force_N:
        typer.echo(f"test force: {report.test_force_N:g} N along +z for {seconds:g} s (raised-cosine fade "
                   f"{seconds / 3:.2g} s), peak sent {report.test_force_peak_N:.3f} N; z moved "
                   f"{_fmt_mm(report.test_displacement_m)} mm")
    for line in after:
        typer.echo(f"after streaming: {line}")
    for a in axes:
        typer.echo(f"axis {a.axis}: a {'+' if a.sign > 0 else '-'}{axis_test:g} N push moved {_fmt_mm(a.displacement_m)} mm: "
                   f"{a.verdict}")
    for c in corners:
        where = ", ".join(f"{x * 1e3:+.0f}" for x in c.corner)
        typer.echo(f"corner ({where}) mm: {'reached' if c.reached else 'not reached'} (closest {c.closest_m * 1e3:.1f} mm)")
    for note in report.notes:
        warn(note)
    if any(a.verdict == "reversed" for a in axes):
        wrong = sorted({a.axis for a in axes if a.verdict == "reversed"})
        raise DeviceError(f"device check: a push moved the handle the other way (axis {', '.join(wrong)}): check the "
                          "device frame and its handedness")
    typer.echo("healthy")
