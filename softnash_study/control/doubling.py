"""The DARE by the structure-preserving doubling algorithm (SDA), compiled: for many small Riccati equations.

The study simulator needs the human's best response to each mode's fixture for every
simulated participant (8 DAREs per participant, thousands per power analysis).  scipy's
Schur-vector solver takes about 1 ms for one 6-state equation, most of it in validation
and the generalised Schur decomposition; the doubling iteration below takes tens of
microseconds, and its result is checked with the same residual as
:func:`~softnash_study.control.riccati.solve_dare`, which is used instead whenever the
iteration does not settle (so a hard case gets the Schur solver and its error messages).

The DARE ``P = A'PA - A'PB (R + B'PB)^-1 B'PA + Q`` is ``P = A' P (I + G P)^-1 A + Q`` with
``G = B R^-1 B'``.  SDA (Chu, Fan & Lin 2005, *Linear Algebra Appl.* 396; Lin & Xu 2006)::

    A_0 = A,  G_0 = G,  H_0 = Q
    W_k     = I + G_k H_k
    A_{k+1} = A_k W_k^-1 A_k
    G_{k+1} = G_k + A_k W_k^-1 G_k A_k'
    H_{k+1} = H_k + A_k' H_k W_k^-1 A_k        -> P, quadratically: ||H_k - P|| ~ rho(A - B K)^(2^(k+1))

so a closed loop with spectral radius 0.999 (a 1 kHz servo) needs about 15 doublings.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from softnash_study.control.riccati import dare_residual, lqr_gain, solve_dare, spectral_radius

#: doublings before the iteration is declared unsettled (the Schur solver is used then)
MAX_DOUBLINGS = 64
#: relative change of H_k below which the iteration has settled
SETTLED = 1e-14


@njit(cache=True, nogil=True)
def sda_kernel(A, G, H, tol, max_iter):
    """The doubling iteration from ``(A, G, H)``; returns ``(H_k, k)``, ``k = -1`` when not settled in ``max_iter``."""
    n = A.shape[0]
    eye = np.eye(n)
    A = A.copy()
    G = 0.5 * (G + G.T)
    H = 0.5 * (H + H.T)
    for k in range(max_iter):
        W = eye + G @ H
        X = np.linalg.solve(W, np.hstack((A, G)))  # [W^-1 A, W^-1 G]
        WA = np.ascontiguousarray(X[:, :n])
        WG = np.ascontiguousarray(X[:, n:])
        H1 = H + A.T @ (H @ WA)
        G1 = G + A @ (WG @ A.T)
        A = A @ WA
        H1 = 0.5 * (H1 + H1.T)
        G = 0.5 * (G1 + G1.T)
        if not np.all(np.isfinite(H1)):
            return H1, -1
        change = np.sqrt(np.sum((H1 - H) ** 2))
        H = H1
        if change <= tol * np.sqrt(np.sum(H * H)):
            return H, k + 1
    return H, -1


def solve_dare_doubling(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, *,
                        names: tuple[str, str] = ("Q", "R")) -> np.ndarray:
    """Stabilising solution ``P`` of the DARE (no cross weight) by doubling, checked: settled, a relative residual
    below 1e-9 (:func:`~softnash_study.control.riccati.dare_residual`) and a stable closed loop; otherwise
    :func:`~softnash_study.control.riccati.solve_dare`'s solution (or its ModelError)."""
    A = np.ascontiguousarray(A, dtype=float)
    B = np.ascontiguousarray(B, dtype=float)
    Q = np.ascontiguousarray(Q, dtype=float)
    R = np.ascontiguousarray(R, dtype=float)
    try:
        G = B @ np.linalg.solve(R, B.T)
    except np.linalg.LinAlgError:
        return solve_dare(A, B, Q, R, names=names)
    with np.errstate(all="ignore"):  # a diverging iteration overflows: the checks below catch it
        P, k = sda_kernel(A, np.ascontiguousarray(G), Q, SETTLED, MAX_DOUBLINGS)
        settled = k >= 0 and np.all(np.isfinite(P)) and dare_residual(P, A, B, Q, R) <= 1e-9  # (False for NaN)
        # and the stabilising solution: rho(A - B K) < 1
        settled = settled and spectral_radius(A - B @ lqr_gain(A, B, P, R)) < 1.0
    return P if settled else solve_dare(A, B, Q, R, names=names)


def human_best_response_doubling(K_r: np.ndarray, *, A, B, Q_h, R_h) -> np.ndarray:
    """:func:`~softnash_study.control.game.human_best_response`'s gain ``K_h`` with the DARE solved by doubling."""
    A_r = A - B @ K_r
    return lqr_gain(A_r, B, solve_dare_doubling(A_r, B, Q_h, R_h, names=("Q_h", "R_h")), R_h)
