"""One scheduled trial of a session: instructions, countdown, the servo loop, the commit
(or a rescue file), then the questionnaires; and the questionnaires left open by an
interrupted run.

In a blind session no console line names the mode or shows a figure that would give
it away (live force, conflict energy, tracking error).
"""

from __future__ import annotations

import contextlib
from typing import Optional

from softnash_study.clock import now_iso
from softnash_study.errors import DeviceError, SessionInterrupted, TrialAborted
from softnash_study.records import QuestionnaireResult, TrialRecord
from softnash_study.session.context import Session
from softnash_study.session.saving import save_answers, save_trial
from softnash_study.session.summary import TrialSummary, timing_text
from softnash_study.session.ui import countdown, keyboard_interrupt, sigint_to_flag


def preload() -> None:
    """Import the trial's heavy modules (targets, servo loop, simulator) before the device
    opens, so that nothing slow happens between "device: ..." and the first trial."""
    import softnash_study.analysis.metrics  # noqa: F401
    import softnash_study.config.targets  # noqa: F401
    import softnash_study.servo.trial  # noqa: F401
    import softnash_study.simulator.participant  # noqa: F401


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


def ask_questionnaires(s: Session, index: int, names: list[str]) -> dict[str, QuestionnaireResult]:
    """Ask at the terminal, committing each questionnaire as soon as it is confirmed, so
    that an interruption in the second one keeps the answers of the first.  Keys typed
    before the first question (during the trial or the countdown) are discarded."""
    from softnash_study.questionnaires import QuestionnaireInterrupted
    from softnash_study.questionnaires import administer as ask_q

    out: dict[str, QuestionnaireResult] = {}
    s.ui.discard_typed_ahead()
    for q in s.questionnaires:
        if q.name in names:
            try:
                with keyboard_interrupt():
                    out[q.name] = ask_q(q, stdin=s.ui.inp, stdout=s.ui.out)
            except QuestionnaireInterrupted as exc:
                _log_interruption(s, index, exc)
                raise SessionInterrupted(f"{exc}; trial {index} is saved and its open questionnaires are "
                                         "asked first when you run the same command again") from None
            save_answers(s.path, index, s.key(index), {q.name: out[q.name]}, rescue_dir=s.rescue_dir)
    return out


def scripted(s: Session, index: int, names: list[str]) -> dict[str, QuestionnaireResult]:
    answers = s.answers.for_trial(index)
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


def _prepare(s: Session, nxt):
    from softnash_study.config.targets import generate_target
    from softnash_study.devices.sim import chunk_length
    from softnash_study.simulator.batch import TrialContext
    from softnash_study.simulator.participant import prepare_operator_trial

    p = s.p
    mg = s.gains.mode(nxt.mode)
    n = p.trial.n_samples
    target = generate_target(target=p.target, workspace=p.safety.workspace, n_samples=n, dt=p.trial.dt, seed=nxt.seed)
    op = None if s.params is None else prepare_operator_trial(protocol=p, params=s.params, mode=mg, target=target,
                                                              trial_seed=nxt.seed)
    # every backend is briefed (the Omega.6 re-enables forces dropped by its watchdog between trials)
    s.device.prepare_trial(TrialContext(operator=op, target=target.position, n_samples=n, chunk=chunk_length(p)))
    return mg, target


def _servo(s: Session, nxt, mg, target):
    """The servo loop; Ctrl-C only sets the flag (zero force at the next step)."""
    from softnash_study.servo.trial import run_trial

    p, ui = s.p, s.ui
    label = f"trial {nxt.index}" if ui.blind else f"trial {nxt.index} {nxt.mode}"
    with ui.trial_progress(p.trial.duration_s, label) as upd:
        outcome = run_trial(device=s.device, protocol=p, mode=mg, target=target, trial_index=nxt.index,
                            seed=nxt.seed, realtime=s.realtime, stop=s.stop,
                            on_progress=lambda k, e, f: upd(k * p.trial.dt, e * 1e3, f),
                            publish=None if s.display is None else s.display.publish)
    if outcome.error is not None:
        # a device error: zero force and release the device before anything else
        with contextlib.suppress(DeviceError):
            s.device.close()
    return outcome


def _stopped(s: Session, nxt, rec: TrialRecord, error) -> None:
    """Commit an incomplete trial and raise what stopped it."""
    from softnash_study import storage

    reason = rec.attrs.get("abort_reason", "")
    save_trial(s.path, rec, events=[storage.Event(now_iso(), "abort", nxt.index, reason)], rescue_dir=s.rescue_dir)
    s.ui.experimenter(f"trial {nxt.index} {s.ui.mode(nxt.mode)} stopped after {rec.n_samples} samples: {reason}; "
                      "saved as incomplete")
    if error is not None:
        raise DeviceError(f"{error} (forces zeroed, device closed, trial {nxt.index} saved "
                          "as incomplete; fix the device and run the same command to resume)")
    if s.stop.is_set():
        raise SessionInterrupted(f"interrupted during trial {nxt.index}: forces zeroed, trial saved "
                                 "as incomplete; run the same command to resume")
    raise TrialAborted(f"trial {nxt.index} aborted: {reason}; forces zeroed, trial saved as "
                       "incomplete; run the same command to resume")


def run_scheduled_trial(s: Session, nxt) -> Optional[TrialSummary]:
    """Run trial ``nxt`` (a PlannedTrial) start to end; raises on a stop (see the runner)."""
    p, ui = s.p, s.ui
    mg, target = _prepare(s, nxt)
    ui.experimenter(f"trial {nxt.index}/{len(s.planned)}: {'mode hidden' if ui.blind else 'mode ' + nxt.mode} "
                    f"(seed {nxt.seed})")
    ui.participant(f"\nTrial {nxt.index} of {len(s.planned)}. Keep the cursor on the target as closely as you "
                   f"can, moving naturally. It lasts {p.trial.duration_s:g} seconds.")
    countdown(ui, s.display, p.trial.countdown_s if s.realtime or s.interactive else 0.0, s.stop)
    if s.stop.is_set():
        raise SessionInterrupted(f"interrupted before trial {nxt.index} (nothing of it was recorded) (Ctrl-C); "
                                 "committed trials are safe, run the same command again to resume")
    s.ensure_file()  # the file exists from the first trial's start
    if s.display is not None:
        s.display.show_tracking()
    s.stop.clear()
    # Ctrl-C sets the flag (as everywhere in the session): a second Ctrl-C cannot abort the
    # commit of the samples (the questionnaires, below, are interruptible and stay open for the resume).
    with sigint_to_flag(s.stop):
        outcome = _servo(s, nxt, mg, target)
        rec = outcome.record
        rec.attrs["device_backend"] = s.backend
        rec.attrs["simulated"] = s.simulated
        rec.attrs["released_stylus_grows"] = bool(mg.release.grows)  # the worst case of `gains`
        rec.attrs["allow_active_modes"] = bool(p.safety.allow_active_modes)
        if s.display is not None:
            s.display.show_message("Trial complete" if rec.complete else "Trial stopped")
        if not rec.complete:
            _stopped(s, nxt, rec, outcome.error)
        rms, conf = _metrics_line(rec)
        timing = timing_text(rec.attrs)
        ui.experimenter(f"trial {nxt.index} done; period p50/p99/max {timing}" if ui.blind else
                        f"trial {nxt.index} {nxt.mode} done: RMS {rms:.2f} mm, conflict {conf:.3f} J; "
                        f"period p50/p99/max {timing}")
        qs = scripted(s, nxt.index, s.qnames) if s.answers is not None else None
        save_trial(s.path, rec, questionnaires=qs, rescue_dir=s.rescue_dir)
        state = s.state()
        if s.stop.is_set() and not (state.next_trial is None and not state.missing_questionnaires):
            # Ctrl-C after the last step or during the commit
            raise SessionInterrupted(f"interrupted after trial {nxt.index}: the trial is saved as complete"
                                     + ("" if s.answers is not None or not s.qnames else
                                        "; its questionnaires come first on resume")
                                     + "; run the same command to resume")
    if s.answers is None and s.qnames:
        ui.participant("\nPlease answer a few questions about the trial you just did.")
        ask_questionnaires(s, nxt.index, s.qnames)  # each committed when confirmed
    return TrialSummary(nxt.index, nxt.mode, True, rms, conf, timing)
