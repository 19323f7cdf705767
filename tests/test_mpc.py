"""Linear MPC: LQR equivalence, every solver against an exact solve and an independent
least-squares oracle, absolute limits about an operating point, exactness on random
problems, fallback inside the limits, bitwise reproducibility, errors."""

import json

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from modelfirst.analysis.linear import discretize, linearize
from modelfirst.diagrams.cli import main
from modelfirst.systems.controllers.mpc import (
    SOLVERS,
    LinearMpc,
    MpcConfig,
    MpcQp,
    MpcStatus,
    project_input,
)
from modelfirst.systems.plants import CartPole, Plant

CP = CartPole()
EQ = CP.upright()
_LIN = linearize(Plant(CP), EQ.x, EQ.u)
AD, BD = discretize(_LIN.A(), _LIN.B(), 1 / 64)
Q, R = np.diag([10.0, 10.0, 1.0, 1.0]), np.array([[0.1]])
_TRACK = np.array([1.0, np.inf, np.inf, np.inf])  # |cart position − x_op| ≤ 1 m, soft
X_BOUND = dict(x_min=EQ.x - _TRACK, x_max=EQ.x + _TRACK)
# |u − u_exact| [N] each solver reaches (daqp: exact to round-off). Our ADMM stops on
# OSQP's residual criteria, which the ill-conditioned soft-bound cart-pole QP meets 0.04 N
# away from the optimum: a first-order method's limit, and why it is not the default.
EXACT = {"daqp": 1e-9, "proxsuite": 1e-3, "osqp": 1e-5, "admm": 0.1, "fista": 1e-3}


def _cart_pole(**kwargs):
    config = {"horizon": 30, "Q": Q, "R": R, "u_min": -10, "u_max": 10} | kwargs
    return MpcQp(AD, BD, MpcConfig(**config), x_op=EQ.x, u_op=EQ.u)


@pytest.mark.parametrize("solver", SOLVERS)
def test_unconstrained_mpc_is_the_lqr_law_about_the_operating_point(rng, solver):
    x_op, u_op = np.array([0.3, np.pi, 0.0, 0.0]), np.array([2.0])
    mpc = MpcQp(
        AD,
        BD,
        MpcConfig(horizon=20, Q=Q, R=R, solver=solver, max_iter=20000, tolerance=1e-10),
        x_op=x_op,
        u_op=u_op,
    )
    P = scipy.linalg.solve_discrete_are(AD, BD, Q, R)
    K = np.linalg.solve(R + BD.T @ P @ BD, BD.T @ P @ AD)
    for _ in range(5):
        x0 = x_op + rng.normal(0, 0.01, 4)
        solution = mpc.solve(x0)
        assert solution.status == "solved"
        # With the Riccati terminal cost the finite-horizon optimum is LQR for any N.
        expected = u_op - K @ (x0 - x_op)
        np.testing.assert_allclose(
            solution.inputs[0], expected, atol=1e-5 * max(1, abs(expected[0]))
        )


def _lsq_oracle(A, B, config, x_op, u_op, x0):
    """An independent solve of the input-box MPC: the cost is a sum of squares of affine
    functions of U, so scipy's bounded least squares (BVLS) gives the exact optimum."""
    n, m, N = A.shape[0], B.shape[1], config.horizon
    Qm, Rm = np.atleast_2d(config.Q), np.atleast_2d(config.R)
    P = scipy.linalg.solve_discrete_are(A, B, Qm, Rm)
    rows, rhs = [], []
    # x_k = A^k δx0 + Σ A^{k-1-j} B δu_j, built by simulating unit inputs.
    for k in range(1, N + 1):
        weight = scipy.linalg.sqrtm(P if k == N else Qm).real
        Gk = np.zeros((n, N * m))
        for j in range(k):
            Gk[:, j * m : (j + 1) * m] = np.linalg.matrix_power(A, k - 1 - j) @ B
        rows.append(weight @ Gk)
        rhs.append(-weight @ np.linalg.matrix_power(A, k) @ (x0 - x_op))
    r_half = scipy.linalg.sqrtm(Rm).real
    rows.append(np.kron(np.eye(N), r_half))
    rhs.append(np.zeros(N * m))
    lo = np.tile(np.broadcast_to(config.u_min, (m,)) - u_op, N)
    hi = np.tile(np.broadcast_to(config.u_max, (m,)) - u_op, N)
    result = scipy.optimize.lsq_linear(
        np.vstack(rows), np.concatenate(rhs), bounds=(lo, hi), method="bvls", tol=1e-14
    )
    return u_op + result.x.reshape(N, m)


@pytest.mark.parametrize("solver", SOLVERS)
def test_limits_are_absolute_about_a_non_zero_operating_point(solver):
    # The reproducer: hover-like u_op = 9.81, limits 0 ≤ u ≤ 12 (absolute).
    tight = dict(max_iter=20000, tolerance=1e-10) if solver in ("admm", "fista") else {}
    config = MpcConfig(
        horizon=10, Q=[[1.0]], R=[[0.01]], u_min=0.0, u_max=12.0, solver=solver, **tight
    )
    A, B = np.array([[1.0]]), np.array([[0.1]])
    mpc = MpcQp(A, B, config, x_op=[0.0], u_op=[9.81])
    for x0 in (-5.0, 5.0, 0.3):
        oracle = _lsq_oracle(A, B, config, np.zeros(1), np.array([9.81]), np.array([x0]))
        inputs = mpc.solve([x0]).inputs
        np.testing.assert_allclose(inputs, oracle, atol=EXACT[solver])
        assert np.all(inputs >= -EXACT[solver]) and np.all(inputs <= 12 + EXACT[solver])
    assert mpc.solve([-5.0]).inputs[0, 0] == pytest.approx(12.0, abs=1e-6)  # was 14.57
    assert mpc.solve([5.0]).inputs[0, 0] == pytest.approx(0.0, abs=1e-6)  # was ≥ 9.81
    block = LinearMpc(A, B, config, period=0.1, x_op=[0.0], u_op=[9.81])
    context = block.CreateDefaultContext()
    block.GetInputPort("state").FixValue(context, [-5.0])
    Simulator(block, context).AdvanceTo(0.05)
    assert block.GetOutputPort("control").Eval(context)[0] == pytest.approx(12.0, abs=1e-6)


def test_shifting_the_operating_point_and_every_absolute_quantity_changes_nothing(rng):
    shift_x, shift_u = np.array([0.7, 0.0, -0.2, 0.1]), np.array([3.0])
    kw = dict(du_max=2.0, F=[[0.0, 0.0, 1.0, 0.0]], G=[[0.1]])
    base = _cart_pole(h=[0.5], **kw, **X_BOUND)
    moved = MpcQp(
        AD,
        BD,
        MpcConfig(
            horizon=30,
            Q=Q,
            R=R,
            u_min=-10 + shift_u,
            u_max=10 + shift_u,
            x_min=X_BOUND["x_min"] + shift_x,
            x_max=X_BOUND["x_max"] + shift_x,
            h=[0.5 + 0.0 * shift_x[2] + 0.1 * shift_u[0] + shift_x[2]],
            **kw,
        ),
        x_op=EQ.x + shift_x,
        u_op=EQ.u + shift_u,
    )
    for _ in range(5):
        x0 = EQ.x + rng.normal(0, [0.4, 0.1, 0.3, 0.3])
        u_prev = EQ.u + rng.normal(0, 1.0, 1)
        a = base.solve(x0, u_prev=u_prev).inputs
        b = moved.solve(x0 + shift_x, u_prev=u_prev + shift_u).inputs
        np.testing.assert_allclose(b - shift_u, a, atol=1e-9)


@pytest.mark.parametrize("solver", SOLVERS)
def test_every_solver_is_within_its_tolerance_of_the_exact_solve(rng, solver):
    extra = {} if solver == "fista" else X_BOUND
    mpc = _cart_pole(solver=solver, max_iter=20000, tolerance=1e-6, **extra)
    warm = None
    for _ in range(15):
        x0 = EQ.x + rng.normal(0, [0.3, 0.1, 0.3, 0.3])
        solution = mpc.solve(x0, warm=warm)
        assert solution.status == "solved"
        exact = mpc.solve_exact(x0).inputs
        assert np.abs(solution.inputs - exact).max() < EXACT[solver]
        warm = solution.warm


def test_the_three_forms_have_the_same_optimum(rng):
    forms = {
        form: _cart_pole(form=form, horizon=50, du_max=3.0, **X_BOUND)
        for form in ("prestabilised", "condensed", "sparse")
    }
    for _ in range(3):
        x0 = EQ.x + rng.normal(0, [0.4, 0.1, 0.3, 0.3])
        exact = forms["sparse"].solve_exact(x0, u_prev=[0.5]).inputs
        for form in ("prestabilised", "sparse"):
            np.testing.assert_allclose(forms[form].solve(x0, u_prev=[0.5]).inputs, exact, atol=1e-8)
        # The condensed Hessian of this unstable plant at N = 50 is ill-conditioned, the
        # prestabilised one is exactly I ⊗ 2(R + BᵀPB).
        np.testing.assert_allclose(
            forms["condensed"].solve_exact(x0, u_prev=[0.5]).inputs, exact, atol=1e-5
        )
    P_v = forms["prestabilised"].P[:50, :50]
    P_dare = scipy.linalg.solve_discrete_are(AD, BD, Q, R)
    np.testing.assert_allclose(P_v, 2 * (R + BD.T @ P_dare @ BD)[0, 0] * np.eye(50), atol=1e-9)


def _random_problem(rng):
    n, m = int(rng.integers(2, 7)), int(rng.integers(1, 4))
    while True:
        A = rng.normal(0, 1.0, (n, n))
        A *= rng.uniform(0.8, 1.25) / np.abs(np.linalg.eigvals(A)).max()
        B = rng.normal(0, 1.0, (n, m))
        ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n)])
        if np.linalg.svd(ctrb, compute_uv=False).min() > 1e-3:
            break
    soft = rng.random(n) < 0.5
    bound = np.where(soft, rng.uniform(0.5, 2.0, n), np.inf)
    config = MpcConfig(
        horizon=int(rng.integers(5, 21)),
        Q=np.diag(rng.uniform(0.1, 10.0, n)),
        R=np.diag(rng.uniform(0.01, 1.0, m)),
        u_min=-rng.uniform(0.2, 2.0, m),
        u_max=rng.uniform(0.2, 2.0, m),
        du_max=rng.uniform(0.1, 1.0, m),
        x_min=-bound,
        x_max=bound,
        slack_weight=float(rng.uniform(1e3, 1e4)),
    )
    return A, B, config


def test_the_default_solver_is_exact_on_random_constrained_problems(rng):
    # The check: 50 random stabilisable problems (n 2-6, m 1-3, boxes, rates, soft
    # state bounds, random references), a closed loop of 8 steps each.
    worst, steps = 0.0, 0
    for _ in range(50):
        A, B, config = _random_problem(rng)
        n, m = B.shape
        mpc = MpcQp(A, B, config)
        x, u_prev, warm = rng.normal(0, 1.5, n), np.zeros(m), None
        r = rng.normal(0, 0.5, n)
        for _ in range(8):
            solution = mpc.solve(x, r=r, u_prev=u_prev, warm=warm)
            assert solution.status == "solved", solution.status
            assert solution.iterations < 4 * mpc.Aqp.shape[0]  # daqp's default cap
            exact = mpc.solve_exact(x, r=r, u_prev=u_prev).inputs
            worst = max(worst, np.abs(solution.inputs - exact).max())
            u_prev, warm = solution.inputs[0], solution.warm
            x = A @ x + B @ u_prev
            steps += 1
    assert steps == 400
    assert worst < 1e-6


def _closed_loop(block, x_of_step, steps, period):
    """The block fed the states ``x_of_step(k)`` (no plant): its applied inputs."""
    context = block.CreateDefaultContext()
    simulator = Simulator(block, context)
    port, applied = block.GetInputPort("state"), []
    for k in range(steps):
        port.FixValue(context, x_of_step(k))
        simulator.AdvanceTo(k * period + period / 2)
        applied.append(
            (
                block.GetOutputPort("control").Eval(context).copy(),
                MpcStatus(int(block.GetOutputPort("status").Eval(context)[0])),
            )
        )
    return applied


def test_every_applied_input_is_inside_the_box_and_rate_limits_through_faults():
    config = MpcConfig(horizon=10, Q=Q, R=R, u_min=-10, u_max=10, du_max=1.086)
    block = LinearMpc(AD, BD, config, period=1 / 64, x_op=EQ.x, u_op=EQ.u)
    far = EQ.x + np.array([0.0, 0.25, 0.0, 0.0])
    # 5 good steps, then a NaN state for 25 steps (the shifted plan runs out after 9: LQR).
    applied = _closed_loop(block, lambda k: far if k < 5 else np.full(4, np.nan), 30, 1 / 64)
    u = np.array([a[0][0] for a in applied])
    assert [a[1] for a in applied[5:]] == [MpcStatus.FALLBACK] * 25
    assert np.all(np.isfinite(u)) and np.abs(u).max() <= 10.0
    assert np.abs(np.diff(u)).max() <= 1.086 + 1e-12
    assert np.abs(u[0] - EQ.u[0]) <= 1.086 + 1e-12  # from the held initial input


@pytest.mark.parametrize("solver", SOLVERS)
def test_solves_are_bitwise_reproducible_across_contexts_and_interleaving(solver):
    extra = {} if solver == "fista" else dict(du_max=2.0, **X_BOUND)
    config = MpcConfig(horizon=30, Q=Q, R=R, u_min=-10, u_max=10, solver=solver, **extra)
    builder = DiagramBuilder()
    block = builder.AddSystem(LinearMpc(AD, BD, config, period=1 / 64, x_op=EQ.x, u_op=EQ.u))
    source = builder.AddSystem(ConstantVectorSource(EQ.x + np.array([0.6, 0.1, 1.0, 0.0])))
    builder.Connect(source.get_output_port(), block.GetInputPort("state"))
    loggers = [
        LogVectorOutput(block.GetOutputPort(name), builder, 1 / 64)
        for name in ("control", "status", "iterations")
    ]
    diagram = builder.Build()

    def run(until, simulator=None):
        simulator = simulator or Simulator(diagram, diagram.CreateDefaultContext())
        simulator.AdvanceTo(until)
        return simulator

    def logs(simulator):
        return [logger.FindLog(simulator.get_context()).data().copy() for logger in loggers]

    first = logs(run(0.5))
    half = run(0.25)  # interleaved: a whole other run happens in the middle of this one
    second = logs(run(0.5))
    third = logs(run(0.5, half))
    for a, b, c in zip(first, second, third, strict=True):
        assert np.array_equal(a, b) and np.array_equal(a, c)


def test_a_stalled_solve_is_inaccurate_and_applies_a_projected_input():
    config = MpcConfig(
        horizon=30, Q=Q, R=R, u_min=-10, u_max=10, du_max=0.5, solver="admm", max_iter=1, **X_BOUND
    )
    block = LinearMpc(AD, BD, config, period=1 / 64, x_op=EQ.x, u_op=EQ.u)
    applied = _closed_loop(block, lambda k: EQ.x + np.array([0.2, 0.1, 0.0, 0.0]), 4, 1 / 64)
    u = np.array([a[0][0] for a in applied])
    assert [a[1] for a in applied] == [MpcStatus.INACCURATE] * 4
    assert np.abs(np.diff(np.concatenate([EQ.u, u]))).max() <= 0.5 + 1e-12
    # daqp capped at one iteration has no usable iterate (a dual method): fallback.
    capped = MpcConfig(horizon=30, Q=Q, R=R, u_min=-10, u_max=10, max_iter=1, **X_BOUND)
    block = LinearMpc(AD, BD, capped, period=1 / 64, x_op=EQ.x, u_op=EQ.u)
    applied = _closed_loop(block, lambda k: EQ.x + np.array([0.2, 0.4, 0.0, 0.0]), 2, 1 / 64)
    assert applied[0][1] == MpcStatus.FALLBACK
    lqr = EQ.u - block.qp.K @ np.array([0.2, 0.4, 0.0, 0.0])
    qp = block.qp
    assert applied[0][0] == pytest.approx(project_input(lqr, qp.u_min, qp.u_max, qp.du_max, EQ.u))


@pytest.mark.parametrize("solver", SOLVERS[:3])
def test_infeasible_hard_constraints_are_reported(solver):
    mpc = _cart_pole(horizon=10, du_max=1.0, solver=solver)
    # The previous input was 20 N: within a rate of 1 N per step, no input fits |u| ≤ 10.
    assert mpc.solve(EQ.x, u_prev=[20.0]).status == "infeasible"


def test_only_the_box_and_rate_or_an_exact_certificate_say_infeasible():
    # The independent check's case: ProxQP's own infeasibility flag fired on this feasible
    # QP (box and rate limits containing u_prev, a soft bound, N = 25); daqp, OSQP and the
    # exact solve agree on u0. ProxQP's flag is not a certificate: a failed solve.
    A = np.array([[1.2, 0.1, 0], [0, 1.0, 0.1], [0, 0, 1.0]])
    B = np.array([[0, 0.1], [0.1, 0], [0.05, 0.2]])
    x_op, u_op = np.array([3.0, -2.0, 1.0]), np.array([9.81, -4.0])
    u_min, u_max = np.array([0.0, -5.0]), np.array([12.0, -3.5])
    x0 = x_op + np.random.default_rng(0).normal(0, 1, 3)
    reference, u_prev = x_op + np.array([5.0, 0, 0]), np.clip(u_op, u_min, u_max)
    band = np.array([0.5, 10.0, 10.0])  # soft: |x − x_op| ≤ band
    inputs = {}
    for solver in ("daqp", "proxsuite", "osqp"):
        config = MpcConfig(
            horizon=25,
            Q=np.eye(3),
            R=0.1 * np.eye(2),
            u_min=u_min,
            u_max=u_max,
            du_max=[0.5, 0.2],
            x_min=x_op - band,
            x_max=x_op + band,
            solver=solver,
        )
        qp = MpcQp(A, B, config, x_op=x_op, u_op=u_op)
        solution = qp.solve(x0, reference, None, u_prev)
        assert solution.status != "infeasible"
        inputs[solver] = solution.inputs
    exact = qp.solve_exact(x0, reference, None, u_prev).inputs
    np.testing.assert_allclose(inputs["daqp"], exact, atol=1e-9)
    np.testing.assert_allclose(inputs["osqp"][0], exact[0], atol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(horizon=-1), "horizon must be a positive integer; found -1"),
        (dict(R=[[-1.0]]), "R must be symmetric positive definite"),
        (dict(Q=-np.eye(4)), "Q must be symmetric positive semidefinite"),
        (dict(Q=np.eye(3)), r"Incompatible dimensions of Q; expected \(4, 4\) but found \(3, 3\)"),
        (dict(u_min=1.0, u_max=-1.0), "lower bounds must not exceed upper bounds"),
        (dict(x_min=[0, 0, 0]), r"x_min must have 1 or 4 values; found shape \(3,\)"),
        (dict(solver="qpoases"), "unknown solver 'qpoases'; valid: daqp, proxsuite, osqp"),
        (dict(h=[1.0]), "general constraints need F or G and h"),
        (dict(F=np.ones((1, 4))), "general constraints need F or G and h"),
        (dict(solver="fista", form="sparse"), "the fista solver needs the condensed form"),
        (dict(solver="fista", du_max=1.0), "the fista solver handles input boxes only"),
        (dict(u_min=np.inf), r"u_min must not be \+inf"),
        (dict(x_max=-np.inf), "x_max must not be -inf"),
        (dict(F=np.ones((1, 4)), h=[np.nan]), "h must be a vector without NaN"),
    ],
)
def test_mpc_configuration_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MpcQp(AD, BD, MpcConfig(**({"Q": Q, "R": R} | kwargs)))


def test_mpc_model_and_step_errors_name_the_argument():
    with pytest.raises(ValueError, match="Incompatible dimensions of B"):
        MpcQp(AD, np.ones((3, 1)), MpcConfig())
    # A mode outside the unit circle that no input reaches: no stabilising Riccati solution.
    with pytest.raises(ValueError, match=r"\(A, B\) must be stabilisable"):
        MpcQp(np.diag([1.2, 0.5]), np.array([[0.0], [1.0]]), MpcConfig())
    mpc = _cart_pole(horizon=10)
    with pytest.raises(ValueError, match=r"x0 must have shape \(4,\); found \(3,\)"):
        mpc.solve(np.zeros(3))
    with pytest.raises(ValueError, match=r"u_prev must have shape \(1,\); found \(2,\)"):
        mpc.solve(EQ.x, u_prev=[0.0, 0.0])


def test_closed_loop_on_the_nonlinear_cart_pole_applies_the_exact_mpc_input(capsys):
    assert main(["run", "cartpole-mpc", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)["metrics"]
    # Every applied input against Clarabel's (polished) solve of the same QP.
    assert m["max_u_error_vs_exact"] < 1e-6
    assert m["max_abs_x"] <= 1.0  # soft bound on the nonlinear plant, from 0.6 m at 1.5 m/s
    assert m["final_angle_error_rad"] < 1e-3
    assert m["steps_fallback"] == 0 and m["steps_inaccurate"] == 0


def test_home_made_solvers_match_the_exact_solve_along_the_pendulum_loop(capsys):
    assert main(["run", "mpc-solvers", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)["metrics"]
    for solver, tolerance in (("fista", 1e-5), ("admm", 1e-5), ("osqp", 1e-7), ("daqp", 1e-9)):
        assert m[f"{solver}_max_u_error"] < tolerance  # N·m, against Clarabel on the same QP


def test_ltv_mpc_tracks_the_planned_path_within_its_limits(capsys):
    assert main(["run", "robot-mpc", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    m, p = out["metrics"], out["parameters"]
    assert m["max_tracking_error_m"] < 0.03 < m["initial_error_m"] + 1e-9  # converged from 5 cm
    # Accelerations are constraints of the QP, solved exactly: the applied commands meet them.
    assert m["max_abs_accel"] <= p["a_max"] * (1 + 1e-9)
    assert m["max_abs_angular_accel"] <= p["alpha_max"] * (1 + 1e-9)
    assert m["steps_fallback"] == 0


def test_preview_of_a_constant_target_equals_the_constant_reference(rng):
    mpc = _cart_pole(horizon=20)
    x0, target = EQ.x + rng.normal(0, 0.05, 4), EQ.x + np.array([0.3, 0.0, 0.0, 0.0])
    constant = mpc.solve(x0, r=target).inputs
    preview = mpc.solve(x0, r=np.tile(target, (20, 1))).inputs
    np.testing.assert_allclose(preview, constant, atol=1e-9)
    # A target that only moves at the end of the horizon is anticipated now.
    late = np.tile(EQ.x, (20, 1))
    late[10:, 0] += 0.3
    assert abs(mpc.solve(x0, r=late).inputs[0, 0] - mpc.solve(x0).inputs[0, 0]) > 1e-3
    with pytest.raises(ValueError, match=r"r must have shape \(4,\) or \(20, 4\)"):
        mpc.qp(x0, r=np.zeros(3))


def test_slack_is_zero_when_the_hard_problem_is_feasible():
    mpc = _cart_pole(**X_BOUND)
    assert np.abs(mpc.solve(EQ.x + np.array([0.5, 0.05, 0.0, 0.0])).slacks).max() < 1e-9
    # Far beyond the bound the soft constraint keeps the problem solvable, with slack.
    assert mpc.solve(EQ.x + np.array([1.3, 0.0, 0.5, 0.0])).slacks.max() > 0.1


@pytest.mark.parametrize("solver", ["daqp", "osqp", "proxsuite"])
def test_general_linear_constraints_hold(solver):
    # F x_{k+1} + G u_k ≤ h: the cart's speed plus a tenth of the force stays below 0.2.
    F, G, h = np.array([[0.0, 0.0, 1.0, 0.0]]), np.array([[0.1]]), [0.2 + 0.1 * EQ.u[0]]
    mpc = _cart_pole(horizon=20, F=F, G=G, h=h, solver=solver)
    x0 = EQ.x + np.array([-0.5, 0.05, 0.0, 0.0])
    solution = mpc.solve(x0)
    assert solution.status == "solved"
    x, worst = x0, -np.inf
    for u in solution.inputs:
        x = EQ.x + AD @ (x - EQ.x) + BD @ (u - EQ.u)
        worst = max(worst, (F @ x + G @ u)[0])
    assert worst == pytest.approx(h[0], abs=1e-6)  # active, and met
    free = _cart_pole(horizon=20)
    assert not np.allclose(free.solve(x0).inputs, solution.inputs, atol=1e-3)
