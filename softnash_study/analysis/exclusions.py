"""Which scheduled trials of a participant file are not in the analysis, and why.

:func:`trial_exclusions` lists, from what a participant file records (schedule,
``/trials``, ``/aborted`` and the event log), every trial that the trial table leaves
out or replaces:

* ``skipped``: the experimenter skipped it (the last skip/repeat event is a skip), with
  the reason typed at the skip;
* ``repeated``: a complete attempt retired by a repeat (the later attempt is analysed);
* ``incomplete``: an attempt that did not finish (aborted, or stopped by a fault), left
  out unless ``--include-incomplete`` (the last stored attempt is then analysed);
* ``unfinished``: scheduled but never run (the session ended before it);
* ``no questionnaire``: a complete trial whose questionnaire is missing or unfinished
  (its metrics are analysed, its questionnaire scores are missing cells).
"""

from __future__ import annotations

from typing import Any

KINDS = ("skipped", "repeated", "incomplete", "unfinished", "no questionnaire")


def _row(pid: str, index: int, mode: str, kind: str, reason: str) -> dict[str, Any]:
    return {"participant": pid, "trial": int(index), "mode": str(mode), "kind": kind, "reason": reason}


def trial_exclusions(pdata, *, include_incomplete: bool = False, questionnaires: tuple[str, ...] = ()) -> list[dict]:
    """The excluded or replaced trials of one participant (see the module docstring), in schedule order."""
    pid = str(pdata.participant)
    out: list[dict] = []
    stored = {t.trial_index: t for t in pdata.trials}
    last: dict[int, Any] = {}
    for ev in pdata.events:
        if ev.kind in ("skip", "repeat") and ev.trial_index is not None:
            last[int(ev.trial_index)] = ev
    for i, (mode, _seed) in enumerate(pdata.schedule, start=1):
        t = stored.get(i)
        for a in (x for x in pdata.aborted if x.trial_index == i):
            why = str(a.attrs.get("moved_reason", "")) or "earlier attempt"
            if a.complete:
                out.append(_row(pid, i, a.mode, "repeated", why))
            else:
                out.append(_row(pid, i, a.mode, "incomplete", f"earlier attempt did not finish ({why})"))
        if t is not None and not t.complete:
            what = "analysed (--include-incomplete)" if include_incomplete else "left out"
            out.append(_row(pid, i, t.mode, "incomplete", f"last attempt did not finish; {what}"))
        if t is None or not t.complete:
            ev = last.get(i)
            if ev is not None and ev.kind == "skip":
                out.append(_row(pid, i, mode, "skipped", str(ev.text) or "no reason given"))
            elif t is None:
                out.append(_row(pid, i, mode, "unfinished", "scheduled but not run"))
        elif t.complete:
            lack = [q for q in questionnaires if q not in t.questionnaires or not t.questionnaires[q].complete]
            if lack:
                out.append(_row(pid, i, t.mode, "no questionnaire", f"{', '.join(lack)} missing or unfinished"))
    return out


def summarise(rows: list[dict]) -> dict[str, int]:
    """Count per kind, in :data:`KINDS` order."""
    return {k: sum(1 for r in rows if r["kind"] == k) for k in KINDS if any(r["kind"] == k for r in rows)}
