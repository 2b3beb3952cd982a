"""One scheduled trial of a session: the device briefed, instructions, go-to-start and the
countdown, the servo loop, the commit (or a rescue file), then the questionnaires; and the
questionnaires left open by an interrupted run.

In a blind session no console line names the mode or shows a figure that would give
it away (live force and error, conflict energy, RMS error).
"""

from __future__ import annotations

import contextlib

from softnash_study.clock import now_iso
from softnash_study.errors import DeviceError, SessionInterrupted, TrialAborted
from softnash_study.records import QuestionnaireResult, TrialRecord
from softnash_study.session import adaptive, haptic
from softnash_study.session.context import Session
from softnash_study.session.saving import save_answers, save_trial
from softnash_study.session.summary import timing_text
from softnash_study.session.ui import keyboard_interrupt, sigint_to_flag

#: what :func:`run_scheduled_trial` returns when the device turned its forces off in an
#: interactive session: the trial is saved as incomplete, the menu comes next, then the same trial
BACK_TO_MENU = "menu"


def _metrics_line(record: TrialRecord) -> tuple[float, float]:
    from softnash_study.analysis.metrics import trial_metrics

    if record.n_samples == 0:
        return float("nan"), float("nan")
    m = trial_metrics(record.samples, dt=1.0 / record.sample_rate_hz)
    return float(m.rms_mm), float(m.conflict_J)


def _log_interruption(s: Session, index: int, exc: Exception) -> None:
    from softnash_study import storage

    with contextlib.suppress(Exception):  # the interruption is what matters; never hide it behind a log error
        storage.append_events(s.path, [storage.Event(now_iso(), "questionnaire_interrupted", index, str(exc))])


def _ask_one(s: Session, index: int, q) -> QuestionnaireResult:
    from softnash_study.questionnaires import QuestionnaireInterrupted
    from softnash_study.questionnaires import administer as ask_q

    try:
        with keyboard_interrupt():
            return ask_q(q, stdin=s.ui.inp, stdout=s.ui.out)
    except QuestionnaireInterrupted as exc:
        _log_interruption(s, index, exc)
        raise SessionInterrupted(f"{exc}; trial {index} is saved and its open questionnaires are "
                                 "asked first when you run the same command again") from None


def ask_questionnaires(s: Session, index: int, names: list[str]) -> dict[str, QuestionnaireResult]:
    """Ask at the terminal, committing each questionnaire as soon as it is confirmed, so
    that an interruption in the second one keeps the answers of the first.  Keys typed
    before the first question (during the trial or the countdown) are discarded."""
    out: dict[str, QuestionnaireResult] = {}
    s.ui.discard_typed_ahead()
    for q in s.questionnaires:
        if q.name in names:
            s.streams.marker("questionnaire_start", trial=index, questionnaire=q.name)
            out[q.name] = _ask_one(s, index, q)
            save_answers(s.path, index, s.key(index), {q.name: out[q.name]}, rescue_dir=s.rescue_dir)
            s.streams.marker("questionnaire_end", trial=index, questionnaire=q.name)
    return out


def scripted(s: Session, index: int, names: list[str]) -> dict[str, QuestionnaireResult]:
    """The scripted answers of trial ``index`` (committed by the caller)."""
    answers = s.answers.for_trial(index)
    for n in names:
        s.streams.marker("questionnaire_start", trial=index, questionnaire=n, scripted=True)
        s.streams.marker("questionnaire_end", trial=index, questionnaire=n, scripted=True)
    return {n: answers[n] for n in names}


def finish_open_questionnaires(s: Session) -> None:
    """Questionnaires left open by an interrupted session come first."""
    state = s.state()
    for idx, names in sorted(state.missing_questionnaires.items()) if state is not None else []:
        s.ui.experimenter(f"trial {idx} ({s.ui.mode(s.planned[idx - 1][0])}): finishing its questionnaires "
                          f"({', '.join(names)})")
        if s.answers is None:
            s.ui.participant(f"\nPlease answer a few questions about trial {idx}.")
            ask_questionnaires(s, idx, names)
        else:
            save_answers(s.path, idx, s.key(idx), scripted(s, idx, names), rescue_dir=s.rescue_dir)


def prepare(s: Session, nxt, *, protocol=None, mode_gains=None):
    """The trial's target; the device briefed with it, the mode and the seed (the sim device's participant
    takes them up; the Omega.6 checks its status: forces it turned off come back on as
    :func:`haptic.prepare_device` says).  ``protocol``: a practice trial's (its own duration), else the session's;
    ``mode_gains``: the trial's (an adaptive trial's ad-hoc mode), else the protocol mode's."""
    from softnash_study.config.targets import generate_target
    from softnash_study.devices.base import TrialContext

    p = protocol or s.p
    mg = mode_gains if mode_gains is not None else s.gains.mode(nxt.mode)
    n = p.trial.n_samples
    target = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=n, dt=p.trial.dt, seed=nxt.seed)
    haptic.prepare_device(s.ui, s.device, TrialContext(target=target, mode=mg, seed=nxt.seed, n_samples=n),
                          interactive=s.interactive)
    return mg, target


def _approach(s: Session, nxt, target) -> None:
    """Instructions, the handle brought to the start point, the countdown; nothing is recorded yet."""
    p, ui = s.p, s.ui
    ui.experimenter(f"trial {nxt.index}/{len(s.planned)}: {'mode hidden' if ui.blind else 'mode ' + nxt.mode} "
                    f"(seed {nxt.seed})")
    ui.participant(f"\nTrial {nxt.index} of {len(s.planned)}. Keep the cursor on the target as closely as you "
                   f"can, moving naturally. It lasts {p.trial.duration_s:g} seconds.")
    bring_to_start(s, target, index=nxt.index, what=f"trial {nxt.index}")


def bring_to_start(s: Session, target, *, index: int, what: str, marker: bool = True) -> None:
    """The handle brought to the start point and the countdown (``what``: ``trial 3``, ``practice
    trial 1`` in the message of a stop); ``marker``: the LSL countdown marker."""
    p, ui = s.p, s.ui
    haptic.go_to_start(ui, s.display, s.device, target.position[0], p.start, s.stop, trial_index=index)
    cd_s = p.trial.countdown_s if s.realtime or s.interactive else 0.0
    if marker:
        s.streams.marker("countdown", trial=index, seconds=cd_s)
    haptic.live_countdown(ui, s.display, s.device, cd_s, s.stop, target.position[0])
    if s.stop.is_set():
        why = s.stop.reason if s.stop.reason and "Ctrl-C" not in s.stop.reason else "Ctrl-C"
        raise SessionInterrupted(f"interrupted before {what} (nothing of it was recorded) ({why}); "
                                 "committed trials are safe, run the same command again to resume")


def servo(s: Session, nxt, mg, target, *, protocol=None, label: str = "", streamed: bool = True):
    """The servo loop; Ctrl-C only sets the flag (zero force at the next step).  ``protocol`` and
    ``label`` (the progress line) of a practice trial, whose samples are not ``streamed`` on LSL."""
    from softnash_study.servo.trial import run_trial

    p, ui = protocol or s.p, s.ui
    stream = s.streams.trial(s.device, n_samples=p.trial.n_samples, trial=nxt.index, mode=nxt.mode,
                             seed=nxt.seed) if streamed else None
    label = label or f"trial {nxt.index}" + ("" if ui.blind else f" {nxt.mode}")
    with ui.trial_progress(p.trial.duration_s, label) as upd:
        outcome = run_trial(device=s.device, protocol=p, mode=mg, target=target, trial_index=nxt.index,
                            seed=nxt.seed, realtime=s.realtime, stop=s.stop,
                            on_progress=lambda k, e, f: upd(k * p.trial.dt, e * 1e3, f),
                            publish=None if s.display is None else s.display.publish, stream=stream)
    if outcome.error is not None:
        # a device error: zero force and release the device before anything else
        with contextlib.suppress(DeviceError):
            s.device.close()
    return outcome


def annotate(s: Session, rec: TrialRecord, mg, *, streamed: bool = True) -> TrialRecord:
    """The trial's LSL streams and the session's attributes of it."""
    if streamed:
        s.streams.finish_trial(rec)
    rec.attrs["device_backend"] = s.backend
    rec.attrs["device_serial"] = s.info.serial or ""
    rec.attrs.update(haptic.idle_attrs(s.device))
    rec.attrs["simulated"] = s.simulated
    rec.attrs["released_stylus_grows"] = bool(mg.release.grows)  # the worst case of `gains`
    rec.attrs["allow_active_modes"] = bool(s.p.safety.allow_active_modes)
    if s.display is not None:
        s.display.show_message("Trial complete" if rec.complete else "Trial stopped")
    return rec


def _stopped(s: Session, nxt, rec: TrialRecord, outcome, prepared) -> str:
    """Commit an incomplete trial; raise what stopped it, or return :data:`BACK_TO_MENU` after a
    force-off in an interactive session (the menu, then the same trial again)."""
    from softnash_study import storage

    reason = rec.attrs.get("abort_reason", "")
    save_trial(s.path, rec, events=[storage.Event(now_iso(), "abort", nxt.index, reason)], rescue_dir=s.rescue_dir,
               prepared=prepared)
    s.streams.marker("abort", trial=nxt.index, text=reason)
    s.ui.experimenter(f"trial {nxt.index} ({s.ui.mode(nxt.mode)}) stopped after {rec.n_samples} samples: {reason}; "
                      "saved as incomplete")
    if outcome.error is not None:
        raise DeviceError(f"{outcome.error} (forces zeroed, device closed, trial {nxt.index} saved "
                          "as incomplete; fix the device and run the same command to resume)")
    if s.stop.is_set():
        raise SessionInterrupted(f"interrupted during trial {nxt.index}: forces zeroed, trial saved "
                                 "as incomplete; run the same command to resume")
    if outcome.forces_off is not None and s.interactive:
        return BACK_TO_MENU
    raise TrialAborted(f"trial {nxt.index} aborted: {reason}; forces zeroed, trial saved as "
                       "incomplete; run the same command to resume")


def _report(s: Session, nxt, rec: TrialRecord) -> None:
    """The experimenter's line after a complete trial (only the loop timing when blind)."""
    timing = timing_text(rec.attrs)
    if s.ui.blind:
        s.ui.experimenter(f"trial {nxt.index} done; period p50/p99/max {timing}")
        return
    rms, conf = _metrics_line(rec)
    s.ui.experimenter(f"trial {nxt.index} {nxt.mode} done: RMS {rms:.2f} mm, conflict {conf:.3f} J; "
                      f"period p50/p99/max {timing}")


def run_scheduled_trial(s: Session, nxt) -> str:
    """Run trial ``nxt`` (a PlannedTrial) start to end: "done", or :data:`BACK_TO_MENU`;
    raises on a stop (see the runner)."""
    from softnash_study import storage

    mg, tuned = adaptive.trial_gains(s, nxt)  # a TUNE trial's tau is chosen here, from the file
    mg, target = prepare(s, nxt, mode_gains=mg)
    _approach(s, nxt, target)
    s.ensure_file()  # the file exists from the first trial's start
    if s.display is not None:
        s.display.show_tracking()
    s.stop.clear()
    # Ctrl-C sets the flag (as everywhere in the session): a second Ctrl-C cannot abort the
    # commit of the samples (the questionnaires, below, are interruptible and stay open for the resume).
    with sigint_to_flag(s.stop):
        outcome = servo(s, nxt, mg, target)
        # the samples are final: their chunks are filtered in background threads while the trial is reported
        prepared = storage.prepare_commit(s.path, outcome.record)
        rec = annotate(s, outcome.record, mg)
        if tuned is not None:
            rec.attrs.update(tuned.attrs(rec))  # the choice and the objective's metrics, in the trial's commit
        if not rec.complete:
            return _stopped(s, nxt, rec, outcome, prepared)
        _report(s, nxt, rec)
        qs = scripted(s, nxt.index, s.qnames) if s.answers is not None else None
        save_trial(s.path, rec, questionnaires=qs, rescue_dir=s.rescue_dir, prepared=prepared)
        state = s.state()
        if s.stop.is_set() and not (state.next_trial is None and not state.missing_questionnaires):
            # Ctrl-C after the last step or during the commit
            raise SessionInterrupted(f"interrupted after trial {nxt.index}: the trial is saved as complete"
                                     + ("" if s.answers is not None or not s.qnames else
                                        "; its questionnaires come first on resume")
                                     + "; run the same command to resume")
    if s.answers is None and s.qnames:
        s.ui.participant("\nPlease answer a few questions about the trial you just did.")
        ask_questionnaires(s, nxt.index, s.qnames)  # each committed when confirmed
    return "done"
