"""Breaks between measured trials (``breaks:`` in the protocol): rest screen, experimenter controls, log.

During a break of ``b`` seconds (:meth:`~softnash_study.config.procedure.Breaks.after_trial`):

- the participant window shows the rest screen (the protocol's ``breaks.message`` and
  a countdown), the participant's terminal one line;
- the experimenter's console shows the time left; in an interactive session
  ``Enter`` ends the break now and ``+`` (or ``+N``) extends it by ``breaks.extend_s``
  (or ``N``) seconds;
- the device is left alone: it stays in its state between trials, where the trial's
  fade-out (or the zero force of an early end) left it at zero force, and where the
  Omega.6's idle service keeps zero-force commands flowing for its watchdog.  The break
  never calls the device (a direct command would take it from that service);
- ``/events`` gets ``break_start`` (planned length) and ``break_end`` (length taken,
  extensions, how it ended), both against the trial just done;
- Ctrl-C ends the break at once (``break_end`` says "interrupted"); the caller stops
  the session at its next safe point.
"""

from __future__ import annotations

import io
import math
import select
import time
from dataclasses import dataclass
from typing import Callable, Optional

__all__ = ["BreakTaken", "break_after_trial", "take_break"]


@dataclass
class BreakTaken:
    """One break as taken; times in seconds, ``ended_by``: time, experimenter or interrupted."""

    after_trial: int
    planned_s: float
    length_s: float
    extended_s: float
    ended_by: str


def _poll_line(inp, timeout_s: float) -> Optional[str]:
    """A line typed within ``timeout_s`` (without its newline), or None; '' at end of input stays None."""
    try:
        fd = inp.fileno()
    except (AttributeError, io.UnsupportedOperation, ValueError):
        line = inp.readline()  # an in-memory stream: never blocks
        if line == "":
            time.sleep(timeout_s)
            return None
        return line.rstrip("\n")
    ready, _, _ = select.select([fd], [], [], timeout_s)
    if not ready:
        return None
    line = inp.readline()
    return None if line == "" else line.rstrip("\n")


def _clock_text(seconds: float) -> str:
    s = max(0, int(math.ceil(seconds - 1e-9)))
    return f"{s // 60}:{s % 60:02d}"


def _command(cmd: str, extend_s: float) -> tuple[bool, float, str]:
    """An experimenter's line during a break: (end now, seconds to add, message)."""
    if cmd == "":
        return True, 0.0, ""
    if cmd.startswith("+"):
        try:
            add = float(cmd[1:]) if cmd[1:].strip() else extend_s
        except ValueError:
            add = math.nan
        if math.isfinite(add) and add > 0:
            return False, add, ""
        return False, 0.0, f"{cmd!r}: + extends by {extend_s:g} s, +N by N seconds"
    return False, 0.0, f"{cmd!r}: [Enter] ends the break, + extends it"


def _show_left(ui, left: float, shown: Optional[str], tty: bool) -> str:
    """The time left on the experimenter's console: one line rewritten in place on a terminal,
    else a line every 10 s."""
    text = _clock_text(left)
    if text != shown and (tty or shown is None or int(math.ceil(left)) % 10 == 0):
        if tty:
            print(f"\r[experimenter] break: {text} left ", end="", file=ui.err, flush=True)
        else:
            ui.experimenter(f"break: {text} left")
    return text


def take_break(seconds: float, *, after_trial: int, ui, display, stop, message: str, extend_s: float,
               log: Callable[[str, str], None], clock: Callable[[], float] = time.monotonic) -> BreakTaken:
    """Take one break (see the module docstring); ``log(kind, text)`` appends an event."""
    log("break_start", f"planned {seconds:g} s")
    ui.experimenter(f"break of {seconds:g} s after trial {after_trial}"
                    + (f": [Enter] end now, + extend by {extend_s:g} s (+N: by N s)" if ui.interactive else ""))
    ui.participant(f"\n{message}")
    t0 = clock()
    end, extended, ended_by, shown = t0 + seconds, 0.0, "time", None
    tty = getattr(ui.err, "isatty", lambda: False)()
    while True:
        left = end - clock()
        if stop.is_set() or left <= 0:
            ended_by = "interrupted" if stop.is_set() else ended_by
            break
        if display is not None:
            display.show_rest(left, message)
        shown = _show_left(ui, left, shown, tty)
        if not ui.interactive:
            time.sleep(min(0.2, left))
            continue
        line = _poll_line(ui.inp, min(0.2, left))
        if line is None:
            continue
        stop_now, add, problem = _command(line.strip(), extend_s)
        if stop_now:
            ended_by = "experimenter"
            break
        if problem:
            ui.experimenter(problem)
        elif add:
            end, extended = end + add, extended + add
            ui.experimenter(f"break extended by {add:g} s ({_clock_text(end - clock())} left)")
        shown = None
    if tty:
        print(file=ui.err, flush=True)
    length = clock() - t0
    how = {"time": "", "experimenter": ", ended by the experimenter", "interrupted": ", interrupted (Ctrl-C)"}[ended_by]
    log("break_end", f"took {length:.1f} s of {seconds:g} s planned"
        + (f", extended by {extended:g} s" if extended else "") + how)
    ui.experimenter(f"break over after {length:.1f} s")
    if display is not None:
        display.show_message("The break is over.")
    return BreakTaken(after_trial, float(seconds), float(length), float(extended), ended_by)


def break_after_trial(s, *, done: int, total: int, after_trial: int) -> Optional[BreakTaken]:
    """The protocol's break after the ``done``-th measured trial of ``total`` (schedule position
    ``after_trial``) of session ``s`` (:class:`~softnash_study.session.context.Session`), logged in
    ``/events`` (and as LSL markers when streaming); None when there is none.

    Breaks are taken in interactive and real-time sessions (as the countdown); a scripted
    run as fast as possible has none.  ``s.device`` is never used.
    """
    b = s.p.breaks
    seconds = 0.0 if b is None else b.after_trial(done, total)
    if seconds <= 0 or not (s.realtime or s.interactive):
        return None

    def log(kind: str, text: str) -> None:
        s.ui.record_event(s.path, kind, after_trial, text)

    return take_break(seconds, after_trial=after_trial, ui=s.ui, display=s.display, stop=s.stop, message=b.message,
                      extend_s=b.extend_s, log=log)
