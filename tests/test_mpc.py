"""Linear MPC: LQR equivalence, home-made solvers vs an exact solve, soft constraints,
closed-loop constraints, fallback and status, errors."""

import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from modelfirst.analysis.linear import discretize, linearize
from modelfirst.diagrams.cli import main
from modelfirst.systems.controllers.mpc import LinearMpc, MpcConfig, MpcQp, MpcStatus
from modelfirst.systems.plants import CartPole, Plant

CP = CartPole()
EQ = CP.upright()
_LIN = linearize(Plant(CP), EQ.x, EQ.u)
AD, BD = discretize(_LIN.A(), _LIN.B(), 1 / 64)
Q, R = np.diag([10.0, 10.0, 1.0, 1.0]), np.array([[0.1]])
X_BOUND = dict(x_min=[-1, -np.inf, -np.inf, -np.inf], x_max=[1, np.inf, np.inf, np.inf])


@pytest.mark.parametrize("solver", ["osqp", "admm", "fista"])
def test_unconstrained_mpc_is_the_lqr_law(rng, solver):
    mpc = MpcQp(
        AD, BD, MpcConfig(horizon=20, Q=Q, R=R, solver=solver, max_iter=20000, tolerance=1e-10)
    )
    for _ in range(5):
        x0 = rng.normal(0, 0.01, 4)  # small: no constraint is active (there are none)
        z, status, _, _ = mpc.solve(x0)
        assert status == "solved"
        # With the Riccati terminal cost the finite-horizon optimum is LQR for any N.
        np.testing.assert_allclose(
            mpc.inputs(z[0])[:1], -mpc.K @ x0, atol=1e-5 * max(1, np.abs(mpc.K @ x0).max())
        )


@pytest.mark.parametrize(("solver", "tolerance"), [("osqp", 1e-3), ("admm", 2e-2), ("fista", 2e-2)])
def test_solvers_agree_with_the_exact_interior_point_solve(rng, solver, tolerance):
    extra = {} if solver == "fista" else X_BOUND
    mpc = MpcQp(
        AD, BD, MpcConfig(horizon=30, Q=Q, R=R, u_min=-10, u_max=10, solver=solver, **extra)
    )
    solved = 0
    for _ in range(15):
        x0 = rng.normal(0, [0.3, 0.1, 0.3, 0.3])
        z, status, _, _ = mpc.solve(x0)
        if status != "solved":
            continue  # a stall is handled by the block's fallback (tested below)
        solved += 1
        exact = mpc.solve_exact(x0)
        assert abs(mpc.inputs(z[0])[0] - exact[0]) < tolerance
    assert solved >= 12


def test_sparse_and_condensed_forms_have_the_same_optimum(rng):
    config = MpcConfig(horizon=25, Q=Q, R=R, u_min=-10, u_max=10, du_max=3.0, **X_BOUND)
    sparse, condensed = (
        MpcQp(AD, BD, config, form="sparse"),
        MpcQp(AD, BD, config, form="condensed"),
    )
    for _ in range(5):
        x0 = rng.normal(0, [0.4, 0.1, 0.3, 0.3])
        a = sparse.inputs(sparse.solve_exact(x0, u_prev=[0.5]))
        b = condensed.inputs(condensed.solve_exact(x0, u_prev=[0.5]))
        # Both solved by Clarabel; the condensed form of an unstable plant is less well
        # conditioned, so the two agree to ~2e-4 N here.
        np.testing.assert_allclose(a, b, atol=1e-3)


def test_slack_is_zero_when_the_hard_problem_is_feasible():
    mpc = MpcQp(AD, BD, MpcConfig(horizon=30, Q=Q, R=R, u_min=-10, u_max=10, **X_BOUND))
    z = mpc.solve_exact(np.array([0.5, 0.05, 0.0, 0.0]))
    assert np.abs(mpc.slacks(z)).max() < 1e-6
    # Far beyond the bound the soft constraint keeps the problem solvable, with slack.
    z = mpc.solve_exact(np.array([1.3, 0.0, 0.5, 0.0]))
    assert mpc.slacks(z).max() > 0.1


def test_closed_loop_constraints_hold_on_the_nonlinear_cart_pole(capsys):
    assert main(["run", "cartpole-mpc", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)["metrics"]
    assert m["max_abs_u"] <= 10.0 + 1e-9
    assert m["max_abs_x"] <= 1.0  # started at 0.6 m heading out at 1.5 m/s
    assert m["final_angle_error_rad"] < 1e-3
    assert m["steps_fallback"] == 0


def _block_step(config, x, steps=3):
    block = LinearMpc(AD, BD, config, period=1 / 64, x_op=EQ.x, u_op=EQ.u)
    context = block.CreateDefaultContext()
    block.GetInputPort("state").FixValue(context, x)
    Simulator(block, context).AdvanceTo(steps / 64)
    return (
        block.GetOutputPort("control").Eval(context)[0],
        MpcStatus(int(block.GetOutputPort("status").Eval(context)[0])),
    )


def test_a_stalled_solve_falls_back_and_reports_it():
    config = MpcConfig(horizon=30, Q=Q, R=R, u_min=-10, u_max=10, max_iter=1, **X_BOUND)
    u, status = _block_step(config, EQ.x + np.array([0.2, 0.1, 0.0, 0.0]))
    assert status == MpcStatus.FALLBACK and np.isfinite(u) and abs(u) <= 10.0


def test_a_nan_state_falls_back():
    u, status = _block_step(MpcConfig(horizon=10, Q=Q, R=R, u_min=-10, u_max=10), [np.nan, 0, 0, 0])
    assert status == MpcStatus.FALLBACK and np.isfinite(u)


def test_infeasible_hard_constraints_are_reported():
    mpc = MpcQp(AD, BD, MpcConfig(horizon=10, Q=Q, R=R, u_min=-10, u_max=10, du_max=1.0))
    # The previous input was 20 N: within a rate of 1 N per step, no input fits |u| ≤ 10.
    _, status, _, _ = mpc.solve(np.zeros(4), u_prev=[20.0])
    assert status == "infeasible"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(horizon=-1), "horizon must be a positive integer; found -1"),
        (dict(R=[[-1.0]]), "R must be symmetric positive definite"),
        (dict(Q=np.eye(3)), r"Incompatible dimensions of Q; expected \(4, 4\) but found \(3, 3\)"),
        (dict(u_min=1.0, u_max=-1.0), "lower bounds must not exceed upper bounds"),
        (dict(solver="qpoases"), "unknown solver 'qpoases'; valid: osqp, admm, fista"),
    ],
)
def test_mpc_configuration_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MpcQp(AD, BD, MpcConfig(**({"Q": Q, "R": R} | kwargs)))
    with pytest.raises(ValueError, match="Incompatible dimensions of B"):
        MpcQp(AD, np.ones((3, 1)), MpcConfig())


def test_home_made_solvers_match_the_exact_solve_along_the_pendulum_loop(capsys):
    assert main(["run", "mpc-solvers", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)["metrics"]
    for solver in ("fista", "admm", "osqp"):
        assert m[f"{solver}_max_u_error"] < 1e-3  # N·m, against Clarabel on the same QP
    assert m["steps_over_budget"] == 0  # every solve well inside the course's 20 ms


def test_ltv_mpc_tracks_the_planned_path_within_its_limits(capsys):
    assert main(["run", "robot-mpc", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    m, p = out["metrics"], out["parameters"]
    assert m["max_tracking_error_m"] < 0.03 < m["initial_error_m"] + 1e-9  # converged from 5 cm
    assert m["max_abs_v"] <= p["v_max"] + 1e-9 and m["max_abs_omega"] <= p["omega_max"] + 1e-9
    # Accelerations are constraints of the QP, met to the solver's tolerance (1e-6).
    assert m["max_abs_accel"] <= p["a_max"] * (1 + 1e-3)
    assert m["max_abs_angular_accel"] <= p["alpha_max"] * (1 + 1e-3)
    assert m["steps_fallback"] == 0


def test_preview_of_a_constant_target_equals_the_constant_reference(rng):
    mpc = MpcQp(AD, BD, MpcConfig(horizon=20, Q=Q, R=R, u_min=-10, u_max=10))
    x0, target = rng.normal(0, 0.05, 4), np.array([0.3, 0.0, 0.0, 0.0])
    constant = mpc.inputs(mpc.solve_exact(x0, r=target))
    preview = mpc.inputs(mpc.solve_exact(x0, r=np.tile(target, (20, 1))))
    np.testing.assert_allclose(preview, constant, atol=1e-6)
    # A target that only moves at the end of the horizon is anticipated now.
    late = np.zeros((20, 4))
    late[10:, 0] = 0.3
    assert (
        abs(mpc.inputs(mpc.solve_exact(x0, r=late))[0] - mpc.inputs(mpc.solve_exact(x0))[0]) > 1e-3
    )
    with pytest.raises(ValueError, match=r"r must have shape \(4,\) or \(20, 4\)"):
        mpc.qp(x0, r=np.zeros(3))


@pytest.mark.parametrize("solver", ["osqp", "admm"])
def test_general_linear_constraints_hold(rng, solver):
    # F x_{k+1} + G u_k ≤ h: the cart's speed plus a tenth of the force stays below 0.2.
    F, G, h = np.array([[0.0, 0.0, 1.0, 0.0]]), np.array([[0.1]]), [0.2]
    mpc = MpcQp(
        AD,
        BD,
        MpcConfig(
            horizon=20, Q=Q, R=R, u_min=-10, u_max=10, F=F, G=G, h=h, solver=solver, max_iter=20000
        ),
    )
    x0 = np.array([-0.5, 0.05, 0.0, 0.0])
    z, status, _, _ = mpc.solve(x0)
    assert status == "solved"
    U = mpc.inputs(z[0]).reshape(20, 1)
    x, worst = x0, -np.inf
    for u in U:
        x = AD @ x + BD @ u
        worst = max(worst, (F @ x + G @ u)[0])
    assert worst <= 0.2 + 1e-4
    unconstrained = MpcQp(AD, BD, MpcConfig(horizon=20, Q=Q, R=R, u_min=-10, u_max=10))
    assert not np.allclose(
        unconstrained.inputs(unconstrained.solve_exact(x0)), U.ravel(), atol=1e-3
    )
