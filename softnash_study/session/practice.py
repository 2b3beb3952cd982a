"""The familiarization block of a session: practice trials before the first measured trial.

The paper: "Participants completed a short familiarization block before data collection."

Each practice trial of ``familiarization:`` runs through the same device briefing,
go-to-start, countdown, servo loop and safety layer as a measured trial
(:mod:`~softnash_study.session.trial_run`), with its own duration and seed, and is
committed to ``/practice/<NN>_<MODE>`` (:func:`~softnash_study.storage.commit_practice`,
one journaled commit as a trial's).  It asks no questionnaires unless the block says
``questionnaires: true``.  Its samples are not streamed on LSL; ``practice_start`` and
``practice_end`` markers are.

Resume: the block restarts at its first practice trial that is not complete (an
interrupted attempt is kept under ``/practice_aborted``).  ``--skip-familiarization``,
or ``s`` at the experimenter's practice menu, logs a ``skip_familiarization`` event and
the measured trials follow; a skipped block is not offered again.
"""

from __future__ import annotations

from softnash_study.clock import now_iso
from softnash_study.config.procedure import practice_protocol
from softnash_study.errors import AnswersError, DeviceError, SessionInterrupted, TrialAborted
from softnash_study.session.context import Session
from softnash_study.session.trial_run import annotate, bring_to_start, prepare, servo
from softnash_study.session.ui import keyboard_interrupt, sigint_to_flag

__all__ = ["familiarization", "practice_left", "skip_familiarization"]


def practice_left(s: Session):
    """The familiarization still to run (:class:`~softnash_study.storage.PracticeState`), None when
    the protocol has none or it is done (or skipped)."""
    from softnash_study import storage

    if s.p.familiarization is None:
        return None
    if not s.path.exists():
        plan = [storage.PracticeSlot(i, m, seed, d) for i, (m, seed, d) in enumerate(s.practice_plan(), start=1)]
        return storage.PracticeState(planned=plan, complete=[], skipped=False, next=plan[0])
    state = storage.practice_state(storage.read_participant(s.path))
    return None if state.done else state


def skip_familiarization(s: Session, state, *, reason: str) -> None:
    """Log ``skip_familiarization`` (with what was done of the block) in ``/events``."""
    s.ensure_file()
    done = f"{len(state.complete)} of {len(state.planned)} practice trials done"
    s.ui.record_event(s.path, "skip_familiarization", None, f"{reason} ({done})")


def _menu(s: Session, slot, state) -> str:
    """The experimenter's choice before a practice trial: 'start', 'skip' (the rest of the block) or 'quit'."""
    ui = s.ui
    while True:
        choice = ui.ask(f"next: practice trial {slot.index}/{len(state.planned)} ({ui.mode(slot.mode)}, "
                        f"{slot.duration_s:g} s). [Enter] start, s skip the familiarization, q quit: ").strip().lower()
        if choice in ("", "q"):
            return "start" if choice == "" else "quit"
        if choice == "s":
            reason = ui.ask("reason for skipping the familiarization: ")
            if not reason:
                ui.experimenter("a skip needs a reason; not skipped")
                continue
            skip_familiarization(s, state, reason=reason)
            ui.experimenter("familiarization skipped; the measured trials follow")
            return "skip"
        ui.experimenter(f"unknown choice {choice!r}")


def _scripted_answers(answers):
    """Scripted answers for a practice trial: the answers file's top-level lists."""
    from softnash_study.questionnaires import build_result

    missing = [q.name for q in answers.questionnaires if q.name not in answers.default]
    if missing:
        raise AnswersError(f"{answers.source}: the familiarization asks questionnaires: give top-level "
                           f"{', '.join(missing)} answers for its practice trials")
    return {q.name: build_result(q, answers.default[q.name], scripted=True, attrs={"answers_file": answers.source})
            for q in answers.questionnaires}


def _questionnaires(s: Session, key: str) -> None:
    """Ask (or script) the questionnaires after a practice trial, committed to ``/practice/<key>``."""
    from softnash_study import storage
    from softnash_study.questionnaires import QuestionnaireInterrupted, administer

    if s.answers is not None:
        storage.commit_practice_questionnaires(s.path, key, _scripted_answers(s.answers))
        return
    s.ui.participant("\nPlease answer a few questions about the practice trial you just did.")
    s.ui.discard_typed_ahead()
    for q in s.questionnaires:
        try:
            with keyboard_interrupt():
                res = administer(q, stdin=s.ui.inp, stdout=s.ui.out)
        except QuestionnaireInterrupted as exc:
            raise SessionInterrupted(f"{exc}; the practice trial is saved; run the same command to resume") from None
        storage.commit_practice_questionnaires(s.path, key, {q.name: res})


def _instruction(s: Session, text) -> None:
    if not text:
        return
    s.ui.participant("\n" + " ".join(text.split()))
    if s.display is not None:
        s.display.show_message(" ".join(text.split()))


def _stopped(s: Session, what: str, outcome) -> Exception:
    """The exception that ends the session after an incomplete practice trial."""
    if outcome.error is not None:
        return DeviceError(f"{outcome.error} (forces zeroed, device closed, {what} saved as incomplete; fix the "
                           "device and run the same command to resume)")
    if s.stop.is_set():
        return SessionInterrupted(f"interrupted during {what}: forces zeroed, practice trial saved as incomplete; "
                                  "run the same command to resume")
    reason = outcome.record.attrs.get("abort_reason", "")
    return TrialAborted(f"{what} aborted: {reason}; forces zeroed, practice trial saved as incomplete; run the "
                        "same command to resume")


def run_practice_trial(s: Session, slot, n_planned: int) -> None:
    """One practice trial: briefed, brought to start, counted down, run and committed to /practice.
    Raises what stopped an incomplete one, except a force-off in an interactive session (the
    menu comes next, then the same practice trial again)."""
    from softnash_study import storage
    from softnash_study.analysis.metrics import trial_metrics

    ui, what = s.ui, f"practice trial {slot.index}"
    p = practice_protocol(s.p, slot.duration_s)
    mg, target = prepare(s, slot, protocol=p)
    ui.experimenter(f"{what}/{n_planned}: {ui.mode(slot.mode)}, {slot.duration_s:g} s (seed {slot.seed})")
    ui.participant(f"\nPractice trial {slot.index} of {n_planned}. Keep the cursor on the target as closely as you "
                   f"can, moving naturally. It lasts {slot.duration_s:g} seconds; it is practice only.")
    _instruction(s, s.p.familiarization.trials[slot.index - 1].instruction)
    bring_to_start(s, target, index=slot.index, what=what, marker=False)
    s.ensure_file()
    if s.display is not None:
        s.display.show_tracking()
    s.stop.clear()
    s.streams.marker("practice_start", practice=slot.index, mode=slot.mode, seed=slot.seed)
    with sigint_to_flag(s.stop):  # a second Ctrl-C cannot abort the commit of the samples
        label = f"practice {slot.index}" + ("" if ui.blind else f" {slot.mode}")
        outcome = servo(s, slot, mg, target, protocol=p, label=label, streamed=False)
        prepared = storage.prepare_commit(s.path, outcome.record)  # as a trial's (trial_run)
        rec = annotate(s, outcome.record, mg, streamed=False)
        reason = rec.attrs.get("abort_reason", "")
        events = [] if rec.complete else [storage.Event(now_iso(), "abort", None, f"{what} ({slot.mode}): {reason}")]
        storage.commit_practice(s.path, rec, events=events, prepared=prepared)
    s.streams.marker("practice_end", practice=slot.index, complete=bool(rec.complete), reason=str(reason))
    if not rec.complete:
        ui.experimenter(f"{what} stopped after {rec.n_samples} samples: {reason}; saved as incomplete")
        if outcome.forces_off is not None and outcome.error is None and not s.stop.is_set() and s.interactive:
            return  # the practice menu, then the same practice trial again (as a trial after a force-off)
        raise _stopped(s, what, outcome)
    rms = trial_metrics(rec.samples, dt=1.0 / rec.sample_rate_hz).rms_mm if rec.n_samples else float("nan")
    ui.experimenter(f"{what} done" + ("" if ui.blind else f": RMS {rms:.2f} mm"))
    if s.p.familiarization.questionnaires and s.questionnaires:
        _questionnaires(s, rec.key)


def familiarization(s: Session, *, skip: bool) -> None:
    """Run what is left of the familiarization, or log that ``--skip-familiarization`` (``skip``) skipped it."""
    state = practice_left(s)
    if state is None:
        if skip and s.p.familiarization is None:
            s.ui.experimenter("Warning: --skip-familiarization: the protocol has no familiarization block")
        return
    if skip:
        skip_familiarization(s, state, reason="--skip-familiarization")
        s.ui.experimenter("familiarization skipped (--skip-familiarization; logged in /events)")
        return
    fam = s.p.familiarization
    s.ui.experimenter(f"familiarization: {len(state.planned) - len(state.complete)} of {len(state.planned)} practice "
                      "trials to run (stored under /practice, not analysed)")
    if fam.questionnaires and s.questionnaires and s.answers is not None:
        _scripted_answers(s.answers)  # checked before the first practice trial
    _instruction(s, fam.instruction)
    while state is not None:
        slot = state.next
        if s.stop.is_set():
            raise SessionInterrupted("interrupted during the familiarization (Ctrl-C); run the same command to resume")
        if s.interactive:
            action = _menu(s, slot, state)
            if action == "quit":
                raise SessionInterrupted("session paused by the experimenter during the familiarization; run the "
                                         "same command to resume")
            if action == "skip":
                return
        run_practice_trial(s, slot, len(state.planned))
        state = practice_left(s)
    s.ui.participant("\nThe practice is over. The measured trials follow.")
    if s.display is not None:
        s.display.show_message("The practice is over. The measured trials follow.")
