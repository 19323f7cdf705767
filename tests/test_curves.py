"""Dubins / Reeds–Shepp closed forms, car planning, kinodynamic plans re-simulated."""

import json

import numpy as np
import pytest

from modelfirst.diagrams.cli import main
from modelfirst.planners.collision import DiscChecker, Obstacles
from modelfirst.planners.curves import (
    CarSpace,
    ackermann_limits,
    curve_length,
    plan_kinodynamic,
    replay,
)
from modelfirst.planners.sampling import densify, plan
from modelfirst.systems.plants import Ackermann

R = 0.3 / np.tan(np.pi / 6)  # the course's car: L = 0.3 m, φ_max = 30°
# Budgets are counts (collision checks, propagations), deterministic for a seed and a call
# sequence; SAFETY_NET [s] is a wall-clock cap that only a hung planner reaches.
SAFETY_NET = 600.0
# Dubins RRT stops at its first solution (at most ~1.8k checks in 100 plans); Reeds–Shepp
# RRT* spends its budget (3k checks: 150 of 150 plans solved; 1k: 99 of 100).
CAR_CHECKS = {False: 20_000, True: 3_000}
# Control RRT stops at its first solution: 650–49k propagations in 40 plans of the car
# (median 7.7k), 2.8k–28k for the unicycle.
PROPAGATIONS = 200_000


def test_dubins_closed_forms():
    assert curve_length([0, 0, 0], [2.0, 0, 0], radius=R, reverse=False) == pytest.approx(2.0)
    # A U-turn to the left: a half circle of radius R.
    assert curve_length([0, 0, 0], [0, 2 * R, np.pi], radius=R, reverse=False) == pytest.approx(
        np.pi * R
    )
    # A quarter circle.
    assert curve_length([0, 0, 0], [R, R, np.pi / 2], radius=R, reverse=False) == pytest.approx(
        np.pi * R / 2
    )


def test_reeds_shepp_reverses_where_dubins_turns_around():
    back = [-1.0, 0.0, 0.0]
    assert curve_length([0, 0, 0], back, radius=R, reverse=True) == pytest.approx(1.0)
    assert curve_length([0, 0, 0], back, radius=R, reverse=False) > 1.0 + 2 * np.pi * R * 0.5


def test_curve_interpolation_respects_the_turning_radius():
    space = CarSpace((-10, -10), (10, 10), radius=R)
    dense = densify(space, np.array([[0.0, 0.0, 0.0], [0.0, 2 * R, np.pi]]), 0.005)
    heading = np.unwrap(dense[:, 2])
    arc = np.linalg.norm(np.diff(dense[:, :2], axis=0), axis=1)
    curvature = np.abs(np.diff(heading)) / np.maximum(arc, 1e-12)
    assert curvature.max() <= 1 / R * (1 + 1e-3)


@pytest.mark.parametrize("reverse", [False, True])
def test_car_paths_are_collision_free_and_no_shorter_than_free_space(reverse):
    checker = DiscChecker(0.2, Obstacles(circles=[(5.0, 5.0, 1.5)]))
    space = CarSpace((0, 0), (10, 10), radius=R, reverse=reverse)
    start, goal = np.array([1.0, 1.0, 0.0]), np.array([9.0, 9.0, np.pi / 2])
    result = plan(
        space,
        checker,
        start,
        goal,
        planner="rrtstar" if reverse else "rrt",
        max_checks=CAR_CHECKS[reverse],
        max_time=SAFETY_NET,
    )
    assert result.success and result.colliding_states_in_densified_path == 0
    assert not checker.collides(densify(space, result.path, 0.005)).any()
    assert result.length >= curve_length(start, goal, radius=R, reverse=reverse) - 1e-9


def test_kinodynamic_plan_obeys_the_car_limits_when_re_simulated(session):
    car = Ackermann()
    checker = DiscChecker(0.2, Obstacles(circles=[(3.0, 2.0, 0.6)]))
    low, high = ackermann_limits(car, 1.0, reverse=False)
    start, goal = np.array([1.0, 1.0, 0.0]), np.array([5.0, 3.0, np.pi / 2])
    result = plan_kinodynamic(
        car,
        checker,
        start,
        goal,
        control_low=low,
        control_high=high,
        goal_tolerance=0.5,
        max_propagations=PROPAGATIONS,
        max_time=SAFETY_NET,
        low=(0.0, 0.0),
        high=(6.0, 6.0),
    )
    assert result.success and 0 < result.propagations <= PROPAGATIONS
    assert np.all(result.controls >= low - 1e-12) and np.all(result.controls <= high + 1e-12)
    t, poses = replay(car, result, start, session=session)
    # RK4 planning vs Drake's error-controlled integrator: sub-millimetre agreement.
    breaks = np.concatenate([[0.0], np.cumsum(result.durations)])
    at_breaks = np.array([np.interp(breaks, t, poses[:, i]) for i in range(2)]).T
    assert np.linalg.norm(at_breaks - result.states[:, :2], axis=1).max() < 5e-3
    assert not checker.collides(poses).any()
    # The replayed path turns no tighter than the car can.
    heading = np.unwrap(poses[:, 2])
    arc = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
    moving = arc > 1e-4
    assert (
        np.abs(np.diff(heading))[moving] / arc[moving]
    ).max() <= 1 / car.min_turning_radius * 1.01


def test_car_scenarios_report_their_metrics(capsys):
    # A collision-check budget decides; the wall-clock cap is a safety net only.
    budget = ["--set", "max_checks=20000", "--set", "max_time=600"]
    assert main(["plan", "car-dubins", *budget, "--json"]) == 0
    out = json.loads(capsys.readouterr().out.splitlines()[0])
    m = out["metrics"]
    assert m["success"] and m["colliding_states_in_densified_path"] == 0
    assert m["min_turning_radius_m"] == pytest.approx(R)
    assert m["path_length_m"] >= m["free_space_length_m"]
    assert m["reverse_fraction"] == 0.0  # Dubins never reverses
    assert m["collision_checks"] <= 20000
    # RRT* uses its whole budget (on the clock before: 1 s here, 900k checks under 120 s).
    assert main(["plan", "car-reeds-shepp", *budget, "--json"]) == 0
    m = json.loads(capsys.readouterr().out.splitlines()[0])["metrics"]
    assert m["success"] and m["colliding_states_in_densified_path"] == 0
    assert 20000 <= m["collision_checks"] <= 25000  # the budget, checked between batches
    assert m["path_length_m"] >= m["free_space_length_m"]


def test_kinodynamic_unicycle_uses_its_own_limits(session):
    from modelfirst.systems.plants import Unicycle

    robot = Unicycle()
    checker = DiscChecker(0.15, Obstacles(circles=[(2.5, 2.5, 0.7)]))
    low, high = np.array([0.0, -1.5]), np.array([0.5, 1.5])  # v [m/s], ω [rad/s]
    result = plan_kinodynamic(
        robot,
        checker,
        [1.0, 1.0, 0.0],
        [4.0, 4.0, 0.0],
        control_low=low,
        control_high=high,
        goal_tolerance=0.5,
        max_propagations=PROPAGATIONS,
        max_time=SAFETY_NET,
        low=(0.0, 0.0),
        high=(5.0, 5.0),
    )
    assert result.success
    _, poses = replay(robot, result, [1.0, 1.0, 0.0], session=session)
    assert not checker.collides(poses).any()
    speed = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1) * 256  # 1/256 s log
    assert speed.max() <= 0.5 * (1 + 1e-3)
