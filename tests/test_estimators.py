"""Observers and Kalman filters: exact error dynamics, consistency (NIS, covariance),
steady-state oracle, AutoDiff Jacobians; noise and quantisation blocks."""

import numpy as np
import pytest
from pydrake.systems.estimators import (
    DiscreteTimeSteadyStateKalmanFilter,
    LuenbergerObserver,
    SteadyStateKalmanFilter,
)
from pydrake.systems.primitives import ConstantVectorSource, MatrixGain

from modelfirst.analysis.design import observer_gain
from modelfirst.analysis.linear import discretize
from modelfirst.analysis.response import ramp_error
from modelfirst.systems.estimators import (
    BackwardDifference,
    DiscreteObserver,
    ExtendedKalmanFilter,
    TimeVaryingKalmanFilter,
)
from modelfirst.systems.numerics import rk4_step
from modelfirst.systems.plants import DcMotorCurrent, LinearPlant, Pendulum, Plant
from modelfirst.systems.sensors import AddGaussianNoise, Quantizer
from modelfirst.systems.simulation import Session, simulate_plant

A = np.array([[1.0, 0.05], [-0.1, 0.95]])
B = np.array([[0.0], [0.05]])
C = np.array([[1.0, 0.0]])


def step(block, context, u, y):
    """One periodic update of a discrete block with fixed inputs."""
    block.GetInputPort("control").FixValue(context, u)
    block.GetInputPort("measurement").FixValue(context, y)
    context.SetDiscreteState(block.EvalUniquePeriodicDiscreteUpdate(context).value())


def test_observer_error_follows_a_minus_lc_exactly(session):
    motor = DcMotorCurrent()
    T = 1 / 64
    Ad, Bd = discretize(motor.A, motor.B, T)
    L = observer_gain(Ad, C, [0.5, 0.6])
    observer = DiscreteObserver(Ad, Bd, C, L, period=T)

    def drive(builder, plant):
        block = builder.AddSystem(observer)
        volts = builder.AddSystem(ConstantVectorSource([6.0]))
        omega = builder.AddSystem(MatrixGain(C))
        builder.Connect(volts.get_output_port(), plant.get_input_port())
        builder.Connect(volts.get_output_port(), block.GetInputPort("control"))
        builder.Connect(plant.GetOutputPort("state"), omega.get_input_port())
        builder.Connect(omega.get_output_port(), block.GetInputPort("measurement"))
        return {"estimate": block.GetOutputPort("estimated_state")}

    logs = simulate_plant(motor, 30 * T, session=session, drive=drive, x0=[0.5, 1.0], log_period=T)
    x, xhat = logs["state"][1], logs["estimate"][1]
    e0 = np.array([0.5, 1.0])
    for k in (5, 10, 20):
        expected = np.linalg.matrix_power(Ad - L @ C, k) @ e0
        # The continuous plant is integrated to 1e-6 relative accuracy (Session.simulate).
        np.testing.assert_allclose(x[k] - xhat[k], expected, atol=1e-5 * np.abs(e0).max())


def test_time_varying_kf_converges_to_the_steady_state_gain():
    W, V = np.diag([1e-4, 1e-3]), np.array([[1e-2]])
    kf = TimeVaryingKalmanFilter(A, B, C, W, V, period=0.1, x0=np.zeros(2), P0=np.eye(2))
    context = kf.CreateDefaultContext()
    for _ in range(400):
        step(kf, context, [0.0], [0.0])
    P = kf.GetOutputPort("covariance").Eval(context).reshape(2, 2)
    # Oracle: Drake's steady-state filter. Its gain L (predictor form) equals A·K∞.
    L = DiscreteTimeSteadyStateKalmanFilter(A, C, W, V)
    P_prior = A @ P @ A.T + W
    K = P_prior @ C.T @ np.linalg.inv(C @ P_prior @ C.T + V)
    np.testing.assert_allclose(A @ K, L, rtol=1e-6)


def kalman_recursion(A, B, C, W, V, x0, P0, inputs, measurements):
    """Oracle: the textbook discrete Kalman filter written out with numpy ("current"
    form: predict with the last input, then correct with y_k; k = 0 corrects the prior).
    Returns x̂_k|k, P_k|k, the innovations and the NIS, step by step."""
    x, P = np.array(x0, float), np.array(P0, float)
    out = []
    for k, (u_last, y) in enumerate(zip(inputs, measurements, strict=True)):
        if k:
            x = A @ x + B @ u_last
            P = A @ P @ A.T + W
        S = C @ P @ C.T + V
        K = P @ C.T @ np.linalg.inv(S)
        nu = y - C @ x
        x = x + K @ nu
        P = (np.eye(len(x)) - K @ C) @ P  # equal to Joseph's form for the optimal K
        out.append((x.copy(), P.copy(), nu, float(nu @ np.linalg.solve(S, nu))))
    return out


def test_time_varying_kf_equals_the_textbook_recursion_on_the_same_data():
    rng = np.random.default_rng(3)
    W, V = np.diag([1e-3, 2e-3]), np.array([[5e-3]])
    x0, P0 = np.array([0.2, -0.1]), 0.1 * np.eye(2)
    kf = TimeVaryingKalmanFilter(A, B, C, W, V, period=0.1, x0=x0, P0=P0)
    context = kf.CreateDefaultContext()
    inputs = rng.normal(0.0, 1.0, (60, 1))  # inputs[k]: applied over the period before k
    measurements = rng.normal(0.0, 0.5, (60, 1))  # any data: the filters must agree on it
    expected = kalman_recursion(A, B, C, W, V, x0, P0, inputs, measurements)
    for u, y, (x, P, nu, nis) in zip(inputs, measurements, expected, strict=True):
        step(kf, context, u, y)
        np.testing.assert_allclose(
            kf.GetOutputPort("estimated_state").Eval(context), x, rtol=1e-9, atol=1e-12
        )
        np.testing.assert_allclose(
            kf.GetOutputPort("covariance").Eval(context).reshape(2, 2), P, rtol=1e-9, atol=1e-14
        )
        np.testing.assert_allclose(
            kf.GetOutputPort("innovation").Eval(context), nu, rtol=1e-9, atol=1e-12
        )
        assert kf.GetOutputPort("nis").Eval(context)[0] == pytest.approx(nis, rel=1e-9)


def test_kalman_filter_is_consistent_on_seeded_monte_carlo():
    # 300 runs × 40 steps of x+ = A x + B u + w, y = C x + v: the filter's own
    # covariance must match the actual error spread, and NIS must average p = 1.
    rng = np.random.default_rng(7)
    W, V = np.diag([1e-3, 2e-3]), np.array([[5e-3]])
    P0 = 0.1 * np.eye(2)
    kf = TimeVaryingKalmanFilter(A, B, C, W, V, period=0.1, x0=np.zeros(2), P0=P0)
    errors, nis = [], []
    for _ in range(300):
        context = kf.CreateDefaultContext()
        x = rng.multivariate_normal(np.zeros(2), P0)
        u = np.zeros(1)  # the input applied over the last period
        for k in range(40):
            if k:
                x = A @ x + B @ u + rng.multivariate_normal(np.zeros(2), W)
            step(kf, context, u, C @ x + rng.normal(0, np.sqrt(V[0, 0]), 1))
            u = np.array([np.sin(0.3 * k)])
        errors.append(x - kf.GetOutputPort("estimated_state").Eval(context))
        nis.append(kf.GetOutputPort("nis").Eval(context)[0])
    errors = np.array(errors)
    P = kf.GetOutputPort("covariance").Eval(context).reshape(2, 2)
    # Sample covariance of 300 errors: relative standard error √(2/300) ≈ 8 %; 25 % is 3σ.
    np.testing.assert_allclose(np.cov(errors.T), P, rtol=0.25, atol=0.1 * np.abs(P).max())
    # NIS ~ χ²(1): mean 1, standard error of the mean √(2/300) ≈ 0.08.
    assert np.mean(nis) == pytest.approx(1.0, abs=0.25)


def test_ekf_jacobian_is_the_derivative_of_the_rk4_step():
    pendulum = Pendulum()
    ekf = ExtendedKalmanFilter(
        pendulum,
        C=[[1.0, 0.0]],
        W=1e-6 * np.eye(2),
        V=[[1e-4]],
        period=0.01,
        x0=[2.0, 0.5],
        P0=np.eye(2),
    )
    x, u = np.array([2.0, 0.5]), np.array([0.3])
    x_next, F = ekf._transition(x, u)
    np.testing.assert_allclose(x_next, rk4_step(pendulum, x, u, 0.01, 4), atol=1e-15)
    eps = 1e-6
    numeric = np.column_stack(
        [
            (
                rk4_step(pendulum, x + eps * e, u, 0.01, 4)
                - rk4_step(pendulum, x - eps * e, u, 0.01, 4)
            )
            / (2 * eps)
            for e in np.eye(2)
        ]
    )
    np.testing.assert_allclose(F, numeric, atol=1e-8)


def test_ekf_is_consistent_on_the_nonlinear_pendulum():
    # Simulate the pendulum with the same RK4 model plus process noise; NIS averages 1.
    rng = np.random.default_rng(11)
    pendulum = Pendulum()
    W, V, T = np.diag([1e-6, 1e-4]), np.array([[1e-4]]), 0.02
    ekf = ExtendedKalmanFilter(
        pendulum, C=[[1.0, 0.0]], W=W, V=V, period=T, x0=[1.0, 0.0], P0=0.01 * np.eye(2)
    )
    nis = []
    for _ in range(40):
        context = ekf.CreateDefaultContext()
        x = np.array([1.0, 0.0]) + rng.multivariate_normal(np.zeros(2), 0.01 * np.eye(2))
        for k in range(50):
            if k:
                x = rk4_step(pendulum, x, np.zeros(1), T, 4) + rng.multivariate_normal(
                    np.zeros(2), W
                )
            step(ekf, context, [0.0], [x[0] + rng.normal(0, 1e-2)])
            if k >= 10:
                nis.append(ekf.GetOutputPort("nis").Eval(context)[0])
    # 1600 correlated-in-time samples of χ²(1): the mean is within ±0.15 of 1.
    assert np.mean(nis) == pytest.approx(1.0, abs=0.15)


def test_filters_skip_non_finite_measurements():
    kf = TimeVaryingKalmanFilter(
        A, B, C, 1e-3 * np.eye(2), [[1e-2]], period=0.1, x0=[1.0, 0.0], P0=np.eye(2)
    )
    context = kf.CreateDefaultContext()
    step(kf, context, [0.0], [np.nan])
    assert np.isnan(kf.GetOutputPort("nis").Eval(context)[0])
    np.testing.assert_allclose(kf.GetOutputPort("estimated_state").Eval(context), [1.0, 0.0])


def test_backward_difference_velocity():
    block = BackwardDifference(period=0.5)
    context = block.CreateDefaultContext()
    for y in (1.0, 2.0, 2.5):
        block.get_input_port().FixValue(context, [y])
        context.SetDiscreteState(block.EvalUniquePeriodicDiscreteUpdate(context).value())
    np.testing.assert_allclose(block.GetOutputPort("estimated_state").Eval(context), [2.5, 1.0])


def test_gaussian_noise_is_seeded_and_has_the_requested_sigma():
    def sample(seed):
        logs = simulate_plant(
            LinearPlant([[0.0]], [[0.0]]),
            20.0,
            session=Session(),
            drive=lambda builder, plant: _noise(builder, plant),
            seed=seed,
            log_period=0.01,
        )
        return logs["noisy"][1][1:, 0]

    a, b, c = sample(1), sample(1), sample(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # 2000 samples: the std estimate has a 1.6 % standard error.
    assert a.std() == pytest.approx(0.3, rel=0.06)
    assert abs(a.mean()) < 4 * 0.3 / np.sqrt(a.size)


def _noise(builder, plant):
    zero = builder.AddSystem(ConstantVectorSource([0.0]))
    builder.Connect(zero.get_output_port(), plant.get_input_port())
    return {"noisy": AddGaussianNoise(builder, plant.GetOutputPort("state"), 0.3, period=0.01)}


def test_quantizer_rounds_and_floors():
    for mode, expected in (("round", [0.25, -0.5, 1.0]), ("floor", [0.0, -0.5, 0.75])):
        q = Quantizer(3, 0.25, mode=mode)
        context = q.CreateDefaultContext()
        q.get_input_port().FixValue(context, [0.2, -0.4, 0.99])
        np.testing.assert_allclose(q.get_output_port().Eval(context), expected)
    with pytest.raises(ValueError, match="resolution must be finite and > 0"):
        Quantizer(1, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(W=-np.eye(2)), "W must be symmetric positive semidefinite"),
        (dict(V=[[1.0, 0.0]]), r"Incompatible dimensions of V"),
        (
            dict(P0=np.eye(3)),
            r"Incompatible dimensions of P0; expected \(2, 2\) but found \(3, 3\)",
        ),
    ],
)
def test_kalman_configuration_errors(kwargs, match):
    args = dict(W=np.eye(2), V=[[1.0]], period=0.1, x0=np.zeros(2), P0=np.eye(2)) | kwargs
    with pytest.raises(ValueError, match=match):
        TimeVaryingKalmanFilter(A, B, C, **args)


def test_drakes_continuous_observers_work_on_our_plants():
    # Drake's LuenbergerObserver and SteadyStateKalmanFilter take our Plant as it is
    # (it has one input and, for this motor, one output: the full state).
    motor = DcMotorCurrent()
    plant = Plant(motor)
    context = plant.CreateDefaultContext()
    plant.get_input_port().FixValue(context, [0.0])
    L = motor.A + 20.0 * np.eye(2)  # A − L·I = −20 I
    observer = LuenbergerObserver(plant, context, L)
    obs_context = observer.CreateDefaultContext()
    xhat, y, u = np.array([0.1, -0.2]), np.array([1.0, 0.5]), np.array([2.0])
    obs_context.SetContinuousState(xhat)
    observer.GetInputPort("observed_system_output").FixValue(obs_context, y)
    observer.GetInputPort("observed_system_input").FixValue(obs_context, u)
    expected = motor.A @ xhat + motor.B @ u + L @ (y - xhat)
    np.testing.assert_allclose(observer.EvalTimeDerivatives(obs_context).CopyToVector(), expected)
    # The Kalman builder linearises our plant through AutoDiffXd. Oracle: the steady-state
    # gain of the continuous filter from scipy's Riccati solver, L = P Cᵀ V⁻¹ with
    # A P + P Aᵀ − P Cᵀ V⁻¹ C P + W = 0 (C = I: the output is the full state).
    from scipy.linalg import solve_continuous_are

    W, V = np.diag([1e-3, 1e-3]), 1e-2 * np.eye(2)
    kalman = SteadyStateKalmanFilter(plant, context, W=W, V=V)
    P = solve_continuous_are(motor.A.T, np.eye(2), W, V)
    np.testing.assert_allclose(kalman.L(), P @ np.linalg.inv(V), rtol=1e-8)
    # And the filter runs the observer law with that gain.
    kf_context = kalman.CreateDefaultContext()
    kf_context.SetContinuousState(xhat)
    kalman.GetInputPort("observed_system_output").FixValue(kf_context, y)
    kalman.GetInputPort("observed_system_input").FixValue(kf_context, u)
    expected = motor.A @ xhat + motor.B @ u + kalman.L() @ (y - xhat)
    np.testing.assert_allclose(kalman.EvalTimeDerivatives(kf_context).CopyToVector(), expected)


def test_ramp_error_of_a_type_1_loop_is_slope_over_kv():
    # ẋ = u, u = Kp(r − x), r = s·t: steady ramp error s/Kp.
    t = np.linspace(0, 20, 2001)
    kp, slope = 2.0, 0.5
    y = slope * t - slope / kp * (1 - np.exp(-kp * t))
    assert ramp_error(t, y, slope) == pytest.approx(slope / kp, rel=1e-9)
