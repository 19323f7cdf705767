"""Regulated pure pursuit: closed forms of the law, fixed points of the closed loop,
goal/cusp/collision behaviour, replanning, bad input, configuration errors.

Tolerances: closed forms of one step are exact to round-off (1e-12); closed-loop results
are compared with continuous-time closed forms up to the effect of the 1/16 s sample and
hold (first order in v·T/L_d ≈ 6 %, measured ~2 %) and of the polyline approximation of a
circle (the carrot sits on a chord, at most h²/(8R) inside it).
"""

import math

import numpy as np
import pytest
import shapely
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.trajectories import PiecewisePolynomial

from modelfirst.systems.controllers.pure_pursuit import (
    MEMORY_FIELDS,
    PurePursuit,
    PurePursuitConfig,
    PurePursuitLaw,
    PursuitPath,
    PursuitStatus,
    approach_limited_speed,
    curvature_limited_speed,
    pursuit_curvature,
    pursuit_steering,
)
from modelfirst.systems.plants import Ackermann, Plant, Unicycle
from modelfirst.systems.safety.geometry import GridDistance, MovingObstacleSource, Obstacles
from modelfirst.systems.simulation import feedback, simulate_plant

FIELD = {name: k for k, name in enumerate(MEMORY_FIELDS)}
PERIOD = 1 / 16
PLAIN = PurePursuitConfig(  # the bare geometric law: no speed regulation, no rate limit
    use_regulated_linear_velocity_scaling=False, max_angular_accel=math.inf
)


def follow(model, controller, t_final, x0, session, *, extra=None):
    """Close the loop plant → pose → controller → command; log everything at 1/64 s."""
    outputs = ("status", "cross_track_error", "lookahead_point")

    def drive(builder, plant):
        ports = feedback(
            controller, measured="pose", controller_input="pose", logged_outputs=outputs
        )(builder, plant)
        if extra is not None:
            extra(builder, controller)
        return ports

    logs = simulate_plant(
        model, t_final, session=session, drive=drive, x0=x0, logged=("pose",), log_period=1 / 64
    )
    t = logs["pose"][0]
    out = {name: values for name, (_, values) in logs.items()}
    out["t"] = t
    out["status"] = out["status"][:, 0].round().astype(int)
    out["cross_track_error"] = out["cross_track_error"][:, 0]
    return out


def one_step(path, pose, *, config=PLAIN, memory=None, **kwargs):
    """One law step from a fresh memory (or ``memory``), as the block runs it."""
    law = PurePursuitLaw(config, **kwargs)
    prepared = path if isinstance(path, PursuitPath) else PursuitPath.from_array(path)
    start = law.initial_memory(prepared) if memory is None else memory
    return law.step(prepared, start, np.asarray(pose, float))


def circle(radius, turns=1.0, spacing=0.005, start=0.0):
    angles = start + np.linspace(0.0, 2 * np.pi * turns, int(2 * np.pi * turns * radius / spacing))
    return np.column_stack([radius * np.cos(angles), radius * np.sin(angles)])


# --------------------------------------------------------------------------------------
# The law, in closed form


def test_curvature_is_two_sin_alpha_over_lookahead(rng):
    poses = np.column_stack([rng.uniform(-5, 5, (200, 2)), rng.uniform(-np.pi, np.pi, 200)])
    alpha = rng.uniform(-np.pi, np.pi, 200)
    lookahead = rng.uniform(0.1, 2.0, 200)
    heading = poses[:, 2] + alpha
    carrots = poses[:, :2] + lookahead[:, None] * np.column_stack(
        [np.cos(heading), np.sin(heading)]
    )
    np.testing.assert_allclose(
        pursuit_curvature(poses, carrots), 2 * np.sin(alpha) / lookahead, rtol=1e-12, atol=1e-12
    )
    assert pursuit_curvature([0.0, 0.0, 0.0], [0.0, 0.0]) == 0.0  # carrot on the robot


def test_ackermann_steering_is_arctan_of_2L_sin_alpha_over_lookahead_then_saturates():
    car = Ackermann(wheelbase=0.3, steering_max=np.pi / 6)
    lookahead = 0.3
    alpha = np.linspace(-np.pi / 2, np.pi / 2, 181)
    carrots = lookahead * np.column_stack([np.cos(alpha), np.sin(alpha)])
    kappa = pursuit_curvature(np.zeros((181, 3)), carrots)
    phi = pursuit_steering(kappa, car.wheelbase, car.steering_max)
    exact = np.arctan(2 * car.wheelbase * np.sin(alpha) / lookahead)
    free = np.abs(exact) <= car.steering_max
    np.testing.assert_allclose(phi[free], exact[free], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(phi[~free], np.sign(exact[~free]) * car.steering_max)
    assert free.any() and (~free).any()


def test_one_step_on_a_line_commands_the_closed_form_arc():
    # Robot at (0, −e) heading +x, path the x axis: the carrot is the line point at L,
    # (√(L² − e²), 0), so sin α = e / L and ω = v · 2e / L².
    e, lookahead, speed = 0.1, 0.3, 0.3
    memory = one_step([[-1.0, 0.0], [5.0, 0.0]], [0.0, -e, 0.0])
    np.testing.assert_allclose(
        memory[FIELD["carrot_x"] : FIELD["carrot_y"] + 1],
        [math.sqrt(lookahead**2 - e**2), 0.0],
        atol=1e-15,
    )
    assert memory[FIELD["v"]] == speed
    assert memory[FIELD["turn"]] == pytest.approx(speed * 2 * e / lookahead**2, rel=1e-12)
    assert memory[FIELD["cross_track_error"]] == pytest.approx(e, rel=1e-12)
    assert memory[FIELD["status"]] == PursuitStatus.TRACKING


def test_curvature_regulation_gives_desired_times_radius_over_min_radius():
    # Robot on a circle of radius R, heading along it, carrot exactly on a vertex of the
    # polyline at chord L: the arc through it is the circle itself, κ = 1/R.
    R, config = 0.3, PurePursuitConfig(max_angular_accel=math.inf, lookahead_dist=0.3)
    vertices = 360
    step = 2 * np.pi / vertices
    angles = step * np.arange(vertices // 2)
    path = np.column_stack([R * np.cos(angles), R * np.sin(angles)])
    m = 57  # carrot on vertex m: chord 2R sin(mΔ/2)
    config = PurePursuitConfig(
        max_angular_accel=math.inf,
        lookahead_dist=2 * R * math.sin(m * step / 2),
        min_lookahead_dist=0.1,
        max_lookahead_dist=0.5,
    )
    memory = one_step(path, [R, 0.0, np.pi / 2], config=config)
    np.testing.assert_allclose(memory[[FIELD["carrot_x"], FIELD["carrot_y"]]], path[m], atol=1e-12)
    expected_v = config.desired_linear_vel * R / config.regulated_linear_scaling_min_radius
    assert expected_v > config.regulated_linear_scaling_min_speed  # the floor is not active
    assert memory[FIELD["v"]] == pytest.approx(expected_v, rel=1e-9)
    assert memory[FIELD["turn"]] == pytest.approx(expected_v / R, rel=1e-9)
    assert curvature_limited_speed(0.3, 1 / R, 0.45) == pytest.approx(expected_v, rel=1e-12)
    assert curvature_limited_speed(0.3, 1 / 0.5, 0.45) == 0.3  # R ≥ R_min: unchanged


def test_velocity_scaled_lookahead_is_clipped_speed_times_time():
    config = PurePursuitConfig(use_velocity_scaled_lookahead_dist=True, max_angular_accel=math.inf)
    law = PurePursuitLaw(config)
    path = PursuitPath.from_array([[-1.0, 0.0], [5.0, 0.0]])
    for speed, expected in [(0.05, 0.15), (0.2, 0.3), (1.0, 0.45)]:
        memory = law.initial_memory(path)
        memory[FIELD["v"]] = speed  # the last command sets the look-ahead
        out = law.step(path, memory, np.zeros(3))
        assert out[FIELD["carrot_x"]] == pytest.approx(expected, rel=1e-12)
        assert out[FIELD["carrot_y"]] == 0.0


def test_approach_slows_to_distance_over_scaling_dist_with_a_floor():
    config = PurePursuitConfig(max_angular_accel=math.inf)
    for distance in (0.25, 0.1, 0.04 + config.xy_goal_tolerance):
        out = one_step([[-1.0, 0.0], [1.0, 0.0]], [1.0 - distance, 0.0, 0.0], config=config)
        expected = max(0.3 * distance / 0.3, 0.05)
        assert out[FIELD["v"]] == pytest.approx(expected, rel=1e-12)
        assert out[FIELD["status"]] == PursuitStatus.APPROACHING
        assert approach_limited_speed(0.3, distance, distance, 0.3, 0.05) == pytest.approx(expected)
    far = one_step([[-1.0, 0.0], [1.0, 0.0]], [0.0, 0.0, 0.0], config=config)
    assert far[FIELD["v"]] == 0.3 and far[FIELD["status"]] == PursuitStatus.TRACKING


def test_carrot_past_the_end_is_on_the_extended_line_at_the_lookahead():
    # 0.1 m before the end, offset e: the carrot is not clamped to the end (which would
    # shrink the look-ahead to ~0.1 m and multiply κ by 9) but extended beyond it.
    e, lookahead = 0.05, 0.3
    out = one_step([[-1.0, 0.0], [1.0, 0.0]], [0.9, e, 0.0])
    carrot = out[[FIELD["carrot_x"], FIELD["carrot_y"]]]
    np.testing.assert_allclose(carrot, [0.9 + math.sqrt(lookahead**2 - e**2), 0.0], atol=1e-15)
    kappa = out[FIELD["turn"]] / out[FIELD["v"]]
    assert kappa == pytest.approx(-2 * e / lookahead**2, rel=1e-12)


def test_cost_regulation_scales_by_clearance_over_scaling_dist():
    config = PurePursuitConfig(
        use_cost_regulated_linear_velocity_scaling=True,
        regulated_linear_scaling_min_speed=0.0,
        max_angular_accel=math.inf,
    )
    # A wall segment 0.3 m to the side of the straight path, robot disc of radius 0.1:
    # clearance 0.2 m < 0.3 m → v = 0.3 · 0.2 / 0.3 (not in the way: no collision).
    wall = Obstacles(segments=[((-1.0, 0.3), (5.0, 0.3))])
    out = one_step([[-1.0, 0.0], [5.0, 0.0]], [0.0, 0.0, 0.0], config=config, obstacles=wall)
    assert out[FIELD["v"]] == pytest.approx(0.3 * 0.2 / 0.3, rel=1e-12)


# --------------------------------------------------------------------------------------
# Closed loop: fixed points and convergence


def test_circle_steady_state_is_the_path_circle(session):
    # Fixed point: a robot on a concentric circle of radius r, heading tangent, with the
    # carrot on the path circle (radius R) at distance L: y_r = (r² − R² + L²) / (2r) (law
    # of cosines), so κ = 2 y_r / L² = (r² − R² + L²) / (r L²). The robot stays on its
    # circle iff κ = 1/r ⇔ r² = R²: r = R (no steady offset with the carrot at L, unlike
    # the arc-length carrot with κ = 2 y_r / L_d²). It is attracting: r < R gives κ r < 1
    # (the robot drifts out), r > R gives κ r > 1. Polyline: carrot ≤ h²/(8R) = 3e-6 m in.
    R = 1.0
    out = follow(Unicycle(), PurePursuit(circle(R, 1.25)), 10.0, [0.99, 0.0, np.pi / 2], session)
    late = out["t"] > 7.5
    radius = np.hypot(out["pose"][late, 0], out["pose"][late, 1])
    np.testing.assert_allclose(radius, R, atol=2e-5)
    assert np.all(out["cross_track_error"][late] < 2e-5)
    v, omega = out["command"][late].T
    np.testing.assert_allclose(v, 0.3)  # R > R_min: no regulation
    np.testing.assert_allclose(omega, 0.3 / R, rtol=1e-3)


def test_car_on_a_circle_steers_arctan_wheelbase_over_radius(session):
    R, car = 1.0, Ackermann()
    out = follow(
        car, PurePursuit(circle(R, 1.25), vehicle=car), 10.0, [0.99, 0.0, np.pi / 2], session
    )
    late = out["t"] > 7.5
    np.testing.assert_allclose(np.hypot(*out["pose"][late, :2].T), R, atol=2e-5)
    np.testing.assert_allclose(out["command"][late, 1], np.arctan(car.wheelbase / R), rtol=1e-3)


def test_tight_circle_is_driven_at_the_regulated_speed(session):
    # R = 0.3 m < R_min = 0.45 m: v = 0.3 · 0.3/0.45 = 0.2 m/s, ω = v / R.
    R = 0.3
    config = PurePursuitConfig(
        lookahead_dist=0.2, min_lookahead_dist=0.1, max_angular_accel=math.inf
    )
    out = follow(
        Unicycle(), PurePursuit(circle(R, 3.0), config=config), 9.0, [R, 0.0, np.pi / 2], session
    )
    late = (out["t"] > 3.0) & (out["t"] < 8.0)
    # The carrot on a chord of the R = 0.3 polyline: κ within (h/R)² / 8 ≈ 3e-5 of 1/R.
    np.testing.assert_allclose(out["command"][late, 0], 0.2, rtol=1e-3)
    np.testing.assert_allclose(out["command"][late, 1], 0.2 / R, rtol=1e-3)
    np.testing.assert_allclose(np.hypot(*out["pose"][late, :2].T), R, atol=1e-4)


@pytest.mark.parametrize(("period", "tolerance"), [(1 / 16, 0.03), (1 / 256, 0.003)])
def test_small_offset_from_a_line_decays_like_the_linearised_closed_form(
    session, period, tolerance
):
    # Linearised about the line (lateral error e, heading error ψ, y_r ≈ −e − Lψ):
    # ė = vψ, ψ̇ = −2v(e + Lψ)/L², so in distance x: e'' + (2/L) e' + (2/L²) e = 0,
    # ζ = 1/√2, e(x) = e0 e^{−x/L} (cos(x/L) + sin(x/L)) (overshoot e^{−π} = 4.3 %).
    # The sample-and-hold lag is first order in the period.
    e0, L = 0.01, 0.3
    out = follow(
        Unicycle(),
        PurePursuit([[-1.0, 0.0], [4.0, 0.0]], config=PLAIN, period=period),
        6.0,
        [0.0, e0, 0.0],
        session,
    )
    x, e = out["pose"][:, 0], out["pose"][:, 1]
    near = x < 1.5
    closed = e0 * np.exp(-x / L) * (np.cos(x / L) + np.sin(x / L))
    assert np.abs(e[near] - closed[near]).max() < tolerance * e0
    assert e.min() == pytest.approx(-e0 * np.exp(-np.pi), rel=10 * tolerance)


def test_line_from_an_offset_stops_at_the_end_and_stays_stopped(session):
    end = 2.0
    config = PurePursuitConfig()
    out = follow(Unicycle(), PurePursuit([[0.0, 0.0], [end, 0.0]]), 14.0, [0.0, 0.2, 0.3], session)
    x, y = out["pose"][:, 0], out["pose"][:, 1]
    assert x.max() <= end + config.xy_goal_tolerance  # never beyond the end
    reached = np.flatnonzero(out["status"] == PursuitStatus.GOAL_REACHED)
    assert len(reached) and np.all(out["status"][reached[0] :] == PursuitStatus.GOAL_REACHED)
    first = reached[0]
    assert out["t"][first] < 11.0
    assert math.hypot(x[first] - end, y[first]) <= config.xy_goal_tolerance
    assert np.all(out["command"][first:] == 0.0)  # exactly zero: no oscillation
    np.testing.assert_array_equal(
        out["pose"][first:], np.tile(out["pose"][first], (len(x) - first, 1))
    )
    assert abs(y[x > 1.0]).max() < 0.01  # converged onto the line before the end


def test_goal_yaw_is_turned_to_on_the_spot_within_the_rate_limits(session):
    config = PurePursuitConfig()
    path = np.column_stack([np.linspace(0, 1, 101), np.zeros(101), np.r_[np.zeros(100), np.pi / 2]])
    out = follow(Unicycle(), PurePursuit(path), 10.0, [0.0, 0.0, 0.0], session)
    status, (v, omega) = out["status"], out["command"].T
    final = out["pose"][-1]
    assert status[-1] == PursuitStatus.GOAL_REACHED
    assert abs(final[2] - np.pi / 2) <= config.yaw_goal_tolerance
    assert math.hypot(final[0] - 1.0, final[1]) <= config.xy_goal_tolerance
    rotating = status == PursuitStatus.ROTATING
    assert rotating.any() and np.all(v[rotating] == 0.0)
    # Between updates the yaw rate changes by at most max_angular_accel · period (the
    # stops, which brake at once, aside).
    moving = np.isin(
        status, [PursuitStatus.TRACKING, PursuitStatus.APPROACHING, PursuitStatus.ROTATING]
    )
    steps = np.abs(np.diff(omega))[moving[1:] & moving[:-1]]
    assert steps.max() <= config.max_angular_accel * PERIOD * (1 + 1e-12)
    # Braking on the way (ω(ω + aT) ≤ 2a|Δθ|), it never turns past the goal's yaw.
    assert out["pose"][:, 2].max() <= np.pi / 2


def test_turning_to_the_goal_yaw_brakes_onto_it_without_overshoot():
    # Integrated in closed form (θ += ω T): braking on ω(ω + aT) = 2a|Δθ| lands on the
    # heading; the continuous-time √(2a|Δθ|) brakes too late for a rate limited to aT
    # per update and overshoots by ~0.06 rad here.
    config = PurePursuitConfig(yaw_goal_tolerance=1e-3)
    law = PurePursuitLaw(config)
    path = PursuitPath.from_array([[0.0, 0.0, 0.0], [1.0, 0.0, 2.5]])
    memory, pose, headings, rates = law.initial_memory(path), np.array([1.0, 0.0, 0.0]), [], []
    for _ in range(100):
        memory = law.step(path, memory, pose)
        if memory[FIELD["status"]] == PursuitStatus.GOAL_REACHED:
            break
        assert memory[FIELD["v"]] == 0.0 and memory[FIELD["status"]] == PursuitStatus.ROTATING
        rates.append(memory[FIELD["turn"]])
        pose[2] += memory[FIELD["turn"]] * PERIOD
        headings.append(pose[2])
    assert memory[FIELD["status"]] == PursuitStatus.GOAL_REACHED
    assert max(headings) - 2.5 < 2e-3
    assert np.abs(np.diff(np.r_[0.0, rates])).max() <= config.max_angular_accel * PERIOD + 1e-12
    assert max(rates) == pytest.approx(config.rotate_to_heading_angular_vel)


def test_goal_is_latched_and_an_equal_path_does_not_restart():
    law = PurePursuitLaw(PurePursuitConfig())
    path = PursuitPath.from_array([[0.0, 0.0], [1.0, 0.0]])
    memory = law.step(path, law.initial_memory(path), np.array([0.98, 0.01, 0.0]))
    assert memory[FIELD["status"]] == PursuitStatus.GOAL_REACHED
    memory = law.step(path, memory, np.array([0.5, 0.1, 0.0]))  # pushed back: still done
    assert memory[FIELD["status"]] == PursuitStatus.GOAL_REACHED
    np.testing.assert_array_equal(memory[:2], [0.0, 0.0])
    restarted = law.step(path, law.restart(memory), np.array([0.5, 0.1, 0.0]))
    assert restarted[FIELD["status"]] == PursuitStatus.TRACKING


def test_progress_never_goes_back():
    law = PurePursuitLaw(PLAIN)
    path = PursuitPath.from_array(np.column_stack([np.linspace(0, 3, 31), np.zeros(31)]))
    memory = law.initial_memory(path)
    memory[FIELD["segment"]], memory[FIELD["progress"]] = 10.0, 1.05
    out = law.step(path, memory, np.array([0.5, 0.2, 0.0]))  # the robot is behind it
    assert out[FIELD["progress"]] == 1.05
    assert out[FIELD["cross_track_error"]] == pytest.approx(math.hypot(0.55, 0.2), rel=1e-12)
    ahead = law.step(path, memory, np.array([1.5, 0.2, 0.0]))
    assert ahead[FIELD["progress"]] == pytest.approx(1.5, rel=1e-12)
    assert ahead[FIELD["cross_track_error"]] == pytest.approx(0.2, rel=1e-12)


def test_car_steering_saturates_in_the_block():
    car = Ackermann()
    out = one_step([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]], [0.0, -0.1, 0.0], vehicle=car)
    assert out[FIELD["turn"]] == car.steering_max  # carrot far to the left: full lock
    assert out[FIELD["v"]] > 0.0  # and no turning on the spot


def test_moving_obstacle_is_checked_where_it_will_be():
    # Robot at the origin, 0.3 m/s along +x, checked for 1 s (0.3 m, the carrot).
    # A 0.05 m circle at (0.25, −0.4) moving +y at 0.5 m/s is at (0.25, 0) at t = 0.8 s,
    # when the robot is at x = 0.24: a hit. Standing still it stays 0.35 m off the line.
    path = [[0.0, 0.0], [3.0, 0.0]]
    law = PurePursuitLaw(PLAIN)
    prepared = PursuitPath.from_array(path)
    start = law.initial_memory(prepared)
    crossing = law.step(prepared, start, np.zeros(3), np.array([0.25, -0.4, 0.05, 0.0, 0.5]))
    assert crossing[FIELD["status"]] == PursuitStatus.COLLISION_AHEAD
    np.testing.assert_array_equal(crossing[:2], [0.0, 0.0])
    standing = law.step(prepared, start, np.zeros(3), np.array([0.25, -0.4, 0.05, 0.0, 0.0]))
    assert standing[FIELD["status"]] == PursuitStatus.TRACKING
    empty = law.step(prepared, start, np.zeros(3), np.array([0.25, 0.0, 0.0, 0.0, 0.0]))
    assert empty[FIELD["status"]] == PursuitStatus.TRACKING  # radius 0: an empty slot


def test_rotate_to_heading_turns_on_the_spot_first():
    config = PurePursuitConfig()
    out = one_step([[0.0, 0.0], [0.0, 2.0]], [0.0, 0.0, 0.0], config=config)  # path north
    assert out[FIELD["status"]] == PursuitStatus.ROTATING
    assert out[FIELD["v"]] == 0.0
    assert out[FIELD["turn"]] == pytest.approx(config.max_angular_accel * PERIOD)  # ramping up


# --------------------------------------------------------------------------------------
# Cusps (forward then reverse)


def forward_then_reverse(radius=0.8, spacing=0.005):
    """1 m forward along +x (θ = 0), then reversing on an arc of radius ``radius``: the
    heading θ(s) = s/R while the position moves along −(cos θ, sin θ)."""
    forward = np.column_stack([np.arange(201) * spacing, np.zeros(201), np.zeros(201)])
    s = spacing * np.arange(1, 201)
    theta = s / radius
    reverse = np.column_stack([1.0 - radius * np.sin(theta), -radius * (1 - np.cos(theta)), theta])
    return np.vstack([forward, reverse])


def test_path_headings_give_the_directions_and_the_cusp():
    path = PursuitPath.from_array(forward_then_reverse(), allow_reversing=True)
    np.testing.assert_array_equal(path.run_sign, [1.0, -1.0])
    np.testing.assert_allclose(path.points[path.cusps], [[1.0, 0.0]], atol=1e-12)
    forward_only = PursuitPath.from_array(forward_then_reverse(), allow_reversing=False)
    assert np.all(forward_only.directions == 1.0)  # θ gives only the goal yaw
    np.testing.assert_array_equal(forward_only.cusps, path.cusps)  # the path still folds back
    explicit = PursuitPath.from_array(
        forward_then_reverse()[:, :2],
        directions=np.r_[np.ones(200), -np.ones(201)],
        allow_reversing=True,
    )
    np.testing.assert_array_equal(explicit.directions, path.directions)


@pytest.mark.parametrize("vehicle", ["unicycle", Ackermann()], ids=["unicycle", "car"])
def test_reverse_starts_only_at_the_cusp_and_follows_the_reverse_arc(session, vehicle):
    config = PurePursuitConfig(allow_reversing=True)
    model = Unicycle() if vehicle == "unicycle" else vehicle
    controller = PurePursuit(forward_then_reverse(), config=config, vehicle=vehicle)
    out = follow(model, controller, 12.0, [0.0, 0.05, 0.0], session)
    v, x = out["command"][:, 0], out["pose"][:, 0]
    signs = np.sign(v[v != 0.0])
    assert np.count_nonzero(np.diff(signs)) == 1  # one change of direction
    first = np.flatnonzero(v < 0)[0]  # logged after the update that reversed, whose
    assert x[first - 1] >= 1.0  # pose (logged before it) had crossed the cusp's normal...
    # ... by at most one update of travel at the approach floor speed.
    assert x.max() <= 1.0 + config.min_approach_linear_velocity * PERIOD + 1e-9
    settled = out["t"] > out["t"][first] + 1.0
    reverse = settled & (out["status"] != PursuitStatus.GOAL_REACHED)
    assert np.all(v[reverse] < 0.0)
    assert out["cross_track_error"][settled].max() < 0.01
    assert out["status"][-1] == PursuitStatus.GOAL_REACHED


def test_reeds_shepp_path_with_two_cusps_is_driven_by_the_car(session):
    curves = pytest.importorskip("modelfirst.planners.curves")
    car = Ackermann()  # R_min = 0.52 m
    space = curves.CarSpace((-5, -5), (5, 5), radius=0.6, reverse=True)
    start, goal = (0.0, 0.0, 0.0), (0.0, 1.0, 0.0)  # sideways: forward, reverse, forward
    samples = int(np.ceil(space.distance(start, goal) / 0.005))
    path = space.interpolate(start, goal, np.linspace(0.0, 1.0, samples + 1))
    config = PurePursuitConfig(allow_reversing=True)
    prepared = PursuitPath.from_array(path, allow_reversing=True)
    np.testing.assert_array_equal(prepared.run_sign, [1.0, -1.0, 1.0])
    out = follow(car, PurePursuit(path, config=config, vehicle=car), 16.0, list(start), session)
    v = out["command"][:, 0]
    assert np.count_nonzero(np.diff(np.sign(v[v != 0.0]))) == 2
    assert out["status"][-1] == PursuitStatus.GOAL_REACHED
    assert math.hypot(*(out["pose"][-1, :2] - goal[:2])) <= config.xy_goal_tolerance
    assert out["cross_track_error"][np.isfinite(out["cross_track_error"])].max() < 0.05


# --------------------------------------------------------------------------------------
# Collisions and bad input


def test_stops_before_an_obstacle_on_the_path(session):
    radius = 0.1
    box = np.array([[1.0, -0.1], [1.2, -0.1], [1.2, 0.1], [1.0, 0.1]])
    controller = PurePursuit(
        [[0.0, 0.0], [3.0, 0.0]], obstacles=Obstacles(polygons=[box]), robot_radius=radius
    )
    out = follow(Unicycle(), controller, 8.0, [0.0, 0.0, 0.0], session)
    polygon = shapely.Polygon(box)
    gaps = shapely.distance(polygon, shapely.points(out["pose"][:, :2]))  # independent oracle
    assert gaps.min() >= radius
    assert out["status"][-1] == PursuitStatus.COLLISION_AHEAD
    assert np.all(out["command"][-1] == 0.0)
    assert gaps.min() < radius + 0.3 + 0.02  # stopped within the look-ahead, not far off


def test_waits_for_a_crossing_obstacle_then_goes_on(session):
    radius = 0.1
    # A 0.1 m circle crossing the path at x = 1 from y = −1, at 0.2 m/s (there at t = 5 s).
    source = MovingObstacleSource([[1.0, -1.0, 0.1]], [[0.0, 0.2]])

    def connect(builder, controller):
        block = builder.AddSystem(source)
        builder.Connect(block.get_output_port(), controller.GetInputPort("obstacles"))

    controller = PurePursuit([[0.0, 0.0], [2.0, 0.0]], max_moving=1, robot_radius=radius)
    out = follow(Unicycle(), controller, 16.0, [-0.6, 0.0, 0.0], session, extra=connect)
    centre = np.column_stack([np.full_like(out["t"], 1.0), -1.0 + 0.2 * out["t"]])
    gaps = np.hypot(*(out["pose"][:, :2] - centre).T) - 0.1
    assert gaps.min() >= radius
    assert np.any(out["status"] == PursuitStatus.COLLISION_AHEAD)
    assert out["status"][-1] == PursuitStatus.GOAL_REACHED


def test_grid_obstacle_stops_the_robot(session):
    occupied = np.zeros((40, 40), bool)
    occupied[18:22, 24:28] = True  # a 0.2 m block at x ∈ [1.2, 1.4], y ∈ [-0.1, 0.1]
    grid = GridDistance(occupied, 0.05, origin=(0.0, -1.0))
    controller = PurePursuit([[0.0, 0.0], [1.9, 0.0]], grid=grid, robot_radius=0.1)
    out = follow(Unicycle(), controller, 8.0, [0.0, 0.0, 0.0], session)
    block = shapely.box(1.2, -0.1, 1.4, 0.1)
    assert shapely.distance(
        block, shapely.points(out["pose"][:, :2])
    ).min() >= 0.1 - 0.05 / np.sqrt(2)
    assert out["status"][-1] == PursuitStatus.COLLISION_AHEAD


def test_nan_pose_gives_zero_and_invalid_input_then_recovers():
    block = PurePursuit([[0.0, 0.0], [2.0, 0.0]], max_moving=1)
    context = block.CreateDefaultContext()
    block.GetInputPort("obstacles").FixValue(context, np.zeros(5))
    pose = block.GetInputPort("pose")
    simulator = Simulator(block, context)
    pose.FixValue(context, [0.0, 0.1, 0.0])
    simulator.AdvanceTo(0.5)
    assert block.GetOutputPort("command").Eval(context)[0] == 0.3
    pose.FixValue(context, [np.nan, 0.1, 0.0])
    simulator.AdvanceTo(1.0)
    np.testing.assert_array_equal(block.GetOutputPort("command").Eval(context), [0.0, 0.0])
    assert block.GetOutputPort("status").Eval(context)[0] == PursuitStatus.INVALID_INPUT
    assert np.all(np.isnan(block.GetOutputPort("lookahead_point").Eval(context)))
    pose.FixValue(context, [0.0, 0.1, 0.0])
    block.GetInputPort("obstacles").FixValue(context, [1.0, 0.0, 0.1, np.inf, 0.0])
    simulator.AdvanceTo(1.5)
    assert block.GetOutputPort("status").Eval(context)[0] == PursuitStatus.INVALID_INPUT
    block.GetInputPort("obstacles").FixValue(context, np.zeros(5))
    simulator.AdvanceTo(2.0)
    assert block.GetOutputPort("status").Eval(context)[0] == PursuitStatus.TRACKING
    assert block.GetOutputPort("command").Eval(context)[0] == 0.3


def test_no_path_gives_zero_and_no_path():
    block = PurePursuit()
    context = block.CreateDefaultContext()
    block.GetInputPort("pose").FixValue(context, [0.0, 0.0, 0.0])
    Simulator(block, context).AdvanceTo(0.5)
    np.testing.assert_array_equal(block.GetOutputPort("command").Eval(context), [0.0, 0.0])
    assert block.GetOutputPort("status").Eval(context)[0] == PursuitStatus.NO_PATH


def test_passing_the_end_far_from_it_is_goal_missed_and_latched():
    law = PurePursuitLaw(PurePursuitConfig())
    path = PursuitPath.from_array([[0.0, 0.0], [1.0, 0.0]])
    memory = law.step(path, law.initial_memory(path), np.array([1.2, 0.3, 0.0]))
    assert memory[FIELD["status"]] == PursuitStatus.GOAL_MISSED
    memory = law.step(path, memory, np.array([0.5, 0.0, 0.0]))  # back on the path: latched
    assert memory[FIELD["status"]] == PursuitStatus.GOAL_MISSED and memory[FIELD["v"]] == 0.0


def test_random_paths_and_poses_never_raise_and_respect_the_limits(rng):
    # Random polylines (duplicates, folds, reverse headings) and random pose sequences,
    # stepped with the memory carried on: the command is finite, within the speed and
    # steering limits, the status is a PursuitStatus, and the unicycle's yaw rate moves by
    # at most a·T between updates (or drops to zero on a stop).
    config = PurePursuitConfig(allow_reversing=True)
    car = Ackermann()
    laws = [
        PurePursuitLaw(config, obstacles=Obstacles(circles=[(0.5, 0.5, 0.2)])),
        PurePursuitLaw(config, vehicle=car),
    ]
    for _ in range(20):
        points = np.cumsum(rng.normal(0.0, 0.2, (int(rng.integers(2, 40)), 2)), axis=0)
        if len(points) > 3:
            points[2] = points[1]  # a duplicate point
        path = np.column_stack([points, rng.uniform(-np.pi, np.pi, len(points))])
        try:
            prepared = PursuitPath.from_array(path, allow_reversing=True)
        except ValueError:
            continue
        for law in laws:
            memory = law.initial_memory(prepared)
            pose = np.r_[points[0] + rng.normal(0, 0.1, 2), rng.uniform(-np.pi, np.pi)]
            for _ in range(60):
                moving = np.r_[pose[:2] + rng.normal(0, 1.0, 2), 0.1, rng.normal(0, 0.3, 2)]
                previous = memory[FIELD["yaw_rate"]]
                memory = law.step(prepared, memory, pose, moving)
                v, turn = memory[:2]
                assert np.isfinite(v) and np.isfinite(turn)
                assert abs(v) <= config.desired_linear_vel
                PursuitStatus(int(memory[FIELD["status"]]))
                if law.car is not None:
                    assert abs(turn) <= car.steering_max
                elif turn != 0.0:
                    assert abs(turn - previous) <= config.max_angular_accel * PERIOD + 1e-12
                pose = pose + rng.normal(0, 0.02, 3)


# --------------------------------------------------------------------------------------
# Progress, replanning, trajectories


def test_progress_is_monotone_through_a_self_crossing_path():
    # A figure eight crossing itself at the origin: the closest point is searched ahead
    # of the last one only, so at the crossing the progress goes on along the branch it
    # is on (a global search would jump between the two branches there).
    s = np.linspace(0, 2 * np.pi, 2000)
    eight = np.column_stack([np.sin(s), np.sin(s) * np.cos(s)])  # length ≈ 6.1 m
    block = PurePursuit(eight, config=PurePursuitConfig(use_rotate_to_heading=False))
    builder = DiagramBuilder()
    robot = builder.AddSystem(Plant(Unicycle()))
    builder.AddSystem(block)
    builder.Connect(robot.GetOutputPort("pose"), block.GetInputPort("pose"))
    builder.Connect(block.GetOutputPort("command"), robot.get_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    robot.GetMyMutableContextFromRoot(context).SetContinuousState([0.0, 0.0, np.pi / 4])
    simulator = Simulator(diagram, context)
    mine = block.GetMyContextFromRoot(context)
    progress, travelled, last = [], 0.0, np.zeros(2)
    for k in range(1, int(40 / PERIOD)):
        simulator.AdvanceTo(k * PERIOD)
        memory = mine.get_discrete_state(0).get_value()
        progress.append(memory[FIELD["progress"]])
        pose = robot.GetOutputPort("pose").Eval(robot.GetMyContextFromRoot(context))
        travelled += np.hypot(*(pose[:2] - last))
        last = pose[:2].copy()
        if memory[FIELD["status"]] == PursuitStatus.GOAL_REACHED:
            break
    steps = np.diff(progress)
    assert np.all(steps >= 0.0)
    assert steps.max() < 0.3 * PERIOD + 0.01  # never a jump: about one update of travel
    total = PursuitPath.from_array(eight).total_length
    assert memory[FIELD["status"]] == PursuitStatus.GOAL_REACHED
    assert 0.9 * total < travelled < total  # both lobes were driven (corners cut a little)


def test_a_new_path_on_the_port_replaces_the_old_and_clears_the_goal():
    block = PurePursuit([[0.0, 0.0], [0.5, 0.0]])
    context = block.CreateDefaultContext()
    block.GetInputPort("pose").FixValue(context, [0.5, 0.0, 0.0])  # at the goal
    simulator = Simulator(block, context)
    simulator.AdvanceTo(0.2)
    status = block.GetOutputPort("status")
    assert status.Eval(context)[0] == PursuitStatus.GOAL_REACHED
    block.GetInputPort("pose").FixValue(context, [0.2, 0.0, 0.0])  # moved: still latched
    same = np.array([[0.0, 0.0], [0.5, 0.0]])
    block.GetInputPort("path").FixValue(context, same.copy())  # equal content: no restart
    simulator.AdvanceTo(0.4)
    assert status.Eval(context)[0] == PursuitStatus.GOAL_REACHED
    block.GetInputPort("pose").FixValue(context, [0.5, 0.0, 0.0])
    block.GetInputPort("path").FixValue(context, np.array([[0.5, 0.0], [2.5, 0.0]]))
    simulator.AdvanceTo(0.6)
    assert status.Eval(context)[0] == PursuitStatus.TRACKING
    carrot = block.GetOutputPort("lookahead_point").Eval(context)
    assert carrot[0] == pytest.approx(0.8, abs=1e-3) and abs(carrot[1]) < 1e-3  # on the new path
    block.GetInputPort("path").FixValue(context, np.array([[np.nan, 0.0], [1.0, 0.0]]))
    simulator.AdvanceTo(0.8)
    assert status.Eval(context)[0] == PursuitStatus.INVALID_INPUT
    np.testing.assert_array_equal(block.GetOutputPort("command").Eval(context), [0.0, 0.0])
    block.GetInputPort("path").FixValue(context, np.zeros((0, 2)))  # empty: keep (the bad one)
    simulator.AdvanceTo(1.0)
    assert status.Eval(context)[0] == PursuitStatus.INVALID_INPUT


def test_trajectory_path_is_sampled_to_the_same_polyline():
    knots = np.array([[0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
    trajectory = PiecewisePolynomial.FirstOrderHold([0.0, 1.0, 2.0], knots)
    path = PursuitPath.from_array(trajectory)
    assert path.total_length == pytest.approx(2.0, rel=1e-12)
    line = shapely.LineString(knots.T)
    assert shapely.distance(line, shapely.points(path.points)).max() < 1e-12
    assert np.diff(path.arclength).max() <= 0.005 + 1e-12


def test_two_contexts_give_identical_runs(session):
    controller = PurePursuit(circle(0.8, 0.5), config=PurePursuitConfig())
    first = follow(Unicycle(), controller, 3.0, [0.75, 0.0, 1.4], session)
    again = follow(Unicycle(), PurePursuit(circle(0.8, 0.5)), 3.0, [0.75, 0.0, 1.4], session)
    np.testing.assert_array_equal(first["pose"], again["pose"])
    np.testing.assert_array_equal(first["command"], again["command"])


# --------------------------------------------------------------------------------------
# Structure and configuration errors


def test_ports_and_no_direct_feedthrough():
    block = PurePursuit([[0.0, 0.0], [1.0, 0.0]], max_moving=3)
    inputs = [block.get_input_port(i).get_name() for i in range(block.num_input_ports())]
    outputs = {
        block.get_output_port(i).get_name(): block.get_output_port(i).size()
        for i in range(block.num_output_ports())
    }
    assert inputs == ["pose", "path", "obstacles"]
    assert block.GetInputPort("obstacles").size() == 15
    assert outputs == {"command": 2, "status": 1, "lookahead_point": 2, "cross_track_error": 1}
    assert not block.HasAnyDirectFeedthrough()
    assert block.CreateDefaultContext().num_discrete_state_groups() == 1
    assert [block.get_input_port(i).get_name() for i in range(PurePursuit().num_input_ports())] == [
        "pose",
        "path",
    ]


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"lookahead_dist": 0.5}, ValueError, "min_lookahead_dist <= lookahead_dist"),
        ({"min_lookahead_dist": 0.4}, ValueError, "min_lookahead_dist <= lookahead_dist"),
        ({"desired_linear_vel": -0.1}, ValueError, "desired_linear_vel must be"),
        ({"regulated_linear_scaling_min_speed": 0.5}, ValueError, "<= desired_linear_vel"),
        ({"use_rotate_to_heading": 1}, TypeError, "must be a bool"),
        ({"rotate_to_heading_min_angle": 4.0}, ValueError, "< π"),
        ({"max_robot_pose_search_dist": 0.2}, ValueError, "largest look-ahead"),
        ({"cost_scaling_gain": 2.0}, ValueError, "cost_scaling_gain must be <= 1"),
        ({"lookahead": 0.3}, TypeError, "unexpected keyword"),
    ],
)
def test_config_errors_say_expected_and_found(kwargs, error, match):
    with pytest.raises(error, match=match):
        PurePursuitConfig(**kwargs)


def test_block_errors():
    line = [[0.0, 0.0], [1.0, 0.0]]
    with pytest.raises(ValueError, match="Ackermann car cannot"):
        PurePursuit(line, config=PurePursuitConfig(use_rotate_to_heading=True), vehicle=Ackermann())
    with pytest.raises(TypeError, match="vehicle must be"):
        PurePursuit(line, vehicle=Unicycle())
    with pytest.raises(ValueError, match="unknown vehicle"):
        PurePursuit(line, vehicle="bicycle")
    with pytest.raises(ValueError, match="allow_reversing"):
        PurePursuit(line, directions=[1, -1])
    with pytest.raises(ValueError, match="two distinct points"):
        PurePursuit([[1.0, 1.0], [1.0, 1.0]])
    with pytest.raises(ValueError, match=r"shape \(N, 2\) or \(N, 3\)"):
        PurePursuit(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="only \\+1"):
        PurePursuit(line, directions=[1, 0], config=PurePursuitConfig(allow_reversing=True))
    with pytest.raises(ValueError, match="period must be"):
        PurePursuit(line, period=0.0)
