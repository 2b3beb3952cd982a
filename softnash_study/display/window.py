"""The display process: the participant window's own loop (spawned by
:meth:`~softnash_study.display.process.DisplayClient.start`).

:func:`display_main` runs in the child: it ignores SIGINT, lowers its priority (``nice +5``),
keeps off the CPU the servo loop pins itself to, attaches to the two shared-memory feeds and
opens the window; then, at the display rate (deadline-paced), it handles input events
(:class:`PointerInput`: the mouse backend's pointer and depth, the quit flag), reads the
latest consistent state, draws it (:func:`~softnash_study.display.render.render_frame`),
flips and reports its status, until told to close, the phase becomes ``CLOSING`` or the
parent's end of the control pipe closes.
"""

from __future__ import annotations

import math
import os
import signal
import time

from softnash_study.display.feed import DisplayFeed, InputFeed, Phase
from softnash_study.display.projection import Camera

#: depth command of the mouse backend: metres per wheel notch and metres per second while a key is held
WHEEL_STEP_M = 0.002
KEY_RATE_M_S = 0.04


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
