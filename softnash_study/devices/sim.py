"""The simulator behind the Device interface: ``softnash run --device sim``.

:class:`SimDevice` is a :class:`~softnash_study.simulator.world.SimWorld` of one trial
(stylus, sensor and the simulated participant) read and driven one servo step at a time by
the session's trial loop (:mod:`softnash_study.servo.trial`), exactly as the batch simulator
drives the same world, so a trial gives identical samples either way.  Between trials nobody
holds the stylus: it is the bare mass-damper of the protocol's stylus model.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from softnash_study.control.estimator import DEFAULT_VELOCITY_WINDOW_S, window_samples
from softnash_study.devices.base import Device, DeviceInfo, TrialContext, force_bound
from softnash_study.errors import DeviceError
from softnash_study.simulator.participant import draw_participant, participant_seed, prepare_operator_trial
from softnash_study.simulator.world import SimWorld, chunk_length, sensor_window


class SimDevice(Device):
    """The simulator behind the Device interface (a batch of one).

    Its simulated participant is the one the study simulator draws for the same participant ID
    (``participant_seed``); :meth:`prepare_trial` builds that person's trial from the target, the mode
    and the trial seed.  Without a trial context (``prepare_trial(None)``, or before any) nobody holds the stylus: it is the bare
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
        self._params = None  # the simulated participant, drawn at the first trial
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

    def prepare_trial(self, context: Optional[TrialContext]) -> None:
        """Brief the simulated participant for this trial (target path, mode, trial seed); ``None``: let go.

        The participant is drawn from the protocol's population with ``participant_seed`` once, at the
        first trial (:meth:`from_protocol` derives the seed from the participant ID as the study simulator
        does), and tracks each trial's target in that trial's mode."""
        if context is None:
            self._world = None  # nobody holds the stylus
            return
        p = self.protocol
        if p is None:
            raise DeviceError("sim: a protocol is needed to simulate a participant")
        if self._params is None:
            self._params = draw_participant(p.population, self.participant_seed)
        op = prepare_operator_trial(protocol=p, params=self._params, mode=context.mode, target=context.target,
                                    trial_seed=context.seed)
        self._world = SimWorld(trials=[op], target=np.asarray(context.target.position)[None], sensor=p.device.sim,
                               n_samples=context.n_samples, chunk=chunk_length(p), window=sensor_window(p),
                               dt=p.trial.dt)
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
