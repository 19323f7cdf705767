"""Limits, velocity smoother, command watchdog and collision monitor: exact ramps against
closed forms and a brute-force Nav2 profile, stale-stream timing in simulated time,
zone intersection against shapely, approach time to collision against closed forms,
safe outputs on bad input, configuration errors."""

import math

import numpy as np
import pytest
import shapely
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Multiplexer
from shapely import affinity
from shapely.geometry import LineString, Point, Polygon

from modelfirst.systems.safety.collision_monitor import (
    CollisionMonitor,
    MonitorStatus,
    Zone,
    poses_along,
    segments_intersect,
    time_to_collision,
    zone_intersects,
)
from modelfirst.systems.safety.geometry import MovingObstacleSource, Obstacles
from modelfirst.systems.safety.limits import (
    MakeCommandSaturation,
    SmootherStatus,
    VelocitySmoother,
    VelocitySmootherConfig,
)
from modelfirst.systems.safety.watchdog import CommandStamp, CommandWatchdog, WatchdogStatus

T = 1 / 16  # update period of the smoother tests [s] (binary: every ramp value is exact)


def step_block(block, inputs, steps, period):
    """Run ``block`` for ``steps`` updates; ``inputs(k)`` -> {port: value} fixed before
    update k (at k·period). Returns {output port: array (steps, size)} read after each
    update (at (k + ½)·period, before the next one)."""
    simulator = Simulator(block)
    context = simulator.get_mutable_context()
    names = [block.get_output_port(i).get_name() for i in range(block.num_output_ports())]
    out = {name: [] for name in names}
    for k in range(steps):
        for name, value in inputs(k).items():
            block.GetInputPort(name).FixValue(context, np.atleast_1d(value))
        simulator.AdvanceTo((k + 0.5) * period)
        for name in names:
            out[name].append(block.GetOutputPort(name).Eval(context).copy())
    return {name: np.array(values) for name, values in out.items()}


def trace(diagram, systems_ports, steps, period):
    """Read (system, port name) outputs of a diagram after each of ``steps`` updates."""
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    out = [[] for _ in systems_ports]
    for k in range(steps):
        simulator.AdvanceTo((k + 0.5) * period)
        for i, (system, name) in enumerate(systems_ports):
            sub = system.GetMyContextFromRoot(context)
            out[i].append(system.GetOutputPort(name).Eval(sub).copy())
    return [np.array(values) for values in out]


# --- saturation -----------------------------------------------------------------------


def test_command_saturation_is_drakes_clamp_with_named_ports(rng):
    lower, upper = np.array([-0.5, -2.0]), np.array([0.4, 1.5])
    limit = MakeCommandSaturation(lower, upper)
    assert limit.GetInputPort("command").size() == 2
    context = limit.CreateDefaultContext()
    for u in rng.uniform(-3, 3, (20, 2)):
        limit.GetInputPort("command").FixValue(context, u)
        np.testing.assert_array_equal(
            limit.GetOutputPort("command").Eval(context), np.clip(u, lower, upper)
        )
    with pytest.raises(ValueError, match="lower must be <= upper"):
        MakeCommandSaturation([1.0, 0.0], [0.0, 1.0])


# --- velocity smoother ----------------------------------------------------------------


def nav2_profile(commands, config, period, measured=None):
    """Brute-force oracle: Nav2's smootherTimer written out axis by axis, scalar
    if/else (no vector code shared with the block)."""
    n = len(config.max_velocity)
    last = [0.0] * n
    outputs = []
    for k, command in enumerate(commands):
        current = list(measured[k]) if measured is not None else list(last)
        target = [
            min(max(command[i], config.min_velocity[i]), config.max_velocity[i]) for i in range(n)
        ]
        bands = []
        for i in range(n):
            if abs(target[i]) >= abs(current[i]) and target[i] * current[i] >= 0.0:
                bands.append(config.max_accel[i] * period)
            else:
                bands.append(-config.max_decel[i] * period)
        eta = 1.0
        if config.scale_velocities:
            for i in range(n):
                dv = target[i] - current[i]
                if dv > bands[i]:
                    eta = min(eta, bands[i] / dv)
                elif dv < -bands[i]:
                    eta = min(eta, -bands[i] / dv)
        out = []
        for i in range(n):
            dv = eta * (target[i] - current[i])
            out.append(current[i] + min(max(dv, -bands[i]), bands[i]))
        last = out
        outputs.append(
            [0.0 if abs(out[i]) < config.deadband_velocity[i] else out[i] for i in range(n)]
        )
    return np.array(outputs)


def test_smoother_step_is_the_exact_trapezoid_with_decel_through_zero():
    config = VelocitySmootherConfig(max_accel=(1.0, 2.0), max_decel=(-2.0, -4.0))
    smoother = VelocitySmoother(config, period=T)
    commands = [(0.5, 0.0)] * 12 + [(-0.25, 0.0)] * 12
    out = step_block(smoother, lambda k: {"command": commands[k]}, len(commands), T)
    v = out["command"][:, 0]
    # Ramp up at a·T = 1/16 per update: min((k + 1)/16, 0.5), exact in binary.
    np.testing.assert_array_equal(v[:12], np.minimum((np.arange(12) + 1) / 16, 0.5))
    # Slowing (and the step that reaches zero) at |d|·T = 1/8; from zero the speed
    # grows again: accel 1/16 per update, to −0.25 (Nav2's rule).
    np.testing.assert_array_equal(
        v[12:],
        [0.375, 0.25, 0.125, 0.0, -0.0625, -0.125, -0.1875, -0.25, -0.25, -0.25, -0.25, -0.25],
    )
    assert np.all(np.abs(np.diff(np.r_[0.0, v])) <= 2.0 * T)
    status = out["status"][:, 0]
    assert status[0] == SmootherStatus.LIMITED and status[9] == SmootherStatus.OK


def test_smoother_matches_the_brute_force_nav2_profile_on_random_commands(rng):
    for scale in (False, True):
        config = VelocitySmootherConfig(
            max_velocity=(0.6, 2.0),
            min_velocity=(-0.3, -2.0),
            max_accel=(1.5, 3.0),
            max_decel=(-2.5, -5.0),
            deadband_velocity=(0.02, 0.05),
            scale_velocities=scale,
        )
        # Piecewise-constant random commands (held 1–10 updates), some beyond the bounds.
        commands = np.repeat(rng.uniform([-0.8, -3], [0.8, 3], (40, 2)), 5, axis=0)
        smoother = VelocitySmoother(config, period=1 / 64)
        out = step_block(smoother, lambda k, c=commands: {"command": c[k]}, len(commands), 1 / 64)
        np.testing.assert_allclose(
            out["command"], nav2_profile(commands, config, 1 / 64), rtol=0, atol=1e-12
        )
        changes = np.abs(np.diff(np.vstack([[0, 0], out["command"]]), axis=0))
        # Deadband jumps aside, no axis changes faster than its largest rate.
        assert np.all(changes <= np.array([2.5, 5.0]) / 64 + np.array([0.02, 0.05]) + 1e-12)


def test_smoother_deadband_zeroes_small_outputs_without_sticking_at_zero():
    # Nav2 issue #3699: a deadband above a·T kept the open-loop output at 0 forever.
    config = VelocitySmootherConfig(max_accel=(1.0, 1.0), deadband_velocity=(0.1, 0.0))
    smoother = VelocitySmoother(config, period=T)
    out = step_block(smoother, lambda k: {"command": (0.5, 0.0)}, 10, T)
    v = out["command"][:, 0]
    np.testing.assert_array_equal(
        v, [0.0, 0.125, 0.1875, 0.25, 0.3125, 0.375, 0.4375, 0.5, 0.5, 0.5]
    )
    assert out["status"][0, 0] == SmootherStatus.LIMITED
    assert out["status"][-1, 0] == SmootherStatus.OK


def test_scale_velocities_keeps_the_commanded_curvature_from_rest():
    # From rest to (0.5 m/s, 2 rad/s): v alone would take 8 updates, ω 16. Scaled, both
    # arrive together after 16 and ω/v = 4 on every output; unscaled, ω/v drifts.
    accel = (1.0, 2.0)
    scaled = VelocitySmoother(
        VelocitySmootherConfig(max_accel=accel, scale_velocities=True), period=T
    )
    plain = VelocitySmoother(VelocitySmootherConfig(max_accel=accel), period=T)
    a = step_block(scaled, lambda k: {"command": (0.5, 2.0)}, 20, T)["command"]
    b = step_block(plain, lambda k: {"command": (0.5, 2.0)}, 20, T)["command"]
    np.testing.assert_allclose(a[:, 1] / a[:, 0], 4.0, rtol=1e-12)
    np.testing.assert_allclose(a[:16, 0], 0.5 * (np.arange(16) + 1) / 16, rtol=1e-12)
    np.testing.assert_array_equal(a[15], [0.5, 2.0])
    assert np.ptp(b[:, 1] / b[:, 0]) > 1.0


def test_closed_loop_starts_each_step_from_the_measured_velocity():
    config = VelocitySmootherConfig(max_accel=(1.0, 1.0), feedback="CLOSED_LOOP")
    smoother = VelocitySmoother(config, period=T)
    out = step_block(smoother, lambda k: {"command": (0.5, 0.0), "velocity": (0.2, 0.0)}, 5, T)
    # Not accumulating: every update is measured + a·T.
    np.testing.assert_allclose(out["command"][:, 0], 0.2 + T, rtol=1e-15)


def _stamped(block_factory, *, stop_time, resume_time=np.inf, command=(0.5, -1.0), period=T):
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(np.array(command, float)))
    stamp = builder.AddSystem(
        CommandStamp(period=period, stop_time=stop_time, resume_time=resume_time)
    )
    block = builder.AddSystem(block_factory())
    builder.Connect(source.get_output_port(), stamp.GetInputPort("command"))
    builder.Connect(stamp.GetOutputPort("command"), block.GetInputPort("command"))
    builder.Connect(stamp.GetOutputPort("stamp"), block.GetInputPort("stamp"))
    return builder.Build(), block


def test_smoother_timeout_ramps_to_zero_from_the_first_update_after_stamp_plus_timeout():
    timeout, t_s = 0.25, 1.0  # the last sample is at t_s (stop_time)
    config = VelocitySmootherConfig(
        max_accel=(8.0, 8.0), max_decel=(-1.0, -2.0), velocity_timeout=timeout
    )
    diagram, smoother = _stamped(lambda: VelocitySmoother(config, period=T), stop_time=t_s)
    steps = 48
    command, status = trace(diagram, [(smoother, "command"), (smoother, "status")], steps, T)
    times = np.arange(steps) * T
    k_b = int(np.argmax(times - t_s > timeout))  # first update with now − stamp > timeout
    assert times[k_b] == t_s + timeout + T
    assert np.all(status[1:k_b, 0] != SmootherStatus.TIMEOUT)
    assert status[0, 0] == SmootherStatus.TIMEOUT  # t = 0: nothing received yet (NaN stamp)
    np.testing.assert_array_equal(command[8:k_b], np.tile([0.5, -1.0], (k_b - 8, 1)))
    j = np.arange(steps - k_b)
    expected = np.column_stack(
        [np.maximum(0.5 - (j + 1) * T, 0.0), -np.maximum(1.0 - 2.0 * (j + 1) * T, 0.0)]
    )
    np.testing.assert_array_equal(command[k_b:], expected)
    assert np.all(status[k_b:, 0] == SmootherStatus.TIMEOUT)


def test_smoother_nan_command_decelerates_to_zero_and_reports_invalid_input():
    config = VelocitySmootherConfig(max_accel=(8.0, 8.0), max_decel=(-1.0, -1.0))
    smoother = VelocitySmoother(config, period=T)
    commands = [(0.5, 0.25)] * 4 + [(np.nan, 0.0)] * 12
    out = step_block(smoother, lambda k: {"command": commands[k]}, len(commands), T)
    j = np.arange(12)
    np.testing.assert_array_equal(out["command"][4:, 0], np.maximum(0.5 - (j + 1) * T, 0.0))
    np.testing.assert_array_equal(out["command"][4:, 1], np.maximum(0.25 - (j + 1) * T, 0.0))
    assert np.all(out["status"][4:, 0] == SmootherStatus.INVALID_INPUT)
    # CLOSED_LOOP with a NaN measurement: the same safe deceleration.
    closed = VelocitySmoother(
        VelocitySmootherConfig(max_decel=(-1.0, -1.0), feedback="CLOSED_LOOP"), period=T
    )
    out = step_block(closed, lambda k: {"command": (0.3, 0.0), "velocity": (np.nan, 0.0)}, 3, T)
    assert np.all(out["status"][:, 0] == SmootherStatus.INVALID_INPUT)
    np.testing.assert_array_equal(out["command"], 0.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"max_decel": (2.5, -3.2)}, "max_decel must be < 0"),
        ({"max_accel": (0.0, 1.0)}, "max_accel must be > 0"),
        ({"feedback": "closed"}, "valid: OPEN_LOOP, CLOSED_LOOP"),
        ({"min_velocity": (1.0, -1.0)}, "min_velocity must be <= max_velocity"),
        ({"max_accel": (1.0, 1.0, 1.0)}, r"max_accel must have shape \(2,\)"),
        ({"velocity_timeout": 0.0}, "velocity_timeout must be"),
    ],
)
def test_smoother_config_errors_say_expected_and_found(kwargs, match):
    with pytest.raises(ValueError, match=match):
        VelocitySmootherConfig(**kwargs)


# --- watchdog -------------------------------------------------------------------------

P = 1 / 64  # watchdog period


@pytest.mark.parametrize("stop_time", [1.0, 1.0 + 1 / 128, 1.3])
def test_watchdog_brakes_from_the_first_update_after_stamp_plus_timeout(stop_time):
    timeout, decel, v0 = 0.2, np.array([1.0, 2.0]), np.array([0.5, -1.0])
    diagram, watchdog = _stamped(
        lambda: CommandWatchdog(timeout=timeout, period=P, decel=decel),
        stop_time=stop_time,
        command=v0,
        period=P,
    )
    steps = 160
    command, status = trace(diagram, [(watchdog, "command"), (watchdog, "status")], steps, P)
    times = np.arange(steps) * P
    t_s = math.floor(stop_time / P) * P  # the last sample
    k_b = int(np.argmax(times - t_s > timeout))
    assert timeout < times[k_b] - t_s <= timeout + P  # the documented worst-case latency
    assert status[0, 0] == WatchdogStatus.NEVER_RECEIVED and np.all(command[0] == 0.0)
    assert np.all(status[1:k_b, 0] == WatchdogStatus.OK)
    np.testing.assert_array_equal(command[1:k_b], np.tile(v0, (k_b - 1, 1)))
    j = np.arange(steps - k_b)[:, None]
    expected = np.sign(v0) * np.maximum(np.abs(v0) - decel * (j + 1) * P, 0.0)
    np.testing.assert_array_equal(command[k_b:], expected)
    assert np.all(status[k_b:, 0] == WatchdogStatus.STALE)
    # Each axis is zero from t_b + v0/decel − P (exact multiples here), i.e. no later
    # than v0/decel after the stream went stale (t_s + timeout).
    for axis in range(2):
        k_zero = k_b + round(abs(v0[axis]) / decel[axis] / P) - 1
        assert command[k_zero, axis] == 0.0 and command[k_zero - 1, axis] != 0.0
        assert times[k_zero] <= t_s + timeout + abs(v0[axis]) / decel[axis]


@pytest.mark.parametrize("recover_count", [1, 3])
def test_watchdog_recovers_when_fresh_commands_return(recover_count):
    resume = 1.5
    diagram, watchdog = _stamped(
        lambda: CommandWatchdog(timeout=0.125, period=P, decel=None, recover_count=recover_count),
        stop_time=1.0,
        resume_time=resume,
        period=P,
    )
    steps = 112
    command, status = trace(diagram, [(watchdog, "command"), (watchdog, "status")], steps, P)
    times = np.arange(steps) * P
    k_b = int(np.argmax(times - 1.0 > 0.125))
    assert np.all(status[recover_count:k_b, 0] == WatchdogStatus.OK)
    assert np.all(command[k_b:][times[k_b:] <= resume] == 0.0)  # decel None: zero at once
    # The first fresh stamp (resume) is read one update later; recover_count of them.
    k_ok = round(resume / P) + recover_count
    assert np.all(status[k_b:k_ok, 0] == WatchdogStatus.STALE)
    assert np.all(status[k_ok:, 0] == WatchdogStatus.OK)
    np.testing.assert_array_equal(command[k_ok:], np.tile([0.5, -1.0], (steps - k_ok, 1)))
    # From the start, the first fresh sample also needs recover_count samples.
    assert np.all(status[:recover_count, 0] == WatchdogStatus.NEVER_RECEIVED)
    assert status[recover_count, 0] == WatchdogStatus.OK


def test_watchdog_nan_command_brakes_with_invalid_input():
    watchdog = CommandWatchdog(timeout=0.1, period=P, decel=(1.0, 1.0))
    commands = [(0.25, 0.5)] * 3 + [(np.nan, 0.5)] * 6
    out = step_block(watchdog, lambda k: {"command": commands[k], "stamp": k * P}, len(commands), P)
    assert np.all(out["status"][:3, 0] == WatchdogStatus.OK)
    assert np.all(out["status"][3:, 0] == WatchdogStatus.INVALID_INPUT)
    j = np.arange(6)[:, None]
    np.testing.assert_array_equal(
        out["command"][3:], np.maximum(np.array([0.25, 0.5]) - (j + 1) * P, 0.0)
    )
    # A NaN stamp after fresh ones is stale; before any, never received.
    out = step_block(watchdog, lambda k: {"command": (0.25, 0.5), "stamp": np.nan}, 2, P)
    assert np.all(out["status"][:, 0] == WatchdogStatus.NEVER_RECEIVED)
    np.testing.assert_array_equal(out["command"], 0.0)


def test_watchdog_and_stamp_errors():
    with pytest.raises(ValueError, match=r"decel must have shape \(3,\)"):
        CommandWatchdog(3)
    with pytest.raises(ValueError, match="decel must be > 0"):
        CommandWatchdog(decel=(1.0, -1.0))
    with pytest.raises(ValueError, match="recover_count must be a positive integer"):
        CommandWatchdog(recover_count=0)
    with pytest.raises(ValueError, match="resume_time must be >= stop_time"):
        CommandStamp(period=P, stop_time=2.0, resume_time=1.0)


# --- collision monitor: predicates against shapely --------------------------------------


def _random_polygon(rng, centre, scale):
    """A simple (star-shaped) polygon with 3–7 vertices, convex or not."""
    m = int(rng.integers(3, 8))
    angles = np.sort(rng.uniform(0, 2 * np.pi, m))
    while np.max(np.diff(np.r_[angles, angles[0] + 2 * np.pi])) >= np.pi:
        angles = np.sort(rng.uniform(0, 2 * np.pi, m))  # keep the centre inside
    radii = scale * rng.uniform(0.3, 1.0, m)
    return np.asarray(centre) + np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])


def test_zone_obstacle_intersection_matches_shapely_on_500_random_pairs(rng):
    counts, contained = {}, {}
    checked = 0
    while checked < 500:
        pose = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi)]
        circle_zone = rng.random() < 0.4
        if circle_zone:
            zone = Zone("z", "stop", float(rng.uniform(0.2, 1.0)))
            zone_world = None
        else:
            zone = Zone("z", "stop", _random_polygon(rng, rng.uniform(-0.3, 0.3, 2), 1.0))
            zone_world = affinity.translate(
                affinity.rotate(Polygon(zone.shape), pose[2], origin=(0, 0), use_radians=True),
                *pose[:2],
            )
        kind = ["circle", "polygon", "segment"][int(rng.integers(3))]
        # A third of the obstacles near the robot, from tiny to large: containment
        # either way (no edge crossing) must count too.
        near = rng.random() < 1 / 3
        centre = pose[:2] + rng.uniform(-0.1, 0.1, 2) if near else rng.uniform(-1.6, 1.6, 2)
        size = float(rng.choice([0.05, 3.0])) if near else float(rng.uniform(0.2, 1.0))
        if kind == "circle":
            r = 0.6 * size
            obstacles = Obstacles(circles=[(*centre, r)])
            geometry, margin = Point(centre), r
        elif kind == "polygon":
            vertices = _random_polygon(rng, centre, size)
            obstacles = Obstacles(polygons=[vertices])
            geometry, margin = Polygon(vertices), 0.0
        else:
            ends = centre + size * rng.uniform(-1, 1, (2, 2))
            obstacles = Obstacles(segments=[ends])
            geometry, margin = LineString(ends), 0.0
        zone_geometry = Point(pose[:2]).buffer(zone.shape) if circle_zone else zone_world
        nested = "zone in obstacle" if zone_geometry.within(geometry) else None
        nested = "obstacle in zone" if zone_geometry.contains(geometry) else nested
        if circle_zone:  # a disc: distance from its centre against the radii
            gap = Point(pose[:2]).distance(geometry) - zone.shape - margin
        elif margin > 0.0:  # a circle obstacle: distance from its centre
            gap = zone_world.distance(geometry) - margin
        elif shapely.intersects(zone_world, geometry):  # how deep the overlap is
            common = shapely.intersection(zone_world, geometry)
            gap = -(common.area if kind == "polygon" else common.length)
        else:
            gap = zone_world.distance(geometry)
        if abs(gap) < 1e-9:
            continue  # a tangency: round-off decides, the oracle cannot
        expected = gap <= 0.0
        (hit,) = zone.intersects(obstacles, pose)
        assert hit == expected, (kind, circle_zone, pose, gap)
        # The block's pre-filter (bounding circles) never hides a hit.
        _, status, _ = CollisionMonitor([zone], obstacles=obstacles).evaluate(pose, (0.3, 0.1))
        assert (status == MonitorStatus.STOP) == expected
        key = (circle_zone, kind, bool(expected))
        counts[key] = counts.get(key, 0) + 1
        if nested:
            contained[circle_zone, kind, nested] = contained.get((circle_zone, kind, nested), 0) + 1
        checked += 1
    # Every zone kind × obstacle kind, hit and miss, was exercised, and the nestings
    # without an edge crossing.
    assert len(counts) == 12 and min(counts.values()) >= 10
    for key in [
        (False, "polygon", "zone in obstacle"),
        (False, "polygon", "obstacle in zone"),
        (False, "segment", "obstacle in zone"),
        (False, "circle", "obstacle in zone"),
        (True, "polygon", "zone in obstacle"),
    ]:
        assert contained.get(key, 0) >= 3, key


def test_segment_predicate_counts_touching_and_collinear_overlap():
    a, b = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    cases = [
        ((0.5, -1.0), (0.5, 1.0), True),  # crossing
        ((1.0, 0.0), (2.0, 1.0), True),  # touching at an endpoint
        ((0.5, 0.0), (2.0, 0.0), True),  # collinear overlap
        ((1.5, 0.0), (2.0, 0.0), False),  # collinear, disjoint
        ((0.5, 0.1), (2.0, 1.0), False),
    ]
    for c, d, expected in cases:
        assert bool(segments_intersect(a, b, np.array(c), np.array(d))) == expected
    with pytest.raises(ValueError, match="simple polygon"):
        Zone("bow", "stop", [(0, 0), (3, 1), (3, 0), (0, 2)])


# --- collision monitor: actions ---------------------------------------------------------


def test_obstacle_in_slowdown_then_stop_zone_scales_then_zeroes_the_command():
    # A circle of radius r = 0.1 approaches the robot along −x at 0.5 m/s from x = 2.
    zones = [
        Zone("slow", "slowdown", 1.0, slowdown_ratio=0.25),
        Zone("stop", "stop", [(0.4, 0.3), (-0.2, 0.3), (-0.2, -0.3), (0.4, -0.3)]),
    ]
    monitor = CollisionMonitor(zones, max_moving=2, period=P)
    builder = DiagramBuilder()
    builder.AddSystem(monitor)
    obstacles = builder.AddSystem(MovingObstacleSource([(2.0, 0.0, 0.1)], [(-0.5, 0.0)]))
    # The second slot is padding: an empty row (radius 0).
    pad = builder.AddSystem(ConstantVectorSource(np.zeros(5)))
    mux = builder.AddSystem(Multiplexer([5, 5]))
    builder.Connect(obstacles.get_output_port(), mux.get_input_port(0))
    builder.Connect(pad.get_output_port(), mux.get_input_port(1))
    builder.Connect(mux.get_output_port(), monitor.GetInputPort("obstacles"))
    pose = builder.AddSystem(ConstantVectorSource(np.zeros(3)))
    command = builder.AddSystem(ConstantVectorSource(np.array([0.4, 0.2])))
    builder.Connect(pose.get_output_port(), monitor.GetInputPort("pose"))
    builder.Connect(command.get_output_port(), monitor.GetInputPort("command"))
    diagram = builder.Build()
    steps = 256
    out, status, zone = trace(
        diagram, [(monitor, "command"), (monitor, "status"), (monitor, "action_zone")], steps, P
    )
    times = np.arange(steps) * P
    x = 2.0 - 0.5 * times
    slow = x - 0.1 <= 1.0  # circle–circle: centre distance ≤ R + r
    stop = x - 0.1 <= 0.4  # the front edge of the stop box
    assert slow.any() and stop.any() and (~slow).any()
    expected = np.where(stop[:, None], 0.0, np.where(slow[:, None], 0.25, 1.0)) * [0.4, 0.2]
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-15)
    codes = np.where(stop, MonitorStatus.STOP, np.where(slow, MonitorStatus.SLOWDOWN, 0))
    np.testing.assert_array_equal(status[:, 0], codes)
    np.testing.assert_array_equal(zone[:, 0], np.where(stop, 1, np.where(slow, 0, -1)))


@pytest.mark.parametrize("footprint", [0.25, [(0.3, 0.2), (-0.2, 0.2), (-0.2, -0.2), (0.3, -0.2)]])
def test_approach_time_to_a_wall_is_distance_over_speed(footprint):
    horizon, step = 2.0, 0.1
    zone = Zone(
        "fp", "approach", footprint, time_before_collision=horizon, simulation_time_step=step
    )
    front = 0.25 if zone.is_circle else 0.3
    wall = Obstacles(segments=[((1.2, -3.0), (1.2, 3.0))])
    monitor = CollisionMonitor([zone], obstacles=wall)
    tolerance = step / 16**5  # the refinement's resolution
    for v in (0.7, 0.8, 1.5):
        expected = (1.2 - front) / v
        t_c = time_to_collision(zone, (0.0, 0.0, 0.0), (v, 0.0), wall)
        assert expected - tolerance <= t_c <= expected  # the last free time
        safe, status, index = monitor.evaluate((0.0, 0.0, 0.0), (v, 0.0))
        # Scaled so that the time to collision becomes the horizon: v·t_c/T.
        assert v * (expected - tolerance) / horizon <= safe[0] <= v * expected / horizon
        assert safe[1] == 0.0 and status == MonitorStatus.APPROACH and index == 0
    # Beyond the horizon: no action; already touching: zero; moving away: no action.
    assert time_to_collision(zone, (0.0, 0.0, 0.0), (0.3, 0.0), wall) == np.inf
    assert monitor.evaluate((0.0, 0.0, 0.0), (0.3, 0.0))[1] == MonitorStatus.CLEAR
    assert time_to_collision(zone, (1.0, 0.0, 0.0), (0.3, 0.0), wall) == 0.0
    assert time_to_collision(zone, (0.0, 0.0, 0.0), (-1.0, 0.0), wall) == np.inf
    if zone.is_circle:  # on an arc of radius ρ: the centre reaches x = 1.2 − R at ρ sin(ωt)
        v, w = 0.8, 0.3
        expected = np.arcsin((1.2 - front) / (v / w)) / w
        t_c = time_to_collision(zone, (0.0, 0.0, 0.0), (v, w), wall)
        assert expected - tolerance <= t_c <= expected + 1e-12
        safe, status, _ = monitor.evaluate((0.0, 0.0, 0.0), (v, w))
        np.testing.assert_allclose(safe, np.array([v, w]) * expected / horizon, rtol=1e-6)


def test_approach_along_an_arc_matches_the_chord_closed_form():
    # Footprint circle R on an arc of radius ρ = v/ω; an obstacle circle r centred on the
    # arc at angle φ: contact when the chord 2ρ sin((φ − ωt)/2) equals R + r.
    R, r, v, w, phi = 0.2, 0.1, 0.6, 0.5, 0.9
    rho = v / w
    centre = np.array([0.0, rho])  # the turn's centre for a robot at the origin facing +x
    obstacle = centre + rho * np.array([np.sin(phi), -np.cos(phi)])
    expected = (phi - 2 * np.arcsin((R + r) / (2 * rho))) / w
    zone = Zone("fp", "approach", R, time_before_collision=3.0, simulation_time_step=0.1)
    circle = Obstacles(circles=[(*obstacle, r)])
    t_c = time_to_collision(zone, (0.0, 0.0, 0.0), (v, w), circle)
    assert expected - 0.1 / 16**5 <= t_c <= expected + 1e-12
    safe, status, _ = CollisionMonitor([zone], obstacles=circle).evaluate((0, 0, 0), (v, w))
    np.testing.assert_allclose(safe, np.array([v, w]) * expected / 3.0, rtol=1e-6)
    assert status == MonitorStatus.APPROACH
    # The exact arc: every pose is at distance ρ from the turn's centre.
    poses = poses_along((0.0, 0.0, 0.0), (v, w), np.linspace(0, 5, 11))
    np.testing.assert_allclose(np.hypot(*(poses[:, :2] - centre).T), rho, rtol=1e-12)


def test_limit_zone_clamps_keeping_curvature_and_most_restrictive_wins():
    obstacle = Obstacles(circles=[(0.5, 0.0, 0.1)])
    limit = Zone("limit", "limit", 1.0, linear_limit=0.2, angular_limit=0.3)
    slow = Zone("slow", "slowdown", 1.0, slowdown_ratio=0.6)
    monitor = CollisionMonitor([slow, limit], obstacles=obstacle)
    safe, status, index = monitor.evaluate((0.0, 0.0, 0.0), (0.4, 0.9))
    ratio = min(0.2 / 0.4, 0.3 / 0.9)  # < 0.6: the limit zone wins
    np.testing.assert_allclose(safe, np.array([0.4, 0.9]) * ratio, rtol=1e-15)
    assert status == MonitorStatus.LIMIT and index == 1
    safe, status, index = monitor.evaluate((0.0, 0.0, 0.0), (0.25, 0.1))
    np.testing.assert_allclose(safe, [0.15, 0.06], rtol=1e-15)  # slowdown (0.6) < 0.8
    assert status == MonitorStatus.SLOWDOWN and index == 0
    # Below both limits, the limit zone does not act.
    safe, status, _ = CollisionMonitor([limit], obstacles=obstacle).evaluate((0, 0, 0), (0.1, 0.1))
    np.testing.assert_array_equal(safe, [0.1, 0.1])
    assert status == MonitorStatus.CLEAR


def test_monitor_invalid_inputs_give_zero_and_invalid_input():
    monitor = CollisionMonitor([Zone("stop", "stop", 0.5)], max_moving=1, period=P)
    bad = [
        {"pose": (np.nan, 0, 0), "command": (0.3, 0.1), "obstacles": np.zeros(5)},
        {"pose": (0, 0, 0), "command": (0.3, np.inf), "obstacles": np.zeros(5)},
        {"pose": (0, 0, 0), "command": (0.3, 0.1), "obstacles": [5, 5, 0.1, np.nan, 0]},
    ]
    for inputs in bad:
        out = step_block(monitor, lambda k, inputs=inputs: inputs, 2, P)
        np.testing.assert_array_equal(out["command"], 0.0)
        assert np.all(out["status"][:, 0] == MonitorStatus.INVALID_INPUT)
        assert np.all(out["action_zone"][:, 0] == -1)
    # Good inputs again: the command passes (empty slot: radius 0).
    good = {"pose": (0, 0, 0), "command": (0.3, 0.1), "obstacles": np.zeros(5)}
    out = step_block(monitor, lambda k: good, 2, P)
    np.testing.assert_array_equal(out["command"], [[0.3, 0.1]] * 2)
    assert np.all(out["status"][:, 0] == MonitorStatus.CLEAR)


def test_zone_and_monitor_errors():
    with pytest.raises(ValueError, match="unknown action 'halt'; valid: stop, slowdown"):
        Zone("z", "halt")
    with pytest.raises(ValueError, match=r"slowdown_ratio must be in \[0, 1\]"):
        Zone("z", "slowdown", slowdown_ratio=1.5)
    with pytest.raises(ValueError, match="simulation_time_step must be <= time_before"):
        Zone("z", "approach", time_before_collision=0.1, simulation_time_step=0.2)
    with pytest.raises(ValueError, match="duplicates"):
        CollisionMonitor([Zone("a"), Zone("a")])
    with pytest.raises(TypeError, match="obstacles must be an Obstacles"):
        CollisionMonitor([Zone("a")], obstacles=[(0, 0, 1)])
    assert zone_intersects(0.5, Obstacles(circles=[(0.7, 0.0, 0.25)])).tolist() == [True]
