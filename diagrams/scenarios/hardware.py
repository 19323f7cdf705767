"""Hardware sessions: the same scenario on the simulated plant or, with
``modelfirst hw``, on a MAVLink board (the simulated board by default)."""

from __future__ import annotations

import itertools

import matplotlib.pyplot as plt
import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from modelfirst.analysis.fit import FirstOrderPlusDelay, fit_first_order_plus_delay
from modelfirst.analysis.response import StepMetrics, step_metrics
from modelfirst.diagrams.navigation import (
    build_navigation,
    navigation_config,
    navigation_result,
    simulate_to_goal,
)
from modelfirst.diagrams.registry import ScenarioResult, register
from modelfirst.diagrams.worlds import grid20_world
from modelfirst.hw.bridge import CopterBridge, MotorBridge, RoverBridge
from modelfirst.hw.link import MavlinkLink
from modelfirst.hw.machine import Phase
from modelfirst.hw.probe import LinkMonitor, WallClockProbe, jitter_stats
from modelfirst.systems.controllers import DiscretePid, PidConfig
from modelfirst.systems.controllers.mission import VelocityMission
from modelfirst.systems.controllers.waypoints import WaypointFollower
from modelfirst.systems.plants import (
    Ackermann,
    DcMotor,
    MakeSimulatedCopter,
    MakeYawRateCar,
    Plant,
    Unicycle,
)
from modelfirst.systems.validation import check_choice

TICK = 0.01  # [s] every periodic event of these diagrams is a multiple of it; the probe's period
"""Sessions are paced tick by tick (``Session.simulate(realtime=TICK)``). Off the grid,
an event would fire at the wall time of the tick before it (with Drake's own pacing, which
sleeps after a step's publishes, a 1/64 s logger next to a 100 Hz probe gave 5.6 ms median
period jitter; on the 10 ms grid 0.02 ms)."""


class _Vehicle:
    """The simulated vehicle or, under ``modelfirst hw``, its bridge (the same ports),
    with what a hardware session adds: the loop probe, a link_status log, the status
    monitor and the timing report."""

    def __init__(self, builder, session, simulated, bridge):
        self.session, self.stamps, self.status = session, [], None
        if session.hardware is None:
            self.system = builder.AddSystem(simulated())
            return
        hw = session.hardware
        link = MavlinkLink(hw.url, signing_key=hw.signing_key, log=hw.tlog)
        monitor = LinkMonitor(None, self.stamps, TICK, session.progress_stream)
        self.system = builder.AddSystem(
            bridge(link, on_statustext=monitor.statustext, on_link_recovery=hw.on_link_recovery)
        )
        monitor.bridge = self.system
        session.monitor, session.link = monitor, link
        session.idle = lambda root: self.system.idle(self.system.GetMyContextFromRoot(root))
        session.bridge_state = lambda root: self.system.vehicle_state(
            self.system.GetMyContextFromRoot(root)
        )
        builder.AddSystem(WallClockProbe(self.stamps, period=TICK))
        self.status = LogVectorOutput(self.system.GetOutputPort("link_status"), builder, 0.25)

    def valid(self, context, t) -> np.ndarray:
        """Which samples at times ``t`` [s] are real measurements: all on the plant; through
        a bridge, those after its first position message (before it the output is a
        zero placeholder)."""
        if self.status is None:
            return np.ones(len(t), bool)
        log = self.status.FindLog(context)
        heard = (
            log.sample_times()[np.argmax(log.data()[0] > 0.5)] if log.data()[0].any() else np.inf
        )
        return t >= heard

    @property
    def tick(self) -> float | None:
        """The real-time tick [s] of a hardware session, None on the plant."""
        return TICK if self.session.hardware is not None else None

    def connect_clock(self, builder, mission):
        """A hardware session's mission runs on the bridge's ``active_time`` (paused while
        the link is down); on the plant, on the simulation time. Returns a logger of the
        mission's clock, or None (it is the time itself)."""
        if self.status is None:
            return None
        clock = self.system.GetOutputPort("active_time")
        builder.Connect(clock, mission.GetInputPort("clock"))
        return LogVectorOutput(clock, builder, TICK)

    def report(self, context, metrics, figures, arrays):
        """Loop timing, link losses, the time flown and the final phase (hardware
        sessions; the session's end reads the bridge's state through
        ``session.bridge_state``, even when the scenario did not get this far)."""
        if self.status is None:
            return
        link_status = self.status.FindLog(context).data().T
        metrics.update(jitter_stats(self.stamps, TICK))
        metrics["link_losses"] = int(np.count_nonzero(np.diff(link_status[:, 6]) > 0))
        vehicle = self.system.vehicle_state(self.system.GetMyContextFromRoot(context))
        metrics["active_time_s"] = vehicle.active_time
        log = self.system.link.log
        metrics["tlog_errors"] = log.errors if log is not None else 0  # a full disk, say
        metrics["final_phase"] = Phase(vehicle.phase).name
        metrics["statustext"] = [text for _, text in vehicle.statustext]
        arrays["link_status"] = link_status
        arrays["telemetry"] = self.system.GetOutputPort("telemetry").Eval(
            self.system.GetMyContextFromRoot(context)
        )
        arrays["loop_stamps"] = np.asarray(self.stamps)
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.hist(np.diff(self.stamps) * 1e3, bins=50)
        ax.set(xlabel="loop period [ms]", ylabel="count", title="100 Hz loop timing (wall clock)")
        figures["Timing histogram"] = fig


@register("rover-square")
def rover_square(p, session):
    corners = np.array([[p.side, 0.0], [p.side, p.side], [0.0, p.side], [0.0, 0.0]])
    check_choice("steering", p.steering, ("skid", "car"))
    car = Ackermann()  # the course's car: L = 0.3 m, φ_max = 30°
    radius = car.min_turning_radius if p.steering == "car" else None
    follower = WaypointFollower(corners, v_max=p.v_max, period=TICK, min_turn_radius=radius)
    builder = DiagramBuilder()
    block = builder.AddSystem(follower)
    plant = (
        (lambda: MakeYawRateCar(car))
        if radius
        else (lambda: Plant(Unicycle(), count_input_faults=True))
    )
    vehicle = _Vehicle(builder, session, plant, RoverBridge)
    # A car passes a 90° corner at R (√2 − 1) (WaypointFollower): that is reaching it.
    tolerance = 0.1 + (radius * (np.sqrt(2.0) - 1.0) if radius else 0.0)
    builder.Connect(vehicle.system.GetOutputPort("pose"), block.GetInputPort("pose"))
    builder.Connect(block.GetOutputPort("command"), vehicle.system.GetInputPort("command"))
    poses = LogVectorOutput(vehicle.system.GetOutputPort("pose"), builder, TICK)
    commands = LogVectorOutput(block.GetOutputPort("command"), builder, TICK)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    session.simulate(diagram, context, p.duration, label="rover-square", realtime=vehicle.tick)
    t, pose = poses.FindLog(context).sample_times(), poses.FindLog(context).data().T
    command = commands.FindLog(context).data().T
    reached = corners_in_order(pose[vehicle.valid(context, t)], corners, tolerance=tolerance)
    metrics = {
        "corners_reached": int(np.count_nonzero(reached <= tolerance)),
        "max_corner_error_m": float(reached.max()),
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
    vehicle.report(context, metrics, figures, arrays)
    return ScenarioResult(metrics, figures, arrays=arrays)


def corners_in_order(xy, corners, *, tolerance: float) -> np.ndarray:
    """The closest approach [m] to each corner, each searched from where the one before
    was reached (within ``tolerance`` [m]): a corner passed before its turn does not
    count (the last corner of a square is its start). NaN past the first corner missed."""
    closest, begin = np.full(len(corners), np.nan), 0
    for k, corner in enumerate(corners):
        if begin >= len(xy):
            break
        distance = np.linalg.norm(xy[begin:, :2] - corner, axis=1)
        closest[k] = float(distance.min())
        if closest[k] > tolerance:
            break
        begin += int(np.argmax(distance <= tolerance))
    return closest


def _analysed(session, analysis, fallback):
    """``analysis()``, or ``fallback`` (NaNs) when a session stopped by Ctrl-C left it too
    little data; without an interruption its errors stand."""
    try:
        return analysis()
    except ValueError:
        if session.interrupted_at is None:
            raise
        return fallback


def _motor_step(p, session, level, controller=None):
    """A step of ``level`` at ``p.step_time``: straight to the motor (board), or as the
    reference of ``controller``. Returns (t, ω, the session's report function)."""
    builder = DiagramBuilder()
    vehicle = _Vehicle(
        builder,
        session,
        lambda: Plant(DcMotor(), count_input_faults=True),
        lambda link, **kw: MotorBridge(link, setpoint_rate=100.0, **kw),
    )
    vehicle_input = vehicle.system.GetInputPort("control")
    profile = PiecewisePolynomial.ZeroOrderHold(
        [0.0, p.step_time, p.duration + 1.0], [[0.0, level, level]]
    )
    source = builder.AddSystem(TrajectorySource(profile))
    if controller is None:
        builder.Connect(source.get_output_port(), vehicle_input)
    else:
        block = builder.AddSystem(controller)
        builder.Connect(source.get_output_port(), block.GetInputPort("reference"))
        builder.Connect(vehicle.system.GetOutputPort("state"), block.GetInputPort("measurement"))
        builder.Connect(block.GetOutputPort("control"), vehicle_input)
    speed = LogVectorOutput(vehicle.system.GetOutputPort("state"), builder, TICK / 2)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    session.simulate(diagram, context, p.duration, label="motor", realtime=vehicle.tick)
    log = speed.FindLog(context)
    return log.sample_times(), log.data()[0], lambda *out: vehicle.report(context, *out)


@register("motor-identify")
def motor_identify(p, session):
    t, omega, report = _motor_step(p, session, p.voltage)
    model = _analysed(
        session,
        lambda: fit_first_order_plus_delay(t, omega, step_size=p.voltage, step_time=p.step_time),
        FirstOrderPlusDelay(np.nan, np.nan, np.nan),
    )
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
    report(metrics, figures, arrays)
    return ScenarioResult(metrics, figures, arrays=arrays)


@register("motor-speed-control")
def motor_speed_control(p, session):
    kp = p.time_constant / (p.gain * (p.closed_loop_time_constant + p.delay))
    ki = kp / p.time_constant
    pid = DiscretePid(PidConfig(kp=kp, ki=ki, u_min=-12.0, u_max=12.0), period=0.01)
    t, omega, report = _motor_step(p, session, p.reference, controller=pid)
    after = t >= p.step_time
    response = _analysed(
        session,
        lambda: step_metrics(t[after] - p.step_time, omega[after], p.reference),
        StepMetrics(*[np.nan] * 7),
    )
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
    report(metrics, figures, arrays)
    return ScenarioResult(metrics, figures, arrays=arrays)


def _time_reached(t, clock, value) -> float:
    """The time [s] from which ``clock`` stays at or beyond ``value`` (inf: never); the
    mission's clock can step back when a lost link is declared."""
    below = np.nonzero(clock < value)[0]
    index = below[-1] + 1 if below.size else 0
    return float(t[index]) if index < t.size else np.inf


def _copter_legs(speed, leg):
    """Square of horizontal velocities, up and down, a yaw turn: (duration, v, ψ̇) rows."""
    return np.array(
        [
            (leg, speed, 0.0, 0.0, 0.0),
            (leg, 0.0, speed, 0.0, 0.0),
            (leg, -speed, 0.0, 0.0, 0.0),
            (leg, 0.0, -speed, 0.0, 0.0),
            (2.0, 0.0, 0.0, 0.5, 0.0),
            (2.0, 0.0, 0.0, -0.5, 0.0),
            (3.0, 0.0, 0.0, 0.0, 0.5),
        ]
    )


@register("copter-velocity")
def copter_velocity(p, session):
    legs = _copter_legs(p.speed, p.leg)
    builder = DiagramBuilder()
    mission = builder.AddSystem(VelocityMission(legs, altitude=p.altitude))
    vehicle = _Vehicle(
        builder,
        session,
        MakeSimulatedCopter,
        lambda link, **kw: CopterBridge(
            link, autopilot=p.autopilot, takeoff_altitude=p.altitude, **kw
        ),
    )
    copter = vehicle.system
    builder.Connect(copter.GetOutputPort("state"), mission.GetInputPort("state"))
    builder.Connect(mission.GetOutputPort("command"), copter.GetInputPort("command"))
    builder.Connect(mission.GetOutputPort("land"), copter.GetInputPort("land"))
    clocks = vehicle.connect_clock(builder, mission)
    states = LogVectorOutput(copter.GetOutputPort("state"), builder, TICK)
    commands = LogVectorOutput(mission.GetOutputPort("command"), builder, TICK)
    lands = LogVectorOutput(mission.GetOutputPort("land"), builder, TICK)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    session.simulate(diagram, context, p.duration, label="copter", realtime=vehicle.tick)
    t = states.FindLog(context).sample_times()
    x, command = states.FindLog(context).data().T, commands.FindLog(context).data().T
    land = lands.FindLog(context).data()[0]
    # The pattern's legs on the mission's clock (the bridge's active_time under `hw`, so a
    # blackout flown under --on-link-recovery resume shifts them as it shifted the
    # mission): from the first sample above 95 % altitude (none: the pattern was never
    # flown). A leg not flown to its end gives NaN.
    clock = clocks.FindLog(context).data()[0] if clocks is not None else t
    climbed = x[:, 2] >= 0.95 * p.altitude
    zero = clock[np.argmax(climbed)] if climbed.any() else np.inf
    marks = zero + np.r_[0.0, np.cumsum(legs[:, 0])]  # on the mission's clock
    start, *ends = (_time_reached(t, clock, mark) for mark in marks)
    running = np.r_[True, np.diff(clock) > 0]  # the clock frozen: the link was down
    steady = np.zeros(t.size, bool)  # the second half of every leg
    for begin, end in itertools.pairwise(marks):
        steady |= (clock >= 0.5 * (begin + end)) & (clock < end) & running
    error = np.linalg.norm(x[steady, 3:6] - command[steady, :3], axis=1)

    def at(time):  # the state at ``time``, NaN when the log does not reach it
        return x[np.searchsorted(t, time)] if time <= t[-1] else np.full(x.shape[1], np.nan)

    metrics = {
        "max_altitude_m": float(x[:, 2].max()),
        "velocity_error_rms": float(np.sqrt(np.mean(error**2))) if error.size else np.nan,
        "square_closure_m": float(np.linalg.norm(at(ends[4])[:2] - at(start)[:2])),
        "yaw_turn_rad": float(at(ends[6])[8] - at(ends[5])[8]),
        "final_altitude_m": float(x[-1, 2]),
        "land_requested_s": float(t[np.argmax(land > 0.5)]) if np.any(land > 0.5) else np.nan,
    }
    fig, (ax_xy, ax_z, ax_v) = plt.subplots(1, 3, figsize=(14, 4.2))
    ax_xy.plot(x[:, 0], x[:, 1])
    ax_xy.set(xlabel="x (north) [m]", ylabel="y (west) [m]", title="Horizontal path")
    ax_xy.set_aspect("equal")
    ax_z.plot(t, x[:, 2], label="z")
    ax_z.axvline(start, color="k", ls=":", label="pattern starts")
    ax_z.set(xlabel="t [s]", ylabel="altitude [m]", title="Take-off, pattern, landing")
    ax_z.legend()
    for k, name in enumerate(("v_x", "v_y", "v_z")):
        (line,) = ax_v.plot(t, x[:, 3 + k], label=f"{name} flown")
        ax_v.plot(t, command[:, k], "--", color=line.get_color(), label=f"{name} commanded")
    ax_v.set(xlabel="t [s]", ylabel="[m/s]", title="Tracked vs commanded velocity")
    ax_v.legend(fontsize=7)
    figures = {"Flight": fig}
    arrays = {"t": t, "state": x, "command": command, "land": land}
    vehicle.report(context, metrics, figures, arrays)
    return ScenarioResult(metrics, figures, arrays=arrays)


@register("rover-nav")
def rover_nav(p, session):
    world = grid20_world(at_origin=True)  # LOCAL_POSITION_NED starts where the rover armed
    config = navigation_config(p)
    builder = DiagramBuilder()
    vehicle = _Vehicle(
        builder, session, lambda: Plant(Unicycle(), count_input_faults=True), RoverBridge
    )
    nav = build_navigation(builder, world, config, vehicle.system)
    nav.add_loggers(builder, 2 * TICK)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    simulate_to_goal(
        session,
        diagram,
        context,
        p.duration,
        arrived=nav.arrived,
        label="rover-nav",
        realtime=vehicle.tick,
    )
    result = navigation_result(world, config, nav.logs(context), session)
    vehicle.report(context, result.metrics, result.figures, result.arrays)
    return result
