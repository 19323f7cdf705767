"""Collision checks against brute force, exact motion validation, OMPL planners:
collision-free densified paths, wrap-around, reproducibility, errors."""

import itertools
import json
import subprocess
import sys

import numpy as np
import pytest

from modelfirst.planners.collision import ArmChecker, DiscChecker, Obstacles
from modelfirst.planners.sampling import PLANNERS, BoxSpace, JointSpace, SE2Space, densify, plan
from modelfirst.systems.plants import PlanarArm

ARM = PlanarArm(link_lengths=(1.0, 0.8))
OBSTACLES = Obstacles(
    circles=[(1.2, 0.6, 0.2), (-0.6, 1.0, 0.25)],
    polygons=[[(0.0, -1.5), (0.5, -1.5), (0.5, -1.0), (0.0, -1.0)]],
    segments=[[(-1.5, -0.5), (-1.0, -1.0)]],
)


def brute_force_arm_collides(q, half_width):
    """Dense points on each link against every obstacle (an independent oracle)."""
    points = ARM.joint_positions(q)
    samples = np.vstack(
        [a + np.linspace(0, 1, 400)[:, None] * (b - a) for a, b in itertools.pairwise(points)]
    )
    for cx, cy, r in OBSTACLES.circles:
        if (np.hypot(samples[:, 0] - cx, samples[:, 1] - cy) < r + half_width).any():
            return True
    from matplotlib.path import Path

    for polygon in OBSTACLES.polygons:
        if Path(polygon).contains_points(samples).any():
            return True
        edges = np.stack([polygon, np.roll(polygon, -1, axis=0)], axis=1)
        for a, b in edges:
            if _distance_to_segment(samples, a, b).min() < half_width:
                return True
    for a, b in OBSTACLES.segments:
        if _distance_to_segment(samples, a, b).min() < half_width:
            return True
    return False


def _distance_to_segment(points, a, b):
    t = np.clip(((points - a) @ (b - a)) / ((b - a) @ (b - a)), 0, 1)
    return np.linalg.norm(points - (a + t[:, None] * (b - a)), axis=1)


def test_arm_check_agrees_with_brute_force(rng):
    checker = ArmChecker(ARM, OBSTACLES, half_width=0.03, fold_limit=np.pi)
    qs = rng.uniform(-np.pi, np.pi, (300, 2))
    ours = checker.collides(qs)
    clearance = np.array([checker.clearance(q) for q in qs])
    # The brute-force samples are 2–5 mm apart: grazing cases (|clearance| < 5 mm) are
    # left out, and there must be few of them.
    clear = np.abs(clearance) >= 5e-3
    assert clear.sum() >= 280
    for q, hit in zip(qs[clear], ours[clear], strict=True):
        assert hit == brute_force_arm_collides(q, 0.03), q
    assert 0.1 < ours[clear].mean() < 0.9  # both outcomes are compared


def test_motion_check_never_misses_a_collision_found_by_dense_sampling(rng):
    checker = ArmChecker(ARM, OBSTACLES, half_width=0.03)
    free = 0
    for k in range(400):  # long motions, then short ones (most long motions collide)
        a = rng.uniform(-np.pi, np.pi, 2)
        b = rng.uniform(-np.pi, np.pi, 2) if k < 200 else a + rng.uniform(-0.5, 0.5, 2)
        if checker.motion_free(a, b):
            free += 1
            dense = checker.interpolate(a, b, 1e-3)
            assert not checker.collides(dense).any()
    assert free >= 80  # enough free motions were checked against the dense oracle


def test_disc_motion_is_a_swept_capsule():
    checker = DiscChecker(0.2, Obstacles(segments=[[(1.0, -1.0), (1.0, 1.0)]]))
    # A thin wall: both ends are free, the straight motion crosses it.
    assert not checker.collides([0.0, 0.0]) and not checker.collides([2.0, 0.0])
    assert not checker.motion_free([0.0, 0.0], [2.0, 0.0])
    assert checker.motion_free([0.0, 1.5], [2.0, 1.5])
    # A point robot (radius 0) crossing a segment or a polygon edge collides too.
    point = DiscChecker(0.0, Obstacles(segments=[((0.0, 1.0), (1.0, 0.0))]))
    assert not point.motion_free([0.0, 0.0], [1.0, 1.0])
    assert point.motion_free([0.0, 0.0], [0.4, 0.4])


def test_fold_limit_is_a_self_collision():
    checker = ArmChecker(ARM, Obstacles(), fold_limit=2.8)
    assert checker.collides([0.0, 2.9]) and not checker.collides(
        [3.0, 0.0]
    )  # the base turns freely
    assert not checker.motion_free([0.0, 2.5], [0.0, -2.5])  # the short way round folds
    assert checker.motion_free([0.0, 2.5], [0.0, 0.0])


# Budgets are collision checks (deterministic for a seed and a call sequence), never the
# clock: SAFETY_NET [s] is a wall-clock cap that only a hung planner reaches. RRT,
# RRT-Connect and PRM stop at their first solution; on the arm that took at most ~13k
# checks over 300 consecutive plans (median 3–4.5k), and RRT* / PRM* failed 0 and 2 times
# in 300 with a 10k budget: ARM_CHECKS leaves a 3x margin over the worst seen. In R² the
# first solution took at most ~700 checks (R2_CHECKS: 7x).
SAFETY_NET = 120.0
ARM_CHECKS = 40_000
R2_CHECKS = 5_000


@pytest.mark.parametrize("name", [n for n in PLANNERS if n != "informedrrtstar"])
def test_every_planner_returns_a_collision_free_densified_path_on_the_arm(name):
    checker = ArmChecker(ARM, OBSTACLES, half_width=0.03)
    result = plan(
        JointSpace(2),
        checker,
        [0.0, -0.5],
        [0.5, 1.5],
        planner=name,
        max_checks=ARM_CHECKS,
        max_time=SAFETY_NET,
    )
    assert result.success
    # The budget bounds the work: RRT* and PRM* use all of it, plus the checks of the
    # step or milestone under way and of the shortcutting (up to ~5.3k measured).
    assert result.collision_checks <= 1.25 * ARM_CHECKS
    np.testing.assert_allclose(result.path[0], [0.0, -0.5])
    np.testing.assert_allclose(result.path[-1], [0.5, 1.5])
    assert result.colliding_states_in_densified_path == 0
    assert not checker.collides(densify(JointSpace(2), result.path, 1e-3)).any()  # finer still


@pytest.mark.parametrize("name", list(PLANNERS))
def test_every_planner_on_a_mobile_base_in_r2(name):
    checker = DiscChecker(
        0.2, Obstacles(circles=[(5.0, 5.0, 2.0)], polygons=[[(6, 1), (8.5, 1), (8.5, 3.5)]])
    )
    result = plan(
        BoxSpace((0, 0), (10, 10)),
        checker,
        [1.0, 1.0],
        [9.0, 9.0],
        planner=name,
        max_checks=R2_CHECKS,
        max_time=SAFETY_NET,
    )
    assert result.success and result.colliding_states_in_densified_path == 0
    assert result.length >= np.hypot(8, 8) - 1e-9  # never shorter than the straight line


def test_se2_planning():
    checker = DiscChecker(0.2, Obstacles(circles=[(5.0, 5.0, 2.0)]))
    result = plan(
        SE2Space((0, 0), (10, 10)),
        checker,
        [1, 1, 0],
        [9, 9, 1.0],
        max_checks=R2_CHECKS,  # RRT-Connect: at most ~630 checks in 100 plans
        max_time=SAFETY_NET,
    )
    assert result.success and result.path.shape[1] == 3


def test_periodic_wrap_around_is_used_when_shorter():
    # Free space, start and goal 0.4 rad apart across ±π: the path goes through π.
    checker = ArmChecker(ARM, Obstacles())
    result = plan(
        JointSpace(2),
        checker,
        [2.94, 0.0],
        [-2.94, 0.0],
        max_checks=R2_CHECKS,
        max_time=SAFETY_NET,
    )
    assert result.success
    assert result.length == pytest.approx(2 * np.pi - 5.88, abs=1e-6)


def test_impossible_query_is_a_result_and_bad_endpoints_are_errors():
    # The goal is enclosed by a ring: no path, within a small check budget.
    ring = Obstacles(
        circles=[
            (9 + np.cos(a), 9 + np.sin(a), 0.35)
            for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)
        ]
    )
    checker = DiscChecker(0.2, ring)
    result = plan(
        BoxSpace((0, 0), (10, 10)),
        checker,
        [1.0, 1.0],
        [9.0, 9.0],
        max_time=SAFETY_NET,
        max_checks=3000,
    )
    assert not result.success and result.reason == "no exact solution within the budget"
    assert 3000 <= result.collision_checks < 3100  # the check budget ended it, not the clock
    with pytest.raises(ValueError, match=r"start \[1.2, 0.6\] is in collision"):
        plan(BoxSpace((0, 0), (10, 10)), DiscChecker(0.1, OBSTACLES), [1.2, 0.6], [9.0, 9.0])
    with pytest.raises(ValueError, match="unknown planner 'rrtx'; valid: rrt, rrtconnect"):
        plan(BoxSpace((0, 0), (10, 10)), checker, [1.0, 1.0], [9.0, 9.0], planner="rrtx")
    with pytest.raises(ValueError, match=r"goal \[11.0, 9.0\] is outside the space"):
        plan(BoxSpace((0, 0), (10, 10)), checker, [1.0, 1.0], [11.0, 9.0])
    with pytest.raises(ValueError, match=r"goal must have shape \(2,\)"):
        plan(BoxSpace((0, 0), (10, 10)), checker, [1.0, 1.0], [9.0, 9.0, 0.0])


def test_arm_rrt_is_reproducible_from_its_seed_across_processes():
    def run(seed):
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "modelfirst.diagrams.cli",
                "plan",
                "arm-rrt",
                "--set",
                f"seed={seed}",
                # A collision-check budget decides; the wall-clock cap is a safety net.
                "--set",
                "max_checks=20000",
                "--set",
                "max_time=600",
                "--json",
            ],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        return json.loads(out.splitlines()[0])

    first, second = run(3), run(3)
    assert first["path"] == second["path"]
    assert first["metrics"]["colliding_states_in_densified_path"] == 0
    assert first["metrics"]["path_length_rad"] == second["metrics"]["path_length_rad"]
