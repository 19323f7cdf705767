"""Grid planning: A* against a textbook Dijkstra (tests/oracles.py), inflation against
brute force, replanning against fresh A*, smoothing free and feasible, errors."""

import itertools

import numpy as np
import pytest
from oracles import grid_distance

from modelfirst.planners.grid import GridReplanner, OccupancyGrid, astar, astar_cells
from modelfirst.planners.smoothing import (
    feasibility,
    fillet,
    points_free,
    segment_free,
    string_pull,
    time_parameterize,
)


def random_grid(rng, size=40, density=0.3):
    occupied = rng.random((size, size)) < density
    occupied[0, 0] = occupied[-1, -1] = False
    return OccupancyGrid(occupied, 0.1)


@pytest.mark.parametrize("connectivity", [4, 8])
def test_astar_cost_equals_dijkstra_on_seeded_random_grids(rng, connectivity):
    outcomes = []  # reachable or not, by the oracle
    for _ in range(20):
        grid = random_grid(rng)
        result = astar_cells(grid, (0, 0), (39, 39), connectivity=connectivity)
        oracle = grid_distance(~grid.occupied, (0, 0), (39, 39), diagonal=connectivity == 8)
        outcomes.append(np.isfinite(oracle))
        if np.isinf(oracle):
            assert not result.success and result.reason == "goal unreachable"
            continue
        assert result.success
        assert result.cost == pytest.approx(oracle * 0.1, rel=1e-12)
        # The path is connected, free, without corner cutting, and costs what it says.
        steps = np.diff(result.cells, axis=0)
        assert np.abs(steps).max() == 1 and (
            connectivity == 8 or np.abs(steps).sum(axis=1).max() == 1
        )
        assert not grid.occupied[result.cells[:, 0], result.cells[:, 1]].any()
        for (i, j), (di, dj) in zip(result.cells[:-1], steps, strict=True):
            if di and dj:
                assert not grid.occupied[i, j + dj] and not grid.occupied[i + di, j]
        length = np.where(np.abs(steps).sum(axis=1) == 2, np.sqrt(2), 1.0).sum() * 0.1
        assert length == pytest.approx(result.cost)
    # Density 0.3 sits near the percolation threshold: both branches are compared with the
    # oracle on several grids (9 reachable of 20 with this seed).
    assert 5 <= sum(outcomes) <= 15


def test_inflation_matches_a_brute_force_distance_check(rng):
    grid = random_grid(rng, size=30, density=0.05)
    radius = 0.25
    inflated = grid.inflate(radius)
    centres = grid.cell_centres().reshape(-1, 2)
    obstacles = centres[grid.occupied.ravel()]
    distances = np.linalg.norm(centres[:, None, :] - obstacles[None, :, :], axis=-1).min(axis=1)
    np.testing.assert_array_equal(inflated.occupied.ravel(), distances <= radius + 1e-12)


def test_course_inflation_is_two_cells():
    grid = OccupancyGrid(np.pad(np.ones((1, 1), bool), 5), 0.1)
    inflated = grid.inflate(0.15 + 0.05)
    assert inflated.occupied[5, 3] and inflated.occupied[5, 7] and not inflated.occupied[5, 2]
    assert inflated.occupied.sum() == 13  # the cells of a radius-2 disk


def test_replanning_equals_fresh_astar(rng):
    grid = random_grid(rng, size=30, density=0.2)
    planner = GridReplanner(grid, (0.05, 0.05), (2.95, 2.95))
    solved = 0
    for _ in range(15):
        cells = rng.integers(0, 30, size=(5, 2))
        cells = cells[~((cells == 0).all(axis=1) | (cells == 29).all(axis=1))]
        updated = planner.update(cells, rng.random(len(cells)) < 0.7)
        fresh = astar_cells(planner.grid, (0, 0), (29, 29))
        assert updated.success == fresh.success
        if fresh.success:
            solved += 1
            assert updated.cost == pytest.approx(fresh.cost, rel=1e-12)
    assert solved >= 10  # the costs were compared on most updates (15 of 15 with this seed)
    assert planner.searches < 16  # some updates left the plan optimal without a search


def test_replanning_from_where_the_robot_is_equals_a_fresh_search(rng):
    grid = OccupancyGrid(np.zeros((30, 30), bool), 0.1)
    planner = GridReplanner(grid, (0.05, 0.05), (2.95, 2.95))
    searches = planner.searches
    # Same cell: nothing changed, the plan stands.
    planner.update(np.zeros((0, 2), int), False, start=(0.09, 0.01))
    assert planner.searches == searches
    for k in range(1, 8):
        start = (0.3 * k + 0.05, 0.2 * k + 0.05)
        cells = rng.integers(0, 30, size=(6, 2))
        cells = cells[~(cells == 29).all(axis=1)]
        cells = cells[~np.all(cells == planner.grid.world_to_cell(start), axis=1)]
        updated = planner.update(cells, True, start=start)
        fresh = astar(planner.grid, start, (2.95, 2.95))
        assert updated.success == fresh.success
        assert updated.cost == pytest.approx(fresh.cost, rel=1e-12)
        assert tuple(updated.cells[0]) == planner.grid.world_to_cell(start)


def test_no_path_is_a_result_and_bad_endpoints_are_errors():
    occupied = np.zeros((10, 10), bool)
    occupied[:, 5] = True
    grid = OccupancyGrid(occupied, 0.1)
    result = astar(grid, (0.05, 0.05), (0.95, 0.95))
    assert not result.success and result.reason == "goal unreachable" and result.cost == np.inf
    with pytest.raises(ValueError, match=r"start \(0.55, 0.05\) is in collision"):
        astar(grid, (0.55, 0.05), (0.95, 0.95))
    with pytest.raises(
        ValueError, match=r"goal \(1.5, 0.5\) is outside the map; expected x in \[0, 1\)"
    ):
        astar(grid, (0.05, 0.05), (1.5, 0.5))
    with pytest.raises(ValueError, match="connectivity must be 4 or 8"):
        astar(grid, (0.05, 0.05), (0.95, 0.95), connectivity=6)


def test_string_pulling_and_arcs_stay_free_and_feasible(rng):
    checked = 0
    for _ in range(10):
        grid = OccupancyGrid.from_shapes(
            (3.0, 3.0),
            resolution=0.05,
            circles=np.column_stack([rng.uniform(0.5, 2.5, (6, 2)), rng.uniform(0.1, 0.3, 6)]),
        ).inflate(0.1)
        if grid.occupied[1, 1] or grid.occupied[-2, -2]:
            continue
        raw = astar(grid, (0.075, 0.075), (2.925, 2.925))
        if not raw.success:
            continue
        checked += 1
        pulled = string_pull(grid, raw.points)
        assert len(pulled) <= len(raw.points)
        assert all(segment_free(grid, a, b) for a, b in itertools.pairwise(pulled))
        path = fillet(grid, pulled, 0.4)
        samples, _, curvature, _ = path.sample(0.005)
        assert points_free(grid, samples)
        assert path.length <= raw.cost + 1e-9  # shortcuts and arcs only shorten
        np.testing.assert_allclose(samples[0], pulled[0])
        np.testing.assert_allclose(samples[-1], pulled[-1], atol=1e-9)
        assert (
            np.all(np.abs(curvature) <= 1 / path.min_radius + 1e-9) if path.min_radius > 0 else True
        )
        timed = time_parameterize(path, v_max=0.5, a_max=1.0, omega_max=2.0)
        t = np.linspace(0, timed.duration, 2000)
        xy = timed.trajectory.vector_values(t)[:2].T
        speed = np.linalg.norm(np.diff(xy, axis=0), axis=1) / np.diff(t)
        assert speed.max() <= 0.5 + 1e-6
        np.testing.assert_allclose(xy[-1], pulled[-1], atol=1e-9)
    assert checked >= 8  # maps skipped (blocked corner, no path) are few (0 of 10 here)


def test_straight_line_timing_is_the_trapezoid():
    from modelfirst.planners.profiles import TrapezoidalProfile

    grid = OccupancyGrid(np.zeros((10, 40), bool), 0.1)
    path = fillet(grid, [[0.05, 0.5], [3.05, 0.5]], 0.3)
    timed = time_parameterize(path, v_max=0.5, a_max=1.0, omega_max=2.0, step=0.001)
    # The sampled forward-backward pass converges to the exact profile as the step shrinks.
    assert timed.duration == pytest.approx(TrapezoidalProfile(3.0, 0.5, 1.0).duration, rel=1e-3)


def test_feasibility_of_a_square_corner():
    grid = OccupancyGrid(np.zeros((40, 40), bool), 0.1)
    path = fillet(grid, [[0.5, 0.5], [3.5, 0.5], [3.5, 3.5]], 0.5)
    assert path.min_radius == pytest.approx(0.5)
    check = feasibility(path, v_max=1.0, omega_max=1.0, car_min_radius=0.52)
    assert check.unicycle_arc_speed_limit_m_s == pytest.approx(0.5)  # ω_max · R
    assert not check.car_feasible
    assert feasibility(path, v_max=1.0, omega_max=1.0, car_min_radius=0.4).car_feasible
    spot = fillet(grid, [[0.5, 0.5], [3.5, 0.5], [3.5, 3.5]], 0.0)
    assert spot.turns_in_place and spot.min_radius == 0.0
    timed = time_parameterize(spot, v_max=1.0, a_max=1.0, omega_max=1.0)
    assert timed.duration > 2 * TrapezoidalDuration(3.0) + np.pi / 2 - 1e-2


def TrapezoidalDuration(distance):
    from modelfirst.planners.profiles import TrapezoidalProfile

    return TrapezoidalProfile(distance, 1.0, 1.0).duration


def test_grid_from_image(tmp_path):
    import matplotlib.image

    picture = np.ones((4, 6, 3))
    picture[0, 5] = 0.0  # top-right pixel black
    path = tmp_path / "map.png"
    matplotlib.image.imsave(path, picture)
    grid = OccupancyGrid.from_image(path, resolution=0.5)
    assert grid.shape == (4, 6)
    assert grid.occupied[3, 5] and grid.occupied.sum() == 1  # top row of the image is max y


def test_plan_grid_20_course_exercise(capsys):
    import json

    from modelfirst.diagrams.cli import main

    assert main(["plan", "grid-20", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    m = out["metrics"]
    assert m["inflation_cells"] == pytest.approx(2.0)
    assert m["expansions"] < 400  # at most the 400 cells
    assert m["smoothed_path_free"] and m["unicycle_feasible"]
    assert m["smoothed_length_m"] <= m["path_cost_m"]
    path = np.array(out["path"])
    np.testing.assert_allclose(path[0], [0.25, 0.25])
    np.testing.assert_allclose(path[-1], [1.75, 1.75], atol=1e-9)
    assert main(["plan", "motor-p"]) == 2
    err = capsys.readouterr().err
    assert "is not a plan scenario; valid: arm-rrt," in err and "grid-20, grid-large" in err
