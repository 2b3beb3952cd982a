"""Participant display: projection, headless rendering, the shared-memory feed, the display process, preview."""

from __future__ import annotations

import os

os.environ["SDL_VIDEODRIVER"] = "dummy"  # before pygame is imported anywhere in this process
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import itertools
import math
import multiprocessing as mp
import threading
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pygame
import pytest
from typer.testing import CliRunner

from softnash_study.cli import app
from softnash_study.display import (
    Camera,
    DisplayClient,
    DisplayFeed,
    DisplayState,
    DisplayUnavailable,
    InputFeed,
    Phase,
    PointerInput,
    display_available,
    project,
    render_frame,
    unproject_to_plane_x,
)
from softnash_study.config.protocol import load_protocol
from softnash_study.display import render as R
from softnash_study.errors import InputError

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "protocols" / "quick.yaml"
LO = np.array([-0.05, -0.06, -0.045])
HI = np.array([0.05, 0.06, 0.045])
W, H = 1024, 768


@pytest.fixture(scope="module")
def camera() -> Camera:
    return Camera.for_workspace(LO, HI, width=W, height=H)


def _state(phase=Phase.TRACKING, position=(np.nan,) * 3, target=(np.nan,) * 3, progress=math.nan, countdown=math.nan,
           message=""):
    return DisplayState(phase, np.asarray(position, float), np.asarray(target, float), progress, countdown, message, 0)


def _close_to(pixel, colour, tol=12) -> bool:
    return all(abs(int(a) - int(b)) <= tol for a, b in zip(pixel[:3], colour))


# ----------------------------------------------------------------------------- projection


def test_box_fits_window_and_axes_point_the_right_way(camera):
    from softnash_study.display.projection import box_corners

    px = project(box_corners(LO, HI), camera)
    assert np.all(px[:, 0] >= 0) and np.all(px[:, 0] < W) and np.all(px[:, 1] >= 0) and np.all(px[:, 1] < H)
    c = 0.5 * (LO + HI)
    base = project(c, camera)
    right = project(c + [0, 0.01, 0], camera)
    up = project(c + [0, 0, 0.01], camera)
    assert right[0] > base[0] + 5 and abs(right[1] - base[1]) < 1e-6  # +y: right on screen
    assert up[1] < base[1] - 5  # +z: up on screen (pixel v grows downward)
    # +x is toward the participant: nearer, so a sphere there looks bigger (size cue)
    assert camera.pixel_radius(c + [0.04, 0, 0], 0.005) > 1.2 * camera.pixel_radius(c - [0.04, 0, 0], 0.005)


def test_projection_keeps_lines_straight_and_inverts_on_a_plane(camera):
    rng = np.random.default_rng(3)
    a, b = rng.uniform(LO, HI, size=(2, 3))
    pts = a + np.linspace(0, 1, 7)[:, None] * (b - a)
    px = project(pts, camera)
    d = px - px[0]
    cross = d[:, 0] * d[-1, 1] - d[:, 1] * d[-1, 0]  # collinear pixels: zero 2-D cross product
    assert np.max(np.abs(cross)) < 1e-6 * np.max(np.abs(d)) ** 2
    p = rng.uniform(LO, HI, size=(50, 3))
    back = unproject_to_plane_x(project(p, camera), camera, x_plane=0.0)
    onplane = p.copy()
    onplane[:, 0] = 0.0
    back_on = unproject_to_plane_x(project(onplane, camera), camera, x_plane=0.0)
    np.testing.assert_allclose(back_on, onplane, atol=1e-12)
    # a point off the plane maps to where its viewing ray crosses the plane: same pixel
    np.testing.assert_allclose(project(back, camera), project(p, camera), atol=1e-9)


def test_point_behind_the_eye_is_nan(camera):
    behind = camera.eye + (camera.eye - 0.5 * (LO + HI))
    assert np.all(np.isnan(project(behind, camera)))


def test_bad_workspace_is_an_input_error():
    with pytest.raises(InputError, match="workspace"):
        Camera.for_workspace([0, 0, 0], [0.1, -0.1, 0.1], width=W, height=H)


# ----------------------------------------------------------------------------- rendering


def test_frame_shows_cursor_and_target_where_projected(camera):
    surf = pygame.Surface((W, H))
    target = np.array([-0.02, -0.03, 0.02])
    cursor = np.array([0.02, 0.03, -0.01])
    render_frame(surf, _state(position=cursor, target=target, progress=0.3), camera)
    tp, cp = project(target, camera), project(cursor, camera)
    assert _close_to(surf.get_at((round(tp[0]), round(tp[1]))), R.TARGET)
    assert _close_to(surf.get_at((round(cp[0]), round(cp[1]))), R.CURSOR)
    # the shadow (vertical projection on the floor) is drawn darker than the floor at the floor point
    for p, r in ((target, R.TARGET_RADIUS_M), (cursor, R.CURSOR_RADIUS_M)):
        s = project([p[0], p[1] + 0.6 * r, LO[2]], camera)  # beside the drop line's foot
        assert sum(surf.get_at((round(s[0]), round(s[1])))[:3]) < sum(R.FLOOR) - 20
    # swap them: the colours follow the objects
    render_frame(surf, _state(position=target, target=cursor), camera)
    assert _close_to(surf.get_at((round(tp[0]), round(tp[1]))), R.CURSOR)
    assert _close_to(surf.get_at((round(cp[0]), round(cp[1]))), R.TARGET)


def test_sphere_size_follows_the_perspective(camera):
    surf = pygame.Surface((W, H))
    for x in (-0.04, 0.04):
        p = np.array([x, 0.0, 0.035])  # high up, against the dark background
        render_frame(surf, _state(position=p), camera)
        u, v = (round(c) for c in project(p, camera))
        row = [surf.get_at((i, v))[:3] for i in range(W)]
        lit = [i for i in range(u - 80, u + 80) if sum(row[i]) > sum(R.BACKGROUND) + 60]
        width = max(lit) - min(lit) + 1
        expected = 2 * camera.pixel_radius(p, R.CURSOR_RADIUS_M)
        assert abs(width - expected) <= 3, (x, width, expected)


def test_nan_hides_an_object_and_idle_shows_neither(camera):
    surf = pygame.Surface((W, H))
    target = np.array([0.0, 0.0, 0.0])
    tp = project(target, camera)
    render_frame(surf, _state(position=[0.0, 0.04, 0.0]), camera)
    assert not _close_to(surf.get_at((round(tp[0]), round(tp[1]))), R.TARGET, tol=60)
    render_frame(surf, _state(phase=Phase.IDLE, position=target, target=target), camera)
    px = surf.get_at((round(tp[0]), round(tp[1])))
    assert not _close_to(px, R.TARGET, tol=60) and not _close_to(px, R.CURSOR, tol=60)


def _text_pixels(surf, rect) -> int:
    x0, y0, x1, y1 = rect
    arr = pygame.surfarray.array3d(surf)[x0:x1, y0:y1].astype(int)
    return int(np.sum(np.all(np.abs(arr - np.array(R.TEXT)) < 30, axis=-1)))


def test_countdown_and_message_screens(camera):
    surf = pygame.Surface((W, H))
    top = (0, 0, W, int(0.3 * H))
    render_frame(surf, _state(phase=Phase.TRACKING, target=[0, 0, 0]), camera)
    assert _text_pixels(surf, top) == 0
    render_frame(surf, _state(phase=Phase.COUNTDOWN, target=[0, 0, 0], countdown=2.5), camera)
    assert _text_pixels(surf, top) > 200
    render_frame(surf, _state(phase=Phase.MESSAGE, message="Trial complete"), camera)
    arr = pygame.surfarray.array3d(surf).astype(int)
    on_bg = np.all(np.abs(arr - np.array(R.BACKGROUND)) < 4, axis=-1)
    assert on_bg.mean() > 0.9 and _text_pixels(surf, (0, 0, W, H)) > 200
    assert _text_pixels(surf, (0, 0, W, int(0.35 * H))) == 0  # centred, not at the top


# ----------------------------------------------------------------------------- feed


def test_publish_read_roundtrip_and_phase():
    feed = DisplayFeed()
    reader = DisplayFeed(name=feed.name)
    try:
        feed.publish(np.array([0.01, 0.02, 0.03]), np.array([-0.01, 0.0, 0.01]), 0.25)
        feed.publish(np.array([0.011, 0.02, 0.03]), np.array([-0.01, 0.0, 0.01]), 0.5)
        feed.set_phase(Phase.COUNTDOWN, countdown_s=2.0)
        s = reader.read()
        np.testing.assert_array_equal(s.position, [0.011, 0.02, 0.03])
        np.testing.assert_array_equal(s.target, [-0.01, 0.0, 0.01])
        assert (s.phase, s.progress, s.countdown_s, s.frame) == (Phase.COUNTDOWN, 0.5, 2.0, 2)
        feed.set_phase(Phase.MESSAGE, message="Trial complete — merci")
        assert reader.read().message == "Trial complete — merci"
        feed.set_phase(Phase.MESSAGE, message="x" * 5000)  # truncated to the block, not an error
        assert reader.read().message == "x" * 1024
    finally:
        reader.close()
        feed.close()
    assert not Path(f"/dev/shm/{feed.name}").exists()


def test_reader_rejects_a_write_in_progress():
    feed = DisplayFeed()
    try:
        feed.publish(np.zeros(3), np.ones(3), 0.1)
        good = feed.read()
        feed.motion.begin()  # a writer stopped mid-write: counter odd, values half new
        feed.motion.values[0:3] = 7.0
        out = np.empty(8)
        assert feed.motion.read_into(out, max_tries=20) == -1
        s = feed.read()  # falls back to the last consistent snapshot
        np.testing.assert_array_equal(s.position, good.position)
        feed.motion.values[3:6] = 7.0
        feed.motion.end()
        s = feed.read()
        np.testing.assert_array_equal(s.position, [7.0, 7.0, 7.0])
        np.testing.assert_array_equal(s.target, [7.0, 7.0, 7.0])
    finally:
        feed.close()


def _writer(name: str, n: int, rate_hz: float) -> None:
    """Servo-like writer: publish counter c = 1..n at rate_hz; position and target both encode c."""
    feed = DisplayFeed(name=name)
    p, q = np.empty(3), np.empty(3)
    t0 = time.perf_counter()
    for c in range(1, n + 1):
        p[:] = (c, 2 * c, 3 * c)
        q[:] = (-c, c + 0.5, 4 * c)
        feed.publish(p, q, float(c))
        while time.perf_counter() < t0 + c / rate_hz:
            pass
    feed.close()


def test_reader_never_sees_a_torn_state_under_a_1khz_writer():
    feed = DisplayFeed()
    try:
        proc = mp.get_context("spawn").Process(target=_writer, args=(feed.name, 1500, 1000.0), daemon=True)
        proc.start()
        seen, last, reads = set(), 0, 0
        deadline = time.monotonic() + 30
        while (proc.is_alive() or last < 1500) and time.monotonic() < deadline:
            s = feed.read()
            reads += 1
            c = s.frame
            if c == 0:
                continue
            assert s.position.tolist() == [c, 2 * c, 3 * c]
            assert s.target.tolist() == [-c, c + 0.5, 4 * c]
            assert s.progress == c
            assert c >= last
            seen.add(c)
            last = c
        proc.join(5)
        assert proc.exitcode == 0
        assert last == 1500 and len(seen) > 20, (last, len(seen), reads)  # it read while the writer ran
    finally:
        feed.close()


def test_reader_never_sees_a_torn_state_under_a_writer_thread():
    feed = DisplayFeed()
    stop = threading.Event()

    def write():
        p, q = np.empty(3), np.empty(3)
        for c in itertools.count(1):
            if stop.is_set():
                return
            p[:] = c
            q[:] = -c
            feed.publish(p, q, float(c))

    t = threading.Thread(target=write, daemon=True)
    t.start()
    try:
        end = time.monotonic() + 0.5
        n = 0
        while time.monotonic() < end:
            s = feed.read()
            if s.frame:
                assert s.position.tolist() == [s.frame] * 3 and s.target.tolist() == [-s.frame] * 3
                n += 1
        assert n > 100
    finally:
        stop.set()
        t.join()
        feed.close()


def test_publish_does_not_accumulate_memory():
    feed = DisplayFeed()
    try:
        p, q = np.zeros(3), np.ones(3)
        pub = feed.publish
        for _ in range(100):
            pub(p, q, 0.5)
        tracemalloc.start()
        c0, _ = tracemalloc.get_traced_memory()
        for _ in itertools.repeat(None, 20000):
            pub(p, q, 0.5)
        c1, _ = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert c1 - c0 < 1024
    finally:
        feed.close()


def test_pointer_input_from_events():
    feed = InputFeed()
    try:
        inp = PointerInput(feed=feed, width=W, height=H, depth_min=LO[0], depth_max=HI[0])
        assert not feed.read_pointer().valid
        inp.handle(pygame.event.Event(pygame.MOUSEMOTION, pos=(300, 200), rel=(1, 1), buttons=(0, 0, 0)))
        s = feed.read_pointer()
        assert (s.valid, s.x_px, s.y_px, s.width, s.height, s.depth_m) == (True, 300, 200, W, H, 0.0)
        inp.handle(pygame.event.Event(pygame.MOUSEWHEEL, x=0, y=3, precise_x=0.0, precise_y=3.0, flipped=False))
        assert feed.read_pointer().depth_m == pytest.approx(-3 * 0.002)  # wheel forward: away (-x)
        inp.handle(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_s, mod=0, unicode="s", scancode=0))
        inp.tick(0.1)
        assert feed.read_pointer().depth_m == pytest.approx(-0.006 + 0.004)  # S held 0.1 s at 40 mm/s: toward
        inp.handle(pygame.event.Event(pygame.KEYUP, key=pygame.K_s, mod=0, unicode="s", scancode=0))
        inp.tick(0.1)
        assert feed.read_pointer().depth_m == pytest.approx(-0.002)
        for _ in range(100):
            inp.handle(pygame.event.Event(pygame.MOUSEWHEEL, x=0, y=1, precise_x=0.0, precise_y=1.0, flipped=False))
        assert feed.read_pointer().depth_m == pytest.approx(LO[0])  # clamped to the box
        assert not inp.quit_requested
        inp.handle(pygame.event.Event(pygame.QUIT))
        assert inp.quit_requested
    finally:
        feed.close()


# ----------------------------------------------------------------------------- display process


def test_display_available_needs_a_screen_or_the_dummy_driver(monkeypatch):
    assert display_available()[0]
    monkeypatch.delenv("SDL_VIDEODRIVER", raising=False)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    import sys

    if sys.platform.startswith("linux"):
        ok, why = display_available()
        assert not ok and "DISPLAY" in why
        with pytest.raises(DisplayUnavailable, match="no screen"):
            DisplayClient.start(workspace_min=LO, workspace_max=HI)
    monkeypatch.setenv("DISPLAY", ":0")
    assert display_available()[0]


def test_display_process_starts_renders_and_stops_headless(tmp_path, camera):
    client = DisplayClient.start(workspace_min=LO, workspace_max=HI, title="test")
    name = client._feed.name
    captured = client.publish  # what a servo loop holds on to
    try:
        assert client.is_alive() and client.size == (W, H)
        client.show_tracking()
        target, cursor = np.array([0.01, -0.02, 0.015]), np.array([-0.01, 0.03, -0.02])
        client.publish(cursor, target, 0.5)
        f0 = client.status().frames
        deadline = time.monotonic() + 20
        while client.status().frames < f0 + 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert client.status().frames >= f0 + 3  # it keeps drawing
        shot = client.screenshot(tmp_path / "frame.png")
        img = pygame.image.load(str(shot))
        assert img.get_size() == (W, H)
        tp, cp = project(target, camera), project(cursor, camera)
        assert _close_to(img.get_at((round(tp[0]), round(tp[1]))), R.TARGET)
        assert _close_to(img.get_at((round(cp[0]), round(cp[1]))), R.CURSOR)
        assert not client.quit_requested
    finally:
        client.close()
    assert not client.is_alive() and client._process.exitcode is not None
    client.close()  # idempotent
    client.publish(np.zeros(3), np.zeros(3))  # a no-op after close, never an error in the servo loop
    captured(np.zeros(3), np.zeros(3))
    client.show_message("after close")
    assert not Path(f"/dev/shm/{name}").exists()


def test_bad_screen_index_is_an_input_error():
    with pytest.raises(InputError, match="--screen: no screen 5"):
        DisplayClient.start(workspace_min=LO, workspace_max=HI, screen=5)
    with pytest.raises(InputError, match="size"):
        DisplayClient.start(workspace_min=LO, workspace_max=HI, size=(320, 240))


# ----------------------------------------------------------------------------- softnash preview


def test_preview_writes_a_trackable_frame(tmp_path):
    from softnash_study.simulator.batch import simulate_single

    out = tmp_path / "f.png"
    r = CliRunner().invoke(app, ["preview", str(QUICK), "--mode", "NASH_2", "--seconds", "1", "--screenshot", str(out)])
    assert r.exit_code == 0, r.output
    img = pygame.image.load(str(out))
    assert img.get_width() >= 640 and img.get_height() >= 480
    # the frame is the last sample of the simulated trial: target and cursor where the projection puts them
    lp = load_protocol(QUICK)
    rec = simulate_single(lp, mode="NASH_2", duration_s=1.0)
    ws = lp.protocol.safety.workspace
    cam = Camera.for_workspace(ws.min_m, ws.max_m, width=img.get_width(), height=img.get_height())
    q, p = rec.samples["target"][-1], rec.samples["position"][-1]
    tp, cp = project(q, cam), project(p, cam)
    overlap = np.hypot(*(cp - tp)) < cam.pixel_radius(p, R.CURSOR_RADIUS_M) + cam.pixel_radius(q, R.TARGET_RADIUS_M)
    cursor_in_front = cam.to_camera(p)[2] < cam.to_camera(q)[2]
    if not overlap or cursor_in_front:
        assert _close_to(img.get_at((round(cp[0]), round(cp[1]))), R.CURSOR)
    if not overlap or not cursor_in_front:
        assert _close_to(img.get_at((round(tp[0]), round(tp[1]))), R.TARGET)
    # an existing screenshot is not overwritten without --force
    before = out.read_bytes()
    r = CliRunner().invoke(app, ["preview", str(QUICK), "--mode", "NASH_2", "--seconds", "0.2", "--screenshot", str(out)])
    assert r.exit_code == 2 and "--force" in r.output and out.read_bytes() == before


def test_preview_unknown_mode_lists_the_modes():
    r = CliRunner().invoke(app, ["preview", str(QUICK), "--mode", "NASH_9"])
    assert r.exit_code == 2
    assert "NASH_9" in r.output and "CLASSIC, NASH_2, NONE" in r.output and "Traceback" not in r.output


def test_preview_refuses_a_non_png_screenshot(tmp_path):
    r = CliRunner().invoke(app, ["preview", str(QUICK), "--mode", "NONE", "--screenshot", str(tmp_path / "f.jpg")])
    assert r.exit_code == 2 and ".png" in r.output
