"""Dynamic window approach: rollouts, window, admissibility against independent oracles
(scipy's ODE solver, shapely distances, a brute-force braking check) and closed-loop
scenarios on Plant(Unicycle()) checked by an independent distance computation."""

import math

import numpy as np
import pytest
import shapely
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput
from scipy.integrate import solve_ivp

from modelfirst.systems.controllers.dwa import (
    DwaConfig,
    DwaStatus,
    DwaWeights,
    DynamicWindow,
    PathGeometry,
    _arc_points,
    _static_distance,
    dynamic_window,
    evaluate_window,
    freest_heading,
    rollouts,
    stop_distance,
    window_samples,
)
from modelfirst.systems.plants import Plant, Unicycle
from modelfirst.systems.safety.geometry import (
    GridDistance,
    MovingObstacleSource,
    Obstacles,
    signed_distances,
)

PERIOD = 1 / 16
RADIUS = DwaConfig().robot_radius


# ----------------------------------------------------------------------------- oracles


def shapes(obstacles: Obstacles):
    """The obstacles as one shapely geometry (circles as exact buffers are polygons, so
    circles are measured separately: exact point/line-to-centre distance minus radius)."""
    parts = [shapely.Polygon(p) for p in obstacles.polygons]
    parts += [shapely.LineString(s) for s in obstacles.segments]
    return shapely.union_all(parts) if parts else None


def true_distance(points, obstacles: Obstacles, moving=None, times=None):
    """Distance [m] of a polyline through ``points`` (n, 2) to the obstacles, by shapely
    (polygons, segments) and exact centre distances (circles); with moving circles, the
    distance at each point to the circles where they are at ``times`` (n,)."""
    line = shapely.LineString(points) if len(points) > 1 else shapely.Point(points[0])
    best = math.inf
    geometry = shapes(obstacles)
    if geometry is not None:
        best = min(best, line.distance(geometry))
        inside = any(shapely.Polygon(p).intersects(line) for p in obstacles.polygons)
        if inside:
            best = min(best, 0.0)
    for cx, cy, r in obstacles.circles:
        best = min(best, line.distance(shapely.Point(cx, cy)) - r)
    if moving is not None:
        circles, velocities = moving
        for (cx, cy, r), (vx, vy) in zip(circles, velocities, strict=True):
            centres = np.column_stack([cx + vx * times, cy + vy * times])
            best = min(best, float(np.min(np.hypot(*(points - centres).T) - r)))
    return best


def dense_arc(pose, v, omega, length_time, samples=400):
    """Points along the constant-(v, ω) motion from pose over [0, length_time]."""
    t = np.linspace(0.0, length_time, samples + 1)[1:]
    return np.vstack([pose[None, :2], rollouts(pose, [v], [omega], t[0], samples)[0, :, :2]])


def simulate(dwa, x0, t_final, *, extra=None, log_period=1 / 256):
    """Plant(Unicycle()) driven by ``dwa``; returns logs of pose, command and status."""
    builder = DiagramBuilder()
    robot = builder.AddSystem(Plant(Unicycle()))
    builder.AddSystem(dwa)
    builder.Connect(robot.GetOutputPort("pose"), dwa.GetInputPort("pose"))
    builder.Connect(dwa.GetOutputPort("command"), robot.GetInputPort("command"))
    if extra is not None:
        extra(builder, dwa)
    logs = {
        "pose": LogVectorOutput(robot.GetOutputPort("pose"), builder, log_period),
        "command": LogVectorOutput(dwa.GetOutputPort("command"), builder, PERIOD),
        "status": LogVectorOutput(dwa.GetOutputPort("status"), builder, PERIOD),
    }
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    robot.GetMyMutableContextFromRoot(context).SetContinuousState(np.asarray(x0, float))
    simulator = Simulator(diagram, context)
    simulator.AdvanceTo(t_final)
    out = {}
    for name, logger in logs.items():
        log = logger.FindLog(context)
        out[name] = (log.sample_times(), log.data().T)
    return out


class Stepper:
    """Runs a lone block's periodic update, one call per period (inputs fixed by hand)."""

    def __init__(self, dwa):
        self.dwa, self.context = dwa, dwa.CreateDefaultContext()
        self.simulator = Simulator(dwa, self.context)
        self.updates = 0

    def fix(self, name, value):
        port = self.dwa.GetInputPort(name)
        port.FixValue(self.context, AbstractValue.Make(value) if name == "path" else value)

    def step(self):
        # AdvanceTo(0) runs the update at 0; the one at k·T runs when advancing past it.
        self.updates += 1
        self.simulator.AdvanceTo(0.0 if self.updates == 1 else self.updates * PERIOD)
        command = self.dwa.GetOutputPort("command").Eval(self.context)
        return command.copy(), self.dwa.GetOutputPort("status").Eval(self.context)[0]


def first_time(status_log, value):
    t, s = status_log
    hits = np.flatnonzero(s[:, 0] == value)
    return None if hits.size == 0 else t[hits[0]]


def wall_with_gap(lo, hi, x=1.0):
    return Obstacles(segments=[((x, -3.0), (x, lo)), ((x, hi), (x, 3.0))])


# ----------------------------------------------------------------------------- rollouts


def test_rollouts_match_the_textbook_arc(rng):
    pose = np.array([0.3, -0.2, 0.7])
    v = rng.uniform(-0.5, 0.5, 50)
    omega = np.r_[rng.uniform(-2.0, 2.0, 47), 0.0, 1e-9, -1e-7]
    step, steps = 1 / 16, 16
    out = rollouts(pose, v, omega, step, steps)
    t = step * np.arange(1, steps + 1)
    x0, y0, th = pose
    for s in range(len(v)):
        w = omega[s]
        if abs(w) > 1e-3:  # the textbook form: (v/ω)(sin(θ+ωt) − sin θ), ...
            x = x0 + v[s] / w * (np.sin(th + w * t) - np.sin(th))
            y = y0 - v[s] / w * (np.cos(th + w * t) - np.cos(th))
        else:  # its limit, a straight line (off by at most v t · ωt / 2 sideways)
            x, y = x0 + v[s] * t * np.cos(th), y0 + v[s] * t * np.sin(th)
        tol = 1e-12 if abs(w) > 1e-3 else 1e-12 + abs(v[s] * w) * t[-1] ** 2
        np.testing.assert_allclose(out[s, :, 0], x, atol=tol)
        np.testing.assert_allclose(out[s, :, 1], y, atol=tol)
        np.testing.assert_allclose(out[s, :, 2], th + w * t, atol=1e-15)


def unicycle(v, w):
    return lambda _, x: [v * np.cos(x[2]), v * np.sin(x[2]), w]


def test_rollouts_match_an_ode_solver():
    pose = np.array([-1.0, 2.0, -2.5])
    for v, w in [(0.4, 1.3), (-0.3, 0.2), (0.5, 0.0), (0.0, -1.5)]:
        t = np.arange(1, 33) / 32
        ivp = solve_ivp(
            unicycle(v, w),
            (0.0, t[-1]),
            pose,
            t_eval=t,
            rtol=1e-11,
            atol=1e-12,
        )
        np.testing.assert_allclose(rollouts(pose, [v], [w], 1 / 32, 32)[0], ivp.y.T, atol=1e-9)


def test_compiled_arc_points_match_rollouts(rng):
    # The checks generate their arcs by an exact rotation recurrence: same points.
    S = 200
    x0, y0, th = rng.uniform(-3, 3, S), rng.uniform(-3, 3, S), rng.uniform(-4, 4, S)
    v = rng.uniform(-1, 1, S)
    w = np.r_[rng.uniform(-30, 30, S - 4), 0.0, 1e-12, -1e-6, 1e-3]
    points = _arc_points(x0, y0, th, v, w, 1 / 32, 64)
    for s in range(S):
        expected = rollouts([x0[s], y0[s], th[s]], [v[s]], [w[s]], 1 / 32, 64)[0, :, :2]
        np.testing.assert_allclose(points[s], expected, atol=1e-12)


def test_compiled_distance_is_the_row_minimum_of_signed_distances(rng):
    # The checks' kernel skips the gradients of geometry.signed_distances, not its values.
    obstacles = Obstacles(
        circles=[(0.5, 0.5, 0.2), (-1.0, 0.3, 0.4)],
        polygons=[[(0, -1), (1, -1), (1, 0), (0.5, -0.5), (0, 0)]],  # concave
        segments=[((-1, -1), (-0.2, -1.5)), ((1.5, 1.5), (1.5, 1.5))],  # one degenerate
    )
    points = rng.uniform(-2.0, 2.0, (2000, 2))
    expected = signed_distances(points, obstacles)[0].min(axis=1)
    np.testing.assert_allclose(_static_distance(points, obstacles), expected, atol=1e-12)


# ----------------------------------------------------------------------------- window


@pytest.mark.parametrize(
    "velocity",
    [(0.0, 0.0), (0.25, 0.3), (0.5, 1.5), (0.49, -1.45), (0.0, 1.5), (0.01, -0.01)],
)
@pytest.mark.parametrize("v_min", [0.0, -0.2])
def test_every_sample_is_reachable_and_within_limits(velocity, v_min):
    config = DwaConfig(v_min=v_min)
    v0, w0 = velocity
    v, w = window_samples(velocity, config, PERIOD)
    assert v.shape == w.shape == (config.num_candidates,)
    eps = 1e-12
    dv, dw = config.a_max * PERIOD, config.alpha_max * PERIOD
    assert np.all(np.abs(v - v0) <= dv + eps) and np.all(np.abs(w - w0) <= dw + eps)
    assert np.all((v >= v_min - eps) & (v <= config.v_max + eps))
    assert np.all(np.abs(w) <= config.omega_max + eps)
    lo_v, hi_v = max(v0 - dv, v_min), min(v0 + dv, config.v_max)
    lo_w, hi_w = max(w0 - dw, -config.omega_max), min(w0 + dw, config.omega_max)
    pairs = set(zip(v.tolist(), w.tolist(), strict=True))
    for corner in [(lo_v, lo_w), (lo_v, hi_w), (hi_v, lo_w), (hi_v, hi_w)]:
        assert corner in pairs  # exactly, not approximately
    if lo_w < 0.0 < hi_w:
        assert np.any(w == 0.0)
    if lo_v < 0.0 < hi_v:
        assert np.any(v == 0.0)
    np.testing.assert_array_equal(
        dynamic_window(velocity, config, PERIOD), [lo_v, hi_v, lo_w, hi_w]
    )


def test_previous_turn_rate_column_and_unreachable_limits():
    config = DwaConfig()
    _, w = window_samples([0.2, 0.1], config, PERIOD, previous=[0.2, 0.05])
    column = w[-config.v_samples :]
    np.testing.assert_array_equal(column, 0.05)
    # A measured speed far beyond the limit: the reachable value nearest to it.
    window = dynamic_window([1.0, 3.0], config, PERIOD)
    np.testing.assert_allclose(window, [1.0 - 0.5 / 16, 1.0 - 0.5 / 16, 3.0 - 2 / 16, 3.0 - 2 / 16])


@pytest.mark.parametrize("distance", [3.0, 0.115, 0.06])
def test_speed_term_follows_the_approach_profile(distance):
    # Speed alone scored: the best v is the window's closest to
    # v_ref = min(v_max, √(2 a (d − tol/2))).
    config = DwaConfig(weights=DwaWeights(heading=0.0, clearance=0.0, speed=1.0, path=0.0))
    ev = evaluate_window(config, [0.0, 0.0, 0.0], [0.3, 0.0], PERIOD, goal=[distance, 0.0])
    v_ref = min(config.v_max, math.sqrt(2 * config.a_max * (distance - config.goal_tolerance / 2)))
    assert abs(ev.v[ev.best] - v_ref) == pytest.approx(np.abs(ev.v - v_ref).min(), abs=1e-15)


def test_stop_distance_is_the_braking_arc_length():
    # Hold (v, ω) one period, then brake both linearly to rest at t_b (curvature kept):
    # integrate the speed numerically.
    config = DwaConfig(a_max=0.5, alpha_max=0.8)
    for v, w in [(0.5, 0.1), (0.2, 1.5), (-0.2, -0.3), (0.0, 1.0)]:
        t_b = max(abs(v) / config.a_max, abs(w) / config.alpha_max)
        t = np.linspace(0.0, PERIOD + t_b, 200001)
        speed = np.where(
            t <= PERIOD, abs(v), abs(v) * np.clip(1 - (t - PERIOD) / max(t_b, 1e-12), 0, 1)
        )
        assert stop_distance(v, w, config, PERIOD) == pytest.approx(
            np.trapezoid(speed, t), abs=1e-8
        )


# ----------------------------------------------------------------------------- admissibility


def scene(rng):
    circles = np.column_stack([rng.uniform(-1.2, 1.2, (8, 2)), rng.uniform(0.05, 0.2, 8)])
    circles = circles[np.hypot(circles[:, 0], circles[:, 1]) - circles[:, 2] > RADIUS + 0.05]
    polygon = [(0.6, 0.5), (1.1, 0.55), (0.9, 1.0)]
    segment = [((-0.6, -0.5), (-0.2, -0.9))]
    return Obstacles(circles=circles, polygons=[polygon], segments=segment)


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("velocity", [(0.3, 0.4), (0.0, -0.2), (0.5, 0.0)])
def test_admissible_candidates_are_clear_and_can_brake(seed, velocity):
    """Soundness against shapely: an admissible candidate's continuous rollout is clear,
    and so is its braking arc; completeness: a candidate whose (slightly extended) arc
    keeps a margin and which can brake within it is admissible."""
    rng = np.random.default_rng(seed)
    obstacles = scene(rng)
    config = DwaConfig()
    pose = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
    ev = evaluate_window(config, pose, velocity, PERIOD, goal=[2.0, 2.0], obstacles=obstacles)
    margin = config.reach / config.arc_steps  # one arc piece: the bound's slack
    checked = 0
    for s in range(len(ev.v)):
        v, w = ev.v[s], ev.omega[s]
        rollout = true_distance(dense_arc(pose, v, w, config.horizon), obstacles) - RADIUS
        if ev.admissible[s]:
            assert rollout > 0.0
            assert ev.clearance[s] <= rollout + 1e-9  # a lower bound
            stop_time = stop_distance(v, w, config, PERIOD) / max(abs(v), 1e-12)
            if v != 0.0:  # the braking path is the same arc, up to the stop distance
                braking = dense_arc(pose, v, w, stop_time)
                assert true_distance(braking, obstacles) - RADIUS > 0.0
        elif rollout > margin:
            extended = dense_arc(pose, v, w, config.horizon + margin / max(abs(v), 1e-9))
            wide = true_distance(extended, obstacles) - RADIUS > margin
            # Candidates turning on the spot are checked on their rollout alone.
            spin = v == 0.0 or abs(w / v) * config.reach > np.pi
            if (wide or spin) and stop_distance(v, w, config, PERIOD) <= abs(v) * config.horizon:
                pytest.fail(f"candidate {(v, w)} is clear by {rollout:.3f} m but inadmissible")
        checked += 1
    assert checked == config.num_candidates
    if velocity[0] == 0.0:  # from rest, turning on the spot is always admissible here
        assert ev.admissible[ev.v == 0.0].all()


def test_grid_distance_admissibility_is_sound():
    occupied = np.zeros((60, 60), bool)
    occupied[:, 38:41] = True  # a wall 3 cells thick at x ∈ [1.9, 2.05)
    occupied[25:35, 38:41] = False  # with a gap
    grid = GridDistance(occupied, 0.05, origin=(0.0, 0.0))
    cells = [
        shapely.box(0.05 * j, 0.05 * i, 0.05 * (j + 1), 0.05 * (i + 1))
        for i, j in zip(*np.nonzero(occupied), strict=True)
    ]
    wall = shapely.union_all(cells)
    config = DwaConfig()
    pose = np.array([1.6, 1.5, 0.25])
    ev = evaluate_window(config, pose, [0.3, 0.0], PERIOD, goal=[2.8, 1.5], grid=grid)
    assert ev.admissible.any() and not ev.admissible.all()
    for s in range(len(ev.v)):
        line = shapely.LineString(dense_arc(pose, ev.v[s], ev.omega[s], config.horizon))
        truth = line.distance(wall) - RADIUS
        assert ev.clearance[s] <= truth + 1e-9  # a lower bound, grid errors included
        if ev.admissible[s]:
            assert truth > 0.0


def test_grid_clearance_is_a_lower_bound_near_cell_corners():
    # One occupied cell: next to its corners the distance field (exact at the cell
    # centres, bilinear between) reads more than the true distance; the checks' bound
    # must not.
    occupied = np.zeros((21, 21), bool)
    occupied[10, 10] = True  # the square [0.5, 0.55]²
    grid = GridDistance(occupied, 0.05)
    cell = shapely.box(0.5, 0.5, 0.55, 0.55)
    config = DwaConfig(v_samples=5, omega_samples=5)
    rng = np.random.default_rng(7)
    for _ in range(40):
        angle = rng.uniform(-np.pi, np.pi)
        centre = np.array([0.525, 0.525]) + rng.uniform(0.2, 0.35) * np.array(
            [np.cos(angle), np.sin(angle)]
        )
        pose = np.r_[centre, angle + np.pi + rng.uniform(-1.2, 1.2)]  # roughly towards it
        velocity = [rng.uniform(0.0, 0.3), rng.uniform(-1.0, 1.0)]
        ev = evaluate_window(config, pose, velocity, PERIOD, goal=[0.5, 0.5], grid=grid)
        for s in range(len(ev.v)):
            line = shapely.LineString(dense_arc(pose, ev.v[s], ev.omega[s], config.horizon))
            assert ev.clearance[s] <= line.distance(cell) - RADIUS + 1e-9


def test_moving_obstacle_is_predicted_along_the_rollout():
    # A circle crossing the robot's way from the left: a straight rollout is clear of where
    # it is now, but not of where it will be.
    config = DwaConfig()
    moving = (np.array([[0.6, 0.9, 0.15]]), np.array([[0.0, -0.9]]))
    pose = np.zeros(3)
    ev = evaluate_window(config, pose, [0.3, 0.0], PERIOD, goal=[3.0, 0.0], moving=moving)
    t = np.linspace(0.0, config.horizon, 401)
    for s in range(len(ev.v)):
        points = np.vstack(
            [pose[:2], rollouts(pose, [ev.v[s]], [ev.omega[s]], t[1], 400)[0, :, :2]]
        )
        truth = true_distance(points, Obstacles(), moving, t) - RADIUS
        if ev.admissible[s]:
            assert truth > 0.0
    static = evaluate_window(
        config, pose, [0.3, 0.0], PERIOD, goal=[3.0, 0.0], obstacles=Obstacles(circles=moving[0])
    )
    assert static.admissible.sum() > ev.admissible.sum()  # the prediction removes some


def test_freest_heading_points_out_of_a_dead_end():
    # Walls on three sides (open towards −x): the freest direction is back out.
    u = Obstacles(
        segments=[((-0.5, 0.4), (0.6, 0.4)), ((0.6, 0.4), (0.6, -0.4)), ((0.6, -0.4), (-0.5, -0.4))]
    )
    heading = freest_heading([0.2, 0.0, 0.0], 1.0, obstacles=u, radius=RADIUS)
    assert abs(abs(heading) - np.pi) < 2 * np.pi / 32 + 1e-12


# ----------------------------------------------------------------------------- the block


def test_ports_and_outputs():
    config = DwaConfig()
    dwa = DynamicWindow(config, goal=[2.0, 0.0], max_moving=3)
    inputs = [dwa.get_input_port(i).get_name() for i in range(dwa.num_input_ports())]
    outputs = [dwa.get_output_port(i).get_name() for i in range(dwa.num_output_ports())]
    assert inputs == ["pose", "path", "velocity", "obstacles"]
    assert outputs == ["command", "status", "best_rollout", "rollouts", "score"]
    assert dwa.GetInputPort("obstacles").size() == 15
    stepper = Stepper(dwa)
    stepper.fix("pose", [0.0, 0.0, 0.0])
    stepper.fix("obstacles", np.zeros(15))
    command, status = stepper.step()
    context = stepper.context
    assert status == DwaStatus.OK
    best = dwa.GetOutputPort("best_rollout").Eval(context).reshape(-1, 2)
    arc = rollouts(np.zeros(3), [command[0]], [command[1]], config.rollout_step, config.steps)
    np.testing.assert_allclose(best, arc[0, :, :2], atol=1e-15)
    seen = dwa.GetOutputPort("rollouts").Eval(context)
    assert seen.shape == (config.num_candidates, config.steps, 2)
    assert dwa.GetOutputPort("score").Eval(context)[0] > 0.0
    # From rest, the window's top speed: a·T, and straight at the goal.
    assert command[0] == pytest.approx(config.a_max * PERIOD) and command[1] == 0.0


def test_empty_world_drives_to_the_goal_and_stops():
    config = DwaConfig()
    goal = np.array([2.0, 0.8])
    logs = simulate(DynamicWindow(config, goal=goal), [0.0, 0.0, 0.0], 10.0)
    t, pose = logs["pose"]
    _, command = logs["command"]
    reached = first_time(logs["status"], DwaStatus.GOAL_REACHED)
    assert reached is not None and reached < 8.0
    after = t >= reached + 1.0
    assert np.linalg.norm(pose[after, :2] - goal, axis=1).max() < config.goal_tolerance
    np.testing.assert_array_equal(command[-16:], 0.0)  # stopped, latched
    # It arrives slowly: under the approach profile's √(2 a (d − tol/2)) at d = tol.
    latch = np.argmax(logs["status"][1][:, 0] == DwaStatus.GOAL_REACHED)
    assert 0.0 < command[latch - 1, 0] <= math.sqrt(config.a_max * config.goal_tolerance)
    assert np.ptp(pose[after], axis=0).max() == 0.0
    # No oscillation: it turns one way only and never backs up; the distance to the goal
    # only shrinks once it is under way.
    w = command[:, 1][command[:, 1] != 0.0]
    assert np.all(np.sign(w) == np.sign(w[0]))
    assert command[:, 0].min() >= 0.0
    distance = np.linalg.norm(pose[:, :2] - goal, axis=1)
    moving = t > 0.5
    assert np.all(np.diff(distance[moving]) <= 1e-12)
    # Within the acceleration limits at every update, braking at the goal included.
    dv, dw = np.abs(np.diff(command, axis=0)).T
    assert dv.max() <= config.a_max * PERIOD + 1e-12
    assert dw.max() <= config.alpha_max * PERIOD + 1e-12


@pytest.mark.parametrize(
    ("obstacles", "target"),
    [
        (wall_with_gap(0.15, 0.85), dict(goal=[2.0, 0.5])),
        (wall_with_gap(0.6, 1.2), dict(path=[[0, 0], [0.5, 0.9], [1.5, 0.9], [2.0, 0.0]])),
    ],
    ids=["goal", "path"],
)
def test_a_wall_in_front_is_passed_through_its_gap(obstacles, target):
    logs = simulate(DynamicWindow(obstacles=obstacles, **target), [0.0, 0.0, 0.0], 12.0)
    _, pose = logs["pose"]
    assert true_distance(pose[:, :2], obstacles) > RADIUS  # the swept disc, 1/256 s apart
    goal = np.asarray(target.get("goal", target.get("path", [[0, 0]])[-1]), float)
    assert first_time(logs["status"], DwaStatus.GOAL_REACHED) is not None
    assert np.linalg.norm(pose[-1, :2] - goal) < DwaConfig().goal_tolerance
    assert pose[-1, 0] > 1.0  # behind the wall


def test_a_dead_end_raises_recovery_and_stays_clear():
    config = DwaConfig(stuck_time=2.0, recovery_time=3.0)
    trap = Obstacles(
        segments=[((0.2, 0.5), (1.2, 0.5)), ((1.2, 0.5), (1.2, -0.5)), ((1.2, -0.5), (0.2, -0.5))]
    )
    logs = simulate(DynamicWindow(config, goal=[2.5, 0.0], obstacles=trap), [0.0, 0.0, 0.0], 8.0)
    _, pose = logs["pose"]
    tc, command = logs["command"]
    _, status = logs["status"]
    assert true_distance(pose[:, :2], trap) > RADIUS
    recovering = status[:, 0] == DwaStatus.RECOVERY
    assert recovering.any()
    start = tc[np.argmax(recovering)]
    assert start >= config.stuck_time  # raised by the progress check, not at once
    # The recovery brakes, then turns on the spot, for at most recovery_time.
    spans = np.diff(np.r_[0, recovering.astype(int), 0])
    lengths = (np.flatnonzero(spans == -1) - np.flatnonzero(spans == 1)) * PERIOD
    assert lengths.max() <= config.recovery_time + PERIOD
    turning = recovering & (np.abs(command[:, 1]) > 0)
    assert turning.any() and np.all(command[turning, 0] == 0.0)


def symmetric_gaps():
    """A post in the middle of a corridor, right between the robot and its goal: two
    gaps of equal score."""
    return Obstacles(
        circles=[(1.5, 0.0, 0.4)], segments=[((-1.0, 1.0), (5.0, 1.0)), ((-1.0, -1.0), (5.0, -1.0))]
    )


def sign_switches(omega):
    signs = np.sign(omega[omega != 0.0])
    return int(np.count_nonzero(signs[1:] != signs[:-1]))


def test_hysteresis_commits_to_one_of_two_equal_gaps():
    obstacles = symmetric_gaps()
    switches = {}
    for hysteresis in (DwaConfig().hysteresis, 0.0):
        config = DwaConfig(hysteresis=hysteresis)
        logs = simulate(
            DynamicWindow(config, goal=[3.0, 0.0], obstacles=obstacles), [0, 0, 0], 10.0
        )
        _, pose = logs["pose"]
        assert true_distance(pose[:, :2], obstacles) > RADIUS
        assert first_time(logs["status"], DwaStatus.GOAL_REACHED) is not None
        switches[hysteresis] = sign_switches(logs["command"][1][:, 1])
    # One switch is the way back to the goal once a side is taken; without the hysteresis
    # the first steps alternate between the sides.
    assert switches[DwaConfig().hysteresis] == 1
    assert switches[0.0] > 1


def test_bad_inputs_give_zero_and_invalid_input():
    obstacles = Obstacles(circles=[(1.0, 1.0, 0.2)])
    dwa = DynamicWindow(goal=[2.0, 0.0], obstacles=obstacles, max_moving=1)
    stepper = Stepper(dwa)

    def step(pose, velocity=None, moving=None, path=None):
        stepper.fix("pose", pose)
        if velocity is not None:
            stepper.fix("velocity", velocity)
        stepper.fix("obstacles", np.zeros(5) if moving is None else moving)
        if path is not None:
            stepper.fix("path", path)
        return stepper.step()

    command, status = step([0.0, 0.0, 0.0])
    assert status == DwaStatus.OK and command[0] > 0
    for bad in (
        dict(pose=[np.nan, 0.0, 0.0]),
        dict(pose=[0.0, 0.0, 0.0], velocity=[np.inf, 0.0]),
        dict(pose=[0.0, 0.0, 0.0], velocity=[0.0, 0.0], moving=[1.0, np.nan, 0.2, 0, 0]),
        dict(pose=[0.0, 0.0, 0.0], velocity=[0.0, 0.0], path=np.array([[0.0, np.nan]])),
        dict(pose=[0.0, 0.0, 0.0], velocity=[0.0, 0.0], path=np.zeros((3, 3))),
    ):
        command, status = step(**bad)
        assert status == DwaStatus.INVALID_INPUT
        np.testing.assert_array_equal(command, 0.0)
    command, status = step([0.0, 0.0, 0.0], [0.0, 0.0], path=np.array([[0.0, 0.0], [1.0, 0.0]]))
    assert status == DwaStatus.OK


def test_no_admissible_candidate_brakes_at_the_limit():
    # At full speed 0.1 m from a wall: nothing in the window can stop in time.
    config = DwaConfig()
    wall = Obstacles(segments=[((0.35, -2.0), (0.35, 2.0))])
    stepper = Stepper(DynamicWindow(config, goal=[2.0, 0.0], obstacles=wall))
    stepper.fix("pose", [0.0, 0.0, 0.0])
    stepper.fix("velocity", [0.5, 0.3])
    command, status = stepper.step()
    assert status == DwaStatus.NO_ADMISSIBLE
    # Braking along the current curve: v at the deceleration limit, ω/v kept (0.6 /m).
    v = 0.5 - config.a_max * PERIOD
    np.testing.assert_allclose(command, [v, 0.3 * v / 0.5], atol=1e-15)
    assert stepper.dwa.GetOutputPort("score").Eval(stepper.context)[0] == 0.0


def test_measured_velocity_centres_the_window():
    config = DwaConfig()
    stepper = Stepper(DynamicWindow(config, goal=[2.0, 0.0]))
    stepper.fix("pose", [0.0, 0.0, 0.0])
    stepper.fix("velocity", [0.3, -0.4])
    (v, w), _ = stepper.step()
    assert abs(v - 0.3) <= config.a_max * PERIOD + 1e-12
    assert abs(w + 0.4) <= config.alpha_max * PERIOD + 1e-12


def test_goal_latch_and_a_new_path_releases_it():
    stepper = Stepper(DynamicWindow(goal=[0.02, 0.0]))
    stepper.fix("pose", [0.0, 0.0, 0.0])
    assert stepper.step()[1] == DwaStatus.GOAL_REACHED
    stepper.fix("pose", [-1.0, 0.0, 0.0])  # pushed away: still latched, at rest
    command, status = stepper.step()
    assert status == DwaStatus.GOAL_REACHED
    np.testing.assert_array_equal(command, 0.0)
    stepper.fix("path", np.array([[-1.0, 0.0], [1.0, 0.0]]))  # a new goal
    assert stepper.step()[1] == DwaStatus.OK


def test_moving_obstacle_crossing_is_avoided():
    source = MovingObstacleSource([(1.0, 1.2, 0.25)], [(0.0, -0.4)])  # crosses the way

    def extra(builder, dwa):
        builder.AddSystem(source)
        builder.Connect(source.get_output_port(), dwa.GetInputPort("obstacles"))

    dwa = DynamicWindow(goal=[2.5, 0.0], max_moving=1)
    logs = simulate(dwa, [0.0, 0.0, 0.0], 9.0, extra=extra)
    t, pose = logs["pose"]
    rows = np.array([source.at(ti)[0] for ti in t])
    gap = np.hypot(*(pose[:, :2] - rows[:, :2]).T) - rows[:, 2]
    assert gap.min() > RADIUS
    assert first_time(logs["status"], DwaStatus.GOAL_REACHED) is not None


def test_path_geometry_projection_and_lookahead_point():
    path = PathGeometry([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 2.0]])
    assert len(path.points) == 3 and path.length == pytest.approx(3.0)
    distance, arc = path.project([[0.5, 0.3], [1.4, 1.5], [-1.0, 0.0]])
    np.testing.assert_allclose(distance, [0.3, 0.4, 1.0])
    np.testing.assert_allclose(arc, [0.5, 2.5, 0.0])
    np.testing.assert_allclose(path.at(1.5), [1.0, 0.5])
    np.testing.assert_allclose(path.at(9.0), [1.0, 2.0])


def test_configuration_errors_name_the_field():
    with pytest.raises(ValueError, match="v_min must be finite and <= 0"):
        DwaConfig(v_min=0.1)
    with pytest.raises(ValueError, match="v_max must be finite and > 0"):
        DwaConfig(v_max=0.0)
    with pytest.raises(TypeError, match="v_samples must be an integer"):
        DwaConfig(v_samples=20.0)
    with pytest.raises(ValueError, match="omega_samples must be an integer >= 3"):
        DwaConfig(omega_samples=2)
    with pytest.raises(ValueError, match="horizon must be a multiple of rollout_step"):
        DwaConfig(horizon=1.0, rollout_step=0.3)
    with pytest.raises(ValueError, match=r"hysteresis must be in \[0, 1\)"):
        DwaConfig(hysteresis=1.0)
    with pytest.raises(ValueError, match="unknown weights \\['goal'\\]; valid: heading"):
        DwaConfig(weights={"goal": 1.0})
    with pytest.raises(ValueError, match="at least one weight"):
        DwaWeights(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(TypeError, match="unexpected keyword"):
        DwaConfig(horizont=1.0)
    assert DwaConfig(weights={"speed": 2.0}).weights == DwaWeights(speed=2.0)
    with pytest.raises(ValueError, match="give goal or path, not both"):
        DynamicWindow(goal=[1, 0], path=[[0, 0], [1, 0]])
    with pytest.raises(TypeError, match="obstacles must be an Obstacles"):
        DynamicWindow(goal=[1, 0], obstacles=[(1, 1, 0.2)])
    with pytest.raises(ValueError, match="period must not exceed the horizon"):
        DynamicWindow(goal=[1, 0], period=2.0)
    with pytest.raises(ValueError, match="goal must have shape"):
        DynamicWindow(goal=[1, 0, 0])


def test_braking_keeps_the_curve_it_checked():
    # An independent check's world (seed 11, sixth draw): with each axis braked on its own
    # the turn rate reached 0 in 3 steps while v needed 29, the robot braked along a
    # straight line instead of the arc it had checked, and went 1.8 cm into a circle.
    rng = np.random.default_rng(11)
    for _ in range(6):
        circles = np.column_stack(
            [rng.uniform(0.8, 5.2, 12), rng.uniform(-1.0, 1.0, 12), rng.uniform(0.08, 0.25, 12)]
        )
        goal = np.array([6.0, rng.uniform(-0.8, 0.8)])
    keep = np.hypot(circles[:, 0], circles[:, 1]) - circles[:, 2] > 0.4
    keep &= np.hypot(*(circles[:, :2] - goal).T) - circles[:, 2] > 0.4
    obstacles = Obstacles(
        circles=circles[keep],
        polygons=[[(2.5, 1.2), (3.5, 1.2), (3.0, 0.7)]],
        segments=[((0.5, -1.3), (5.5, -1.3))],
    )
    config = DwaConfig(v_min=-0.2, v_max=1.0, robot_radius=0.15, a_max=0.5)
    out = simulate(DynamicWindow(config, goal=goal, obstacles=obstacles), [0, 0, 0], 15.0)
    _, status = out["status"]
    assert np.any(status[:, 0] == DwaStatus.NO_ADMISSIBLE)  # the braking case happened
    pose = out["pose"][1]
    assert true_distance(pose[:, :2], obstacles) >= config.robot_radius
