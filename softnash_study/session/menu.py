"""The experimenter's menu between trials, and the question after the last one.

Between trials::

    next: trial 2/8 (NASH_1). [Enter] start, r N repeat trial N, s skip, u N undo skip, n note, p pause, q quit:

``r N`` repeats any stored trial (also one of an earlier run of the command), ``r``
alone the last one stored; ``s`` skips the next trial (``s N`` another one still
due); ``u N`` undoes a skip.  Each says what will happen and asks ``[y/N]``; only
``y`` does it.  When no trial is left the session asks "repeat any trial? [N/Enter
to finish]" before it is marked finished (a ``finish`` event).  Every change is an
event in the participant's ``/events`` (and an LSL marker when streaming): ``repeat``,
``skip``, ``unskip``, ``note``, ``pause``/``resume``; closing the session logs ``finish``.

``ensure_file()`` is called before anything is written: the participant file is
created only when something has to be stored.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Callable, Optional

from softnash_study.session import adaptive
from softnash_study.session.ui import SessionUI

MENU = "[Enter] start, r N repeat trial N, s skip, u N undo skip, n note, p pause, q quit: "
END_PROMPT = "repeat any trial? [N/Enter to finish]: "
_CHOICE = re.compile(r"^(?P<key>[a-z])\s*(?P<n>\d+)?$")


def _state(path: Path, qnames: list[str]):
    from softnash_study import storage

    return storage.session_state(path, questionnaire_names=qnames) if path.exists() else None


def _confirm(ui: SessionUI, what: str) -> bool:
    return ui.ask(f"{what}. Go ahead? [y/N]: ").strip().lower() in ("y", "yes")


def repeat(ui: SessionUI, path: Path, planned: list[tuple[str, int]], qnames: list[str], n: Optional[int]) -> bool:
    """``r N``: move trial N's stored data to /aborted so that it runs again next. True if done."""
    from softnash_study import storage

    st = _state(path, qnames)
    if n is None:
        n = max(st.complete) if st and st.complete else None
    data = storage.read_participant(path)
    if n is None or not 1 <= n <= len(planned) or data.trial(n) is None:
        ui.experimenter(f"nothing to repeat: trial {n} is not stored" if n else "no trial stored yet to repeat")
        return False
    refusal = adaptive.menu_refusal(path, planned, n, "repeat")
    if refusal:
        ui.experimenter(refusal)
        return False
    reason = ui.ask(f"reason for repeating trial {n}: ") or "repeated by the experimenter"
    key = f"{n:02d}_{planned[n - 1][0]}"
    earlier = [int(m.group("k")) for m in (storage.ABORTED_NAME.match(a.group.rsplit("/", 1)[-1]) for a in data.aborted)
               if m and m.group("key") == key]
    where = "/aborted" if ui.blind else f"/aborted/{key}_a{max(earlier, default=0) + 1}"  # the key names the mode
    if not _confirm(ui, f"repeat trial {n} ({ui.mode(planned[n - 1][0])}): its samples and answers move to "
                        f"{where} and it runs again next"):
        ui.experimenter("not repeated")
        return False
    storage.retire_trial(path, n, reason=reason)  # logs the repeat event
    if ui.streams is not None:
        ui.streams.marker("repeat", trial=n, text=reason)
    ui.experimenter(f"trial {n} will run again (the earlier data is kept under /aborted)")
    return True


def skip(ui: SessionUI, path: Path, planned, qnames, n: int, ensure_file: Callable[[], None]) -> bool:
    """``s`` / ``s N``: skip a trial still due (a reason is required)."""
    st = _state(path, qnames)
    if st is not None and (n in st.complete or n in st.skipped) or not 1 <= n <= len(planned):
        ui.experimenter(f"trial {n} cannot be skipped (complete, skipped already, or not in the schedule)")
        return False
    reason = ui.ask(f"reason for skipping trial {n} ({ui.mode(planned[n - 1][0])}): ")
    if not reason:
        ui.experimenter("a skip needs a reason; not skipped")
        return False
    if not _confirm(ui, f"skip trial {n}: it is not run (u {n} undoes this)"):
        ui.experimenter("not skipped")
        return False
    ensure_file()
    ui.record_event(path, "skip", n, reason)
    ui.experimenter(f"trial {n} skipped")
    return True


def unskip(ui: SessionUI, path: Path, planned, qnames, n: Optional[int]) -> bool:
    """``u N``: undo the skip of trial N; it becomes due again."""
    st = _state(path, qnames)
    if st is None or n is None or n not in st.skipped:
        ui.experimenter(f"trial {n} is not skipped" if n else "u needs a trial number (u N)")
        return False
    refusal = adaptive.menu_refusal(path, planned, n, "unskip")
    if refusal:
        ui.experimenter(refusal)
        return False
    if not _confirm(ui, f"undo the skip of trial {n} ({ui.mode(planned[n - 1][0])}): it runs again in schedule order"):
        ui.experimenter("skip kept")
        return False
    ui.record_event(path, "unskip", n, "skip undone by the experimenter")
    ui.experimenter(f"trial {n} is due again")
    return True


def between_trials(ui: SessionUI, path: Path, nxt, planned: list[tuple[str, int]], qnames: list[str],
                   ensure_file: Callable[[], None]) -> str:
    """The menu before trial ``nxt``. Returns 'start', 'again' (the plan changed) or 'quit'."""
    total = len(planned)
    while True:
        ui.discard_typed_ahead()
        raw = ui.ask(f"next: trial {nxt.index}/{total} ({ui.mode(nxt.mode)}). {MENU}").strip().lower()
        if raw == "":
            return "start"
        m = _CHOICE.match(raw)
        key, n = (m.group("key"), int(m.group("n")) if m.group("n") else None) if m else (raw, None)
        if key == "q":
            return "quit"
        if key == "n":
            text = ui.ask("note: ")
            if text:
                ensure_file()
                ui.record_event(path, "note", nxt.index, text)
                ui.experimenter("note saved")
        elif key == "p":
            ensure_file()
            t0 = time.monotonic()
            ui.record_event(path, "pause", nxt.index, "")
            ui.ask("paused; [Enter] to resume: ")
            ui.record_event(path, "resume", nxt.index, f"paused {time.monotonic() - t0:.0f} s")
        elif key == "s" and skip(ui, path, planned, qnames, n or nxt.index, ensure_file):
            return "again"
        elif key == "u" and unskip(ui, path, planned, qnames, n):
            return "again"
        elif key == "r" and path.exists() and repeat(ui, path, planned, qnames, n):
            return "again"
        elif key == "r" and not path.exists():
            ui.experimenter("no trial stored yet to repeat")
        elif key not in ("n", "s", "p", "u", "r"):
            ui.experimenter(f"unknown choice {raw!r}")


def after_last_trial(ui: SessionUI, path: Path, planned, qnames) -> str:
    """All trials done: 'again' after a repeat (or an undone skip), 'finish' on Enter."""
    while True:
        ui.discard_typed_ahead()
        st = _state(path, qnames)
        if st is not None and st.skipped:
            ui.experimenter(f"skipped: {', '.join(map(str, st.skipped))} (u N undoes a skip)")
        raw = ui.ask(END_PROMPT).strip().lower()
        if raw == "":
            return "finish"
        m = _CHOICE.match(raw) or re.match(r"^(?P<key>)(?P<n>\d+)$", raw)
        if m is None or not m.group("n"):
            ui.experimenter(f"enter a trial number (1-{len(planned)}), u N, or Enter to finish; got {raw!r}")
            continue
        n = int(m.group("n"))
        if m.group("key") == "u":
            if unskip(ui, path, planned, qnames, n):
                return "again"
        elif repeat(ui, path, planned, qnames, n):
            return "again"
