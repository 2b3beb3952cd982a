"""The doubling DARE solver (control/doubling.py): a Riccati solution, the Schur solver's, and its fallback."""

from __future__ import annotations

import numpy as np
import pytest

from softnash_study.config.protocol import load_protocol
from softnash_study.control.doubling import MAX_DOUBLINGS, human_best_response_doubling, sda_kernel, solve_dare_doubling
from softnash_study.control.game import human_best_response
from softnash_study.control.modes import compute_gains, human_weights
from softnash_study.control.riccati import solve_dare
from softnash_study.errors import ModelError
from softnash_study.simulator.participant import draw_participant, true_plant


def _residual(P, A, B, Q, R):
    """``||A'PA - P - A'PB (R + B'PB)^-1 B'PA + Q|| / ||P||``, written out here."""
    G = R + B.T @ P @ B
    res = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.inv(G) @ B.T @ P @ A + Q
    return np.linalg.norm(res) / np.linalg.norm(P)


@pytest.mark.parametrize("seed", range(8))
def test_a_random_stabilisable_system(seed):
    rng = np.random.default_rng(seed)
    n, m = 6, 3
    A = rng.standard_normal((n, n)) * 0.6
    B = rng.standard_normal((n, m))
    L = rng.standard_normal((n, n))
    Q = L @ L.T + 0.1 * np.eye(n)
    R = np.diag(rng.uniform(0.5, 2.0, m))
    P = solve_dare_doubling(A, B, Q, R)
    assert _residual(P, A, B, Q, R) < 1e-12
    assert np.allclose(P, P.T, rtol=0, atol=1e-12 * np.abs(P).max())
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    assert np.abs(np.linalg.eigvals(A - B @ K)).max() < 1  # the stabilising solution
    assert np.allclose(P, solve_dare(A, B, Q, R), rtol=1e-10, atol=0)


def test_the_study_humans_match_the_schur_solver():
    """Every simulated participant's best response to every mode of the shipped protocol (the DAREs power solves)."""
    p = load_protocol("protocols/softnash-omega6.yaml").protocol
    gains = compute_gains(p)
    worst, doublings = 0.0, []
    for seed in range(12):
        prm = draw_participant(p.population, seed)
        A, B, _ = true_plant(p, prm)
        Q_h, R_h = human_weights(p.controller, prm.effort_scale)
        for mg in gains.modes:
            K_r = np.asarray(mg.K_eff)
            K_schur, _ = human_best_response(K_r, A=A, B=B, Q_h=Q_h, R_h=R_h)
            K = human_best_response_doubling(K_r, A=A, B=B, Q_h=Q_h, R_h=R_h)
            worst = max(worst, np.abs(K - K_schur).max() / np.abs(K_schur).max())
            A_r = np.ascontiguousarray(A - B @ K_r)
            _, k = sda_kernel(A_r, np.ascontiguousarray(B @ np.linalg.solve(R_h, B.T)), Q_h, 1e-14, MAX_DOUBLINGS)
            doublings.append(k)
    assert worst < 1e-10
    assert 0 < max(doublings) <= 30  # quadratic convergence, closed loops at 1 kHz with radius ~0.996


def test_no_stabilising_solution_gets_the_schur_solvers_error():
    """An unstable mode that no input reaches: doubling does not settle, and the Schur solver's ModelError is raised."""
    A = np.diag([1.2, 0.5])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(ModelError, match="not stabilisable"):
        solve_dare_doubling(A, B, np.eye(2), np.eye(1))
