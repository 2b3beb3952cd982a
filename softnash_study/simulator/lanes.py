"""The metrics-only step loop with the batch's trials side by side in SIMD lanes.

:func:`~softnash_study.simulator.fastpath.metrics_kernel` runs a batch trial after trial inside
each step, through the simulator's own sensor, servo and plant functions; each trial's state is
a row of small arrays, which the compiler cannot turn into vector instructions.  Here the step of
up to :data:`LANES` trials is one loop over the trials, reading and writing one flat matrix
``S`` (a row per scalar of a trial, a column per trial: ``S[row * LANES + lane]``), so every
operation of the step runs on 4 trials at once (AVX2).  The operations and their order are
exactly those of the functions it mirrors, so the sums are the same, bit for bit
(tests/simulator/test_lanes.py), with the servo's passivity observer off (``observe`` never
changes the force: :func:`~softnash_study.simulator.fastpath.metrics_servo_arrays`).

Per step ``k`` and trial (see :mod:`softnash_study.simulator.kernels`, :mod:`softnash_study.servo.kernel`
and :mod:`softnash_study.simulator.fastpath` for each line)::

    sensor   p_m = Q(p + n_p),  v_m = (p_m - p_m[k - W]) / (W T) + n_v
    servo    F_c = G_s [p_m; v_m] - c[k];  F = 0 on a fault (non-finite, ||v_m||^2 > v_max^2),
             F = F_c F_max / ||F_c|| w[k] when ||F_c|| > F_max, else F_c w[k]
    sums     S_e += ||p_m - q||^2, S_c += max(0, -F . v_m), S_a += ||F||, while live and finite
    plant    u = F + F_ol - e K_co x  (e != 0);  x <- [A | B] [x; u]

The participant's open-loop force, the servo's target term and the sensor noise are computed a
chunk at a time, as in the other loops (the noise of each trial from its own generator, in the
same order), and the measurement goes into the history the participant perceives.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from softnash_study.config.targets import target_rows_kernel
from softnash_study.simulator.kernels import participant_chunk_kernel, slide_history


class TargetWindow(NamedTuple):
    """The batch's target paths before upsampling (:class:`~softnash_study.config.targets.CoarseTarget`, stacked), and
    the window of rows they are computed into, a chunk at a time."""

    q_c: np.ndarray  # (B, N_c, 3) the coarse samples
    dq_c: np.ndarray  # (B, N_c, 3)
    factor: int
    w: np.ndarray  # (factor, 8) the Hermite weights (config.targets.hermite_weights)
    centre: np.ndarray  # (3,)
    blend_s: np.ndarray  # (m,) the start blend (the same for every trial of a protocol)
    blend_ds: np.ndarray
    q: np.ndarray  # (B, R, 3) position rows, row r = step base + r (the participant's who.target)
    qd: np.ndarray  # (B, R, 3) velocity rows


#: trials per vector batch (a compile-time constant: the compiler knows every row's offset)
LANES = 16

# rows of S, one per scalar of a trial
X0 = 0  # [x; u]: the true state (6) and the force on the stylus (3)
M0 = 9  # the measurement [p_m; v_m] (6)
F0 = 15  # the force sent (3)
Q0 = 18  # the target position q[k] (3)
QD0 = 21  # the target velocity q'[k] (3)
FOL0 = 24  # the participant's open-loop force (3)
E_ROW = 27  # the deviation envelope e[k]
LIVE = 28  # 1.0 until the trial's first fault
NZ0 = 29  # this step's sensor noise [n_p; n_v] (6)
SUM0 = 35  # S_e, S_c, S_a, N_used, N_kept
GS0 = 40  # G_s, row-major (3 x 6)
AB0 = 58  # [A | B], row-major (6 x 9)
KCO0 = 112  # K_co, row-major (3 x 6)
RING = 130  # the velocity estimator's positions W steps back (3)
GE0 = 133  # G_e, row-major (3 x 6): the target term c = G_e [q; q']
ROWS = 151


@njit(cache=True, nogil=True, error_model="numpy")
def lanes_kernel(n, gens, noise_scale, servo, plant, who, L, path, out):
    """:func:`~softnash_study.simulator.fastpath.metrics_kernel` for ``B <= LANES`` trials with the servo's passivity
    off: ``out`` (B, 5) gets ``S_e, S_c, S_a, N_used, N_kept`` per trial; the same arguments but its noise row and
    the target term's chunk (computed here, step by step, as ``target_term_kernel`` does).

    ``path`` (:class:`TargetWindow`): the trials' target paths are computed a participant chunk at a time into a
    window of rows beside the history's (row ``r`` = step ``base + r``; ``who.target`` is ``path.q``), instead of
    being read from whole-trial arrays."""
    state, F_ol, target, target_velocity = plant.state, plant.F_ol, path.q, path.qd
    B = plant.xu.shape[0]
    W = plant.ring.shape[1]
    S = np.zeros(ROWS * LANES)
    _load(S, servo.G_s, servo.G_e, plant.AB, plant.K_co, plant.xu, B)
    ring = np.zeros(W * 3 * LANES)  # slot j, axis i: ring[(3 j + i) LANES + lane]
    noise = np.zeros(L * 6 * LANES)  # the chunk's noise, step l, entry i: noise[(6 l + i) LANES + lane]
    d_max = 0
    for b in range(B):
        d_max = max(d_max, who.D[b])
    base = 0
    w_start = -L
    inv_q = 1.0 / plant.q if plant.q > 0 else 0.0
    for k in range(n):
        if k - w_start >= L:
            n_l = min(L, n - k)
            base = slide_history(state, k, n_l, d_max, base)
            steps = np.arange(k, k + n_l)
            for b in range(B):  # the target path of the chunk's steps
                target_rows_kernel(path.q_c[b], path.dq_c[b], path.factor, path.w, path.centre, path.blend_s,
                                   path.blend_ds, steps, target[b, k - base:k + n_l - base],
                                   target_velocity[b, k - base:k + n_l - base])
            participant_chunk_kernel(k, n_l, who, state, F_ol, plant.hist, base, base)
            w_start = k
            if plant.noisy:
                for b in range(B):  # each trial's stream in its order: step by step, 6 draws a step
                    g = gens[b]
                    for l in range(n_l):
                        for i in range(6):
                            noise[(6 * l + i) * LANES + b] = g.standard_normal() * noise_scale[i]
        l = k - w_start
        for lane in range(LANES):  # this step's inputs (a padding lane repeats the last trial's)
            b = min(lane, B - 1)
            for i in range(3):
                S[(Q0 + i) * LANES + lane] = target[b, k - base, i]
                S[(QD0 + i) * LANES + lane] = target_velocity[b, k - base, i]
                S[(FOL0 + i) * LANES + lane] = F_ol[l, b, i]
            S[E_ROW * LANES + lane] = who.env[b, k]
        for j in range(6 * LANES):
            S[NZ0 * LANES + j] = noise[6 * l * LANES + j]
        slot = (k % W) * 3 * LANES
        if k == 0:  # every slot holds p_m[0] (the trial starts at rest)
            for lane in range(LANES):
                for i in range(3):
                    p = _measured_position(S, lane, i, plant.noisy, plant.q, inv_q)
                    for j in range(W):
                        ring[(3 * j + i) * LANES + lane] = p
        for j in range(3 * LANES):
            S[RING * LANES + j] = ring[slot + j]
        step_lanes(S, plant.noisy, plant.q, inv_q, plant.WT, servo.fade[k], servo.max_force, servo.max_f2,
                   servo.max_v2)
        for j in range(3 * LANES):
            ring[slot + j] = S[M0 * LANES + j]
        for b in range(B):  # the measurement into the history the participant perceives
            for i in range(6):
                state[k - base, b, i] = S[(M0 + i) * LANES + b]
    for b in range(B):
        for j in range(5):
            out[b, j] = S[(SUM0 + j) * LANES + b]


@njit(cache=True, nogil=True, error_model="numpy")
def _load(S, G_s, G_e, AB, K_co, xu, B):
    """The trials' gains, plant and start state into their lanes (a padding lane: the last trial's); all live."""
    for lane in range(LANES):
        b = min(lane, B - 1)
        for j in range(9):
            S[(X0 + j) * LANES + lane] = xu[b, j]
        for i in range(3):
            for j in range(6):
                S[(GS0 + 6 * i + j) * LANES + lane] = G_s[b, i, j]
                S[(GE0 + 6 * i + j) * LANES + lane] = G_e[b, i, j]
                S[(KCO0 + 6 * i + j) * LANES + lane] = K_co[b, i, j]
        for i in range(6):
            for j in range(9):
                S[(AB0 + 9 * i + j) * LANES + lane] = AB[b, i, j]
        S[LIVE * LANES + lane] = 1.0


@njit(cache=True, nogil=True, error_model="numpy")
def _measured_position(S, lane, i, noisy, q, inv_q):
    """``p_m = Q(p + n_p)`` on axis ``i`` (:func:`~softnash_study.simulator.kernels.measure_kernel`), for the first step."""
    p = S[(X0 + i) * LANES + lane]
    if noisy:
        p = p + S[(NZ0 + i) * LANES + lane]
    if q > 0:
        p = np.rint(p * inv_q) * q
    return p


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _row6(S, r, lane, a0, a1, a2, a3, a4, a5):
    """``sum_j S[r + j] a_j``, summed from 0.0 in the order j = 0 .. 5 (as the loops it mirrors)."""
    return ((((((0.0 + S[r * LANES + lane] * a0) + S[(r + 1) * LANES + lane] * a1) + S[(r + 2) * LANES + lane] * a2)
              + S[(r + 3) * LANES + lane] * a3) + S[(r + 4) * LANES + lane] * a4) + S[(r + 5) * LANES + lane] * a5)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def step_lanes(S, noisy, q, inv_q, WT, fade_k, max_force, max_f2, max_v2):
    """One step of every lane: sensor, servo, sums, plant (the module docstring; no branch but selects)."""
    for lane in range(LANES):
        # sensor (measure_kernel; written out here: through a helper with these branches the loop was not vectorised)
        p0 = S[X0 * LANES + lane]
        p1 = S[(X0 + 1) * LANES + lane]
        p2 = S[(X0 + 2) * LANES + lane]
        if noisy:
            p0 = p0 + S[NZ0 * LANES + lane]
            p1 = p1 + S[(NZ0 + 1) * LANES + lane]
            p2 = p2 + S[(NZ0 + 2) * LANES + lane]
        if q > 0:
            p0 = np.rint(p0 * inv_q) * q
            p1 = np.rint(p1 * inv_q) * q
            p2 = np.rint(p2 * inv_q) * q
        v0 = (p0 - S[RING * LANES + lane]) / WT
        v1 = (p1 - S[(RING + 1) * LANES + lane]) / WT
        v2 = (p2 - S[(RING + 2) * LANES + lane]) / WT
        if noisy:
            v0 = v0 + S[(NZ0 + 3) * LANES + lane]
            v1 = v1 + S[(NZ0 + 4) * LANES + lane]
            v2 = v2 + S[(NZ0 + 5) * LANES + lane]
        S[M0 * LANES + lane] = p0
        S[(M0 + 1) * LANES + lane] = p1
        S[(M0 + 2) * LANES + lane] = p2
        S[(M0 + 3) * LANES + lane] = v0
        S[(M0 + 4) * LANES + lane] = v1
        S[(M0 + 5) * LANES + lane] = v2
        # servo (servo_kernel, passivity off), with its target term c = G_e [q; q'] (target_term_kernel)
        q0, q1, q2 = S[Q0 * LANES + lane], S[(Q0 + 1) * LANES + lane], S[(Q0 + 2) * LANES + lane]
        qd0, qd1, qd2 = S[QD0 * LANES + lane], S[(QD0 + 1) * LANES + lane], S[(QD0 + 2) * LANES + lane]
        f0 = _row6(S, GS0, lane, p0, p1, p2, v0, v1, v2) - _row6(S, GE0, lane, q0, q1, q2, qd0, qd1, qd2)
        f1 = _row6(S, GS0 + 6, lane, p0, p1, p2, v0, v1, v2) - _row6(S, GE0 + 6, lane, q0, q1, q2, qd0, qd1, qd2)
        f2 = _row6(S, GS0 + 12, lane, p0, p1, p2, v0, v1, v2) - _row6(S, GE0 + 12, lane, q0, q1, q2, qd0, qd1, qd2)
        n2 = ((0.0 + f0 * f0) + f1 * f1) + f2 * f2
        vv = v0 * v0 + v1 * v1 + v2 * v2
        fault = not (math.isfinite(n2) and math.isfinite(vv)) or vv > max_v2
        scale = max_force / math.sqrt(n2) * fade_k if n2 > max_f2 else fade_k
        F_0 = 0.0 if fault else f0 * scale
        F_1 = 0.0 if fault else f1 * scale
        F_2 = 0.0 if fault else f2 * scale
        # sums (fastpath.metrics_kernel); adding 0.0 to these non-negative sums changes nothing
        ok = (math.isfinite(p0) and math.isfinite(v0) and math.isfinite(p1) and math.isfinite(v1)
              and math.isfinite(p2) and math.isfinite(v2))
        d0 = p0 - q0
        d1 = p1 - q1
        d2 = p2 - q2
        e2 = ((0.0 + d0 * d0) + d1 * d1) + d2 * d2
        fv = ((0.0 + F_0 * v0) + F_1 * v1) + F_2 * v2
        ff = ((0.0 + F_0 * F_0) + F_1 * F_1) + F_2 * F_2
        live = S[LIVE * LANES + lane] != 0.0
        use = live and ok
        S[SUM0 * LANES + lane] += e2 if use else 0.0
        S[(SUM0 + 1) * LANES + lane] -= fv if (use and fv < 0.0) else 0.0
        S[(SUM0 + 2) * LANES + lane] += math.sqrt(ff) if use else 0.0
        S[(SUM0 + 3) * LANES + lane] += 1.0 if use else 0.0
        S[(SUM0 + 4) * LANES + lane] += 1.0 if live else 0.0
        S[LIVE * LANES + lane] = 0.0 if (live and fault) else S[LIVE * LANES + lane]
        # plant (advance_kernel): x - 0.0 is x, so the co-contraction term is selected, not branched on
        e = S[E_ROW * LANES + lane]
        x0 = S[X0 * LANES + lane]
        x1 = S[(X0 + 1) * LANES + lane]
        x2 = S[(X0 + 2) * LANES + lane]
        x3 = S[(X0 + 3) * LANES + lane]
        x4 = S[(X0 + 4) * LANES + lane]
        x5 = S[(X0 + 5) * LANES + lane]
        deviating = e != 0.0
        a0 = _row6(S, KCO0, lane, x0, x1, x2, x3, x4, x5) * e
        a1 = _row6(S, KCO0 + 6, lane, x0, x1, x2, x3, x4, x5) * e
        a2 = _row6(S, KCO0 + 12, lane, x0, x1, x2, x3, x4, x5) * e
        x6 = (F_0 + S[FOL0 * LANES + lane]) - (a0 if deviating else 0.0)
        x7 = (F_1 + S[(FOL0 + 1) * LANES + lane]) - (a1 if deviating else 0.0)
        x8 = (F_2 + S[(FOL0 + 2) * LANES + lane]) - (a2 if deviating else 0.0)
        for i in range(6):
            r = AB0 + 9 * i
            S[(X0 + i) * LANES + lane] = ((_row6(S, r, lane, x0, x1, x2, x3, x4, x5) + S[(r + 6) * LANES + lane] * x6)
                                          + S[(r + 7) * LANES + lane] * x7) + S[(r + 8) * LANES + lane] * x8
        S[(X0 + 6) * LANES + lane] = x6
        S[(X0 + 7) * LANES + lane] = x7
        S[(X0 + 8) * LANES + lane] = x8
        S[F0 * LANES + lane] = F_0
        S[(F0 + 1) * LANES + lane] = F_1
        S[(F0 + 2) * LANES + lane] = F_2
