"""Simulated trials: the servo step, safety layer and simulated stylus/participant over a batch.

:func:`simulate_batch` runs many trials as one batch through the same
:class:`~softnash_study.servo.step.ServoStep` that a hardware session uses, with
:class:`~softnash_study.simulator.world.SimWorld` as the device.  A trial gives identical
samples alone or inside any batch (every random stream belongs to its trial).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np

from softnash_study.clock import now_iso
from softnash_study.config.protocol import LoadedProtocol, Protocol
from softnash_study.config.targets import generate_target
from softnash_study.control.modes import ModeGains, StudyGains, compute_gains
from softnash_study.errors import InputError
from softnash_study.records import FLAG_DEVIATING, FLAG_FAULT, TrialRecord
from softnash_study.servo.step import ServoStep
from softnash_study.simulator.kernels import Recording, run_steps
from softnash_study.simulator.participant import (  # noqa: F401  (participant_seed: the session's import until it asks the factory)
    ParticipantParams,
    draw_participant,
    human_gains,
    participant_seed,
    prepare_operator_trial,
    true_plant,
)
from softnash_study.simulator.world import SimWorld, chunk_length, sensor_window


@dataclass(frozen=True)
class TrialSpec:
    """One trial to simulate."""

    participant: str
    participant_seed: int
    trial_index: int  # 1-based position in the schedule
    mode: str
    trial_seed: int


@dataclass
class TrialContext:
    """What a device's ``prepare_trial`` receives (the simulator uses ``operator``)."""

    operator: object
    target: np.ndarray  # (N, 3) the trial's target path
    n_samples: int
    chunk: int


def trial_inputs(protocol: Protocol, mode: ModeGains, params: ParticipantParams, trial_seed: int, n: int, *,
                 plant=None, K_h=None):
    """Target path and the participant's precomputed trial for one trial."""
    target = generate_target(target=protocol.target, workspace=protocol.safety.workspace, n_samples=n,
                             dt=protocol.trial.dt, seed=trial_seed)
    op = prepare_operator_trial(protocol=protocol, params=params, mode=mode, target=target, trial_seed=trial_seed,
                                plant=plant, K_h=K_h)
    return target, op


def simulate_batch(protocol: Protocol, specs: Sequence[TrialSpec], *, gains: Optional[StudyGains] = None,
                   n_samples: Optional[int] = None, dtype=np.float32,
                   progress: Optional[Callable[[int], None]] = None, progress_every: int = 2000,
                   summaries: Optional[list] = None) -> list[TrialRecord]:
    """Simulate ``specs`` as one batch; return one complete (or aborted) TrialRecord per spec.

    ``summaries``, if given, receives per trial ``{rms_mm, conflict_J, assist_Ns, nfi}`` summed in
    the loop over the samples as recorded (the same definitions as :mod:`softnash_study.analysis.metrics`).

    ``dtype`` is the dtype of the recorded samples (float32 halves the memory of a large study;
    the controller and the physics compute in float64 either way).
    """
    if not specs:
        return []
    gains = gains or compute_gains(protocol)
    dt = protocol.trial.dt
    n = int(n_samples or protocol.trial.n_samples)
    B = len(specs)
    params_cache: dict[int, ParticipantParams] = {}
    plants: dict[int, tuple] = {}
    khs: dict[tuple, np.ndarray] = {}
    ops, G, k_uh = [], [], []
    Q = np.zeros((B, n, 3), dtype=dtype)  # targets, per trial contiguous
    QD = np.zeros((B, n, 3), dtype=dtype)
    for b, s in enumerate(specs):
        try:
            mg = gains.mode(s.mode)
        except KeyError:
            raise InputError(f"mode {s.mode!r} is not in the protocol (modes: {', '.join(protocol.mode_names)})") from None
        if s.participant_seed not in params_cache:
            params_cache[s.participant_seed] = draw_participant(protocol.population, s.participant_seed)
            plants[s.participant_seed] = true_plant(protocol, params_cache[s.participant_seed])
        params = params_cache[s.participant_seed]
        kh_key = (s.participant_seed, s.mode)
        if kh_key not in khs:
            khs[kh_key] = human_gains(protocol, params, mg, plant=plants[s.participant_seed])
        target, op = trial_inputs(protocol, mg, params, s.trial_seed, n, plant=plants[s.participant_seed],
                                  K_h=khs[kh_key])
        Q[b] = target.position
        QD[b] = target.velocity
        ops.append(op)
        G.append(mg.G)
        k_uh.append(mg.k_uh)
    started = now_iso()
    world = SimWorld(trials=ops, target=Q, sensor=protocol.device.sim, n_samples=n, chunk=chunk_length(protocol),
                     window=sensor_window(protocol), dt=dt, dtype=dtype)
    servo = ServoStep.for_protocol(protocol, G=np.array(G), k_uh=np.array(k_uh), target=Q, target_velocity=QD,
                                   record_human_command=False)
    rec = Recording(force=np.zeros((n, B, 3), dtype=dtype), force_cmd=np.zeros((n, B, 3), dtype=dtype),
                    flags=np.zeros((n, B), dtype=np.uint8), target=Q, sums=np.zeros((B, 3)))
    plant, servo_arrays = world.kernel_arrays(), servo.kernel_arrays()
    k = 0
    next_report = progress_every
    while k < n:
        # chunk boundaries: the participant's open-loop force, the servo's target term
        w_start, w_end = world.chunk_at(k)
        c_start, c_end = servo.chunk_at(k)
        k1 = min(n, w_end, c_end, next_report)
        run_steps(k, k1, c_start, w_start, servo_arrays, plant, rec)
        if progress is not None and k1 == next_report:
            progress(progress_every * B)
        if k1 >= next_report:
            next_report += progress_every
        k = k1
    if progress is not None and n % progress_every:
        progress((n % progress_every) * B)
    force, force_cmd, flags, sums = rec.force, rec.force_cmd, rec.flags, rec.sums
    faulted = (flags & FLAG_FAULT) != 0
    aborted_at = np.where(faulted.any(axis=0), faulted.argmax(axis=0), -1)
    ended = now_iso()
    flags |= (world.env.T > 0).astype(np.uint8) * np.uint8(FLAG_DEVIATING)
    time = np.arange(n) * dt
    out = []
    for b, s in enumerate(specs):
        m = n if aborted_at[b] < 0 else aborted_at[b] + 1
        mg = gains.mode(s.mode)
        # views into the batch's arrays (no copies: a large study stays within its memory budget)
        samples = {
            "time": time[:m],
            "timestamps": time[:m],
            "position": world.position[:m, b],
            "velocity": world.velocity[:m, b],
            "target": Q[b, :m],
            "target_velocity": QD[b, :m],
            "force": force[:m, b],
            "force_command": force_cmd[:m, b],
            "human_command": (k_uh[b] * world.velocity[:m, b]).astype(dtype),  # u_h = k_uh p' (as in ServoStep)
            "flags": flags[:m, b],
            "human_force": world.human_force_hist[:m, b],
        }
        op = ops[b]
        attrs = {
            "simulated": True,
            "abort_reason": "" if aborted_at[b] < 0 else "fault: non-finite value or velocity limit",
            "n_samples_planned": n,
            "deviation_onsets_s": np.array([d.onset_s for d in op.deviations]),
            "deviation_durations_s": np.array([d.duration_s for d in op.deviations]),
            "human_K_h": np.asarray(op.K_h),
            **params_cache[s.participant_seed].as_attrs(),
            **servo.passivity_attrs(b, flags[:m, b]),
        }
        if summaries is not None:
            if m == n:  # the loop's own sums over the samples as recorded
                assist = sums[b, 2] * dt
                summaries.append({"rms_mm": float(np.sqrt(sums[b, 0] / n) * 1e3), "conflict_J": float(sums[b, 1] * dt),
                                  "assist_Ns": float(assist),
                                  "nfi": float(sums[b, 1] * dt / assist) if assist > 0 else math.nan})
            else:
                from softnash_study.analysis.metrics import trial_metrics

                tm = trial_metrics(samples, dt=dt)
                summaries.append({"rms_mm": tm.rms_mm, "conflict_J": tm.conflict_J, "assist_Ns": tm.assist_Ns,
                                  "nfi": tm.nfi})
        out.append(TrialRecord(trial_index=s.trial_index, mode=s.mode, kind=mg.kind,
                               tau=math.nan if mg.tau is None else mg.tau, seed=s.trial_seed,
                               complete=bool(aborted_at[b] < 0), started=started, ended=ended,
                               sample_rate_hz=protocol.trial.sample_rate_hz, samples=samples, attrs=attrs))
    return out


def simulate_single(loaded_protocol: LoadedProtocol, *, mode: str, duration_s: Optional[float] = None,
                    trial_seed: int = 1, participant_seed: int = 0, dtype=np.float64) -> TrialRecord:
    """One simulated trial of ``mode`` (used by ``softnash preview`` and tests)."""
    p = loaded_protocol.protocol
    if mode not in p.mode_names:
        raise InputError(f"--mode: unknown mode {mode!r}, the protocol has {', '.join(p.mode_names)}")
    n = None if duration_s is None else max(1, int(round(duration_s * p.trial.sample_rate_hz)))
    if duration_s is not None and not duration_s > 0:
        raise InputError(f"--seconds: must be > 0, got {duration_s}")
    spec = TrialSpec(participant="SIM", participant_seed=participant_seed, trial_index=1, mode=mode, trial_seed=trial_seed)
    return simulate_batch(p, [spec], n_samples=n, dtype=dtype)[0]
