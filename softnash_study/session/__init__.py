"""Participant sessions (``softnash run``): scheduled trials, questionnaires, commits and resume.

Modules::

    runner   run_session: one participant's session, trial by trial
    menu     the experimenter's menu between trials
    ui       the terminal (experimenter console, participant prompts, countdown, Ctrl-C)
    resume   the participant's file, the planned schedule, the checks on resume
"""

from softnash_study.session.resume import participant_path
from softnash_study.session.runner import SessionOptions, SessionResult, TrialSummary, run_session
from softnash_study.session.ui import SessionUI

__all__ = ["SessionOptions", "SessionResult", "SessionUI", "TrialSummary", "participant_path", "run_session"]
