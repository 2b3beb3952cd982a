"""trial_exclusions on a participant record built by hand: every kind, in schedule order."""

from __future__ import annotations

from types import SimpleNamespace as NS

from softnash_study.analysis.exclusions import summarise, trial_exclusions
from softnash_study.storage import Event


def _trial(i, mode, *, complete=True, qs=("soas", "tlx"), attrs=None):
    return NS(trial_index=i, mode=mode, complete=complete, attrs=attrs or {},
              questionnaires={q: NS(complete=True) for q in qs})


def _pdata():
    schedule = [("CLASSIC", 1), ("NASH_1", 2), ("NASH_2", 3), ("NONE", 4), ("NASH_5", 5), ("NASH_8", 6)]
    trials = [_trial(1, "CLASSIC"), _trial(2, "NASH_1", qs=("soas",)), _trial(3, "NASH_2", complete=False)]
    aborted = [_trial(1, "CLASSIC", attrs={"moved_reason": "repeat: too fast"}),
               _trial(2, "NASH_1", complete=False, attrs={"moved_reason": "incomplete attempt, run again"})]
    events = [Event("2025-01-01T10:00:00+00:00", "skip", 4, "headache"),
              Event("2025-01-01T10:01:00+00:00", "skip", 5, "device fault"),
              Event("2025-01-01T10:02:00+00:00", "repeat", 5, "fault fixed")]  # a repeat after a skip: due again
    return NS(participant="P07", schedule=schedule, trials=trials, aborted=aborted, events=events)


def test_every_kind_of_exclusion_with_its_reason():
    rows = trial_exclusions(_pdata(), questionnaires=("soas", "tlx"))
    got = [(r["trial"], r["mode"], r["kind"], r["reason"]) for r in rows]
    assert got == [
        (1, "CLASSIC", "repeated", "repeat: too fast"),
        (2, "NASH_1", "incomplete", "earlier attempt did not finish (incomplete attempt, run again)"),
        (2, "NASH_1", "no questionnaire", "tlx missing or unfinished"),
        (3, "NASH_2", "incomplete", "last attempt did not finish; left out"),
        (4, "NONE", "skipped", "headache"),
        (5, "NASH_5", "unfinished", "scheduled but not run"),
        (6, "NASH_8", "unfinished", "scheduled but not run"),
    ]
    assert {r["participant"] for r in rows} == {"P07"}
    assert summarise(rows) == {"repeated": 1, "incomplete": 2, "no questionnaire": 1, "skipped": 1, "unfinished": 2}


def test_include_incomplete_says_the_attempt_is_analysed():
    rows = trial_exclusions(_pdata(), include_incomplete=True)
    assert ("incomplete", "last attempt did not finish; analysed (--include-incomplete)") in [
        (r["kind"], r["reason"]) for r in rows if r["trial"] == 3]
    assert not any(r["kind"] == "no questionnaire" for r in rows)  # no questionnaire names given
