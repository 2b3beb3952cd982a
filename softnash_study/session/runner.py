"""Participant sessions (``softnash run``): scheduled trials, questionnaires, commits and resume.

Around the trials, when the protocol declares them (docs/procedure.md): the participant
information form of a new session before the device opens (``session.info``), the
familiarization's practice trials before the first trial (``session.practice``) and a
break after each trial's questionnaires but the last (``session.breaks``).

For each scheduled trial, in order::

    between trials   experimenter menu (interactive only): start, repeat, skip, undo a skip, note, pause, quit
    instructions     mode-blind text for the participant; the mode only on the experimenter's line
    go to start      the handle brought to the trial's first target point (Omega.6)
    countdown        terminal (and participant window, with the live cursor)
    trial            the servo loop on the device (servo.trial.run_trial)
    commit           the trial's samples, atomically (with scripted answers in the same commit);
                     a failed commit keeps them in a rescue file
    questionnaires   at the terminal, then committed

The plan comes from the study folder (``session.study``): the participant's row of the
protocol's schedule, or a generated order only with ``--pilot``.  After the last trial
an interactive session asks whether to repeat one before it is marked finished (a
``finish`` event).  The whole session holds the participant's writer lock: a second
run of the same participant is refused at once.  The file is created when the first
trial starts (or the first event is logged), with the open device's provenance.

Resume: the same command continues after the last committed trial.  An
interrupted trial is run again; its incomplete attempt is kept under
``/aborted`` (storage).  A completed trial is never run or stored twice; a
complete trial whose questionnaires were interrupted gets them first.  A finished
session is refused, leaving the file untouched.  Blinding is stored in the file and
applied on resume.

Ctrl-C (or SIGTERM, SIGHUP) during a trial: the signal handler only sets a flag; the
loop sends zero force at the next step, the trial is saved as incomplete and the
session exits 130.  A device error mid-trial: zero force, the device is closed, the
samples so far are saved as an incomplete trial, exit 4 with the SDK's message.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from softnash_study.clock import now_iso
from softnash_study.config.protocol import load_protocol
from softnash_study.control.modes import compute_gains
from softnash_study.errors import InputError, SessionInterrupted, StorageError
from softnash_study.session import adaptive, haptic
from softnash_study.session.breaks import break_after_trial
from softnash_study.session.context import Session, SessionResult
from softnash_study.session.info import participant_info
from softnash_study.session.menu import after_last_trial, between_trials
from softnash_study.session.opening import refuse_active_modes, start_display, start_streams
from softnash_study.session.practice import familiarization, practice_left
from softnash_study.session.resume import check_resume, participant_path
from softnash_study.session.study import plan_for, study_folders
from softnash_study.session.summary import TrialSummary, file_table, questionnaire_seconds
from softnash_study.session.trial_run import finish_open_questionnaires, run_scheduled_trial
from softnash_study.session.ui import SessionUI, sigint_to_flag

__all__ = ["SessionOptions", "SessionResult", "TrialSummary", "refuse_active_modes", "run_session"]


@dataclass
class SessionOptions:
    protocol: Path
    participant: str
    schedule: Optional[Path] = None
    device: Optional[str] = None
    data_dir: Optional[Path] = None  # None: the study's data folder (pilot folder with pilot=True)
    answers: Optional[Path] = None
    realtime: Optional[bool] = None  # None: real time for the Omega.6 and the mouse, as fast as possible for the simulator
    display: Optional[bool] = None  # None: on for hardware (refused without a screen) and the mouse, off for the simulator
    fullscreen: bool = False
    screen: Optional[int] = None
    interactive: Optional[bool] = None  # None: stdin is a terminal and no --answers
    blind: Optional[bool] = None  # None: blind on the Omega.6; a file recorded blind stays blind
    pilot: bool = False  # a generated order (no schedule), into the study's pilot folder
    dry_run: bool = False  # print the plan, write nothing, open nothing
    rescue_dir: Optional[Path] = None  # where a failed commit keeps the trial (None: the system temp folder)
    lsl: Optional[bool] = None  # None: the protocol's lsl block decides (docs/lsl.md)
    lsl_wait: bool = True  # wait for (and require) the protocol's lsl.record streams
    no_watchdog: bool = False  # run the Omega.6 without its firmware watchdog (a warning)
    force: bool = False  # resume on another device unit (another serial number)
    info: Optional[Path] = None  # participant information from a file instead of the terminal
    skip_familiarization: bool = False  # go straight to the measured trials (logged in /events)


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
        why = "Ctrl-C" if not stop.reason or "Ctrl-C" in stop.reason else stop.reason
        raise SessionInterrupted(f"interrupted {where} ({why}); committed trials are safe, run the same command "
                                 "again to resume")


def _run_session(opts: SessionOptions, ui: SessionUI, stop) -> SessionResult:
    """The steps of a session, in order (each checks before anything is written)."""
    s, folders = _setup(opts, ui, stop)
    adaptive.check_hardware_range(s)
    new = not s.path.exists()
    if new:
        _new_session(s, opts, folders)
    with contextlib.ExitStack() as held:
        if not opts.dry_run:
            held.enter_context(session_lock(s.path, s.pid))
            if new and s.path.exists():
                raise InputError(f"{s.path} was created by another run meanwhile; run the same command again")
        if not new:
            _resumed_session(s, opts)
        _check_answers(s)
        for line in _estimate(s, opts, new):
            ui.experimenter(line)
        if opts.dry_run:
            _print_plan(s, new)
            s.result.dry_run = True
            return s.result
        _check_stop(stop, "while opening the session")
        s.participant_info = participant_info(s, info_file=opts.info, new=new)
        finish_open_questionnaires(s)
        _with_device(s, opts, new)
    return s.result


def _setup(opts: SessionOptions, ui: SessionUI, stop) -> tuple[Session, object]:
    """Everything checked before anything is written: protocol, device name, folders, answers."""
    from softnash_study.devices.factory import device_class
    from softnash_study.questionnaires import ScriptedAnswers, load_questionnaires
    from softnash_study.session.streaming import SessionStreams

    loaded = load_protocol(opts.protocol)
    p = loaded.protocol
    backend = opts.device or p.device.backend
    device_class(backend)  # an unknown --device is refused before anything is written
    folders = study_folders(loaded)
    data_dir = opts.data_dir if opts.data_dir is not None else (folders.pilot if opts.pilot else folders.data)
    path = participant_path(data_dir, opts.participant)
    questionnaires = load_questionnaires(p.questionnaires, base_dir=Path(opts.protocol).resolve().parent)
    answers = ScriptedAnswers.load(opts.answers, questionnaires) if opts.answers is not None else None
    hardware = backend == "omega6"
    ui.blind = ui.blind or (opts.blind if opts.blind is not None else hardware)
    interactive = opts.interactive if opts.interactive is not None else (answers is None and ui.inp.isatty())
    ui.interactive = interactive
    s = Session(ui=ui, stop=stop, loaded=loaded, pid=opts.participant, path=path, backend=backend, hardware=hardware,
                simulated=backend != "omega6", interactive=interactive, questionnaires=questionnaires, answers=answers,
                realtime=opts.realtime if opts.realtime is not None else backend in ("omega6", "mouse"),
                planned=[], meta={}, result=SessionResult(path=path, participant=opts.participant),
                rescue_dir=opts.rescue_dir, gains=compute_gains(p), streams=SessionStreams(None))
    return s, folders


@contextlib.contextmanager
def session_lock(path: Path, pid: str):
    """Hold the participant's writer lock for the whole session; a second run refuses at once."""
    from softnash_study import storage

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--data: cannot create {path.parent} ({exc.strerror or exc})") from None
    if not path.parent.is_dir():
        raise InputError(f"--data: {path.parent} is not a folder")
    lock = storage.participant_lock(path, timeout_s=0.0)
    try:
        lock.__enter__()
    except StorageError as exc:
        holder = storage.lock_holder(path)
        if holder is None:  # no lock file can be made (a read-only folder), or its holder could not name itself
            raise InputError(f"--data: {exc}") from None
        raise InputError(f"{pid} is being run by process {holder[0]} since {holder[1]} ({path}); wait for it to "
                         "end, or stop it first") from None
    try:
        yield
    finally:
        lock.__exit__(None, None, None)


def _new_session(s: Session, opts: SessionOptions, folders) -> None:
    plan = plan_for(s.loaded, s.pid, schedule=opts.schedule, folders=folders, pilot=opts.pilot)
    s.planned, s.meta = plan.trials, plan.meta
    refuse_active_modes(s.gains, s.p, [mode for mode, _ in s.planned] + [m for m, _, _ in s.practice_plan()],
                        hardware=s.hardware, ui=s.ui)
    s.ui.experimenter(f"{s.pid}: {plan.source}" + ("" if s.ui.blind or not plan.meta["pilot"] else
                                                   f" ({', '.join(m for m, _ in plan.trials)})"))


def _resumed_session(s: Session, opts: SessionOptions) -> None:
    """Check that the file may be resumed by this command; the file's plan and blinding apply."""
    from softnash_study import storage

    state = storage.session_state(s.path, questionnaire_names=s.qnames)
    if state.protocol_sha256 != s.loaded.sha256:
        raise InputError(f"{s.path} was recorded with protocol {state.protocol_sha256[:12]}, not "
                         f"{s.loaded.sha256[:12]} ({opts.protocol}); use the protocol it was started with")
    data = storage.read_participant(s.path)
    s.ui.blind = s.ui.blind or bool(data.attrs.get("blind", False))
    if state.finished and state.closed:
        raise InputError(f"{s.path}: the session of {s.pid} is finished ({len(state.complete)} of "
                         f"{len(state.planned)} trials complete); nothing was changed")
    s.planned = [(t.mode, t.seed) for t in state.planned]
    check_resume(s.path, s.pid, s.loaded, opts.schedule, s.backend, s.planned)
    practice = practice_left(s)
    refuse_active_modes(s.gains, s.p, [t.mode for t in state.planned if t.index not in state.complete]
                        + ([] if practice is None else [t.mode for t in practice.planned]),
                        hardware=s.hardware, ui=s.ui)
    sched = data.schedule_meta
    source = f"schedule {sched.get('schedule_file')}, row {sched.get('schedule_row', '?')}" \
        if sched.get("schedule_file") else f"design {sched.get('design', '?')}"
    s.ui.experimenter(f"resuming {s.pid}: {len(state.complete)} of {len(s.planned)} trials complete ({source})")
    if not opts.dry_run:
        storage.append_events(s.path, [storage.Event(now_iso(), "resume_session", None, f"device {s.backend}")])


def _check_answers(s: Session) -> None:
    """Every trial still to run must have its scripted answers, checked up front."""
    if s.answers is None:
        return
    state = s.state()
    for idx in range(1, len(s.planned) + 1):
        if state is None or idx not in state.complete or idx in state.missing_questionnaires:
            s.answers.for_trial(idx)


def _print_plan(s: Session, new: bool) -> None:
    s.ui.experimenter(f"dry run: {'new session' if new else 'resumed session'} {s.path}")
    state = None if new else s.state()
    for i, (mode, seed) in enumerate(s.planned, start=1):
        done = "" if state is None else " (complete)" if i in state.complete else " (skipped)" if i in state.skipped else ""
        print(f"  {i:>3}  {'(mode hidden)' if s.ui.blind else mode}  seed {seed}{done}", file=s.ui.out, flush=True)
    s.ui.experimenter("dry run: nothing written, no device opened")


def _estimate(s: Session, opts: SessionOptions, new: bool) -> list[str]:
    """The planned length of what is left (config.duration.session_duration): the form of a new
    session, the familiarization left, the trials left with their questionnaires and breaks."""
    from softnash_study.config.duration import session_duration

    state = s.state()
    left = len(s.planned) if state is None else sum(1 for i in range(1, len(s.planned) + 1)
                                                     if i not in state.complete and i not in state.skipped)
    scripted = s.answers is not None
    q_s = 0.0 if scripted else questionnaire_seconds(s.questionnaires, s.path)
    d = session_duration(s.p, n_trials=left, questionnaire_s=q_s, paced=s.realtime or s.interactive,
                         familiarization=not opts.skip_familiarization and practice_left(s) is not None,
                         info=new and not scripted)
    return ["estimated session length:"] + d.lines()


def _open(s: Session, opts: SessionOptions):
    """The servo kernels warmed, the participant window and the device (not yet open)."""
    p = s.p
    haptic.warm_up(s.ui, p, s.gains.modes[0])  # no compilation, no long collection once forces are on
    if adaptive.is_adaptive(s):  # nor the optimiser's first import and fit between two trials; on the
        s.optimiser = adaptive.Optimiser(separate=s.hardware, say=s.ui.experimenter)  # Omega.6: own process (GIL)
    s.display = start_display(opts, p, s.hardware, s.backend == "mouse", s.ui)
    s.device = haptic.open_device(s.backend, s.loaded, s.pid, s.display, ui=s.ui, interactive=s.interactive,
                                  no_watchdog=opts.no_watchdog)
    _check_stop(s.stop, "before the first trial")


def _with_device(s: Session, opts: SessionOptions, new: bool) -> None:
    """Open the device (and the LSL streams), run the trials, close everything; the end table."""
    p = s.p
    status = "interrupted"
    try:
        _open(s, opts)
        with s.device:
            s.info = s.device.info()
            # LSL before the file: a required stream that is not there leaves nothing behind
            s.streams = start_streams(opts, p, s.pid, s.ui)
            s.streams.marker("session_start", study=p.study.name, protocol_sha256=s.loaded.sha256, blind=s.ui.blind,
                             trials=len(s.planned))
            if not new:
                haptic.check_same_unit(s.path, s.info, force=opts.force, ui=s.ui)
            s.ui.experimenter(f"device: {s.info.model} ({s.info.backend}), force limit {p.safety.max_force_N:g} N, "
                              f"{'real time' if s.realtime else 'as fast as possible'}")
            familiarization(s, skip=opts.skip_familiarization)
            _trials(s)
            status = "finished"
    finally:
        s.streams.close(status)
        s.ui.streams = None
        if s.optimiser is not None:
            s.optimiser.close()
        if s.display is not None:
            s.display.close()
    s.result.trials = file_table(s.path)  # every trial in the file, from all runs of the command
    state = s.state()
    s.result.finished = bool(state.finished and state.closed)
    if s.result.finished:
        s.ui.participant("\nThank you, the session is complete.")


def _trials(s: Session) -> None:
    """The trials, in schedule order, with the menu between them and the question after the last."""
    from softnash_study import storage

    while True:
        state = s.state()
        nxt = storage.PlannedTrial(1, *s.planned[0]) if state is None else state.next_trial
        _check_stop(s.stop, "between trials")
        if nxt is None:
            if state.missing_questionnaires:
                finish_open_questionnaires(s)
                continue
            if s.interactive and after_last_trial(s.ui, s.path, s.planned, s.qnames) == "again":
                continue
            adaptive.ensure_recommendation(s)  # an adaptive session without RECOMMENDED trials still stores it
            storage.append_events(s.path, [storage.Event(now_iso(), "finish", None, "")])
            return
        if s.interactive:
            action = between_trials(s.ui, s.path, nxt, s.planned, s.qnames, s.ensure_file)
            if action == "quit":
                done = len(state.complete) if state is not None else 0
                raise SessionInterrupted(f"session paused by the experimenter after {done} "
                                         "trials; run the same command to resume")
            if action == "again":
                continue
        if run_scheduled_trial(s, nxt) == "done":  # after a force-off (interactive): the menu, then the same trial
            _break_after(s, nxt.index)


def _break_after(s: Session, index: int) -> None:
    """The protocol's break after a measured trial (none after the last one to run)."""
    state = s.state()
    if state.next_trial is not None:
        break_after_trial(s, done=len(state.complete), total=len(s.planned), after_trial=index)
