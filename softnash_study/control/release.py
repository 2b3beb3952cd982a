"""The released stylus: a mode's fixture with nobody holding the handle, in the worst case.

When the participant lets go, only the fixture and the device act on the handle.  With
the target at rest (``q' = 0``), the law ``F = G [p - q; p' - q'; p']`` of
:mod:`softnash_study.control.modes` reads, per servo step ``k``::

    F_k = -K_p (p_k - q) - K_net v_k,        K_net = K_v(tau) - k_uh alpha(tau)

``K_net`` is the net velocity gain: the fixture's damping ``K_v`` less the pass-through
``k_uh alpha(tau)``, which is positive velocity feedback.  Two things the nominal
stability figure (``A - B K_eff``, with the protocol's device damping ``b`` and the true
velocity) does not see make the worst case:

1. **zero device damping** (``b = 0``): a real Omega.6 handle has little friction, and
   the protocol's ``stylus.damping_Ns_per_m`` is a model, not a measurement;
2. **the SDK's velocity estimator**: the velocity the fixture sees is
   ``v_hat_k = (p_k - p_{k-W}) / (W T)`` (:mod:`softnash_study.control.estimator`).

The closed loop is then linear in the augmented state (error coordinates, ``q = 0``)::

    z_k = [p_k; v_k; p_{k-1}; ...; p_{k-W}]                          in R^(3 (W + 2))

    [p; v]_{k+1} = A_b [p; v]_k + B_b F_k                            exact ZOH, damping b
    F_k          = -(K_p + K_net / (W T)) p_k + K_net / (W T) p_{k-W}
    p_{k-j}      <- p_{k-j+1}                                         (j = 1 .. W, shift register)

i.e. ``z_{k+1} = M(b, W) z_k``.  The released stylus settles when the spectral radius
``rho(M) < 1``; ``rho > 1`` means the fixture puts energy into the handle and the motion
grows by ``rho^(1/T)`` per second until the velocity fault trips.  ``rho = 1`` is the NONE
mode (no force: the handle coasts, as any free mass does).  The margin is the device
damping ``b_needed``: the smallest ``b >= 0`` (same on every axis) with ``rho(M(b, W)) <= 1``.

The force clip and the safety layer are not in this linear model: they bound, they do not
stabilise.  A transport delay between reading and force (USB) is not modelled either; it
would only lower the margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from softnash_study.control.dynamics import continuous_model, discretize_zoh
from softnash_study.control.estimator import window_samples

#: ``rho <= 1 + RHO_TOL`` counts as not growing.  NONE's coasting mass has a double eigenvalue
#: at 1 that rounding perturbs by about sqrt(eps T); 1e-9 per step is a growth of 1e-6 per second.
RHO_TOL = 1e-9
#: the search for ``b_needed`` stops here (N s/m); beyond, the mode counts as unfixable by friction
DAMPING_SEARCH_MAX = 1.0e3


@dataclass(frozen=True)
class ReleaseAnalysis:
    """Worst-case (released, undamped, windowed velocity) closed loop of one mode."""

    net_velocity_gain: np.ndarray  # (3,) diag(K_v(tau) - k_uh alpha(tau)), N s/m
    window_s: float  # the estimator window modelled, s
    window_samples: int  # W
    spectral_radius: float  # rho(M(0, W))
    damping_needed: float  # smallest b >= 0 with rho(M(b, W)) <= 1 + RHO_TOL, N s/m (inf: none up to the cap)

    @property
    def grows(self) -> bool:
        """The fixture puts energy into the released, undamped stylus."""
        return self.spectral_radius > 1 + RHO_TOL

    def growth_per_second(self, dt: float) -> float:
        """Factor by which the released motion grows (> 1) or shrinks (< 1) per second: ``rho^(1/T)``."""
        return float(np.exp(np.log(self.spectral_radius) / dt))

    def to_json(self) -> dict:
        return {
            "net_velocity_gain": self.net_velocity_gain.tolist(),
            "velocity_window_s": self.window_s,
            "velocity_window_samples": self.window_samples,
            "spectral_radius": self.spectral_radius,
            "grows": self.grows,
            "damping_needed_Ns_per_m": None if not np.isfinite(self.damping_needed) else self.damping_needed,
        }


def released_matrix(mass: np.ndarray, damping: np.ndarray, dt: float, K_eff: np.ndarray, W: int) -> np.ndarray:
    """``M(b, W)``: the augmented closed loop of the released stylus (module docstring).

    ``K_eff = [K_p | K_net]`` (3 x 6), the homogeneous gain of ``ModeGains.K_eff``; ``damping`` may be 0.
    """
    A, B = discretize_zoh(*continuous_model(mass, damping), dt)
    Kp, Kn = K_eff[:, :3], K_eff[:, 3:] / (W * dt)
    n = 3 * (W + 2)
    M = np.zeros((n, n))
    M[:6, :3] = A[:, :3] - B @ (Kp + Kn)
    M[:6, 3:6] = A[:, 3:]
    M[:6, n - 3:] += B @ Kn  # the position one window ago
    for j in range(1, W + 1):  # p_{k-j} <- p_{k-j+1}; block 0 is p_k, block 1 is v_k, block j + 1 is p_{k-j}
        src = 0 if j == 1 else j
        M[3 * (j + 1): 3 * (j + 2), 3 * src: 3 * src + 3] = np.eye(3)
    return M


def _rho(mass, damping, dt, K_eff, W) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(released_matrix(mass, damping, dt, K_eff, W)))))


def damping_needed(mass: np.ndarray, dt: float, K_eff: np.ndarray, W: int, *, rel_tol: float = 1e-4) -> float:
    """Smallest device damping ``b >= 0`` (every axis) for which the released loop does not grow.

    Bisection between the last growing and the first settling ``b`` of a doubling search
    (0 when it does not grow undamped; ``inf`` when it still grows at ``DAMPING_SEARCH_MAX``).
    """
    grows = lambda b: _rho(mass, np.full(3, b), dt, K_eff, W) > 1 + RHO_TOL  # noqa: E731
    if not grows(0.0):
        return 0.0
    lo, hi = 0.0, 0.5
    while grows(hi):
        lo, hi = hi, 2 * hi
        if hi > DAMPING_SEARCH_MAX:
            return float("inf")
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if grows(mid) else (lo, mid)
    return hi


def analyse_release(mass: np.ndarray, dt: float, K_eff: np.ndarray, window_s: float) -> ReleaseAnalysis:
    """The worst case of one mode: net velocity gain, ``rho(M(0, W))`` and the margin ``b_needed``."""
    W = window_samples(window_s, dt)
    mass = np.broadcast_to(np.asarray(mass, dtype=float), (3,))
    K_eff = np.asarray(K_eff, dtype=float)
    net = np.diag(K_eff[:, 3:]).copy()
    net.setflags(write=False)
    return ReleaseAnalysis(net_velocity_gain=net, window_s=float(window_s), window_samples=W,
                           spectral_radius=_rho(mass, np.zeros(3), dt, K_eff, W),
                           damping_needed=damping_needed(mass, dt, K_eff, W))


def growth_rate_per_s(rho: float, dt: float) -> float:
    """``ln(rho) / T``: the released motion grows (> 0) or shrinks (< 0) by a factor e in ``1 / |rate|``
    seconds; ``-inf`` for ``rho = 0`` (gone in one step)."""
    return float(np.log(rho) / dt) if rho > 0 else -math.inf
