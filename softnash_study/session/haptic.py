"""The session's side of the haptic device: opening it, the unit's provenance, go-to-start, the live
countdown and what happens when the device turns its forces off (docs/omega6.md, "Lifecycle").

Between trials the Omega.6's idle service keeps a zero force (or the go-to-start guiding
spring) going out every servo period, so nothing here may block the device: these
functions only read ``device.idle_position()`` and talk to the experimenter.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from softnash_study.clock import now_iso
from softnash_study.config.protocol import LoadedProtocol
from softnash_study.config.start import GoToStart
from softnash_study.errors import ForcesOff, InputError, SessionInterrupted, SoftNashError
from softnash_study.session.ui import SessionUI, countdown

#: DeviceInfo fields stored as the participant file's /device attributes (the unit's provenance)
PROVENANCE = ("model", "serial", "sdk_version", "firmware_version", "com_mode", "watchdog_ms", "gravity_compensation",
              "handedness", "effector_mass_kg", "system_type", "velocity_window_ms")


def open_device(name: str, loaded: LoadedProtocol, pid: str, display, *, ui: SessionUI, interactive: bool,
                no_watchdog: bool = False):
    """The session's device, not yet opened.  The Omega.6 in a participant session needs its watchdog
    (``--no-watchdog``: a warning instead) and, when uncalibrated, waits for the experimenter (interactive)
    or refuses (scripted)."""
    from softnash_study.devices.base import OpenPolicy
    from softnash_study.devices.factory import backend, make_device

    if no_watchdog and backend(name).physical:
        ui.experimenter("Warning: --no-watchdog: the device watchdog is not required; a host stall would leave "
                        "the last force on the handle")
    opening = OpenPolicy(watchdog_required=not no_watchdog, calibration="wait" if interactive else "refuse",
                         on_message=ui.experimenter)
    # the sim device draws its simulated participant from the ID; the mouse reads the participant window
    return make_device(name, loaded.protocol, participant=pid, display=display, opening=opening)


def provenance(backend: str, info) -> dict[str, Any]:
    """The participant file's /device attributes: the backend and the unit (serial, versions, settings)."""
    out: dict[str, Any] = {"backend": backend}
    fields = {"model": info.model, "serial": info.serial or "", "sdk_version": info.sdk_version or "", **info.extra}
    for key in PROVENANCE:
        if key in fields and fields[key] is not None:
            v = fields[key]
            out[key] = v if isinstance(v, (bool, int, float, str)) else str(v)
    return out


def idle_attrs(device) -> dict[str, Any]:
    """The idle service's longest gap between two force commands since the previous trial, ms (it must stay
    below the device watchdog); empty for devices without one."""
    stats = getattr(device, "service_stats", None)
    if stats is None:
        return {}
    return {"idle_max_gap_ms": 1e3 * float(stats(reset=True)["idle_max_gap_s"])}


def check_same_unit(path: Path, info, *, force: bool, ui: SessionUI) -> None:
    """A resume on another unit (another serial number) is refused unless ``--force``."""
    from softnash_study import storage

    started = storage.read_participant(path).device
    was, now = str(started.get("serial", "") or ""), str(info.serial or "")
    if not was or not now or was == now:
        return
    if not force:
        raise InputError(f"--device: {path} was started on the unit with serial {was}, this one is {now}; "
                         "resume on the same unit, or pass --force to continue on this one (recorded in the events)")
    ui.experimenter(f"Warning: --force: continuing {path} (started on serial {was}) on serial {now}")
    storage.append_events(path, [storage.Event(now_iso(), "note", None,
                                               f"--force: continued on the unit with serial {now} (started on {was})")])


def warm_up(ui: SessionUI, protocol, mode) -> None:
    """Before the device is open, everything that would hold the GIL for long once forces are on (and
    starve the idle service past the device watchdog): compile (or load from numba's cache) and run the
    servo kernels and the target generator once, with one clear error when no cache folder is writable; import the modules the
    session loads lazily; collect and freeze the start-up heap, so that later collections (the automatic
    ones, and the one before each trial) walk only new objects (a full collection here takes ~0.5 s)."""
    import softnash_study.analysis.metrics  # noqa: F401  (imported here: the per-trial summary line)
    from softnash_study.config.targets import generate_target
    from softnash_study.servo.pacer import freeze_heap
    from softnash_study.servo.step import ServoStep

    if getattr(ui.err, "isatty", lambda: False)():
        import rich.progress  # noqa: F401  (the trial's progress bar)

    t0 = time.monotonic()
    try:
        q = np.zeros((4, 3))
        servo = ServoStep.for_protocol(protocol, G=mode.G[None], k_uh=np.array([mode.k_uh]), target=q,
                                       target_velocity=q)
        for k in range(4):
            servo.step(k, np.zeros((1, 6)), k == 1)
        # the target generator's kernels too (loading them from the cache at the first trial took 17-50 ms)
        generate_target(target=protocol.target, workspace=protocol.safety.workspace, n_samples=protocol.trial.n_samples,
                        dt=protocol.trial.dt, seed=0)
    except SoftNashError:
        raise
    except Exception as exc:  # numba's own errors (no writable cache folder, a broken cache)
        raise SoftNashError(f"cannot compile the servo kernels: {' '.join(str(exc).split())[:300]} (numba needs a "
                            "writable cache folder: set NUMBA_CACHE_DIR to one)") from None
    took = time.monotonic() - t0
    if took > 1.0:
        ui.experimenter(f"compiled the servo kernels in {took:.1f} s (first run; numba caches them for the next)")
    freeze_heap()


def go_to_start(ui: SessionUI, display, device, start: np.ndarray, settings, stop, *, trial_index: int) -> None:
    """Wait until the handle is within ``settings.radius_mm`` of ``start`` (the trial's first target point),
    showing the cursor and the start point and pulling with the guiding spring (at most 2 N)."""
    if device.idle_position() is None:
        return  # no device position outside trials (simulator, mouse): nothing to wait for
    settings = settings or GoToStart()
    radius = settings.radius_mm * 1e-3
    device.set_hold(start, stiffness_N_m=settings.guide_stiffness_N_per_m, max_force_N=settings.guide_force_N)
    t0, told = time.monotonic(), -math.inf
    try:
        while True:
            if stop.is_set():
                return
            p = device.idle_position()
            d = float(np.linalg.norm(p - start)) if np.all(np.isfinite(p)) else math.inf
            if display is not None:
                display.publish(p, start, 0.0)
            if d <= radius:
                return
            now = time.monotonic()
            if now - told >= 2.0:
                ui.experimenter(f"trial {trial_index}: bring the handle to the start point ({d * 1e3:.0f} mm away, "
                                f"within {settings.radius_mm:g} mm)")
                told = now
            if settings.timeout_s is not None and now - t0 > settings.timeout_s:
                raise SessionInterrupted(f"the handle did not reach the start point of trial {trial_index} within "
                                         f"{settings.timeout_s:g} s ({d * 1e3:.0f} mm away); nothing of it was "
                                         "recorded, run the same command to resume")
            time.sleep(0.02)
    finally:
        device.set_hold(None)


def live_countdown(ui: SessionUI, display, device, seconds: float, stop, start: np.ndarray) -> None:
    """The countdown, with the live cursor in the participant window (from the idle service's reads)."""
    countdown(ui, display, seconds, stop, cursor=device.idle_position, target=start)


def prepare_device(ui: SessionUI, device, context, *, interactive: bool) -> None:
    """``device.prepare_trial``; forces that the device turned off come back on there after a watchdog
    cause, and after the force button or the velocity threshold only when the experimenter confirms
    (interactive; a scripted session stops with the cause)."""
    try:
        device.prepare_trial(context)
        return
    except ForcesOff as exc:
        if not interactive:
            raise
        cause = exc
    ui.discard_typed_ahead()  # a "y" typed during the trial must not turn the forces back on
    while True:
        answer = ui.ask(f"{cause} -- check the participant and the handle; turn forces back on? [y] yes, [q] quit: ")
        if answer.lower() == "y":
            device.enable_forces(confirmed=True)
            ui.experimenter("forces turned back on by the experimenter")
            device.prepare_trial(context)
            return
        if answer.lower() == "q":
            raise SessionInterrupted("session paused by the experimenter after a force-off; run the same command "
                                     "to resume")
