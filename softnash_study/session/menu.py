"""The experimenter's menu between trials: start, repeat last, skip, note, pause, quit.

Every choice that changes the session is logged to the participant file's ``/events``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

from softnash_study.session.ui import SessionUI


def between_trials(ui: SessionUI, path: Path, nxt, last_done: Optional[int], total: int) -> str:
    """The experimenter's menu between trials. Returns 'start', 'again' (state changed) or 'quit'."""
    from softnash_study import storage

    while True:
        choice = ui.ask(f"next: trial {nxt.index}/{total} ({ui.mode(nxt.mode)}). [Enter] start, r repeat last, s skip, n note, "
                        "p pause, q quit: ").lower()
        if choice == "":
            return "start"
        if choice == "q":
            return "quit"
        if choice == "n":
            text = ui.ask("note: ")
            if text:
                ui.record_event(path, "note", nxt.index, text)
                ui.experimenter("note saved")
            continue
        if choice == "p":
            t0 = time.monotonic()
            ui.record_event(path, "pause", nxt.index)
            ui.ask("paused; [Enter] to resume: ")
            ui.record_event(path, "resume", nxt.index, f"paused {time.monotonic() - t0:.0f} s")
            continue
        if choice == "s":
            reason = ui.ask(f"reason for skipping trial {nxt.index} ({ui.mode(nxt.mode)}): ")
            if not reason:
                ui.experimenter("a skip needs a reason; not skipped")
                continue
            ui.record_event(path, "skip", nxt.index, reason)
            ui.experimenter(f"trial {nxt.index} skipped")
            return "again"
        if choice == "r":
            if last_done is None:
                ui.experimenter("no trial run in this session to repeat")
                continue
            reason = ui.ask(f"reason for repeating trial {last_done}: ") or "repeated by the experimenter"
            storage.retire_trial(path, last_done, reason=reason)
            if ui.streams is not None:
                ui.streams.marker("repeat", trial=last_done, text=reason)
            ui.experimenter(f"trial {last_done} will run again (the earlier data is kept under /aborted)")
            return "again"
        ui.experimenter(f"unknown choice {choice!r}")
