"""One trial on a device: the servo loop (a batch of one) with pacing, safety and recording.

Per step ``k``: wait for the deadline (real time) -> read the device -> servo step
(controller + clip + fade + watchdog + fault check) -> send the force -> record.
Everything the loop touches is preallocated; a stop request (Ctrl-C handler),
a fault or a device error ends the trial with zero force and the samples so far.

The loop owns the device inside ``device.servo()`` (the Omega.6 hands over from its idle
service there and takes it back at the end).  A device that turned its forces off
(:class:`~softnash_study.errors.ForcesOff`: its watchdog after a host stall, its force button,
its velocity threshold) ends the trial as incomplete with ``forces_off_cause``; the device
stays open.  A sample the device marks late (``device.sample_flags``: the SDK's velocity
estimate timed out) gets zero force like a late step; a saturated command is flagged
``FLAG_SATURATED`` and counted in ``saturated_count``.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from softnash_study.clock import now_iso
from softnash_study.config.protocol import Protocol
from softnash_study.config.targets import TargetPath
from softnash_study.control.modes import ModeGains
from softnash_study.errors import DeviceError, ForcesOff
from softnash_study.records import FLAG_FAULT, FLAG_LATE, FLAG_SATURATED, TrialRecord
from softnash_study.servo.pacer import Pacer, realtime_section, timing_summary
from softnash_study.servo.step import ServoStep


@dataclass
class StopFlag:
    """Set from a signal handler or another thread to end the running trial at the next step."""

    reason: str = ""
    _event: threading.Event = field(default_factory=threading.Event)

    def set(self, reason: str) -> None:
        self.reason = reason
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def clear(self) -> None:
        self.reason = ""
        self._event.clear()


@dataclass
class TrialOutcome:
    record: TrialRecord
    error: Optional[str]  # a device error message when the trial ended on one
    realtime: dict
    forces_off: Optional[ForcesOff] = None  # the device turned its forces off during the trial


def run_trial(*, device, protocol: Protocol, mode: ModeGains, target: TargetPath, trial_index: int, seed: int,
              realtime: bool, stop: StopFlag, on_progress: Optional[Callable[[int, float, float], None]] = None,
              progress_every: int = 100, publish: Optional[Callable[[np.ndarray, np.ndarray, float], None]] = None,
              publish_every: int = 16, clock=time.perf_counter, stream=None) -> TrialOutcome:
    """Run one trial; returns its record (``complete=False`` when it ended early).

    ``stream`` (optional, e.g. the session's LSL stream): ``stream.first_sample(t)`` is called
    once with the device time stamp of step 0, and ``stream.push_block(k0, k1, timestamps,
    position, velocity, target, force, human_command, flags)`` every ``stream.every`` steps
    and once after the last step, with the record arrays (rows ``k0 .. k1-1`` are final).
    """
    tr, safety = protocol.trial, protocol.safety
    dt = tr.dt
    n = target.position.shape[0]
    q = np.ascontiguousarray(target.position)
    qd = np.ascontiguousarray(target.velocity)
    servo = ServoStep.for_protocol(protocol, G=mode.G[None], k_uh=np.array([mode.k_uh]), target=q, target_velocity=qd)
    rec = {name: np.zeros((n, 3)) for name in ("position", "velocity", "force", "force_command", "human_command")}
    timestamps = np.zeros(n)
    flags = np.zeros(n, dtype=np.uint8)
    s = np.zeros((1, 6))  # measured [p, p']
    p0, v0 = s[0, :3], s[0, 3:]
    late_margin = safety.watchdog_late_s
    pacer = Pacer(dt, clock=clock) if realtime else None
    pos, vel, frc, fcm, hcm = rec["position"], rec["velocity"], rec["force"], rec["force_command"], rec["human_command"]
    ori = np.zeros((n, 3)) if device.has_orientation else None
    btn = np.zeros(n, dtype=np.uint8) if device.has_orientation else None
    error: Optional[str] = None
    forces_off: Optional[ForcesOff] = None
    abort = ""
    m = n
    pushed = 0  # rows handed to the stream so far
    every = stream.every if stream is not None else n + 1
    started = now_iso()
    com_rate = getattr(device, "com_rate_hz", None)
    with realtime_section(enabled=realtime) as applied, _owned(device) as owned:
        if owned is not None:  # the device had turned its forces off before step 0
            forces_off, abort, m = owned, _off_reason(owned), 0
        elif com_rate is not None:
            com_rate()  # the SDK's rate counter restarts here (it counts force commands between calls)
        if pacer is not None:
            pacer.start()
        for k in range(n if owned is None else 0):
            late = False
            if pacer is not None:
                late = pacer.wait() > late_margin
            try:
                timestamps[k] = device.read(p0, v0)
                late = late or (device.sample_flags & FLAG_LATE) != 0  # no velocity estimate: zero force
                F = servo.step(k, s, late)
                device.send_force(F[0])
            except ForcesOff as exc:
                forces_off, abort, m = exc, _off_reason(exc), k
                break
            except DeviceError as exc:
                error = str(exc)
                abort = f"device error: {exc}"
                m = k
                break
            pos[k] = p0
            vel[k] = v0
            frc[k] = F[0]
            fcm[k] = servo.force_command[0]
            hcm[k] = servo.human_command[0]
            flags[k] = servo.base_flags[k] | servo.flags[0] | (device.sample_flags & FLAG_SATURATED)
            if ori is not None:
                ori[k] = device.orientation
                btn[k] = device.button
            if stream is not None:
                if k == 0:
                    stream.first_sample(timestamps[0])
                if k + 1 - pushed >= every:
                    stream.push_block(pushed, k + 1, timestamps, pos, vel, q, frc, hcm, flags)
                    pushed = k + 1
            if servo.any_fault:
                abort = "fault: non-finite value or stylus faster than safety.max_velocity_m_s"
                m = k + 1
                break
            if stop.is_set():
                abort = stop.reason or "stopped"
                m = k + 1
                break
            if publish is not None and k % publish_every == 0:
                publish(p0, q[k], k / n)
            if on_progress is not None and k % progress_every == 0:
                err = math.sqrt(float(((p0 - q[k]) ** 2).sum()))
                on_progress(k, err, math.sqrt(float((F[0] ** 2).sum())))
        # zero force at once when the trial ended early, still as the owner of the device (the session
        # closes the device on errors)
        if m < n and error is None:
            try:
                device.send_force(np.zeros(3))
            except DeviceError as exc:
                error = str(exc)
    if stream is not None and pushed < m:
        stream.push_block(pushed, m, timestamps, pos, vel, q, frc, hcm, flags)
    ended = now_iso()
    samples = _samples(m, dt, timestamps, rec, q, qd, flags, ori, btn, abort)
    attrs = _attrs(samples, n=n, abort=abort, realtime=realtime, pacer=pacer, applied=applied, servo=servo,
                   forces_off=forces_off)
    if com_rate is not None and error is None:
        attrs["device_com_rate_hz"] = float(com_rate())
    record = TrialRecord(trial_index=trial_index, mode=mode.name, kind=mode.kind,
                         tau=math.nan if mode.tau is None else mode.tau, seed=seed, complete=(m == n and not abort),
                         started=started, ended=ended, sample_rate_hz=tr.sample_rate_hz, samples=samples, attrs=attrs)
    return TrialOutcome(record=record, error=error, realtime=applied, forces_off=forces_off)


def _samples(m: int, dt: float, timestamps, rec: dict, q, qd, flags, ori, btn, abort: str) -> dict:
    """The first ``m`` recorded rows as the trial's samples (copies); the last one flagged when a fault,
    a device error or a force-off ended the trial."""
    samples = {"time": np.arange(m) * dt, "timestamps": timestamps[:m].copy(), "position": rec["position"][:m].copy(),
               "velocity": rec["velocity"][:m].copy(), "target": q[:m].copy(), "target_velocity": qd[:m].copy(),
               "force": rec["force"][:m].copy(), "force_command": rec["force_command"][:m].copy(),
               "human_command": rec["human_command"][:m].copy(), "flags": flags[:m].copy()}
    if ori is not None:
        samples["orientation"], samples["button"] = ori[:m].copy(), btn[:m].copy()
    if abort and m > 0:
        samples["flags"][m - 1] |= FLAG_FAULT if abort.startswith(("fault", "device", "forces")) else 0
    return samples


def _attrs(samples: dict, *, n: int, abort: str, realtime: bool, pacer, applied: dict, servo: ServoStep,
           forces_off: Optional[ForcesOff]) -> dict:
    """The trial's attributes: why it ended, its timing, the real-time settings applied, passivity, saturation."""
    summary = timing_summary(samples["timestamps"], (samples["flags"] & FLAG_LATE) != 0)
    attrs = {"abort_reason": abort, "n_samples_planned": n, "realtime": bool(realtime),
             "reanchors": 0 if pacer is None else pacer.reanchors, **summary.as_attrs(),
             **{f"rt_{k}": ("" if v is None else v) for k, v in applied.items()},
             **servo.passivity_attrs(0, samples["flags"]),
             "saturated_count": int(np.count_nonzero(samples["flags"] & FLAG_SATURATED)),
             "forces_off_cause": "" if forces_off is None else forces_off.cause}
    if forces_off is not None:
        attrs["forces_off_detected_s"] = float(forces_off.detected_at)  # clock of `timestamps` (monotonic)
    return attrs


def _off_reason(exc: ForcesOff) -> str:
    """``forces turned off by the device: <cause> ...`` (the backend's prefix dropped)."""
    text = str(exc)
    return text.split(": ", 1)[1] if text.startswith("omega6: ") else text


@contextlib.contextmanager
def _owned(device):
    """``device.servo()`` for the loop; yields the ForcesOff that refused the hand-over, or None."""
    try:
        ctx = device.servo()
        ctx.__enter__()
    except ForcesOff as exc:
        yield exc
        return
    try:
        yield None
    finally:
        ctx.__exit__(None, None, None)
