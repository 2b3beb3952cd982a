"""The release test: does a mode's fixture let go of a released handle, or drive it?

The fixture of ``MODE`` runs with a stationary target ``q`` (the workspace centre, ``q' = 0``),
through the same servo step and safety layer as a trial (force clip, velocity fault, the
protocol's passivity setting).  Two phases:

1. **hold** (``hold_s``, forces fading in): the experimenter moves the handle about
   ``offset_m`` off the target and holds it; at the end of the phase they let go.  On the
   simulator a simulated hand does the same (``SimDevice.place``): after the fade-in it moves
   the stylus along +x by ``offset_m`` (raised cosine), holds it still for the last 0.5 s and
   lets go; the fixture pulls on that hand as it would on the experimenter's.
2. **release** (``release_s``): the motion is recorded.  With ``e = p - q``, the energy the
   fixture puts into the device since the release at step ``r`` and its excess over what its
   spring had stored are::

       W_k = sum_{j=r+1}^{k} F_{j-1} . (p_j - p_{j-1})  energy into the device (target at rest)
       X_k = W_k + 1/2 e_k' K_p e_k - 1/2 e_r' K_p e_r   (K_p: the mode's stiffness, symmetric part)

   A passive fixture (a spring and a damper) can only give back what its spring stored,
   so ``X_k <= 0`` up to rounding; a fixture that injects energy makes ``X`` rise.  Any rise of
   ``X`` above ``energy_tol_J`` ends the test at once with zero force, like a velocity fault.

Settled: the test ran to the end and the speed stayed below ``settle_speed_m_s`` over its
last ``settle_window_s``.  A hardware device is paced in real time; a simulated one runs as
fast as it computes (its clock is the step count).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from softnash_study.errors import DeviceError, InputError
from softnash_study.servo.pacer import Pacer
from softnash_study.servo.step import ServoStep, fade_envelope

ENERGY_TOL_J = 1e-4  # above the rounding and sensor noise of X over a few seconds (tests/test_release_test.py)


@dataclass
class ReleaseReport:
    mode: str
    settled: bool
    ended_early: Optional[str]  # "energy rose", "velocity fault" or None
    offset_at_release_m: float  # ||e|| when the release phase began
    peak_speed_m_s: float  # during the release phase
    energy_in_J: float  # W at the end: energy the fixture put into the device since the release
    excess_energy_J: float  # max X: energy put in beyond what the fixture's spring had stored
    final_speed_m_s: float
    final_distance_m: float
    release_s: float  # length of the release phase actually recorded
    samples: dict = field(default_factory=dict)  # time, position, velocity, force, flags (release phase)
    not_evaluated: str = ""  # why the release could not be judged (the handle was not off the target)

    @property
    def verdict(self) -> str:
        if self.not_evaluated:
            return f"NOT EVALUATED: {self.not_evaluated}"
        if self.ended_early:
            return f"NOT SETTLED: {self.ended_early}"
        return "settled" if self.settled else "NOT SETTLED: still moving at the end"


def release_test(device, protocol, gains, mode: str, *, offset_m: float = 0.02, hold_s: float = 3.0,
                 release_s: float = 4.0, settle_speed_m_s: float = 0.005, settle_window_s: float = 0.5,
                 energy_tol_J: float = ENERGY_TOL_J, stop_on_energy_rise: bool = True, on_phase: Optional[Callable[[str, float], None]] = None
                 ) -> ReleaseReport:
    """Run the release test of ``mode`` on the open ``device`` (module docstring); returns the report.

    ``gains``: the protocol's :class:`~softnash_study.control.modes.StudyGains`.  ``on_phase(name, seconds)``
    is told when a phase starts ("hold", "release") and once a second of the hold ("countdown").
    ``stop_on_energy_rise=False`` (simulated studies of the unbounded motion only) lets the motion run on.
    """
    try:
        g = gains.mode(mode)
    except KeyError:
        raise InputError(f"--release-test: no mode {mode!r} in the protocol (modes: "
                         f"{', '.join(m.name for m in gains.modes)})") from None
    if not (hold_s >= protocol.trial.fade_in_s and release_s > settle_window_s):
        raise InputError("release test: the hold must cover the fade-in and the release the settle window")
    dt = protocol.trial.dt
    n_hold, n_rel = int(round(hold_s / dt)), int(round(release_s / dt))
    n = n_hold + n_rel
    q = np.asarray(protocol.safety.workspace.center, dtype=float)
    fade = fade_envelope(n, dt, protocol.trial.fade_in_s, 0.0)
    servo = ServoStep(G=g.G[None], k_uh=g.k_uh, target=np.tile(q, (n, 1)), target_velocity=np.zeros((n, 3)),
                      max_force_N=protocol.safety.max_force_N, max_velocity_m_s=protocol.safety.max_velocity_m_s,
                      fade=fade, fade_in_samples=int(round(protocol.trial.fade_in_s / dt)), fade_out_samples=0,
                      passivity=protocol.safety.passivity_mode, dt=dt,
                      passivity_max_damping=protocol.safety.passivity_max_damping)
    Kp = 0.5 * (g.K[:, :3] + g.K[:, :3].T)
    simulated = bool(device.info().simulated)
    hand = _hand_path(n_hold, dt, q, offset_m, protocol.trial.fade_in_s) if simulated else None
    if simulated and not callable(getattr(device, "place", None)):
        raise InputError(f"release test: the {device.backend} backend has no handle to let go of")
    rec = {k: np.zeros((n_rel, 3)) for k in ("position", "velocity", "force")}
    rec["flags"] = np.zeros(n_rel, dtype=np.uint8)
    s = np.zeros((1, 6))
    p, v = s[0, :3], s[0, 3:]
    pos, vel = np.zeros(3), np.zeros(3)
    zero = np.zeros(3)
    W = X = X_max = stored0 = 0.0
    p_prev, F_prev = np.zeros(3), np.zeros(3)
    ended, k_end = None, n_rel
    pacer = None if simulated else Pacer(dt)
    if on_phase:
        on_phase("hold", hold_s)
    if pacer is not None:
        pacer.start()
    for k in range(n):
        if pacer is not None:
            pacer.wait()
        if k == n_hold and on_phase:
            on_phase("release", release_s)
        elif k < n_hold:
            if hand is not None:
                device.place(hand[k])
            if on_phase and k % int(round(1 / dt)) == 0:
                on_phase("countdown", (n_hold - k) * dt)
        device.read(pos, vel)
        p[:], v[:] = pos, vel
        F = servo.step(k, s)[0]
        if servo.fault[0]:
            device.send_force(zero)
            ended, k_end = "velocity fault (the safety layer's bound or a non-finite reading)", max(0, k - n_hold)
            break
        if k >= n_hold:
            j = k - n_hold
            e = p - q
            if j == 0:
                stored0 = 0.5 * float(e @ Kp @ e)
            else:
                W += float(F_prev @ (p - p_prev))
            X = W + 0.5 * float(e @ Kp @ e) - stored0
            X_max = max(X_max, X)
            rec["position"][j], rec["velocity"][j], rec["force"][j] = p, v, F
            rec["flags"][j] = servo.base_flags[k] | servo.flags[0]
            if X > energy_tol_J and stop_on_energy_rise:
                device.send_force(zero)
                ended, k_end = f"energy rose ({X * 1e3:.3g} mJ put in beyond the fixture's stored energy)", j + 1
                break
        device.send_force(F)
        p_prev[:], F_prev[:] = p, F
    else:
        device.send_force(zero)
    r = _report(g.name, rec, k_end, dt, q, ended, W, X_max, settle_speed_m_s, settle_window_s)
    if ended is None and r.offset_at_release_m < 0.25 * offset_m:  # nothing was released: no verdict
        r.settled = False
        r.not_evaluated = (f"the handle was {r.offset_at_release_m * 1e3:.1f} mm off the target when the release "
                           f"began; move it about {offset_m * 1e3:g} mm off and hold it until the countdown ends")
    return r


def _hand_path(n_hold: int, dt: float, q: np.ndarray, offset_m: float, fade_in_s: float) -> np.ndarray:
    """The simulated hand during the hold ``(n_hold, 3)``: at the target through the fade-in, then a
    raised-cosine move of ``offset_m`` along +x, still for the last 0.5 s (or the last fifth of the hold)."""
    t = np.arange(n_hold) * dt
    t_a = fade_in_s
    t_b = max(t_a + 0.2 * (n_hold * dt - t_a), n_hold * dt - 0.5)
    r = np.clip((t - t_a) / max(t_b - t_a, dt), 0.0, 1.0)
    path = np.tile(q, (n_hold, 1))
    path[:, 0] += offset_m * 0.5 * (1.0 - np.cos(np.pi * r))
    return path


def _report(name, rec, k_end, dt, q, ended, W, X_max, settle_speed, settle_window) -> ReleaseReport:
    samples = {k: a[:k_end] for k, a in rec.items()}
    samples["time"] = np.arange(k_end) * dt
    speed = np.linalg.norm(samples["velocity"], axis=1) if k_end else np.zeros(1)
    L = max(1, int(round(settle_window / dt)))
    settled = ended is None and k_end >= L and float(speed[-L:].max()) < settle_speed
    dist = np.linalg.norm(samples["position"] - q, axis=1) if k_end else np.zeros(1)
    if not all(math.isfinite(x) for x in (W, X_max)):
        raise DeviceError("release test: non-finite energy (a non-finite reading)")
    return ReleaseReport(mode=name, settled=bool(settled), ended_early=ended, offset_at_release_m=float(dist[0]),
                         peak_speed_m_s=float(speed.max()), energy_in_J=float(W), excess_energy_J=float(X_max),
                         final_speed_m_s=float(speed[-1]), final_distance_m=float(dist[-1]),
                         release_s=k_end * dt, samples=samples)


def run_release_check(device, protocol, mode: str, *, out: Callable[[str], None], offset_m: float = 0.02,
                      hold_s: float = 3.0, release_s: float = 4.0) -> ReleaseReport:
    """``softnash device check --release-test MODE`` on the open ``device``: instructions, the test, the report.

    The sim backend runs the worst case by itself (``SimDevice`` built with no damping and the
    SDK's window); on a hardware device the experimenter holds the handle and lets go.
    """
    from softnash_study.control.modes import compute_gains, protocol_velocity_window_s

    gains = compute_gains(protocol)
    window_s = protocol_velocity_window_s(protocol)
    if mode not in protocol.mode_names:
        raise InputError(f"--release-test: no mode {mode!r} in the protocol (modes: {', '.join(protocol.mode_names)})")
    simulated = bool(device.info().simulated)
    if simulated and callable(getattr(device, "unheld", None)):  # the simulator's worst case: no friction
        device.unheld(damping_Ns_per_m=0.0, velocity_window_s=window_s)
    q = np.asarray(protocol.safety.workspace.center, dtype=float)
    out(f"release test of {mode}: stationary target at the workspace centre "
        f"({', '.join(f'{x * 1e3:+.1f}' for x in q)} mm), passivity {protocol.safety.passivity_mode}, force bound "
        f"{protocol.safety.max_force_N:g} N, velocity fault at {protocol.safety.max_velocity_m_s:g} m/s")
    if simulated:
        out(f"simulated: no friction, velocity from the SDK's {window_s * 1e3:g} ms window; a hand "
            f"moves the stylus {offset_m * 1e3:g} mm off the target, holds it and lets go")
    else:
        out(f"forces on: move the handle about {offset_m * 1e3:g} mm off the target, hold it still, and let go when "
            "the countdown reaches 0 (hands off the handle; any rise of energy ends the test at once)")

    def on_phase(name: str, seconds: float) -> None:
        if simulated:
            return
        if name == "countdown":
            out(f"  let go in {seconds:.0f} s")
        elif name == "release":
            out(f"  LET GO now: recording {seconds:g} s")

    r = release_test(device, protocol, gains, mode, offset_m=offset_m, hold_s=hold_s, release_s=release_s,
                     on_phase=on_phase)
    out(f"  off the target at release {r.offset_at_release_m * 1e3:.1f} mm; recorded {r.release_s:.2f} s")
    out(f"  peak speed {r.peak_speed_m_s:.3f} m/s; final speed {r.final_speed_m_s * 1e3:.2f} mm/s, "
        f"{r.final_distance_m * 1e3:.2f} mm from the target")
    out(f"  energy the fixture put in {r.energy_in_J * 1e3:+.3f} mJ; beyond its spring's stored energy "
        f"{r.excess_energy_J * 1e3:.3f} mJ (limit {ENERGY_TOL_J * 1e3:g} mJ)")
    worst = gains.mode(mode).release
    out(f"  `softnash gains` worst case: {'GROWS' if worst.grows else 'settles'} (rho released "
        f"{worst.spectral_radius:.6f})")
    out(f"release test {mode}: {r.verdict}")
    return r
