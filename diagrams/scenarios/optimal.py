"""Challenge ★★★ of the course: bang-bang minimum time and energy swing-up + LQR."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from analysis.design import lqr
from analysis.linear import linearize
from diagrams.builders import feedback, simulate_plant
from diagrams.registry import ScenarioResult, register
from systems.controllers import StateFeedback
from systems.controllers.bang_bang import BangBang
from systems.controllers.swing_up import EnergySwingUp, SwingUpMode
from systems.plants import CartPole, DoubleIntegrator, Pendulum, Plant
from systems.visualizers import MakeCartPolePainter, MakePendulumPainter


def _time_to_origin(t, x, tolerance):
    """First time |x| + |ẋ| stays below ``tolerance`` until the end (the course's stop)."""
    inside = np.abs(x[:, 0]) + np.abs(x[:, 1]) <= tolerance
    if not inside[-1]:
        return np.inf
    outside = np.flatnonzero(~inside)
    return float(t[outside[-1] + 1]) if outside.size else 0.0


@register(
    "bang-bang",
    description=(
        "Challenge ★★★ (1): ẍ = u, |u| ≤ 1 from (x₀, 0) to the origin. Bang-bang on the "
        "switching curve x = −½ẋ|ẋ| (one switch, time 2√x₀) vs a saturated LQR."
    ),
    metrics=("time_to_origin_s", "time_optimal_s", "lqr_time_to_origin_s", "switches"),
    duration=12.0,
    x0=3.0,
    u_max=1.0,
    tolerance=1e-2,
)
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


def _swing_up(model, p, session, x0, painter):
    eq = model.upright()
    linear = linearize(Plant(model), eq.x, eq.u)
    K, _ = lqr(linear.A(), linear.B(), np.diag(p.q), [[p.r]])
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


SWING_PARAMETERS = dict(duration=20.0, gain=1.0, r=1.0, theta0=0.05)


@register(
    "pendulum-swingup",
    description=(
        "Challenge ★★★ (3): a pendulum with a torque too weak to lift it (u_max < m g l) "
        "pumps energy, u = sat(k (E_top − E) θ̇), then an LQR catches it near the top "
        "(hysteresis 0.3 / 0.6 rad)."
    ),
    metrics=("time_to_balance_s", "max_abs_u", "mode_switches"),
    u_max=3.0,
    q=(10.0, 1.0),
    **SWING_PARAMETERS,
)
def pendulum_swingup(p, session):
    model = Pendulum()
    return _swing_up(model, p, session, [p.theta0, 0.0], lambda m: MakePendulumPainter(m, model))


@register(
    "cartpole-swingup",
    description=(
        "Challenge ★★★ (3): the cart-pole swung up by the course's energy law on the cart "
        "acceleration, a = k (E − E_top) θ̇ cos θ (partial feedback linearisation), then LQR."
    ),
    metrics=("time_to_balance_s", "max_abs_u", "mode_switches"),
    u_max=20.0,
    q=(10.0, 10.0, 1.0, 1.0),
    **SWING_PARAMETERS,
)
def cartpole_swingup(p, session):
    model = CartPole()
    return _swing_up(
        model, p, session, [0.0, p.theta0, 0.0, 0.0], lambda m: MakeCartPolePainter(m, model)
    )
