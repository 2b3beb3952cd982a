"""The session's terminal: the experimenter's console, the participant's prompts, the countdown, Ctrl-C handling.

Experimenter lines (with the mode name, unless blind) go to stderr; participant-facing
text (mode-blind) and questionnaires to stdout/stdin.  For the whole session Ctrl-C only
sets a flag (:func:`sigint_to_flag`); blocking terminal reads are interruptible
(:func:`keyboard_interrupt`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import time
from typing import TextIO

import numpy as np

from softnash_study.errors import SessionInterrupted


class SessionUI:
    """The experimenter's console and the participant's prompts (terminal).

    Experimenter lines (with the mode name) go to ``err``; participant-facing
    text (mode-blind) and questionnaires to ``out``/``inp``.
    """

    def __init__(self, *, inp: TextIO = sys.stdin, out: TextIO = sys.stdout, err: TextIO = sys.stderr,
                 interactive: bool = False, blind: bool = False):
        self.inp, self.out, self.err = inp, out, err
        self.interactive = interactive
        self.blind = blind
        self.streams = None  # the session's SessionStreams (LSL markers), set by the runner

    def record_event(self, path, kind: str, trial_index, text: str = "") -> None:
        """Log an experimenter event to the file's ``/events`` (and as an LSL marker when streaming)."""
        from softnash_study import storage
        from softnash_study.clock import now_iso

        storage.append_events(path, [storage.Event(now_iso(), kind, trial_index, text)])
        if self.streams is not None:
            self.streams.marker(kind, trial=trial_index, text=text)

    def mode(self, name: str) -> str:
        """A mode's name for the console: hidden in a double-blind session (the file records it)."""
        return "mode hidden" if self.blind else name

    def experimenter(self, text: str) -> None:
        print(f"[experimenter] {text}", file=self.err, flush=True)

    def participant(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def discard_typed_ahead(self) -> None:
        """Drop keys typed before now (during a trial or a countdown) on a terminal, so that
        they never answer a question that was not yet shown (``tcflush`` of its input)."""
        try:
            fd = self.inp.fileno()
        except (AttributeError, OSError, ValueError):
            return
        if not os.isatty(fd):
            return
        import termios

        with contextlib.suppress(termios.error, OSError):
            termios.tcflush(fd, termios.TCIFLUSH)

    def ask(self, prompt: str) -> str:
        """Read one line from the experimenter (interactive only); EOF ends the session."""
        print(prompt, end="", file=self.err, flush=True)
        try:
            with keyboard_interrupt():
                line = self.inp.readline()
        except KeyboardInterrupt:
            raise SessionInterrupted("interrupted at the experimenter's prompt (Ctrl-C); committed trials are safe, "
                                     "run the same command again to resume") from None
        if line == "":
            raise SessionInterrupted("end of input at the experimenter's prompt; committed trials are safe, "
                                     "run the same command again to resume")
        return line.strip()

    @contextlib.contextmanager
    def trial_progress(self, total_s: float, label: str):
        """Yields ``update(k_seconds, error_mm, force_N)``; a rich progress bar on a terminal, else silent."""
        if not getattr(self.err, "isatty", lambda: False)():
            yield lambda t, e, f: None
            return
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        console = Console(file=self.err)
        with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                      TimeElapsedColumn(), console=console, auto_refresh=False, transient=True) as prog:
            task = prog.add_task(label, total=total_s, info="")
            last = [0.0]

            def update(t: float, err_mm: float, force_N: float) -> None:
                now = time.monotonic()
                if now - last[0] >= 0.1:
                    last[0] = now
                    # blind: no live figure that would give the mode away
                    info = "" if self.blind else f"error {err_mm:5.1f} mm  force {force_N:4.1f} N"
                    prog.update(task, completed=t, info=info)
                    prog.refresh()

            yield update


#: the signals that end a session like Ctrl-C (a `kill`, a closed terminal): zero force, save, exit
STOP_SIGNALS = {signal.SIGINT: "interrupted by the experimenter (Ctrl-C)", signal.SIGTERM: "terminated (SIGTERM)",
                signal.SIGHUP: "the terminal closed (SIGHUP)"}


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(STOP_SIGNALS.get(signum, "signal"))


@contextlib.contextmanager
def keyboard_interrupt() -> "contextlib.AbstractContextManager[None]":
    """Inside: Ctrl-C (and SIGTERM, SIGHUP) raise KeyboardInterrupt again (for blocking terminal reads: the
    questionnaires and the experimenter's prompts); the session's handlers are restored after."""
    try:
        old = {sig: signal.signal(sig, signal.default_int_handler if sig == signal.SIGINT else _raise_interrupt)
               for sig in STOP_SIGNALS}
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def sigint_to_flag(stop) -> "contextlib.AbstractContextManager[None]":
    """Ctrl-C, SIGTERM and SIGHUP set ``stop`` instead of raising wherever the main thread is.

    A KeyboardInterrupt raised inside h5py (a commit, a read) or a device call surfaces
    as a SystemError or leaves the library in a bad state; the flag is checked at safe
    points instead: every servo step, the countdown, and between trials.  All three take
    the same path: zero force at the next servo step, the trial saved, exit.
    """
    try:
        old = {sig: signal.signal(sig, lambda s, f: stop.set(STOP_SIGNALS[s])) for sig in STOP_SIGNALS}
    except ValueError:  # not the main thread
        old = {}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def countdown(ui: SessionUI, display, seconds: float, stop, *, cursor=None, target=None) -> None:
    """Count down ``seconds`` at the terminal (and in the participant window), stopping early on Ctrl-C.

    ``cursor`` (optional): a callable returning the stylus position (or None) to show live in the
    window beside ``target`` during the countdown.
    """
    if seconds <= 0:
        return
    t_end = time.monotonic() + seconds
    shown = None
    while True:
        left = t_end - time.monotonic()
        if stop.is_set():
            return
        if left <= 0:
            break
        if display is not None:
            if cursor is not None:
                p = cursor()
                if p is not None and np.all(np.isfinite(p)):
                    display.publish(p, target, 0.0)
            display.show_countdown(left)
        whole = int(np.ceil(left))
        if whole != shown:
            ui.participant(f"  {whole} ...")
            shown = whole
        time.sleep(min(0.02 if cursor is not None else 0.05, left))
    ui.participant("  Go!")
