"""The familiarization block of a session: practice trials before the first measured trial.

The paper: "Participants completed a short familiarization block before data collection."

Each practice trial of ``familiarization:`` runs through the same device briefing,
countdown, servo loop and safety layer as a measured trial
(:func:`~softnash_study.session.ondevice.run_on_device`), with its own duration, and is
committed to ``/practice/<NN>_<MODE>`` (:func:`~softnash_study.storage.commit_practice`).
It asks no questionnaires unless the block says ``questionnaires: true``.

Resume: the block restarts at its first practice trial that is not complete (an
interrupted attempt is kept under ``/practice_aborted``).  ``--skip-familiarization``,
or ``s`` at the experimenter's practice menu, logs a ``skip_familiarization`` event and
the measured trials follow; a skipped block is not offered again.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from softnash_study.clock import now_iso
from softnash_study.config.procedure import practice_protocol
from softnash_study.errors import AnswersError, SessionInterrupted
from softnash_study.session.ondevice import TrialEnv, error_of, run_on_device
from softnash_study.session.ui import keyboard_interrupt

__all__ = ["run_familiarization", "skip_familiarization"]


def skip_familiarization(path: Path, state, *, reason: str) -> None:
    """Log ``skip_familiarization`` (with what was done of the block) in ``/events``."""
    from softnash_study import storage

    done = f"{len(state.complete)} of {len(state.planned)} practice trials done"
    storage.append_events(path, [storage.Event(now_iso(), "skip_familiarization", None, f"{reason} ({done})")])


def _practice_menu(env: TrialEnv, path: Path, slot, state) -> str:
    """The experimenter's choice before a practice trial: 'start', 'skip' (the rest of the block) or 'quit'."""
    ui = env.ui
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
            skip_familiarization(path, state, reason=reason)
            ui.experimenter("familiarization skipped; the measured trials follow")
            return "skip"
        ui.experimenter(f"unknown choice {choice!r}")


def _scripted_practice_answers(answers):
    """Scripted answers for a practice trial: the answers file's top-level lists."""
    from softnash_study.questionnaires import build_result

    missing = [q.name for q in answers.questionnaires if q.name not in answers.default]
    if missing:
        raise AnswersError(f"{answers.source}: the familiarization asks questionnaires: give top-level "
                           f"{', '.join(missing)} answers for its practice trials")
    return {q.name: build_result(q, answers.default[q.name], scripted=True, attrs={"answers_file": answers.source})
            for q in answers.questionnaires}


def _practice_questionnaires(env: TrialEnv, path: Path, key: str, questionnaires, answers) -> None:
    """Ask (or script) the questionnaires after a practice trial, committed to ``/practice/<key>``."""
    from softnash_study import storage
    from softnash_study.questionnaires import QuestionnaireInterrupted, administer

    if answers is not None:
        storage.commit_practice_questionnaires(path, key, _scripted_practice_answers(answers))
        return
    env.ui.participant("\nPlease answer a few questions about the practice trial you just did.")
    for q in questionnaires:
        try:
            with keyboard_interrupt():
                res = administer(q, stdin=env.ui.inp, stdout=env.ui.out)
        except QuestionnaireInterrupted as exc:
            raise SessionInterrupted(f"{exc}; the practice trial is saved; run the same command to resume") from None
        storage.commit_practice_questionnaires(path, key, {q.name: res})


def _rms_mm(rec) -> float:
    """RMS tracking error of a practice trial, mm (the console line; metrics as in analysis)."""
    from softnash_study.analysis.metrics import trial_metrics

    return float(trial_metrics(rec.samples, dt=1.0 / rec.sample_rate_hz).rms_mm) if rec.n_samples else float("nan")


def _instruction(env: TrialEnv, text: Optional[str]) -> None:
    if not text:
        return
    env.ui.participant("\n" + " ".join(text.split()))
    if env.display is not None:
        env.display.show_message(" ".join(text.split()))


def run_familiarization(env: TrialEnv, *, path: Path, interactive: bool, questionnaires, answers) -> None:
    """Run the practice trials still to do (see the module docstring)."""
    from softnash_study import storage

    fam = env.protocol.familiarization
    state = storage.practice_state(storage.read_participant(path))
    if state.done:
        return
    ui = env.ui
    ui.experimenter(f"familiarization: {len(state.planned) - len(state.complete)} of {len(state.planned)} practice "
                    "trials to run (stored under /practice, not analysed)")
    _instruction(env, fam.instruction)
    asks = fam.questionnaires and bool(questionnaires)
    if asks and answers is not None:
        _scripted_practice_answers(answers)  # checked before the first practice trial
    for slot in state.planned:
        if slot.index in state.complete:
            continue
        if env.stop.is_set():
            raise SessionInterrupted("interrupted during the familiarization (Ctrl-C); run the same command to resume")
        if interactive:
            action = _practice_menu(env, path, slot, state)
            if action == "quit":
                raise SessionInterrupted("session paused by the experimenter during the familiarization; run the "
                                         "same command to resume")
            if action == "skip":
                return
        what = f"practice trial {slot.index}"
        ui.experimenter(f"{what}/{len(state.planned)}: {ui.mode(slot.mode)}, {slot.duration_s:g} s (seed {slot.seed})")
        ui.participant(f"\nPractice trial {slot.index} of {len(state.planned)}. Keep the cursor on the target as closely "
                       f"as you can, moving naturally. It lasts {slot.duration_s:g} seconds; it is practice only.")
        _instruction(env, fam.trials[slot.index - 1].instruction)
        outcome = run_on_device(env, protocol=practice_protocol(env.protocol, slot.duration_s), mode=slot.mode,
                                index=slot.index, seed=slot.seed, label=f"practice {slot.index} {ui.mode(slot.mode)}",
                                where=what)
        rec = outcome.record
        storage.commit_practice(path, rec)
        if env.display is not None:
            env.display.show_message("Practice trial complete" if rec.complete else "Practice trial stopped")
        if not rec.complete:
            reason = rec.attrs.get("abort_reason", "")
            storage.append_events(path, [storage.Event(now_iso(), "abort", None, f"{what} ({slot.mode}): {reason}")])
            ui.experimenter(f"{what} stopped after {rec.n_samples} samples: {reason}; saved as incomplete")
            raise error_of(outcome, what, env.stop)
        ui.experimenter(f"{what} done: RMS {_rms_mm(rec):.2f} mm")
        if asks:
            _practice_questionnaires(env, path, rec.key, questionnaires, answers)
    ui.participant("\nThe practice is over. The measured trials follow.")
