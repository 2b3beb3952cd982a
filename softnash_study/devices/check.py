"""Parts of ``softnash device check`` beyond streaming: the device status, an axis-sign test and a
workspace sweep (docs/omega6.md, "First day with the real device").

- :func:`status_lines`: the Omega.6's ``dhdGetStatus`` bits, whether it is calibrated
  (``DHD_STATUS_RESET``), whether forces are on and, if not, why (``DHD_STATUS_FORCE_OFF_CAUSE``),
  and the USB com mode;
- :func:`axis_sign_test`: on each axis a small push ``F = +-N w(t) e_i`` (``w`` the raised-cosine
  window of the check, fades of a third of the push), and the sign of the displacement it caused:
  a push along ``+e_i`` must move the free handle along ``+e_i``;
- :func:`workspace_sweep`: the experimenter visits the protocol box's 8 corners; each is reachable
  when the handle comes within ``radius_m`` of it before the time runs out.

Each phase runs inside ``device.servo()`` (the Omega.6's idle service hands over, and takes the
device back between phases), at ``rate_hz``, reading and commanding every step.
"""

from __future__ import annotations

import itertools
import math
import time
from typing import Callable, NamedTuple, Optional

import numpy as np

#: a push that moves the handle less than this is "no motion" (held, blocked or not moving)
MIN_MOTION_M = 0.5e-3


def status_lines(device) -> list[str]:
    """What the device reports about itself (the Omega.6's status); [] for devices without a status."""
    status = getattr(device, "status", None)
    if status is None:
        return []
    st = status()
    on, cause = device.forces_state()
    mode = device.info().extra.get("com_mode", "unknown")
    return [
        "status: " + ", ".join(f"{k} {v}" for k, v in st.items()),
        "calibrated: " + ("no (RESET: move the handle into its calibration position)" if st.get("reset") else "yes"),
        "forces: " + ("on" if on else f"off ({cause})"),
        f"com mode: {mode}",
    ]


def raised_cosine_window(t: float, *, duration_s: float, fade_s: float) -> float:
    """w(t) in [0, 1]: raised-cosine fade in over ``fade_s``, hold, fade out over ``fade_s``; 0 outside [0, S]."""
    if t <= 0.0 or t >= duration_s:
        return 0.0
    if fade_s <= 0.0:
        return 1.0
    if t < fade_s:
        return 0.5 * (1.0 - math.cos(math.pi * t / fade_s))
    if t > duration_s - fade_s:
        return 0.5 * (1.0 - math.cos(math.pi * (duration_s - t) / fade_s))
    return 1.0


def _stream(device, seconds: float, rate_hz: float, force: Callable[[float], np.ndarray],
            until: Optional[Callable[[np.ndarray], bool]] = None) -> np.ndarray:
    """Read and command ``force(t)`` every ``1/rate_hz`` for ``seconds`` (or until ``until(p)``); positions."""
    p, v = np.zeros(3), np.zeros(3)
    dt = 1.0 / rate_hz
    n = max(1, int(round(seconds * rate_hz)))
    out = np.zeros((n, 3))
    with device.servo():
        t0 = time.perf_counter()
        for k in range(n):
            deadline = t0 + k * dt
            left = deadline - time.perf_counter()
            if left > 0.002:
                time.sleep(left - 0.001)
            while time.perf_counter() < deadline:
                pass
            device.read(p, v)
            out[k] = p
            device.send_force(force(k * dt))
            if until is not None and until(p):
                out = out[: k + 1]
                break
        device.send_force(np.zeros(3))
    return out


class AxisResult(NamedTuple):
    axis: str
    sign: int
    displacement_m: float  # along the pushed axis, at its largest
    verdict: str  # "ok", "reversed" or "no motion"


def axis_sign_test(device, *, force_N: float, seconds: float = 0.25, rate_hz: float = 1000.0) -> list[AxisResult]:
    """Push +-``force_N`` along each axis in turn (raised-cosine window over ``seconds``) and check the sign
    of the displacement: a push along +e_i must move the handle along +e_i."""
    results = []
    for i, axis in enumerate("xyz"):
        for sign in (+1, -1):
            e = np.zeros(3)

            def force(t, e=e, i=i, sign=sign):
                e[i] = sign * force_N * raised_cosine_window(t, duration_s=seconds, fade_s=seconds / 3.0)
                return e

            pos = _stream(device, seconds, rate_hz, force)
            d = pos[:, i] - pos[0, i]
            disp = float(d[np.argmax(np.abs(d))]) if d.size else 0.0
            verdict = "no motion" if abs(disp) < MIN_MOTION_M else ("ok" if disp * sign > 0 else "reversed")
            results.append(AxisResult(axis, sign, disp, verdict))
    return results


class CornerResult(NamedTuple):
    corner: tuple[float, float, float]
    reached: bool
    closest_m: float


def workspace_sweep(device, box_min, box_max, *, prompt: Callable[[str], None], radius_m: float = 0.01,
                    seconds_per_corner: float = 15.0, rate_hz: float = 1000.0) -> list[CornerResult]:
    """Ask the experimenter to visit each corner of the box; a corner is reachable when the handle comes
    within ``radius_m`` of it within ``seconds_per_corner`` (zero force meanwhile)."""
    lo, hi = np.asarray(box_min, dtype=float), np.asarray(box_max, dtype=float)
    results = []
    zero = np.zeros(3)
    for corner in itertools.product(*zip(lo, hi)):
        c = np.array(corner)
        prompt(f"move the handle to the corner ({', '.join(f'{x * 1e3:+.0f}' for x in c)}) mm")
        pos = _stream(device, seconds_per_corner, rate_hz, lambda t: zero,
                      until=lambda p: float(np.linalg.norm(p - c)) <= radius_m)
        closest = float(np.min(np.linalg.norm(pos - c, axis=1)))
        results.append(CornerResult(tuple(float(x) for x in c), closest <= radius_m, closest))
    return results
