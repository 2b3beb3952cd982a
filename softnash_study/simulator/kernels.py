"""Compiled simulator kernels (numba): the simulated sensor, plant and participant, and the step loop.

Each is one ``@njit`` function looping over the batch axis.  The sim device calls them for a
batch of one (:class:`~softnash_study.devices.sim.SimDevice`); the batch simulator calls
:func:`run_steps`, which calls the same functions, and the servo's own
:func:`~softnash_study.servo.kernel.servo_kernel`, for many steps and trials without
returning to Python.  No fast-math, so a trial gives bit-identical samples through either path.

Equations (per batch member ``b``; see devices/sim.py)::

    sensor: s = [p_m; v_m],  p_m = Q(p + n_p),  Q(x) = q rint(x / q)
            v_m[k] = (p_m[k] - p_m[k-W]) / (W T) + n_v    the SDK's windowed estimate
    plant:  u = F + F_ol[j] - e[k] K_co x;  x <- [A | B] [x; u]
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from softnash_study.servo.kernel import servo_kernel


@njit(cache=True, nogil=True)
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



@njit(cache=True, nogil=True)
def run_steps(k0, k1, c_chunk, c_start, F_ol, w_start, noise, noisy, q, ring, WT, xu, m, state, G_s, fade,
              max_force, max_f2, max_v2, k_uh, F, fc, uh, step_flags, fault, base_flags, env, any_env, K_co, AB,
              hist, force, force_cmd, flags, target, sums, pmode, target_velocity, po, pc):
    """Steps ``k0 .. k1-1`` of a batch (within one servo chunk and one participant chunk).

    ``sums`` (B, 3) accumulates, from the samples as recorded, ``sum ||p - q||^2``,
    ``sum max(0, -F . p')`` and ``sum ||F||`` (the metrics of the simulator's summary table).
    """
    any_fault = False
    for k in range(k0, k1):
        measure_kernel(xu, noise[k - w_start], noisy, q, k, ring, WT, m, state[k])
        if servo_kernel(m, G_s, c_chunk[k - c_start], fade[k], max_force, max_f2, max_v2, k_uh, False, F, fc, uh,
                        step_flags, fault, pmode, target, target_velocity, k, po, pc):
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
            flags[k, b] = base_flags[k] | step_flags[b]
            sums[b, 0] += e2
            if fv < 0.0:
                sums[b, 1] -= fv
            sums[b, 2] += math.sqrt(f2)
        advance_kernel(F, F_ol[k - w_start], env, k, any_env[k], K_co, AB, xu, hist[k])
    return any_fault



@njit(cache=True, nogil=True)
def participant_chunk_kernel(k, L, state, D, x0, pred, K_h, drive_c, xi_c, offset_c, factor, noise_ratio, lag_a,
                             F_vol, env, k_co, target, F_ol, hist, base):
    """The simulated participant's open-loop force for steps ``k .. k+L-1`` (see devices/sim.py).

    Per trial ``b`` and step ``t``, from the history ``D_b`` steps back (the start state before it)::

        p_hat = p(t - D) + a D p'(t - D)
        c     = (drive(t - D) - K_h [p_hat; p'(t - D)]) (1 + sigma xi(t))
        F_vol = a_nm F_vol + (1 - a_nm) c                       neuromuscular lag
        F_ol  = F_vol + e(t) k_co (q(t) + d(t))                 + the co-contraction's pull to the aim

    ``drive``, ``xi`` and ``d`` are coarse (``factor`` servo samples per sample; ``drive`` and
    ``d`` interpolated linearly, ``xi`` held).  ``F_ol`` (L, B, 3) and ``hist[k:k+L]`` receive the
    result; ``F_vol`` (B, 3) carries the lag's state from chunk to chunk.  Row ``r`` of ``state``
    and ``hist`` holds step ``base + r`` (``base = 0``: the whole trial's history; the metrics-only
    fast path keeps a sliding window of the last steps).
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
                    vv[i] = state[idx - base, b, 3 + i]
                    ph[i] = state[idx - base, b, i] + pred[b] * vv[i]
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
                hist[kk - base, b, i] = ol
