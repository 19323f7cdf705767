"""Challenge ★★★ of the course: bang-bang minimum time, energy swing-up + LQR, MPC."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from modelfirst.analysis.design import lqr
from modelfirst.analysis.linear import discretize, linearize
from modelfirst.analysis.loops import LoopSpec
from modelfirst.analysis.roa import RoaSpec
from modelfirst.diagrams.registry import ScenarioResult, register
from modelfirst.diagrams.worlds import grid20_map, grid20_trajectory
from modelfirst.systems.batch import StateFeedbackLaw
from modelfirst.systems.controllers import StateFeedback
from modelfirst.systems.controllers.bang_bang import BangBang
from modelfirst.systems.controllers.ltv_mpc import UnicycleTrackingMpc
from modelfirst.systems.controllers.mpc import (
    LinearMpc,
    MpcConfig,
    MpcQp,
    MpcStatus,
    project_input,
)
from modelfirst.systems.controllers.swing_up import EnergySwingUp, SwingUpMode
from modelfirst.systems.plants import CartPole, DoubleIntegrator, Pendulum, Plant, Unicycle
from modelfirst.systems.simulation import feedback, simulate_plant
from modelfirst.systems.visualizers import (
    MakeCartPolePainter,
    MakeMobileBasePainter,
    MakePendulumPainter,
    paint_occupancy,
    paint_path,
    set_top_view,
)


def _time_to_origin(t, x, tolerance):
    """First time |x| + |ẋ| stays below ``tolerance`` until the end (the course's stop)."""
    inside = np.abs(x[:, 0]) + np.abs(x[:, 1]) <= tolerance
    if not inside[-1]:
        return np.inf
    outside = np.flatnonzero(~inside)
    return float(t[outside[-1] + 1]) if outside.size else 0.0


@register("bang-bang")
def bang_bang(p, session):
    plant = DoubleIntegrator()
    controller = BangBang(u_max=p.u_max)
    logs = simulate_plant(
        plant,
        p.duration,
        session=session,
        drive=feedback(controller, controller_input="state"),
        x0=[p.x0, 0.0],
    )
    t, x = logs["state"]
    _, u = logs["control"]
    K, _ = lqr(np.array([[0, 1], [0, 0.0]]), np.array([[0], [1.0]]), np.eye(2), [[1.0]])
    lqr_logs = simulate_plant(
        plant,
        p.duration,
        session=session.quiet(),
        drive=feedback(StateFeedback(K, u_max=p.u_max), controller_input="state"),
        x0=[p.x0, 0.0],
    )
    t_lqr, x_lqr = lqr_logs["state"]
    bang = u[:, 0][np.abs(u[:, 0]) == p.u_max]
    fig, (ax_x, ax_u) = plt.subplots(2, 1, figsize=(6.5, 5), sharex=True)
    ax_x.plot(t, x[:, 0], label="bang-bang x")
    ax_x.plot(t_lqr, x_lqr[:, 0], "--", label="LQR (saturated) x")
    ax_u.plot(t, u[:, 0], label="bang-bang u")
    ax_u.plot(t_lqr, lqr_logs["control"][1][:, 0], "--", label="LQR u")
    for ax in (ax_x, ax_u):
        ax.grid(True)
        ax.legend()
    ax_u.set(xlabel="t [s]")
    return ScenarioResult(
        {
            "time_to_origin_s": _time_to_origin(t, x, p.tolerance),
            "time_optimal_s": 2.0 * np.sqrt(p.x0 / p.u_max),
            "lqr_time_to_origin_s": _time_to_origin(t_lqr, x_lqr, p.tolerance),
            "switches": int(np.count_nonzero(np.diff(np.sign(bang)) != 0)),
        },
        {"Bang-bang vs LQR": fig},
    )


def _catch_design(model, p):
    """The catching LQR (Q = diag(q), R = r) at the top: (eq, K, S)."""
    eq = model.upright()
    linear = linearize(Plant(model), eq.x, eq.u)
    K, S = lqr(linear.A(), linear.B(), np.diag(p.q), [[p.r]])
    return eq, K, S


def _catch_loop(model):
    """``analyze``'s loop: the catching LQR alone, saturated at u_max, at the top."""

    def loop(p):
        eq, K, _ = _catch_design(model, p)
        return LoopSpec(
            plant=Plant(model),
            controller=StateFeedback(K, x_ref=eq.x, u_max=p.u_max),
            x_plant=eq.x,
            u_plant=eq.u,
            controller_input="state",
        )

    return loop


def _catch_roa(model, names, box, tolerance, slice_axes):
    """``analyze --roa``'s loop: the catching LQR's region of attraction, the balance law
    of :class:`EnergySwingUp` (u = sat(−K δx, ±u_max)); converged within ``tolerance``
    of the top after ``duration``."""

    def roa(p):
        eq, K, S = _catch_design(model, p)
        law = StateFeedbackLaw(K, eq.x, eq.u, -p.u_max, p.u_max, wrap=(names.index("θ [rad]"),))
        return RoaSpec(
            model, law, box=box, lyapunov=S, duration=10.0, tolerance=tolerance,
            slice_axes=slice_axes, names=names,
        )  # fmt: skip

    return roa


def _swing_up(model, p, session, x0, painter):
    _, K, _ = _catch_design(model, p)
    controller = EnergySwingUp(model, K, u_max=p.u_max, gain=p.gain)

    def drive(builder, plant):
        ports = feedback(controller, controller_input="state")(builder, plant)
        ports["mode"] = controller.GetOutputPort("mode")
        return ports

    logs = simulate_plant(model, p.duration, session=session, drive=drive, x0=x0, painter=painter)
    t, x = logs["state"]
    _, mode = logs["mode"]
    _, u = logs["control"]
    theta = x[:, 0 if isinstance(model, Pendulum) else 1]
    error = np.abs(np.angle(np.exp(1j * (theta - np.pi))))
    switches = int(np.count_nonzero(np.diff(mode[:, 0]) != 0))
    balancing = mode[:, 0] == SwingUpMode.BALANCE
    entered = np.flatnonzero(np.diff(balancing.astype(int)) == 1)
    caught = bool(balancing[-1] and error[-1] < 0.05)
    time_to_balance = float(t[entered[-1] + 1]) if caught and entered.size else np.inf
    fig, (ax_t, ax_u) = plt.subplots(2, 1, figsize=(6.5, 5), sharex=True)
    ax_t.plot(t, np.unwrap(theta), label="θ")
    ax_t.axhline(np.pi, color="k", ls=":")
    ax_t.plot(t, mode[:, 0] * np.pi, label="mode × π (1 = LQR)")
    ax_u.plot(t, u[:, 0], label="u")
    for ax in (ax_t, ax_u):
        ax.grid(True)
        ax.legend()
    ax_u.set(xlabel="t [s]")
    metrics = {
        "time_to_balance_s": time_to_balance,
        "max_abs_u": float(np.abs(u[:, 0]).max()),
        "mode_switches": switches,
        "final_angle_error_rad": float(error[-1]),
        "balanced": caught,
    }
    return ScenarioResult(metrics, {"Swing-up and catch": fig})


@register(
    "pendulum-swingup",
    loop=_catch_loop(Pendulum()),
    roa=_catch_roa(Pendulum(), ("θ [rad]", "θ̇ [rad/s]"), [1.5, 6.0], 0.01, (0, 1)),
)
def pendulum_swingup(p, session):
    model = Pendulum()
    return _swing_up(model, p, session, [p.theta0, 0.0], lambda m: MakePendulumPainter(m, model))


@register(
    "cartpole-swingup",
    loop=_catch_loop(CartPole()),
    roa=_catch_roa(
        CartPole(),
        ("x [m]", "θ [rad]", "ẋ [m/s]", "θ̇ [rad/s]"),
        [2.0, 1.0, 3.0, 4.0],
        [np.inf, 0.05, np.inf, 0.1],
        (1, 3),
    ),
)
def cartpole_swingup(p, session):
    model = CartPole()
    return _swing_up(
        model, p, session, [0.0, p.theta0, 0.0, 0.0], lambda m: MakeCartPolePainter(m, model)
    )


# --- model predictive control on the nonlinear plants --------------------------------


def _mpc_run(model, p, session, x0, painter):
    eq = model.upright()
    linear = linearize(Plant(model), eq.x, eq.u)
    Ad, Bd = discretize(linear.A(), linear.B(), p.period)
    n = model.num_states
    bounds = np.full(n, np.inf)
    if p.x_max < np.inf:
        bounds[0] = p.x_max  # cart position (cart-pole) or angle offset (pendulum) bound
    config = MpcConfig(
        horizon=p.horizon,
        Q=np.diag(p.q),
        R=[[p.r]],
        u_min=eq.u - p.u_max,  # absolute limits, about the operating point's input
        u_max=eq.u + p.u_max,
        x_min=eq.x - bounds if p.x_max < np.inf else None,
        x_max=eq.x + bounds if p.x_max < np.inf else None,
        solver=p.solver,
    )
    controller = LinearMpc(Ad, Bd, config, period=p.period, x_op=eq.x, u_op=eq.u)

    def drive(builder, plant):
        ports = feedback(controller, controller_input="state")(builder, plant)
        for name in ("status", "solve_time", "iterations"):
            ports[name] = controller.GetOutputPort(name)
        return ports

    logs = simulate_plant(
        model, p.duration, session=session, drive=drive, x0=x0, painter=painter, log_period=p.period
    )
    t, x = logs["state"]
    status = logs["status"][1][1:, 0].astype(int)
    seconds = logs["solve_time"][1][1:, 0]
    u = logs["control"][1][:, 0]
    theta = x[:, 1] if isinstance(model, CartPole) else x[:, 0]
    metrics = {
        "max_abs_u": float(np.abs(u - eq.u[0]).max()),
        "max_abs_x": float(np.abs(x[:, 0] - eq.x[0]).max()),
        "final_angle_error_rad": float(abs(np.angle(np.exp(1j * (theta[-1] - np.pi))))),
        "solve_time_median_ms": float(np.median(seconds) * 1e3),
        "solve_time_max_ms": float(seconds.max() * 1e3),
        "steps_solved": int(np.count_nonzero(status == MpcStatus.SOLVED)),
        "steps_inaccurate": int(np.count_nonzero(status == MpcStatus.INACCURATE)),
        "steps_fallback": int(np.count_nonzero(status >= MpcStatus.FALLBACK)),
        "max_u_error_vs_exact": _closed_loop_error(controller, logs),
    }
    fig, (ax_x, ax_u) = plt.subplots(2, 1, figsize=(6.5, 5), sharex=True)
    ax_x.plot(t, x[:, 0] - eq.x[0], label="x − x* (first state)")
    ax_x.plot(t, theta - np.pi, label="θ − π")
    if p.x_max < np.inf:
        ax_x.axhline(p.x_max, color="r", ls=":")
        ax_x.axhline(-p.x_max, color="r", ls=":")
    ax_u.plot(t, u, label="u")
    ax_u.axhline(p.u_max, color="r", ls=":")
    ax_u.axhline(-p.u_max, color="r", ls=":")
    for ax in (ax_x, ax_u):
        ax.grid(True)
        ax.legend()
    ax_u.set(xlabel="t [s]")
    return ScenarioResult(metrics, {"Constrained MPC on the nonlinear plant": fig})


def _closed_loop_error(controller: LinearMpc, logs) -> float:
    """max |u − u_exact| over the run: each applied input against Clarabel's solve of the
    same QP (the sampled state, the input held before it)."""
    t, x = logs["state"]
    _, u = logs["control"]
    qp, errors = controller.qp, []
    for k in range(1, min(len(x), len(u))):
        if t[k] <= t[k - 1]:  # the final sample, logged twice
            continue
        exact = qp.solve_exact(x[k - 1], u_prev=u[k - 1]).inputs[0]
        exact = project_input(exact, qp.u_min, qp.u_max, qp.du_max, u[k - 1])
        errors.append(np.abs(exact - u[k]).max())
    return float(max(errors))


@register("cartpole-mpc")
def cartpole_mpc(p, session):
    model = CartPole()
    x0 = [p.x0, np.pi + p.theta0, p.v0, 0.0]  # heading for the track limit
    return _mpc_run(model, p, session, x0, lambda m: MakeCartPolePainter(m, model))


@register("pendulum-mpc")
def pendulum_mpc(p, session):
    model = Pendulum()
    return _mpc_run(
        model, p, session, [np.pi + p.theta0, 0.0], lambda m: MakePendulumPainter(m, model)
    )


@register("mpc-solvers")
def mpc_solvers(p, session):
    model = Pendulum()
    eq = model.upright()
    linear = linearize(Plant(model), eq.x, eq.u)
    Ad, Bd = discretize(linear.A(), linear.B(), p.period)

    def problem(solver, form=None):
        config = MpcConfig(
            horizon=p.horizon,
            Q=np.diag(p.q),
            R=[[p.r]],
            u_min=eq.u - p.u_max,
            u_max=eq.u + p.u_max,
            solver=solver,
            form=form,
        )
        return MpcQp(Ad, Bd, config, x_op=eq.x, u_op=eq.u)

    problems = {solver: problem(solver) for solver in ("fista", "admm", "osqp", "daqp")}
    exact_qp = problems["daqp"]  # the same optimum, solved by Clarabel (then polished)
    metrics, times, errors = {}, {}, {}
    for k, (solver, mpc) in enumerate(problems.items()):
        x, warm, u_prev = eq.x + np.array([p.theta0, 0.0]), None, None
        times[solver], errors[solver], iterations = [], [], []
        for _ in range(p.steps):
            solution = mpc.solve(x, warm=warm)
            exact = exact_qp.solve_exact(x).inputs[0]
            u = solution.inputs[0] if solution.inputs is not None else eq.u - mpc.K @ (x - eq.x)
            u = project_input(u, mpc.u_min, mpc.u_max, mpc.du_max, u_prev)
            times[solver].append(solution.seconds * 1e3)
            errors[solver].append(float(np.abs(u - exact).max()))
            iterations.append(solution.iterations)
            warm, u_prev = solution.warm, u
            x = eq.x + Ad @ (x - eq.x) + Bd @ (u - eq.u)  # linear model of the loop
        metrics[f"{solver}_max_u_error"] = float(max(errors[solver]))
        metrics[f"{solver}_median_ms"] = float(np.median(times[solver]))
        metrics[f"{solver}_max_ms"] = float(np.max(times[solver]))
        metrics[f"{solver}_median_iterations"] = float(np.median(iterations))
        session.progress((k + 1) / len(problems), "MPC solvers")
    metrics["steps_over_budget"] = int(
        sum(np.count_nonzero(np.array(t) > p.budget_ms) for t in times.values())
    )
    fig, (ax_t, ax_e) = plt.subplots(2, 1, figsize=(6.5, 5.5), sharex=True)
    for solver in problems:
        ax_t.semilogy(times[solver], label=solver)
        ax_e.semilogy(np.maximum(errors[solver], 1e-16), label=solver)
    ax_t.axhline(p.budget_ms, color="r", ls=":", label="20 ms budget")
    ax_t.set(ylabel="solve time [ms]")
    ax_e.set(xlabel="step", ylabel="|u − u_exact| [N·m] (floor 1e-16)")
    for ax in (ax_t, ax_e):
        ax.grid(True)
        ax.legend(ncol=5, fontsize="small", loc="lower center", bbox_to_anchor=(0.5, 1.0))
    return ScenarioResult(metrics, {"Solvers along the closed loop": fig})


@register("robot-mpc")
def robot_mpc(p, session):
    trajectory = grid20_trajectory()
    if session.meshcat is not None:
        grid = grid20_map()
        paint_occupancy(session.meshcat, grid.occupied, grid.resolution, grid.origin)
        samples = trajectory.vector_values(np.linspace(0, trajectory.end_time(), 400))
        paint_path(session.meshcat, samples[:2].T)
        set_top_view(session.meshcat, 0.0, 2.0, 0.0, 2.0)
    controller = UnicycleTrackingMpc(
        trajectory,
        period=p.period,
        horizon=p.horizon,
        v_max=p.v_max,
        omega_max=p.omega_max,
        a_max=p.a_max,
        alpha_max=p.alpha_max,
    )
    start = trajectory.value(0.0).ravel() + np.array([0.0, p.offset_y, p.offset_theta])
    duration = trajectory.end_time() + 1.0

    logs = simulate_plant(
        Unicycle(),
        duration,
        session=session,
        drive=feedback(
            controller, measured="pose", controller_input="pose", logged_outputs=("status",)
        ),
        x0=start,
        logged=("pose",),
        painter=lambda m: MakeMobileBasePainter(m, radius=0.15),
        log_period=p.period,
    )
    t, pose = logs["pose"]
    reference = np.array([trajectory.value(min(s, trajectory.end_time())).ravel() for s in t])
    error = np.linalg.norm(pose[:, :2] - reference[:, :2], axis=1)
    settled = t > 1.0
    command = logs["command"][1]
    accel = np.abs(np.diff(command, axis=0)) / p.period
    fig = plt.figure(figsize=(6, 6))
    ax = fig.subplots()
    ax.plot(reference[:, 0], reference[:, 1], "k--", label="reference (grid-20 plan)")
    ax.plot(pose[:, 0], pose[:, 1], label="robot")
    ax.set(xlabel="x [m]", ylabel="y [m]", title="LTV MPC tracking")
    ax.set_aspect("equal")
    ax.legend()
    return ScenarioResult(
        {
            "max_tracking_error_m": float(error[settled].max()),
            "rms_tracking_error_m": float(np.sqrt(np.mean(error[settled] ** 2))),
            "initial_error_m": float(error[0]),
            "max_abs_v": float(np.abs(command[:, 0]).max()),
            "max_abs_omega": float(np.abs(command[:, 1]).max()),
            "max_abs_accel": float(accel[:, 0].max()),
            "max_abs_angular_accel": float(accel[:, 1].max()),
            "steps_fallback": int(np.count_nonzero(logs["status"][1][1:, 0] >= MpcStatus.FALLBACK)),
        },
        {"Path tracking": fig},
    )
