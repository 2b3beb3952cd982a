"""The participant window in its own process, and the client the servo side holds.

:meth:`DisplayClient.start` creates the two shared-memory feeds
(:mod:`softnash_study.display.feed`), spawns the display process
(``multiprocessing`` *spawn* context, :func:`~softnash_study.display.window.display_main`)
and waits for it to open its window.  The display process then loops at the display rate (60 Hz by default, deadline-paced):
handle input events, read the latest consistent state, draw it
(:func:`~softnash_study.display.render.render_frame`), flip, report its status.
It runs at a lower scheduling priority (``nice +5``) than the servo loop, off the
CPU the servo loop pins itself to (the highest one, see
:func:`softnash_study.servo.pacer.realtime_section`) when there are several, and ignores
SIGINT (the parent handles Ctrl-C and closes it).  It exits when told to, when the
phase becomes ``CLOSING``, or when the parent's end of the control pipe closes.

The servo loop only ever calls :meth:`DisplayClient.publish` (a seqlock write into
shared memory); nothing on the servo side waits for the display.
"""

from __future__ import annotations

import importlib.util
import math
import multiprocessing as mp
import os
import sys
import threading
import weakref
from pathlib import Path
from typing import Optional

import numpy as np

from softnash_study.display.feed import DisplayFeed, DisplayStatus, InputFeed, Phase, PointerState
from softnash_study.display.projection import Camera
from softnash_study.display.window import display_main
from softnash_study.errors import InputError, SoftNashError, StorageError

DEFAULT_SIZE = (1024, 768)
DEFAULT_FPS = 60.0
_HEADLESS_DRIVERS = {"dummy", "offscreen"}


class DisplayUnavailable(SoftNashError, OSError):
    """No screen to show the participant window on, or SDL could not open one."""

    exit_code = 4


def display_available() -> tuple[bool, str]:
    """Whether a participant window can be opened here, and why (not).

    ``SDL_VIDEODRIVER=dummy`` (or ``offscreen``) counts as available (rendering
    headless).  On Linux/BSD a screen needs ``DISPLAY`` (X11) or ``WAYLAND_DISPLAY``;
    macOS and Windows are assumed to have one.  pygame must be installed.
    """
    if importlib.util.find_spec("pygame") is None:
        return False, "pygame is not installed (pip install 'softnash-study[display]')"
    driver = os.environ.get("SDL_VIDEODRIVER", "").strip().lower()
    if driver in _HEADLESS_DRIVERS:
        return True, f"SDL_VIDEODRIVER={driver}: rendering headless (no window is shown)"
    if sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")):
        x11, wl = os.environ.get("DISPLAY"), os.environ.get("WAYLAND_DISPLAY")
        if driver == "x11" and not x11:
            return False, "no screen: SDL_VIDEODRIVER=x11 but DISPLAY is not set"
        if driver == "wayland" and not wl:
            return False, "no screen: SDL_VIDEODRIVER=wayland but WAYLAND_DISPLAY is not set"
        if not (x11 or wl or driver):
            return False, ("no screen: neither DISPLAY nor WAYLAND_DISPLAY is set "
                           "(set SDL_VIDEODRIVER=dummy to render headless)")
        return True, f"screen {x11 or wl or driver}"
    return True, f"{sys.platform} desktop"


def is_headless() -> bool:
    """True when SDL renders without a screen (``SDL_VIDEODRIVER=dummy`` or ``offscreen``)."""
    return os.environ.get("SDL_VIDEODRIVER", "").strip().lower() in _HEADLESS_DRIVERS


def _check_vec3(value, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected 3 numbers, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: must be finite, got {arr.tolist()}")
    return arr


class DisplayClient:
    """The servo side's handle on the participant window (see :meth:`start`).

    ``publish`` may be called from the servo thread at every step; the ``show_*``
    calls from one other thread (or the same).  Use as a context manager or call
    :meth:`close` (idempotent).
    """

    def __init__(self, *, feed: DisplayFeed, inputs: InputFeed, process, conn, workspace_min: np.ndarray,
                 workspace_max: np.ndarray, size: tuple[int, int]):
        self._feed = feed
        self._inputs = inputs
        self._process = process
        self._conn = conn
        self.workspace_min = workspace_min
        self.workspace_max = workspace_max
        self.size = size
        self.camera = Camera.for_workspace(workspace_min, workspace_max, width=size[0], height=size[1])
        self._lock = threading.Lock()
        self._closed = False
        self.publish = feed.publish  # bound once: the servo path makes a single call
        self._finalizer = weakref.finalize(self, _shutdown, process, conn, feed, inputs)

    # ------------------------------------------------------------------ creation
    @classmethod
    def start(cls, *, workspace_min, workspace_max, fullscreen: bool = False, screen: Optional[int] = None,
              title: str = "softnash", size: tuple[int, int] = DEFAULT_SIZE, fps: float = DEFAULT_FPS,
              timeout_s: float = 30.0) -> "DisplayClient":
        """Open the participant window in a new process and return its client.

        Parameters
        ----------
        workspace_min, workspace_max
            Corners of the workspace box (device frame, m); the camera frames this box.
        fullscreen
            Fill the screen (its native size) instead of a ``size`` window.
        screen
            Index of the screen (SDL display) to open on; ``None``: the first.
        title, size, fps
            Window title, windowed size in pixels (at least 640x480) and frame rate (Hz).
        timeout_s
            How long to wait for the window to open.

        Raises
        ------
        DisplayUnavailable
            No screen (see :func:`display_available`) or SDL failed to open the window.
        InputError
            A bad workspace, size, fps or screen index (e.g. ``--screen 3`` with 2 screens).
        """
        lo = _check_vec3(workspace_min, "workspace_min")
        hi = _check_vec3(workspace_max, "workspace_max")
        if not np.all(hi > lo):
            raise InputError(f"workspace: min must be < max on every axis, got min {lo.tolist()} max {hi.tolist()}")
        w, h = (int(v) for v in size)
        if w < 640 or h < 480:
            raise InputError(f"display size: must be at least 640x480, got {w}x{h}")
        if not (math.isfinite(fps) and 10 <= fps <= 1000):
            raise InputError(f"display fps: must lie in [10, 1000], got {fps}")
        if screen is not None and (not isinstance(screen, int) or screen < 0):
            raise InputError(f"--screen: must be a screen index >= 0, got {screen!r}")
        ok, why = display_available()
        if not ok:
            raise DisplayUnavailable(why)
        feed = DisplayFeed()
        inputs = InputFeed()
        ctx = mp.get_context("spawn")
        parent_conn, child_conn = ctx.Pipe(duplex=True)
        options = {"workspace_min": lo.tolist(), "workspace_max": hi.tolist(), "fullscreen": bool(fullscreen),
                   "screen": screen, "title": str(title), "size": (w, h), "fps": float(fps)}
        proc = ctx.Process(target=display_main, args=(feed.name, inputs.name, child_conn, options),
                           name="softnash-display", daemon=True)
        try:
            proc.start()
        except OSError as exc:
            feed.close()
            inputs.close()
            raise DisplayUnavailable(f"could not start the display process: {exc}") from None
        child_conn.close()
        try:
            msg = parent_conn.recv() if parent_conn.poll(timeout_s) else ("unavailable", f"the display did not open within {timeout_s:g} s")
        except (EOFError, OSError):
            proc.join(2.0)
            msg = ("unavailable", f"the display process exited (code {proc.exitcode}) before opening a window "
                                  "(a script that starts the display needs the `if __name__ == '__main__':` guard)")
        if msg[0] != "ready":
            _shutdown(proc, parent_conn, feed, inputs)
            if msg[0] == "input":
                raise InputError(msg[1])
            raise DisplayUnavailable(msg[1])
        return cls(feed=feed, inputs=inputs, process=proc, conn=parent_conn, workspace_min=lo, workspace_max=hi,
                   size=(int(msg[1]), int(msg[2])))

    # ------------------------------------------------------------------ servo side
    def publish(self, position, target, progress: float = math.nan) -> None:  # replaced per instance by feed.publish
        """Show the stylus at ``position`` and the target at ``target`` (float64 (3,), m); ``progress`` 0..1 or NaN.

        A seqlock write into shared memory: no allocation, no lock, never blocks
        (about a microsecond).  NaN coordinates hide the cursor or the target.
        After :meth:`close` it does nothing.
        """
        self._feed.publish(position, target, progress)

    def show_countdown(self, seconds_left: float) -> None:
        """Show the scene with the countdown number ``ceil(seconds_left)`` ("Go" at 0)."""
        self._set(Phase.COUNTDOWN, countdown_s=float(seconds_left))

    def show_message(self, text: str) -> None:
        """Show a text screen (instructions, "Trial complete"); ``\\n`` breaks lines, long lines wrap."""
        self._set(Phase.MESSAGE, message=str(text))

    def show_rest(self, seconds_left: float, text: str) -> None:
        """Show the rest screen of a break: ``text`` and the time left (``m:ss``) on a calm background."""
        self._set(Phase.REST, countdown_s=float(seconds_left), message=str(text))

    def show_tracking(self) -> None:
        """Show the scene: cursor, target, depth cues, and the progress bar when ``publish`` passes progress."""
        self._set(Phase.TRACKING)

    def show_idle(self) -> None:
        """Show the empty workspace box."""
        self._set(Phase.IDLE)

    def _set(self, phase: Phase, **kw) -> None:
        with self._lock:
            if not self._closed:
                self._feed.set_phase(phase, **kw)

    # ------------------------------------------------------------------ status
    @property
    def pointer_feed(self) -> InputFeed:
        """The display -> servo block (pointer and status); the mouse backend reads it."""
        return self._inputs

    def pointer(self) -> PointerState:
        return self._inputs.read_pointer()

    def status(self) -> DisplayStatus:
        """Frames rendered, measured fps, window size and whether the window's close button or Esc was pressed."""
        return self._inputs.read_status()

    @property
    def quit_requested(self) -> bool:
        return (not self._closed) and self._inputs.read_status().quit_requested

    def is_alive(self) -> bool:
        return (not self._closed) and self._process.is_alive()

    def screenshot(self, path, *, timeout_s: float = 10.0) -> Path:
        """Save the current frame as a PNG at ``path`` (written to a temporary name, then renamed); return the path.

        The display process re-reads the feed and redraws before saving, so the image
        shows everything published before this call.
        """
        path = Path(path)
        if path.suffix.lower() != ".png":
            raise InputError(f"screenshot: the file name must end in .png, got {str(path)!r}")
        if not path.parent.is_dir():
            raise StorageError(f"screenshot: folder {str(path.parent)!r} does not exist")
        # the display process saves to a temporary name (ending in .png: pygame picks the format from it)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")

        def save(tmp: Path) -> None:
            with self._lock:
                if self._closed or not self._process.is_alive():
                    raise DisplayUnavailable("screenshot: the display process is not running")
                try:
                    self._conn.send(("screenshot", str(tmp)))
                    if not self._conn.poll(timeout_s):
                        raise DisplayUnavailable(f"screenshot: no answer from the display within {timeout_s:g} s")
                    msg = self._conn.recv()
                except (EOFError, OSError, BrokenPipeError):
                    raise DisplayUnavailable("screenshot: the display process stopped") from None
            if msg[0] != "saved":
                raise StorageError(f"screenshot: could not write {str(path)!r}: {msg[1]}")

        from softnash_study.storage.atomic import atomic_write

        try:
            atomic_write(path, save, tmp=tmp)
        except SoftNashError:
            raise
        except OSError as exc:
            raise StorageError(f"screenshot: could not write {str(path)!r}: {exc.strerror or exc}") from None
        return path

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Close the window and end the display process (terminated if it does not exit within 2 s). Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self.publish = _noop_publish
        self._finalizer()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "DisplayClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _noop_publish(position, target, progress: float = math.nan) -> None:
    return None


def _shutdown(process, conn, feed: DisplayFeed, inputs: InputFeed) -> None:
    try:
        feed.set_phase(Phase.CLOSING)
    except Exception:
        pass
    try:
        conn.send(("close",))
    except Exception:
        pass
    process.join(2.0)
    if process.is_alive():
        process.terminate()
        process.join(2.0)
    if process.is_alive():
        process.kill()
        process.join(1.0)
    try:
        conn.close()
    except Exception:
        pass
    feed.close()
    inputs.close()
