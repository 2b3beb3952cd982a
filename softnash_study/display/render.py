"""Drawing one frame of the participant window with pygame (SDL2).

The scene, in the perspective of :class:`~softnash_study.display.projection.Camera`:

* the workspace box: its floor (``z = z_min``) with a grid, and its 12 edges;
* the target, an orange sphere, and the stylus cursor, a smaller cyan sphere; their
  apparent size follows ``r_px = f r / depth`` (size cue);
* for each sphere a shadow on the floor (the sphere's vertical projection, drawn as
  the exact perspective image of a floor disc) and a drop line from the sphere to the
  floor (height cue); the shadows' overlap shows horizontal alignment;
* spheres drawn far to near; a cursor hidden behind the target is outlined on top.

Overlays: a neutral progress bar at the top during tracking, a big countdown number,
and text screens.  Nothing drawn depends on the assistance mode.

:func:`render_frame` is a pure function of (state, camera) and needs no window, so
tests and ``softnash preview`` can draw into an off-screen ``pygame.Surface``.
"""

from __future__ import annotations

import math
import os
from typing import NamedTuple, Optional

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402

from softnash_study.display.feed import DisplayState, Phase  # noqa: E402
from softnash_study.display.projection import BOX_EDGES, Camera, box_corners, project  # noqa: E402

BACKGROUND = (16, 18, 26)
FLOOR = (34, 38, 52)
GRID = (56, 62, 82)
BOX_EDGE = (112, 122, 148)
TEXT = (230, 232, 240)
BAR_TRACK = (40, 44, 58)
BAR_FILL = (150, 158, 178)
TARGET = (245, 130, 40)
CURSOR = (60, 200, 255)
REST_BACKGROUND = (20, 30, 40)  # a break: dim blue-grey, no scene
REST_TEXT = (170, 186, 200)

#: sphere radii, m (the target is larger so the cursor can sit inside it visually)
TARGET_RADIUS_M = 0.006
CURSOR_RADIUS_M = 0.004


def _mix(a, b, w: float) -> tuple[int, int, int]:
    """``(1 - w) a + w b`` per channel."""
    return tuple(int(round((1 - w) * x + w * y)) for x, y in zip(a, b))  # type: ignore[return-value]


TARGET_SHADOW = _mix(FLOOR, (0, 0, 0), 0.45)
CURSOR_SHADOW = _mix(FLOOR, (0, 0, 0), 0.45)
TARGET_SHADOW_RING = _mix(FLOOR, TARGET, 0.55)
CURSOR_SHADOW_RING = _mix(FLOOR, CURSOR, 0.55)


class SphereLayout(NamedTuple):
    centre_px: tuple[float, float]
    radius_px: float
    depth: float


def _nice_step(extent: float) -> float:
    """A 1-2-5 grid spacing giving about 10 cells over ``extent``."""
    raw = extent / 10.0
    e = 10.0 ** math.floor(math.log10(raw))
    for m in (1.0, 2.0, 5.0, 10.0):
        if raw <= m * e * 1.0001:
            return m * e
    return 10.0 * e


class _Cache:
    """Static layer (background, floor, grid, box) per camera and fonts per size, built on first use."""

    def __init__(self) -> None:
        self.static_key: Optional[tuple] = None
        self.static: Optional[pygame.Surface] = None
        self.fonts: dict[int, pygame.font.Font] = {}
        self.texts: dict[tuple, pygame.Surface] = {}

    def font(self, size: int) -> "pygame.font.Font":
        f = self.fonts.get(size)
        if f is None:
            if not pygame.font.get_init():
                pygame.font.init()
            f = self.fonts[size] = pygame.font.Font(None, size)
        return f

    def text(self, text: str, size: int, colour=TEXT) -> pygame.Surface:
        key = (text, size, colour)
        s = self.texts.get(key)
        if s is None:
            if len(self.texts) > 256:
                self.texts.clear()
            s = self.texts[key] = self.font(size).render(text, True, colour)
        return s


_cache = _Cache()


def _camera_key(camera: Camera, size: tuple[int, int]) -> tuple:
    return (size, camera.focal_px, camera.cx, camera.cy, tuple(camera.eye), tuple(camera.R.ravel()),
            tuple(camera.workspace_min), tuple(camera.workspace_max))


def _draw_static(surface: pygame.Surface, camera: Camera) -> None:
    lo, hi = np.asarray(camera.workspace_min), np.asarray(camera.workspace_max)
    surface.fill(BACKGROUND)
    z0 = lo[2]
    floor = np.array([[lo[0], lo[1], z0], [lo[0], hi[1], z0], [hi[0], hi[1], z0], [hi[0], lo[1], z0]])
    pygame.draw.polygon(surface, FLOOR, project(floor, camera).tolist())
    step = _nice_step(max(hi[0] - lo[0], hi[1] - lo[1]))
    for x in np.arange(math.ceil(lo[0] / step) * step, hi[0] + 1e-12, step):
        a, b = project(np.array([[x, lo[1], z0], [x, hi[1], z0]]), camera)
        pygame.draw.aaline(surface, GRID, a, b)
    for y in np.arange(math.ceil(lo[1] / step) * step, hi[1] + 1e-12, step):
        a, b = project(np.array([[lo[0], y, z0], [hi[0], y, z0]]), camera)
        pygame.draw.aaline(surface, GRID, a, b)
    px = project(box_corners(lo, hi), camera)
    for i, j in BOX_EDGES:
        pygame.draw.line(surface, BOX_EDGE, px[i], px[j], 2)


def _floor_disc(centre: np.ndarray, radius: float, z0: float, camera: Camera, n: int = 28) -> list:
    ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    pts = np.empty((n, 3))
    pts[:, 0] = centre[0] + radius * np.cos(ang)
    pts[:, 1] = centre[1] + radius * np.sin(ang)
    pts[:, 2] = z0
    return project(pts, camera).tolist()


def _sphere(surface: pygame.Surface, colour, c: tuple[float, float], r: float) -> None:
    """A shaded disc: dark rim, body in ``colour`` (covering the centre pixel), a highlight up-left."""
    rim = _mix(colour, (0, 0, 0), 0.45)
    hl = _mix(colour, (255, 255, 255), 0.6)
    pygame.draw.circle(surface, rim, c, r)
    pygame.draw.circle(surface, colour, (c[0] - 0.08 * r, c[1] - 0.08 * r), 0.84 * r)
    if r >= 6:
        pygame.draw.circle(surface, hl, (c[0] - 0.38 * r, c[1] - 0.38 * r), 0.2 * r)


def _layout(point: np.ndarray, radius_m: float, camera: Camera) -> Optional[SphereLayout]:
    if not np.all(np.isfinite(point)):
        return None
    z = float(camera.to_camera(point)[2])
    if z <= 1e-6:
        return None
    u, v = project(point, camera)
    return SphereLayout((float(u), float(v)), camera.focal_px * radius_m / z, z)


def _draw_scene(surface: pygame.Surface, state: DisplayState, camera: Camera) -> None:
    lo = np.asarray(camera.workspace_min)
    z0 = float(lo[2])
    items = []
    for point, radius, colour, shadow, ring, name in (
        (state.target, TARGET_RADIUS_M, TARGET, TARGET_SHADOW, TARGET_SHADOW_RING, "target"),
        (state.position, CURSOR_RADIUS_M, CURSOR, CURSOR_SHADOW, CURSOR_SHADOW_RING, "cursor"),
    ):
        lay = _layout(np.asarray(point, dtype=float), radius, camera)
        if lay is not None:
            items.append((lay, np.asarray(point, dtype=float), radius, colour, shadow, ring, name))
    # shadows and drop lines first (they lie on or reach the floor, behind both spheres)
    for lay, p, radius, colour, shadow, ring, _ in items:
        disc = _floor_disc(p, radius, z0, camera)
        if np.all(np.isfinite(disc)):
            pygame.draw.polygon(surface, shadow, disc)
            pygame.draw.aalines(surface, ring, True, disc)
    for lay, p, radius, colour, shadow, ring, _ in items:
        if p[2] - radius > z0:
            a, b = project(np.array([[p[0], p[1], p[2] - radius], [p[0], p[1], z0]]), camera)
            if np.all(np.isfinite(a)) and np.all(np.isfinite(b)):
                pygame.draw.line(surface, _mix(colour, FLOOR, 0.45), a, b, 2)
    items.sort(key=lambda it: -it[0].depth)  # far first
    for lay, p, radius, colour, *_ in items:
        _sphere(surface, colour, lay.centre_px, max(lay.radius_px, 2.0))
    if len(items) == 2 and items[-1][6] == "target":  # the cursor is behind the target: outline it (x-ray)
        lay = items[0][0]
        near = items[1][0]
        d = math.dist(lay.centre_px, near.centre_px)
        if d < lay.radius_px + near.radius_px:
            pygame.draw.circle(surface, CURSOR, lay.centre_px, max(lay.radius_px, 2.0), 2)


def _draw_progress(surface: pygame.Surface, progress: float, camera: Camera) -> None:
    w, h = surface.get_size()
    bar_h = max(4, h // 120)
    y = max(6, int(0.02 * h))
    x0, x1 = int(0.2 * w), int(0.8 * w)
    pygame.draw.rect(surface, BAR_TRACK, (x0, y, x1 - x0, bar_h), border_radius=bar_h // 2)
    p = min(max(progress, 0.0), 1.0)
    if p > 0:
        pygame.draw.rect(surface, BAR_FILL, (x0, y, max(bar_h, int(p * (x1 - x0))), bar_h), border_radius=bar_h // 2)


def _blit_centred(surface: pygame.Surface, text: pygame.Surface, cx: float, cy: float) -> None:
    r = text.get_rect()
    r.center = (int(cx), int(cy))
    surface.blit(text, r)


def _wrap(text: str, font: "pygame.font.Font", width: int) -> list[str]:
    lines: list[str] = []
    for para in text.split("\n"):
        words = para.split()
        if not words:
            lines.append("")
            continue
        cur = words[0]
        for w in words[1:]:
            if font.size(cur + " " + w)[0] <= width:
                cur += " " + w
            else:
                lines.append(cur)
                cur = w
        lines.append(cur)
    return lines


def _draw_message(surface: pygame.Surface, message: str) -> None:
    w, h = surface.get_size()
    surface.fill(BACKGROUND)
    size = max(18, h // 16)
    font = _cache.font(size)
    lines = _wrap(message, font, int(0.8 * w))
    step = int(size * 1.25)
    y = h / 2 - step * (len(lines) - 1) / 2
    for line in lines:
        if line:
            _blit_centred(surface, _cache.text(line, size), w / 2, y)
        y += step


def _draw_rest(surface: pygame.Surface, message: str, seconds_left: float) -> None:
    """The rest screen: the message in the upper half, the time left (``m:ss``, rounded up) below it."""
    w, h = surface.get_size()
    surface.fill(REST_BACKGROUND)
    size = max(18, h // 20)
    font = _cache.font(size)
    lines = _wrap(message, font, int(0.7 * w))
    step = int(size * 1.3)
    y = 0.36 * h - step * (len(lines) - 1) / 2
    for line in lines:
        if line:
            _blit_centred(surface, _cache.text(line, size, REST_TEXT), w / 2, y)
        y += step
    if math.isfinite(seconds_left):
        s = max(0, math.ceil(seconds_left - 1e-9))
        _blit_centred(surface, _cache.text(f"{s // 60}:{s % 60:02d}", max(36, h // 6), REST_TEXT), w / 2, 0.64 * h)


def render_frame(surface: pygame.Surface, state: DisplayState, camera: Camera) -> None:
    """Draw ``state`` as seen by ``camera`` into ``surface`` (a window or an off-screen ``pygame.Surface``).

    Phases: ``IDLE`` the empty box; ``COUNTDOWN`` the scene with the number
    ``ceil(countdown_s)`` and "Get ready"; ``TRACKING`` the scene and, when
    ``progress`` is finite, the progress bar; ``MESSAGE``/``CLOSING`` the message text;
    ``REST`` (a break) the message and the time left on a dim background.
    A NaN position (target) draws no cursor (target).
    """
    size = surface.get_size()
    if state.phase == Phase.REST:
        _draw_rest(surface, state.message, state.countdown_s)
        return
    if state.phase in (Phase.MESSAGE, Phase.CLOSING):
        _draw_message(surface, state.message)
        return
    key = _camera_key(camera, size)
    if _cache.static_key != key or _cache.static is None:
        static = pygame.Surface(size)
        _draw_static(static, camera)
        _cache.static, _cache.static_key = static, key
    surface.blit(_cache.static, (0, 0))
    if state.phase == Phase.IDLE:
        return
    _draw_scene(surface, state, camera)
    w, h = size
    if state.phase == Phase.TRACKING and math.isfinite(state.progress):
        _draw_progress(surface, state.progress, camera)
    elif state.phase == Phase.COUNTDOWN:
        if math.isfinite(state.countdown_s):
            n = max(0, math.ceil(state.countdown_s - 1e-9))
            big = max(40, h // 4)
            _blit_centred(surface, _cache.text(str(n) if n > 0 else "Go", big), w / 2, 0.16 * h)
        small = max(18, h // 24)
        _blit_centred(surface, _cache.text("Get ready: bring the cursor to the target", small), w / 2, 0.96 * h)
