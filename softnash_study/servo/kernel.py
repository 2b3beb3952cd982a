"""Compiled servo kernels (numba): the servo step and its open-loop target term.

One ``@njit`` function loops over the batch axis.  A session calls them for a batch of one
(:class:`~softnash_study.servo.step.ServoStep`); the study simulator calls the very same
``servo_kernel`` from its step loop (:func:`softnash_study.simulator.kernels.run_steps`)
for many steps and trials without returning to Python.  No fast-math: every operation is
IEEE and in the order written, so a trial gives bit-identical samples through either path.

Equations (per batch member ``b``; see servo/step.py)::

    F_c = G_s s - c[k]                              controller, s = [p; p'] measured
    fault: non-finite, or ||p'||^2 > v_max^2        -> F = 0, flag fault
    clip:  ||F_c||^2 > F_max^2                      -> F = F_c F_max / ||F_c|| w[k], flag clipped
    else:                                              F = F_c w[k]
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from softnash_study.records import FLAG_CLIPPED, FLAG_FAULT

_CLIPPED = np.uint8(FLAG_CLIPPED)
_FAULT = np.uint8(FLAG_FAULT)


@njit(cache=True, nogil=True)
def servo_kernel(s, G_s, c, fade_k, max_force, max_f2, max_v2, k_uh, record_uh, F, fc, uh, flags, fault):
    """One servo step for every batch member; returns True if any member faulted.

    ``s`` (B, 6) measured state; ``G_s`` (B, 3, 6); ``c`` (B, 3) open-loop target term;
    outputs ``F``, ``fc`` (controller output), ``uh`` (B, 3), ``flags`` (B,) uint8, ``fault`` (B,) bool.
    """
    any_fault = False
    for b in range(s.shape[0]):
        n2 = 0.0
        for i in range(3):
            acc = 0.0
            for j in range(6):
                acc += G_s[b, i, j] * s[b, j]
            acc -= c[b, i]
            fc[b, i] = acc
            n2 += acc * acc
        v2 = s[b, 3] * s[b, 3] + s[b, 4] * s[b, 4] + s[b, 5] * s[b, 5]
        if record_uh:
            for i in range(3):
                uh[b, i] = k_uh[b] * s[b, 3 + i]
        if not (math.isfinite(n2) and math.isfinite(v2)) or v2 > max_v2:
            for i in range(3):
                F[b, i] = 0.0
            flags[b] = _FAULT
            fault[b] = True
            any_fault = True
        elif n2 > max_f2:
            scale = max_force / math.sqrt(n2) * fade_k
            for i in range(3):
                F[b, i] = fc[b, i] * scale
            flags[b] = _CLIPPED
            fault[b] = False
        else:
            for i in range(3):
                F[b, i] = fc[b, i] * fade_k
            flags[b] = 0
            fault[b] = False
    return any_fault



@njit(cache=True, nogil=True)
def target_term_kernel(G_e, q, qd, k, L, out):
    """``out[l, b] = G_e[b] [q_b(k + l); q'_b(k + l)]`` for the servo's open-loop target term."""
    for b in range(G_e.shape[0]):
        for l in range(L):
            for i in range(3):
                acc = 0.0
                for j in range(3):
                    acc += G_e[b, i, j] * q[b, k + l, j]
                for j in range(3):
                    acc += G_e[b, i, 3 + j] * qd[b, k + l, j]
                out[l, b, i] = acc

