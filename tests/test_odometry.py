"""Exact-arc odometry: closed forms on a line, an arc and a turn in place; the sensor block."""

import numpy as np
import pytest

from modelfirst.systems.plants import Unicycle
from modelfirst.systems.sensors import WheelOdometry, odometry_step
from modelfirst.systems.simulation import run_open_loop

GEOMETRY = dict(ticks_per_rev=1000, wheel_radius=0.05, track_width=0.3)
METRES_PER_TICK = 2 * np.pi * 0.05 / 1000


def test_straight_line_is_exact():
    pose = odometry_step(np.array([1.0, 2.0, np.pi / 3]), 500, 500, **GEOMETRY)
    d = 500 * METRES_PER_TICK
    np.testing.assert_allclose(
        pose, [1.0 + d * 0.5, 2.0 + d * np.sqrt(3) / 2, np.pi / 3], atol=1e-15
    )


def test_arc_matches_the_course_formula():
    theta0 = 0.4
    left, right = 300.0, 700.0
    d_l, d_r = left * METRES_PER_TICK, right * METRES_PER_TICK
    d, dth = (d_l + d_r) / 2, (d_r - d_l) / 0.3
    rc = d / dth
    expected = [
        rc * (np.sin(theta0 + dth) - np.sin(theta0)),
        -rc * (np.cos(theta0 + dth) - np.cos(theta0)),
        theta0 + dth,
    ]
    np.testing.assert_allclose(
        odometry_step(np.array([0, 0, theta0]), left, right, **GEOMETRY), expected, atol=1e-14
    )


def test_turn_in_place_only_rotates():
    pose = odometry_step(np.zeros(3), -250, 250, **GEOMETRY)
    np.testing.assert_allclose(pose, [0.0, 0.0, 2 * 250 * METRES_PER_TICK / 0.3], atol=1e-16)


def test_batch_equals_scalar_calls(rng):
    poses = rng.normal(size=(20, 3))
    left, right = rng.normal(100, 30, 20), rng.normal(100, 30, 20)
    batch = odometry_step(poses, left, right, **GEOMETRY)
    for i in range(20):
        np.testing.assert_allclose(
            batch[i], odometry_step(poses[i], left[i], right[i], **GEOMETRY), atol=1e-15
        )


def test_many_small_steps_on_an_arc_equal_one_big_step():
    pose = np.zeros(3)
    for _ in range(100):
        pose = odometry_step(pose, 3.0, 7.0, **GEOMETRY)
    np.testing.assert_allclose(
        pose, odometry_step(np.zeros(3), 300.0, 700.0, **GEOMETRY), atol=1e-13
    )


def test_sensor_tracks_the_plant_to_encoder_resolution(session):
    robot = Unicycle(wheel_radius=0.05, track_width=0.3)

    def encoders(builder, plant):
        sensor = builder.AddSystem(WheelOdometry(robot, ticks_per_rev=4096, period=1 / 64))
        builder.Connect(plant.GetOutputPort("wheel_speeds"), sensor.get_input_port())
        return {"odometry": sensor.GetOutputPort("pose"), "ticks": sensor.GetOutputPort("ticks")}

    # Constant (v, ω): constant wheel speeds, so the exact arc is exact between
    # samples and only tick quantisation (floor) remains.
    logs = run_open_loop(
        robot, [0.2, 0.5], 4.0, session=session, logged=("pose", "wheel_speeds"), extra=encoders
    )
    t, truth = logs["pose"]
    _, odo = logs["odometry"]
    _, ticks = logs["ticks"]
    wheel_speeds = logs["wheel_speeds"][1][-1]
    # The logged estimate belongs to the previous sample at 1/64 s.
    stamp = 4.0 - 1 / 64
    truth_then = np.array([np.interp(stamp, t, truth[:, i]) for i in range(3)])
    np.testing.assert_array_equal(ticks[-1], np.floor(wheel_speeds * stamp / (2 * np.pi) * 4096))
    metres_per_tick = 2 * np.pi * 0.05 / 4096
    assert np.linalg.norm(odo[-1, :2] - truth_then[:2]) < 2 * metres_per_tick
    assert abs(odo[-1, 2] - truth_then[2]) < 2 * metres_per_tick / 0.3


def test_sensor_ignores_non_finite_wheel_speeds():
    sensor = WheelOdometry(Unicycle())
    context = sensor.CreateDefaultContext()
    sensor.get_input_port().FixValue(context, [np.nan, 1.0])
    np.testing.assert_array_equal(sensor.EvalTimeDerivatives(context).CopyToVector(), [0.0, 0.0])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(ticks_per_rev=0), "ticks_per_rev must be a positive integer; found 0"),
        (dict(ticks_per_rev=10.5), "positive integer"),
        (dict(period=-1.0), "period must be finite and > 0"),
        (dict(initial_pose=[0, 0]), r"initial_pose must have shape \(3,\); found \(2,\)"),
    ],
)
def test_sensor_rejects_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        WheelOdometry(Unicycle(), **kwargs)
    with pytest.raises(TypeError, match="robot must be a Unicycle"):
        WheelOdometry("robot")
