"""Safety scenarios: metrics against closed forms and against an independent recheck of
the logged runs (shapely distances from ``arrays`` and the obstacles in ``data``)."""

import json
import math
import re

import matplotlib.pyplot as plt
import numpy as np
import pytest
import shapely
from shapely.ops import unary_union

from modelfirst.diagrams.cli import main
from modelfirst.diagrams.registry import get_scenario
from modelfirst.diagrams.scenarios import safety
from modelfirst.diagrams.scenarios.safety import GoToGoal, GoToGoalStatus
from modelfirst.systems.safety.collision_monitor import MonitorStatus
from modelfirst.systems.simulation import Session

T = 1.0 / 64.0  # the safety layers' period in every scenario here

# Sampled-data tolerance of a barrier at the update instants. Over one hold of T with the
# command fixed, h(t_k+1) >= h(t_k)(1 - γT) - ½ max|ḧ| T² (the row holds at t_k), and a
# negative h makes the row ask ḣ >= γ|h| > 0, so h stays above -½ max|ḧ| T². For the
# look-ahead point p of a unicycle, |ṗ| <= √(v² + (lω)²) = 0.57 m/s (v 0.4, l 0.2, ω 2),
# |p̈| = |ω||ṗ| <= 1.13 m/s² and the distance's curvature adds |ṗ_rel|²/ρ with ρ >= 0.4 m
# (the inflated radius): ≤ 1.9 m/s² static, ≤ 3.1 with a 0.3 m/s disc; ½·3.1·T² = 3.8e-4.
BARRIER_TOL = 4e-4


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def run(name, session=None, **overrides):
    _, result = get_scenario(name).run(overrides, session=session or Session())
    return result


def shapely_clearance(world, t, xy, radius):
    """Clearance of a disc of ``radius`` at ``xy`` (T, 2), times ``t``, to the obstacles of
    ``world`` (``data["world"]``, i.e. NavWorld.as_json()), computed with shapely: exact
    point-to-point, point-to-polygon and point-to-segment distances (0 inside a polygon:
    used only on runs that must stay outside)."""
    points = shapely.points(np.asarray(xy))
    columns = [np.full(len(points), np.inf)]
    for x, y, r in world["circles"]:
        columns.append(shapely.distance(points, shapely.Point(x, y)) - r)
    for vertices in world["polygons"]:
        columns.append(shapely.distance(points, shapely.Polygon(vertices)))
    for segment in world["segments"]:
        columns.append(shapely.distance(points, shapely.LineString(segment)))
    for (x, y, r), (vx, vy), t0 in zip(
        world["dynamic_circles"],
        world["dynamic_velocities"],
        world["dynamic_appear_s"],
        strict=True,
    ):
        centres = shapely.points(np.column_stack([x + vx * t, y + vy * t]))
        d = shapely.distance(points, centres) - r
        columns.append(np.where(t >= t0, d, np.inf))
    return np.min(columns, axis=0) - radius


def contacts_on_the_line(world, radius):
    """Contacts of a disc driven straight from start to goal: the pieces of that segment
    inside the obstacles grown by ``radius`` (shapely buffers)."""
    shapes = [shapely.Point(x, y).buffer(r + radius, 64) for x, y, r in world["circles"]]
    shapes += [shapely.Polygon(v).buffer(radius, 64) for v in world["polygons"]]
    shapes += [shapely.LineString(s).buffer(radius, 64) for s in world["segments"]]
    line = shapely.LineString([world["start"][:2], world["goal"]])
    inside = line.intersection(unary_union(shapes))
    return len(getattr(inside, "geoms", [inside])) if not inside.is_empty else 0


# --- cbf-crossing ----------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 3])
def test_cbf_crossing_keeps_the_margin_and_the_nominal_alone_collides(seed):
    result = run("cbf-crossing", seed=seed)
    m, a, data = result.metrics, result.arrays, result.data
    world, radius = data["world"], data["robot_radius_m"]
    assert m["goal_reached"] is True and m["deadlock"] is False
    assert m["collisions"] == 0
    assert m["input_faults"] == 0

    # Clearance recomputed with shapely from the logged poses and the data's obstacles.
    clearance = shapely_clearance(world, a["t"], a["pose"][:, :2], radius)
    np.testing.assert_allclose(a["clearance"], clearance, atol=1e-9)
    assert m["min_clearance_m"] == pytest.approx(clearance.min(), abs=1e-9)
    # The barrier lives at the look-ahead point p: d(p) >= R + l + margin, up to the
    # sampled-data tolerance; it bound (the filter acted, not a vacuous pass)...
    l, margin = data["cbf"]["lookahead_m"], m["margin_m"]
    p = a["pose"][:, :2] + l * np.column_stack([np.cos(a["pose"][:, 2]), np.sin(a["pose"][:, 2])])
    np.testing.assert_allclose(p, a["lookahead_point"], atol=1e-12)
    barrier = shapely_clearance(world, a["t"], p, data["cbf"]["barrier_margin_m"])
    assert barrier.min() >= -BARRIER_TOL
    assert barrier.min() < 0.02
    np.testing.assert_allclose(a["min_barrier"], barrier, atol=1e-9)
    # ... and since the disc's centre is l from p, the disc keeps the margin.
    assert m["min_clearance_m"] >= margin - BARRIER_TOL
    assert 0.1 < m["filter_active_fraction"] < 0.9
    assert m["relaxed_samples"] == 0

    # Without the filter the nominal drives the straight line through every obstacle: one
    # contact per piece of the line inside the grown shapes (shapely), here all three.
    assert m["collisions_without_filter"] == contacts_on_the_line(world, radius) == 3
    free = shapely_clearance(world, a["t"], a["pose_without_filter"][:, :2], radius)
    assert np.all(a["pose_without_filter"][:, 1] == 0.0)
    # The circle is the deepest contact (shapely's polygon distance is 0 inside): the line
    # passes its centre at |y_c| < r + R (to the samples' spacing s = v T: within
    # (s/2)²/(2|y_c|) < 1e-4 m).
    ((_, y_c, r_c),) = world["circles"]
    assert free.min() == pytest.approx(abs(y_c) - r_c - radius, abs=1e-4)
    assert m["min_clearance_without_filter_m"] == pytest.approx(free.min(), abs=1e-9)
    # The safe command is the nominal wherever the filter passes it.
    passed = a["status"] == 0
    np.testing.assert_array_equal(a["command_safe"][passed], a["command_nominal"][passed])


def test_cbf_crossing_reports_the_qp_deadlock_of_a_stiff_heading_gain():
    # k = 4: the nominal's turn back to the goal balances the filter's turn away on the
    # circle's boundary, v = 0 there: stopped short, honestly reported, and still safe.
    m = run("cbf-crossing", gain=4.0).metrics
    assert m["deadlock"] is True and m["goal_reached"] is False
    assert m["final_distance_to_goal_m"] > 4.0
    assert m["collisions"] == 0 and m["min_clearance_m"] >= 0.05


# --- cbf-moving-obstacle ---------------------------------------------------------------


def test_cbf_moving_obstacle_yields_then_reaches_the_goal():
    result = run("cbf-moving-obstacle")
    m, a, data = result.metrics, result.arrays, result.data
    world, radius = data["world"], data["robot_radius_m"]
    (x, y, r), (_, vy) = world["dynamic_circles"][0], world["dynamic_velocities"][0]
    assert m["goal_reached"] is True and m["collisions"] == 0
    clearance = shapely_clearance(world, a["t"], a["pose"][:, :2], radius)
    np.testing.assert_allclose(a["clearance"], clearance, atol=1e-9)
    barrier = shapely_clearance(
        world, a["t"], a["lookahead_point"], data["cbf"]["barrier_margin_m"]
    )
    assert -BARRIER_TOL <= barrier.min() < 0.02  # the moving barrier bound, and held
    assert m["min_clearance_m"] >= m["margin_m"] - BARRIER_TOL
    # Timed to meet: the straight-line robot (0.4 m/s from x = 0) is at x = 2.5 m when
    # the disc's centre crosses y = 0 there, at -y/vy = 6.25 s: a head-on contact.
    assert -y / vy == pytest.approx(2.5 / 0.4) == m["obstacle_crossing_time_s"]
    assert m["collisions_without_filter"] == 1
    assert m["min_clearance_without_filter_m"] == pytest.approx(-(r + radius), abs=1e-6)
    # It yielded (W = I: braking is as cheap as steering): behind the disc's path when
    # the disc crosses, it kept to its line, then went on.
    assert m["robot_x_when_obstacle_crosses_m"] <= x - r - radius - m["margin_m"]
    assert m["max_lateral_deviation_m"] < 0.05
    assert a["command_safe"][:, 0].min() < 0.05 < m["filter_active_fraction"]
    # The comparison run (W = diag(1, 0.05)) steers instead, away from the disc — which is
    # the disc's own direction: it crosses its path ahead of it.
    assert np.abs(a["pose_other_0"][:, 1]).max() > 0.5


# --- watchdog-stop ---------------------------------------------------------------------


def sampled_stop(timeout, v, decel):
    """Oracle by hand for a 1/64 s stamp + watchdog: the watchdog reads the stamp one
    period late, so the first stale update is ⌊τ/T⌋ + 1 periods after the last sample;
    its output there is v − dT, zero after ⌈v/(dT)⌉ braking updates. Returns the stop
    time and the distance (v held ⌊τ/T⌋ + 1 periods, then v − j dT for j = 1, 2, ...)."""
    held = int(timeout // T) + 1
    steps = math.ceil(v / (decel * T))
    ramp = [v - j * decel * T for j in range(1, steps)]
    return T * (held - 1 + steps), T * (held * v + sum(ramp))


@pytest.mark.parametrize(
    "timeout, v, decel", [(0.2, 0.4, 1.0), (0.25, 0.3, 0.5)], ids=["default", "exact-timeout"]
)
def test_watchdog_stop_time_equals_the_sampled_closed_form(timeout, v, decel):
    result = run("watchdog-stop", timeout=timeout, v=v, decel=decel)
    m, a = result.metrics, result.arrays
    stop, distance = sampled_stop(timeout, v, decel)
    assert m["stopped"] is True and m["resumed"] is True
    assert m["stop_time_s"] == pytest.approx(stop, abs=1e-9) == m["expected_stop_time_s"]
    assert m["stop_time_watchdog_output_s"] == pytest.approx(stop, abs=1e-9)
    # Within one period of the continuous answer τ + v/d, below the block's bound.
    assert abs(m["stop_time_s"] - (timeout + v / decel)) <= T
    assert m["stop_time_s"] <= m["stop_time_bound_s"] == pytest.approx(timeout + T + v / decel)
    assert m["braking_distance_m"] == pytest.approx(distance, abs=1e-9)
    assert m["resume_latency_s"] == pytest.approx(T)  # the stamp is read one period late
    # Recheck on the robot's motion: its speed from the logged poses.
    t, pose = a["t"], a["pose"]
    speed = np.hypot(*np.diff(pose[:, :2], axis=0).T) / T
    last = 2.0  # the last sample the stream took: stop_at is on the 1/64 s grid
    assert a["stamp"][t <= 2.0].max() == last
    rest = (t[:-1] >= last + stop - 1e-9) & (t[:-1] < 4.5)
    assert np.all(speed[rest] == 0.0)
    assert speed[np.searchsorted(t, last + stop) - 1] > 0.0  # it was moving until then
    moving = (t[:-1] >= 4.5 + T) | ((t[:-1] >= T) & (t[:-1] < last + 0.1))
    np.testing.assert_allclose(speed[moving], v, rtol=1e-9)
    assert speed[0] == 0.0  # before the first fresh sample: zero (NEVER_RECEIVED)


def test_watchdog_stop_rejects_a_stop_after_the_resume():
    with pytest.raises(ValueError, match="0 <= stop_at < resume_at < duration"):
        run("watchdog-stop", stop_at=3.0, resume_at=2.0)


# --- collision-monitor -----------------------------------------------------------------


def test_collision_monitor_slows_down_approaches_and_stops():
    result = run("collision-monitor")
    m, a, data = result.metrics, result.arrays, result.data
    zones = {zone["name"]: zone for zone in data["zones"]}
    radius = data["robot_radius_m"]
    v = 0.3
    assert m["slowdown_ratio_measured"] == zones["slowdown"]["slowdown_ratio"] == 0.5
    assert m["slowdown_ratio_spread"] == 0.0
    assert m["stopped"] is True and m["collisions"] == 0
    clearance = shapely_clearance(data["world"], a["t"], a["pose"][:, :2], radius)
    np.testing.assert_allclose(a["clearance"], clearance, atol=1e-9)
    # Closed form. The disc appears at 2 s, 0.4 m ahead of the robot's disc (it drove
    # 0.6 m): slowdown at once (gap 0.4 <= 0.6 - 0.15 - ... in the 0.6 m zone), v/2.
    # Approach wins when its factor gap/(v·1.2 s) drops below 1/2: gap < 0.18 m, first at
    # the update after 2 + 0.22/0.15 s; from there gap_k+1 = gap_k (1 - T/1.2 s), and the
    # stop zone (0.05 m around the disc) takes over at the first update with gap <= 0.05.
    ttc = zones["approach"]["time_before_collision_s"]
    approach = math.ceil((2.0 + (0.4 - v * ttc / 2) / (v / 2)) / T) * T
    gap = 0.4 - (v / 2) * (approach - 2.0)
    delta = zones["stop"]["radius_m"] - radius
    steps = math.ceil(math.log(delta / gap) / math.log(1.0 - T / ttc))
    phases = [(name, time) for name, time in data["phases"]]
    assert [name for name, _ in phases] == ["CLEAR", "SLOWDOWN", "APPROACH", "STOP"]
    assert phases[1][1] == 2.0
    assert phases[2][1] == pytest.approx(approach)
    assert phases[3][1] == pytest.approx(approach + steps * T)
    # It stopped within one approach step of the stop zone's edge, never touching.
    assert delta - v * T < m["stop_gap_m"] <= delta
    assert m["min_clearance_m"] == pytest.approx(m["stop_gap_m"])
    # At every update the command left 1.2 s to collision (approach) or more (slowdown).
    assert m["approach_time_to_collision_s"] == pytest.approx(ttc, abs=1e-6)
    assert m["min_time_to_collision_s"] >= ttc - 1e-6
    status = a["status"]
    assert np.all(a["command_safe"][status == MonitorStatus.STOP] == 0.0)
    assert np.all(a["command_safe"][status == MonitorStatus.CLEAR] == [v, 0.0])


# --- safety-montecarlo -----------------------------------------------------------------


def arc_positions(start, commands, period, substeps):
    """Positions at ``substeps`` points of each held step (exact unicycle arcs written as
    x0 + (v/ω)(sin(θ0 + ωτ) − sin θ0), the ω → 0 limit for straight steps)."""
    x, y, theta = start
    out = []
    taus = period * np.arange(1, substeps + 1) / substeps
    for v, w in commands:
        if abs(w) > 1e-9:
            xs = x + v / w * (np.sin(theta + w * taus) - np.sin(theta))
            ys = y - v / w * (np.cos(theta + w * taus) - np.cos(theta))
        else:
            xs, ys = x + v * taus * np.cos(theta), y + v * taus * np.sin(theta)
        out.append(np.column_stack([xs, ys]))
        x, y, theta = xs[-1], ys[-1], theta + w * period
    return np.concatenate(out)


def test_safety_montecarlo_is_split_independent_and_safe_with_the_filter(monkeypatch):
    # Small chunks so that two workers share the 40 worlds.
    monkeypatch.setattr(safety, "MC_CHUNK", 8)
    serial = run("safety-montecarlo", worlds=40, steps=160, workers=0)
    parallel = run("safety-montecarlo", worlds=40, steps=160, workers=2)
    assert serial.metrics == parallel.metrics
    for key, value in serial.arrays.items():
        np.testing.assert_array_equal(value, parallel.arrays[key], err_msg=key)
    monkeypatch.setattr(safety, "MC_CHUNK", 40)  # one chunk: per-world seeds, same worlds
    whole = run("safety-montecarlo", worlds=40, steps=160, workers=0)
    np.testing.assert_array_equal(
        whole.arrays["pose_with_filter"], serial.arrays["pose_with_filter"]
    )

    m, a = serial.metrics, serial.arrays
    assert m["worlds"] == 40 and "input_faults" not in m  # numpy, no plant simulated
    assert m["collisions_with_filter"] == 0
    assert m["collisions_without_filter"] > 5
    assert m["relaxed_steps"] == 0
    assert m["min_clearance_m"] >= m["margin_m"] - 2e-3  # T = 1/32 s: ½·2.3·T² = 1.1e-3
    # Independent recheck of every world: positions along the held arcs (another form of
    # the exact solution) and shapely distances to the world's circles.
    radius, substeps, period = (serial.data[k] for k in ("robot_radius_m", "substeps", "period_s"))
    for run_name, commands in (
        ("with_filter", "command_safe"),
        ("without_filter", "command_nominal"),
    ):
        lows = []
        for w in range(40):
            xy = arc_positions(a["start"][w], a[commands][w], period, substeps)
            np.testing.assert_allclose(
                xy[substeps - 1 :: substeps], a[f"pose_{run_name}"][w, 1:, :2], atol=1e-9
            )
            points = shapely.points(np.vstack([a["start"][w][:2], xy]))
            d = [shapely.distance(points, shapely.Point(x, y)) - r for x, y, r in a["circles"][w]]
            lows.append(np.min(d) - radius)
        np.testing.assert_allclose(lows, a[f"min_clearance_{run_name}"], atol=1e-9)
    collided = a["min_clearance_without_filter"] < 0
    assert m["collisions_without_filter"] == int(collided.sum())


def test_montecarlo_rejects_bad_sizes():
    with pytest.raises(ValueError, match="workers must be an integer >= 0"):
        safety.run_montecarlo(4, 2, 10, 0, -1)
    with pytest.raises(ValueError, match="worlds must be a positive integer; found 0"):
        safety.run_montecarlo(0, 2, 10, 0, 0)


# --- the nominal controller and the CLI ------------------------------------------------


def test_go_to_goal_law_closed_form_and_bad_pose():
    controller = GoToGoal((1.0, 0.0), v_max=0.4, gain=1.0, omega_max=2.0)
    # Facing +y, goal 1 m along +x: α = -π/2, ω = -π/2 (within 2 rad/s), v = min(0.4, 1).
    command, status = controller.law([0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(command, [0.4, -math.pi / 2])
    assert status == GoToGoalStatus.DRIVING
    command, _ = controller.law([0.9, 0.0, math.pi])  # goal behind: |α| = π, ω saturated
    assert command[0] == pytest.approx(0.1) and abs(command[1]) == 2.0
    command, status = controller.law([np.nan, 0.0, 0.0])
    assert status == GoToGoalStatus.INVALID_INPUT and not command.any()
    assert controller.law([1.0, 0.0, 0.0])[1] == GoToGoalStatus.GOAL_REACHED


def test_cli_report_carries_the_arrays_the_obstacles_and_a_replay(tmp_path, capsys):
    assert main(["run", "watchdog-stop", "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["metrics"]["stop_time_s"] == pytest.approx(out["metrics"]["expected_stop_time_s"])
    saved = json.loads((tmp_path / "result.json").read_text())
    assert saved["world"]["start"] == [0.0, 0.0, 0.0]
    arrays = np.load(tmp_path / "arrays.npz")
    assert {"t", "pose", "command_nominal", "command_safe"} <= set(arrays.files)
    replay = (tmp_path / "replay.html").read_text()
    assert re.search(r"base64,", replay) and (tmp_path / "report.html").exists()
