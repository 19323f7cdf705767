"""Obstacle geometry of the safety blocks against shapely (an independent oracle) and
finite differences."""

import numpy as np
import pytest
import shapely
from pydrake.systems.analysis import Simulator

from modelfirst.systems.safety import (
    MOVING_SIZE,
    GridDistance,
    MovingObstacleSource,
    Obstacles,
    moving_circles,
    signed_distances,
)

RNG = np.random.default_rng(20261215)
# A concave polygon (an L), a triangle, circles (one of radius 0: a point) and segments.
L_SHAPE = [(0.0, 0.0), (2.0, 0.0), (2.0, 0.5), (0.5, 0.5), (0.5, 2.0), (0.0, 2.0)]
TRIANGLE = [(3.0, 3.0), (4.0, 3.2), (3.3, 4.0)]
OBSTACLES = Obstacles(
    circles=[(-1.0, 3.0, 0.4), (2.5, -1.0, 0.0)],
    polygons=(L_SHAPE, TRIANGLE),
    segments=[((-2.0, -2.0), (0.0, -1.5)), ((4.0, 0.0), (4.0, 0.0))],
)


def _shapely_shapes(obstacles):
    shapes = [
        shapely.Point(c[:2]).buffer(c[2], quad_segs=4096) if c[2] > 0 else shapely.Point(c[:2])
        for c in obstacles.circles
    ]
    shapes += [shapely.Polygon(p) for p in obstacles.polygons]
    shapes += [
        shapely.LineString(s) if np.any(s[0] != s[1]) else shapely.Point(s[0])
        for s in obstacles.segments
    ]
    return shapes


def test_signed_distances_match_shapely_inside_and_out():
    points = RNG.uniform(-3.0, 5.0, (2000, 2))
    d, grad = signed_distances(points, OBSTACLES)
    assert d.shape == (2000, OBSTACLES.count) and grad.shape == (2000, OBSTACLES.count, 2)
    for k, shape in enumerate(_shapely_shapes(OBSTACLES)):
        boundary = shape.boundary if shape.geom_type == "Polygon" else shape
        expected = shapely.distance(shapely.points(points), boundary)
        inside = shapely.contains(shape, shapely.points(points)) & (shape.geom_type == "Polygon")
        expected = np.where(inside, -expected, expected)
        # Circles are polygons of 4096 segments per quarter in shapely: 1e-6 m.
        np.testing.assert_allclose(d[:, k], expected, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(grad, axis=-1), 1.0, atol=1e-12)


def test_gradients_are_those_of_the_distance():
    points = RNG.uniform(-3.0, 5.0, (500, 2))
    d, grad = signed_distances(points, OBSTACLES)
    h = 1e-7
    for axis in range(2):
        step = np.zeros(2)
        step[axis] = h
        numeric = (signed_distances(points + step, OBSTACLES)[0] - d) / h
        smooth = np.abs(numeric - grad[..., axis]) < 1e-4
        # Wrong only where a finite difference crosses a kink (the medial axis): rare.
        assert smooth.mean() > 0.995


def test_no_obstacles_gives_empty_columns():
    d, grad = signed_distances(np.zeros((3, 2)), Obstacles())
    assert d.shape == (3, 0) and grad.shape == (3, 0, 2)


def test_grid_distance_is_the_exact_distance_to_the_cells_at_cell_centres():
    occupied = np.zeros((30, 40), bool)
    occupied[10:14, 5:30] = True  # a wall
    occupied[20:27, 20:23] = True  # a block
    resolution, origin = 0.05, np.array([1.0, -2.0])
    field = GridDistance(occupied, resolution, origin)
    cells = [
        shapely.box(*(np.tile(origin, 2) + resolution * np.array([j, i, j + 1, i + 1])))
        for i, j in zip(*np.nonzero(occupied), strict=True)
    ]
    union = shapely.union_all(cells)
    rows, cols = np.mgrid[0:30, 0:40]
    centres = origin + resolution * (np.column_stack([cols.ravel(), rows.ravel()]) + 0.5)
    d, _ = field(centres)
    exact = shapely.distance(shapely.points(centres), union.boundary)
    exact = np.where(occupied.ravel(), -exact, exact)
    # The transform measures centre to centre: exact along an axis, at most half a
    # cell's diagonal minus half a cell off (0.207 res) near a corner.
    assert np.max(np.abs(d - exact)) <= (np.sqrt(2) - 1) / 2 * resolution + 1e-12
    axis_aligned = np.abs(d - exact) < 1e-12
    assert axis_aligned.mean() > 0.5
    assert np.all(np.sign(d) == np.where(occupied.ravel(), -1, 1))


def test_grid_distance_gradient_and_edge_cases():
    occupied = np.zeros((10, 10), bool)
    occupied[:, 5:] = True
    field = GridDistance(occupied, 0.1)
    d, grad = field([[0.25, 0.5], [0.7, 0.5], [0.5, 0.5]])
    np.testing.assert_allclose(d, [0.25, -0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(grad, [[-1.0, 0.0]] * 3, atol=1e-12)
    assert np.all(GridDistance(np.zeros((3, 3), bool), 0.1)([[0.1, 0.1]])[0] == np.inf)
    assert np.all(GridDistance(np.ones((3, 3), bool), 0.1)([[0.1, 0.1]])[0] == -np.inf)
    with pytest.raises(ValueError, match="bool"):
        GridDistance(np.zeros((3, 3)), 0.1)
    with pytest.raises(ValueError, match="resolution"):
        GridDistance(occupied, 0.0)


def test_moving_obstacles_travel_and_appear_on_time():
    source = MovingObstacleSource(
        [(0.0, 0.0, 0.2), (1.0, 1.0, 0.1)], [(1.0, 0.0), (0.0, -0.5)], appear=[0.0, 2.0]
    )
    simulator = Simulator(source)
    simulator.AdvanceTo(1.5)
    value = source.get_output_port().Eval(simulator.get_context())
    assert value.size == 2 * MOVING_SIZE
    circles, velocities = moving_circles(value)
    np.testing.assert_allclose(circles, [[1.5, 0.0, 0.2]])
    np.testing.assert_allclose(velocities, [[1.0, 0.0]])
    circles, _ = moving_circles(source.at(3.0).ravel())
    np.testing.assert_allclose(circles, [[3.0, 0.0, 0.2], [1.0, -0.5, 0.1]])
    with pytest.raises(ValueError, match="vanish"):
        MovingObstacleSource([(0, 0, 1)], appear=[2.0], vanish=[1.0])
    with pytest.raises(ValueError, match="finite"):
        Obstacles(circles=[(np.nan, 0, 1)])
