"""Per-mode controller gains for a protocol, precomputed once before any trial.

Every mode reduces to one linear law on ``z = [p - q; p' - q'; p']`` (R^9)::

    F = G z,   G = [-K | k_uh alpha_tau]        (3 x 9)

- softnash (``tau >= 0``): ``K = K_r(tau)``, ``alpha_tau = alpha(tau)`` from
  :mod:`softnash_study.control.softnash`, with ``u_h = k_uh p'`` (the device velocity
  scaled by ``human_command_gain_Ns_per_m``);
- classic: ``K = [kp I, kd I]`` (a PD on the tracking error), ``alpha_tau = 0``;
- none: ``K = 0``, ``alpha_tau = 0``.

So the per-step work is one 3x9 matrix-vector product for every mode.

Which ``P_r`` (``controller.value_function``):

- ``literal`` (default, the paper as written): one ``P_r`` from the DARE with
  ``(A, B, Q, R_r)``; each mode only changes ``H(tau) = R_r + tau S + B'P_r B``.
- ``inflated``: ``P_r(tau)`` from the DARE with the inflated effort weight
  ``R_r + tau S`` (the value function of the regularised problem when the human
  command is zero); then ``H(tau) = R_r + tau S + B'P_r(tau) B``.

Stability: the fixture's homogeneous closed loop on the error state is
``A - B K_eff`` with ``K_eff = K - k_uh alpha_tau [0 I]`` (the feed-through of the
velocity acts as negative damping); with the modelled human (the human player's
best response ``K_h`` to ``K_eff``, cost ``l_h``) it is ``A - B K_eff - B K_h``.
The worst case, a released stylus with zero device damping and the SDK's windowed
velocity estimate, is :mod:`softnash_study.control.release` (``ModeGains.release``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from pydantic import ValidationError

from softnash_study.config.protocol import Controller, Mode, Protocol, as_matrix3, as_vector3
from softnash_study.config.yamlio import format_validation_error
from softnash_study.control.dynamics import StylusModel, stylus_model
from softnash_study.control.estimator import DEFAULT_VELOCITY_WINDOW_S
from softnash_study.control.game import human_best_response
from softnash_study.control.release import ReleaseAnalysis, analyse_release
from softnash_study.control.riccati import solve_dare, spectral_radius
from softnash_study.control.softnash import best_response_gains
from softnash_study.errors import ModelError


@dataclass(frozen=True)
class ModeGains:
    name: str
    kind: str  # softnash | classic | none
    tau: Optional[float]
    K: np.ndarray  # (3, 6) error-state feedback, F = -K x~ + k_uh alpha_tau p'
    alpha_tau: np.ndarray  # (3, 3)
    k_uh: float  # N s/m
    G: np.ndarray  # (3, 9) the whole law F = G [x~; p']
    K_eff: np.ndarray  # (3, 6) homogeneous closed-loop gain
    K_h: np.ndarray  # (3, 6) the modelled human's best response to K_eff
    H: Optional[np.ndarray]  # (3, 3) softnash only
    P: Optional[np.ndarray]  # (6, 6) the P_r used (softnash only)
    spectral_radius: float  # of A - B K_eff (fixture alone)
    spectral_radius_with_human: float  # of A - B (K_eff + K_h)
    stable: bool
    release: ReleaseAnalysis  # the released stylus, zero device damping, windowed velocity
    warnings: tuple[str, ...] = field(default=())

    @property
    def stiffness(self) -> np.ndarray:
        """Position gain per axis (diagonal of K's position block), N/m."""
        return np.diag(self.K[:, :3]).copy()

    @property
    def damping(self) -> np.ndarray:
        """Velocity-error gain per axis, N s/m."""
        return np.diag(self.K[:, 3:]).copy()


@dataclass(frozen=True)
class StudyGains:
    model: StylusModel
    Q: np.ndarray  # (6, 6) = C'Q_r C (+ velocity weight)
    R: np.ndarray  # (3, 3) R_r
    S: np.ndarray
    alpha: np.ndarray
    P: np.ndarray  # P_r of the literal reading (unregularised DARE)
    Q_h: np.ndarray  # (6, 6) human state weight
    R_h: np.ndarray  # (3, 3)
    value_function: str
    modes: tuple[ModeGains, ...]

    @property
    def active_modes(self) -> tuple[str, ...]:
        """Modes whose fixture puts energy into a released stylus with zero device damping (``release.grows``)."""
        return tuple(m.name for m in self.modes if m.release.grows)

    def mode(self, name: str) -> ModeGains:
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(name)

    def to_json(self) -> dict:
        """JSON-ready dict: ``dt, mass, damping, A, B, Q, R, S, alpha, P, modes`` (matrices as nested lists)."""
        md = self.model
        return {
            "dt": md.dt,
            "mass": md.mass.tolist(),
            "damping": md.damping.tolist(),
            "value_function": self.value_function,
            "A": md.A.tolist(),
            "B": md.B.tolist(),
            "Q": self.Q.tolist(),
            "R": self.R.tolist(),
            "S": self.S.tolist(),
            "alpha": self.alpha.tolist(),
            "P": self.P.tolist(),
            "Q_h": self.Q_h.tolist(),
            "R_h": self.R_h.tolist(),
            "modes": [
                {
                    "name": m.name,
                    "kind": m.kind,
                    "tau": m.tau,
                    "K": m.K.tolist(),
                    "alpha_tau": m.alpha_tau.tolist(),
                    "human_command_gain_Ns_per_m": m.k_uh,
                    "G": m.G.tolist(),
                    "H": None if m.H is None else m.H.tolist(),
                    "P": None if m.P is None else m.P.tolist(),
                    "K_h": m.K_h.tolist(),
                    "spectral_radius": m.spectral_radius,
                    "spectral_radius_with_human": m.spectral_radius_with_human,
                    "stable": m.stable,
                    "released_worst_case": m.release.to_json(),
                    "warnings": list(m.warnings),
                }
                for m in self.modes
            ],
        }


def blockdiag(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros((a.shape[0] + b.shape[0], a.shape[1] + b.shape[1]))
    out[: a.shape[0], : a.shape[1]] = a
    out[a.shape[0]:, a.shape[1]:] = b
    return out


def _effective_controller(ctrl: Controller, mode: Mode) -> Controller:
    over = {k: v for k, v in mode.overrides.model_dump(exclude_none=True).items()}
    if not over:
        return ctrl
    merged = ctrl.model_dump()
    merged.update(over)
    try:
        return Controller.model_validate(merged)
    except ValidationError as exc:  # report it against the mode's overrides, in the loader's one-line format
        raise ModelError(format_validation_error(exc, None, prefix=f"modes[{mode.name}].overrides.")) from None


def _weights(ctrl: Controller) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    Q = blockdiag(as_matrix3(ctrl.Q_r, field="Q_r"), as_matrix3(ctrl.Q_r_velocity, field="Q_r_velocity"))
    return Q, as_matrix3(ctrl.R_r, field="R_r"), as_matrix3(ctrl.S, field="S"), as_matrix3(ctrl.alpha, field="alpha")


def human_weights(ctrl: Controller, effort_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    h = ctrl.human
    Q_h = blockdiag(as_matrix3(h.Q_h, field="Q_h"), as_matrix3(h.Q_h_velocity, field="Q_h_velocity"))
    return Q_h, effort_scale * as_matrix3(h.R_h, field="R_h")


def mode_gains(model: StylusModel, ctrl: Controller, mode: Mode, *, P_literal: Optional[np.ndarray] = None,
               effort_scale: float = 1.0, velocity_window_s: float = DEFAULT_VELOCITY_WINDOW_S) -> ModeGains:
    """Gains, stability and warnings of one mode (``P_literal``: the shared P_r, computed if not given;
    ``velocity_window_s``: the SDK estimator's window modelled in the released worst case)."""
    A, B = model.A, model.B
    ctrl = _effective_controller(ctrl, mode)
    Q, R, S, alpha = _weights(ctrl)
    k_uh = float(ctrl.human_command_gain_Ns_per_m)
    H = P = None
    if mode.kind == "softnash":
        tau = float(mode.tau)
        if ctrl.value_function == "literal" and not mode.overrides.model_dump(exclude_none=True):
            P = P_literal if P_literal is not None else solve_dare(A, B, Q, R, names=("Q_r", "R_r"))
        elif ctrl.value_function == "literal":
            P = solve_dare(A, B, Q, R, names=("Q_r", "R_r"))
        else:
            P = solve_dare(A, B, Q, R + tau * S, names=("Q_r", "R_r + tau S"))
        br = best_response_gains(A=A, B=B, P=P, R=R, S=S, alpha=alpha, tau=tau)
        H, K, alpha_tau = br.H, br.K, br.alpha_tau
    elif mode.kind == "classic":
        kp = as_vector3(ctrl.classic.stiffness_N_per_m)
        kd = as_vector3(ctrl.classic.damping_Ns_per_m)
        K = np.hstack([np.diag(kp), np.diag(kd)])
        alpha_tau = np.zeros((3, 3))
    else:
        K = np.zeros((3, 6))
        alpha_tau = np.zeros((3, 3))
    feed = k_uh * alpha_tau
    G = np.hstack([-K, feed])
    K_eff = K.copy()
    K_eff[:, 3:] -= feed
    Q_h, R_h = human_weights(ctrl, effort_scale)
    K_h, _ = human_best_response(K_eff, A=A, B=B, Q_h=Q_h, R_h=R_h)
    rho = spectral_radius(A - B @ K_eff)
    rho_h = spectral_radius(A - B @ (K_eff + K_h))
    warnings: list[str] = []
    if rho > 1 + 1e-12:
        warnings.append(f"{mode.name}: the fixture alone is unstable (spectral radius {rho:.6f} > 1)")
    if rho_h >= 1:
        warnings.append(f"{mode.name}: unstable with the modelled human (spectral radius {rho_h:.6f} >= 1)")
    net_damping = np.diag(model.damping) - 0.5 * (feed + feed.T)
    low = float(np.linalg.eigvalsh(net_damping).min())
    if low < 0:
        warnings.append(
            f"{mode.name}: the velocity feed-through k_uh*alpha(tau) exceeds the modelled damping by {-low:.3g} N s/m "
            "(the fixture would inject energy)"
        )
    release = analyse_release(model.mass, model.dt, K_eff, velocity_window_s)
    if release.grows:
        warnings.append(release_warning(mode.name, release, model))
    stable = rho <= 1 + 1e-12 and rho_h < 1
    for a in (K, alpha_tau, G, K_eff, K_h):
        a.setflags(write=False)
    return ModeGains(name=mode.name, kind=mode.kind, tau=None if mode.tau is None else float(mode.tau), K=K,
                     alpha_tau=alpha_tau, k_uh=k_uh, G=G, K_eff=K_eff, K_h=K_h, H=H, P=P, spectral_radius=rho,
                     spectral_radius_with_human=rho_h, stable=stable, release=release,
                     warnings=tuple(warnings))


def release_warning(name: str, r: ReleaseAnalysis, model: StylusModel) -> str:
    """The worst-case warning of a mode whose fixture drives a released, undamped stylus, with its margin."""
    need = ("no device damping up to 1000 N s/m makes it settle" if not np.isfinite(r.damping_needed)
            else f"it settles only with at least {r.damping_needed:.3g} N s/m of device damping")
    net = " ".join(f"{v:.3g}" for v in r.net_velocity_gain)
    model_b = " ".join(f"{v:g}" for v in np.unique(model.damping))
    return (f"{name}: puts energy into a released stylus with zero device damping (velocity from the SDK's "
            f"{r.window_s * 1e3:g} ms window): spectral radius {r.spectral_radius:.6f} > 1, the motion grows "
            f"x{r.growth_per_second(model.dt):.3g} per second; net velocity gain K_v - k_uh*alpha(tau) = {net} N s/m; "
            f"{need} (the protocol models {model_b} N s/m, an unmeasured figure)")


def protocol_velocity_window_s(protocol: Protocol) -> float:
    """The protocol's velocity-estimator window (``device.velocity_window_ms``), s."""
    device = getattr(protocol, "device", None)
    window = getattr(device, "velocity_window", None)
    return DEFAULT_VELOCITY_WINDOW_S if window is None else float(window) / 1000.0


def compute_gains(protocol: Protocol, *, effort_scale: float = 1.0,
                  velocity_window_s: Optional[float] = None) -> StudyGains:
    """All modes' gains for ``protocol`` (raises ModelError for an unusable model).

    ``velocity_window_s``: the SDK velocity estimator's window modelled in each mode's released
    worst case; None takes the protocol's ``device.velocity_window_ms`` (the SDK's 20 ms default).
    """
    if velocity_window_s is None:
        velocity_window_s = protocol_velocity_window_s(protocol)
    model = stylus_model(as_vector3(protocol.stylus.mass_kg), as_vector3(protocol.stylus.damping_Ns_per_m), protocol.trial.dt)
    ctrl = protocol.controller
    Q, R, S, alpha = _weights(ctrl)
    P = solve_dare(model.A, model.B, Q, R, names=("Q_r", "R_r"))
    modes = tuple(mode_gains(model, ctrl, m, P_literal=P, effort_scale=effort_scale,
                             velocity_window_s=velocity_window_s) for m in protocol.modes)
    Q_h, R_h = human_weights(ctrl, effort_scale)
    for a in (Q, R, S, alpha, P, Q_h, R_h):
        a.setflags(write=False)
    return StudyGains(model=model, Q=Q, R=R, S=S, alpha=alpha, P=P, Q_h=Q_h, R_h=R_h,
                      value_function=ctrl.value_function, modes=modes)
