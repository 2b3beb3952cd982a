"""The participant window in its own process, and the client the servo side holds.

:meth:`DisplayClient.start` creates the two shared-memory feeds
(:mod:`softnash_study.display.feed`), spawns the display process
(``multiprocessing`` *spawn* context) and waits for it to open its window.  The
display process then loops at the display rate (60 Hz by default, deadline-paced):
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
import signal
import sys
import threading
import time
import weakref
from pathlib import Path
from typing import Optional

import numpy as np

from softnash_study.display.feed import DisplayFeed, DisplayStatus, InputFeed, Phase, PointerState
from softnash_study.display.projection import Camera
from softnash_study.errors import InputError, SoftNashError, StorageError

DEFAULT_SIZE = (1024, 768)
DEFAULT_FPS = 60.0
#: depth command of the mouse backend: metres per wheel notch and metres per second while a key is held
WHEEL_STEP_M = 0.002
KEY_RATE_M_S = 0.04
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


# ============================================================================ display process


class PointerInput:
    """Turns pygame input events into the pointer block (mouse backend) and the quit flag.

    Pointer ``(x, y)`` from ``MOUSEMOTION``; depth command ``d`` (device ``x``, m)
    from the wheel, ``d <- d - WHEEL_STEP_M * wheel_y`` (wheel forward moves away
    from the participant, into the screen), and from W/Up (away) and S/Down
    (toward) while held, ``d <- d -+ KEY_RATE_M_S * dt``; ``d`` is clamped to
    ``[x_min, x_max]``.  Home (or R) recentres the depth.  The window's close button
    and Esc set ``quit_requested`` (the session decides what to do with it).
    """

    def __init__(self, *, feed: InputFeed, width: int, height: int, depth_min: float, depth_max: float):
        self.feed = feed
        self.width, self.height = width, height
        self.depth_min, self.depth_max = depth_min, depth_max
        self.depth = 0.5 * (depth_min + depth_max)
        self.x = self.y = math.nan
        self.direction = 0  # -1 away, +1 toward while a depth key is held
        self.held: set[int] = set()
        self.quit_requested = False

    def _clamp(self) -> None:
        self.depth = min(max(self.depth, self.depth_min), self.depth_max)

    def _write(self) -> None:
        if math.isfinite(self.x):
            self.feed.write_pointer(x_px=self.x, y_px=self.y, width=self.width, height=self.height, depth_m=self.depth)

    def handle(self, event) -> None:
        import pygame

        if event.type == pygame.MOUSEMOTION:
            self.x, self.y = float(event.pos[0]), float(event.pos[1])
            self._write()
        elif event.type == pygame.MOUSEWHEEL:
            self.depth -= WHEEL_STEP_M * float(getattr(event, "precise_y", event.y))
            self._clamp()
            self._write()
        elif event.type == pygame.KEYDOWN:
            if event.key == pygame.K_ESCAPE:
                self.quit_requested = True
            elif event.key in (pygame.K_HOME, pygame.K_r):
                self.depth = 0.5 * (self.depth_min + self.depth_max)
                self._write()
            elif event.key in (pygame.K_w, pygame.K_UP, pygame.K_s, pygame.K_DOWN):
                self.held.add(event.key)
        elif event.type == pygame.KEYUP:
            self.held.discard(event.key)
        elif event.type == pygame.QUIT:
            self.quit_requested = True

    def tick(self, dt: float) -> None:
        """Integrate the held depth keys over ``dt`` seconds."""
        import pygame

        away = bool(self.held & {pygame.K_w, pygame.K_UP})
        toward = bool(self.held & {pygame.K_s, pygame.K_DOWN})
        if away != toward:
            self.depth += (KEY_RATE_M_S if toward else -KEY_RATE_M_S) * dt
            self._clamp()
            self._write()


def display_main(state_name: str, input_name: str, conn, options: dict) -> None:
    """Entry point of the display process (spawned by :meth:`DisplayClient.start`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        os.nice(5)
    except (AttributeError, OSError):
        pass
    try:  # keep off the CPU the servo loop pins itself to (realtime.realtime_section: the highest one)
        cpus = os.sched_getaffinity(0)
        if len(cpus) > 1:
            os.sched_setaffinity(0, cpus - {max(cpus)})
    except (AttributeError, OSError):
        pass
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    feed = DisplayFeed(name=state_name)
    inputs = InputFeed(name=input_name)
    try:
        _run(feed, inputs, conn, options)
    finally:
        feed.close()
        inputs.close()
        try:
            conn.close()
        except Exception:
            pass


def _open_window(options: dict, conn):
    import pygame

    try:
        pygame.display.init()
        pygame.font.init()
    except pygame.error as exc:
        conn.send(("unavailable", f"SDL could not start video: {exc}"))
        return None
    n = pygame.display.get_num_displays()
    screen = options["screen"]
    if screen is not None and not 0 <= screen < n:
        conn.send(("input", f"--screen: no screen {screen} (found {n} screen{'s' if n != 1 else ''}: "
                            f"0..{n - 1})"))
        return None
    flags = pygame.FULLSCREEN if options["fullscreen"] else 0
    size = (0, 0) if options["fullscreen"] else tuple(options["size"])
    try:
        surface = pygame.display.set_mode(size, flags, display=screen or 0)
    except pygame.error as exc:
        conn.send(("unavailable", f"SDL could not open a window: {exc}"))
        return None
    pygame.display.set_caption(options["title"])
    pygame.mouse.set_visible(False)
    w, h = surface.get_size()
    if w < 640 or h < 480:
        conn.send(("unavailable", f"the window is {w}x{h}, smaller than 640x480"))
        return None
    return surface


def _run(feed: DisplayFeed, inputs: InputFeed, conn, options: dict) -> None:
    import pygame

    from softnash_study.display.render import render_frame

    surface = _open_window(options, conn)
    if surface is None:
        pygame.quit()
        return
    w, h = surface.get_size()
    lo, hi = options["workspace_min"], options["workspace_max"]
    camera = Camera.for_workspace(lo, hi, width=w, height=h)
    pointer = PointerInput(feed=inputs, width=w, height=h, depth_min=lo[0], depth_max=hi[0])
    conn.send(("ready", w, h))
    period = 1.0 / options["fps"]
    frames = 0
    fps = 0.0
    t_fps, n_fps = time.perf_counter(), 0
    t_prev = time.perf_counter()
    deadline = t_prev
    try:
        while True:
            for event in pygame.event.get():
                pointer.handle(event)
            now = time.perf_counter()
            pointer.tick(now - t_prev)
            t_prev = now
            state = feed.read()
            if state.phase == Phase.CLOSING:
                break
            render_frame(surface, state, camera)
            pygame.display.flip()
            frames += 1
            n_fps += 1
            if now - t_fps >= 1.0:
                fps, t_fps, n_fps = n_fps / (now - t_fps), now, 0
            inputs.write_status(frames=frames, fps=fps, width=w, height=h, quit_requested=pointer.quit_requested)
            try:
                while conn.poll(0):
                    cmd = conn.recv()
                    if cmd[0] == "close":
                        return
                    if cmd[0] == "screenshot":
                        render_frame(surface, feed.read(), camera)
                        try:
                            pygame.image.save(surface, cmd[1])
                            conn.send(("saved", cmd[1]))
                        except (pygame.error, OSError) as exc:
                            conn.send(("error", str(exc)))
            except (EOFError, OSError):
                return  # the parent is gone
            deadline += period
            delay = deadline - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -2 * period:
                deadline = time.perf_counter()  # far behind (a stall): restart the schedule, no burst of frames
    finally:
        pygame.quit()
