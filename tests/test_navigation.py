"""The navigation stack end to end: every nav scenario's metrics rechecked from its own
logged arrays and obstacles with shapely (an independent geometry), the replanner, the
clearance measure and the early stop at the goal."""

import json

import numpy as np
import pytest
import shapely
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Integrator

from modelfirst.diagrams.cli import main
from modelfirst.diagrams.navigation import NavWorld, clearances, collisions, longest_stall
from modelfirst.diagrams.registry import get_scenario
from modelfirst.diagrams.worlds import grid20_map
from modelfirst.systems.safety import Obstacles


def shapely_clearance(world: dict, t, xy, radius):
    """Clearance of the robot disc from the scenario's own JSON world, with shapely."""
    points = shapely.points(xy)
    static = [shapely.Polygon(p) for p in world["polygons"]]
    static += [shapely.Point(c[:2]).buffer(c[2], quad_segs=1024) for c in world["circles"]]
    static += [shapely.LineString(s) for s in world["segments"]]
    best = np.full(len(xy), np.inf)
    for shape in static:
        if shape.geom_type == "Polygon":  # signed: negative depth inside
            inside = shapely.contains(shape, points)
            d = shapely.distance(shape.boundary, points)
            best = np.minimum(best, np.where(inside, -d, d))
        else:
            best = np.minimum(best, shapely.distance(shape, points))
    for (x, y, r), (vx, vy), t0 in zip(
        world["dynamic_circles"],
        world["dynamic_velocities"],
        world["dynamic_appear_s"],
        strict=True,
    ):
        d = np.hypot(xy[:, 0] - x - vx * t, xy[:, 1] - y - vy * t) - r
        best = np.minimum(best, np.where(t >= t0, d, np.inf))
    return best - radius


@pytest.fixture(scope="module")
def nav_grid_20(tmp_path_factory):
    out = tmp_path_factory.mktemp("nav")
    assert main(["run", "nav-grid-20", "--out", str(out)]) == 0
    return json.loads((out / "result.json").read_text()), np.load(out / "arrays.npz")


def test_exercise_3_reaches_the_goal_without_touching_anything(nav_grid_20):
    result, arrays = nav_grid_20
    m = result["metrics"]
    assert m["goal_reached"] and m["collisions"] == 0
    assert np.hypot(*(arrays["pose"][-1, :2] - [1.75, 1.75])) <= 0.1
    clearance = shapely_clearance(
        result["world"], arrays["t"], arrays["pose"][:, :2], result["robot_radius_m"]
    )
    # The scenario's clearance is the exact one (1024 segments per quarter circle: 1e-7 m).
    np.testing.assert_allclose(arrays["clearance"], clearance, atol=1e-6)
    assert m["min_clearance_m"] == pytest.approx(clearance.min(), abs=1e-6)
    assert clearance.min() > 0.0
    # Pure pursuit at L_d = 0.3 m keeps within a few cm of the filleted plan, and the
    # filter acted (the plan's corners come closer than its look-ahead point allows).
    assert m["max_cross_track_error_m"] < 0.06
    assert 0.0 < m["filter_active_fraction"] < 0.3
    assert m["duration_s"] == pytest.approx(arrays["t"][-1], abs=0.6)  # stopped at the goal
    assert m["stalled_s"] < 0.5  # never held still for long by a safety layer


def test_the_wheels_follow_the_stack_and_the_limits_hold(nav_grid_20):
    result, arrays = nav_grid_20
    command = arrays["command"]
    # The velocity smoother's limits (1 m/s², 4 rad/s², |v| ≤ v_max) on what the wheels get.
    dt = np.diff(arrays["t"])
    assert np.abs(command[:, 0]).max() <= result["parameters"]["v_max"] + 1e-12
    assert np.all(np.abs(np.diff(command[:, 0])) <= 1.0 * dt + 1e-9)


def test_replanning_around_obstacles_the_map_lacks():
    _, result = get_scenario("nav-replan").run()
    m = result.metrics
    assert m["goal_reached"] and m["collisions"] == 0 and m["replans"] == 2
    clearance = shapely_clearance(
        result.data["world"], result.arrays["t"], result.arrays["pose"][:, :2], 0.15
    )
    assert clearance.min() > 0.0
    # Every published path is saved with its time; the last one is the final path.
    paths, times = result.arrays["paths"], result.arrays["path_times"]
    assert times[0] == 0.0 and len(times) == m["replans"] + 1 and np.all(np.diff(times) > 0)
    np.testing.assert_array_equal(
        paths[paths[:, 0] == len(times) - 1, 1:], result.arrays["final_path"]
    )
    # The last path avoids both unknown circles by the inflation radius (cells: 1/2 cell).
    final = result.arrays["final_path"]
    for x, y, r in result.data["world"]["dynamic_circles"]:
        assert np.hypot(final[:, 0] - x, final[:, 1] - y).min() >= r + 0.2 - 0.05


def test_pure_pursuit_on_the_car_respects_the_steering_limit():
    _, result = get_scenario("ackermann-pursuit").run()
    m = result.metrics
    assert m["goal_reached"]
    assert m["max_abs_steering_rad"] <= m["steering_max_rad"] + 1e-12
    assert m["cusps"] == 1 and m["direction_changes"] == 1  # the reverse leg, in reverse
    assert m["max_cross_track_error_m"] < 0.05
    assert m["final_position_error_m"] <= 0.05  # PurePursuitConfig.xy_goal_tolerance


def test_dwa_through_the_corridor():
    _, result = get_scenario("dwa-corridor").run()
    m = result.metrics
    assert m["goal_reached"] and m["collisions"] == 0
    clearance = shapely_clearance(
        result.data["world"], result.arrays["t"], result.arrays["pose"][:, :2], 0.15
    )
    assert clearance.min() > 0.0
    assert m["switches"] <= 3  # hysteresis: no chattering between near-equal candidates


def test_clearance_and_collisions_against_shapely():
    world = NavWorld(
        grid20_map(),
        Obstacles(circles=[(1.0, 1.0, 0.2)], polygons=[[(0, 0), (0.5, 0), (0.5, 0.5)]]),
        (0.0, 0.0, 0.0),
        (1.0, 1.0),
        unknown=[(1.5, 0.5, 0.1)],
        appear=[2.0],
        moving=[(0.0, 1.5, 0.1)],
        velocities=[(0.5, 0.0)],
    )
    rng = np.random.default_rng(7)
    t, xy = np.sort(rng.uniform(0, 4, 400)), rng.uniform(0, 2, (400, 2))
    ours = clearances(world, t, xy, 0.1)
    oracle = shapely_clearance(world.as_json(), t, xy, 0.1)
    np.testing.assert_allclose(ours, oracle, atol=1e-6)
    assert collisions([1.0, -1.0, -1.0, 0.5, -0.1, 0.2]) == 2
    assert collisions([-1.0, 1.0]) == 1


def test_a_stall_is_the_longest_run_of_asked_but_not_given_speed():
    t = np.arange(10) * 0.5
    nominal = np.array([0.3] * 8 + [0.0, 0.3])
    given = np.array([0.3, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    # Stalls on [0.5, 1.5) and [2.0, 4.0) (asked 0 at 4.0 s), and from 4.5 s to the end.
    assert longest_stall(t, nominal, given) == pytest.approx(2.0)
    assert longest_stall(t, nominal, nominal) == 0.0


def test_a_simulation_stops_where_until_says():
    from modelfirst.systems.simulation import Session

    builder = DiagramBuilder()
    clock = builder.AddSystem(Integrator(1))
    one = builder.AddSystem(ConstantVectorSource([1.0]))
    builder.Connect(one.get_output_port(), clock.get_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    state = clock.GetMyContextFromRoot(context)
    Session().quiet().simulate(
        diagram, context, 10.0, steps=20, until=lambda _: clock.get_output_port().Eval(state)[0] > 3
    )
    assert context.get_time() == pytest.approx(3.5)  # the first chunk end past 3 s


def test_rover_nav_on_the_plant_is_the_exercise_in_the_rovers_frame():
    _, result = get_scenario("rover-nav").run()
    m = result.metrics
    assert m["goal_reached"] and m["collisions"] == 0
    np.testing.assert_allclose(result.arrays["pose"][0], [0.0, 0.0, 0.0])
    assert result.data["world"]["goal"] == [1.5, 1.5]
    clearance = shapely_clearance(
        result.data["world"], result.arrays["t"], result.arrays["pose"][:, :2], 0.15
    )
    assert clearance.min() > 0.0


@pytest.mark.realtime
@pytest.mark.timeout(150)
def test_rover_nav_through_the_bridge_on_the_simulated_board(tmp_path, capsys):
    out = tmp_path / "session"
    assert main(["hw", "rover-nav", "--json", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    m = report["metrics"]
    # The board's own physics (its rover model) closes the loop: the stack still reaches
    # the goal without touching an obstacle, from the pose the board reports.
    assert report["simulated_board"] and m["goal_reached"] and m["collisions"] == 0
    assert m["link_losses"] == 0 and report["stop_confirmed"]
    arrays = np.load(out / "arrays.npz")
    world = json.loads((out / "result.json").read_text())["world"]
    assert shapely_clearance(world, arrays["t"], arrays["pose"][:, :2], 0.15).min() > 0.0
