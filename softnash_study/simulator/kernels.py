"""Compiled simulator kernels (numba): the simulated sensor, plant and participant, and the step loop.

Each is one ``@njit`` function looping over the batch axis.  The sim device calls them for a
batch of one (:class:`~softnash_study.devices.sim.SimDevice`); the batch simulator calls
:func:`run_steps`, which calls the same functions, and the servo's own
:func:`~softnash_study.servo.kernel.servo_kernel`, for many steps and trials without
returning to Python.  No fast-math, so a trial gives bit-identical samples through either path.

Equations (per batch member ``b``; see devices/sim.py)::

    sensor: s = [Q(p + n_p); p' + n_v],  Q(x) = q rint(x / q)
    plant:  u = F + F_ol[j] - e[k] K_co x;  x <- [A | B] [x; u]
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from softnash_study.servo.kernel import servo_kernel


@njit(cache=True, nogil=True)
def measure_kernel(xu, noise, noisy, q, m, state_row):
    """Sensor reading ``m`` (B, 6) from the true state ``xu[:, :6]``; also written to ``state_row``."""
    inv_q = 1.0 / q if q > 0 else 0.0
    for b in range(xu.shape[0]):
        for i in range(6):
            v = xu[b, i]
            if noisy:
                v = v + noise[b, i]
            if i < 3 and q > 0:
                v = np.rint(v * inv_q) * q
            m[b, i] = v
            state_row[b, i] = v



@njit(cache=True, nogil=True)
def advance_kernel(F, F_ol, env, k, deviating, K_co, AB, xu, hist_row):
    """Integrate the plant one step with the fixture force ``F`` and the participant's force.

    ``u = F + F_ol - e K_co x`` (the last term only while ``deviating``); ``hist_row`` holds
    the chunk's open-loop part of the participant's force and gets ``- e K_co x``.
    """
    tmp = np.empty(6)
    for b in range(xu.shape[0]):
        for i in range(3):
            xu[b, 6 + i] = F[b, i] + F_ol[b, i]
        if deviating:
            e = env[b, k]
            for i in range(3):
                acc = 0.0
                for j in range(6):
                    acc += K_co[b, i, j] * xu[b, j]
                acc *= e
                xu[b, 6 + i] -= acc
                hist_row[b, i] -= acc
        for i in range(6):
            acc = 0.0
            for j in range(9):
                acc += AB[b, i, j] * xu[b, j]
            tmp[i] = acc
        for i in range(6):
            xu[b, i] = tmp[i]



class PlantArrays(NamedTuple):
    """A :class:`~softnash_study.simulator.world.SimWorld`'s arrays, as the compiled step loop takes them (views:
    the loop advances ``xu`` and fills ``m``, ``state`` and ``hist`` in place)."""

    F_ol: np.ndarray  # (L, B, 3) the participant's open-loop force of the current chunk, from step w_start
    noise: np.ndarray  # (L, B, 6) the sensor noise of the current chunk
    noisy: bool
    q: float  # position quantisation step, m (0: none)
    xu: np.ndarray  # (B, 9) [x; u]
    m: np.ndarray  # (B, 6) this step's measurement
    state: np.ndarray  # (N, B, 6) recorded measurement [p, p']
    env: np.ndarray  # (B, N) deviation envelope e[k]
    any_env: np.ndarray  # (N,) bool
    K_co: np.ndarray  # (B, 3, 6)
    AB: np.ndarray  # (B, 6, 9)
    hist: np.ndarray  # (N, B, 3) the participant's force


class Recording(NamedTuple):
    """What the study simulator records beyond the plant's history, and the summary sums."""

    force: np.ndarray  # (N, B, 3) force sent
    force_cmd: np.ndarray  # (N, B, 3) controller output
    flags: np.ndarray  # (N, B) uint8
    target: np.ndarray  # (B, N, 3)
    sums: np.ndarray  # (B, 3): sum ||p - q||^2, sum max(0, -F . p'), sum ||F||


@njit(cache=True, nogil=True)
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
        measure_kernel(plant.xu, plant.noise[k - w_start], plant.noisy, plant.q, plant.m, state[k])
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


@njit(cache=True, nogil=True)
def participant_chunk_kernel(k, L, state, D, x0, pred, K_h, drive_c, xi_c, offset_c, factor, noise_ratio, lag_a,
                             F_vol, env, k_co, target, F_ol, hist):
    """The simulated participant's open-loop force for steps ``k .. k+L-1`` (see devices/sim.py).

    Per trial ``b`` and step ``t``, from the history ``D_b`` steps back (the start state before it)::

        p_hat = p(t - D) + a D p'(t - D)
        c     = (drive(t - D) - K_h [p_hat; p'(t - D)]) (1 + sigma xi(t))
        F_vol = a_nm F_vol + (1 - a_nm) c                       neuromuscular lag
        F_ol  = F_vol + e(t) k_co (q(t) + d(t))                 + the co-contraction's pull to the aim

    ``drive``, ``xi`` and ``d`` are coarse (``factor`` servo samples per sample; ``drive`` and
    ``d`` interpolated linearly, ``xi`` held).  ``F_ol`` (L, B, 3) and ``hist[k:k+L]`` receive the
    result; ``F_vol`` (B, 3) carries the lag's state from chunk to chunk.
    """
    n_c = drive_c.shape[1]
    M = factor
    ph = np.empty(3)
    vv = np.empty(3)
    for b in range(K_h.shape[0]):
        a = lag_a[b]
        for l in range(L):
            kk = k + l
            idx = kk - D[b]
            if idx < 0:
                for i in range(3):
                    ph[i] = x0[b, i]
                    vv[i] = 0.0
            else:
                for i in range(3):
                    vv[i] = state[idx, b, 3 + i]
                    ph[i] = state[idx, b, i] + pred[b] * vv[i]
            f = idx if idx > 0 else 0
            i0 = f // M
            fr = (f - i0 * M) / M
            i1 = i0 + 1 if i0 + 1 < n_c else n_c - 1
            g0 = kk // M
            fr_g = (kk - g0 * M) / M
            g1 = g0 + 1 if g0 + 1 < n_c else n_c - 1
            e = env[b, kk]
            for i in range(3):
                acc = 0.0
                for j in range(3):
                    acc += K_h[b, i, j] * ph[j]
                for j in range(3):
                    acc += K_h[b, i, 3 + j] * vv[j]
                c = drive_c[b, i0, i] * (1.0 - fr) + drive_c[b, i1, i] * fr - acc
                c *= 1.0 + noise_ratio[b] * xi_c[b, g0, i]
                F_vol[b, i] = a * F_vol[b, i] + (1.0 - a) * c
                ol = F_vol[b, i]
                if e != 0.0:
                    aim = target[b, kk, i] + offset_c[b, g0, i] * (1.0 - fr_g) + offset_c[b, g1, i] * fr_g
                    ol += e * k_co[b] * aim
                F_ol[l, b, i] = ol
                hist[kk, b, i] = ol
