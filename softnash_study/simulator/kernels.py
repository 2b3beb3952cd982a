"""Compiled simulator kernels (numba): the simulated sensor, plant and participant, and the step loop.

Each is one ``@njit`` function looping over the batch axis.  The sim device calls them for a
batch of one (:class:`~softnash_study.devices.sim.SimDevice`); the batch simulator calls
:func:`run_steps`, which calls the same functions, and the servo's own
:func:`~softnash_study.servo.kernel.servo_kernel`, for many steps and trials without
returning to Python.  No fast-math, so a trial gives bit-identical samples through either path.
The divisions are IEEE's (``error_model="numpy"``: no zero-divisor test and exception path per
division, which cost about 15 % of the step loop); every divisor is validated positive first
(``W T``, the coarse factor, the quantisation step).  The servo's own kernels keep numba's default.

The loops take the simulator's state as a few named groups of arrays (views of the
world's own buffers, written in place): :class:`PlantArrays` (sensor and plant),
:class:`ParticipantArrays` (the simulated participant of each trial), :class:`Recording`
(what the study simulator records) and the servo's
:class:`~softnash_study.servo.kernel.ServoArrays`.

Equations (per batch member ``b``; see simulator/world.py)::

    sensor: s = [p_m; v_m],  p_m = Q(p + n_p),  Q(x) = q rint(x / q)
            v_m[k] = (p_m[k] - p_m[k-W]) / (W T) + n_v    the SDK's windowed estimate
    plant:  u = F + F_ol[j] - e[k] K_co x;  x <- [A | B] [x; u]
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from softnash_study.servo.kernel import servo_kernel


class PlantArrays(NamedTuple):
    """A :class:`~softnash_study.simulator.world.SimWorld`'s sensor and plant (views: the loops advance ``xu``,
    fill ``m``, ``ring``, ``state`` and ``hist`` in place)."""

    F_ol: np.ndarray  # (L, B, 3) the participant's open-loop force of the current chunk
    noise: np.ndarray  # (L, B, 6) the sensor noise of the current chunk
    noisy: bool
    q: float  # position quantisation step, m (0: none)
    ring: np.ndarray  # (B, W, 3) the velocity estimator's last W measured positions
    WT: float  # the estimator's window W T, s
    xu: np.ndarray  # (B, 9) [x; u]: the true state and the total force on the stylus
    m: np.ndarray  # (B, 6) this step's measurement
    state: np.ndarray  # (R, B, 6) recorded measurement [p, p'] (R rows: the trial, or a sliding window)
    env: np.ndarray  # (B, N) deviation envelope e[k]
    any_env: np.ndarray  # (N,) bool: some trial deviates at step k
    K_co: np.ndarray  # (B, 3, 6) co-contraction [k_co I, b_co I]
    AB: np.ndarray  # (B, 6, 9) the exact ZOH [A | B] of each trial's plant
    hist: np.ndarray  # (R, B, 3) the participant's force


class ParticipantArrays(NamedTuple):
    """The simulated participant of each trial of a batch, as :func:`participant_chunk_kernel` takes it."""

    D: np.ndarray  # (B,) int: perception delay, steps
    x0: np.ndarray  # (B, 3) start position (perceived before the first delay has passed)
    pred: np.ndarray  # (B,) anticipation a D, s
    K_h: np.ndarray  # (B, 3, 6) the human player's feedback gain
    drive_c: np.ndarray  # (B, N_c, 3) coarse drive (feedforward and remnant)
    xi_c: np.ndarray  # (B, N_c, 3) coarse motor-noise draws
    offset_c: np.ndarray  # (B, N_c, 3) coarse deliberate offset d
    factor: int  # servo samples per coarse sample
    noise_ratio: np.ndarray  # (B,) sigma_m
    lag_a: np.ndarray  # (B,) neuromuscular lag a_nm
    F_vol: np.ndarray  # (B, 3) the lag's state, carried from chunk to chunk
    env: np.ndarray  # (B, N) deviation envelope
    k_co: np.ndarray  # (B,) co-contraction stiffness
    target: np.ndarray  # (B, N, 3) the target path q


class Recording(NamedTuple):
    """What the study simulator records beyond the plant's history, and the summary sums."""

    force: np.ndarray  # (N, B, 3) force sent
    force_cmd: np.ndarray  # (N, B, 3) controller output
    flags: np.ndarray  # (N, B) uint8
    target: np.ndarray  # (B, N, 3)
    sums: np.ndarray  # (B, 3): sum ||p - q||^2, sum max(0, -F . p'), sum ||F||


@njit(cache=True, nogil=True, error_model="numpy")
def measure_kernel(xu, noise, noisy, q, k, ring, WT, m, state_row):
    """Sensor reading ``m`` (B, 6) at step ``k`` from the true state ``xu[:, :6]``; also written to ``state_row``.

    The position is the encoder's reading ``p_m = Q(p + n_p)``.  The velocity is what the SDK
    reports (``dhdGetLinearVelocity``, DHD_VELOCITY_WINDOWING): it differences the positions it
    reads, so it is the windowed estimate of the *measured* positions, noise and quantisation
    included (control/estimator.py), plus the protocol's extra velocity noise ``n_v``::

        v_m[k] = (p_m[k] - p_m[k - W]) / (W T) + n_v,    W T = ``WT``

    ``ring`` (B, W, 3) holds the last ``W`` measured positions, slot ``k mod W`` = step ``k - W``
    (read, then overwritten with ``p_m[k]``); at ``k = 0`` every slot gets ``p_m[0]`` (the oldest
    sample stands in before a full window: the trial starts at rest).
    """
    inv_q = 1.0 / q if q > 0 else 0.0
    W = ring.shape[1]
    slot = k % W
    for b in range(xu.shape[0]):
        for i in range(3):
            p = xu[b, i]
            if noisy:
                p = p + noise[b, i]
            if q > 0:
                p = np.rint(p * inv_q) * q
            if k == 0:
                for j in range(W):
                    ring[b, j, i] = p
            v = (p - ring[b, slot, i]) / WT
            ring[b, slot, i] = p
            if noisy:
                v = v + noise[b, 3 + i]
            m[b, i] = p
            m[b, 3 + i] = v
            state_row[b, i] = p
            state_row[b, 3 + i] = v


@njit(cache=True, nogil=True, error_model="numpy")
def advance_kernel(F, F_ol, env, k, deviating, K_co, AB, xu, hist_row):
    """Integrate the plant one step with the fixture force ``F`` and the participant's force.

    ``u = F + F_ol - e K_co x`` (the last term only while ``deviating``, and only for a trial with
    ``e != 0``: for the others it is a zero, and subtracting it changes nothing); ``hist_row`` holds
    the chunk's open-loop part of the participant's force and gets ``- e K_co x``.
    """
    for b in range(xu.shape[0]):
        for i in range(3):
            xu[b, 6 + i] = F[b, i] + F_ol[b, i]
        e = env[b, k]
        if deviating and e != 0.0:
            for i in range(3):
                acc = 0.0
                for j in range(6):
                    acc += K_co[b, i, j] * xu[b, j]
                acc *= e
                xu[b, 6 + i] -= acc
                hist_row[b, i] -= acc
        # x <- [A | B] [x; u]: the old [x; u] read first (no work array: an allocation per step cost ~10 % of the
        # loop), each row summed from 0.0 in the order j = 0 .. 8
        x0, x1, x2, x3, x4, x5, x6, x7, x8 = (xu[b, 0], xu[b, 1], xu[b, 2], xu[b, 3], xu[b, 4], xu[b, 5], xu[b, 6],
                                              xu[b, 7], xu[b, 8])
        for i in range(6):
            xu[b, i] = (((((((((0.0 + AB[b, i, 0] * x0) + AB[b, i, 1] * x1) + AB[b, i, 2] * x2) + AB[b, i, 3] * x3)
                          + AB[b, i, 4] * x4) + AB[b, i, 5] * x5) + AB[b, i, 6] * x6) + AB[b, i, 7] * x7)
                       + AB[b, i, 8] * x8)


@njit(cache=True, nogil=True, error_model="numpy")
def run_steps(k0, k1, c_start, w_start, servo, plant, rec):
    """Steps ``k0 .. k1-1`` of a batch (within one servo chunk starting at ``c_start`` and one
    participant chunk starting at ``w_start``): measure, servo step, record, advance.

    ``servo`` is a :class:`~softnash_study.servo.kernel.ServoArrays`, ``plant`` a :class:`PlantArrays`,
    ``rec`` a :class:`Recording`; ``rec.sums`` (B, 3) accumulates, from the samples as recorded,
    ``sum ||p - q||^2``, ``sum max(0, -F . p')`` and ``sum ||F||`` (the simulator's summary table).
    """
    F, fc = servo.F, servo.fc
    force, force_cmd, flags, target, sums = rec.force, rec.force_cmd, rec.flags, rec.target, rec.sums
    state = plant.state
    any_fault = False
    for k in range(k0, k1):
        measure_kernel(plant.xu, plant.noise[k - w_start], plant.noisy, plant.q, k, plant.ring, plant.WT, plant.m,
                       state[k])
        if servo_kernel(plant.m, servo.G_s, servo.c[k - c_start], servo.fade[k], servo.max_force, servo.max_f2,
                        servo.max_v2, servo.k_uh, False, F, fc, servo.uh, servo.flags, servo.fault, servo.pmode,
                        servo.q, servo.qd, k, servo.po, servo.pc):
            any_fault = True
        for b in range(F.shape[0]):
            e2 = 0.0
            fv = 0.0
            f2 = 0.0
            for i in range(3):
                force[k, b, i] = F[b, i]
                force_cmd[k, b, i] = fc[b, i]
                d = float(state[k, b, i]) - float(target[b, k, i])
                e2 += d * d
                fr = float(force[k, b, i])
                fv += fr * float(state[k, b, 3 + i])
                f2 += fr * fr
            flags[k, b] = servo.base_flags[k] | servo.flags[b]
            sums[b, 0] += e2
            if fv < 0.0:
                sums[b, 1] -= fv
            sums[b, 2] += math.sqrt(f2)
        advance_kernel(F, plant.F_ol[k - w_start], plant.env, k, plant.any_env[k], plant.K_co, plant.AB, plant.xu,
                       plant.hist[k])
    return any_fault


@njit(cache=True, nogil=True, error_model="numpy")
def participant_chunk_kernel(k, L, who, state, F_ol, hist, base, tbase):
    """The simulated participant's open-loop force for steps ``k .. k+L-1`` (see simulator/world.py).

    Per trial ``b`` and step ``t``, from the history ``D_b`` steps back (the start state before it)::

        p_hat = p(t - D) + a D p'(t - D)
        c     = (drive(t - D) - K_h [p_hat; p'(t - D)]) (1 + sigma xi(t))
        F_vol = a_nm F_vol + (1 - a_nm) c                       neuromuscular lag
        F_ol  = F_vol + e(t) k_co (q(t) + d(t))                 + the co-contraction's pull to the aim

    ``drive``, ``xi`` and ``d`` are coarse (``factor`` servo samples per sample; ``drive`` and
    ``d`` interpolated linearly, ``xi`` held).  ``F_ol`` (L, B, 3) and ``hist[k:k+L]`` receive the
    result; ``F_vol`` (B, 3) carries the lag's state from chunk to chunk.  Row ``r`` of ``state``
    and ``hist`` holds step ``base + r`` (``base = 0``: the whole trial's history; the metrics-only
    fast path keeps a sliding window of the last steps); row ``r`` of ``who.target`` holds step
    ``tbase + r`` (the lanes kernel computes the path into such a window).  ``who`` is a
    :class:`ParticipantArrays`.
    """
    D, x0, pred, K_h, F_vol, env, target = who.D, who.x0, who.pred, who.K_h, who.F_vol, who.env, who.target
    drive_c, xi_c, offset_c, factor, noise_ratio, lag_a, k_co = (who.drive_c, who.xi_c, who.offset_c, who.factor,
                                                                  who.noise_ratio, who.lag_a, who.k_co)
    n_c = drive_c.shape[1]
    M = factor
    # the interpolation weight of offset r in a coarse interval, (f - i0 M) / M with r = f - i0 M, once per r;
    # the coarse index i0 = f // M and r are counted along the chunk instead of divided out at every step
    frac = np.empty(M)
    for r in range(M):
        frac[r] = r / M
    for b in range(K_h.shape[0]):
        # this trial's constants and the lag's state in locals for the chunk (loads the compiler could not
        # hoist past the stores to F_ol and hist)
        a, pr, sig, kc = lag_a[b], pred[b], noise_ratio[b], k_co[b]
        k00, k01, k02, k03, k04, k05 = K_h[b, 0, 0], K_h[b, 0, 1], K_h[b, 0, 2], K_h[b, 0, 3], K_h[b, 0, 4], K_h[b, 0, 5]
        k10, k11, k12, k13, k14, k15 = K_h[b, 1, 0], K_h[b, 1, 1], K_h[b, 1, 2], K_h[b, 1, 3], K_h[b, 1, 4], K_h[b, 1, 5]
        k20, k21, k22, k23, k24, k25 = K_h[b, 2, 0], K_h[b, 2, 1], K_h[b, 2, 2], K_h[b, 2, 3], K_h[b, 2, 4], K_h[b, 2, 5]
        fv0, fv1, fv2 = F_vol[b, 0], F_vol[b, 1], F_vol[b, 2]
        d = D[b]
        f = max(k - d, 0)
        i0 = f // M
        r = f - i0 * M  # f = max(kk - D, 0) = i0 M + r
        g0 = k // M
        rg = k - g0 * M  # kk = g0 M + rg
        for l in range(L):
            kk = k + l
            idx = kk - d
            if idx < 0:
                p0, p1, p2 = x0[b, 0], x0[b, 1], x0[b, 2]
                v0 = v1 = v2 = 0.0
            else:
                row = idx - base
                v0, v1, v2 = float(state[row, b, 3]), float(state[row, b, 4]), float(state[row, b, 5])
                p0 = state[row, b, 0] + pr * v0
                p1 = state[row, b, 1] + pr * v1
                p2 = state[row, b, 2] + pr * v2
            fr = frac[r]
            i1 = i0 + 1 if i0 + 1 < n_c else n_c - 1
            # per axis: c = (drive - K_h [p_hat; p']) (1 + sigma xi), F_vol = a F_vol + (1 - a) c
            fv0 = _lag(a, fv0, _drive(drive_c, b, i0, i1, 0, fr, _dot6(k00, k01, k02, k03, k04, k05, p0, p1, p2, v0, v1, v2),
                                      sig, xi_c[b, g0, 0]))
            fv1 = _lag(a, fv1, _drive(drive_c, b, i0, i1, 1, fr, _dot6(k10, k11, k12, k13, k14, k15, p0, p1, p2, v0, v1, v2),
                                      sig, xi_c[b, g0, 1]))
            fv2 = _lag(a, fv2, _drive(drive_c, b, i0, i1, 2, fr, _dot6(k20, k21, k22, k23, k24, k25, p0, p1, p2, v0, v1, v2),
                                      sig, xi_c[b, g0, 2]))
            ol0, ol1, ol2 = fv0, fv1, fv2
            e = env[b, kk]
            if e != 0.0:  # + e k_co (q + d): the co-contraction's pull to the aim
                fr_g = frac[rg]
                g1 = g0 + 1 if g0 + 1 < n_c else n_c - 1
                ol0 += e * kc * (target[b, kk - tbase, 0] + offset_c[b, g0, 0] * (1.0 - fr_g) + offset_c[b, g1, 0] * fr_g)
                ol1 += e * kc * (target[b, kk - tbase, 1] + offset_c[b, g0, 1] * (1.0 - fr_g) + offset_c[b, g1, 1] * fr_g)
                ol2 += e * kc * (target[b, kk - tbase, 2] + offset_c[b, g0, 2] * (1.0 - fr_g) + offset_c[b, g1, 2] * fr_g)
            F_ol[l, b, 0], F_ol[l, b, 1], F_ol[l, b, 2] = ol0, ol1, ol2
            hist[kk - base, b, 0], hist[kk - base, b, 1], hist[kk - base, b, 2] = ol0, ol1, ol2
            if idx >= 0:  # the next step's f = idx + 1
                r += 1
                if r == M:
                    r = 0
                    i0 += 1
            rg += 1
            if rg == M:
                rg = 0
                g0 += 1
        F_vol[b, 0], F_vol[b, 1], F_vol[b, 2] = fv0, fv1, fv2


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _dot6(k0, k1, k2, k3, k4, k5, p0, p1, p2, v0, v1, v2):
    """``K_h[i] [p_hat; p']`` summed from 0.0 in the order of the columns."""
    return ((((((0.0 + k0 * p0) + k1 * p1) + k2 * p2) + k3 * v0) + k4 * v1) + k5 * v2)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _drive(drive_c, b, i0, i1, i, fr, acc, sig, xi):
    """``(drive(t - D) - K_h [p_hat; p']) (1 + sigma xi)``, ``drive`` interpolated linearly between coarse samples."""
    c = drive_c[b, i0, i] * (1.0 - fr) + drive_c[b, i1, i] * fr - acc
    c *= 1.0 + sig * xi
    return c


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _lag(a, F_vol, c):
    """The neuromuscular lag ``F_vol <- a F_vol + (1 - a) c``."""
    return a * F_vol + (1.0 - a) * c


@njit(cache=True, nogil=True, error_model="numpy")
def slide_history(state, k, n_l, d_max, base):
    """A sliding window of history rows (row ``r`` = step ``base + r``) before the chunk of steps ``k .. k+n_l-1``:
    when the chunk would not fit, the last ``d_max`` steps (the participant's longest look-back) move to the front.
    Returns the window's new ``base``."""
    if k + n_l - base <= state.shape[0]:
        return base
    keep = k - d_max
    for r in range(d_max):
        for b in range(state.shape[1]):
            for i in range(state.shape[2]):
                state[r, b, i] = state[keep - base + r, b, i]
    return keep
