"""The participant information form at the start of a new session (``participant_info:`` in the protocol).

Asked once, at the start of a new session, before the device is opened or anything is
written: at the terminal (the questionnaires' re-asking, :func:`~softnash_study.questionnaires.info.ask_info`), or
from ``--info FILE``.  Answers that the protocol does not admit (``eligible``) end the
session with the protocol's note and leave no file.  The answers are stored as the
attributes of ``/participant`` when the file is created.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from softnash_study.clock import now_iso
from softnash_study.errors import InputError
from softnash_study.session.ui import SessionUI, keyboard_interrupt

__all__ = ["NotEligible", "ask_participant_info", "participant_info"]


class NotEligible(InputError):
    """The participant's answers exclude them from the study (nothing was stored)."""


def participant_info(s, *, info_file: Optional[Path], new: bool):
    """The form's answers of a new session ``s`` as a :class:`~softnash_study.storage.ParticipantInfo`
    (stored when the file is created), or None without a form or on a resume.

    Scripted (``--answers``) sessions need ``--info``.  Raises :class:`NotEligible` for
    answers the protocol does not admit, ``InfoError`` for a bad ``--info`` file and
    ``InfoInterrupted`` (exit 130) for Ctrl-C or end of input at the terminal.
    """
    form = s.p.participant_info
    if form is None:
        if info_file is not None:
            raise InputError(f"--info: the protocol declares no participant_info form; leave out --info {info_file}")
        return None
    if not new:
        if info_file is not None:
            s.ui.experimenter(f"Warning: --info {info_file} ignored: the participant information was recorded when "
                              "the session started")
        return None
    return ask_participant_info(form, participant=s.pid, info_file=info_file, scripted=s.answers is not None, ui=s.ui)


def ask_participant_info(form, *, participant: str, info_file: Optional[Path], scripted: bool, ui: SessionUI):
    """The answers to ``form`` from ``info_file`` or the terminal, checked for eligibility."""
    from softnash_study.config.participant_info import ineligibility, ineligible_field
    from softnash_study.questionnaires.info import ask_info, load_info_file
    from softnash_study.storage import ParticipantInfo

    if info_file is not None:
        values, source = load_info_file(info_file, form), "file"
    elif scripted:
        raise InputError("--info: the protocol declares a participant information form "
                         f"({', '.join(f.name for f in form.fields)}); a scripted session (--answers) needs --info FILE")
    else:
        ui.participant("")
        ui.discard_typed_ahead()
        with keyboard_interrupt():
            values = ask_info(form, stdin=ui.inp, stdout=ui.out)
        source = "terminal"
    why = ineligibility(form, values)
    if why is not None:
        refusal = ineligible_field(form, values).refusal
        ui.participant("\nThank you for your time. " + (" ".join(refusal.split()) if refusal else
                                                          "You cannot take part in this study."))
        raise NotEligible(f"{participant} cannot take part: {why} Nothing was stored.")
    ui.experimenter(f"participant information of {participant} recorded ({source}); stored when the file is created")
    return ParticipantInfo(values=values, fields=[f.name for f in form.fields],
                           identifying=[f.name for f in form.fields if f.identifying], source=source,
                           recorded=now_iso())
