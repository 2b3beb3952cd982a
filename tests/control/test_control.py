"""The SoftNash controller against the paper's equations, by independent recomputation.

Every expected value here is computed in the test from first principles (closed-form
ZOH of a mass-damper, scipy's DARE, the Bellman quadratic, the Gaussian KL), never
copied from the code's own output.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
import scipy.signal
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from softnash_study.config.protocol import Mode, Protocol, load_protocol
from softnash_study.control import compute_gains, kl_to_softness, stylus_model
from softnash_study.control.dynamics import continuous_model, discretize_zoh
from softnash_study.control.modes import mode_gains
from softnash_study.control.riccati import dare_residual, is_stabilizable, lqr_gain, solve_dare
from softnash_study.control.softnash import bellman_cost, best_response, best_response_gains, gaussian_kl
from softnash_study.errors import ModelError

ROOT = Path(__file__).resolve().parents[2]
OMEGA6 = ROOT / "protocols" / "softnash-omega6.yaml"

FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def protocol() -> Protocol:
    return load_protocol(OMEGA6).protocol


@pytest.fixture(scope="module")
def gains(protocol):
    return compute_gains(protocol)


def with_controller(protocol: Protocol, **changes) -> Protocol:
    data = protocol.model_dump()
    data["controller"].update(changes)
    return Protocol.model_validate(data)


def scipy_lqr(A, B, Q, R):
    """K = (R + B'PB)^-1 B'PA with P from scipy.linalg.solve_discrete_are."""
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A), P


def riccati_residual(P, A, B, Q, R):
    """||Q + A'PA - A'PB (R + B'PB)^-1 B'PA - P||_F / ||P||_F, written out independently."""
    BtPA = B.T @ P @ A
    res = Q + A.T @ P @ A - BtPA.T @ np.linalg.inv(R + B.T @ P @ B) @ BtPA - P
    return np.linalg.norm(res) / np.linalg.norm(P)


def spd(draw_values, n):
    M = np.asarray(draw_values, dtype=float).reshape(n, n)
    return M @ M.T + 0.1 * np.eye(n)


matrix3 = st.lists(st.floats(-2, 2), min_size=9, max_size=9)


# --------------------------------------------------------------------------- dynamics


def analytic_zoh(m: float, b: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One axis of m p'' = F - b p' held over dt, integrated by hand (a = b/m)::

        v(dt) = e^{-a dt} v0 + (1 - e^{-a dt}) / b F
        p(dt) = p0 + (1 - e^{-a dt}) / a v0 + (dt - (1 - e^{-a dt}) / a) / b F
    """
    a = b / m
    g = -np.expm1(-a * dt)  # 1 - e^{-a dt}, accurate for small a dt
    A = np.array([[1.0, g / a], [0.0, 1.0 - g]])
    B = np.array([[(dt - g / a) / b], [g / b]])
    return A, B


@FAST
@given(
    mass=st.lists(st.floats(0.05, 5.0), min_size=3, max_size=3),
    damping=st.lists(st.floats(0.1, 50.0), min_size=3, max_size=3),
    dt=st.floats(1e-4, 0.05),
)
def test_zoh_equals_the_integrated_mass_damper(mass, damping, dt):
    model = stylus_model(mass, damping, dt)
    A = np.zeros((6, 6))
    B = np.zeros((6, 3))
    for i in range(3):
        Ai, Bi = analytic_zoh(mass[i], damping[i], dt)
        idx = [i, 3 + i]
        A[np.ix_(idx, idx)] = Ai
        B[idx, i] = Bi[:, 0]
    np.testing.assert_allclose(model.A, A, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(model.B, B, rtol=1e-7, atol=1e-15)


@FAST
@given(mass=st.floats(0.05, 5.0), damping=st.floats(0.1, 50.0), dt=st.floats(1e-4, 0.05))
def test_zoh_equals_scipy_cont2discrete(mass, damping, dt):
    Ac, Bc = continuous_model(np.full(3, mass), np.full(3, damping))
    # the continuous model itself: p' = v, m v' = F - b v
    np.testing.assert_array_equal(Ac[:3, 3:], np.eye(3))
    np.testing.assert_allclose(Ac[3:, 3:], -damping / mass * np.eye(3))
    np.testing.assert_allclose(Bc[3:], np.eye(3) / mass)
    Ad, Bd, *_ = scipy.signal.cont2discrete((Ac, Bc, np.eye(6), np.zeros((6, 3))), dt, method="zoh")
    A, B = discretize_zoh(Ac, Bc, dt)
    np.testing.assert_allclose(A, Ad, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(B, Bd, rtol=1e-10, atol=1e-16)


def test_zoh_is_a_semigroup(gains):
    """Exact discretisation: holding zero input for 2 dt is A(dt)^2."""
    md = gains.model
    A2, _ = discretize_zoh(md.Ac, md.Bc, 2 * md.dt)
    np.testing.assert_allclose(A2, md.A @ md.A, rtol=1e-12, atol=1e-15)


def test_model_arrays_are_read_only(gains):
    with pytest.raises(ValueError):
        gains.model.A[0, 0] = 2.0
    with pytest.raises(ValueError):
        gains.modes[1].K[0, 0] = 0.0


@pytest.mark.parametrize("mass, damping, field", [(-0.3, 2.0, "stylus.mass_kg"), (0.3, -1.0, "stylus.damping_Ns_per_m"),
                                                  (np.nan, 2.0, "stylus.mass_kg")])
def test_bad_stylus_model_is_a_model_error(mass, damping, field):
    with pytest.raises(ModelError, match=field):
        stylus_model(mass, damping, 1e-3)


def test_bad_dt_is_a_model_error():
    Ac, Bc = continuous_model(np.ones(3), np.ones(3))
    with pytest.raises(ModelError, match=r"dt: must be > 0, got 0"):
        discretize_zoh(Ac, Bc, 0.0)


# --------------------------------------------------------------------------- Riccati


def test_P_solves_the_riccati_equation(gains):
    md = gains.model
    P = gains.P
    assert riccati_residual(P, md.A, md.B, gains.Q, gains.R) < 1e-10
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0
    # the stabilising solution: A - BK inside the unit circle
    K = np.linalg.solve(gains.R + md.B.T @ P @ md.B, md.B.T @ P @ md.A)
    assert np.abs(np.linalg.eigvals(md.A - md.B @ K)).max() < 1


def test_Q_is_the_error_weight_of_the_protocol(gains, protocol):
    """Q = C'Q_r C + velocity weight, C = [I 0] selecting the position error."""
    C = np.hstack([np.eye(3), np.zeros((3, 3))])
    Cv = np.hstack([np.zeros((3, 3)), np.eye(3)])
    c = protocol.controller
    expected = C.T @ (c.Q_r * np.eye(3)) @ C + Cv.T @ (c.Q_r_velocity * np.eye(3)) @ Cv
    np.testing.assert_array_equal(gains.Q, expected)
    np.testing.assert_array_equal(gains.R, c.R_r * np.eye(3))
    np.testing.assert_array_equal(gains.S, c.S * np.eye(3))
    np.testing.assert_array_equal(gains.alpha, c.alpha * np.eye(3))


@FAST
@given(q=st.lists(st.floats(0.0, 1e6), min_size=6, max_size=6), r=matrix3)
def test_solve_dare_residual_with_random_weights(gains, q, r):
    md = gains.model
    Q = np.diag(q) + 1e-6 * np.eye(6)
    R = spd(r, 3)
    P = solve_dare(md.A, md.B, Q, R)
    assert riccati_residual(P, md.A, md.B, Q, R) < 1e-8
    assert dare_residual(P, md.A, md.B, Q, R) < 1e-8


def test_unstabilisable_pair_is_a_model_error():
    """An unstable mode (eigenvalue 2) that the input cannot reach: no stabilising P exists."""
    A = np.diag([2.0, 0.5])
    B = np.array([[0.0], [1.0]])
    assert not is_stabilizable(A, B)
    with pytest.raises(ModelError, match="not stabilisable"):
        solve_dare(A, B, np.eye(2), np.eye(1))


def test_stylus_pair_is_stabilisable(gains):
    # the position integrators sit on the unit circle; the force reaches them through the velocity
    assert is_stabilizable(gains.model.A, gains.model.B)


def test_riccati_rejects_bad_shapes_and_indefinite_R(gains):
    md = gains.model
    with pytest.raises(ModelError, match=r"R_r: expected \(3, 3\) but found \(2, 2\)"):
        solve_dare(md.A, md.B, gains.Q, np.eye(2), names=("Q_r", "R_r"))
    with pytest.raises(ModelError, match=r"Q_r: expected \(6, 6\) but found \(3, 3\)"):
        solve_dare(md.A, md.B, np.eye(3), np.eye(3), names=("Q_r", "R_r"))
    with pytest.raises(ModelError, match="R_r: must be positive definite"):
        solve_dare(md.A, md.B, gains.Q, -np.eye(3), names=("Q_r", "R_r"))


# --------------------------------------------------------------------------- the best response


def test_tau_zero_is_scipys_lqr_gain(gains):
    md = gains.model
    K_lqr, _ = scipy_lqr(md.A, md.B, gains.Q, gains.R)
    nash0 = gains.mode("NASH_0")
    np.testing.assert_allclose(nash0.K, K_lqr, rtol=1e-9, atol=1e-9 * np.abs(K_lqr).max())
    np.testing.assert_array_equal(nash0.alpha_tau, np.zeros((3, 3)))


def test_every_softnash_mode_is_the_papers_closed_form(gains, protocol):
    """K_r(tau) = H^-1 B'P_r A, alpha(tau) = H^-1 tau S alpha, H = R_r + tau S + B'P_r B (literal reading)."""
    md = gains.model
    _, P = scipy_lqr(md.A, md.B, gains.Q, gains.R)
    for mode in protocol.modes:
        if mode.kind != "softnash":
            continue
        g = gains.mode(mode.name)
        H = gains.R + mode.tau * gains.S + md.B.T @ P @ md.B
        np.testing.assert_allclose(g.K, np.linalg.inv(H) @ md.B.T @ P @ md.A, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(g.alpha_tau, np.linalg.inv(H) @ (mode.tau * gains.S @ gains.alpha), rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(g.H, H, rtol=1e-9)


@FAST
@given(tau1=st.floats(0.0, 1e3), gap=st.floats(1e-2, 1e3), s=st.floats(0.05, 20.0), r=matrix3)
def test_gain_norm_strictly_decreasing_in_tau(gains, tau1, gap, s, r):
    """Shrinking authority, S = s I (as in the protocols): ||K_r(tau)|| strictly decreases (2- and F-norm)."""
    md = gains.model
    R = spd(r, 3)
    _, P = scipy_lqr(md.A, md.B, gains.Q, R)
    kw = dict(A=md.A, B=md.B, P=P, R=R, S=s * np.eye(3), alpha=np.eye(3))
    K1 = best_response_gains(tau=tau1, **kw).K
    K2 = best_response_gains(tau=tau1 + gap, **kw).K
    assert np.linalg.norm(K2, 2) < np.linalg.norm(K1, 2)
    assert np.linalg.norm(K2) < np.linalg.norm(K1)


@FAST
@given(tau1=st.floats(0.0, 1e3), gap=st.floats(1e-2, 1e3), smat=matrix3, r=matrix3)
def test_authority_decreases_in_the_loewner_order_for_any_S(gains, tau1, gap, smat, r):
    """For a general S > 0, what decreases is K'H K = A'P B H^-1 B'P A (H^-1 is Loewner-decreasing in tau)."""
    md = gains.model
    R, S = spd(r, 3), spd(smat, 3)
    _, P = scipy_lqr(md.A, md.B, gains.Q, R)
    kw = dict(A=md.A, B=md.B, P=P, R=R, S=S, alpha=np.eye(3))
    g1, g2 = best_response_gains(tau=tau1, **kw), best_response_gains(tau=tau1 + gap, **kw)
    W1, W2 = g1.K.T @ g1.H @ g1.K, g2.K.T @ g2.H @ g2.K
    assert np.linalg.eigvalsh(W1 - W2).min() >= -1e-9 * np.abs(W1).max()


def test_spectral_norm_can_grow_with_tau_when_S_is_not_isotropic():
    """The paper's 'reduces the magnitude of K_r(tau)' needs S to commute with R + B'PB (e.g. S = s I).

    A 2-D case with R + B'PB = [[9, -4], [-4, 3]], S = [[19, -18], [-18, 19]], B'PA = [[2, -3], [-1, 1]]
    (B = I, P = I/2, A = 2 B'PA, R = H0 - I/2).
    """
    H0 = np.array([[9.0, -4.0], [-4.0, 3.0]])
    S = np.array([[19.0, -18.0], [-18.0, 19.0]])
    M = np.array([[2.0, -3.0], [-1.0, 1.0]])
    kw = dict(A=2 * M, B=np.eye(2), P=0.5 * np.eye(2), R=H0 - 0.5 * np.eye(2), S=S, alpha=np.eye(2))
    K0, K1 = best_response_gains(tau=0.0, **kw).K, best_response_gains(tau=0.05, **kw).K
    np.testing.assert_allclose(K0, np.linalg.solve(H0, M))
    assert np.linalg.norm(K1, 2) > np.linalg.norm(K0, 2)


@FAST
@given(tau=st.floats(0.0, 1e3), r=st.floats(0.1, 10.0), s=st.floats(0.1, 10.0), a=st.floats(0.1, 2.0))
def test_isotropic_scaling_law(gains, tau, r, s, a):
    """R_r = r I, S = s I, alpha = a I, B'P_r B = c I (identical decoupled axes):
    H = (r + c + tau s) I, so K_r(tau) = K_r(0) (r + c) / (r + c + tau s) and alpha(tau) = a tau s / (r + c + tau s);
    authority and alignment add up: K_r(tau)/K_r(0) + alpha(tau)/a = 1."""
    md = gains.model
    _, P = scipy_lqr(md.A, md.B, gains.Q, r * np.eye(3))
    BtPB = md.B.T @ P @ md.B
    c = BtPB[0, 0]
    np.testing.assert_allclose(BtPB, c * np.eye(3), rtol=1e-9, atol=1e-12 * c)
    kw = dict(A=md.A, B=md.B, P=P, R=r * np.eye(3), S=s * np.eye(3), alpha=a * np.eye(3))
    g0, g = best_response_gains(tau=0.0, **kw), best_response_gains(tau=tau, **kw)
    shrink = (r + c) / (r + c + tau * s)
    np.testing.assert_allclose(g.K, shrink * g0.K, rtol=1e-9, atol=1e-12 * np.abs(g0.K).max())
    np.testing.assert_allclose(g.alpha_tau, a * tau * s / (r + c + tau * s) * np.eye(3), rtol=1e-9, atol=1e-15)


def test_alpha_tau_limits(gains):
    md = gains.model
    kw = dict(A=md.A, B=md.B, P=gains.P, R=gains.R, S=gains.S, alpha=gains.alpha)
    assert np.array_equal(best_response_gains(tau=0.0, **kw).alpha_tau, np.zeros((3, 3)))
    far = best_response_gains(tau=1e6, **kw)
    np.testing.assert_allclose(far.alpha_tau, gains.alpha, atol=1e-3)
    assert np.abs(far.K).max() < 1e-3 * np.abs(best_response_gains(tau=0.0, **kw).K).max()


@FAST
@given(alpha=matrix3, smat=matrix3)
def test_alpha_tau_tends_to_a_matrix_alpha(gains, alpha, smat):
    md = gains.model
    a = np.asarray(alpha).reshape(3, 3)
    g = best_response_gains(A=md.A, B=md.B, P=gains.P, R=gains.R, S=spd(smat, 3), alpha=a, tau=1e9)
    np.testing.assert_allclose(g.alpha_tau, a, atol=1e-3)


@FAST
@given(tau=st.floats(0.0, 1e4), smat=matrix3, r=matrix3)
def test_H_is_positive_definite(gains, tau, smat, r):
    md = gains.model
    R = spd(r, 3)
    _, P = scipy_lqr(md.A, md.B, gains.Q, R)
    g = best_response_gains(A=md.A, B=md.B, P=P, R=R, S=spd(smat, 3), alpha=np.eye(3), tau=tau)
    np.testing.assert_allclose(g.H, g.H.T)
    assert np.linalg.eigvalsh(g.H).min() > 0


@pytest.mark.parametrize("tau", [-1.0, np.inf, np.nan])
def test_bad_tau_is_a_model_error(gains, tau):
    md = gains.model
    with pytest.raises(ModelError, match="tau: must be >= 0"):
        best_response_gains(A=md.A, B=md.B, P=gains.P, R=gains.R, S=gains.S, alpha=gains.alpha, tau=tau)


@settings(max_examples=80, deadline=None)
@given(
    e=st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3),
    v=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    u_h=st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3),
    tau=st.floats(0.0, 50.0),
    delta=st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
    alpha=matrix3,
    smat=matrix3,
)
def test_best_response_minimises_the_bellman_quadratic(gains, e, v, u_h, tau, delta, alpha, smat):
    """J(u* + d) - J(u*) = d'H d > 0 for every perturbation d, and grad J(u*) = 0 (matrix alpha, S)."""
    md = gains.model
    d = np.asarray(delta)
    assume(np.linalg.norm(d) > 1e-3)
    x, uh = np.concatenate([e, v]), np.asarray(u_h)
    a, S = np.asarray(alpha).reshape(3, 3), spd(smat, 3)
    kw = dict(A=md.A, B=md.B, P=gains.P, R=gains.R, S=S, alpha=a, tau=tau)
    g = best_response_gains(**kw)
    u = best_response(x, uh, g)
    J = lambda w: bellman_cost(w, x=x, u_h=uh, Q=gains.Q, **kw)  # noqa: E731
    J0, J1 = J(u), J(u + d)
    rise = d @ (gains.R + tau * S + md.B.T @ gains.P @ md.B) @ d
    assert J1 > J0
    assert J1 - J0 == pytest.approx(rise, rel=1e-6, abs=1e-9 * abs(J0))
    # stationarity of the quadratic, written from the cost: 2(R u + tau S (u - a uh) + B'P(Ax + Bu)) = 0
    grad = gains.R @ u + tau * S @ (u - a @ uh) + md.B.T @ gains.P @ (md.A @ x + md.B @ u)
    scale = np.abs(md.B.T @ gains.P @ md.A @ x).max() + tau * np.abs(S @ a @ uh).max() + 1e-9
    assert np.abs(grad).max() < 1e-9 * scale


def test_bellman_cost_is_the_written_stage_cost_plus_value(gains):
    md = gains.model
    rng = np.random.default_rng(3)
    x, uh, u = rng.normal(size=6) * 0.01, rng.normal(size=3), rng.normal(size=3)
    tau = 2.5
    xn = md.A @ x + md.B @ u
    l_r = x @ gains.Q @ x + u @ gains.R @ u + tau * (u - gains.alpha @ uh) @ gains.S @ (u - gains.alpha @ uh)
    J = bellman_cost(u, x=x, u_h=uh, A=md.A, B=md.B, P=gains.P, Q=gains.Q, R=gains.R, S=gains.S, alpha=gains.alpha, tau=tau)
    assert J == pytest.approx(l_r + xn @ gains.P @ xn, rel=1e-12)


def test_best_response_is_batched(gains):
    md = gains.model
    g = best_response_gains(A=md.A, B=md.B, P=gains.P, R=gains.R, S=gains.S, alpha=gains.alpha, tau=2.0)
    rng = np.random.default_rng(0)
    X, U = rng.normal(size=(5, 6)), rng.normal(size=(5, 3))
    batch = best_response(X, U, g)
    for i in range(5):
        np.testing.assert_allclose(batch[i], -g.K @ X[i] + g.alpha_tau @ U[i], rtol=1e-12)


# --------------------------------------------------------------------------- the two P_r readings


def test_literal_reading_shares_one_P(gains):
    assert gains.value_function == "literal"
    for m in gains.modes:
        if m.kind == "softnash":
            np.testing.assert_array_equal(m.P, gains.P)


def test_inflated_reading_is_the_lqr_gain_with_inflated_effort(protocol):
    g = compute_gains(with_controller(protocol, value_function="inflated"))
    md = g.model
    for mode in protocol.modes:
        if mode.kind != "softnash":
            continue
        m = g.mode(mode.name)
        K_lqr, P_tau = scipy_lqr(md.A, md.B, g.Q, g.R + mode.tau * g.S)
        np.testing.assert_allclose(m.K, K_lqr, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(m.P, P_tau, rtol=1e-8)
        assert riccati_residual(m.P, md.A, md.B, g.Q, g.R + mode.tau * g.S) < 1e-10
        H = g.R + mode.tau * g.S + md.B.T @ P_tau @ md.B
        np.testing.assert_allclose(m.alpha_tau, np.linalg.solve(H, mode.tau * g.S @ g.alpha), rtol=1e-8, atol=1e-12)


def test_the_two_readings_agree_at_tau_zero_and_differ_after(protocol, gains):
    inflated = compute_gains(with_controller(protocol, value_function="inflated"))
    np.testing.assert_allclose(inflated.mode("NASH_0").K, gains.mode("NASH_0").K, rtol=1e-9)
    # the inflated value function is larger (costlier effort), so its gains are larger than the literal ones
    for name in ("NASH_1", "NASH_8"):
        assert np.linalg.norm(inflated.mode(name).K) > np.linalg.norm(gains.mode(name).K)


def test_per_mode_override_changes_only_that_mode(protocol, gains):
    data = protocol.model_dump()
    data["modes"][3]["overrides"] = {"S": 4.0}
    g = compute_gains(Protocol.model_validate(data))
    md = g.model
    name = protocol.modes[3].name
    tau = protocol.modes[3].tau
    H = g.R + tau * 4.0 * np.eye(3) + md.B.T @ g.P @ md.B
    np.testing.assert_allclose(g.mode(name).K, np.linalg.solve(H, md.B.T @ g.P @ md.A), rtol=1e-8, atol=1e-9)
    for other in protocol.modes:
        if other.name != name:
            np.testing.assert_array_equal(g.mode(other.name).K, gains.mode(other.name).K)


def test_invalid_override_is_refused_by_the_schema():
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match=r"R_r[\s\S]*positive definite"):
        Mode(name="NASH_X", kind="softnash", tau=1.0, overrides={"R_r": -1.0})


# --------------------------------------------------------------------------- classic and none


def test_classic_is_its_pd_and_none_is_zero(gains, protocol):
    c = protocol.controller.classic
    classic, none = gains.mode("CLASSIC"), gains.mode("NONE")
    np.testing.assert_array_equal(classic.K, np.hstack([c.stiffness_N_per_m * np.eye(3), c.damping_Ns_per_m * np.eye(3)]))
    np.testing.assert_array_equal(classic.alpha_tau, np.zeros((3, 3)))
    assert classic.tau is None and none.tau is None
    np.testing.assert_array_equal(none.K, np.zeros((3, 6)))
    np.testing.assert_array_equal(none.G, np.zeros((3, 9)))


def test_the_servo_law_G_is_the_best_response(gains):
    """F = G [x~; p'] equals u_r* = -K x~ + alpha(tau) u_h with u_h = k_uh p'."""
    rng = np.random.default_rng(1)
    for m in gains.modes:
        xe, pdot = rng.normal(size=6), rng.normal(size=3)
        expected = -m.K @ xe + m.alpha_tau @ (m.k_uh * pdot)
        np.testing.assert_allclose(m.G @ np.concatenate([xe, pdot]), expected, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------- stability


def human_response(A_cl, B, Q_h, R_h):
    P = scipy.linalg.solve_discrete_are(A_cl, B, Q_h, R_h)
    return np.linalg.solve(R_h + B.T @ P @ B, B.T @ P @ A_cl)


def test_spectral_radii_recomputed(gains):
    """The paper's closed loop x+ = (A - B K_r) x + B alpha(tau) u_h, with u_h = k_uh [0 I] x (target at rest)."""
    md = gains.model
    E_v = np.hstack([np.zeros((3, 3)), np.eye(3)])
    for m in gains.modes:
        A_cl = md.A - md.B @ m.K + md.B @ m.alpha_tau @ (m.k_uh * E_v)
        rho = np.abs(np.linalg.eigvals(A_cl)).max()
        assert m.spectral_radius == pytest.approx(rho, rel=1e-12)
        K_h = human_response(A_cl, md.B, gains.Q_h, gains.R_h)
        np.testing.assert_allclose(m.K_h, K_h, rtol=1e-7, atol=1e-9)
        rho_h = np.abs(np.linalg.eigvals(A_cl - md.B @ K_h)).max()
        assert m.spectral_radius_with_human == pytest.approx(rho_h, rel=1e-9)
        assert m.stable == (rho <= 1 + 1e-12 and rho_h < 1)


def test_bundled_protocol_is_stable_without_warnings(gains):
    for m in gains.modes:
        assert m.stable, m.name
        assert m.warnings == (), m.name
    # NONE leaves the position integrators on the unit circle (marginally stable), the others are strict
    assert gains.mode("NONE").spectral_radius == pytest.approx(1.0, abs=1e-12)
    assert all(m.spectral_radius < 1 for m in gains.modes if m.kind != "none")


def test_softer_modes_converge_more_slowly(gains):
    rhos = [m.spectral_radius for m in gains.modes if m.kind == "softnash"]
    taus = [m.tau for m in gains.modes if m.kind == "softnash"]
    assert taus == sorted(taus)
    assert all(a < b for a, b in zip(rhos, rhos[1:]))


def _with_gain(protocol, k_uh):
    return with_controller(protocol, human_command_gain_Ns_per_m=k_uh)


def test_feed_through_above_damping_warns(protocol, gains):
    """Warning iff k_uh alpha(tau) > b (the velocity feed-through acts as negative damping)."""
    b = protocol.stylus.damping_Ns_per_m
    a8 = gains.mode("NASH_8").alpha_tau[0, 0]  # alpha(tau) does not depend on k_uh
    threshold = b / a8
    above = compute_gains(_with_gain(protocol, 1.05 * threshold)).mode("NASH_8")
    below = compute_gains(_with_gain(protocol, 0.95 * threshold)).mode("NASH_8")
    assert any("exceeds the modelled damping" in w for w in above.warnings)
    assert not any("exceeds the modelled damping" in w for w in below.warnings)
    assert "NASH_8" in above.warnings[0]


def test_huge_human_command_gain_is_flagged_unstable(protocol):
    g = compute_gains(_with_gain(protocol, 50.0))
    md = g.model
    m = g.mode("NASH_8")
    A_cl = md.A - md.B @ m.K + md.B @ m.alpha_tau @ (50.0 * np.hstack([np.zeros((3, 3)), np.eye(3)]))
    assert np.abs(np.linalg.eigvals(A_cl)).max() > 1
    assert not m.stable
    assert any("unstable" in w for w in m.warnings)
    assert any("exceeds the modelled damping" in w for w in m.warnings)
    # modes without feed-through are unaffected
    assert g.mode("CLASSIC").stable and g.mode("NASH_0").stable and g.mode("NASH_0").warnings == ()


# --------------------------------------------------------------------------- the KL view


@FAST
@given(beta=st.floats(1e-3, 1e3), sig=matrix3)
def test_kl_to_softness_is_beta_and_half_inverse_covariance(beta, sig):
    Sigma0 = spd(sig, 3)
    tau, S = kl_to_softness(beta, Sigma0)
    assert tau == beta
    np.testing.assert_allclose(2.0 * S @ Sigma0, np.eye(3), atol=1e-9)


def my_kl(mu, Sigma, mu0, Sigma0):
    """KL(N(mu, Sigma) || N(mu0, Sigma0)) = 1/2 [tr(S0^-1 S) + (mu0-mu)'S0^-1(mu0-mu) - k + ln det S0 - ln det S]."""
    k = len(mu)
    iS0 = np.linalg.inv(Sigma0)
    d = mu0 - mu
    return 0.5 * (np.trace(iS0 @ Sigma) + d @ iS0 @ d - k + np.log(np.linalg.det(Sigma0) / np.linalg.det(Sigma)))


@FAST
@given(sig=matrix3, u1=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
       u2=st.lists(st.floats(-3, 3), min_size=3, max_size=3), uh=st.lists(st.floats(-3, 3), min_size=3, max_size=3))
def test_narrow_gaussian_kl_is_the_quadratic_penalty_plus_a_constant(sig, u1, u2, uh):
    """KL(N(u, eps I) || N(alpha u_h, Sigma0)) = 1/2 (u - alpha u_h)'Sigma0^-1(u - alpha u_h) + c(eps) + O(eps):
    the u-dependent part is tau^-1 times the soft penalty (u - alpha u_h)'S(u - alpha u_h) with S = Sigma0^-1/2."""
    Sigma0 = spd(sig, 3)
    alpha = 0.8
    mu0 = alpha * np.asarray(uh)
    _, S = kl_to_softness(1.0, Sigma0)
    k = 3
    for eps in (1e-4, 1e-7):
        Sig = eps * np.eye(3)
        const = 0.5 * (-k + np.log(np.linalg.det(Sigma0)) - k * np.log(eps))
        for u in (np.asarray(u1), np.asarray(u2)):
            kl = my_kl(u, Sig, mu0, Sigma0)
            assert gaussian_kl(u, Sig, mu0, Sigma0) == pytest.approx(kl, rel=1e-9, abs=1e-9)
            penalty = (u - mu0) @ S @ (u - mu0)
            # the remainder is exactly eps tr(Sigma0^-1)/2 -> 0
            assert kl - const - penalty == pytest.approx(0.5 * eps * np.trace(np.linalg.inv(Sigma0)), rel=1e-5, abs=1e-9)


def test_kl_regularised_stage_problem_gives_the_best_response(gains):
    """Minimise l_r without the soft term + V(x+) + beta KL(N(u, eps I) || N(alpha u_h, Sigma0)) numerically:
    its minimiser is the closed-form best response with (tau, S) = kl_to_softness(beta, Sigma0)."""
    md = gains.model
    rng = np.random.default_rng(7)
    L = rng.normal(size=(3, 3))
    Sigma0 = L @ L.T + 0.5 * np.eye(3)
    beta, eps = 3.0, 1e-8
    x = np.concatenate([rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.1])
    uh = rng.normal(size=3)
    alpha = gains.alpha

    def objective(u):
        xn = md.A @ x + md.B @ u
        return x @ gains.Q @ x + u @ gains.R @ u + xn @ gains.P @ xn + beta * my_kl(u, eps * np.eye(3), alpha @ uh, Sigma0)

    res = scipy.optimize.minimize(objective, np.zeros(3), method="BFGS", options={"gtol": 1e-10})
    tau, S = kl_to_softness(beta, Sigma0)
    g = best_response_gains(A=md.A, B=md.B, P=gains.P, R=gains.R, S=S, alpha=alpha, tau=tau)
    np.testing.assert_allclose(res.x, best_response(x, uh, g), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("beta, Sigma0, match", [(0.0, np.eye(3), "beta: must be > 0"),
                                                 (1.0, -np.eye(3), "Sigma0: must be positive definite"),
                                                 (1.0, np.ones((2, 3)), "Sigma0: expected a square matrix")])
def test_kl_to_softness_rejects_bad_input(beta, Sigma0, match):
    with pytest.raises(ModelError, match=match):
        kl_to_softness(beta, Sigma0)


def test_lqr_gain_matches_scipy(gains):
    md = gains.model
    K_lqr, P = scipy_lqr(md.A, md.B, gains.Q, gains.R)
    np.testing.assert_allclose(lqr_gain(md.A, md.B, P, gains.R), K_lqr, rtol=1e-12)
