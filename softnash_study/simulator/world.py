"""The simulated world: stylus, sensor and participant, as array code over a batch of trials.

:class:`SimWorld` advances ``B`` trials together: the true plant (hand + stylus,
exact ZOH, with the protocol's mass/damping mismatch), the sensor (white noise and
quantisation of the readings) and the simulated participant of
:mod:`softnash_study.simulator.participant`.  Per step ``k``::

    measure(k):   p_m = Q(p + n_p)                          -> history[k]
                  v_m = (p_m[k] - p_m[k-W]) / (W T) + n_v   the SDK's windowed estimate
    advance(k, F):
        F_vol = a F_vol + (1 - a) c[k]                      neuromuscular lag (c: voluntary command)
        F_int = e[k] (k_co (g[k] - p) - b_co v)             co-contraction during deviations
        x     = A x + B (F + F_vol + F_int)

The voluntary command depends on the state ``D`` samples ago only, so it is
computed for ``L <= D`` samples at a time from the recorded history (one chunk:
``c = -K_h [p(t-D) + aD v(t-D); v(t-D)] + drive(t)``, times ``1 + sigma xi``).
``L`` is fixed by the protocol (the shortest delay of the population), not by the
batch, so a trial gives identical samples alone or inside any batch.

The sim device (:class:`~softnash_study.devices.sim.SimDevice`) is the same world with a
batch of one behind the :class:`~softnash_study.devices.base.Device` interface, for
``softnash run --device sim``; the batch simulator (:mod:`softnash_study.simulator.batch`)
and the metrics-only fast path drive it through the compiled step loops, handing them
the world's buffers as :class:`~softnash_study.simulator.kernels.PlantArrays` and
:class:`~softnash_study.simulator.kernels.ParticipantArrays`.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from softnash_study.config.device import SimSettings
from softnash_study.control.estimator import window_samples
from softnash_study.errors import ModelError
from softnash_study.simulator.kernels import (
    ParticipantArrays,
    PlantArrays,
    advance_kernel,
    measure_kernel,
    participant_chunk_kernel,
)
from softnash_study.simulator.participant import OperatorTrial


def sensor_window(protocol) -> int:
    """``W``: the protocol's velocity-estimator window (``device.velocity_window_ms``) in servo samples."""
    return window_samples(protocol.device.velocity_window / 1000.0, protocol.trial.dt)


def chunk_length(protocol) -> int:
    """Samples of voluntary command computed at once: the population's shortest delay (>= 1)."""
    return max(1, int(np.floor(protocol.population.delay_s[0] * protocol.trial.sample_rate_hz)))


class SimWorld:
    """``B`` simulated trials of ``n_samples`` steps each.

    Parameters
    ----------
    trials
        One :class:`~softnash_study.simulator.participant.OperatorTrial` per batch member.
    start
        ``(B, 3)`` initial stylus positions (at rest), m.
    sensor
        The protocol's ``device.sim`` settings (noise, quantisation).
    chunk
        :func:`chunk_length` of the protocol.
    window, dt
        The velocity estimator's window ``W`` in samples (:func:`sensor_window`) and the servo
        period ``T``, s: the velocity reading is the SDK's ``(p_m[k] - p_m[k-W]) / (W T)`` of
        the measured positions (:func:`~softnash_study.simulator.kernels.measure_kernel`).
    dtype
        dtype of the recorded history (float32 for large simulated studies).
    history_rows
        Rows of the history arrays (default: the whole trial).  Fewer rows only for a caller
        that keeps a sliding window itself (:mod:`softnash_study.simulator.fastpath`).

    Notes
    -----
    Within a chunk everything the participant does open loop is computed at once
    (:func:`~softnash_study.simulator.kernels.participant_chunk_kernel`)::

        F_vol[j] = a F_vol[j-1] + (1 - a) c[j]
        F_ol[j]  = F_vol[j] + e[j] k_co g[j]

    so a step is ``u = F + F_ol[j] - e[j] (k_co p + b_co p')`` and one product
    ``x <- [A | B] [x; u]`` per trial (:func:`~softnash_study.simulator.kernels.advance_kernel`).
    """

    def __init__(self, *, trials: Sequence[OperatorTrial], target: np.ndarray, sensor: SimSettings, n_samples: int,
                 chunk: int, window: int, dt: float, dtype=np.float64, history_rows: Optional[int] = None):
        B = len(trials)
        target = np.asarray(target)
        if target.shape[0] != B or target.shape[1] not in (int(n_samples), history_rows):
            raise ValueError(f"target: expected ({B}, {n_samples}, 3) but found {target.shape}")
        start = target[:, 0].astype(float)
        self.B, self.n = B, int(n_samples)
        if min(t.delay_steps for t in trials) < chunk:
            raise ValueError("chunk must not exceed the shortest delay")
        self.chunk = L = int(chunk)
        self.AB = np.stack([np.hstack([t.A, t.B]) for t in trials])  # (B, 6, 9)
        self.K_h = np.stack([t.K_h for t in trials])  # (B, 3, 6)
        self.D = np.array([t.delay_steps for t in trials])
        self.pred = np.array([t.prediction_s for t in trials])
        self.lag_a = np.array([t.lag_a for t in trials])
        self.noise_ratio = np.array([t.motor_noise for t in trials])
        eye = np.eye(3)
        self.K_co = np.stack([np.hstack([t.k_co * eye, t.b_co * eye]) for t in trials])  # (B, 3, 6)
        self.k_co = np.array([t.k_co for t in trials])
        self.xu = np.zeros((B, 9))  # [x; u]: the true state and the total force on the stylus
        self.xu[:, :3] = start
        self.x0_position = np.ascontiguousarray(np.array(start, dtype=float).reshape(B, 3))
        self._m = np.zeros((B, 6))  # the measurement (float64, contiguous)
        if not (int(window) >= 1 and dt > 0):
            raise ModelError(f"sim: velocity window must be >= 1 sample and dt > 0, got W = {window}, dt = {dt}")
        self.window = int(window)
        self.WT = self.window * float(dt)  # W T, s
        self.ring = np.zeros((B, self.window, 3))  # the estimator's last W measured positions
        self.F_vol = np.zeros((B, 3))  # at the end of the last chunk
        # recorded (measured) state [p, p'] (N, B, 6): the participant perceives it with a delay.
        # ``history_rows`` < N: a caller that runs its own loop over a sliding window of the history
        # (the metrics-only fast path); measure() and advance() need the whole trial's rows
        rows = self.n if history_rows is None else int(history_rows)
        self.state = np.zeros((rows, B, 6), dtype=dtype)
        self.human_force_hist = np.zeros((rows, B, 3), dtype=dtype)
        # open-loop signals: coarse (B, N_c, 3) and interpolated a chunk at a time; the envelope per sample
        self.factor = trials[0].factor
        if any(t.factor != self.factor for t in trials):
            raise ValueError("all trials of a batch must share the coarse rate")
        self.target = target  # (B, N, 3), a reference
        self.drive_c = np.asarray(np.stack([t.drive_c for t in trials]), dtype=float)  # (no second copy)
        self.xi_c = np.asarray(np.stack([t.xi_c for t in trials]), dtype=float)
        self.offset_c = np.asarray(np.stack([t.offset_c for t in trials]), dtype=float)
        self.env = np.stack([t.env for t in trials])  # (B, N) float32
        self.any_env = self.env.any(axis=0)
        self.F_ol = np.zeros((L, B, 3))
        self._chunk_start = -L
        self.sensor = sensor
        self._noisy = sensor.position_noise_m > 0 or sensor.velocity_noise_m_s > 0
        self._noise_scale = np.array([sensor.position_noise_m] * 3 + [sensor.velocity_noise_m_s] * 3)
        self._rngs = [np.random.default_rng(t.sensor_seed) for t in trials]
        self._noise = np.zeros((L, B, 6))
        self._who = self.participant_arrays()

    @property
    def position(self) -> np.ndarray:
        return self.state[:, :, :3]

    @property
    def velocity(self) -> np.ndarray:
        return self.state[:, :, 3:]

    # ------------------------------------------------------------------ per step
    def measure(self, k: int) -> np.ndarray:
        """Sensor reading ``[p, p']`` ``(B, 6)`` at step ``k`` (float64; a buffer valid until the next call).

        It is also recorded in the history (in the history's dtype), where the participant perceives it.
        """
        j = k - self._chunk_start
        if j >= self.chunk:
            self._start_chunk(k)
            j = 0
        measure_kernel(self.xu, self._noise[j], self._noisy, self.sensor.quantization_m, k, self.ring, self.WT,
                       self._m, self.state[k])
        return self._m

    def advance(self, k: int, force: np.ndarray) -> None:
        """Apply the fixture's ``force`` (B, 3) during step ``k`` and integrate to ``k + 1``."""
        advance_kernel(force, self.F_ol[k - self._chunk_start], self.env, k, self.any_env[k], self.K_co, self.AB,
                       self.xu, self.human_force_hist[k])

    # ------------------------------------------------------------------ compiled loops
    def kernel_arrays(self) -> PlantArrays:
        """This world's sensor and plant buffers for a compiled step loop (views, written in place)."""
        return PlantArrays(F_ol=self.F_ol, noise=self._noise, noisy=bool(self._noisy), q=float(self.sensor.quantization_m),
                           ring=self.ring, WT=self.WT, xu=self.xu, m=self._m, state=self.state, env=self.env,
                           any_env=self.any_env, K_co=self.K_co, AB=self.AB, hist=self.human_force_hist)

    def participant_arrays(self) -> ParticipantArrays:
        """This world's simulated participants for :func:`~softnash_study.simulator.kernels.participant_chunk_kernel`."""
        return ParticipantArrays(D=self.D, x0=self.x0_position, pred=self.pred, K_h=self.K_h, drive_c=self.drive_c,
                                 xi_c=self.xi_c, offset_c=self.offset_c, factor=int(self.factor),
                                 noise_ratio=self.noise_ratio, lag_a=self.lag_a, F_vol=self.F_vol, env=self.env,
                                 k_co=self.k_co, target=self.target)

    def chunk_at(self, k: int) -> tuple[int, int]:
        """``(start, end)``: the participant chunk holding step ``k``, computed first if needed (steps in order)."""
        if k - self._chunk_start >= self.chunk:
            self._start_chunk(k)
        return self._chunk_start, self._chunk_start + self.chunk

    def _start_chunk(self, k: int) -> None:
        """The participant's open-loop force for steps k .. k+L-1 from the history at least D steps back."""
        L = min(self.chunk, self.n - k)
        self._chunk_start = k
        participant_chunk_kernel(k, L, self._who, self.state, self.F_ol, self.human_force_hist, 0, 0)
        if self._noisy:
            for b, rng in enumerate(self._rngs):
                self._noise[:L, b] = rng.standard_normal((L, 6)) * self._noise_scale
