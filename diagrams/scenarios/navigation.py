"""Navigation scenarios: the course's exercise 3 end to end (``nav-grid-20``), with
obstacles the map lacks (``nav-replan``), pure pursuit on the Ackermann car
(``ackermann-pursuit``, challenge ★ (2)) and the dynamic window in a corridor
(``dwa-corridor``)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput
from pydrake.trajectories import PiecewisePolynomial

from modelfirst.diagrams.navigation import (
    GOAL_TOLERANCE,
    LOG_PERIOD,
    NavWorld,
    arrived,
    clearances,
    collect_logs,
    collisions,
    cross_track_errors,
    navigation_config,
    navigation_result,
    plan_path,
    replay_poses,
    run_navigation,
    set_pose,
    simulate_to_goal,
)
from modelfirst.diagrams.registry import ScenarioResult, register
from modelfirst.diagrams.worlds import grid20_world
from modelfirst.planners.curves import CarSpace
from modelfirst.planners.grid import OccupancyGrid, astar
from modelfirst.systems.controllers.dwa import DwaConfig, DwaStatus, DynamicWindow
from modelfirst.systems.controllers.pure_pursuit import (
    PurePursuit,
    PurePursuitConfig,
    PursuitStatus,
)
from modelfirst.systems.plants import Ackermann, CascadedDiffDrive, Plant
from modelfirst.systems.safety.geometry import Obstacles


def follow(plant, follower, start, p, session, *, extra=()) -> dict:
    """``follower`` (pose in, command out, a goal status) driving ``plant`` from ``start``
    until it reports the goal or ``p.duration`` [s] pass: :func:`collect_logs` of the pose,
    the command, the status and the follower's ``extra`` outputs."""
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("robot", plant)
    block = builder.AddNamedSystem("follower", follower)
    builder.Connect(plant.GetOutputPort("pose"), block.GetInputPort("pose"))
    builder.Connect(block.GetOutputPort("command"), plant.GetInputPort("command"))
    ports = {"pose": plant.GetOutputPort("pose")}
    for name in ("command", "status", *extra):
        ports[name] = block.GetOutputPort(name)
    loggers = {name: LogVectorOutput(port, builder, LOG_PERIOD) for name, port in ports.items()}
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    set_pose(plant, context, start)
    simulate_to_goal(
        session,
        diagram,
        context,
        p.duration,
        arrived=lambda root: arrived(block, root),
        label=f"{type(follower).__name__}",
    )
    return collect_logs(loggers, context, held=[name for name in loggers if name != "pose"])


def _navigate(world, p, session, label):
    config = navigation_config(p)
    return navigation_result(
        world,
        config,
        run_navigation(world, config, session, plant=p.plant, duration=p.duration, label=label),
        session,
    )


@register("nav-grid-20")
def nav_grid_20(p, session):
    return _navigate(grid20_world(), p, session, "nav-grid-20")


# Two obstacles the map lacks, on the planned path where a detour exists: one there from
# the start (seen within the sensor range), one that appears at 6 s.
REPLAN_UNKNOWN = ((0.6, 1.42, 0.08), (1.45, 0.62, 0.05))
REPLAN_APPEAR = (0.0, 6.0)


@register("nav-replan")
def nav_replan(p, session):
    return _navigate(grid20_world(REPLAN_UNKNOWN, REPLAN_APPEAR), p, session, "nav-replan")


# --- challenge ★ (2): pure pursuit on the Ackermann car ------------------------------


@register("ackermann-pursuit")
def ackermann_pursuit(p, session):
    car = Ackermann(wheelbase=p.wheelbase, steering_max=np.radians(p.steering_max_deg))
    start, goal = (0.0, 0.0, 0.0), (p.goal_x, p.goal_y, np.radians(p.goal_theta_deg))
    space = CarSpace((-5.0, -5.0), (5.0, 5.0), radius=p.turning_radius, reverse=True)
    samples = int(np.ceil(space.distance(start, goal) / 0.005))
    path = space.interpolate(start, goal, np.linspace(0.0, 1.0, samples + 1))
    config = PurePursuitConfig(
        lookahead_dist=p.lookahead,
        min_lookahead_dist=min(p.lookahead, 0.15),
        max_lookahead_dist=max(p.lookahead, 0.45),
        desired_linear_vel=p.v_max,
        allow_reversing=True,
        regulated_linear_scaling_min_radius=p.turning_radius,
    )
    follower = PurePursuit(path, config=config, vehicle=car, period=p.period)
    extra = ("lookahead_point", "cross_track_error")
    logs = follow(Plant(car, count_input_faults=True), follower, start, p, session, extra=extra)
    t = logs["t"]
    status = logs["status"][:, 0]
    arrived = np.flatnonzero(status == PursuitStatus.GOAL_REACHED)
    pose, command = logs["pose"], logs["command"]
    reached = bool(len(arrived)) and np.hypot(*(pose[-1, :2] - goal[:2])) <= GOAL_TOLERANCE
    moving = np.sign(command[:, 0])
    flips = np.count_nonzero(np.diff(moving[moving != 0.0]))
    metrics = {
        "goal_reached": reached,
        "max_abs_steering_rad": float(np.abs(command[:, 1]).max()),
        "steering_max_rad": car.steering_max,
        "max_cross_track_error_m": float(cross_track_errors(pose[:, :2], path[:, :2]).max()),
        "cusps": int(len(follower.path.run_sign) - 1),
        "direction_changes": int(flips),
        "duration_s": float(t[arrived[0]]) if len(arrived) else float("nan"),
        "final_position_error_m": float(np.hypot(*(pose[-1, :2] - goal[:2]))),
        "final_heading_error_rad": float(abs(np.angle(np.exp(1j * (pose[-1, 2] - goal[2]))))),
    }
    fig, (ax_xy, ax_u) = plt.subplots(1, 2, figsize=(12, 5))
    ax_xy.plot(path[:, 0], path[:, 1], "k--", label="Reeds-Shepp path")
    reverse = command[:, 0] < 0
    ax_xy.plot(pose[:, 0], pose[:, 1], color="tab:blue", label="car (rear axle)")
    ax_xy.plot(pose[reverse, 0], pose[reverse, 1], ".", ms=2, color="tab:red", label="reversing")
    ax_xy.set(xlabel="x [m]", ylabel="y [m]", title="Pure pursuit on the kinematic bicycle")
    ax_xy.set_aspect("equal")
    ax_xy.legend(fontsize=8)
    ax_u.plot(t, command[:, 0], label="v [m/s]")
    ax_u.plot(t, command[:, 1], label="φ [rad]")
    for sign in (-1, 1):
        ax_u.axhline(sign * car.steering_max, color="k", ls=":", lw=0.8)
    ax_u.plot(t, logs["cross_track_error"][:, 0], label="cross-track error [m]")
    ax_u.set(xlabel="t [s]", title="Commands (φ within ±φ_max, dotted)")
    ax_u.legend(fontsize=8)
    figures = {"Car, path and commands": fig}
    if session.meshcat is not None:
        trajectory = PiecewisePolynomial.FirstOrderHold(t, pose.T)
        xmin, ymin = np.minimum(path[:, :2].min(axis=0), pose[:, :2].min(axis=0)) - 0.5
        xmax, ymax = np.maximum(path[:, :2].max(axis=0), pose[:, :2].max(axis=0)) + 0.5
        replay_poses(session, trajectory, (xmin, xmax, ymin, ymax), path_xy=path[:, :2])
    arrays = {"t": t, "pose": pose, "command": command, "path": path}
    return ScenarioResult(metrics, figures, {"path": path[::10].tolist()}, arrays)


# --- the dynamic window in a cluttered corridor --------------------------------------

CORRIDOR = (8.0, 1.6)  # [m] length, width


def corridor_world(count: int, seed: int, robot_radius: float) -> NavWorld:
    """A corridor with ``count`` seeded circles (r 0.1–0.2 m) between x = 1.5 and 6.5 m;
    worlds with no way through (A* on the inflated grid) are redrawn from the same RNG."""
    length, width = CORRIDOR
    rng = np.random.default_rng(seed)
    walls = np.array([[(0.0, 0.0), (length, 0.0)], [(0.0, width), (length, width)]])
    for _ in range(100):
        circles = np.column_stack(
            [
                rng.uniform(1.5, length - 1.5, count),
                rng.uniform(0.2, width - 0.2, count),
                rng.uniform(0.1, 0.2, count),
            ]
        )
        grid = OccupancyGrid.from_shapes((length, width), resolution=0.05, circles=circles)
        occupied = grid.occupied.copy()
        occupied[[0, -1], :] = True  # the walls, on the map too
        world = NavWorld(
            OccupancyGrid(occupied, grid.resolution),
            Obstacles(circles=circles, segments=walls),
            (0.5, width / 2, 0.0),
            (length - 0.5, width / 2),
        )
        inflated = world.grid.inflate(robot_radius + 0.05)
        if astar(inflated, world.start[:2], world.goal).success:
            return world
    raise ValueError(f"no passable corridor with {count} obstacles in 100 draws (seed {seed})")


@register("dwa-corridor")
def dwa_corridor(p, session):
    world = corridor_world(p.obstacles, p.seed, p.robot_radius)
    config = DwaConfig(v_max=p.v_max, robot_radius=p.robot_radius, hysteresis=p.hysteresis)
    # The global plan (A* on the inflated map, smoothed) gives the window its local target
    # and its path-alignment term: alone, the goal's heading term leads into the clutter.
    inflated = world.grid.inflate(p.robot_radius + 0.05)  # walls included
    path = plan_path(inflated, world.start[:2], world.goal, corner_radius=0.3, sample=0.05)
    period = 1 / 16
    follower = DynamicWindow(config, path=path, obstacles=world.obstacles, period=period)
    logs = follow(CascadedDiffDrive(command_period=period), follower, world.start, p, session)
    t, pose, command = logs["t"], logs["pose"], logs["command"]
    clearance = clearances(world, t, pose[:, :2], p.robot_radius)
    arrived = np.flatnonzero(logs["status"][:, 0] == DwaStatus.GOAL_REACHED)
    turning = command[np.abs(command[:, 1]) > 0.05, 1]
    metrics = {
        "goal_reached": bool(len(arrived))
        and np.hypot(*(pose[-1, :2] - world.goal)) <= GOAL_TOLERANCE,
        "collisions": collisions(clearance),
        "min_clearance_m": float(clearance.min()),
        "switches": int(np.count_nonzero(np.diff(np.sign(turning)))),
        "duration_s": float(t[arrived[0]]) if len(arrived) else float("nan"),
        "recovery_fraction": float(np.mean(logs["status"][:, 0] == DwaStatus.RECOVERY)),
    }
    fig, (ax_map, ax_u) = plt.subplots(2, 1, figsize=(11, 6.5))
    for x, y, r in world.obstacles.circles:
        ax_map.add_patch(plt.Circle((x, y), r, color="grey"))
    for (x0, y0), (x1, y1) in world.obstacles.segments:
        ax_map.plot([x0, x1], [y0, y1], "k-", lw=2)
    ax_map.plot(pose[:, 0], pose[:, 1], color="tab:blue", label="robot")
    ax_map.plot(*world.goal, "g*", ms=12)
    ax_map.set(xlabel="x [m]", ylabel="y [m]", title="Dynamic window through the corridor")
    ax_map.set_aspect("equal")
    ax_u.plot(t, command[:, 0], label="v [m/s]")
    ax_u.plot(t, command[:, 1], label="ω [rad/s]")
    ax_u.plot(t, clearance, "k", label="clearance [m]")
    ax_u.set(xlabel="t [s]")
    ax_u.legend(fontsize=8)
    if session.meshcat is not None:
        replay_poses(
            session,
            PiecewisePolynomial.FirstOrderHold(t, pose.T),
            world.bounds,
            obstacles=world.obstacles.circles,
            radius=p.robot_radius,
        )
    arrays = {"t": t, "pose": pose, "command": command, "clearance": clearance}
    data = {"world": world.as_json(), "robot_radius_m": p.robot_radius}
    return ScenarioResult(metrics, {"Corridor, commands and clearance": fig}, data, arrays)
