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
    passivity (observe/control, per axis i, softnash_study.servo.passivity):
        E_i <- E_i - F_{k-1,i} (e_{k,i} - e_{k-1,i}),  e = p - q      observer, flag 64 while some E_i < 0
        control: F_i -= s min(-E_i / (T v_i^2), alpha_max) v_i where E_i < 0, v = p' - q' measured,
                 s in [0, 1] keeps ||F|| <= F_max, flag 128
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from softnash_study.records import FLAG_CLIPPED, FLAG_FAULT, FLAG_PASSIVITY_ACTIVE, FLAG_PASSIVITY_NEGATIVE

_CLIPPED = np.uint8(FLAG_CLIPPED)
_FAULT = np.uint8(FLAG_FAULT)
_PO_NEG = np.uint8(FLAG_PASSIVITY_NEGATIVE)
_PC_ON = np.uint8(FLAG_PASSIVITY_ACTIVE)

# rows of the passivity state ``po`` (B, PO_ROWS, 3), per axis (softnash_study.servo.passivity)
PO_E, PO_E_MIN, PO_E_PREV, PO_P_PREV, PO_F_PREV, PO_FPC_PREV, PO_DISSIPATED, PO_W_DEVICE, PO_FPC_PEAK = range(9)
PO_ROWS = 9
#: below this relative speed (m/s) the controller adds nothing (no motion, no power)
PC_MIN_SPEED_M_S = 1e-9


class ServoArrays(NamedTuple):
    """A :class:`~softnash_study.servo.step.ServoStep`'s arrays and bounds, as a compiled step loop takes them
    (:func:`~softnash_study.simulator.kernels.run_steps`; views of the step's own buffers: the loop writes
    ``F``, ``fc``, ``uh``, ``flags``, ``fault`` and ``po`` in place)."""

    c: np.ndarray  # (L, B, 3) open-loop target term of the current chunk
    G_e: np.ndarray  # (B, 3, 6) acts on [q; q'] (the target term)
    G_s: np.ndarray  # (B, 3, 6) acts on the measured [p; p']
    fade: np.ndarray  # (N,) force envelope w[k]
    base_flags: np.ndarray  # (N,) uint8: the fade bit
    max_force: float
    max_f2: float
    max_v2: float
    k_uh: np.ndarray  # (B,)
    F: np.ndarray  # (B, 3) force sent
    fc: np.ndarray  # (B, 3) controller output
    uh: np.ndarray  # (B, 3) human command
    flags: np.ndarray  # (B,) uint8 this step's clip/fault bits
    fault: np.ndarray  # (B,) bool
    pmode: int  # passivity: 0 off, 1 observe, 2 control
    q: np.ndarray  # (B, N, 3) the target path (the passivity observer's frame)
    qd: np.ndarray  # (B, N, 3) the target velocity
    po: np.ndarray  # (B, PO_ROWS, 3) the passivity observer's state
    pc: np.ndarray  # (2,) the passivity controller's [T, alpha_max]


@njit(cache=True, nogil=True)
def servo_kernel(s, G_s, c, fade_k, max_force, max_f2, max_v2, k_uh, record_uh, F, fc, uh, flags, fault,
                 pmode, q, qd, k, po, pc):
    """One servo step for every batch member; returns True if any member faulted.

    ``s`` (B, 6) measured state; ``G_s`` (B, 3, 6); ``c`` (B, 3) open-loop target term;
    outputs ``F``, ``fc`` (controller output), ``uh`` (B, 3), ``flags`` (B,) uint8, ``fault`` (B,) bool.
    Passivity: ``pmode`` 0 off, 1 observe, 2 control; ``q``, ``qd`` (B, N, 3) the target path and its
    velocity, ``k`` the step, ``po`` (B, PO_ROWS, 3) the observer's state (untouched when off), ``pc``
    ``[T, alpha_max]`` (the servo period, the controller's largest damping).
    """
    any_fault = False
    for b in range(s.shape[0]):
        if pmode != 0:
            passivity_book(b, s, q, k, po)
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
        if pmode != 0:
            passivity_act(b, pmode, s, qd, k, F, max_f2, fault[b], flags, po, pc)
    return any_fault


@njit(cache=True, nogil=True)
def passivity_book(b, s, q, k, po):
    """Book the last period: the force held over it did ``F_{k-1,i} (e_{k,i} - e_{k-1,i})`` of work on the
    handle relative to the target (``E`` counts what flowed into the fixture's port, the opposite sign), the
    controller's share of it, and ``F_{k-1,i} (p_{k,i} - p_{k-1,i})`` at the device's port."""
    for i in range(3):
        p = s[b, i]
        e = p - q[b, k, i]
        de = e - po[b, PO_E_PREV, i]
        f = po[b, PO_F_PREV, i]
        po[b, PO_E, i] -= f * de
        po[b, PO_DISSIPATED, i] -= po[b, PO_FPC_PREV, i] * de
        po[b, PO_W_DEVICE, i] += f * (p - po[b, PO_P_PREV, i])
        if po[b, PO_E, i] < po[b, PO_E_MIN, i]:
            po[b, PO_E_MIN, i] = po[b, PO_E, i]
        po[b, PO_E_PREV, i] = e
        po[b, PO_P_PREV, i] = p


@njit(cache=True, nogil=True)
def passivity_act(b, pmode, s, qd, k, F, max_f2, faulted, flags, po, pc):
    """Flag a negative observer; in control add ``F_pc,i = -alpha_i v_i`` on the axes with ``E_i < 0``: the
    damping ``alpha_i = min(-E_i / (T v_i^2), alpha_max)`` on the measured velocity relative to the target
    ``v = p' - q'``, scaled by the largest ``s <= 1`` that keeps ``||F + s F_pc|| <= F_max``.  Remembers the
    force sent for the next booking."""
    neg = False
    a = 0.0
    fd = 0.0
    for i in range(3):
        d = 0.0
        if po[b, PO_E, i] < 0.0:
            neg = True
            v = s[b, 3 + i] - qd[b, k, i]
            if pmode == 2 and not faulted and abs(v) > PC_MIN_SPEED_M_S:
                alpha = -po[b, PO_E, i] / (pc[0] * v * v)
                if alpha > pc[1]:
                    alpha = pc[1]
                d = -alpha * v
        po[b, PO_FPC_PREV, i] = d
        a += d * d
        fd += F[b, i] * d
    if neg:
        flags[b] |= _PO_NEG
    if a > 0.0:
        f2 = F[b, 0] * F[b, 0] + F[b, 1] * F[b, 1] + F[b, 2] * F[b, 2]
        scale = 1.0
        if f2 + 2.0 * fd + a > max_f2:  # the largest s in [0, 1] with ||F + s d|| = F_max
            scale = (-fd + math.sqrt(max(fd * fd - a * (f2 - max_f2), 0.0))) / a
            scale = min(1.0, max(0.0, scale))
        for i in range(3):
            d = scale * po[b, PO_FPC_PREV, i]
            po[b, PO_FPC_PREV, i] = d
            F[b, i] += d
            if abs(d) > po[b, PO_FPC_PEAK, i]:
                po[b, PO_FPC_PEAK, i] = abs(d)
        flags[b] |= _PC_ON
    for i in range(3):
        po[b, PO_F_PREV, i] = F[b, i]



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

