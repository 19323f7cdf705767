"""Planning scenarios: the course's exercise 3 (20×20 grid) and a large map."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import MatrixGain, TrajectorySource

from diagrams.registry import ScenarioResult, register
from planners.grid import OccupancyGrid, astar
from planners.smoothing import feasibility, fillet, points_free, string_pull, time_parameterize
from systems.visualizers import MakeMobileBasePainter, paint_path, set_top_view

# The exercise's map: 2 m × 2 m, two walls and a block (x, y corners in metres).
GRID20_WALLS = (
    [(0.5, 0.0), (0.7, 0.0), (0.7, 1.2), (0.5, 1.2)],
    [(1.2, 0.8), (1.4, 0.8), (1.4, 2.0), (1.2, 2.0)],
)
GRID20_BLOCKS = ((1.0, 0.25, 0.08),)


def random_circles(rng, count, size, radius_range):
    """``count`` circles (x, y, r) uniformly on a ``size`` × ``size`` [m] square."""
    return np.column_stack(
        [
            rng.uniform(0, size, count),
            rng.uniform(0, size, count),
            rng.uniform(*radius_range, count),
        ]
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
    set_top_view(
        session.meshcat,
        grid.origin[0],
        grid.origin[0] + cols * grid.resolution,
        grid.origin[1],
        grid.origin[1] + rows * grid.resolution,
    )
    paint_path(session.meshcat, samples)
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(timed.trajectory))
    painter = builder.AddSystem(MakeMobileBasePainter(session.meshcat, radius=0.15))
    pose = builder.AddSystem(MatrixGain(np.eye(3)))
    builder.Connect(source.get_output_port(), pose.get_input_port())
    builder.Connect(pose.get_output_port(), painter.get_input_port())
    diagram = builder.Build()
    session.simulate(
        diagram, diagram.CreateDefaultContext(), timed.duration, label="replay", steps=10
    )


PLAN_PARAMETERS = dict(
    connectivity=8,
    corner_radius=0.3,
    v_max=0.5,
    a_max=1.0,
    omega_max=2.0,
    car_min_radius=0.3 / np.tan(np.pi / 6),
)


@register(
    "grid-20",
    description=(
        "Course exercise 3: 20×20 grid of 10 cm cells, robot radius 15 cm + 5 cm margin "
        "(2-cell inflation), A* 8-connected with the octile heuristic, string pulling, "
        "arcs, feasibility for a unicycle and a car, timed trajectory."
    ),
    metrics=("path_cost_m", "expansions", "inflation_cells", "smoothed_length_m", "duration_s"),
    kind="plan",
    robot_radius=0.15,
    margin=0.05,
    start_x=0.25,
    start_y=0.25,
    goal_x=1.75,
    goal_y=1.75,
    **PLAN_PARAMETERS,
)
def grid_20(p, session):
    grid = OccupancyGrid.from_shapes(
        (2.0, 2.0), resolution=0.1, circles=GRID20_BLOCKS, polygons=GRID20_WALLS
    )
    return plan_on_grid(grid, p, session)


@register(
    "grid-large",
    description=(
        "A 1000×1000 map (100 m at 10 cm) of seeded random circular obstacles: the same "
        "pipeline at scale (see `modelfirst bench planners` for A* against scipy)."
    ),
    metrics=("path_cost_m", "expansions", "inflation_cells", "smoothed_length_m", "duration_s"),
    kind="plan",
    obstacles=400,
    seed=0,
    robot_radius=0.25,
    margin=0.05,
    start_x=1.0,
    start_y=1.0,
    goal_x=99.0,
    goal_y=99.0,
    **PLAN_PARAMETERS,
)
def grid_large(p, session):
    return plan_on_grid(
        large_map(p.obstacles, p.seed, (p.start_x, p.start_y), (p.goal_x, p.goal_y)), p, session
    )


def large_map(obstacles: int, seed: int, start, goal, *, size=100.0, resolution=0.1):
    """The grid-large map: circles of radius 0.5–2.5 m, none within 3 m of start or goal."""
    rng = np.random.default_rng(seed)
    circles = random_circles(rng, obstacles, size, (0.5, 2.5))
    clear = np.ones(len(circles), bool)
    for point in (start, goal):
        clear &= np.hypot(circles[:, 0] - point[0], circles[:, 1] - point[1]) > circles[:, 2] + 3.0
    return OccupancyGrid.from_shapes((size, size), resolution=resolution, circles=circles[clear])
