"""Design tools: closed forms of the course, oracles, errors."""

import control as ct
import numpy as np
import pytest
import scipy.signal

from modelfirst.analysis.design import (
    PidGains,
    ackermann,
    dlqr,
    find_ultimate_gain,
    finite_horizon_dlqr,
    finite_horizon_lqr,
    lqr,
    observer_gain,
    pid_grid_search,
    place,
    servo_lqr,
    ziegler_nichols,
)
from modelfirst.analysis.margins import loop_margins

DI_A = np.array([[0.0, 1.0], [0.0, 0.0]])
DI_B = np.array([[0.0], [1.0]])


def test_double_integrator_lqr_closed_form():
    K, S = lqr(DI_A, DI_B, np.eye(2), [[1.0]])
    np.testing.assert_allclose(K, [[1.0, np.sqrt(3.0)]], rtol=1e-10)
    np.testing.assert_allclose(S, [[np.sqrt(3), 1], [1, np.sqrt(3)]], rtol=1e-10)


def test_lqr_and_dlqr_match_python_control(rng):
    for _ in range(5):
        A, B = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
        Q, R = np.diag(rng.uniform(0.5, 2, 4)), np.diag(rng.uniform(0.5, 2, 2))
        np.testing.assert_allclose(lqr(A, B, Q, R)[0], ct.lqr(A, B, Q, R)[0], rtol=1e-6, atol=1e-8)
        Ad = 0.5 * A / np.abs(np.linalg.eigvals(A)).max()
        np.testing.assert_allclose(
            dlqr(Ad, B, Q, R)[0], ct.dlqr(Ad, B, Q, R)[0], rtol=1e-6, atol=1e-8
        )


def test_course_exercise_2_pole_placement():
    A, B = np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([[0.0], [1.0]])
    np.testing.assert_allclose(ackermann(A, B, [-2, -3]), [[7.0, 5.0]], atol=1e-12)


def test_ackermann_agrees_with_scipy_place_poles(rng):
    for _ in range(5):
        A, B = rng.normal(size=(4, 4)), rng.normal(size=(4, 1))
        wanted = np.array([-1.0, -2.0, -3.0 + 1j, -3.0 - 1j])
        K = ackermann(A, B, wanted)
        np.testing.assert_allclose(K, scipy.signal.place_poles(A, B, wanted).gain_matrix, rtol=1e-6)
        got = np.sort_complex(np.linalg.eigvals(A - B @ K))
        np.testing.assert_allclose(got, np.sort_complex(wanted), atol=1e-8)


def test_multi_input_placement_and_observer_duality(rng):
    A, B, C = rng.normal(size=(4, 4)), rng.normal(size=(4, 2)), rng.normal(size=(1, 4))
    wanted = [-1.0, -2.0, -3.0, -4.0]
    K = place(A, B, wanted)
    np.testing.assert_allclose(
        np.sort(np.linalg.eigvals(A - B @ K).real), sorted(wanted), atol=1e-8
    )
    L = observer_gain(A, C, [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(
        np.sort(np.linalg.eigvals(A - L @ C).real), [0.1, 0.2, 0.3, 0.4], atol=1e-8
    )


def test_finite_horizon_dlqr_cost_is_the_simulated_cost(rng):
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    Q, R, Qf = np.eye(2), np.array([[0.5]]), 3 * np.eye(2)
    K, P = finite_horizon_dlqr(A, B, Q, R, 15, Qf)
    x0 = rng.normal(size=2)
    x, cost = x0.copy(), 0.0
    for k in range(15):
        u = -K[k] @ x
        cost += x @ Q @ x + u @ R @ u
        x = A @ x + B @ u
    cost += x @ Qf @ x
    assert x0 @ P[0] @ x0 == pytest.approx(cost, rel=1e-12)
    # Any perturbation of the optimal sequence costs more (brute-force check).
    for _ in range(20):
        x, perturbed = x0.copy(), 0.0
        for k in range(15):
            u = -K[k] @ x + 0.05 * rng.normal(size=1)
            perturbed += x @ Q @ x + u @ R @ u
            x = A @ x + B @ u
        assert perturbed + x @ Qf @ x > cost
    # A long horizon recovers the stationary gain (Riccati converges).
    K_long, _ = finite_horizon_dlqr(A, B, Q, R, 400)
    np.testing.assert_allclose(K_long[0], dlqr(A, B, Q, R)[0], rtol=1e-8)


def test_continuous_finite_horizon_lqr_tends_to_lqr():
    result = finite_horizon_lqr(DI_A, DI_B, np.eye(2), [[1.0]], 30.0)
    np.testing.assert_allclose(result.K.value(0.0), [[1.0, np.sqrt(3.0)]], rtol=1e-4)


def test_servo_lqr_has_zero_static_error_under_a_constant_disturbance():
    A, B, C = np.array([[-5.0]]), np.array([[10.0]]), np.array([[1.0]])
    K, Ki = servo_lqr(A, B, C, [[1.0]], [[0.1]], [[100.0]])
    # Closed loop (x, z) with reference r = 1 and input disturbance d = 0.3.
    Acl = np.block([[A - B @ K, -B @ Ki], [-C, np.zeros((1, 1))]])
    forcing = np.array([B[0, 0] * 0.3, 1.0])
    x_ss = np.linalg.solve(Acl, -forcing)
    assert x_ss[0] == pytest.approx(1.0, abs=1e-12)


def test_lqr_loop_has_the_classical_margins(rng):
    # Single-input continuous LQR (Kalman's return-difference inequality): phase margin
    # ≥ 60°, infinite upward gain margin, and the gain may drop to one half (−6.02 dB).
    for _ in range(5):
        A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 1))
        K, _ = lqr(A, B, np.eye(3), [[1.0]])
        margins = loop_margins(A, B, K)
        assert margins.phase_deg >= 60.0 - 1e-6
        assert margins.gain_db == np.inf or margins.gain_db <= -20 * np.log10(2) + 1e-6


def test_ziegler_nichols_and_ultimate_gain_by_simulation():
    # P(s) = 1/(s + 1)³: −180° at ω = √3 where |P| = 1/8, so K_u = 8, T_u = 2π/√3.
    sys = ct.tf([1.0], [1.0, 3.0, 3.0, 1.0])

    def response(kp):
        closed = ct.feedback(kp * sys, 1)
        t = np.linspace(0, 60, 6001)
        return ct.step_response(closed, t)

    ku, tu = find_ultimate_gain(response, 4.0, 12.0, iterations=25)
    assert ku == pytest.approx(8.0, rel=1e-3)
    assert tu == pytest.approx(2 * np.pi / np.sqrt(3), rel=1e-2)
    gains = ziegler_nichols(ku, tu)
    assert gains.kp == pytest.approx(0.6 * ku)
    assert gains.ki == pytest.approx(1.2 * ku / tu)
    assert gains.kd == pytest.approx(0.075 * ku * tu)


def test_pid_grid_search_finds_the_minimum():
    best, cost = pid_grid_search(
        lambda g: (g.kp - 2) ** 2 + (g.ki - 1) ** 2 + g.kd, [1, 2, 3], [0, 1], [0, 0.5]
    )
    assert best == PidGains(2.0, 1.0, 0.0) and cost == 0.0


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (
            lambda: lqr(DI_A, DI_B, np.eye(3), [[1.0]]),
            r"Incompatible dimensions of Q; expected \(2, 2\) but found \(3, 3\)",
        ),
        (lambda: lqr(DI_A, DI_B, np.eye(2), [[0.0]]), "R must be symmetric positive definite"),
        (lambda: lqr(DI_A, DI_B, -np.eye(2), [[1.0]]), "Q must be positive semidefinite"),
        (lambda: lqr(DI_A, DI_B, [[1, 2], [0, 1]], [[1.0]]), "Q must be symmetric"),
        (
            lambda: place(np.diag([1.0, 2.0]), [[1.0], [0.0]], [-1, -2]),
            r"not controllable: modes 2",
        ),
        (lambda: place(DI_A, DI_B, [-1, -2, -3]), "expected 2 poles; found 3"),
        (lambda: observer_gain(np.diag([1.0, 2.0]), [[1.0, 0.0]], [0.1, 0.2]), "not observable"),
        (
            lambda: finite_horizon_dlqr(DI_A, DI_B, np.eye(2), [[1.0]], -1),
            "horizon must be a positive integer",
        ),
        (lambda: ziegler_nichols(0.0, 1.0), "K_u and T_u must be > 0"),
    ],
)
def test_design_errors(call, match):
    with pytest.raises(ValueError, match=match):
        call()
