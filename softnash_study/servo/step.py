"""The servo step: controller + safety, array code over a leading batch axis.

One code path: a hardware session runs a batch of one in real time; the study
simulator runs many trials as one batch as fast as the CPU allows.  Per step and
per batch member ``b``::

    z   = [p - q; p' - q'; p']                   (9,)   error state and velocity
    F_c = G_b z                                  (3,)   controller (every mode is linear, see control.modes)
    u_h = k_uh p'                                        human command (recorded)

then the safety layer (shared by all backends)::

    fault  = any non-finite p, p', F_c  or  ||p'|| > max_velocity      -> F = 0, trial aborts
    F      = F_c * min(1, F_max / ||F_c||)                              (clip, flag 'clipped')
    F      = w[k] F                                                     (fade envelope, flag 'fading')
    late   -> F = 0                                                     (watchdog, flag 'late')
    passivity (observe/control): the fixture's energy per axis, flags 64/128, control adds damping
                                                                        (servo/passivity.py, docs/controller.md 10)

``w[k]`` is a raised cosine rising over ``fade_in_s`` and falling over
``fade_out_s`` (:func:`fade_envelope`): continuous, zero at the first sample, no
jump at the start or the end.

:class:`ServoStep` preallocates every buffer once; :meth:`ServoStep.step` runs the
compiled kernel on them and allocates nothing.
"""

from __future__ import annotations

import numpy as np

from softnash_study.records import FLAG_FADING, FLAG_LATE
from softnash_study.servo.kernel import PO_F_PREV, PO_FPC_PREV, ServoArrays, servo_kernel, target_term_kernel
from softnash_study.servo.passivity import new_state, passivity_mode, trial_attrs


def fade_envelope(n_samples: int, dt: float, fade_in_s: float, fade_out_s: float) -> np.ndarray:
    """Raised-cosine force envelope ``w[k]`` in [0, 1]: 0 at k = 0, 1 in the middle, 0 at the last sample.

    With ``n_in = round(fade_in_s / dt)`` and ``n_out = round(fade_out_s / dt)`` samples::

        w[k]         = (1 - cos(pi k / n_in)) / 2      for k < n_in
        w[n - 1 - k] = (1 - cos(pi k / n_out)) / 2     for k < n_out

    (the smaller of the two where they overlap).  The same sample counts define the
    ``fading`` flag, so the flag and the envelope agree exactly.
    """
    w = np.ones(n_samples)
    n_in = min(n_samples, int(round(fade_in_s / dt)))
    n_out = min(n_samples, int(round(fade_out_s / dt)))
    if n_in > 0:
        k = np.arange(n_in)
        w[:n_in] = 0.5 * (1.0 - np.cos(np.pi * k / n_in))
    if n_out > 0:
        k = np.arange(n_out)
        tail = 0.5 * (1.0 - np.cos(np.pi * k / n_out))[::-1]
        w[n_samples - n_out:] = np.minimum(w[n_samples - n_out:], tail)
    return w


def clip_force(force: np.ndarray, max_force: float) -> tuple[np.ndarray, np.ndarray]:
    """Reference implementation (allocating): ``F * min(1, F_max / ||F||)`` per row, and the clipped mask."""
    n = np.linalg.norm(force, axis=-1)
    scale = np.where(n > max_force, max_force / np.where(n > 0, n, 1.0), 1.0)
    return force * scale[..., None], n > max_force


class ServoStep:
    """Controller and safety for a batch of ``B`` trials.

    Parameters
    ----------
    G
        ``(B, 3, 9)`` per-trial control law ``F_c = G z`` (``ModeGains.G``).
    k_uh
        ``(B,)`` human-command gains, N s/m.
    target, target_velocity
        ``(B, N, 3)`` (or ``(N, 3)`` for a batch of one): the trials' target paths.
    max_force_N, max_velocity_m_s
        Safety bounds.
    fade
        ``(N,)`` force envelope (:func:`fade_envelope`), shared by the batch.
    fade_in_samples, fade_out_samples
        Lengths of the fade windows, to flag fading samples.
    record_human_command
        Compute ``u_h = k_uh p'`` every step into :attr:`human_command` (the simulator
        recomputes it from the recorded velocity instead).
    passivity, dt, passivity_max_damping
        ``safety.passivity``: ``off``, ``observe`` or ``control`` (state in :attr:`po`); the servo
        period and the controller's largest damping, N s/m (``control`` only).

    Notes
    -----
    ``G z`` is evaluated as ``G_s s - c[k]`` with the measured state ``s = [p; p']``,
    ``G_s = G[:, :6] + [0 | G[:, 6:]]`` and the open-loop target term
    ``c[k] = G[:, :6] [q_k; q'_k]``, computed for ``chunk`` steps at a time (the whole trial for
    a batch of one, 256 steps for a batch); so a step
    is one small matrix product per trial plus the safety checks, compiled
    (:mod:`softnash_study.kernels`).
    """

    def __init__(self, *, G: np.ndarray, k_uh: np.ndarray, target: np.ndarray, target_velocity: np.ndarray,
                 max_force_N: float, max_velocity_m_s: float, fade: np.ndarray, fade_in_samples: int,
                 fade_out_samples: int, record_human_command: bool = True, chunk: int | None = None,
                 passivity: str = "off", dt: float = 1e-3, passivity_max_damping: float = 0.0):
        G = np.ascontiguousarray(G, dtype=float)
        if G.ndim != 3 or G.shape[1:] != (3, 9):
            raise ValueError(f"G: expected (B, 3, 9) but found {G.shape}")
        B = G.shape[0]
        q = np.asarray(target)
        qd = np.asarray(target_velocity)
        if q.ndim == 2:
            q, qd = q[None], qd[None]
        n = q.shape[1]
        if q.shape != (B, n, 3) or qd.shape != (B, n, 3):
            raise ValueError(f"target: expected ({B}, {n}, 3) but found {q.shape} and {qd.shape}")
        if np.asarray(fade).shape != (n,):
            raise ValueError(f"fade: expected ({n},) but found {np.asarray(fade).shape}")
        self.B, self.n = B, n
        self.G_e = np.ascontiguousarray(G[:, :, :6])  # acts on [q; q'] (open loop)
        self.G_s = self.G_e.copy()
        self.G_s[:, :, 3:6] += G[:, :, 6:9]  # acts on the measured [p; p']
        self.q, self.qd = q, qd
        self.k_uh_1d = np.ascontiguousarray(np.broadcast_to(np.asarray(k_uh, dtype=float), (B,)))
        self.max_force = float(max_force_N)
        self.max_f2 = self.max_force ** 2
        self.max_v2 = float(max_velocity_m_s) ** 2
        self.fade = np.ascontiguousarray(fade, dtype=float)
        base = np.zeros(n, dtype=np.uint8)
        base[: max(0, fade_in_samples)] = FLAG_FADING
        if fade_out_samples > 0:
            base[max(0, n - fade_out_samples):] = FLAG_FADING
        self.base_flags = base
        self.record_human_command = record_human_command
        # a batch of one (a session) precomputes the whole trial: no chunk work inside the real-time loop
        self.chunk = int(chunk) if chunk is not None else (n if B == 1 else 256)
        self._c = np.zeros((self.chunk, B, 3))
        self._c_start = -self.chunk
        # preallocated work buffers
        self.force_command = np.zeros((B, 3))
        self.force = np.zeros((B, 3))
        self.human_command = np.zeros((B, 3))
        # flags of this step beyond the fade window's (clipped, late, fault); the full flags of step k
        # are base_flags[k] | flags
        self.flags = np.zeros(B, dtype=np.uint8)
        self.fault = np.zeros(B, dtype=bool)
        self.any_fault = False  # True from the first step with a fault in any trial
        self.passivity = passivity
        self.pmode = passivity_mode(passivity)
        self.po = new_state(B)
        self.pc = np.array([float(dt), float(passivity_max_damping)])  # the controller's [T, alpha_max]

    @classmethod
    def for_protocol(cls, protocol, *, G: np.ndarray, k_uh, target: np.ndarray, target_velocity: np.ndarray,
                     record_human_command: bool = True) -> "ServoStep":
        """The servo step with the protocol's safety bounds and fade windows (trial length from ``target``)."""
        tr, safety = protocol.trial, protocol.safety
        n = np.asarray(target).shape[-2]
        return cls(G=G, k_uh=k_uh, target=target, target_velocity=target_velocity, max_force_N=safety.max_force_N,
                   max_velocity_m_s=safety.max_velocity_m_s, fade=fade_envelope(n, tr.dt, tr.fade_in_s, tr.fade_out_s),
                   fade_in_samples=int(round(tr.fade_in_s / tr.dt)), fade_out_samples=int(round(tr.fade_out_s / tr.dt)),
                   record_human_command=record_human_command, passivity=safety.passivity_mode, dt=tr.dt,
                   passivity_max_damping=safety.passivity_max_damping)

    def passivity_attrs(self, b: int, flags: np.ndarray) -> dict:
        """Trial attributes of the passivity observer of member ``b`` (``flags``: its recorded flags)."""
        return trial_attrs(self.passivity, self.po[b], flags)

    def kernel_arrays(self) -> ServoArrays:
        """This step's buffers for a compiled step loop (:func:`~softnash_study.simulator.kernels.run_steps`)."""
        return ServoArrays(c=self._c, G_e=self.G_e, G_s=self.G_s, fade=self.fade, base_flags=self.base_flags,
                           max_force=self.max_force, max_f2=self.max_f2, max_v2=self.max_v2, k_uh=self.k_uh_1d,
                           F=self.force, fc=self.force_command, uh=self.human_command, flags=self.flags,
                           fault=self.fault, pmode=self.pmode, q=self.q, qd=self.qd, po=self.po, pc=self.pc)

    def chunk_at(self, k: int) -> tuple[int, int]:
        """``(start, end)``: the target-term chunk holding step ``k``, computed first if needed."""
        if not 0 <= k - self._c_start < self.chunk:
            self._target_term(k)
        return self._c_start, self._c_start + self.chunk

    def _target_term(self, k: int) -> None:
        """``c[j] = G_e [q; q']`` for the chunk starting at ``k``."""
        L = min(self.chunk, self.n - k)
        target_term_kernel(self.G_e, self.q, self.qd, k, L, self._c)
        self._c_start = k

    def step(self, k: int, s: np.ndarray, late=False) -> np.ndarray:
        """Compute the force to send at step ``k`` from the measured state ``s = [p, p']`` ``(B, 6)``.

        ``s`` must be float64 and C-contiguous.  ``late``: bool or ``(B,)`` bool (watchdog
        verdict for this step).  Fills ``force``, ``force_command``, ``flags`` (clip/late/fault
        bits; OR ``base_flags[k]`` for the fade bit), ``fault`` (and ``human_command``) and
        returns ``force`` (the buffer, valid until the next call).  The arithmetic is
        :func:`softnash_study.kernels.servo_kernel`, the same compiled code the study
        simulator runs.
        """
        j = k - self._c_start
        if j >= self.chunk or j < 0:
            self._target_term(k)
            j = 0
        if servo_kernel(s, self.G_s, self._c[j], self.fade[k], self.max_force, self.max_f2, self.max_v2,
                        self.k_uh_1d, self.record_human_command, self.force, self.force_command, self.human_command,
                        self.flags, self.fault, self.pmode, self.q, self.qd, k, self.po, self.pc):
            self.any_fault = True
        if late is not False:  # watchdog: a late step gets zero force (and the observer books none)
            F = self.force
            if late is True:
                F[:] = 0.0
                self.po[:, PO_F_PREV] = 0.0
                self.po[:, PO_FPC_PREV] = 0.0
                self.flags |= FLAG_LATE
            else:
                F[late] = 0.0
                self.po[late, PO_F_PREV] = 0.0
                self.po[late, PO_FPC_PREV] = 0.0
                self.flags[late] |= FLAG_LATE
        return self.force
