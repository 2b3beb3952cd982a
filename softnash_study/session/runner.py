"""Participant sessions (``softnash run``): scheduled trials, questionnaires, commits and resume.

For each scheduled trial, in order::

    between trials   experimenter menu (interactive only): start, repeat last, skip, note, pause, quit
    instructions     mode-blind text for the participant; the mode only on the experimenter's line
    countdown        terminal (and participant window)
    trial            the servo loop on the device (servo.trial.run_trial)
    commit           the trial's samples, atomically (with scripted answers in the same commit)
    questionnaires   at the terminal, then committed

Resume: the same command continues after the last committed trial.  An
interrupted trial is run again; its incomplete attempt is kept under
``/aborted`` (storage).  A completed trial is never run or stored twice; a
complete trial whose questionnaires were interrupted gets them first.  A finished
session is refused, leaving the file untouched.

Ctrl-C during a trial: the signal handler only sets a flag; the loop sends zero
force at the next step, the trial is saved as incomplete and the session exits
130.  A device error mid-trial: zero force, the device is closed, the samples so
far are saved as an incomplete trial, exit 4 with the SDK's message.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from softnash_study.clock import now_iso
from softnash_study.config.protocol import load_protocol
from softnash_study.control.modes import compute_gains
from softnash_study.errors import DeviceError, InputError, SessionInterrupted, TrialAborted
from softnash_study.records import QuestionnaireResult, TrialRecord
from softnash_study.session.menu import between_trials
from softnash_study.session.resume import check_resume, participant_path, resolve_schedule
from softnash_study.session.ui import SessionUI, countdown, keyboard_interrupt, sigint_to_flag


@dataclass
class SessionOptions:
    protocol: Path
    participant: str
    schedule: Optional[Path] = None
    device: Optional[str] = None
    data_dir: Path = Path("data")
    answers: Optional[Path] = None
    realtime: Optional[bool] = None  # None: real time for hardware, as fast as possible for the simulator
    display: Optional[bool] = None  # None: on for hardware, off for the simulator
    fullscreen: bool = False
    screen: Optional[int] = None
    interactive: Optional[bool] = None  # None: stdin is a terminal and no --answers
    schedules_dir: Path = Path("schedules")
    blind: bool = False  # hide mode names from the console (double-blind); the file records them
    lsl: Optional[bool] = None  # None: the protocol's lsl block decides (docs/lsl.md)
    lsl_wait: bool = True  # wait for (and require) the protocol's lsl.record streams


@dataclass
class TrialSummary:
    trial_index: int
    mode: str
    complete: bool
    rms_mm: float
    conflict_J: float
    timing: str
    soas: float = float("nan")
    tlx: float = float("nan")


@dataclass
class SessionResult:
    path: Path
    participant: str
    trials: list[TrialSummary] = field(default_factory=list)
    finished: bool = False


def _metrics_line(record: TrialRecord) -> tuple[float, float]:
    from softnash_study.analysis.metrics import trial_metrics

    if record.n_samples == 0:
        return float("nan"), float("nan")
    m = trial_metrics(record.samples, dt=1.0 / record.sample_rate_hz)
    return float(m.rms_mm), float(m.conflict_J)


def run_session(opts: SessionOptions, ui: SessionUI) -> SessionResult:
    """Run (or resume) one participant's session; see the module docstring.

    For the whole session Ctrl-C only sets a flag (:func:`sigint_to_flag`), checked at
    safe points; blocking terminal reads are interruptible (:func:`keyboard_interrupt`).
    """
    from softnash_study.servo.trial import StopFlag

    stop = StopFlag()
    with sigint_to_flag(stop):
        return _run_session(opts, ui, stop)


def _check_stop(stop, where: str) -> None:
    if stop.is_set():
        raise SessionInterrupted(f"interrupted {where} (Ctrl-C); committed trials are safe, run the same command "
                                 "again to resume")


@dataclass
class _Run:
    """What one session runs with, resolved once from the options and the protocol."""

    opts: SessionOptions
    ui: SessionUI
    stop: object  # servo.trial.StopFlag
    pid: str
    path: Path
    loaded: object  # LoadedProtocol
    backend: str
    physical: bool  # the device renders force (real time and the participant window by default)
    needs_display: bool
    gains: object  # StudyGains
    questionnaires: list
    answers: object  # ScriptedAnswers or None
    interactive: bool
    realtime: bool
    planned: list[tuple[str, int]] = field(default_factory=list)
    new_file: Optional[dict] = None  # the schedule's metadata while the file is still to be created
    streams: object = None  # session.streaming.SessionStreams once the device is open

    @property
    def p(self):
        return self.loaded.protocol

    @property
    def qnames(self) -> list[str]:
        return [q.name for q in self.questionnaires]

    def state(self):
        from softnash_study import storage

        return storage.session_state(self.path, questionnaire_names=self.qnames)


def _run_session(opts: SessionOptions, ui: SessionUI, stop) -> SessionResult:
    """The session in its steps: set up, plan (new or resumed), open questionnaires, the trials."""
    from softnash_study import storage

    run = _set_up(opts, ui, stop)
    to_run, to_ask = _plan(run)
    if run.answers is not None:  # every trial still to run must have its scripted answers, checked up front
        for idx in sorted(set(to_run) | set(to_ask)):
            run.answers.for_trial(idx)
    _check_stop(stop, "while opening the session")
    if run.new_file is None:
        _finish_open_questionnaires(run)
    result = SessionResult(path=run.path, participant=run.pid)
    _run_trials(run, result)
    result.finished = storage.session_state(run.path, questionnaire_names=run.qnames).finished
    if result.finished:
        ui.participant("\nThank you, the session is complete.")
    return result


def _set_up(opts: SessionOptions, ui: SessionUI, stop) -> _Run:
    """Protocol, device backend, gains, questionnaires and scripted answers; nothing is written yet."""
    from softnash_study.devices.factory import backend as backend_entry
    from softnash_study.questionnaires import ScriptedAnswers, load_questionnaires

    path = participant_path(opts.data_dir, opts.participant)
    loaded = load_protocol(opts.protocol)
    p = loaded.protocol
    backend = opts.device or p.device.backend
    entry = backend_entry(backend)  # an unknown --device is refused before anything is written
    gains = compute_gains(p)
    questionnaires = load_questionnaires(p.questionnaires, base_dir=Path(opts.protocol).resolve().parent)
    answers = ScriptedAnswers.load(opts.answers, questionnaires) if opts.answers is not None else None
    ui.blind = ui.blind or opts.blind
    interactive = opts.interactive if opts.interactive is not None else (answers is None and ui.inp.isatty())
    ui.interactive = interactive
    realtime = opts.realtime if opts.realtime is not None else entry.physical
    return _Run(opts=opts, ui=ui, stop=stop, pid=opts.participant, path=path, loaded=loaded, backend=backend,
                physical=entry.physical, needs_display=entry.needs_display, gains=gains,
                questionnaires=questionnaires, answers=answers, interactive=interactive, realtime=realtime)


def _plan(run: _Run) -> tuple[list[int], list[int]]:
    """The planned trials, from the file (resume) or the schedule (new); returns the trial indices
    still to run and those whose questionnaires are still open."""
    from softnash_study import storage

    path, pid, loaded, opts = run.path, run.pid, run.loaded, run.opts
    if path.exists():
        state = run.state()
        if state.protocol_sha256 != loaded.sha256:
            raise InputError(f"{path} was recorded with protocol {state.protocol_sha256[:12]}, not "
                             f"{loaded.sha256[:12]} ({opts.protocol}); use the protocol it was started with")
        if state.finished:
            raise InputError(f"{path}: the session of {pid} is finished ({len(state.complete)} of {len(state.planned)} "
                             "trials complete); nothing was changed")
        run.planned = [(t.mode, t.seed) for t in state.planned]
        check_resume(path, pid, loaded, opts.schedule, run.backend, run.planned)
        refuse_active_modes(run.gains, run.p, [t.mode for t in state.planned if t.index not in state.complete],
                            hardware=run.physical, ui=run.ui)
        run.ui.experimenter(f"resuming {pid}: {len(state.complete)} of {len(run.planned)} trials complete")
        storage.append_events(path, [storage.Event(now_iso(), "resume_session", None, f"device {run.backend}")])
        return [t.index for t in state.planned if t.index not in state.complete], sorted(state.missing_questionnaires)
    run.planned, run.new_file = resolve_schedule(loaded, pid, opts.schedule, opts.schedules_dir, run.ui.experimenter,
                                                 blind=run.ui.blind)
    refuse_active_modes(run.gains, run.p, [mode for mode, _ in run.planned], hardware=run.physical, ui=run.ui)
    # the file is created only once the device and the display are open: a session that cannot
    # start leaves nothing behind
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--data: cannot create {path.parent} ({exc.strerror or exc})") from None
    if not path.parent.is_dir():
        raise InputError(f"--data: {path.parent} is not a folder")
    return list(range(1, len(run.planned) + 1)), []


def _administer(run: _Run, trial_index: int, names: list[str]) -> dict[str, QuestionnaireResult]:
    """Scripted answers (committed by the caller), or the questionnaires at the terminal."""
    if run.ui.streams is not None and run.answers is not None:
        for n in names:
            run.ui.streams.marker("questionnaire_start", trial=trial_index, questionnaire=n, scripted=True)
            run.ui.streams.marker("questionnaire_end", trial=trial_index, questionnaire=n, scripted=True)
    if run.answers is not None:
        scripted = run.answers.for_trial(trial_index)
        return {n: scripted[n] for n in names}
    return _ask_and_commit(run, trial_index, names)


def _ask_and_commit(run: _Run, trial_index: int, names: list[str]) -> dict[str, QuestionnaireResult]:
    """Ask at the terminal, committing each questionnaire as soon as it is confirmed, so
    that an interruption in the second one keeps the answers of the first."""
    from softnash_study import storage
    from softnash_study.questionnaires import QuestionnaireInterrupted
    from softnash_study.questionnaires import administer as ask_q

    key = f"{trial_index:02d}_{run.planned[trial_index - 1][0]}"
    out = {}
    for q in run.questionnaires:
        if q.name in names:
            if run.ui.streams is not None:
                run.ui.streams.marker("questionnaire_start", trial=trial_index, questionnaire=q.name)
            try:
                with keyboard_interrupt():
                    out[q.name] = ask_q(q, stdin=run.ui.inp, stdout=run.ui.out)
            except QuestionnaireInterrupted as exc:
                raise SessionInterrupted(f"{exc}; trial {trial_index} is saved and its open questionnaires are "
                                         "asked first when you run the same command again") from None
            storage.commit_questionnaires(run.path, key, {q.name: out[q.name]})
            if run.ui.streams is not None:
                run.ui.streams.marker("questionnaire_end", trial=trial_index, questionnaire=q.name)
    return out


def _finish_open_questionnaires(run: _Run) -> None:
    """On resume, the questionnaires left open by an interrupted session come first."""
    from softnash_study import storage

    ui, planned = run.ui, run.planned
    for idx, names in sorted(run.state().missing_questionnaires.items()):
        ui.experimenter(f"trial {idx} ({ui.mode(planned[idx - 1][0])}): finishing its questionnaires ({', '.join(names)})")
        if run.answers is None:
            ui.participant(f"\nPlease answer a few questions about trial {idx}.")
        res = _administer(run, idx, names)
        if run.answers is not None:
            storage.commit_questionnaires(run.path, f"{idx:02d}_{planned[idx - 1][0]}", res)


def _run_trials(run: _Run, result: SessionResult) -> None:
    """Open the display and the device, create the file if new, then run the trials in schedule order."""
    from softnash_study import storage
    from softnash_study.devices.factory import make_device

    ui, p = run.ui, run.p
    display = _start_display(run.opts, p, run.physical or run.needs_display, ui)
    device = make_device(run.backend, p, participant=run.pid, display=display)
    _check_stop(run.stop, "before the first trial")
    streams = None
    status = "interrupted"
    try:
        with device:
            info = device.info()
            # LSL before the file: a required stream that is not there leaves nothing behind
            run.streams = streams = _start_streams(run.opts, p, run.pid, ui)
            streams.marker("session_start", study=p.study.name, protocol_sha256=run.loaded.sha256, blind=ui.blind,
                           trials=len(run.planned))
            if run.new_file is not None:
                storage.create_participant_file(run.path, participant=run.pid, loaded_protocol=run.loaded,
                                                schedule_trials=run.planned, schedule_meta=run.new_file,
                                                simulated=not run.physical, device={"backend": run.backend})
                ui.experimenter(f"new session {run.pid}: {run.path}")
            ui.experimenter(f"device: {info.model} ({info.backend}), force limit {p.safety.max_force_N:g} N, "
                            f"{'real time' if run.realtime else 'as fast as possible'}")
            last_done: Optional[int] = None
            while True:
                state = run.state()
                nxt = state.next_trial
                if nxt is None:
                    break
                _check_stop(run.stop, "between trials")
                if run.interactive:
                    action = between_trials(ui, run.path, nxt, last_done, len(run.planned))
                    if action == "quit":
                        raise SessionInterrupted(f"session paused by the experimenter after {len(state.complete)} "
                                                 "trials; run the same command to resume")
                    if action == "again":
                        continue
                result.trials.append(_run_one_trial(run, device, display, nxt))
                last_done = nxt.index
            status = "finished"
    finally:
        if streams is not None:
            streams.close(status)
        ui.streams = None
        if display is not None:
            display.close()


def _run_one_trial(run: _Run, device, display, nxt) -> TrialSummary:
    """Brief, count down, run the servo loop, commit; then the questionnaires."""
    from softnash_study.config.targets import generate_target

    p, stop = run.p, run.stop
    mg = run.gains.mode(nxt.mode)
    target = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=p.trial.n_samples,
                             dt=p.trial.dt, seed=nxt.seed)
    _brief(run, device, display, nxt, target, mg)
    stop.clear()
    stream = run.streams.trial(device, n_samples=p.trial.n_samples, trial=nxt.index, mode=nxt.mode, seed=nxt.seed)
    # Ctrl-C sets the flag (as everywhere in the session): the servo loop sends zero
    # force at the next step, and a second Ctrl-C cannot abort the commit of the
    # samples (the questionnaires, below, are interruptible and stay open for the resume).
    with sigint_to_flag(stop):
        outcome = _servo_loop(run, device, display, nxt, target, mg, stream)
        rec = outcome.record
        rms, conf = _metrics_line(rec)
        timing = f"{rec.attrs.get('timing_period_p50_us', float('nan')):.0f}/" \
                 f"{rec.attrs.get('timing_period_p99_us', float('nan')):.0f}/" \
                 f"{rec.attrs.get('timing_period_max_us', float('nan')):.0f} us, " \
                 f"late {rec.attrs.get('timing_late_count', 0)}"
        summary = TrialSummary(nxt.index, nxt.mode, rec.complete, rms, conf, timing)
        if not rec.complete:
            _store_incomplete(run, nxt, outcome)  # raises
        run.ui.experimenter(f"trial {nxt.index} {run.ui.mode(nxt.mode)} done: RMS {rms:.2f} mm, conflict {conf:.3f} J; "
                            f"period p50/p99/max {timing}")
        qs = _store_complete(run, nxt, rec)
    if run.answers is None:
        if run.qnames:
            run.ui.participant("\nPlease answer a few questions about the trial you just did.")
            qs = _administer(run, nxt.index, run.qnames)  # each committed when confirmed
        else:
            qs = {}
    summary.soas = qs["soas"].score if "soas" in qs else float("nan")
    summary.tlx = qs["tlx"].score if "tlx" in qs else float("nan")
    return summary


def _brief(run: _Run, device, display, nxt, target, mg) -> None:
    """Tell the device about the trial, show the instructions and count down."""
    from softnash_study.devices.base import TrialContext

    ui, p = run.ui, run.p
    # every backend is briefed (the simulator's participant learns the target and the mode; the
    # Omega.6 re-enables forces dropped by its watchdog between trials)
    device.prepare_trial(TrialContext(target=target, mode=mg, seed=nxt.seed, n_samples=p.trial.n_samples))
    ui.experimenter(f"trial {nxt.index}/{len(run.planned)}: {'mode hidden' if ui.blind else 'mode ' + nxt.mode} (seed {nxt.seed})")
    ui.participant(f"\nTrial {nxt.index} of {len(run.planned)}. Keep the cursor on the target as closely as you "
                   "can, moving naturally. It lasts "
                   f"{p.trial.duration_s:g} seconds.")
    cd_s = p.trial.countdown_s if run.realtime or run.interactive else 0.0
    run.streams.marker("countdown", trial=nxt.index, seconds=cd_s)
    countdown(ui, display, cd_s, run.stop)
    _check_stop(run.stop, f"before trial {nxt.index} (nothing of it was recorded)")
    if display is not None:
        display.show_tracking()


def _servo_loop(run: _Run, device, display, nxt, target, mg, stream):
    """The trial's servo loop on the device (with the progress bar); a device error closes the device."""
    from softnash_study.servo.trial import run_trial

    p, ui = run.p, run.ui
    with ui.trial_progress(p.trial.duration_s, f"trial {nxt.index} {ui.mode(nxt.mode)}") as upd:
        outcome = run_trial(device=device, protocol=p, mode=mg, target=target, trial_index=nxt.index,
                            seed=nxt.seed, realtime=run.realtime, stop=run.stop,
                            on_progress=lambda k, e, f: upd(k * p.trial.dt, e * 1e3, f),
                            publish=None if display is None else display.publish, stream=stream)
    if outcome.error is not None:
        # a device error: zero force and release the device before anything else
        with contextlib.suppress(DeviceError):
            device.close()
    rec = outcome.record
    run.streams.finish_trial(rec)
    rec.attrs["device_backend"] = run.backend
    rec.attrs["simulated"] = not run.physical
    rec.attrs["released_stylus_grows"] = bool(mg.release.grows)  # the worst case of `gains`
    rec.attrs["allow_active_modes"] = bool(run.p.safety.allow_active_modes)
    if display is not None:
        display.show_message("Trial complete" if rec.complete else "Trial stopped")
    return outcome


def _store_incomplete(run: _Run, nxt, outcome) -> None:
    """Commit a trial that did not finish, log why, and end the session with the matching error."""
    from softnash_study import storage

    rec = outcome.record
    storage.commit_trial(run.path, rec)
    reason = rec.attrs.get("abort_reason", "")
    run.ui.record_event(run.path, "abort", nxt.index, reason)
    run.ui.experimenter(f"trial {nxt.index} {run.ui.mode(nxt.mode)} stopped after {rec.n_samples} samples: {reason}; "
                        "saved as incomplete")
    if outcome.error is not None:
        raise DeviceError(f"{outcome.error} (forces zeroed, device closed, trial {nxt.index} saved "
                          "as incomplete; fix the device and run the same command to resume)")
    if run.stop.is_set():
        raise SessionInterrupted(f"interrupted during trial {nxt.index}: forces zeroed, trial saved "
                                 "as incomplete; run the same command to resume")
    raise TrialAborted(f"trial {nxt.index} aborted: {reason}; forces zeroed, trial saved as "
                       "incomplete; run the same command to resume")


def _store_complete(run: _Run, nxt, rec: TrialRecord) -> dict[str, QuestionnaireResult]:
    """Commit a complete trial (with its scripted answers in the same commit); returns those answers."""
    from softnash_study import storage

    qs: dict[str, QuestionnaireResult] = {}
    if run.answers is not None:
        qs = _administer(run, nxt.index, run.qnames)
        storage.commit_trial(run.path, rec, questionnaires=qs)
    else:
        storage.commit_trial(run.path, rec)
    if run.stop.is_set() and not run.state().finished:
        # Ctrl-C after the last step or during the commit
        raise SessionInterrupted(f"interrupted after trial {nxt.index}: the trial is saved as complete"
                                 + ("" if run.answers is not None or not run.qnames else
                                    "; its questionnaires come first on resume")
                                 + "; run the same command to resume")
    return qs


def refuse_active_modes(gains, p, modes: list[str], *, hardware: bool, ui: SessionUI) -> None:
    """A hardware session refuses modes whose fixture puts energy into a released, undamped stylus
    (``StudyGains.active_modes``) unless the protocol sets ``safety.allow_active_modes: true``."""
    active = [m for m in gains.active_modes if m in set(modes)]
    if not active or not hardware:
        return
    names = ", ".join(active)
    if not p.safety.allow_active_modes:
        raise InputError(f"{names}: puts energy into a released stylus with zero device damping (see `softnash "
                         "gains`); a hardware run needs safety.allow_active_modes: true in the protocol, after a "
                         "release test (`softnash device check --release-test MODE`); nothing was written")
    ui.experimenter(f"warning: {names} would drive a released stylus with zero device damping; running it because "
                    "the protocol sets safety.allow_active_modes: true")


def _start_streams(opts: SessionOptions, p, pid: str, ui: SessionUI):
    """The session's LSL outlets and recorded inlets (docs/lsl.md), or a do-nothing stand-in."""
    from softnash_study.session.streaming import SessionStreams

    enabled = opts.lsl if opts.lsl is not None else bool(p.lsl is not None and p.lsl.enabled)
    streams = SessionStreams.start(enabled=enabled, protocol=p, participant=pid, blind=ui.blind, wait=opts.lsl_wait,
                                   say=ui.experimenter)
    ui.streams = streams if streams.enabled else None
    return streams


def _start_display(opts: SessionOptions, p, hardware: bool, ui: SessionUI):
    want = opts.display if opts.display is not None else hardware
    if not want:
        return None
    try:
        from softnash_study.display import DisplayClient, DisplayUnavailable, display_available
    except ImportError as exc:
        if opts.display:
            raise InputError(f"--display: the display extra is not installed ({exc}); pip install -e '.[display]'") from None
        ui.experimenter(f"Warning: no participant display ({exc})")
        return None
    ok, why = display_available()
    if not ok:
        if opts.display:
            raise InputError(f"--display: no screen available ({why})")
        ui.experimenter(f"Warning: no participant display: {why}")
        return None
    try:
        return DisplayClient.start(workspace_min=p.safety.workspace.min_m, workspace_max=p.safety.workspace.max_m,
                                   fullscreen=opts.fullscreen, screen=opts.screen)
    except DisplayUnavailable as exc:
        if opts.display:
            raise
        ui.experimenter(f"Warning: no participant display: {exc}")
        return None
