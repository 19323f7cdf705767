"""Planning scenarios: the course's exercise 3 (20×20 grid), a large map, the arm RRT."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from modelfirst.diagrams.navigation import replay_poses
from modelfirst.diagrams.registry import ScenarioResult, register
from modelfirst.diagrams.worlds import ARM_OBSTACLES, arm_problem, grid20_map, large_map
from modelfirst.planners.collision import DiscChecker, Obstacles
from modelfirst.planners.curves import (
    CarSpace,
    ackermann_limits,
    curve_length,
    plan_kinodynamic,
    replay,
)
from modelfirst.planners.grid import OccupancyGrid, astar
from modelfirst.planners.sampling import JointSpace, densify, path_length, plan
from modelfirst.planners.smoothing import (
    feasibility,
    fillet,
    points_free,
    string_pull,
    time_parameterize,
)
from modelfirst.systems.plants import Ackermann
from modelfirst.systems.visualizers import (
    MakeArmPainter,
    paint_obstacles,
    paint_occupancy,
    set_top_view,
)


def plan_on_grid(grid: OccupancyGrid, p, session):
    """Inflate, A*, string-pull, fillet, check and time a path; metrics and figures."""
    inflated = grid.inflate(p.robot_radius + p.margin)
    result = astar(
        inflated, (p.start_x, p.start_y), (p.goal_x, p.goal_y), connectivity=p.connectivity
    )
    metrics = {
        "success": result.success,
        "path_cost_m": result.cost,
        "expansions": result.expansions,
        "inflation_cells": (p.robot_radius + p.margin) / grid.resolution,
    }
    data, figures = {"path": []}, {}
    if not result.success:
        metrics["reason"] = result.reason
        return ScenarioResult(metrics, figures, data)
    pulled = string_pull(inflated, result.points)
    smooth = fillet(inflated, pulled, p.corner_radius)
    check = feasibility(
        smooth, v_max=p.v_max, omega_max=p.omega_max, car_min_radius=p.car_min_radius
    )
    timed = time_parameterize(smooth, v_max=p.v_max, a_max=p.a_max, omega_max=p.omega_max)
    samples, *_ = smooth.sample(grid.resolution / 4)
    metrics.update(
        {
            "waypoints_after_string_pulling": len(pulled),
            "smoothed_length_m": smooth.length,
            "smoothed_path_free": points_free(inflated, samples),
            "min_radius_m": check.min_radius_m,
            "unicycle_feasible": check.unicycle_feasible,
            "car_feasible": check.car_feasible,
            "duration_s": timed.duration,
            "peak_speed_m_s": float(timed.speeds.max()),
        }
    )
    data["path"] = samples[:: max(1, len(samples) // 400)].tolist()
    figures["Map, A* path and smoothed path"] = _map_figure(
        grid, inflated, result.points, pulled, samples
    )
    if session.meshcat is not None:
        _replay(session, grid, samples, timed)
    return ScenarioResult(metrics, figures, data)


def _map_figure(grid, inflated, raw, pulled, smooth):
    fig, ax = plt.subplots(figsize=(6, 6))
    rows, cols = grid.shape
    extent = (
        grid.origin[0],
        grid.origin[0] + cols * grid.resolution,
        grid.origin[1],
        grid.origin[1] + rows * grid.resolution,
    )
    ax.imshow(
        inflated.occupied.astype(float) * 0.35 + grid.occupied * 0.65,
        origin="lower",
        extent=extent,
        cmap="Greys",
        vmin=0,
        vmax=1,
    )
    ax.plot(raw[:, 0], raw[:, 1], ".", ms=3, label="A* cells")
    ax.plot(pulled[:, 0], pulled[:, 1], "o--", label="string pulled")
    ax.plot(smooth[:, 0], smooth[:, 1], "-", lw=2, label="arcs (smoothed)")
    ax.set(xlabel="x [m]", ylabel="y [m]", title="Obstacles (dark), inflation (grey)")
    ax.legend(loc="best")
    return fig


def _replay(session, grid, samples, timed):
    rows, cols = grid.shape
    x0, y0 = grid.origin
    bounds = (x0, x0 + cols * grid.resolution, y0, y0 + rows * grid.resolution)
    if grid.occupied.size <= 250_000:  # draw small maps only
        paint_occupancy(session.meshcat, grid.occupied, grid.resolution, grid.origin)
    replay_poses(session, timed.trajectory, bounds, path_xy=samples)


@register("grid-20")
def grid_20(p, session):
    return plan_on_grid(grid20_map(), p, session)


@register("grid-large")
def grid_large(p, session):
    return plan_on_grid(
        large_map(p.obstacles, p.seed, (p.start_x, p.start_y), (p.goal_x, p.goal_y)), p, session
    )


# --- challenge ★ (1): RRT in the configuration space of the 2-link arm -------------


@register("arm-rrt")
def arm_rrt(p, session):
    arm, checker = arm_problem(p)
    result = plan(
        JointSpace(2),
        checker,
        [p.start_q1, p.start_q2],
        [p.goal_q1, p.goal_q2],
        planner=p.planner,
        max_time=p.max_time,
        max_checks=p.max_checks or None,
        seed=p.seed,
    )
    metrics = {
        "success": result.success,
        "path_length_rad": result.length,
        "raw_path_length_rad": path_length(JointSpace(2), result.raw_path)
        if result.success
        else np.inf,
        "collision_checks": result.collision_checks,
        "colliding_states_in_densified_path": result.colliding_states_in_densified_path,
        "planning_time_ms": result.planning_time_s * 1e3,
        "tree_vertices": len(result.tree[0]),
    }
    if not result.success:
        metrics["reason"] = result.reason
        return ScenarioResult(metrics, {}, {"path": []})
    dense = densify(JointSpace(2), result.path, 0.01)
    figures = {
        "C-space: obstacles, tree and path": _cspace_figure(checker, result),
        "Workspace: 10 poses along the path": _poses_figure(arm, dense),
    }
    if session.meshcat is not None:
        unwrapped = np.unwrap(dense, axis=0)
        times = np.linspace(0.0, 4.0, len(unwrapped))
        trajectory = PiecewisePolynomial.FirstOrderHold(times, unwrapped.T)
        builder = DiagramBuilder()
        source = builder.AddSystem(TrajectorySource(trajectory))
        painter = builder.AddSystem(MakeArmPainter(session.meshcat, arm))
        builder.Connect(source.get_output_port(), painter.get_input_port())
        paint_obstacles(session.meshcat, ARM_OBSTACLES)
        reach = sum(arm.link_lengths) + 0.2
        set_top_view(session.meshcat, -reach, reach, -reach, reach)
        diagram = builder.Build()
        session.simulate(diagram, diagram.CreateDefaultContext(), 4.0, label="replay", steps=10)
    return ScenarioResult(metrics, figures, {"path": result.path.tolist()})


def _cspace_figure(checker, result):
    image = checker.cspace_image(181)
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    ax.imshow(image, origin="lower", extent=(-np.pi, np.pi, -np.pi, np.pi), cmap="Greys", alpha=0.6)
    vertices, edges = result.tree
    for i, j in edges:
        a, b = vertices[i], vertices[j]
        if np.abs(b - a).max() < np.pi:  # skip edges drawn across the wrap
            ax.plot([a[0], b[0]], [a[1], b[1]], color="tab:blue", lw=0.5, alpha=0.6)
    dense = densify(JointSpace(2), result.path, 0.01)
    jumps = np.flatnonzero(np.abs(np.diff(dense, axis=0)).max(axis=1) > np.pi) + 1
    for piece in np.split(dense, jumps):
        ax.plot(piece[:, 0], piece[:, 1], color="tab:red", lw=2)
    ax.plot(*result.path[0], "go", ms=8, label="start")
    ax.plot(*result.path[-1], "r*", ms=12, label="goal")
    ax.set(xlabel="q1 [rad]", ylabel="q2 [rad]", title=f"{result.planner}: tree and path")
    ax.legend(loc="upper right")
    return fig


def _poses_figure(arm, dense):
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    for cx, cy, r in ARM_OBSTACLES:
        ax.add_patch(plt.Circle((cx, cy), r, color="0.5"))
    for k, q in enumerate(dense[np.linspace(0, len(dense) - 1, 10).astype(int)]):
        pts = arm.joint_positions(q)
        ax.plot(pts[:, 0], pts[:, 1], "-o", color=plt.cm.viridis(k / 9), ms=3)
    reach = sum(arm.link_lengths) + 0.1
    ax.set(xlim=(-reach, reach), ylim=(-reach, reach), xlabel="x [m]", ylabel="y [m]")
    ax.set_aspect("equal")
    ax.grid(True)
    return fig


# --- challenge ★ (2, 3): the car — Dubins, Reeds–Shepp, kinodynamic ---------------

CAR_OBSTACLES = dict(
    circles=[(5.0, 5.0, 1.5), (2.0, 7.0, 1.0)],
    polygons=[[(6.0, 1.0), (8.5, 1.0), (8.5, 3.5)]],
)


def _car(p):
    car = Ackermann(wheelbase=p.wheelbase, steering_max=np.deg2rad(p.steering_max_deg))
    checker = DiscChecker(p.car_radius, Obstacles(**CAR_OBSTACLES))
    start = np.array([p.start_x, p.start_y, p.start_theta])
    goal = np.array([p.goal_x, p.goal_y, p.goal_theta])
    return car, checker, start, goal


def _car_figure(title, poses, extra=None):
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    for cx, cy, r in CAR_OBSTACLES["circles"]:
        ax.add_patch(plt.Circle((cx, cy), r, color="0.5"))
    for polygon in CAR_OBSTACLES["polygons"]:
        ax.add_patch(plt.Polygon(polygon, color="0.5"))
    ax.plot(poses[:, 0], poses[:, 1], "-", lw=2, label="path")
    if extra is not None:
        ax.plot(extra[:, 0], extra[:, 1], "--", label="Drake replay")
    arrows = poses[np.linspace(0, len(poses) - 1, 12).astype(int)]
    ax.quiver(arrows[:, 0], arrows[:, 1], np.cos(arrows[:, 2]), np.sin(arrows[:, 2]), width=0.004)
    ax.set(xlim=(0, 10), ylim=(0, 10), xlabel="x [m]", ylabel="y [m]", title=title)
    ax.set_aspect("equal")
    ax.legend(loc="lower right")
    return fig


def _car_curve(p, session, reverse):
    car, checker, start, goal = _car(p)
    space = CarSpace((0.0, 0.0), (10.0, 10.0), radius=car.min_turning_radius, reverse=reverse)
    # RRT* needs symmetric distances: Reeds–Shepp has them, Dubins does not (plain RRT).
    result = plan(
        space,
        checker,
        start,
        goal,
        planner="rrtstar" if reverse else "rrt",
        max_time=p.max_time,
        max_checks=p.max_checks or None,
        seed=p.seed,
    )
    metrics = {
        "success": result.success,
        "path_length_m": result.length,
        "free_space_length_m": curve_length(
            start, goal, radius=car.min_turning_radius, reverse=reverse
        ),
        "min_turning_radius_m": car.min_turning_radius,
        "collision_checks": result.collision_checks,
        "colliding_states_in_densified_path": result.colliding_states_in_densified_path,
    }
    if not result.success:
        metrics["reason"] = result.reason
        return ScenarioResult(metrics, {}, {"path": []})
    dense = densify(space, result.path, 0.02)
    motion = np.diff(dense[:, :2], axis=0)
    forward = np.einsum(
        "ij,ij->i", motion, np.column_stack([np.cos(dense[:-1, 2]), np.sin(dense[:-1, 2])])
    )
    metrics["reverse_fraction"] = float(np.mean(forward < 0))
    name = "Reeds–Shepp" if reverse else "Dubins"
    if session.meshcat is not None:
        times = np.linspace(0.0, result.length / 0.5, len(dense))  # 0.5 m/s along the curve
        trajectory = PiecewisePolynomial.FirstOrderHold(
            times, np.column_stack([dense[:, :2], np.unwrap(dense[:, 2])]).T
        )
        replay_poses(
            session,
            trajectory,
            (0, 10, 0, 10),
            path_xy=dense[:, :2],
            radius=p.car_radius,
            obstacles=CAR_OBSTACLES["circles"],
        )
    return ScenarioResult(
        metrics,
        {f"{name} path": _car_figure(f"{name}, R = {car.min_turning_radius:.3f} m", dense)},
        {"path": dense[::5].tolist()},
    )


@register("car-dubins")
def car_dubins(p, session):
    return _car_curve(p, session, reverse=False)


@register("car-reeds-shepp")
def car_reeds_shepp(p, session):
    return _car_curve(p, session, reverse=True)


@register("car-kinodynamic")
def car_kinodynamic(p, session):
    car, checker, start, goal = _car(p)
    low, high = ackermann_limits(car, p.v_max, reverse=False)
    result = plan_kinodynamic(
        car,
        checker,
        start,
        goal,
        control_low=low,
        control_high=high,
        goal_tolerance=p.goal_tolerance,
        max_time=p.max_time,
        max_propagations=p.max_propagations or None,
        seed=p.seed,
    )
    if not result.success:
        return ScenarioResult(
            {
                "success": False,
                "replay_error_m": np.inf,
                "max_abs_steering_rad": np.nan,
                "colliding_states_in_replay": -1,
                "goal_error_m": np.inf,
                "reason": result.reason,
            },
            {},
            {"path": []},
        )
    t, replayed = replay(car, result, start, session=session)
    if session.meshcat is not None:
        trajectory = PiecewisePolynomial.FirstOrderHold(t, replayed.T)
        replay_poses(
            session,
            trajectory,
            (0, 10, 0, 10),
            path_xy=replayed[:, :2],
            radius=p.car_radius,
            obstacles=CAR_OBSTACLES["circles"],
        )
    breaks = np.concatenate([[0.0], np.cumsum(result.durations)])
    at_breaks = np.array([np.interp(breaks, t, replayed[:, i]) for i in range(2)]).T
    metrics = {
        "success": True,
        "replay_error_m": float(np.linalg.norm(at_breaks - result.states[:, :2], axis=1).max()),
        "max_abs_steering_rad": float(np.abs(result.controls[:, 1]).max()),
        "steering_limit_rad": car.steering_max,
        "max_speed_m_s": float(np.abs(result.controls[:, 0]).max()),
        "colliding_states_in_replay": int(np.count_nonzero(checker.collides(replayed))),
        "goal_error_m": float(np.linalg.norm(replayed[-1, :2] - goal[:2])),
        "duration_s": float(breaks[-1]),
        "controls": len(result.controls),
        "planning_time_s": result.planning_time_s,
    }
    return ScenarioResult(
        metrics,
        {
            "Kinodynamic plan and Drake replay": _car_figure(
                "Kinodynamic RRT", result.states, replayed
            )
        },
        {
            "path": result.states.tolist(),
            "controls": result.controls.tolist(),
            "durations": result.durations.tolist(),
        },
    )
