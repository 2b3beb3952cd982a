"""The participant display: cursor and target in 3-D, in its own process, fed through shared memory.

Public API (see docs/display.md)::

    display_available() -> tuple[bool, str]
    DisplayClient.start(*, workspace_min, workspace_max, fullscreen=False, screen=None,
                        title="softnash", size=(1024, 768), fps=60.0) -> DisplayClient
    client.publish(position, target, progress=nan)     # per servo step: seqlock write, never blocks
    client.show_countdown(seconds_left) / show_message(text) / show_tracking() / show_idle()
    client.screenshot(path) / status() / quit_requested / close()   # also a context manager
    DisplayUnavailable(SoftNashError)
    Camera.for_workspace(lo, hi, *, width, height), project(points, camera) -> pixels
    render_frame(surface, state, camera)                # pygame; imported on first use
    DisplayFeed, InputFeed, DisplayState, Phase         # the shared-memory feeds

Importing this package does not import pygame (only :func:`render_frame` and the
display process need it).
"""

from softnash_study.display.feed import DisplayFeed, DisplayState, DisplayStatus, InputFeed, Phase, PointerState
from softnash_study.display.process import DisplayClient, DisplayUnavailable, display_available, is_headless
from softnash_study.display.projection import Camera, project, unproject_to_plane_x
from softnash_study.display.window import PointerInput

__all__ = [
    "Camera",
    "DisplayClient",
    "DisplayFeed",
    "DisplayState",
    "DisplayStatus",
    "DisplayUnavailable",
    "InputFeed",
    "Phase",
    "PointerInput",
    "PointerState",
    "display_available",
    "is_headless",
    "project",
    "render_frame",
    "unproject_to_plane_x",
]


def __getattr__(name: str):
    if name == "render_frame":
        from softnash_study.display.render import render_frame

        return render_frame
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
