"""The course's worlds, shared by the scenarios and the benchmarks: the 20×20 grid of
exercise 3 (its map and its timed path, the reference of ``robot-mpc``), the large
random map of ``grid-large`` and the two-link arm problem of challenge ★ (1)."""

from __future__ import annotations

import numpy as np

from modelfirst.diagrams.navigation import NavWorld
from modelfirst.planners.collision import ArmChecker, Obstacles
from modelfirst.planners.grid import OccupancyGrid, astar
from modelfirst.planners.smoothing import fillet, string_pull, time_parameterize
from modelfirst.systems.plants import PlanarArm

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


def grid20_map() -> OccupancyGrid:
    return OccupancyGrid.from_shapes(
        (2.0, 2.0), resolution=0.1, circles=GRID20_BLOCKS, polygons=GRID20_WALLS
    )


def grid20_trajectory(v_max=0.5, a_max=1.0, omega_max=2.0):
    """The exercise's timed path (x, y, θ)(t): the reference of ``robot-mpc``."""
    inflated = grid20_map().inflate(0.2)
    raw = astar(inflated, (0.25, 0.25), (1.75, 1.75))
    smooth = fillet(inflated, string_pull(inflated, raw.points), 0.3)
    return time_parameterize(smooth, v_max=v_max, a_max=a_max, omega_max=omega_max).trajectory


def large_map(obstacles: int, seed: int, start, goal, *, size=100.0, resolution=0.1):
    """The grid-large map: circles of radius 0.5–2.5 m, none within 3 m of start or goal."""
    rng = np.random.default_rng(seed)
    circles = random_circles(rng, obstacles, size, (0.5, 2.5))
    clear = np.ones(len(circles), bool)
    for point in (start, goal):
        clear &= np.hypot(circles[:, 0] - point[0], circles[:, 1] - point[1]) > circles[:, 2] + 3.0
    return OccupancyGrid.from_shapes((size, size), resolution=resolution, circles=circles[clear])


ARM_OBSTACLES = ((1.2, 0.6, 0.2), (-0.6, 1.0, 0.25), (0.2, -1.2, 0.3))


def arm_problem(p):
    arm = PlanarArm(link_lengths=(p.link1, p.link2))
    checker = ArmChecker(arm, Obstacles(circles=ARM_OBSTACLES), half_width=p.half_width)
    return arm, checker


def grid20_world(unknown=(), appear=(), *, at_origin: bool = False) -> NavWorld:
    """The exercise's map, start (0.25, 0.25, 0) and goal (1.75, 1.75) [m], with circles
    ``unknown`` to the planner appearing at ``appear`` [s]. ``at_origin``: everything
    shifted by −start, so the robot starts at (0, 0) (a rover's local frame begins where
    it was armed)."""
    shift = (-0.25, -0.25) if at_origin else (0.0, 0.0)
    grid = grid20_map()
    circles = np.array(GRID20_BLOCKS, float)
    circles[:, :2] += shift
    unknown = np.array(unknown, float).reshape(-1, 3)
    unknown[:, :2] += shift
    return NavWorld(
        OccupancyGrid(grid.occupied, grid.resolution, tuple(np.asarray(grid.origin) + shift)),
        Obstacles(circles=circles, polygons=[np.array(p) + shift for p in GRID20_WALLS]),
        (0.25 + shift[0], 0.25 + shift[1], 0.0),
        (1.75 + shift[0], 1.75 + shift[1]),
        unknown=unknown,
        appear=appear,
    )
