"""The simulated stylus and participant, as array code over a batch of trials.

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

:class:`SimDevice` is the same world with a batch of one behind the
:class:`~softnash_study.devices.base.Device` interface, for ``softnash run --device sim``.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from softnash_study.config.device import SimSettings
from softnash_study.control.estimator import DEFAULT_VELOCITY_WINDOW_S, window_samples
from softnash_study.devices.base import Device, DeviceInfo, force_bound
from softnash_study.errors import DeviceError, ModelError
from softnash_study.simulator.kernels import advance_kernel, measure_kernel, participant_chunk_kernel
from softnash_study.simulator.participant import OperatorTrial, participant_seed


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
    (:func:`~softnash_study.kernels.participant_chunk_kernel`)::

        F_vol[j] = a F_vol[j-1] + (1 - a) c[j]
        F_ol[j]  = F_vol[j] + e[j] k_co g[j]

    so a step is ``u = F + F_ol[j] - e[j] (k_co p + b_co p')`` and one product
    ``x <- [A | B] [x; u]`` per trial (:func:`~softnash_study.kernels.advance_kernel`).
    """

    def __init__(self, *, trials: Sequence[OperatorTrial], target: np.ndarray, sensor: SimSettings, n_samples: int,
                 chunk: int, window: int, dt: float, dtype=np.float64, history_rows: Optional[int] = None):
        B = len(trials)
        target = np.asarray(target)
        if target.shape[:2] != (B, int(n_samples)):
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
        self.drive_c = np.stack([t.drive_c for t in trials]).astype(float)
        self.xi_c = np.stack([t.xi_c for t in trials]).astype(float)
        self.offset_c = np.stack([t.offset_c for t in trials]).astype(float)
        self.env = np.stack([t.env for t in trials])  # (B, N) float32
        self.any_env = self.env.any(axis=0)
        self.F_ol = np.zeros((L, B, 3))
        self._chunk_start = -L
        self.sensor = sensor
        self._noisy = sensor.position_noise_m > 0 or sensor.velocity_noise_m_s > 0
        self._noise_scale = np.array([sensor.position_noise_m] * 3 + [sensor.velocity_noise_m_s] * 3)
        self._rngs = [np.random.default_rng(t.sensor_seed) for t in trials]
        self._noise = np.zeros((L, B, 6))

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

    # ------------------------------------------------------------------ chunks
    def _start_chunk(self, k: int) -> None:
        """The participant's open-loop force for steps k .. k+L-1 from the history at least D steps back."""
        L = min(self.chunk, self.n - k)
        self._chunk_start = k
        participant_chunk_kernel(k, L, self.state, self.D, self.x0_position, self.pred, self.K_h, self.drive_c,
                                 self.xi_c, self.offset_c, self.factor, self.noise_ratio, self.lag_a,
                                 self.F_vol, self.env, self.k_co, self.target, self.F_ol, self.human_force_hist, 0)
        if self._noisy:
            for b, rng in enumerate(self._rngs):
                self._noise[:L, b] = rng.standard_normal((L, 6)) * self._noise_scale


class SimDevice(Device):
    """The simulator behind the Device interface (a batch of one).

    Without a trial context (``prepare_trial``) nobody holds the stylus: it is the bare
    mass-damper of the protocol's stylus model (0.3 kg, 2 N s/m without a protocol), moved
    only by the forces sent to it.  With one, the simulated participant tracks that
    trial's target.  ``last_force`` is the last force the device received.

    Every velocity reading is the SDK's windowed estimate of the measured positions
    (:mod:`softnash_study.control.estimator`), held or unheld: the window is the protocol's
    ``device.velocity_window_ms`` (the SDK's 20 ms without a protocol, or ``velocity_window_s``).
    For the release test (:mod:`softnash_study.devices.release`) the unheld stylus can be
    the worst case: ``unheld_damping_Ns_per_m`` replaces the model's damping (0: none);
    :meth:`place` is the experimenter's hand.
    """

    backend = "sim"

    @classmethod
    def from_protocol(cls, protocol=None, *, participant=None, display=None, max_force_N=None,
                      opening=None) -> "SimDevice":
        """The simulator of ``protocol``; its participant is the one the study simulator draws for the
        ID ``participant`` (seed ``participant_seed(study.seed, participant)``; 0 without an ID)."""
        seed = participant_seed(protocol.study.seed, participant) if protocol is not None and participant else 0
        return cls(max_force_N=force_bound(protocol, max_force_N), protocol=protocol, participant_seed=seed)

    def __init__(self, *, max_force_N: float, protocol=None, participant_seed: int = 0, clock=None,
                 unheld_damping_Ns_per_m: Optional[float] = None, velocity_window_s: Optional[float] = None):
        super().__init__(max_force_N=max_force_N)
        self.protocol = protocol
        self.participant_seed = int(participant_seed)
        self.last_force = np.zeros(3)
        self._world: Optional[SimWorld] = None
        self._k = 0
        self._n = 0
        from softnash_study.config.protocol import as_vector3

        dt = 0.001 if protocol is None else protocol.trial.dt
        self._mass = 0.3 if protocol is None else as_vector3(protocol.stylus.mass_kg)
        self._dt = dt
        self.unheld(damping_Ns_per_m=(2.0 if protocol is None else as_vector3(protocol.stylus.damping_Ns_per_m))
                    if unheld_damping_Ns_per_m is None else unheld_damping_Ns_per_m,
                    velocity_window_s=velocity_window_s)
        self._placed = False  # the experimenter's hand has placed the unheld stylus (place)
        self._held = False  # ... and holds it during the current period
        self._x_bare = np.zeros(6)  # the unheld stylus: [p; p']
        self._t0 = 0.0
        import time

        self._clock = clock or time.monotonic

    def _open(self) -> DeviceInfo:
        self._t0 = self._clock()
        return DeviceInfo(backend="sim", model="simulated stylus + participant", simulated=True, max_force_N=12.0,
                          sdk_version=None, serial=None, extra={"forces_rendered": False})

    def _close(self) -> None:
        self._world = None

    def prepare_trial(self, context) -> None:
        """``context``: an object with ``operator`` (OperatorTrial), ``target`` (N, 3), ``n_samples``, ``chunk``."""
        if getattr(context, "operator", None) is None:
            self._world = None  # nobody holds the stylus
            return
        if self.protocol is None:
            raise DeviceError("sim: a protocol is needed to simulate a participant")
        self._world = SimWorld(trials=[context.operator], target=np.asarray(context.target)[None],
                                 sensor=self.protocol.device.sim, n_samples=context.n_samples, chunk=context.chunk,
                                 window=sensor_window(self.protocol), dt=self.protocol.trial.dt)
        self._k = 0
        self._n = context.n_samples

    def clock(self) -> float:
        """The simulator's clock since open (what :meth:`read` returns)."""
        return self._clock() - self._t0

    def _read(self, position_out: np.ndarray, velocity_out: np.ndarray) -> float:
        ts = self._clock() - self._t0  # the moment of the reading (before the simulator's own work)
        w = self._world
        if w is None or self._k >= self._n:  # v_hat = (p_k - p_{k-W}) / (W T), ring slot i = read k - W
            position_out[:] = self._x_bare[:3]
            velocity_out[:] = (self._x_bare[:3] - self._ring[self._ring_i]) / (self._W * self._dt)
            self._ring[self._ring_i] = self._x_bare[:3]
            self._ring_i = (self._ring_i + 1) % self._W
        else:
            m = w.measure(self._k)
            position_out[:] = m[0, :3]
            velocity_out[:] = m[0, 3:]
            self._x_bare[:3] = m[0, :3]  # where the participant lets go, at rest
            self._x_bare[3:] = 0.0
            self._ring[:] = m[0, :3]
        return ts

    def _write(self, force: np.ndarray) -> None:
        self.last_force[:] = force
        w = self._world
        if w is not None and self._k < self._n:
            w.advance(self._k, force[None, :])
            self._k += 1
        elif self._held:  # in the experimenter's hand for this period: it goes where the hand takes it
            self._held = False
        else:  # the unheld stylus: x <- A x + B F (exact ZOH of the stylus model)
            self._x_bare[:] = self._A_bare @ self._x_bare + self._B_bare @ force

    def unheld(self, *, damping_Ns_per_m, velocity_window_s: Optional[float] = None) -> None:
        """The unheld stylus: the protocol's mass with this damping (0: none), its velocity reading the
        SDK's estimate ``v_hat = (p_k - p_{k-W}) / (W T)`` with this window (None: the protocol's)."""
        from softnash_study.control.dynamics import stylus_model

        bare = stylus_model(self._mass, damping_Ns_per_m, self._dt)
        self._A_bare, self._B_bare = bare.A, bare.B
        if velocity_window_s is None:
            self._W = window_samples(DEFAULT_VELOCITY_WINDOW_S, self._dt) if self.protocol is None \
                else sensor_window(self.protocol)
        else:
            self._W = window_samples(velocity_window_s, self._dt)
        self._ring = np.zeros((self._W, 3))  # positions of the last W reads (the stylus starts at rest at 0)
        self._ring_i = 0

    def place(self, position: np.ndarray) -> None:
        """The experimenter's hand moves the unheld stylus to ``position`` (m) within one period and holds it
        there: the stylus moves with the hand (velocity = displacement / T); the fixture's force meanwhile
        acts on the hand.  The first placement fills the estimator's window (the handle was at rest there)."""
        if self._world is not None and self._k < self._n:
            raise DeviceError("sim: the stylus is held by the simulated participant")
        position = np.asarray(position, dtype=float)
        if not self._placed:
            self._ring[:] = position
            self._x_bare[3:] = 0.0
            self._placed = True
        else:
            self._x_bare[3:] = (position - self._x_bare[:3]) / self._dt
        self._x_bare[:3] = position
        self._held = True

    @property
    def human_force(self) -> np.ndarray:
        """The simulated participant's force at the last step (3,)."""
        w = self._world
        return np.asarray(w.human_force_hist[max(self._k - 1, 0), 0], dtype=float) if w is not None else np.zeros(3)
