"""Control scenarios of the course: corrected exercises 1–4 and challenge ★★."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from pydrake.systems.primitives import (
    Adder,
    ConstantVectorSource,
    DiscreteTimeDelay,
    MatrixGain,
    ZeroOrderHold,
)

from modelfirst.analysis.design import dlqr, lqr, observer_gain, pid_grid_search, place
from modelfirst.analysis.fit import fit_first_order_step
from modelfirst.analysis.linear import discretize, linearize, poles
from modelfirst.analysis.loops import EstimatorSpec, LinearLoop, LoopSpec, critical_delay
from modelfirst.analysis.response import second_order_overshoot, step_metrics
from modelfirst.analysis.roa import RoaSpec
from modelfirst.diagrams.registry import ScenarioResult, register
from modelfirst.systems.batch import StateFeedbackLaw
from modelfirst.systems.controllers import DiscretePid, Pid, PidConfig, StateFeedback
from modelfirst.systems.estimators import BackwardDifference, DiscreteObserver, ExtendedKalmanFilter
from modelfirst.systems.plants import (
    CartPole,
    DcMotor,
    DcMotorCurrent,
    DiscreteMotor,
    LinearPlant,
    Pendulum,
    Plant,
)
from modelfirst.systems.sensors import AddGaussianNoise
from modelfirst.systems.simulation import Session, feedback, run_open_loop, simulate_plant
from modelfirst.systems.visualizers import MakeCartPolePainter


def _time_plot(title, t, series, ylabel):
    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    for label, y in series.items():
        ax.plot(t, y, label=label)
    ax.set(xlabel="t [s]", ylabel=ylabel, title=title)
    ax.grid(True)
    ax.legend()
    return fig


# --- exercise 1: P and PI speed control of ω̇ = −aω + bu ----------------------------


def _motor_loop_spec(p, config):
    return LoopSpec(
        plant=Plant(DcMotor(a=p.a, b=p.b)),
        controller=Pid(config),
        x_plant=[0.0],
        u_plant=[0.0],
        controller_input="measurement",
        reference_input="reference",
        reference=[0.0],
    )


def _motor_p_loop(p):
    return _motor_loop_spec(p, PidConfig(kp=p.kp))


@register("motor-p", loop=_motor_p_loop)
def motor_p(p, session):
    logs = simulate_plant(
        DcMotor(a=p.a, b=p.b),
        p.duration,
        session=session,
        drive=feedback(Pid(PidConfig(kp=p.kp)), reference=[p.reference]),
    )
    t, w = logs["state"]
    fit = fit_first_order_step(t, w[:, 0], step_size=p.reference)
    metrics = step_metrics(t, w[:, 0], p.reference)
    pole = p.a + p.b * p.kp
    return ScenarioResult(
        {
            "time_constant_s": fit.time_constant,
            "time_constant_expected_s": 1.0 / pole,
            "static_error_ratio": metrics.static_error_ratio,
            "static_error_ratio_expected": p.a / pole,
        },
        {"Step response": _time_plot("P control", t, {"ω": w[:, 0]}, "ω [rad/s]")},
    )


def _pi_gains(p):
    """Ki for the requested damping: ζ = (a + b Kp) / (2 √(b Ki))."""
    return (p.a + p.b * p.kp) ** 2 / (4.0 * p.zeta**2 * p.b)


def _motor_pi_loop(p):
    return _motor_loop_spec(p, PidConfig(kp=p.kp, ki=_pi_gains(p)))


@register("motor-pi", loop=_motor_pi_loop)
def motor_pi(p, session):
    if p.zeta <= 0:
        raise ValueError(f"zeta must be > 0; found {p.zeta}")
    ki = _pi_gains(p)
    logs = simulate_plant(
        DcMotor(a=p.a, b=p.b),
        p.duration,
        session=session,
        drive=feedback(Pid(PidConfig(kp=p.kp, ki=ki)), reference=[p.reference]),
    )
    t, w = logs["state"]
    metrics = step_metrics(t, w[:, 0], p.reference)
    closed = LinearLoop.from_spec(_motor_pi_loop(p)).closed_loop()[0]
    dominant = poles(closed)[-1]
    return ScenarioResult(
        {
            "ki": ki,
            "damping_ratio": dominant.damping,
            "natural_frequency_rad_s": dominant.natural_frequency,
            "static_error_ratio": metrics.static_error_ratio,
            "overshoot_percent": metrics.overshoot_percent,
            "second_order_overshoot_percent": second_order_overshoot(p.zeta),
        },
        {"Step response": _time_plot("PI control", t, {"ω": w[:, 0]}, "ω [rad/s]")},
    )


# --- exercise 2: pole placement on θ̈ = θ + u, ẍ = u --------------------------------

# State (x, ẋ, θ, θ̇) of the normalised linearised inverted pendulum on a cart.
_PENDULUM_A = np.array([[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]], float)
_PENDULUM_B = np.array([[0], [1], [0], [1]], float)


def _pole_placement_gains(p):
    theta_gain = place(_PENDULUM_A[2:, 2:], _PENDULUM_B[2:], [p.theta_pole_1, p.theta_pole_2])
    full_gain = place(_PENDULUM_A, _PENDULUM_B, [p.pole_1, p.pole_2, p.pole_3, p.pole_4])
    return theta_gain, full_gain


def _pole_placement_loop(p):
    _, K = _pole_placement_gains(p)
    return LoopSpec(
        plant=Plant(LinearPlant(_PENDULUM_A, _PENDULUM_B)),
        controller=StateFeedback(K),
        x_plant=np.zeros(4),
        u_plant=[0.0],
    )


@register("pendulum-pole-placement", loop=_pole_placement_loop)
def pendulum_pole_placement(p, session):
    theta_gain, full_gain = _pole_placement_gains(p)
    logs = simulate_plant(
        LinearPlant(_PENDULUM_A, _PENDULUM_B),
        p.duration,
        session=session,
        drive=feedback(StateFeedback(full_gain), controller_input="state"),
        x0=[0.0, 0.0, p.theta0, 0.0],
    )
    t, x = logs["state"]
    fig = _time_plot(
        "Four poles placed", t, {"x [m]": x[:, 0], "θ [rad]": x[:, 2]}, "state (normalised)"
    )
    k = full_gain.ravel()
    return ScenarioResult(
        {
            "k1": float(theta_gain[0, 0]),
            "k2": float(theta_gain[0, 1]),
            "open_loop_unstable_pole": float(max(np.linalg.eigvals(_PENDULUM_A[2:, 2:]).real)),
            "k_x": float(k[0]),
            "k_x_dot": float(k[1]),
            "k_theta": float(k[2]),
            "k_theta_dot": float(k[3]),
        },
        {"Initial-condition response": fig},
    )


# --- exercise 3: discrete PID on v[k+1] = 0.98 v[k] + 0.4 u[k], |u| ≤ 12 -------------


def _discrete_pid(kp, ki_step, kd_step, period):
    """The course's per-sample gains as a period-aware PID (Ki = ki/T, Kd = kd·T)."""
    return DiscretePid(
        PidConfig(
            kp=kp,
            ki=ki_step / period,
            kd=kd_step * period,
            u_min=-12.0,
            u_max=12.0,
            derivative_on="error",
            derivative_filter=1e-9,
            integral_limit=2000.0 * period,
        ),
        period=period,
    )


def _simulate_discrete_pid(gains, p, session):
    motor = DiscreteMotor()
    logs = simulate_plant(
        motor,
        p.steps * motor.period,
        session=session,
        drive=feedback(_discrete_pid(*gains, motor.period), reference=[p.reference]),
        log_period=motor.period,
    )
    return logs["state"][1][1 : p.steps + 1, 0], logs["control"][1][: p.steps, 0]


def _course_cost(v, reference):
    """Exercise 3's cost: Σ|e| + 1e4 if overshoot > 5 % + 1e4 if the final error > 1 %."""
    return (
        np.abs(reference - v).sum()
        + 1e4 * (v.max() > 1.05 * reference)
        + 1e4 * (abs(v[-1] - reference) > 0.01 * reference)
    )


def _tune(p, session):
    """Course exercise 3's grid search, each candidate simulated in Drake."""
    grid = len(p.kp_grid) * len(p.ki_grid) * len(p.kd_grid)
    tried = []

    def cost(g):
        v, _ = _simulate_discrete_pid((g.kp, g.ki, g.kd), p, session.quiet())
        tried.append(g)
        session.progress(len(tried) / grid, "PID grid search")
        return _course_cost(v, p.reference)

    return pid_grid_search(cost, p.kp_grid, p.ki_grid, p.kd_grid)


def _pid_tuning_loop(p):
    best, _ = _tune(p, Session())
    gains = (best.kp, best.ki, best.kd)
    period = DiscreteMotor().period
    return LoopSpec(
        plant=Plant(DiscreteMotor()),
        controller=_discrete_pid(*gains, period),
        x_plant=[0.0],
        u_plant=[0.0],
        controller_input="measurement",
        reference_input="reference",
        reference=[0.0],
        # Integral (ki ≠ 0), then filtered derivative, previous sample, started (kd ≠ 0).
    )


@register("pid-discrete-tuning", loop=_pid_tuning_loop)
def pid_discrete_tuning(p, session):
    best, best_cost = _tune(p, session)
    v, u = _simulate_discrete_pid((best.kp, best.ki, best.kd), p, session.quiet())
    reached = np.flatnonzero(v >= 0.95 * p.reference)
    steps = np.arange(1, p.steps + 1)
    fig = _time_plot("Best PID (per-step gains)", steps, {"v": v, "u × 10": 10 * u}, "v")
    fig.axes[0].set_xlabel("step k")
    return ScenarioResult(
        {
            "kp": best.kp,
            "ki": best.ki,
            "kd": best.kd,
            "steps_to_95_percent": int(reached[0] + 1) if reached.size else -1,
            "overshoot_percent": float(max(0.0, v.max() / p.reference - 1.0) * 100),
            "cost": best_cost,
        },
        {"Step response of the winner": fig},
    )


# --- exercise 4: Luenberger observer of the current of a DC motor -------------------


def _motor_observer(p):
    motor = DcMotorCurrent()
    Ad, Bd = discretize(motor.A, motor.B, p.period)
    C = np.array([[1.0, 0.0]])
    L = observer_gain(Ad, C, [p.observer_pole_1, p.observer_pole_2])
    return motor, Ad, Bd, C, L


def _luenberger_loop(p):
    _, Ad, Bd, C, L = _motor_observer(p)
    return EstimatorSpec(Ad, Bd, C, L, p.period)


@register("luenberger-motor", loop=_luenberger_loop)
def luenberger_motor(p, session):
    motor, Ad, Bd, C, L = _motor_observer(p)
    observer = DiscreteObserver(Ad, Bd, C, L, period=p.period)

    def observe(builder, plant):
        block = builder.AddSystem(observer)
        omega = builder.AddSystem(MatrixGain(C))
        builder.Connect(plant.GetOutputPort("state"), omega.get_input_port())
        builder.Connect(omega.get_output_port(), block.GetInputPort("measurement"))
        source = builder.AddSystem(ConstantVectorSource([p.voltage]))
        builder.Connect(source.get_output_port(), block.GetInputPort("control"))
        return {"estimate": block.GetOutputPort("estimated_state")}

    logs = run_open_loop(
        motor,
        [p.voltage],
        p.steps * p.period,
        session=session,
        x0=[p.omega0, p.current0],
        extra=observe,
        log_period=p.period,
    )
    _, x = logs["state"]
    _, xhat = logs["estimate"]
    error = np.abs(x[:, 1] - xhat[:, 1])
    above = np.flatnonzero(error > 0.01 * error[0])
    steps = np.arange(error.size)
    fig = _time_plot("Current estimation error", steps, {"|i − î| [A]": error}, "A")
    fig.axes[0].set(xlabel="step k", yscale="log")
    return ScenarioResult(
        {
            "steps_to_converge": int(above[-1] + 1) if above.size else 0,
            "final_current_error_a": float(error[-1]),
            "observer_pole_1": p.observer_pole_1,
            "observer_pole_2": p.observer_pole_2,
        },
        {"Observer error": fig},
    )


# --- challenge ★★ (1): LQR on the nonlinear cart-pole, basin of attraction ---------


def _cartpole_design(p):
    cart_pole = CartPole()
    eq = cart_pole.upright()
    linear = linearize(Plant(cart_pole), eq.x, eq.u)
    K, S = lqr(
        linear.A(), linear.B(), np.diag([p.q_x, p.q_theta, p.q_x_dot, p.q_theta_dot]), [[p.r]]
    )
    return cart_pole, eq, K, S


def _cartpole_lqr(p):
    cart_pole, eq, K, _ = _cartpole_design(p)
    return cart_pole, eq, K


CARTPOLE_NAMES = ("x [m]", "θ [rad]", "ẋ [m/s]", "θ̇ [rad/s]")


def _cartpole_roa(p):
    """The saturated LQR's region of attraction (``analyze cartpole-lqr --roa``): the
    scenario's own recovery test (|θ − π| < 0.05 rad, |θ̇| < 0.1 rad/s after
    ``duration``), sampled over x ±2 m, θ ±1 rad, ẋ ±3 m/s, θ̇ ±4 rad/s."""
    cart_pole, eq, K, S = _cartpole_design(p)
    law = StateFeedbackLaw.from_block(StateFeedback(K, x_ref=eq.x, u_max=p.u_max))
    return RoaSpec(
        cart_pole,
        law,
        box=[2.0, 1.0, 3.0, 4.0],
        lyapunov=S,
        duration=p.duration,
        tolerance=[np.inf, 0.05, np.inf, 0.1],
        slice_axes=(1, 3),
        names=CARTPOLE_NAMES,
    )


def _cartpole_loop(p):
    cart_pole, eq, K = _cartpole_lqr(p)
    return LoopSpec(
        plant=Plant(cart_pole),
        controller=StateFeedback(K, x_ref=eq.x, u_max=p.u_max),
        x_plant=eq.x,
        u_plant=eq.u,
        controller_input="state",
    )


def _recovers(cart_pole, controller, delta, p, session, painter=None):
    logs = simulate_plant(
        cart_pole,
        p.duration,
        session=session,
        drive=feedback(controller, controller_input="state"),
        x0=[0.0, np.pi + delta, 0.0, 0.0],
        painter=painter,
    )
    _, x = logs["state"]
    return bool(abs(x[-1, 1] - np.pi) < 0.05 and abs(x[-1, 3]) < 0.1), logs


@register("cartpole-lqr", loop=_cartpole_loop, roa=_cartpole_roa)
def cartpole_lqr(p, session):
    cart_pole, eq, K = _cartpole_lqr(p)
    controller = lambda: StateFeedback(K, x_ref=eq.x, u_max=p.u_max)  # noqa: E731
    low, high = 0.0, np.pi / 2
    for k in range(p.bisection_steps):
        mid = 0.5 * (low + high)
        ok, _ = _recovers(cart_pole, controller(), mid, p, session.quiet())
        low, high = (mid, high) if ok else (low, mid)
        session.progress((k + 1) / p.bisection_steps, "basin bisection")
    _, logs = _recovers(
        cart_pole,
        controller(),
        low,
        p,
        session,
        painter=lambda meshcat: MakeCartPolePainter(meshcat, cart_pole),
    )
    t, x = logs["state"]
    fig = _time_plot(
        f"Recovery from θ − π = {low:.3f} rad",
        t,
        {
            "θ − π [rad]": x[:, 1] - np.pi,
            "x [m]": x[:, 0],
            "u / u_max": logs["control"][1][:, 0] / p.u_max,
        },
        "",
    )
    k = K.ravel()
    return ScenarioResult(
        {
            "basin_half_width_rad": low,
            "k_x": float(k[0]),
            "k_theta": float(k[1]),
            "k_x_dot": float(k[2]),
            "k_theta_dot": float(k[3]),
        },
        {"Largest recovered initial angle": fig},
    )


# --- challenge ★★ (2, 3): Kalman vs raw derivative, and the critical delay ----------


# The discrete LQR of the upright pendulum shared by pendulum-kalman and delay-instability.
def _pendulum_design(p):
    pendulum = Pendulum()
    eq = pendulum.upright()
    linear = linearize(Plant(pendulum), eq.x, eq.u)
    Ad, Bd = discretize(linear.A(), linear.B(), p.period)
    K, _ = dlqr(Ad, Bd, np.diag([p.q_theta, p.q_theta_dot]), [[p.r]])
    return pendulum, eq, Ad, Bd, K


def _pendulum_loop(p):
    pendulum, eq, _, _, K = _pendulum_design(p)
    return LoopSpec(
        plant=Plant(pendulum),
        controller=StateFeedback(K, x_ref=eq.x),
        x_plant=eq.x,
        u_plant=eq.u,
        controller_input="state",
    )


def _pendulum_run(p, session, estimator, seed):
    """Pendulum + noisy angle → ``estimator`` → discrete LQR on the estimate."""
    pendulum, eq, _, _, K = _pendulum_design(p)

    def drive(builder, plant):
        angle = builder.AddSystem(MatrixGain(np.array([[1.0, 0.0]])))
        builder.Connect(plant.GetOutputPort("state"), angle.get_input_port())
        noisy = AddGaussianNoise(builder, angle.get_output_port(), p.sigma, period=p.period)
        block = builder.AddSystem(estimator)
        builder.Connect(noisy, block.GetInputPort("measurement"))
        controller = builder.AddSystem(StateFeedback(K, x_ref=eq.x, u_max=p.u_max))
        builder.Connect(block.GetOutputPort("estimated_state"), controller.GetInputPort("state"))
        builder.Connect(controller.GetOutputPort("control"), plant.get_input_port())
        ports = {
            "control": controller.GetOutputPort("control"),
            "estimate": block.GetOutputPort("estimated_state"),
        }
        if block.HasInputPort("control"):
            builder.Connect(controller.GetOutputPort("control"), block.GetInputPort("control"))
        if block.HasOutputPort("nis"):
            ports["nis"] = block.GetOutputPort("nis")
        return ports

    return simulate_plant(
        pendulum,
        p.duration,
        session=session,
        drive=drive,
        x0=[np.pi + p.theta0, 0.0],
        seed=seed,
        log_period=p.period,
    )


@register("pendulum-kalman", loop=_pendulum_loop)
def pendulum_kalman(p, session):
    pendulum, eq, *_ = _pendulum_design(p)
    ekf = ExtendedKalmanFilter(
        pendulum,
        C=[[1.0, 0.0]],
        W=np.diag([1e-8, p.process_noise]),
        V=[[p.sigma**2]],
        period=p.period,
        x0=eq.x,
        P0=np.diag([0.1**2, 0.1**2]),
    )
    runs = {
        "kalman": _pendulum_run(p, session, ekf, p.seed),
        "derivative": _pendulum_run(
            p, session, BackwardDifference(period=p.period, initial=np.pi), p.seed
        ),
    }
    metrics, series = {}, {}
    settle = None
    for name, logs in runs.items():
        t, x = logs["state"]
        _, xhat = logs["estimate"]
        _, u = logs["control"]
        settle = t > 1.0  # after the initial transient
        metrics[f"rms_angle_error_{name}_rad"] = float(
            np.sqrt(np.mean((x[settle, 0] - np.pi) ** 2))
        )
        metrics[f"rms_control_{name}"] = float(np.sqrt(np.mean(u[settle, 0] ** 2)))
        metrics[f"rms_velocity_error_{name}"] = float(
            np.sqrt(np.mean((xhat[settle, 1] - x[settle, 1]) ** 2))
        )
        series[f"u ({name})"] = u[:, 0]
        tt = t
    nis = runs["kalman"]["nis"][1][:, 0]
    metrics["nis_mean"] = float(np.nanmean(nis[settle[: nis.size]]))
    fig = _time_plot("Control effort", tt, series, "torque [N·m]")
    return ScenarioResult(metrics, {"Control: Kalman vs raw derivative": fig})


def _delay_loop(p):
    _, _, Ad, Bd, K = _pendulum_design(p)
    return LoopSpec(
        plant=Plant(LinearPlant(Ad, Bd, period=p.period)),
        controller=StateFeedback(K),
        x_plant=np.zeros(2),
        u_plant=[0.0],
        controller_input="state",
    )


def _unstable_with_delay(p, steps, session):
    """Simulate the nonlinear pendulum with the state measured ``steps`` samples late.

    ``DiscreteTimeDelay(T, d)`` samples its input at kT and outputs, over
    [kT, (k+1)T), the sample taken at (k − d)T: exactly the augmented model's
    delay. It starts from zeros, so it carries the deviation x − x_upright
    (a sensor that reported "upright" before the start, as the model's empty
    buffer does). With d = 0 a ``ZeroOrderHold`` samples without delay. The
    loop is called unstable when the oscillation envelope grows: the largest
    |θ − π| over the last fifth of the run exceeds that over the second fifth.
    """
    pendulum, eq, _, _, K = _pendulum_design(p)

    def delayed(builder, state):
        offset = builder.AddSystem(ConstantVectorSource(-eq.x))
        deviation = builder.AddSystem(Adder(2, 2))
        builder.Connect(state, deviation.get_input_port(0))
        builder.Connect(offset.get_output_port(), deviation.get_input_port(1))
        block = ZeroOrderHold(p.period, 2) if steps == 0 else DiscreteTimeDelay(p.period, steps, 2)
        sampler = builder.AddSystem(block)
        builder.Connect(deviation.get_output_port(), sampler.get_input_port())
        return sampler.get_output_port()

    logs = simulate_plant(
        pendulum,
        p.duration,
        session=session,
        drive=feedback(StateFeedback(K), controller_input="state", measure=delayed),
        x0=[np.pi + p.theta0, 0.0],
    )
    t, x = logs["state"]
    error = np.abs(x[:, 0] - np.pi)
    second = error[(t > 0.2 * p.duration) & (t <= 0.4 * p.duration)].max()
    last = error[t > 0.8 * p.duration].max()
    return bool(last > second), (t, x)


@register("delay-instability", loop=_delay_loop)
def delay_instability(p, session):
    loop = LinearLoop.from_spec(_delay_loop(p))
    d_crit, radii = critical_delay(loop, p.max_steps)
    if d_crit is None:
        raise ValueError(f"no destabilising delay up to {p.max_steps} samples")
    sim_crit = None
    for steps in range(0, p.max_steps + 1):
        unstable, _ = _unstable_with_delay(p, steps, session.quiet())
        session.progress(steps / max(1, d_crit + 2), "delay sweep")
        if unstable:
            sim_crit = steps
            break
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(np.arange(len(radii)) * p.period * 1e3, radii, "o-")
    ax.axhline(1.0, color="k", ls=":")
    ax.set(xlabel="measurement delay [ms]", ylabel="spectral radius max|z|", title="Poles vs delay")
    ax.grid(True)
    return ScenarioResult(
        {
            "critical_delay_s": d_crit * p.period,
            "critical_delay_steps": d_crit,
            "critical_delay_sim_s": (sim_crit * p.period) if sim_crit is not None else np.inf,
            "period_s": p.period,
        },
        {"Spectral radius vs delay": fig},
    )
