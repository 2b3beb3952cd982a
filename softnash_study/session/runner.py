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

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from softnash_study.clock import now_iso
from softnash_study.config.protocol import LoadedProtocol, load_protocol
from softnash_study.control.modes import compute_gains
from softnash_study.errors import InputError, SessionInterrupted
from softnash_study.records import QuestionnaireResult, TrialRecord
from softnash_study.session.breaks import break_after_trial
from softnash_study.session.menu import between_trials
from softnash_study.session.ondevice import TrialEnv, error_of, run_on_device
from softnash_study.session.resume import check_resume, participant_path, resolve_schedule
from softnash_study.session.ui import SessionUI, keyboard_interrupt, sigint_to_flag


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
    info: Optional[Path] = None  # participant information from a file instead of the terminal
    skip_familiarization: bool = False  # go straight to the measured trials (logged in /events)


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


def _open_device(name: str, loaded: LoadedProtocol, pid: str, display=None):
    from softnash_study.devices.base import device_class
    from softnash_study.simulator.batch import participant_seed

    p = loaded.protocol
    cls = device_class(name)
    if name == "sim":
        return cls(max_force_N=p.safety.max_force_N, protocol=p, participant_seed=participant_seed(p.study.seed, pid))
    if name == "omega6":
        o = p.device.omega6
        return cls(max_force_N=p.safety.max_force_N, index=o.index, gravity_compensation=o.gravity_compensation,
                   watchdog_ms=o.watchdog_ms, brakes_on_close=o.brakes_on_close)
    if name == "mouse":  # the pointer in the participant window drives the cursor
        ws = p.safety.workspace
        return cls(max_force_N=p.safety.max_force_N, display=display, workspace_min=ws.min_m, workspace_max=ws.max_m)
    return cls(max_force_N=p.safety.max_force_N)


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


def _run_session(opts: SessionOptions, ui: SessionUI, stop) -> SessionResult:
    from softnash_study import storage
    from softnash_study.questionnaires import ScriptedAnswers, load_questionnaires
    from softnash_study.simulator.batch import participant_seed
    from softnash_study.simulator.participant import draw_participant

    pid = opts.participant
    path = participant_path(opts.data_dir, pid)
    loaded = load_protocol(opts.protocol)
    p = loaded.protocol
    backend = opts.device or p.device.backend
    from softnash_study.devices.base import device_class

    device_class(backend)  # an unknown --device is refused before anything is written
    gains = compute_gains(p)
    questionnaires = load_questionnaires(p.questionnaires, base_dir=Path(opts.protocol).resolve().parent)
    qnames = [q.name for q in questionnaires]
    answers = ScriptedAnswers.load(opts.answers, questionnaires) if opts.answers is not None else None
    ui.blind = ui.blind or opts.blind
    interactive = opts.interactive if opts.interactive is not None else (answers is None and ui.inp.isatty())
    ui.interactive = interactive
    hardware = backend == "omega6"
    realtime = opts.realtime if opts.realtime is not None else hardware
    simulated = backend != "omega6"

    if path.exists():
        state = storage.session_state(path, questionnaire_names=qnames)
        if state.protocol_sha256 != loaded.sha256:
            raise InputError(f"{path} was recorded with protocol {state.protocol_sha256[:12]}, not "
                             f"{loaded.sha256[:12]} ({opts.protocol}); use the protocol it was started with")
        if state.finished:
            raise InputError(f"{path}: the session of {pid} is finished ({len(state.complete)} of {len(state.planned)} "
                             "trials complete); nothing was changed")
        planned = [(t.mode, t.seed) for t in state.planned]
        check_resume(path, pid, loaded, opts.schedule, backend, planned)
        refuse_active_modes(gains, p, [t.mode for t in state.planned if t.index not in state.complete]
                            + [m for m, _, _ in _practice_plan(p, pid, planned)], hardware=hardware, ui=ui)
        ui.experimenter(f"resuming {pid}: {len(state.complete)} of {len(planned)} trials complete")
        storage.append_events(path, [storage.Event(now_iso(), "resume_session", None, f"device {backend}")])
        to_run = [t.index for t in state.planned if t.index not in state.complete]
        to_ask = sorted(state.missing_questionnaires)
        new_file = None
    else:
        planned, meta = resolve_schedule(loaded, pid, opts.schedule, opts.schedules_dir, ui.experimenter,
                                         blind=ui.blind)
        to_run, to_ask = list(range(1, len(planned) + 1)), []
        practice_modes = [m for m, _, _ in _practice_plan(p, pid, planned)]
        refuse_active_modes(gains, p, [mode for mode, _ in planned] + practice_modes, hardware=hardware, ui=ui)
        # the file is created only once the device and the display are open: a session that cannot
        # start leaves nothing behind
        new_file = meta
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"--data: cannot create {path.parent} ({exc.strerror or exc})") from None
        if not path.parent.is_dir():
            raise InputError(f"--data: {path.parent} is not a folder")
    if answers is not None:  # every trial still to run must have its scripted answers, checked up front
        for idx in sorted(set(to_run) | set(to_ask)):
            answers.for_trial(idx)
    result = SessionResult(path=path, participant=pid)
    participant_info = _procedure_start(opts, p, ui, pid=pid, new=new_file is not None, scripted=answers is not None)

    def administer(trial_index: int, names: list[str]) -> dict[str, QuestionnaireResult]:
        """Scripted answers (committed by the caller), or the questionnaires at the terminal."""
        if ui.streams is not None and answers is not None:
            for n in names:
                ui.streams.marker("questionnaire_start", trial=trial_index, questionnaire=n, scripted=True)
                ui.streams.marker("questionnaire_end", trial=trial_index, questionnaire=n, scripted=True)
        if answers is not None:
            scripted = answers.for_trial(trial_index)
            return {n: scripted[n] for n in names}
        return ask_and_commit(trial_index, names)

    def ask_and_commit(trial_index: int, names: list[str]) -> dict[str, QuestionnaireResult]:
        """Ask at the terminal, committing each questionnaire as soon as it is confirmed, so
        that an interruption in the second one keeps the answers of the first."""
        from softnash_study.questionnaires import administer as ask_q

        from softnash_study.questionnaires import QuestionnaireInterrupted

        key = f"{trial_index:02d}_{planned[trial_index - 1][0]}"
        out = {}
        for q in questionnaires:
            if q.name in names:
                if ui.streams is not None:
                    ui.streams.marker("questionnaire_start", trial=trial_index, questionnaire=q.name)
                try:
                    with keyboard_interrupt():
                        out[q.name] = ask_q(q, stdin=ui.inp, stdout=ui.out)
                except QuestionnaireInterrupted as exc:
                    raise SessionInterrupted(f"{exc}; trial {trial_index} is saved and its open questionnaires are "
                                             "asked first when you run the same command again") from None
                storage.commit_questionnaires(path, key, {q.name: out[q.name]})
                if ui.streams is not None:
                    ui.streams.marker("questionnaire_end", trial=trial_index, questionnaire=q.name)
        return out

    # questionnaires left open by an interrupted session come first
    _check_stop(stop, "while opening the session")
    state = storage.session_state(path, questionnaire_names=qnames) if new_file is None else None
    for idx, names in sorted(state.missing_questionnaires.items()) if state is not None else []:
        ui.experimenter(f"trial {idx} ({ui.mode(planned[idx - 1][0])}): finishing its questionnaires ({', '.join(names)})")
        if answers is None:
            ui.participant(f"\nPlease answer a few questions about trial {idx}.")
        res = administer(idx, names)
        if answers is not None:
            storage.commit_questionnaires(path, f"{idx:02d}_{planned[idx - 1][0]}", res)

    params = draw_participant(p.population, participant_seed(p.study.seed, pid)) if backend == "sim" else None
    display = _start_display(opts, p, hardware or backend == "mouse", ui)
    device = _open_device(backend, loaded, pid, display)
    _check_stop(stop, "before the first trial")
    streams = None
    status = "interrupted"
    try:
        with device:
            info = device.info()
            # LSL before the file: a required stream that is not there leaves nothing behind
            streams = _start_streams(opts, p, pid, ui)
            streams.marker("session_start", study=p.study.name, protocol_sha256=loaded.sha256, blind=ui.blind,
                           trials=len(planned))
            if new_file is not None:
                storage.create_participant_file(path, participant=pid, loaded_protocol=loaded, schedule_trials=planned,
                                                schedule_meta=new_file, simulated=simulated,
                                                device={"backend": backend}, participant_info=participant_info,
                                                practice_plan=_practice_plan(p, pid, planned))
                ui.experimenter(f"new session {pid}: {path}")
            ui.experimenter(f"device: {info.model} ({info.backend}), force limit {p.safety.max_force_N:g} N, "
                            f"{'real time' if realtime else 'as fast as possible'}")
            env = TrialEnv(device=device, protocol=p, gains=gains, params=params, display=display, ui=ui, stop=stop,
                           realtime=realtime, countdown=realtime or interactive, backend=backend, simulated=simulated)
            _familiarization(env, path, opts, interactive=interactive, questionnaires=questionnaires, answers=answers)
            last_done: Optional[int] = None
            while True:
                state = storage.session_state(path, questionnaire_names=qnames)
                nxt = state.next_trial
                if nxt is None:
                    break
                _check_stop(stop, "between trials")
                if interactive:
                    action = between_trials(ui, path, nxt, last_done, len(planned))
                    if action == "quit":
                        raise SessionInterrupted(f"session paused by the experimenter after {len(state.complete)} "
                                                 "trials; run the same command to resume")
                    if action == "again":
                        continue
                ui.experimenter(f"trial {nxt.index}/{len(planned)}: {'mode hidden' if ui.blind else 'mode ' + nxt.mode} (seed {nxt.seed})")
                ui.participant(f"\nTrial {nxt.index} of {len(planned)}. Keep the cursor on the target as closely as you "
                               "can, moving naturally. It lasts "
                               f"{p.trial.duration_s:g} seconds.")
                # every backend is briefed (the Omega.6 re-enables forces dropped by its watchdog between trials);
                # Ctrl-C sets the flag (as everywhere in the session): the servo loop sends zero force at the
                # next step, and a second Ctrl-C cannot abort the commit of the samples (the questionnaires,
                # below, are interruptible and stay open for the resume).
                outcome = run_on_device(env, protocol=p, mode=nxt.mode, index=nxt.index, seed=nxt.seed,
                                        label=f"trial {nxt.index} {ui.mode(nxt.mode)}", where=f"trial {nxt.index}",
                                        streams=streams)
                rec = outcome.record
                if display is not None:
                    display.show_message("Trial complete" if rec.complete else "Trial stopped")
                rms, conf = _metrics_line(rec)
                timing = f"{rec.attrs.get('timing_period_p50_us', float('nan')):.0f}/" \
                         f"{rec.attrs.get('timing_period_p99_us', float('nan')):.0f}/" \
                         f"{rec.attrs.get('timing_period_max_us', float('nan')):.0f} us, " \
                         f"late {rec.attrs.get('timing_late_count', 0)}"
                summary = TrialSummary(nxt.index, nxt.mode, rec.complete, rms, conf, timing)
                result.trials.append(summary)
                if not rec.complete:
                    storage.commit_trial(path, rec)
                    reason = rec.attrs.get("abort_reason", "")
                    ui.record_event(path, "abort", nxt.index, reason)
                    ui.experimenter(f"trial {nxt.index} {ui.mode(nxt.mode)} stopped after {rec.n_samples} samples: {reason}; "
                                    "saved as incomplete")
                    raise error_of(outcome, f"trial {nxt.index}", stop)
                ui.experimenter(f"trial {nxt.index} {ui.mode(nxt.mode)} done: RMS {rms:.2f} mm, conflict {conf:.3f} J; "
                                f"period p50/p99/max {timing}")
                if answers is not None:
                    qs = administer(nxt.index, qnames)
                    storage.commit_trial(path, rec, questionnaires=qs)
                else:
                    storage.commit_trial(path, rec)
                if stop.is_set() and not storage.session_state(path, questionnaire_names=qnames).finished:
                    # Ctrl-C after the last step or during the commit
                    raise SessionInterrupted(f"interrupted after trial {nxt.index}: the trial is saved as complete"
                                             + ("" if answers is not None or not qnames else
                                                "; its questionnaires come first on resume")
                                             + "; run the same command to resume")
                if answers is None:
                    if qnames:
                        ui.participant("\nPlease answer a few questions about the trial you just did.")
                        qs = administer(nxt.index, qnames)  # each committed when confirmed
                    else:
                        qs = {}
                summary.soas = qs["soas"].score if "soas" in qs else float("nan")
                summary.tlx = qs["tlx"].score if "tlx" in qs else float("nan")
                last_done = nxt.index
                after = storage.session_state(path, questionnaire_names=qnames)
                if after.next_trial is not None:  # no break after the last trial
                    break_after_trial(env, path=path, done=len(after.complete), total=len(planned),
                                      after_trial=nxt.index)
            status = "finished"
    finally:
        if streams is not None:
            streams.close(status)
        ui.streams = None
        if display is not None:
            display.close()
    result.finished = storage.session_state(path, questionnaire_names=qnames).finished
    if result.finished:
        ui.participant("\nThank you, the session is complete.")
    return result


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


def _procedure_start(opts: SessionOptions, p, ui: SessionUI, *, pid: str, new: bool, scripted: bool):
    """At the start: the participant information of a new session (None on a resume or without a form)."""
    from softnash_study.session.info import obtain_participant_info

    if not new:
        if opts.info is not None:
            ui.experimenter(f"Warning: --info {opts.info} ignored: the participant information was recorded when "
                            "the session started")
        return None
    return obtain_participant_info(p, participant=pid, info_file=opts.info, scripted=scripted, ui=ui)


def _practice_plan(p, pid: str, planned: list[tuple[str, int]]) -> list[tuple[str, int, float]]:
    """The familiarization's practice trials ``(mode, seed, duration_s)``, first_scheduled resolved."""
    from softnash_study.config.procedure import practice_plan

    plan = practice_plan(p.familiarization, study_seed=p.study.seed, participant=pid, first_mode=planned[0][0])
    return [(s.mode, s.seed, s.duration_s) for s in plan]


def _familiarization(env: TrialEnv, path: Path, opts: SessionOptions, *, interactive: bool, questionnaires,
                     answers) -> None:
    """Run what is left of the familiarization, or log that ``--skip-familiarization`` skipped it."""
    from softnash_study import storage
    from softnash_study.session.practice import run_familiarization, skip_familiarization

    state = storage.practice_state(storage.read_participant(path))
    if state.done:
        if opts.skip_familiarization and not state.planned:
            env.ui.experimenter("Warning: --skip-familiarization: the protocol has no familiarization block")
        return
    if opts.skip_familiarization:
        skip_familiarization(path, state, reason="--skip-familiarization")
        env.ui.experimenter("familiarization skipped (--skip-familiarization; logged in /events)")
        return
    run_familiarization(env, path=path, interactive=interactive, questionnaires=questionnaires, answers=answers)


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
