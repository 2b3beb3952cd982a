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
from softnash_study.simulator.participant import (
    ParticipantParams,
    draw_participant,
    human_gains,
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


def trial_inputs(protocol: Protocol, mode: ModeGains, params: ParticipantParams, trial_seed: int, n: int, *,
                 plant=None, K_h=None, out=None):
    """Target path and the participant's precomputed trial for one trial (``out``: the target's buffers,
    see :func:`~softnash_study.config.targets.generate_target`)."""
    target = generate_target(target=protocol.target, workspace=protocol.safety.workspace, n_samples=n,
                             dt=protocol.trial.dt, seed=trial_seed, out=out)
    op = prepare_operator_trial(protocol=protocol, params=params, mode=mode, target=target, trial_seed=trial_seed,
                                plant=plant, K_h=K_h)
    return target, op


@dataclass
class _Inputs:
    """Per trial of a batch: the participant's trial, the mode's gains, the target path (Q, QD: (B, N, 3))."""

    ops: list
    G: list
    k_uh: list
    Q: np.ndarray
    QD: np.ndarray
    params: dict  # participant seed -> ParticipantParams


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
    n = int(n_samples or protocol.trial.n_samples)
    inp = _batch_inputs(protocol, specs, gains, n, dtype)
    started = now_iso()
    world = SimWorld(trials=inp.ops, target=inp.Q, sensor=protocol.device.sim, n_samples=n,
                     chunk=chunk_length(protocol), window=sensor_window(protocol), dt=protocol.trial.dt, dtype=dtype)
    servo = ServoStep.for_protocol(protocol, G=np.array(inp.G), k_uh=np.array(inp.k_uh), target=inp.Q,
                                   target_velocity=inp.QD, record_human_command=False)
    rec = Recording(force=np.zeros((n, len(specs), 3), dtype=dtype), force_cmd=np.zeros((n, len(specs), 3), dtype=dtype),
                    flags=np.zeros((n, len(specs)), dtype=np.uint8), target=inp.Q, sums=np.zeros((len(specs), 3)))
    _run(world, servo, rec, n, progress, progress_every)
    ended = now_iso()
    rec.flags[...] |= (world.env.T > 0).astype(np.uint8) * np.uint8(FLAG_DEVIATING)
    return [_record(protocol, gains, s, b, inp, world, servo, rec, n, dtype, started, ended, summaries)
            for b, s in enumerate(specs)]


def _batch_inputs(protocol: Protocol, specs: Sequence[TrialSpec], gains: StudyGains, n: int, dtype) -> _Inputs:
    """Each trial's participant (drawn once per participant), human gains (once per participant and mode),
    target path and prepared trial."""
    B = len(specs)
    inp = _Inputs(ops=[], G=[], k_uh=[], Q=np.zeros((B, n, 3), dtype=dtype), QD=np.zeros((B, n, 3), dtype=dtype),
                  params={})
    plants: dict[int, tuple] = {}
    khs: dict[tuple, np.ndarray] = {}
    for b, s in enumerate(specs):
        try:
            mg = gains.mode(s.mode)
        except KeyError:
            raise InputError(f"mode {s.mode!r} is not in the protocol (modes: {', '.join(protocol.mode_names)})") from None
        if s.participant_seed not in inp.params:
            inp.params[s.participant_seed] = draw_participant(protocol.population, s.participant_seed)
            plants[s.participant_seed] = true_plant(protocol, inp.params[s.participant_seed])
        params = inp.params[s.participant_seed]
        kh_key = (s.participant_seed, s.mode)
        if kh_key not in khs:
            khs[kh_key] = human_gains(protocol, params, mg, plant=plants[s.participant_seed])
        target, op = trial_inputs(protocol, mg, params, s.trial_seed, n, plant=plants[s.participant_seed],
                                  K_h=khs[kh_key])
        inp.Q[b] = target.position
        inp.QD[b] = target.velocity
        inp.ops.append(op)
        inp.G.append(mg.G)
        inp.k_uh.append(mg.k_uh)
    return inp


def _run(world: SimWorld, servo: ServoStep, rec: Recording, n: int, progress, progress_every: int) -> None:
    """The compiled step loop, a stretch at a time: up to the next participant chunk, target-term chunk or
    progress report."""
    B = rec.sums.shape[0]
    plant, servo_arrays = world.kernel_arrays(), servo.kernel_arrays()
    k = 0
    next_report = progress_every
    while k < n:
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


def _record(protocol: Protocol, gains: StudyGains, s: TrialSpec, b: int, inp: _Inputs, world: SimWorld,
            servo: ServoStep, rec: Recording, n: int, dtype, started: str, ended: str,
            summaries: Optional[list]) -> TrialRecord:
    """Trial ``b`` of the batch as a record: views into the batch's arrays (no copies: a large study stays
    within its memory budget), up to and including its first fault."""
    dt = protocol.trial.dt
    faulted = (rec.flags[:, b] & FLAG_FAULT) != 0
    m = int(faulted.argmax()) + 1 if faulted.any() else n
    mg = gains.mode(s.mode)
    time = np.arange(m) * dt
    samples = {
        "time": time,
        "timestamps": time,
        "position": world.position[:m, b],
        "velocity": world.velocity[:m, b],
        "target": inp.Q[b, :m],
        "target_velocity": inp.QD[b, :m],
        "force": rec.force[:m, b],
        "force_command": rec.force_cmd[:m, b],
        "human_command": (inp.k_uh[b] * world.velocity[:m, b]).astype(dtype),  # u_h = k_uh p' (as in ServoStep)
        "flags": rec.flags[:m, b],
        "human_force": world.human_force_hist[:m, b],
    }
    op = inp.ops[b]
    attrs = {
        "simulated": True,
        "abort_reason": "fault: non-finite value or velocity limit" if faulted.any() else "",
        "n_samples_planned": n,
        "deviation_onsets_s": np.array([d.onset_s for d in op.deviations]),
        "deviation_durations_s": np.array([d.duration_s for d in op.deviations]),
        "human_K_h": np.asarray(op.K_h),
        **inp.params[s.participant_seed].as_attrs(),
        **servo.passivity_attrs(b, rec.flags[:m, b]),
    }
    if summaries is not None:
        summaries.append(_summary(rec.sums[b], samples, m, n, dt))
    return TrialRecord(trial_index=s.trial_index, mode=s.mode, kind=mg.kind,
                       tau=math.nan if mg.tau is None else mg.tau, seed=s.trial_seed,
                       complete=not faulted.any(), started=started, ended=ended,
                       sample_rate_hz=protocol.trial.sample_rate_hz, samples=samples, attrs=attrs)


def _summary(sums: np.ndarray, samples: dict, m: int, n: int, dt: float) -> dict:
    """``{rms_mm, conflict_J, assist_Ns, nfi}`` of one trial: the loop's own sums over the samples as recorded,
    or, for a trial that ended early, the metrics of its samples."""
    if m == n:
        assist = sums[2] * dt
        return {"rms_mm": float(np.sqrt(sums[0] / n) * 1e3), "conflict_J": float(sums[1] * dt),
                "assist_Ns": float(assist), "nfi": float(sums[1] * dt / assist) if assist > 0 else math.nan}
    from softnash_study.analysis.metrics import trial_metrics

    tm = trial_metrics(samples, dt=dt)
    return {"rms_mm": tm.rms_mm, "conflict_J": tm.conflict_J, "assist_Ns": tm.assist_Ns, "nfi": tm.nfi}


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
