"""Participant sessions (``softnash run``): scheduled trials, questionnaires, commits and resume.

Modules::

    runner     run_session: one participant's session in named steps (lock, plan, device, loop)
    context    Session: what the steps of a running session share; ensure_file
    trial_run  one scheduled trial (go-to-start, countdown, servo loop, commit, questionnaires)
    menu       the experimenter's menu between trials and after the last one
    opening    the participant window and the LSL streams; the refusal of active modes on hardware
    haptic     the device side: opening it, provenance, go-to-start, the live countdown, force-offs
    streaming  the session's Lab Streaming Layer (or nothing)
    ui         the terminal (experimenter console, participant prompts, countdown, Ctrl-C)
    resume     the participant's file and the checks on resume
    study      the study folder: schedules, data and pilot folders; the participant's plan
    saving     commits with a rescue file when one fails
    summary    the estimated length and the table of every trial in the file
    status     softnash status: where every participant of a data folder stands
"""

from softnash_study.session.resume import participant_path
from softnash_study.session.runner import SessionOptions, SessionResult, TrialSummary, run_session
from softnash_study.session.ui import SessionUI

__all__ = ["SessionOptions", "SessionResult", "SessionUI", "TrialSummary", "participant_path", "run_session"]
