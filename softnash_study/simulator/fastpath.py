"""Metrics-only simulated trials: the study simulator's loop without per-sample records.

Each trial runs in one compiled call (:func:`metrics_kernel`) that calls the very same
numba functions as :func:`softnash_study.simulator.batch.simulate_batch` does through
``run_steps`` (sensor, servo step with its safety layer, plant, participant chunk,
servo target term), in the same order and in float64, and keeps only the per-trial sums
of the paper's metrics (see :mod:`softnash_study.analysis.metrics`)::

    S_e = sum_k ||p_k - q_k||^2        RMS       = sqrt(S_e / N_used)        [m]
    S_c = sum_k max(0, -F_k . p'_k)    E_conflict = S_c dt                    [J]
    S_a = sum_k ||F_k||                E_assist   = S_a dt                    [N s]
                                       NFI        = E_conflict / E_assist

(``F`` the force sent, after clip and fade; ``p``, ``p'`` the recorded sensor reading;
samples with a non-finite value are left out as :func:`~softnash_study.analysis.metrics.trial_metrics`
does; a fault ends the trial after its sample, as the recorded trial ends there).
BalancedScore is normalised over a set of trials, from these per-trial RMS and conflict
values (:func:`softnash_study.analysis.metrics.balanced_scores`).

The sensor noise is drawn inside the loop from the trial's own generator, row by row:
the same stream, value for value, as :class:`~softnash_study.simulator.world.SimWorld` draws a chunk at a time.

Batches of up to 16 trials run in :func:`~softnash_study.simulator.lanes.lanes_kernel`, the same step
written out for the trials side by side in vector registers (the same sums, bit for bit,
tests/simulator/test_lanes.py); :func:`metrics_kernel` runs the others (``passivity: control``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
from numba import njit

from softnash_study.config.targets import coarse_target, hermite_weights, target_rows_kernel, upsample_target
from softnash_study.control.modes import StudyGains, compute_gains
from softnash_study.errors import InputError
from softnash_study.servo.kernel import servo_kernel, target_term_kernel
from softnash_study.simulator.kernels import advance_kernel, measure_kernel, participant_chunk_kernel, slide_history
from softnash_study.simulator.participant import draw_participant, human_gains, prepare_operator_trial, true_plant
from softnash_study.servo.passivity import MODES, passivity_mode
from softnash_study.servo.step import ServoStep
from softnash_study.simulator.batch import TrialSpec
from softnash_study.simulator.lanes import LANES, TargetWindow, lanes_kernel
from softnash_study.simulator.world import SimWorld, chunk_length, sensor_window

#: history rows beyond the participant's longest look-back and one chunk (a slide every ~this many steps)
WINDOW_SLACK = 2048


@njit(cache=True, nogil=True, error_model="numpy")  # as the simulator kernels (simulator/kernels.py)
def metrics_kernel(n, gens, noise_scale, servo, c_len, plant, who, L, noise, out):
    """Run a batch of ``B`` trials for ``n`` steps; ``out`` (B, 5) gets ``S_e, S_c, S_a, N_used, N_kept`` per trial.

    ``servo`` (:class:`~softnash_study.servo.kernel.ServoArrays`, target-term chunks of ``c_len`` steps),
    ``plant`` (:class:`~softnash_study.simulator.kernels.PlantArrays`, participant chunks of ``L`` steps)
    and ``who`` (:class:`~softnash_study.simulator.kernels.ParticipantArrays`) are the batch's world and
    servo step; ``gens`` the trials' sensor generators, ``noise`` (B, 6) this step's noise row.

    Per step ``k`` exactly what ``SimWorld`` + ``ServoStep`` + ``run_steps`` do: the participant
    chunk every ``L`` steps, the target term every ``c_len`` steps, the noise row
    ``n_k = N(0, 1) * scale`` of each trial (6 draws from its own generator), ``measure``,
    ``servo``, the sums, ``advance``.  A trial's sums stop after its first fault (its
    recorded samples end there).

    ``state`` and ``hist`` are a sliding window of ``R`` rows, row ``r`` = step ``base + r``: the
    participant looks back at most ``max D`` steps, so when the next chunk would not fit, the last
    ``max D`` rows move to the front (``R >= max D + L``).

    ``ring`` (B, W, 3) and ``WT`` are the velocity estimator's last ``W`` measured positions and
    ``W T`` (:func:`~softnash_study.simulator.kernels.measure_kernel`).
    """
    xu, m, state, hist, F_ol, ring, WT = plant.xu, plant.m, plant.state, plant.hist, plant.F_ol, plant.ring, plant.WT
    noisy, q_step, K_co, AB = plant.noisy, plant.q, plant.K_co, plant.AB
    D, env, target, target_velocity = who.D, who.env, servo.q, servo.qd
    c, F, fault = servo.c, servo.F, servo.fault
    B = xu.shape[0]
    d_max = 0
    for b in range(B):
        d_max = max(d_max, D[b])
    base = 0
    w_start = -L
    c_start = -c_len
    for b in range(B):
        for j in range(5):
            out[b, j] = 0.0
    live = np.ones(B, dtype=np.bool_)
    for k in range(n):
        if k - w_start >= L:
            n_l = min(L, n - k)
            base = slide_history(state, k, n_l, d_max, base)
            participant_chunk_kernel(k, n_l, who, state, F_ol, hist, base, 0)
            w_start = k
        if k - c_start >= c_len:
            target_term_kernel(servo.G_e, target, target_velocity, k, min(c_len, n - k), c)
            c_start = k
        if noisy:
            for b in range(B):
                g = gens[b]
                for i in range(6):
                    noise[b, i] = g.standard_normal() * noise_scale[i]
        measure_kernel(xu, noise, noisy, q_step, k, ring, WT, m, state[k - base])
        servo_kernel(m, servo.G_s, c[k - c_start], servo.fade[k], servo.max_force, servo.max_f2, servo.max_v2,
                     servo.k_uh, False, F, servo.fc, servo.uh, servo.flags, fault, servo.pmode, target,
                     target_velocity, k, servo.po, servo.pc)
        deviating = False
        for b in range(B):
            if env[b, k] != 0.0:
                deviating = True
            if not live[b]:
                continue
            e2 = 0.0
            fv = 0.0
            f2 = 0.0
            ok = True
            for i in range(3):
                p = m[b, i]
                v = m[b, 3 + i]
                if not (math.isfinite(p) and math.isfinite(v)):
                    ok = False
                d = p - target[b, k, i]
                e2 += d * d
                fv += F[b, i] * v
                f2 += F[b, i] * F[b, i]
            if ok:
                out[b, 0] += e2
                if fv < 0.0:
                    out[b, 1] -= fv
                out[b, 2] += math.sqrt(f2)
                out[b, 3] += 1.0
            out[b, 4] += 1.0
            if fault[b]:
                live[b] = False
        advance_kernel(F, F_ol[k - w_start], env, k, deviating, K_co, AB, xu, hist[k - base])


@dataclass(frozen=True)
class TrialSums:
    """The metrics of one simulated trial (see the module docstring)."""

    rms_mm: float
    conflict_J: float
    assist_Ns: float
    nfi: float
    complete: bool
    n_used: int


def simulate_metrics(protocol, specs: Sequence[TrialSpec], *, gains: Optional[StudyGains] = None,
                     n_samples: Optional[int] = None, batch: int = 8) -> list[TrialSums]:
    """The metrics of each trial of ``specs``, as :func:`simulate_batch` (float64) would record them."""
    gains = gains or compute_gains(protocol)
    n = int(n_samples or protocol.trial.n_samples)
    chunk = chunk_length(protocol)
    params_cache: dict = {}
    khs: dict = {}
    lanes = _servo_on_lanes(protocol)
    if lanes:
        batch = min(batch, LANES)  # (a trial's metrics do not depend on its batch)
    out: list[TrialSums] = []
    for i in range(0, len(specs), batch):
        out += _run_batch(protocol, specs[i:i + batch], gains, n, chunk, params_cache, khs, slots=batch, lanes=lanes)
    return out


def _servo_on_lanes(protocol) -> bool:
    """Whether :func:`~softnash_study.simulator.lanes.lanes_kernel` runs the batches: all but ``passivity: control``,
    whose damping it does not compute (:func:`metrics_servo_arrays`)."""
    return passivity_mode(protocol.safety.passivity_mode) != MODES["control"]


class _Scratch:
    """Work arrays for batches of up to ``B`` trials of ``n`` steps, reused from batch to batch (no fresh pages per
    trial); a smaller batch uses the first rows (:meth:`take`)."""

    def __init__(self, B: int, n: int):
        self.B, self.n = B, n
        self.Q = np.zeros((B, n, 3))
        self.QD = np.zeros((B, n, 3))
        self.noise = np.zeros((B, 6))
        self.sums = np.zeros((B, 5))

    def take(self, B: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``Q, QD, noise, sums`` for a batch of ``B`` trials (C-contiguous views of the first ``B`` rows)."""
        return self.Q[:B], self.QD[:B], self.noise[:B], self.sums[:B]


_SCRATCH: dict = {}


def _scratch(B: int, n: int) -> _Scratch:
    sc = _SCRATCH.get("last")
    if sc is None or sc.n != n or sc.B < B:
        sc = _SCRATCH["last"] = _Scratch(B, n)
    return sc


def metrics_servo_arrays(servo: ServoStep):
    """The servo step's arrays for the metrics-only loop: with ``safety.passivity: observe`` the observer only
    books the fixture's energy and sets the flags 64; it never changes the force sent (only ``control`` adds
    its damping, :func:`~softnash_study.servo.kernel.passivity_act`).  The loop keeps neither the energy nor
    the flags, so it runs the step with the observer off: the same forces and metrics, bit for bit, for
    about 40 % less work per step.  ``control`` runs as it is."""
    arrays = servo.kernel_arrays()
    if arrays.pmode == MODES["observe"]:
        arrays = arrays._replace(pmode=MODES["off"])
    return arrays


def _run_batch(protocol, specs, gains, n, chunk, params_cache, khs, *, slots: int, lanes: bool) -> list[TrialSums]:
    sensor = protocol.device.sim
    noise_scale = np.array([sensor.position_noise_m] * 3 + [sensor.velocity_noise_m_s] * 3)
    B = len(specs)
    on_lanes = lanes and B <= LANES
    ops, G, k_uh, paths = [], [], [], []
    for b, s in enumerate(specs):
        try:
            mg = gains.mode(s.mode)
        except KeyError:
            raise InputError(f"mode {s.mode!r} is not in the protocol (modes: {', '.join(protocol.mode_names)})") from None
        if s.participant_seed not in params_cache:
            prm = draw_participant(protocol.population, s.participant_seed)
            params_cache[s.participant_seed] = (prm, true_plant(protocol, prm))
        prm, plant = params_cache[s.participant_seed]
        key = (s.participant_seed, s.mode)
        if key not in khs:
            khs[key] = human_gains(protocol, prm, mg, plant=plant)
        path = coarse_target(target=protocol.target, workspace=protocol.safety.workspace, n_samples=n,
                             dt=protocol.trial.dt, seed=s.trial_seed)
        ops.append(prepare_operator_trial(protocol=protocol, params=prm, mode=mg, target=path, trial_seed=s.trial_seed,
                                          plant=plant, K_h=khs[key]))
        paths.append(path)
        G.append(mg.G)
        k_uh.append(mg.k_uh)
    # the simulator's world and servo step for these trials: their parameters and state, with a sliding
    # window of history rows instead of the whole trial's
    rows = max(op.delay_steps for op in ops) + chunk + WINDOW_SLACK
    if on_lanes:  # the target paths computed into a window beside the history's, a chunk at a time
        window = _target_window(paths, rows)
        Q = window.q
        QD = np.broadcast_to(np.zeros(3), (B, n, 3))  # the servo step's (only its trial length is used here)
        sums = np.zeros((B, 5))
    else:  # the whole trials' paths
        Q, QD, noise, sums = _scratch(B, n).take(B)
        for b, path in enumerate(paths):
            upsample_target(path, out=(Q[b], QD[b]))
    world = SimWorld(trials=ops, target=Q, sensor=sensor, n_samples=n, chunk=chunk,
                     window=sensor_window(protocol), dt=protocol.trial.dt, dtype=np.float64, history_rows=rows)
    servo = ServoStep.for_protocol(protocol, G=np.array(G), k_uh=np.array(k_uh), target=QD if on_lanes else Q,
                                   target_velocity=QD, record_human_command=False)
    # The trials' generators go to the kernel as one tuple, whose length is part of the compiled signature:
    # padded (never drawn from) to LANES or the batch size, so a last, smaller batch (or another study size)
    # loads the same compiled kernel from numba's cache instead of compiling one more (seconds, in every worker).
    arrays = metrics_servo_arrays(servo)
    gens = tuple(np.random.default_rng(op.sensor_seed) for op in ops)
    gens += (gens[0],) * max(0, (LANES if on_lanes else slots) - len(gens))
    if on_lanes:
        lanes_kernel(n, gens, noise_scale, arrays, world.kernel_arrays(), world.participant_arrays(), world.chunk,
                     window, sums)
    else:
        metrics_kernel(n, gens, noise_scale, arrays, servo.chunk, world.kernel_arrays(), world.participant_arrays(),
                       world.chunk, noise, sums)
    dt = protocol.trial.dt
    res = []
    for b in range(B):
        used = int(sums[b, 3])
        conflict = float(sums[b, 1] * dt)
        assist = float(sums[b, 2] * dt)
        res.append(TrialSums(rms_mm=float(np.sqrt(sums[b, 0] / used) * 1e3) if used else math.nan,
                             conflict_J=conflict, assist_Ns=assist, nfi=conflict / assist if assist > 0 else math.nan,
                             complete=int(sums[b, 4]) == n, n_used=used))
    return res


def _target_window(paths, rows: int) -> TargetWindow:
    """The batch's coarse target paths stacked, and ``rows`` rows to compute them into; row 0 holds the first step
    already (the stylus starts there)."""
    p0 = paths[0]
    B = len(paths)
    window = TargetWindow(q_c=np.stack([p.q_c for p in paths]), dq_c=np.stack([p.dq_c for p in paths]), factor=p0.factor,
                          w=hermite_weights(p0.factor, p0.h), centre=p0.centre, blend_s=p0.blend_s,
                          blend_ds=p0.blend_ds, q=np.zeros((B, rows, 3)), qd=np.zeros((B, rows, 3)))
    first = np.zeros(1, dtype=np.int64)
    for b in range(B):
        target_rows_kernel(window.q_c[b], window.dq_c[b], window.factor, window.w, window.centre, window.blend_s,
                           window.blend_ds, first, window.q[b, :1], window.qd[b, :1])
    return window
