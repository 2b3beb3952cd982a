"""One trial on the session's device: brief the device, count down, run the servo loop, label the record.

Shared by the practice trials of the familiarization (and usable by any trial of the
session): the same target generation, device briefing, countdown, servo loop
(:func:`~softnash_study.servo.trial.run_trial`: pacing, safety layer, watchdog) and
Ctrl-C handling as a measured trial.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any

from softnash_study.errors import DeviceError, SessionInterrupted
from softnash_study.session.ui import SessionUI, countdown, sigint_to_flag

__all__ = ["TrialEnv", "error_of", "run_on_device"]


@dataclass
class TrialEnv:
    """What every trial of a session shares: the open device, the protocol, the terminal and window."""

    device: Any
    protocol: Any
    gains: Any
    params: Any  # the simulated participant's parameters (device sim), else None
    display: Any
    ui: SessionUI
    stop: Any
    realtime: bool
    countdown: bool  # count down before each trial (interactive or real-time sessions)
    backend: str
    simulated: bool


def run_on_device(env: TrialEnv, *, protocol, mode: str, index: int, seed: int, label: str, where: str,
                  streams=None):
    """Run one trial of ``protocol`` in ``mode`` with ``seed``; returns the servo loop's outcome.

    ``label`` names the trial on the console progress bar, ``where`` in the message of a
    Ctrl-C during the countdown (:class:`SessionInterrupted`, nothing recorded).  After a
    device error the device is closed before this returns.  ``streams`` (the session's LSL
    streams, docs/lsl.md) get the countdown marker and the trial's samples; practice
    trials are not streamed.
    """
    from softnash_study.config.targets import generate_target
    from softnash_study.devices.sim import chunk_length
    from softnash_study.servo.trial import run_trial
    from softnash_study.simulator.batch import TrialContext
    from softnash_study.simulator.participant import prepare_operator_trial

    p, ui, display, stop = protocol, env.ui, env.display, env.stop
    mg = env.gains.mode(mode)
    n = p.trial.n_samples
    target = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=n, dt=p.trial.dt, seed=seed)
    op = None if env.params is None else prepare_operator_trial(protocol=p, params=env.params, mode=mg, target=target,
                                                                 trial_seed=seed)
    env.device.prepare_trial(TrialContext(operator=op, target=target.position, n_samples=n, chunk=chunk_length(p)))
    cd_s = p.trial.countdown_s if env.countdown else 0.0
    if streams is not None:
        streams.marker("countdown", trial=index, seconds=cd_s)
    countdown(ui, display, cd_s, stop)
    if stop.is_set():
        raise SessionInterrupted(f"interrupted before {where} (nothing of it was recorded) (Ctrl-C); committed "
                                 "trials are safe, run the same command again to resume")
    if display is not None:
        display.show_tracking()
    stop.clear()
    stream = None if streams is None else streams.trial(env.device, n_samples=n, trial=index, mode=mode, seed=seed)
    with sigint_to_flag(stop):
        with ui.trial_progress(p.trial.duration_s, label) as upd:
            outcome = run_trial(device=env.device, protocol=p, mode=mg, target=target, trial_index=index, seed=seed,
                                realtime=env.realtime, stop=stop,
                                on_progress=lambda k, e, f: upd(k * p.trial.dt, e * 1e3, f),
                                publish=None if display is None else display.publish, stream=stream)
        if outcome.error is not None:  # zero force and release the device before anything else
            with contextlib.suppress(DeviceError):
                env.device.close()
    if streams is not None:
        streams.finish_trial(outcome.record)
    a = outcome.record.attrs
    a["device_backend"] = env.backend
    a["simulated"] = env.simulated
    a["released_stylus_grows"] = bool(mg.release.grows)  # the worst case of `softnash gains`
    a["allow_active_modes"] = bool(p.safety.allow_active_modes)
    return outcome


def error_of(outcome, what: str, stop) -> Exception:
    """The exception that ends the session after an incomplete ``what`` (``trial 3``, ``practice trial 1``):
    the device error, Ctrl-C (``stop`` is set) or the fault that stopped it."""
    from softnash_study.errors import TrialAborted

    kind = what.rsplit(" ", 1)[0]
    if outcome.error is not None:
        return DeviceError(f"{outcome.error} (forces zeroed, device closed, {what} saved as incomplete; fix the "
                           "device and run the same command to resume)")
    if stop.is_set():
        return SessionInterrupted(f"interrupted during {what}: forces zeroed, {kind} saved as incomplete; run the "
                                  "same command to resume")
    reason = outcome.record.attrs.get("abort_reason", "")
    return TrialAborted(f"{what} aborted: {reason}; forces zeroed, {kind} saved as incomplete; run the same command "
                        "to resume")
