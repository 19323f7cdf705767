"""Hardware sessions: the same scenario on the simulated plant or, with
``modelfirst hw``, on a MAVLink board (the simulated board by default)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from analysis.fit import fit_first_order_plus_delay
from analysis.response import step_metrics
from diagrams.builders import LOG_PERIOD
from diagrams.registry import ScenarioResult, register
from hw.bridge import MotorBridge, RoverBridge
from hw.link import MavlinkLink
from hw.probe import WallClockProbe, jitter_stats
from systems.controllers import DiscretePid, PidConfig
from systems.controllers.waypoints import WaypointFollower
from systems.plants import DcMotor, Plant, Unicycle


@register(
    "rover-square",
    description=(
        "Drive a square with the waypoint follower: on the Unicycle plant with `run`, or "
        "through the rover bridge with `modelfirst hw rover-square` (the same ports)."
    ),
    metrics=("corners_reached", "max_corner_error_m", "distance_m"),
    kind="hw",
    duration=16.0,
    side=1.0,
    v_max=0.3,
)
def rover_square(p, session):
    corners = np.array([[p.side, 0.0], [p.side, p.side], [0.0, p.side], [0.0, 0.0]])
    follower = WaypointFollower(corners, v_max=p.v_max)
    builder = DiagramBuilder()
    block = builder.AddSystem(follower)
    stamps: list = []
    if session.hardware is None:
        vehicle = builder.AddSystem(Plant(Unicycle()))
        vehicle_input = vehicle.get_input_port()
    else:
        link = MavlinkLink(
            session.hardware.url,
            signing_key=session.hardware.signing_key,
            log=session.hardware.tlog,
        )
        vehicle = builder.AddSystem(RoverBridge(link))
        vehicle_input = vehicle.GetInputPort("command")
        builder.AddSystem(WallClockProbe(stamps, period=0.01))
    builder.Connect(vehicle.GetOutputPort("pose"), block.GetInputPort("pose"))
    builder.Connect(block.GetOutputPort("command"), vehicle_input)
    poses = LogVectorOutput(vehicle.GetOutputPort("pose"), builder, LOG_PERIOD)
    commands = LogVectorOutput(block.GetOutputPort("command"), builder, LOG_PERIOD)
    status = None
    if session.hardware is not None:
        status = LogVectorOutput(vehicle.GetOutputPort("link_status"), builder, 0.25)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    session.simulate(
        diagram, context, p.duration, label="rover-square", realtime=session.hardware is not None
    )
    t, pose = poses.FindLog(context).sample_times(), poses.FindLog(context).data().T
    command = commands.FindLog(context).data().T
    reached = [float(np.min(np.linalg.norm(pose[:, :2] - c, axis=1))) for c in corners]
    metrics = {
        "corners_reached": int(sum(d <= 0.1 for d in reached)),
        "max_corner_error_m": max(reached),
        "distance_m": float(np.linalg.norm(np.diff(pose[:, :2], axis=0), axis=1).sum()),
    }
    figures = {}
    fig, (ax_xy, ax_u) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax_xy.plot(*np.vstack([[0, 0], corners]).T, "k--o", label="square")
    ax_xy.plot(pose[:, 0], pose[:, 1], label="pose")
    ax_xy.set(xlabel="x [m]", ylabel="y [m]", title="Tracked path")
    ax_xy.set_aspect("equal")
    ax_xy.legend()
    ax_u.plot(t, command[:, 0], label="v commanded [m/s]")
    ax_u.plot(t, command[:, 1], label="ω commanded [rad/s]")
    ax_u.set(xlabel="t [s]", title="Commands")
    ax_u.legend()
    figures["Tracked vs commanded"] = fig
    arrays = {"t": t, "pose": pose, "command": command}
    if session.hardware is not None:
        link_status = status.FindLog(context).data().T
        metrics.update(jitter_stats(stamps, 0.01))
        metrics["link_losses"] = int(np.count_nonzero(np.diff(link_status[:, 6]) > 0))
        metrics["armed_at_end"] = bool(link_status[-1, 1])
        dt = np.diff(stamps) * 1e3
        fig_t, ax_t = plt.subplots(figsize=(6, 3.5))
        ax_t.hist(dt, bins=50)
        ax_t.set(xlabel="loop period [ms]", ylabel="count", title="100 Hz loop timing (wall clock)")
        figures["Timing histogram"] = fig_t
        arrays["link_status"] = link_status
        arrays["loop_stamps"] = np.asarray(stamps)
    return ScenarioResult(metrics, figures, arrays=arrays)


def _motor_vehicle(builder, session, stamps):
    """The DcMotor plant, or (``modelfirst hw``) the motor board through its bridge."""
    if session.hardware is None:
        vehicle = builder.AddSystem(Plant(DcMotor()))
        return vehicle, vehicle.get_input_port(), None
    hw = session.hardware
    link = MavlinkLink(hw.url, signing_key=hw.signing_key, log=hw.tlog)
    vehicle = builder.AddSystem(MotorBridge(link, setpoint_rate=100.0))
    builder.AddSystem(WallClockProbe(stamps, period=0.01))
    return vehicle, vehicle.GetInputPort("control"), vehicle.GetOutputPort("link_status")


def _timing(session, stamps, metrics, figures, arrays):
    if session.hardware is None:
        return
    metrics.update(jitter_stats(stamps, 0.01))
    arrays["loop_stamps"] = np.asarray(stamps)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(np.diff(stamps) * 1e3, bins=50)
    ax.set(xlabel="loop period [ms]", ylabel="count", title="100 Hz loop timing (wall clock)")
    figures["Timing histogram"] = fig


def _motor_step(p, session, level, controller=None):
    """A step of ``level`` at ``p.step_time``: straight to the motor (board), or as the
    reference of ``controller``. Returns (t, ω, wall-clock loop stamps)."""
    builder = DiagramBuilder()
    stamps: list = []
    vehicle, vehicle_input, _ = _motor_vehicle(builder, session, stamps)
    profile = PiecewisePolynomial.ZeroOrderHold(
        [0.0, p.step_time, p.duration + 1.0], [[0.0, level, level]]
    )
    source = builder.AddSystem(TrajectorySource(profile))
    if controller is None:
        builder.Connect(source.get_output_port(), vehicle_input)
    else:
        block = builder.AddSystem(controller)
        builder.Connect(source.get_output_port(), block.GetInputPort("reference"))
        builder.Connect(vehicle.GetOutputPort("state"), block.GetInputPort("measurement"))
        builder.Connect(block.GetOutputPort("control"), vehicle_input)
    speed = LogVectorOutput(vehicle.GetOutputPort("state"), builder, 0.005)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    realtime = session.hardware is not None
    session.simulate(diagram, context, p.duration, label="motor", realtime=realtime)
    log = speed.FindLog(context)
    return log.sample_times(), log.data()[0], stamps


@register(
    "motor-identify",
    description=(
        "Step the motor (board) and fit a first-order-plus-delay model — gain, time constant, "
        "delay — from the logged speed (Smith's two-point method)."
    ),
    metrics=("gain", "time_constant_s", "delay_s"),
    kind="hw",
    duration=3.5,
    voltage=6.0,
    step_time=1.5,  # after the bridge has armed the board (about 1 s)
)
def motor_identify(p, session):
    t, omega, stamps = _motor_step(p, session, p.voltage)
    model = fit_first_order_plus_delay(t, omega, step_size=p.voltage, step_time=p.step_time)
    metrics = {"gain": model.gain, "time_constant_s": model.time_constant, "delay_s": model.delay}
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t, omega, label="measured ω")
    fitted = np.where(
        t > p.step_time + model.delay,
        model.gain
        * p.voltage
        * (1 - np.exp(-(t - p.step_time - model.delay) / model.time_constant)),
        0.0,
    )
    ax.plot(
        t,
        fitted,
        "--",
        label=f"K = {model.gain:.3f}, τ = {model.time_constant:.3f} s, θ = {model.delay:.3f} s",
    )
    ax.set(xlabel="t [s]", ylabel="ω [rad/s]", title="Step and fitted FOPDT model")
    ax.legend()
    figures, arrays = {"Identification": fig}, {"t": t, "omega": omega}
    _timing(session, stamps, metrics, figures, arrays)
    return ScenarioResult(metrics, figures, arrays=arrays)


@register(
    "motor-speed-control",
    description=(
        "A PI speed loop designed from the identified model (IMC tuning: Kp = τ/(K(λ + θ)), "
        "Ki = Kp/τ) at 100 Hz, against the motor (board)."
    ),
    metrics=("kp", "ki", "overshoot_percent", "settling_time_s", "static_error_ratio"),
    kind="hw",
    duration=4.0,
    reference=10.0,
    step_time=1.5,
    gain=2.0,
    time_constant=0.2,
    delay=0.03,
    closed_loop_time_constant=0.1,
)
def motor_speed_control(p, session):
    kp = p.time_constant / (p.gain * (p.closed_loop_time_constant + p.delay))
    ki = kp / p.time_constant
    pid = DiscretePid(PidConfig(kp=kp, ki=ki, u_min=-12.0, u_max=12.0), period=0.01)
    t, omega, stamps = _motor_step(p, session, p.reference, controller=pid)
    after = t >= p.step_time
    response = step_metrics(t[after] - p.step_time, omega[after], p.reference)
    metrics = {
        "kp": kp,
        "ki": ki,
        "overshoot_percent": response.overshoot_percent,
        "settling_time_s": response.settling_time_s,
        "static_error_ratio": response.static_error_ratio,
    }
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t, omega, label="ω")
    ax.axhline(p.reference, color="k", ls=":", label="reference")
    ax.set(xlabel="t [s]", ylabel="ω [rad/s]", title=f"PI: Kp = {kp:.3f}, Ki = {ki:.3f}")
    ax.legend()
    figures, arrays = {"Speed loop": fig}, {"t": t, "omega": omega}
    _timing(session, stamps, metrics, figures, arrays)
    return ScenarioResult(metrics, figures, arrays=arrays)


BOARDS = {"rover-square": "rover", "motor-identify": "motor", "motor-speed-control": "motor"}
"""The simulated board (``modelfirst simboard --vehicle``) a rehearsal starts."""
