"""``softnash device check``: open a device, report it, stream positions, optionally push gently, close
(docs/omega6.md, "First day with the real device").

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
the check fails with a one-line DeviceError (exit 4).

Beyond streaming:

- :func:`status_lines`: the Omega.6's ``dhdGetStatus`` bits, whether it is calibrated
  (``DHD_STATUS_RESET``), whether forces are on and, if not, why (``DHD_STATUS_FORCE_OFF_CAUSE``),
  and the USB com mode, before and after streaming (the communication rate is read after the
  stream, i.e. under a force loop);
- :func:`axis_sign_test`: on each axis a small push ``F = +-N w(t) e_i`` (fades of a third of the
  push), and the sign of the displacement it caused: a push along ``+e_i`` must move the free
  handle along ``+e_i``;
- :func:`workspace_sweep`: the experimenter visits the protocol box's 8 corners; each is reachable
  when the handle comes within ``radius_m`` of it before the time runs out;
- ``--release-test MODE``: :mod:`softnash_study.devices.release`.

Each phase runs inside ``device.servo()`` (the Omega.6's idle service hands over, and takes the
device back between phases), paced by :class:`~softnash_study.servo.pacer.Pacer` at ``rate_hz``,
reading and commanding every step.  :func:`run_device_check` is the whole command: it validates
the options, builds the device through the factory and writes its report through ``out``.
"""

from __future__ import annotations

import itertools
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, NamedTuple, Optional

import numpy as np

from softnash_study.errors import DeviceError, InputError
from softnash_study.servo.pacer import Pacer

#: a push that moves the handle less than this is "no motion" (held, blocked or not moving)
MIN_MOTION_M = 0.5e-3


def status_lines(device) -> list[str]:
    """What the device reports about itself (the Omega.6's status); [] for devices without a status."""
    status = getattr(device, "status", None)
    if status is None:
        return []
    st = status()
    on, cause = device.forces_state()
    mode = device.info().extra.get("com_mode", "unknown")
    return [
        "status: " + ", ".join(f"{k} {v}" for k, v in st.items()),
        "calibrated: " + ("no (RESET: move the handle into its calibration position)" if st.get("reset") else "yes"),
        "forces: " + ("on" if on else f"off ({cause})"),
        f"com mode: {mode}",
    ]


def raised_cosine_window(t: float, *, duration_s: float, fade_s: float) -> float:
    """w(t) in [0, 1]: raised-cosine fade in over ``fade_s``, hold, fade out over ``fade_s``; 0 outside [0, S]."""
    if t <= 0.0 or t >= duration_s:
        return 0.0
    if fade_s <= 0.0:
        return 1.0
    if t < fade_s:
        return 0.5 * (1.0 - math.cos(math.pi * t / fade_s))
    if t > duration_s - fade_s:
        return 0.5 * (1.0 - math.cos(math.pi * (duration_s - t) / fade_s))
    return 1.0


def _stream(device, seconds: float, rate_hz: float, force: Callable[[float], np.ndarray],
            until: Optional[Callable[[np.ndarray], bool]] = None) -> tuple[np.ndarray, np.ndarray]:
    """Read and command ``force(t)`` every ``1/rate_hz`` for ``seconds`` (or until ``until(p)``).

    Returns the positions ``(n, 3)`` and the device timestamps ``(n,)``; a non-finite reading is a
    DeviceError naming the sample.
    """
    p, v = np.zeros(3), np.zeros(3)
    dt = 1.0 / rate_hz
    n = max(1, int(round(seconds * rate_hz)))
    out, stamps = np.zeros((n, 3)), np.zeros(n)
    pacer = Pacer(dt)
    with device.servo():
        pacer.start()
        for k in range(n):
            pacer.wait()
            ts = device.read(p, v)
            if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and math.isfinite(ts)):
                raise DeviceError(f"device check: non-finite reading at sample {k + 1} "
                                  f"(position {p.tolist()}, velocity {v.tolist()}, time {ts})")
            out[k], stamps[k] = p, ts
            device.send_force(force(k * dt))
            if until is not None and until(p):
                out, stamps = out[: k + 1], stamps[: k + 1]
                break
        device.send_force(np.zeros(3))
    return out, stamps


class AxisResult(NamedTuple):
    axis: str
    sign: int
    displacement_m: float  # along the pushed axis, at its largest
    verdict: str  # "ok", "reversed" or "no motion"


def axis_sign_test(device, *, force_N: float, seconds: float = 0.25, rate_hz: float = 1000.0) -> list[AxisResult]:
    """Push +-``force_N`` along each axis in turn (raised-cosine window over ``seconds``) and check the sign
    of the displacement: a push along +e_i must move the handle along +e_i."""
    results = []
    for i, axis in enumerate("xyz"):
        for sign in (+1, -1):
            e = np.zeros(3)

            def force(t, e=e, i=i, sign=sign):
                e[i] = sign * force_N * raised_cosine_window(t, duration_s=seconds, fade_s=seconds / 3.0)
                return e

            pos, _ = _stream(device, seconds, rate_hz, force)
            d = pos[:, i] - pos[0, i]
            disp = float(d[np.argmax(np.abs(d))]) if d.size else 0.0
            verdict = "no motion" if abs(disp) < MIN_MOTION_M else ("ok" if disp * sign > 0 else "reversed")
            results.append(AxisResult(axis, sign, disp, verdict))
    return results


class CornerResult(NamedTuple):
    corner: tuple[float, float, float]
    reached: bool
    closest_m: float


def workspace_sweep(device, box_min, box_max, *, prompt: Callable[[str], None], radius_m: float = 0.01,
                    seconds_per_corner: float = 15.0, rate_hz: float = 1000.0) -> list[CornerResult]:
    """Ask the experimenter to visit each corner of the box; a corner is reachable when the handle comes
    within ``radius_m`` of it within ``seconds_per_corner`` (zero force meanwhile)."""
    lo, hi = np.asarray(box_min, dtype=float), np.asarray(box_max, dtype=float)
    results = []
    zero = np.zeros(3)
    for corner in itertools.product(*zip(lo, hi)):
        c = np.array(corner)
        prompt(f"move the handle to the corner ({', '.join(f'{x * 1e3:+.0f}' for x in c)}) mm")
        pos, _ = _stream(device, seconds_per_corner, rate_hz, lambda t: zero,
                      until=lambda p: float(np.linalg.norm(p - c)) <= radius_m)
        closest = float(np.min(np.linalg.norm(pos - c, axis=1)))
        results.append(CornerResult(tuple(float(x) for x in c), closest <= radius_m, closest))
    return results


# --------------------------------------------------------------------------- the stream check
#: the largest --test-force and --axis-test, N (a gentle push a participant can always overcome)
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


def check_device(device, *, seconds: float, rate_hz: float = 1000.0,
                 test_force_N: Optional[float] = None) -> CheckReport:
    """Stream an open ``device`` for ``seconds`` (zero force), then optionally apply the test force.

    Raises
    ------
    DeviceError
        On a device error, a non-finite reading or a device clock that runs backwards.
    """
    zero = np.zeros(3)
    start = time.perf_counter()
    positions, stamps = _stream(device, seconds, rate_hz, lambda t: zero)
    elapsed = time.perf_counter() - start
    peak, displacement = 0.0, 0.0
    if test_force_N:
        f = np.zeros(3)
        n_push = max(1, int(round(seconds * rate_hz)))
        sent: list[float] = []

        def push(t: float) -> np.ndarray:
            f[2] = test_force_N * raised_cosine_window(t, duration_s=n_push / rate_hz, fade_s=seconds / 3.0)
            sent.append(abs(f[2]))
            return f

        pushed, more = _stream(device, seconds, rate_hz, push)
        peak = max(sent)
        dz = pushed[:, 2] - positions[-1, 2]
        displacement = float(dz[np.argmax(np.abs(dz))])
        stamps = np.concatenate([stamps, more])
    steps = np.diff(stamps)
    if steps.size and np.any(steps < 0):
        k = int(np.argmax(steps < 0)) + 1
        raise DeviceError(f"device check: the device clock ran backwards at sample {k + 1} "
                          f"({stamps[k]:.6f} s after {stamps[k - 1]:.6f} s)")
    com = device.com_rate_hz() if callable(getattr(device, "com_rate_hz", None)) else None
    report = CheckReport(
        n_samples=len(positions), elapsed_s=elapsed, position_min=positions.min(axis=0),
        position_max=positions.max(axis=0), step_mean_s=float(steps.mean()) if steps.size else 0.0,
        step_std_s=float(steps.std()) if steps.size else 0.0, step_max_s=float(steps.max()) if steps.size else 0.0,
        com_rate_hz=com, test_force_N=test_force_N, test_force_peak_N=peak, test_displacement_m=displacement)
    if steps.size and report.step_max_s == 0.0:
        report.notes.append("the device clock did not advance")
    return report


# --------------------------------------------------------------------------- the command
@dataclass(frozen=True)
class CheckRequest:
    """The options of ``softnash device check`` (None: not asked for)."""

    backend: Optional[str] = None  # default: the protocol's, else omega6
    protocol_path: Optional[Path] = None
    seconds: float = 3.0
    test_force_N: Optional[float] = None
    release_test: Optional[str] = None  # a mode name
    axis_test_N: Optional[float] = None
    sweep: bool = False
    sweep_seconds: float = 15.0

    def validate(self) -> None:
        """One InputError naming the first option out of range."""
        if not (math.isfinite(self.seconds) and 0 < self.seconds <= 600):
            raise InputError(f"--seconds: must be in (0, 600], got {self.seconds:g}")
        for opt, value in (("--test-force", self.test_force_N), ("--axis-test", self.axis_test_N)):
            if value is not None and not (math.isfinite(value) and 0 < value <= TEST_FORCE_MAX_N):
                raise InputError(f"{opt}: must be in (0, {TEST_FORCE_MAX_N:g}] N, got {value:g}")
        if self.release_test is not None and self.protocol_path is None:
            raise InputError("--release-test: needs --protocol (the mode's fixture and the safety bounds come from it)")
        if self.sweep and self.protocol_path is None:
            raise InputError("--sweep: needs --protocol (the workspace box to visit)")
        if not (math.isfinite(self.sweep_seconds) and 0 < self.sweep_seconds <= 600):
            raise InputError(f"--sweep-seconds: must be in (0, 600], got {self.sweep_seconds:g}")


def run_device_check(req: CheckRequest, *, out: Callable[[str], None], warn: Callable[[str], None],
                     prompt: Callable[[str], None]) -> bool:
    """The whole ``softnash device check``: the device is opened from the protocol (or the check's
    defaults: a 2 N force bound, 1 kHz), reported, streamed, tested and closed; ``out`` gets the report
    line by line, ``warn`` the warnings, ``prompt`` what the experimenter must do.  Returns False only
    when a release test did not settle; an unhealthy device is a DeviceError."""
    from softnash_study.devices.factory import make_device

    req.validate()
    proto = None
    if req.protocol_path is not None:
        from softnash_study.config.protocol import load_protocol

        proto = load_protocol(req.protocol_path).protocol
    name = req.backend or (proto.device.backend if proto is not None else "omega6")
    dev = make_device(name, proto, max_force_N=None if proto is not None else DEFAULT_MAX_FORCE_N)
    if req.test_force_N is not None and req.test_force_N > dev.max_force_N:
        raise InputError(f"--test-force: {req.test_force_N:g} N exceeds the force bound of {dev.max_force_N:g} N")
    rate_hz = proto.trial.sample_rate_hz if proto is not None else 1000.0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dev.open()
    for w in caught:
        warn(str(w.message))
    with dev:
        _describe(dev, out)
        if req.release_test is not None:
            from softnash_study.devices.release import run_release_check

            return run_release_check(dev, proto, req.release_test, out=out).settled
        before = status_lines(dev)
        for line in before:
            out(line)
        report = check_device(dev, seconds=req.seconds, rate_hz=rate_hz, test_force_N=req.test_force_N)
        after = status_lines(dev)
        axes = axis_sign_test(dev, force_N=req.axis_test_N, rate_hz=rate_hz) if req.axis_test_N else []
        corners = (workspace_sweep(dev, proto.safety.workspace.min_m, proto.safety.workspace.max_m, prompt=prompt,
                                   rate_hz=rate_hz, seconds_per_corner=req.sweep_seconds) if req.sweep else [])
    _report(report, req, after, axes, corners, out=out, warn=warn)
    return True


def _describe(dev, out: Callable[[str], None]) -> None:
    info = dev.info()
    out(f"device: {info.backend}: {info.model}" + (f", serial {info.serial}" if info.serial else "")
        + (" (simulated)" if info.simulated else ""))
    out(f"SDK version: {info.sdk_version or '-'}")
    out(f"force bound: {dev.max_force_N:g} N (device limit {info.max_force_N:g} N)")


def _mm(x: float) -> str:
    return f"{x * 1e3:+.3f}"


def _report(report: CheckReport, req: CheckRequest, after: list[str], axes: list[AxisResult],
            corners: list[CornerResult], *, out: Callable[[str], None], warn: Callable[[str], None]) -> None:
    """The check's figures, then ``healthy`` (or a DeviceError when a push moved the handle the other way)."""
    if report.com_rate_hz is not None:
        out(f"communication rate (SDK): {report.com_rate_hz:.0f} Hz")
    out(f"read {report.n_samples} samples in {report.elapsed_s:.2f} s ({report.loop_rate_hz:.0f} Hz); device "
        f"clock step mean {report.step_mean_s * 1e3:.3f} ms, jitter (std) {report.step_std_s * 1e3:.3f} ms, "
        f"max {report.step_max_s * 1e3:.3f} ms")
    for i, axis in enumerate("xyz"):
        lo, hi = report.position_min[i], report.position_max[i]
        out(f"position {axis}: [{_mm(lo)}, {_mm(hi)}] mm (range {(hi - lo) * 1e3:.3f} mm)")
    if report.test_force_N:
        out(f"test force: {report.test_force_N:g} N along +z for {req.seconds:g} s (raised-cosine fade "
            f"{req.seconds / 3:.2g} s), peak sent {report.test_force_peak_N:.3f} N; z moved "
            f"{_mm(report.test_displacement_m)} mm")
    for line in after:
        out(f"after streaming: {line}")
    for a in axes:
        out(f"axis {a.axis}: a {'+' if a.sign > 0 else '-'}{req.axis_test_N:g} N push moved {_mm(a.displacement_m)} mm: "
            f"{a.verdict}")
    for c in corners:
        where = ", ".join(f"{x * 1e3:+.0f}" for x in c.corner)
        out(f"corner ({where}) mm: {'reached' if c.reached else 'not reached'} (closest {c.closest_m * 1e3:.1f} mm)")
    for note in report.notes:
        warn(note)
    wrong = sorted({a.axis for a in axes if a.verdict == "reversed"})
    if wrong:
        raise DeviceError(f"device check: a push moved the handle the other way (axis {', '.join(wrong)}): check the "
                          "device frame and its handedness")
    out("healthy")
