"""The planned length of one participant's session: ``softnash validate`` (the whole session) and
``softnash run`` (what is left of it, at its start and with ``--dry-run``).

    T = T_info + T_fam + T_trials + T_q + T_breaks

    T_info   = n_fields * info_field_s                       (the information form, estimated)
    T_fam    = sum over practice trials j of (countdown_s + d_j)
               + [familiarization.questionnaires] * n_practice * t_q
    T_trials = n * (countdown_s + duration_s)
    T_q      = n * t_q,  t_q = sum over questionnaires of (items * item_s + confirm_s)   (estimated;
               ``run`` uses the mean answering times already in the participant's file)
    T_breaks = sum_{k=1..n} b(k)                              (config.procedure.Breaks.after_trial)

Questionnaire and form times are estimates (:data:`ITEM_S`, :data:`CONFIRM_S`,
:data:`INFO_FIELD_S`); the rest follows from the protocol's settings.  Time spent at
the experimenter's menu, on device preparation and on repeated trials is not counted.  A
scripted run as fast as possible (not ``paced``) has no countdowns and no breaks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Optional

from softnash_study.errors import InputError

__all__ = ["CONFIRM_S", "INFO_FIELD_S", "ITEM_S", "SessionDuration", "format_duration", "procedure_lines",
           "questionnaire_time_s", "session_duration"]

#: estimated time to answer one questionnaire item at the terminal, s
ITEM_S = 6.0
#: estimated time to read the summary and confirm one questionnaire, s
CONFIRM_S = 5.0
#: estimated time for one field of the participant information form, s
INFO_FIELD_S = 8.0


@dataclass(frozen=True)
class SessionDuration:
    """The parts of a planned session, seconds; ``total_s`` their sum."""

    info_s: float
    familiarization_s: float
    trials_s: float
    questionnaires_s: float
    breaks_s: float
    n_trials: int
    n_practice: int

    @property
    def total_s(self) -> float:
        return self.info_s + self.familiarization_s + self.trials_s + self.questionnaires_s + self.breaks_s

    def lines(self) -> list[str]:
        """One line per part and the total, for ``validate`` and ``run --dry-run``."""
        rows = [("participant information (estimated)", self.info_s),
                (f"familiarization ({self.n_practice} practice trial{'s' if self.n_practice != 1 else ''})",
                 self.familiarization_s),
                (f"trials ({self.n_trials} x countdown + trial)", self.trials_s),
                ("questionnaires (estimated)", self.questionnaires_s),
                ("breaks", self.breaks_s)]
        out = [f"  {name:<44} {format_duration(s):>11}" for name, s in rows if s > 0 or name.startswith("trials")]
        out.append(f"  {'total':<44} {format_duration(self.total_s):>11}")
        return out


def format_duration(seconds: float) -> str:
    """``1 h 05 min``, ``12 min 30 s``, ``45 s``."""
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    if h:
        return f"{h} h {m:02d} min"
    if m:
        return f"{m} min {sec:02d} s"
    return f"{sec} s"


def questionnaire_time_s(questionnaire_items: Mapping[str, int]) -> float:
    """t_q: the estimated time of one round of questionnaires, s."""
    return float(sum(n * ITEM_S + CONFIRM_S for n in questionnaire_items.values()))


def session_duration(protocol, *, n_trials: Optional[int] = None, questionnaire_items: Optional[Mapping[str, int]] = None,
                     questionnaire_s: Optional[float] = None, familiarization: bool = True, info: bool = True,
                     paced: bool = True) -> SessionDuration:
    """The planned length of a session of ``protocol`` (see the module docstring).

    ``n_trials`` defaults to one trial per mode (an adaptive protocol: its tuning and comparison trials).  ``t_q`` is ``questionnaire_s`` when given
    (``run`` passes the answering times already in the participant's file), else estimated
    from ``questionnaire_items``, each questionnaire's number of items.
    ``familiarization=False`` (``--skip-familiarization``, or a resume past it) and
    ``info=False`` (a resume, or a scripted form) leave those parts out; ``paced=False``
    (a scripted run as fast as possible) has no countdowns and no breaks.
    """
    p = protocol
    if n_trials is None and getattr(p, "tuning", None) is not None:  # adaptive: the tuning and comparison trials
        from softnash_study.config.tuning import adaptive_order

        n_trials = len(adaptive_order(p.tuning, 0))
    n = len(p.modes) if n_trials is None else int(n_trials)
    if questionnaire_s is None and questionnaire_items is None:
        raise InputError("session_duration needs questionnaire_items or questionnaire_s")
    t_q = float(questionnaire_s) if questionnaire_s is not None else questionnaire_time_s(questionnaire_items)
    countdown = p.trial.countdown_s if paced else 0.0
    fam = getattr(p, "familiarization", None) if familiarization else None
    fam_s = 0.0
    n_practice = 0
    if fam is not None:
        n_practice = len(fam.trials)
        fam_s = sum(countdown + t.duration_s for t in fam.trials) + (n_practice * t_q if fam.questionnaires else 0.0)
    form = getattr(p, "participant_info", None) if info else None
    breaks = getattr(p, "breaks", None) if paced else None
    return SessionDuration(
        info_s=0.0 if form is None else len(form.fields) * INFO_FIELD_S,
        familiarization_s=float(fam_s),
        trials_s=float(n * (countdown + p.trial.duration_s)),
        questionnaires_s=float(n * t_q),
        breaks_s=0.0 if breaks is None else breaks.total_s(n),
        n_trials=n, n_practice=n_practice)


def procedure_lines(protocol) -> list[str]:
    """The procedure around the trials in words (``softnash validate``): familiarization, breaks, form."""
    p = protocol
    out = []
    fam = getattr(p, "familiarization", None)
    if fam is not None:
        trials = ", ".join(f"{'first scheduled mode' if t.mode == 'first_scheduled' else t.mode} {t.duration_s:g} s"
                           for t in fam.trials)
        asks = "; with questionnaires" if fam.questionnaires else ""
        out.append(f"  practice       {len(fam.trials)} trial{'s' if len(fam.trials) != 1 else ''}: "
                   f"{trials}{asks}")
    b = getattr(p, "breaks", None)
    if b is not None:
        text = f"{b.after_each_trial_s:g} s after each trial"
        if b.every_n_trials is not None:
            text += f", {max(b.duration_s, b.after_each_trial_s):g} s after every {b.every_n_trials} trials"
        out.append(f"  breaks         {text}")
    form = getattr(p, "participant_info", None)
    if form is not None:
        admits = [f"{f.name} {'/'.join(str(e).lower() for e in f.eligible)}" for f in form.fields if f.eligible]
        out.append(f"  participant    {len(form.fields)} field{'s' if len(form.fields) != 1 else ''} "
                   f"({', '.join(f.name for f in form.fields)})" + (f"; admits only {', '.join(admits)}" if admits else ""))
    return out
