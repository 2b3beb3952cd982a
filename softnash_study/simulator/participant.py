"""The simulated participant: the person holding the stylus in the simulator.

The model and the sources of its numbers are in docs/simulated-participant.md.  In
short, the hand's force on the stylus is ``F_h = F_vol + F_int``:

- ``F_vol``, voluntary, from delayed perception (delay ``D``) with bandwidth-limited
  anticipation, through a first-order neuromuscular lag ``T_nm``, with
  signal-dependent motor noise and a low-passed remnant::

      p_hat = p(t - D) + a D p'(t - D)                    own position, extrapolated
      g_hat = g(t - D) + a D g'_f(t - D)                  aim point g = q + d, extrapolated
      c     = -K_h [p_hat - g_hat; p'(t - D) - g'_f(t - D)] + b_tot g'_f(t - D) + sat(K_fp d) + r(t)
      T_nm F_vol' + F_vol = c (1 + sigma_m xi(t))

  ``K_h`` is the human player's best response (an LQR with the cost l_h of the
  protocol's ``controller.human``) to the fixture's policy ``K_eff`` in that mode,
  on the hand-plus-stylus plant: weaker assistance, more human effort.
  ``g'_f`` is the aim velocity low-passed at ``anticipation_bandwidth_hz``;
  ``b_tot g'_f`` is the learned feedforward against the damping; ``K_fp d`` (the
  fixture's stiffness times the deliberate offset ``d``) is the force the operator
  learns it must add to hold an off-target aim against the fixture (saturated at
  the fixture's force limit, which the operator has felt).
- ``F_int``, intrinsic (undelayed) co-contraction during a deliberate deviation::

      F_int = e(t) (s - 1) (k_0 (g - p) - b_arm p')

  with ``e(t)`` the deviation envelope and ``s`` the stiffening factor.

The hand-arm mass and damping are added to the stylus's (the person is part of the
plant the device moves).  Deliberate deviations: Poisson onsets at
``deviation_rate_per_min``, each aiming ``deviation_amplitude_m`` off the target in
a random direction for ``deviation_duration_s``, with raised-cosine ramps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from softnash_study.config.protocol import Population, Protocol, as_vector3
from softnash_study.config.targets import (CoarseTarget, TargetPath, first_order_lowpass, hermite_weights,
                                           standard_normal_kernel, target_rows_kernel, upsample_factor)
from softnash_study.control.dynamics import stylus_model
from softnash_study.control.doubling import human_best_response_doubling
from softnash_study.control.modes import ModeGains, human_weights

#: baseline intrinsic hand stiffness scaled by (stiffening - 1) during deviations, N/m
#: (hand stiffness in posture control is 100-300 N/m: Mussa-Ivaldi et al. 1985; Perreault et al. 2001)
INTRINSIC_STIFFNESS_N_PER_M = 150.0
#: ramp of a deliberate deviation, s
DEVIATION_RAMP_S = 0.3


def participant_seed(study_seed: int, participant_id: str) -> int:
    """Seed of a simulated participant, from the study seed and the participant id."""
    ss = np.random.SeedSequence([int(study_seed), *participant_id.encode("utf-8")])
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


@dataclass(frozen=True)
class ParticipantParams:
    """One simulated participant, drawn from the protocol's population."""

    seed: int
    delay_s: float
    neuromuscular_lag_s: float
    motor_noise_ratio: float
    remnant_N: float
    anticipation: float
    anticipation_bandwidth_hz: float
    effort_scale: float
    arm_mass_kg: float
    arm_damping_Ns_per_m: float
    deviation_rate_per_min: float
    stiffening: float

    def as_attrs(self) -> dict:
        return {f"participant_{k}": float(v) if k != "seed" else int(v) for k, v in self.__dict__.items()}


def draw_participant(population: Population, seed: int) -> ParticipantParams:
    """Draw each parameter uniformly from its [low, high] range with ``default_rng(seed)``."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))
    names = ["delay_s", "neuromuscular_lag_s", "motor_noise_ratio", "remnant_N", "anticipation",
             "anticipation_bandwidth_hz", "effort_scale", "arm_mass_kg", "arm_damping_Ns_per_m",
             "deviation_rate_per_min", "stiffening"]
    vals = {n: float(rng.uniform(*getattr(population, n))) for n in names}
    return ParticipantParams(seed=int(seed), **vals)


@dataclass(frozen=True)
class Deviation:
    onset_s: float
    duration_s: float
    offset_m: tuple[float, float, float]


def draw_deviations(*, rng: np.random.Generator, duration_s: float, rate_per_min: float,
                    duration_range: list[float], amplitude_range: list[float]) -> list[Deviation]:
    """Poisson onsets (none in the first 2 s and the last 1 s), non-overlapping, random directions."""
    out: list[Deviation] = []
    if rate_per_min <= 0:
        return out
    mean_gap = 60.0 / rate_per_min
    t = 2.0 + rng.exponential(mean_gap)
    while True:
        dur = float(rng.uniform(*duration_range))
        direction = rng.standard_normal(3)
        direction /= max(np.linalg.norm(direction), 1e-12)
        amp = float(rng.uniform(*amplitude_range))
        if t + dur > duration_s - 1.0:
            break
        out.append(Deviation(onset_s=float(t), duration_s=dur, offset_m=tuple((amp * direction).tolist())))
        t += dur + 0.5 + rng.exponential(mean_gap)
    return out


@njit(cache=True, nogil=True)
def ramps_kernel(t0, t1, ramp, tt, e, de):
    """Raised-cosine ramps up over ``[t0, t0 + ramp]`` and down over ``[t1 - ramp, t1]``, at the times ``tt``::

        up = clip((t - t0) / ramp, 0, 1),  down = clip((t1 - t) / ramp, 0, 1)
        e  = min((1 - cos(pi up)) / 2, (1 - cos(pi down)) / 2)
        e' = [up < 1] pi / (2 ramp) sin(pi up) - [down < 1] pi / (2 ramp) sin(pi down)

    into ``e`` (and ``de`` unless None), in numpy's order of operations (``math.cos`` and ``math.sin`` are
    numpy's here, value for value: tests/simulator/test_setup_kernels.py)."""
    rate = 0.5 * np.pi / ramp
    flat = 0.5 * (1.0 - math.cos(np.pi * 1.0))  # a ramp's value where it is clipped at 1 (the plateau), once
    for k in range(tt.shape[0]):
        up = min(max((tt[k] - t0) / ramp, 0.0), 1.0)
        down = min(max((t1 - tt[k]) / ramp, 0.0), 1.0)
        e_up = flat if up == 1.0 else 0.5 * (1.0 - math.cos(np.pi * up))
        e_down = flat if down == 1.0 else 0.5 * (1.0 - math.cos(np.pi * down))
        e[k] = min(e_up, e_down)
        if de is not None:
            a = rate * math.sin(np.pi * up) if up < 1.0 else 0.0
            b = rate * math.sin(np.pi * down) if down < 1.0 else 0.0
            de[k] = a - b


def _first_sample_at(t: float, n: int, dt: float, *, inclusive: bool) -> int:
    """The first ``k`` in ``0 .. n`` with ``k dt >= t`` (``inclusive``) or ``k dt > t``: what ``searchsorted`` finds
    in ``arange(n) * dt``, from the products ``k dt`` themselves (no time axis of the whole trial)."""
    k = min(n, max(0, int(np.ceil(t / dt))))
    def before(j: int) -> bool:  # sample j lies before the bound
        return j * dt < t if inclusive else j * dt <= t
    while k > 0 and not before(k - 1):
        k -= 1
    while k < n and before(k):
        k += 1
    return k


def deviation_signals(deviations: list[Deviation], n: int, dt: float, M: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The offset ``d(t)`` and its derivative at the coarse samples ``t = min(i M, n - 1) dt`` (``(N_c, 3)`` each)
    and the envelope ``e(t)`` in [0, 1] at the servo samples ``t = k dt``, ``k < n``, as float32 (N,); each
    deviation's samples are ``t0 <= t <= t1`` (tests/simulator/test_setup_kernels.py: numpy's values at the whole time axis), computed there only."""
    n_c = -(-n // M) + 1
    t_c = np.minimum(np.arange(n_c) * M, n - 1) * dt
    d_c, dd_c = np.zeros((n_c, 3)), np.zeros((n_c, 3))
    env = np.zeros(n, dtype=np.float32)
    if deviations:
        spec = np.zeros((len(deviations), 10))  # t0, t1, ramp, servo steps lo, hi, coarse samples lo, hi, offset
        for j, dev in enumerate(deviations):
            t0, t1 = dev.onset_s, dev.onset_s + dev.duration_s
            spec[j, :7] = (t0, t1, min(DEVIATION_RAMP_S, dev.duration_s / 2),
                           _first_sample_at(t0, n, dt, inclusive=True), _first_sample_at(t1, n, dt, inclusive=False),
                           np.searchsorted(t_c, t0, "left"), np.searchsorted(t_c, t1, "right"))
            spec[j, 7:] = dev.offset_m
        deviations_kernel(spec, t_c, dt, d_c, dd_c, env)
    return d_c, dd_c, env


@dataclass
class OperatorTrial:
    """Everything the simulated stylus needs for one trial of one participant.

    The slow open-loop signals are kept at the coarse rate (``factor`` servo samples per
    coarse sample) and interpolated a chunk at a time by the simulator; only the deviation
    envelope is kept per servo sample.
    """

    A: np.ndarray  # (6, 6) true plant, hand + stylus
    B: np.ndarray  # (6, 3)
    K_h: np.ndarray  # (3, 6)
    delay_steps: int
    prediction_s: float  # a * D
    lag_a: float  # exp(-dt / T_nm)
    motor_noise: float
    factor: int  # servo samples per coarse sample
    drive_c: np.ndarray  # (N_c, 3): K_h [g_hat; g'_f] + b_tot g'_f + sat(K_fp d) + remnant, not yet delayed
    xi_c: np.ndarray  # (N_c, 3) standard normal motor noise, held over each coarse sample
    offset_c: np.ndarray  # (N_c, 3) deliberate offset d of the aim point g = q + d
    env: np.ndarray  # (N,) float32 deviation envelope
    k_co: float  # (s - 1) k_0
    b_co: float  # (s - 1) b_arm
    deviations: list[Deviation]
    sensor_seed: int  # seed of the trial's sensor-noise stream


def true_plant(protocol: Protocol, params: ParticipantParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH model of hand + stylus (with the simulator's mass/damping mismatch); also returns b_tot."""
    sim = protocol.device.sim
    m = as_vector3(protocol.stylus.mass_kg) * sim.mass_scale + params.arm_mass_kg
    b = as_vector3(protocol.stylus.damping_Ns_per_m) * sim.damping_scale + params.arm_damping_Ns_per_m
    model = stylus_model(m, b, protocol.trial.dt)
    return model.A, model.B, b


def human_gains(protocol: Protocol, params: ParticipantParams, mode: ModeGains, *, plant: tuple | None = None) -> np.ndarray:
    """``K_h``: the human's LQR best response (cost l_h, R_h scaled by effort_scale) to the fixture ``K_eff``,
    on the hand + stylus plant (``plant``: :func:`true_plant`, computed if not given).  Its DARE is solved by
    doubling (:mod:`softnash_study.control.doubling`, residual-checked): a power analysis solves thousands."""
    A, B, _ = plant if plant is not None else true_plant(protocol, params)
    Q_h, R_h = human_weights(protocol.controller, params.effort_scale)
    return human_best_response_doubling(np.asarray(mode.K_eff), A=A, B=B, Q_h=Q_h, R_h=R_h)


def prepare_operator_trial(*, protocol: Protocol, params: ParticipantParams, mode: ModeGains,
                           target: TargetPath | CoarseTarget, trial_seed: int, plant: tuple | None = None,
                           K_h: np.ndarray | None = None) -> OperatorTrial:
    """Precompute the open-loop parts of the participant's behaviour for one trial.

    ``target`` is the trial's path at the servo rate, or before upsampling (the same numbers: only its coarse
    samples' rows are needed here).  ``plant`` (:func:`true_plant`) and ``K_h`` (:func:`human_gains`) may be
    passed in when already computed for this participant (and mode).
    """
    dt = protocol.trial.dt
    n = target.n if isinstance(target, CoarseTarget) else target.position.shape[0]
    rng = np.random.default_rng(np.random.SeedSequence([int(trial_seed), int(params.seed), 0x0FE1]))
    pop = protocol.population
    devs = draw_deviations(rng=rng, duration_s=n * dt, rate_per_min=params.deviation_rate_per_min,
                           duration_range=pop.deviation_duration_s, amplitude_range=pop.deviation_amplitude_m)
    A, B, b_tot = plant if plant is not None else true_plant(protocol, params)
    if K_h is None:
        K_h = human_gains(protocol, params, mode, plant=(A, B, b_tot))
    D = max(1, int(round(params.delay_s / dt)))
    pred = params.anticipation * params.delay_s
    # The slow open-loop signals are computed at the coarse rate and upsampled (linear
    # interpolation: all of them are low-passed at <= a few Hz; the coarse rate is 100 Hz).
    M = upsample_factor(dt)
    hc = M * dt
    n_c = -(-n // M) + 1
    d_c, dd_c, env = deviation_signals(devs, n, dt, M)  # the offset is needed at the coarse samples only
    # the aim velocity g' = q' + d' low-passed (bandwidth-limited estimate) and the extrapolated aim point
    af = np.exp(-2 * np.pi * params.anticipation_bandwidth_hz * hc)
    gd_f, g_hat = np.empty((n_c, 3)), np.empty((n_c, 3))
    if isinstance(target, CoarseTarget):  # the path's rows at the coarse samples' steps, computed
        q_r, qd_r = np.empty((n_c, 3)), np.empty((n_c, 3))
        target_rows_kernel(target.q_c, target.dq_c, target.factor, hermite_weights(target.factor, target.h),
                           target.centre, target.blend_s, target.blend_ds, np.minimum(np.arange(n_c) * M, n - 1), q_r, qd_r)
        aim_kernel(q_r, qd_r, 1, d_c, dd_c, pred, af, gd_f, g_hat)
    else:
        aim_kernel(target.position, target.velocity, M, d_c, dd_c, pred, af, gd_f, g_hat)
    # the drive from the (delayed) view of the aim: K_h [g_hat; g'_f] + b_tot g'_f + sat(K_fp d).
    # K_fp d is the fixture force the operator expects at the offset aim; the operator has felt the
    # fixture's force limit, so the expected force saturates at safety.max_force_N
    K_fp = np.asarray(mode.K_eff)[:, :3]
    # remnant: white noise low-passed at 1 Hz, scaled to remnant_N
    rem = _lowpass(_normals(rng, n_c), np.exp(-2 * np.pi * 1.0 * hc))
    drive_c = np.empty((n_c, 3))
    drive_kernel(_rows_times(d_c, K_fp), float(protocol.safety.max_force_N), _rows_times(g_hat, K_h[:, :3]),
                 _rows_times(gd_f, K_h[:, 3:]), gd_f, np.asarray(b_tot, dtype=float), rem,
                 params.remnant_N / max(rem.std(), 1e-12), drive_c)
    xi_c = _normals(rng, n_c)  # after the remnant's: the order of the trial's stream
    s1 = params.stiffening - 1.0
    return OperatorTrial(A=A, B=B, K_h=K_h, delay_steps=D, prediction_s=pred,
                         lag_a=float(np.exp(-dt / max(params.neuromuscular_lag_s, 1e-6))),
                         motor_noise=params.motor_noise_ratio, factor=M, drive_c=drive_c,
                         xi_c=xi_c, offset_c=d_c, env=env,
                         k_co=s1 * INTRINSIC_STIFFNESS_N_PER_M, b_co=s1 * params.arm_damping_Ns_per_m,
                         deviations=devs, sensor_seed=int(rng.integers(0, 2**31 - 1)))


@njit(cache=True, nogil=True)
def deviations_kernel(spec, t_c, dt, d_c, dd_c, env):
    """Each deviation's envelope (:func:`ramps_kernel`) at the servo steps ``lo .. hi-1`` (``t = k dt``) into ``env``,
    and ``d = e offset``, ``d' = e' offset`` at its coarse samples into ``d_c``, ``dd_c``."""
    for j in range(spec.shape[0]):
        t0, t1, ramp = spec[j, 0], spec[j, 1], spec[j, 2]
        lo, hi, clo, chi = int(spec[j, 3]), int(spec[j, 4]), int(spec[j, 5]), int(spec[j, 6])
        tt = np.empty(max(hi - lo, 0))
        for k in range(lo, hi):
            tt[k - lo] = k * dt
        e = np.empty_like(tt)
        ramps_kernel(t0, t1, ramp, tt, e, None)
        for k in range(lo, hi):
            env[k] = np.float32(e[k - lo])
        tc = t_c[clo:chi].copy()
        ec, dec = np.empty_like(tc), np.empty_like(tc)
        ramps_kernel(t0, t1, ramp, tc, ec, dec)
        for i in range(chi - clo):
            for a in range(3):
                d_c[clo + i, a] = ec[i] * spec[j, 7 + a]
                dd_c[clo + i, a] = dec[i] * spec[j, 7 + a]


@njit(cache=True, nogil=True)
def aim_kernel(pos, vel, M, d_c, dd_c, pred, af, gd_f, g_hat):
    """At the coarse samples ``i`` (servo step ``r = min(i M, n - 1)``): the aim velocity ``g' = q'[r] + d'``, low-passed
    ``g'_f[i] = z + (1 - af) g'[i]``, ``z = af g'_f[i]`` (started at ``z = af g'[0]``: no start transient), and the
    extrapolated aim point ``g_hat = (q[r] + d) + a D g'_f``, in the order numpy computed them."""
    n = pos.shape[0]
    b0 = 1.0 - af
    for a in range(3):
        z = af * (vel[0, a] + dd_c[0, a])
        for i in range(gd_f.shape[0]):
            r = min(i * M, n - 1)
            y = z + b0 * (vel[r, a] + dd_c[i, a])
            z = af * y
            gd_f[i, a] = y
            g_hat[i, a] = (pos[r, a] + d_c[i, a]) + pred * y


@njit(cache=True, nogil=True)
def drive_kernel(comp, max_force, Kp_g, Kv_g, gd_f, b_tot, rem, rem_scale, out):
    """``drive = ((K_h,p g_hat + K_h,v g'_f) + b_tot g'_f) + sat(K_fp d) + remnant``: ``comp = K_fp d`` scaled to at most
    ``max_force`` per row, the remnant ``rem`` scaled by ``rem_scale`` (numpy's order of operations)."""
    for i in range(comp.shape[0]):
        c0, c1, c2 = comp[i, 0], comp[i, 1], comp[i, 2]
        cn = np.sqrt((c0 * c0 + c1 * c1) + c2 * c2)
        s = min(1.0, max_force / max(cn, 1e-12))
        for a in range(3):
            out[i, a] = (((Kp_g[i, a] + Kv_g[i, a]) + gd_f[i, a] * b_tot[a]) + comp[i, a] * s) + rem[i, a] * rem_scale


def _normals(rng: np.random.Generator, n: int) -> np.ndarray:
    """``rng.standard_normal((n, 3))``: the same draws, compiled (:func:`~softnash_study.config.targets.standard_normal_kernel`)."""
    out = np.empty((n, 3))
    standard_normal_kernel(rng, out)
    return out


def _rows_times(x: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``x @ M.T`` for ``x`` (N, 3) and a 3x3 ``M`` (a contiguous copy keeps numpy on its fast path)."""
    return x @ np.ascontiguousarray(M.T)


def _lowpass(x: np.ndarray, a: float) -> np.ndarray:
    """First-order low-pass ``y[k] = a y[k-1] + (1 - a) x[k]`` started at ``y[-1] = x[0]`` (no start transient)."""
    return first_order_lowpass(x, a, a * x[0])
