"""PID and state feedback blocks: structure, closed forms, anti-windup, bad input."""

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.primitives import Adder, ConstantVectorSource

from modelfirst.analysis.design import servo_lqr
from modelfirst.analysis.linear import linearize
from modelfirst.analysis.response import step_metrics
from modelfirst.systems.controllers import (
    ControllerStatus,
    DiscretePid,
    DiscretePid_,
    Pid,
    Pid_,
    PidConfig,
    ServoStateFeedback,
    StateFeedback,
)
from modelfirst.systems.plants import DcMotor, DiscreteMotor, LinearPlant
from modelfirst.systems.simulation import feedback, simulate_plant


def eval_control(block, reference, measurement):
    context = block.CreateDefaultContext()
    block.GetInputPort("reference").FixValue(context, [reference])
    block.GetInputPort("measurement").FixValue(context, [measurement])
    return (
        block.GetOutputPort("control").Eval(context)[0],
        block.GetOutputPort("status").Eval(context)[0],
    )


@pytest.mark.parametrize(
    ("config", "states"),
    [
        (PidConfig(kp=2.0), 0),
        (PidConfig(kp=2.0, ki=1.0), 1),
        (PidConfig(kp=1.0, ki=1.0, kd=0.1), 2),
    ],
)
def test_pid_declares_only_the_states_it_needs(config, states):
    pid = Pid(config)
    assert pid.CreateDefaultContext().num_continuous_states() == states
    assert [pid.get_input_port(i).get_name() for i in range(2)] == ["reference", "measurement"]
    assert type(pid.ToAutoDiffXd()) is Pid_[AutoDiffXd]
    discrete = DiscretePid(config, period=0.01)
    expected = (config.ki != 0) + 3 * (config.kd != 0)
    assert discrete.CreateDefaultContext().num_total_states() == expected
    assert type(discrete.ToAutoDiffXd()) is DiscretePid_[AutoDiffXd]


def test_p_control_of_an_integrator_has_time_constant_one_over_kp(session):
    # Course formula: ẋ = u, u = −Kp(x − r) converges with τ = 1/Kp.
    kp = 4.0
    logs = simulate_plant(
        LinearPlant([[0.0]], [[1.0]]),
        2.0,
        session=session,
        drive=feedback(Pid(PidConfig(kp=kp)), reference=[1.0]),
    )
    t, x = logs["state"]
    assert np.interp(1 / kp, t, x[:, 0]) == pytest.approx(1 - np.exp(-1), rel=1e-4)


def test_pid_linearisation_is_the_textbook_transfer():
    config = PidConfig(kp=2.0, ki=3.0, kd=0.1, derivative_filter=0.01)
    linear = linearize(
        Pid(config),
        [0.0, 0.0],
        None,
        input_port="measurement",
        output_port="control",
        fixed_inputs={"reference": [0.0]},
        equilibrium=False,
    )
    # From y to u: −(Kp + Ki/s + Kd s/(1 + T_f s)); at s = 0 the D part vanishes.
    s = 2.0j
    response = (linear.C() @ np.linalg.solve(s * np.eye(2) - linear.A(), linear.B()) + linear.D())[
        0, 0
    ]
    assert response == pytest.approx(-(2.0 + 3.0 / s + 0.1 * s / (1 + 0.01 * s)))


def _saturated_pi_step(anti_windup, session):
    # Kp = 1, Ki = 5: the unsaturated loop s² + 15 s + 50 has ζ = 1.06 (no overshoot).
    config = PidConfig(
        kp=1.0, ki=5.0, u_min=-1.0, u_max=1.0, anti_windup=anti_windup, back_calculation_gain=20.0
    )
    logs = simulate_plant(
        DcMotor(a=5.0, b=10.0), 4.0, session=session, drive=feedback(Pid(config), reference=[1.8])
    )
    t, w = logs["state"]
    return step_metrics(t, w[:, 0], 1.8)


def test_anti_windup_removes_the_overshoot_of_a_saturated_step(session):
    # Reaching 1.8 rad/s needs u = 0.9 of the ±1 V available and the linear loop is
    # overdamped, so any overshoot is windup: the plain PI integrates through the
    # saturated rise and overshoots by 9.2 %; clamping and back-calculation do not
    # (0.0 % measured; 0.1 % allows for the 2 % band of the integrator's accuracy).
    plain = _saturated_pi_step("none", session)
    clamped = _saturated_pi_step("clamping", session)
    back = _saturated_pi_step("back-calculation", session)
    assert plain.overshoot_percent > 5.0
    assert clamped.overshoot_percent < 0.1
    assert back.overshoot_percent < 0.1
    assert clamped.settling_time_s < 0.7 * plain.settling_time_s
    for m in (plain, clamped, back):
        assert abs(m.static_error_ratio) < 1e-3  # integral action: no static error


def course_simuler_pid(kp, ki, kd, consigne=100.0, n=300):
    """The course's correction of exercise 3 (the oracle)."""
    v, integral, e_prev, out = 0.0, 0.0, 0.0, []
    for _ in range(n):
        e = consigne - v
        integral = np.clip(integral + e, -2000, 2000)
        u = np.clip(kp * e + ki * integral + kd * (e - e_prev), -12, 12)
        e_prev = e
        v = 0.98 * v + 0.4 * u
        out.append(v)
    return np.array(out)


def test_discrete_pid_reproduces_the_course_loop(session):
    motor = DiscreteMotor()
    T = motor.period
    kp, ki = 0.3, 0.02
    pid = DiscretePid(
        PidConfig(
            kp=kp, ki=ki / T, u_min=-12, u_max=12, anti_windup="none", integral_limit=2000 * T
        ),
        period=T,
    )
    logs = simulate_plant(
        motor, 300 * T, session=session, drive=feedback(pid, reference=[100.0]), log_period=T
    )
    v = logs["state"][1][1:301, 0]
    np.testing.assert_allclose(v, course_simuler_pid(kp, ki, 0.0), rtol=1e-12, atol=1e-9)


def test_discrete_derivative_has_no_kick_and_the_period_aware_gain():
    T = 0.1
    pid = DiscretePid(
        PidConfig(kp=0.0, kd=0.5, derivative_on="error", derivative_filter=1e-12), period=T
    )
    context = pid.CreateDefaultContext()
    pid.GetInputPort("reference").FixValue(context, [0.0])
    pid.GetInputPort("measurement").FixValue(context, [-1.0])  # e = 1 on the first sample
    assert pid.GetOutputPort("control").Eval(context)[0] == 0.0  # no kick
    context.SetDiscreteState(pid.EvalUniquePeriodicDiscreteUpdate(context).value())
    pid.GetInputPort("measurement").FixValue(context, [-1.5])  # e rises by 0.5 in T
    assert pid.GetOutputPort("control").Eval(context)[0] == pytest.approx(0.5 * 0.5 / T)


def test_pid_status_and_safe_output_on_bad_input():
    pid = Pid(PidConfig(kp=10.0, u_min=-1.0, u_max=1.0))
    assert eval_control(pid, 1.0, 0.0) == (1.0, ControllerStatus.SATURATED)
    assert eval_control(pid, 0.05, 0.0) == (pytest.approx(0.5), ControllerStatus.OK)
    assert eval_control(pid, 1.0, np.nan) == (0.0, ControllerStatus.INVALID_INPUT)
    discrete = DiscretePid(PidConfig(kp=1.0, ki=1.0), period=0.1)
    assert eval_control(discrete, np.inf, 0.0) == (0.0, ControllerStatus.INVALID_INPUT)


def test_state_feedback_law_saturation_and_wrap():
    K = np.array([[2.0, 1.0]])
    block = StateFeedback(K, x_ref=[np.pi, 0.0], u_ref=[0.5], u_max=3.0, wrap=(0,))
    context = block.CreateDefaultContext()
    block.get_input_port().FixValue(context, [np.pi + 0.1, 0.2])
    assert block.GetOutputPort("control").Eval(context)[0] == pytest.approx(0.5 - 0.4)
    block.get_input_port().FixValue(context, [-np.pi + 0.1, 0.2])  # same angle, wrapped
    assert block.GetOutputPort("control").Eval(context)[0] == pytest.approx(0.5 - 0.4)
    block.get_input_port().FixValue(context, [np.pi + 2.0, 0.0])
    assert block.GetOutputPort("control").Eval(context)[0] == -3.0
    assert block.GetOutputPort("status").Eval(context)[0] == ControllerStatus.SATURATED
    block.get_input_port().FixValue(context, [np.nan, 0.0])
    assert block.GetOutputPort("control").Eval(context)[0] == 0.5
    assert block.GetOutputPort("status").Eval(context)[0] == ControllerStatus.INVALID_INPUT


def test_servo_state_feedback_rejects_a_constant_disturbance(session):
    A, B, C = np.array([[-5.0]]), np.array([[10.0]]), np.array([[1.0]])
    K, Ki = servo_lqr(A, B, C, [[1.0]], [[0.1]], [[100.0]])
    # The plant model is off by a constant input bias: ẋ = −5x + 10(u + 0.3).
    biased = LinearPlant([[-5.0]], [[10.0]])
    servo = ServoStateFeedback(K, Ki, C)

    def drive(builder, plant):
        block = builder.AddSystem(servo)
        bias = builder.AddSystem(ConstantVectorSource([0.3]))
        ref = builder.AddSystem(ConstantVectorSource([1.0]))
        add = builder.AddSystem(Adder(2, 1))
        builder.Connect(plant.GetOutputPort("state"), block.GetInputPort("state"))
        builder.Connect(ref.get_output_port(), block.GetInputPort("reference"))
        builder.Connect(block.GetOutputPort("control"), add.get_input_port(0))
        builder.Connect(bias.get_output_port(), add.get_input_port(1))
        builder.Connect(add.get_output_port(), plant.get_input_port())
        return {}

    _, x = simulate_plant(biased, 5.0, session=session, drive=drive)["state"]
    assert x[-1, 0] == pytest.approx(1.0, abs=1e-5)


def test_controller_configuration_errors():
    with pytest.raises(ValueError, match="u_min must be < u_max"):
        PidConfig(u_min=1.0, u_max=-1.0)
    with pytest.raises(
        ValueError, match="unknown anti_windup 'reset'; valid: clamping, back-calculation, none"
    ):
        PidConfig(anti_windup="reset")
    with pytest.raises(TypeError, match="config must be a PidConfig"):
        Pid({"kp": 1.0})
    with pytest.raises(ValueError, match=r"x_ref must have shape \(2,\)"):
        StateFeedback([[1.0, 2.0]], x_ref=[0.0])
    with pytest.raises(
        ValueError, match=r"Incompatible dimensions of Ki; expected \(1, 1\) but found \(1, 2\)"
    ):
        ServoStateFeedback([[1.0]], [[1.0, 2.0]], [[1.0]])


def test_a_car_follows_the_square_with_arcs_it_can_fly():
    """The waypoint follower's car mode on a rover that cannot turn on the spot: every
    command is one the car's own steering limit leaves as it is, the turns are flown on
    arcs of the minimum radius R = L / tan φ_max, and each corner is passed in order no
    farther than the arc tangent to both legs, R (√2 − 1)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput

    from modelfirst.diagrams.scenarios.hardware import corners_in_order
    from modelfirst.systems.controllers import WaypointFollower
    from modelfirst.systems.plants import Ackermann, MakeYawRateCar

    car = Ackermann()
    radius = car.min_turning_radius
    corners = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0]])
    builder = DiagramBuilder()
    follower = builder.AddSystem(
        WaypointFollower(corners, v_max=0.3, period=0.01, min_turn_radius=radius)
    )
    rover = builder.AddSystem(MakeYawRateCar(car))
    builder.Connect(rover.GetOutputPort("pose"), follower.GetInputPort("pose"))
    builder.Connect(follower.GetOutputPort("command"), rover.GetInputPort("command"))
    poses = LogVectorOutput(rover.GetOutputPort("pose"), builder, 0.01)
    commands = LogVectorOutput(follower.GetOutputPort("command"), builder, 0.01)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    Simulator(diagram, context).AdvanceTo(20.0)
    pose, command = poses.FindLog(context).data().T, commands.FindLog(context).data().T
    # Oracle: the car's limiter (Ackermann.limit_yaw_rate, written apart from the
    # follower) changes no command: none asks for a turn tighter than R, nor on the spot.
    flown = np.array([car.limit_yaw_rate(v, omega) for v, omega in command])
    np.testing.assert_array_equal(flown, command[:, 1])
    # Closed form: where the command stays on the limit, the path is a circle of radius
    # R (curvature Δθ / Δs over 10 ms steps, the command continuous in between).
    moving = command[:, 0] > 0.0  # (stopped at the end: no command)
    on_limit = moving & (np.abs(np.abs(command[:, 1]) - command[:, 0] / radius) < 1e-12)
    steady = np.flatnonzero(on_limit[:-2] & on_limit[1:-1] & on_limit[2:]) + 1
    assert steady.size > 100  # the three turns, over a second each
    heading = np.unwrap(pose[:, 2])
    step = np.linalg.norm(pose[steady + 1, :2] - pose[steady, :2], axis=1)
    turn = np.abs(heading[steady + 1] - heading[steady])
    np.testing.assert_allclose(turn / step, 1 / radius, rtol=1e-5)
    passed = corners_in_order(pose, corners, tolerance=0.35)
    assert np.all(passed[:3] <= radius * (np.sqrt(2) - 1) + 0.01)
    assert passed[-1] <= 0.05 and np.linalg.norm(pose[-1, :2]) <= 0.05  # ends at the start
    # Through the autopilot's own limit the skid follower would turn on the spot: not at all.
    assert car.limit_yaw_rate(0.0, 1.5) == 0.0
    assert car.limit_yaw_rate(0.3, 1.5) == pytest.approx(0.3 / radius)


def test_a_car_follower_refuses_legs_too_short_for_its_turns():
    from modelfirst.systems.controllers import WaypointFollower

    square = [[0.5, 0.0], [0.5, 0.5], [0.0, 0.5], [0.0, 0.0]]
    with pytest.raises(ValueError, match=r"leg 0 is 0.5 m, shorter than the 0.52 m before a"):
        WaypointFollower(square, min_turn_radius=0.52)
    WaypointFollower(square)  # a skid rover turns on the spot: any square will do
