"""``softnash preview``: a simulated trial played back in the participant window.

The trial comes from :func:`softnash_study.simulator.batch.simulate_single`; its samples
are shown frame by frame, sample ``k = floor(t * sample_rate)`` at display time ``t``,
after the protocol's countdown.  With a screen the playback runs in real time; headless
(``SDL_VIDEODRIVER=dummy``) it runs as fast as the frames can be published.  The last
tracking frame can be saved as a PNG.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import NamedTuple, Optional

import numpy as np

from softnash_study.display.process import DEFAULT_FPS, DEFAULT_SIZE, DisplayClient, DisplayUnavailable, display_available, is_headless
from softnash_study.errors import InputError, StorageError

COMPLETE_MESSAGE = "Trial complete"


class PreviewResult(NamedTuple):
    mode: str
    duration_s: float
    frames: int  # frames published during tracking
    realtime: bool
    screenshot: Optional[Path]
    size: tuple[int, int]
    rms_error_mm: float  # RMS of ||p - q|| over the shown trial


def check_screenshot_path(path, *, force: bool) -> Path:
    """Refuse a screenshot path that is not a .png, has no folder, or exists (unless ``force``)."""
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise InputError(f"--screenshot: the file name must end in .png, got {str(p)!r}")
    if not p.parent.is_dir():
        raise InputError(f"--screenshot: folder {str(p.parent)!r} does not exist")
    if p.exists() and not force:
        raise InputError(f"--screenshot: {str(p)!r} exists; pass --force to replace it")
    if p.is_dir():
        raise InputError(f"--screenshot: {str(p)!r} is a folder")
    return p


def play_record(client: DisplayClient, record, *, countdown_s: float, realtime: bool, fps: float = DEFAULT_FPS) -> int:
    """Show ``record`` (a TrialRecord): countdown, then tracking frames; return the number of tracking frames.

    Frame ``j`` is shown at ``t_j = j / fps`` (``realtime``: at that wall-clock time after
    the start) and shows sample ``k_j = min(floor(t_j * rate), N - 1)``; the final frame
    shows the last sample.
    """
    pos = np.ascontiguousarray(record.samples["position"], dtype=np.float64)
    tgt = np.ascontiguousarray(record.samples["target"], dtype=np.float64)
    n = pos.shape[0]
    rate = float(record.sample_rate_hz)
    duration = n / rate
    period = 1.0 / fps
    if countdown_s > 0:
        client.publish(pos[0], tgt[0], math.nan)
        steps = int(math.ceil(countdown_s * fps))
        t0 = time.perf_counter()
        for j in range(steps):
            client.show_countdown(countdown_s - j * period)
            if realtime:
                _sleep_until(t0 + (j + 1) * period)
    client.show_tracking()
    n_frames = int(math.floor(duration * fps)) + 1
    t0 = time.perf_counter()
    for j in range(n_frames):
        k = min(int(j * period * rate), n - 1) if j < n_frames - 1 else n - 1
        client.publish(pos[k], tgt[k], min((k + 1) / n, 1.0))
        if realtime:
            _sleep_until(t0 + (j + 1) * period)
    return n_frames


def _sleep_until(deadline: float) -> None:
    delay = deadline - time.perf_counter()
    if delay > 0:
        time.sleep(delay)


def preview_trial(loaded_protocol, *, mode: str, seconds: Optional[float] = None, screenshot=None, force: bool = False,
                  fullscreen: bool = False, screen: Optional[int] = None, realtime: Optional[bool] = None,
                  size: tuple[int, int] = DEFAULT_SIZE) -> PreviewResult:
    """Simulate one trial of ``mode`` and show it in the participant window; optionally save the last frame.

    Parameters
    ----------
    loaded_protocol
        A :class:`~softnash_study.config.protocol.LoadedProtocol`.
    mode, seconds
        The mode to simulate and the trial length (default: the protocol's ``trial.duration_s``).
    screenshot, force
        PNG path for the last tracking frame; an existing file is replaced only with ``force``.
    fullscreen, screen, size
        Window options (see :meth:`DisplayClient.start`).
    realtime
        Pace the playback in real time; default: yes unless headless.
    """
    from softnash_study.simulator.batch import simulate_single

    p = loaded_protocol.protocol
    names = [m.name for m in p.modes]
    if mode not in names:
        raise InputError(f"--mode: unknown mode {mode!r}, the protocol has {', '.join(names)}")
    if seconds is not None and not (math.isfinite(seconds) and seconds > 0):
        raise InputError(f"--seconds: must be > 0, got {seconds}")
    shot = check_screenshot_path(screenshot, force=force) if screenshot is not None else None
    ok, why = display_available()
    if not ok:
        raise DisplayUnavailable(why)
    record = simulate_single(loaded_protocol, mode=mode, duration_s=seconds)
    if realtime is None:
        realtime = not is_headless()
    ws = p.safety.workspace
    with DisplayClient.start(workspace_min=ws.min_m, workspace_max=ws.max_m, fullscreen=fullscreen, screen=screen,
                             size=size, title=f"softnash: {p.study.name}") as client:
        frames = play_record(client, record, countdown_s=p.trial.countdown_s, realtime=realtime)
        if shot is not None:
            if shot.exists() and not force:  # appeared while the trial ran
                raise StorageError(f"--screenshot: {str(shot)!r} exists; pass --force to replace it")
            client.screenshot(shot)
        client.show_message(COMPLETE_MESSAGE)
        if realtime:
            time.sleep(1.5)
        size_out = client.size
    err = record.samples["position"] - record.samples["target"]
    rms = float(np.sqrt(np.mean(np.sum(err * err, axis=1)))) * 1e3
    return PreviewResult(mode, record.n_samples / record.sample_rate_hz, frames, bool(realtime), shot, size_out, rms)
