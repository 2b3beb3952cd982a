"""The SDK's windowed velocity estimator, the one definition shared by the analysis and the simulator.

The Force Dimension SDK (``dhdConfigLinearVelocity(ms, DHD_VELOCITY_WINDOWING)``, default
window 20 ms) estimates the velocity by comparing the position now with the position one
window ago.  At servo period ``T`` with a window of ``W`` samples::

    v_hat_k = (p_k - p_{k-W}) / (W T),        W = max(1, round(window / T))

It is the exact velocity of a motion at constant speed, and for a smooth motion it is the
velocity about ``W T / 2`` earlier: a delay of half the window in everything that feeds
back the velocity (the fixture's damping and the pass-through ``k_uh alpha(tau) p'``).
:mod:`softnash_study.control.release` models it as ``W`` extra position states; the
simulated sensor computes it from its own position history with the same ``W``.
"""

from __future__ import annotations

import numpy as np

from softnash_study.errors import ModelError

#: the SDK's default estimator window (dhdc.h ``DHD_VELOCITY_WINDOW``), s
DEFAULT_VELOCITY_WINDOW_S = 0.020


def window_samples(window_s: float, dt: float) -> int:
    """``W = max(1, round(window / T))``: the estimator's window in servo samples."""
    if not (window_s > 0 and np.isfinite(window_s)):
        raise ModelError(f"velocity window: must be > 0 s, got {window_s}")
    if not (dt > 0 and np.isfinite(dt)):
        raise ModelError(f"dt: must be > 0, got {dt}")
    return max(1, int(round(window_s / dt)))


def windowed_velocity(positions: np.ndarray, W: int, dt: float) -> np.ndarray:
    """Reference (allocating) estimate for a whole record ``positions`` ``(N, ...)``.

    ``v_hat[k] = (p[k] - p[k - W]) / (W T)`` for ``k >= W``; before a full window the
    oldest sample stands in for ``p[k - W]`` (``v_hat[k] = (p[k] - p[0]) / (W T)``), the
    start of a record taken from rest.
    """
    p = np.asarray(positions, dtype=float)
    past = np.concatenate([np.broadcast_to(p[:1], (min(W, len(p)),) + p.shape[1:]), p[:-W] if W < len(p) else p[:0]])
    return (p - past[: len(p)]) / (W * dt)
