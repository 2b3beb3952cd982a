"""The two-player LQ game: the feedback Nash equilibrium checked by independent best responses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from softnash_study.config.protocol import load_protocol
from softnash_study.control import compute_gains
from softnash_study.control.game import human_best_response, robot_best_response, solve_feedback_nash
from softnash_study.errors import ConvergenceError

OMEGA6 = Path(__file__).resolve().parents[2] / "protocols" / "softnash-omega6.yaml"


@pytest.fixture(scope="module")
def gains():
    return compute_gains(load_protocol(OMEGA6).protocol)


def game_kw(g, tau):
    return dict(A=g.model.A, B=g.model.B, Q_r=g.Q, R_r=g.R, S=g.S, alpha=g.alpha, tau=tau, Q_h=g.Q_h, R_h=g.R_h)


def robot_br_by_hand(K_h, *, A, B, Q_r, R_r, S, alpha, tau):
    """The soft robot's best response to u_h = -K_h x, derived in the test.

    With u_h = -K_h x the stage cost x'Q_r x + u'R_r u + tau (u + alpha K_h x)'S(u + alpha K_h x) is
    x'(Q_r + tau K_h'alpha'S alpha K_h)x + u'(R_r + tau S)u + 2 x'(tau K_h'alpha'S)u on x+ = (A - B K_h)x + B u:
    an LQR with a cross term, solved by scipy's DARE (argument s), K = (R + B'PB)^-1 (B'P A_h + N').
    """
    A_h = A - B @ K_h
    Q = Q_r + tau * K_h.T @ alpha.T @ S @ alpha @ K_h
    R = R_r + tau * S
    N = tau * K_h.T @ alpha.T @ S
    P = scipy.linalg.solve_discrete_are(A_h, B, Q, R, s=N)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A_h + N.T)


def human_br_by_hand(K_r, *, A, B, Q_h, R_h):
    A_r = A - B @ K_r
    P = scipy.linalg.solve_discrete_are(A_r, B, Q_h, R_h)
    return np.linalg.solve(R_h + B.T @ P @ B, B.T @ P @ A_r)


def rel(a, b):
    return np.linalg.norm(a - b) / max(1.0, np.linalg.norm(b))


@pytest.mark.parametrize("name", ["NASH_0", "NASH_1", "NASH_2", "NASH_3", "NASH_5", "NASH_8"])
def test_nash_gains_are_mutual_best_responses(gains, name):
    tau = gains.mode(name).tau
    kw = game_kw(gains, tau)
    sol = solve_feedback_nash(**kw)
    robot_kw = {k: kw[k] for k in ("A", "B", "Q_r", "R_r", "S", "alpha", "tau")}
    human_kw = {k: kw[k] for k in ("A", "B", "Q_h", "R_h")}
    assert rel(sol.K_r, robot_br_by_hand(sol.K_h, **robot_kw)) < 1e-9
    assert rel(sol.K_h, human_br_by_hand(sol.K_r, **human_kw)) < 1e-9
    assert sol.residual_r < 1e-9 and sol.residual_h < 1e-9
    rho = np.abs(np.linalg.eigvals(kw["A"] - kw["B"] @ (sol.K_r + sol.K_h))).max()
    assert rho < 1
    assert sol.spectral_radius == pytest.approx(rho, rel=1e-12)


def test_value_matrices_solve_their_riccati_equations(gains):
    kw = game_kw(gains, 2.0)
    sol = solve_feedback_nash(**kw)
    A, B = kw["A"], kw["B"]
    # human: P_h = Q_h + A_r'P_h A_r - A_r'P_h B (R_h + B'P_h B)^-1 B'P_h A_r with A_r = A - B K_r
    A_r = A - B @ sol.K_r
    Ph = sol.P_h
    res_h = kw["Q_h"] + A_r.T @ Ph @ A_r - A_r.T @ Ph @ B @ np.linalg.solve(kw["R_h"] + B.T @ Ph @ B, B.T @ Ph @ A_r) - Ph
    assert np.linalg.norm(res_h) / np.linalg.norm(Ph) < 1e-9
    # robot: P_r is the cost-to-go of its own stage cost along the equilibrium closed loop,
    # P_r = A_cl'P_r A_cl + Q_r + K_r'R_r K_r + tau D'S D (a Lyapunov equation)
    A_cl = A - B @ (sol.K_r + sol.K_h)
    D = sol.K_r - kw["alpha"] @ sol.K_h  # u_r - alpha u_h = -K_r x + alpha K_h x = -D x
    W = kw["Q_r"] + sol.K_r.T @ kw["R_r"] @ sol.K_r + kw["tau"] * D.T @ kw["S"] @ D
    P_lyap = scipy.linalg.solve_discrete_lyapunov(A_cl.T, W)
    np.testing.assert_allclose(sol.P_r, P_lyap, rtol=1e-7)


def test_tau_zero_robot_ignores_the_human_cost_term(gains):
    """At tau = 0 the robot's best response to K_h is the plain LQR on A - B K_h."""
    kw = game_kw(gains, 0.0)
    sol = solve_feedback_nash(**kw)
    A_h = kw["A"] - kw["B"] @ sol.K_h
    P = scipy.linalg.solve_discrete_are(A_h, kw["B"], kw["Q_r"], kw["R_r"])
    K = np.linalg.solve(kw["R_r"] + kw["B"].T @ P @ kw["B"], kw["B"].T @ P @ A_h)
    assert rel(sol.K_r, K) < 1e-9


@settings(max_examples=15, deadline=None)
@given(tau=st.floats(0.0, 20.0), effort=st.floats(0.3, 3.0), alpha=st.floats(0.0, 1.5))
def test_equilibrium_for_random_weights(gains, tau, effort, alpha):
    kw = game_kw(gains, tau)
    kw["R_h"] = effort * kw["R_h"]
    kw["alpha"] = alpha * np.eye(3)
    sol = solve_feedback_nash(**kw)
    K_r, _ = robot_best_response(sol.K_h, **{k: kw[k] for k in ("A", "B", "Q_r", "R_r", "S", "alpha", "tau")})
    K_h, _ = human_best_response(sol.K_r, **{k: kw[k] for k in ("A", "B", "Q_h", "R_h")})
    assert rel(sol.K_r, K_r) < 1e-9 and rel(sol.K_h, K_h) < 1e-9
    assert np.abs(np.linalg.eigvals(kw["A"] - kw["B"] @ (sol.K_r + sol.K_h))).max() < 1


def test_library_best_responses_match_the_derivation(gains):
    kw = game_kw(gains, 3.0)
    rng = np.random.default_rng(2)
    K_h = 0.1 * np.abs(rng.normal(size=(3, 6))) * np.hstack([np.full((3, 3), 100.0), np.full((3, 3), 5.0)])
    robot_kw = {k: kw[k] for k in ("A", "B", "Q_r", "R_r", "S", "alpha", "tau")}
    K_r, _ = robot_best_response(K_h, **robot_kw)
    assert rel(K_r, robot_br_by_hand(K_h, **robot_kw)) < 1e-9


def test_max_iter_one_raises_convergence_error(gains):
    with pytest.raises(ConvergenceError, match=r"tau=2\) did not converge in 1 best-response iterations"):
        solve_feedback_nash(**game_kw(gains, 2.0), max_iter=1)


def test_unreachable_tolerance_raises_convergence_error(gains):
    with pytest.raises(ConvergenceError, match="did not converge"):
        solve_feedback_nash(**game_kw(gains, 2.0), tol=0.0, max_iter=30)


def test_convergence_error_exit_code():
    assert ConvergenceError.exit_code == 3
    assert issubclass(ConvergenceError, ArithmeticError)
