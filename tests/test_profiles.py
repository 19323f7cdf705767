"""Trapezoidal profiles: exact stop, triangular case, limits, Drake trajectory."""

import numpy as np
import pytest

from modelfirst.planners.profiles import TrapezoidalProfile


def course_profile(distance, v_max, a_max, dt):
    """The course's correction of exercise 2, kept verbatim in spirit as an oracle."""
    v_pic = min(v_max, np.sqrt(distance * a_max))
    t_acc = v_pic / a_max
    d_acc = 0.5 * a_max * t_acc**2
    t_cro = (distance - 2 * d_acc) / v_pic
    T = 2 * t_acc + t_cro
    t = np.arange(0, T + dt, dt)
    pos = np.zeros_like(t)
    for i, ti in enumerate(t):
        if ti < t_acc:
            pos[i] = 0.5 * a_max * ti**2
        elif ti < t_acc + t_cro:
            pos[i] = d_acc + v_pic * (ti - t_acc)
        else:
            tau = min(T, ti) - t_acc - t_cro
            pos[i] = d_acc + v_pic * t_cro + v_pic * tau - 0.5 * a_max * tau**2
    pos[-1] = distance
    return t, pos


@pytest.mark.parametrize(("distance", "triangular"), [(1.0, False), (0.2, True), (0.25, False)])
def test_profile_matches_the_course_oracle(distance, triangular):
    profile = TrapezoidalProfile(distance, v_max=0.5, a_max=1.0)
    assert profile.triangular is triangular
    t, expected = course_profile(distance, 0.5, 1.0, 0.01)
    np.testing.assert_allclose(profile.position(t), expected, atol=1e-12)


def test_trapezoid_closed_forms():
    p = TrapezoidalProfile(1.0, v_max=0.5, a_max=1.0)
    assert p.accel_time == pytest.approx(0.5)
    assert p.cruise_time == pytest.approx(1.5)
    assert p.duration == pytest.approx(2.5)
    assert p.position(p.duration) == pytest.approx(1.0, abs=1e-15)
    assert p.position(10.0) == pytest.approx(1.0, abs=1e-15)


def test_triangular_closed_forms():
    p = TrapezoidalProfile(0.2, v_max=0.5, a_max=1.0)
    assert p.peak_velocity == pytest.approx(np.sqrt(0.2))
    assert p.duration == pytest.approx(2 * np.sqrt(0.2))
    assert p.cruise_time == 0.0


def test_limits_hold_and_velocity_is_the_derivative_of_position():
    p = TrapezoidalProfile(-3.0, v_max=0.8, a_max=0.5)
    t = np.linspace(0, p.duration, 2001)
    v = p.velocity(t)
    assert np.abs(v).max() <= 0.8 + 1e-12
    assert np.abs(np.diff(v) / np.diff(t)).max() <= 0.5 + 1e-9
    np.testing.assert_allclose(np.gradient(p.position(t), t)[1:-1], v[1:-1], atol=1e-3)
    assert p.position(p.duration) == pytest.approx(-3.0)


@pytest.mark.parametrize("distance", [1.0, 0.2, -0.7])
def test_drake_trajectory_is_the_profile(distance):
    p = TrapezoidalProfile(distance, v_max=0.5, a_max=1.0)
    trajectory = p.trajectory()
    t = np.linspace(0, p.duration, 97)
    np.testing.assert_allclose(trajectory.vector_values(t)[0], p.position(t), atol=1e-12)
    derivative = trajectory.derivative(1)
    np.testing.assert_allclose(derivative.vector_values(t)[0], p.velocity(t), atol=1e-12)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((1.0, 0.0, 1.0), "v_max must be finite and > 0"),
        ((np.inf, 1.0, 1.0), "distance must be finite"),
    ],
)
def test_bad_profiles(args, match):
    with pytest.raises(ValueError, match=match):
        TrapezoidalProfile(*args)
