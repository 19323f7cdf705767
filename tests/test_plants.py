"""Plants: structure, scalar conversion, batch dynamics, closed forms, errors."""

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd
from pydrake.symbolic import Expression, Variable

from modelfirst.analysis.fit import fit_circle
from modelfirst.analysis.linear import linearize
from modelfirst.systems.plants import (
    Ackermann,
    CartPole,
    DcMotor,
    DcMotorCurrent,
    DiscreteMotor,
    DoubleIntegrator,
    Holonomic,
    MakePlanarArmMultibody,
    Multicopter,
    MulticopterVelocity,
    Pendulum,
    PlanarArm,
    Plant,
    Plant_,
    Unicycle,
    UnreachableError,
)
from modelfirst.systems.simulation import run_open_loop

CONTINUOUS = {
    "unicycle": (Unicycle(), "command", ("state", "pose", "wheel_speeds"), 3),
    "unicycle-lag": (
        Unicycle(input="wheel_speeds", motor_time_constant=0.05),
        "wheel_speeds",
        ("state", "pose", "wheel_speeds"),
        5,
    ),
    "ackermann": (Ackermann(), "command", ("state", "pose"), 3),
    "ackermann-acceleration": (Ackermann(input="acceleration"), "command", ("state", "pose"), 4),
    "holonomic": (Holonomic(), "command", ("state", "pose"), 3),
    "mecanum": (Holonomic(input="wheel_speeds"), "wheel_speeds", ("state", "pose"), 3),
    "arm": (PlanarArm(link_lengths=(1.0, 0.7, 0.5)), "control", ("state", "end_effector"), 3),
    "pendulum": (Pendulum(), "control", ("state",), 2),
    "cart-pole": (CartPole(), "control", ("state",), 4),
    "motor": (DcMotor(), "control", ("state",), 1),
    "motor-current": (DcMotorCurrent(), "control", ("state",), 2),
    "double-integrator": (DoubleIntegrator(), "control", ("state",), 2),
    "multicopter": (Multicopter(), "attitude", ("state",), 9),
    "multicopter-velocity": (MulticopterVelocity(), "command", ("state",), 9),
}


@pytest.mark.parametrize("key", CONTINUOUS)
def test_structure_and_scalar_conversion(key):
    model, input_name, outputs, n = CONTINUOUS[key]
    plant = Plant(model)
    assert plant.num_input_ports() == 1
    assert plant.get_input_port().get_name() == input_name
    assert plant.get_input_port().size() == model.num_inputs
    assert [plant.get_output_port(i).get_name() for i in range(plant.num_output_ports())] == list(
        outputs
    )
    context = plant.CreateDefaultContext()
    assert context.num_continuous_states() == n
    assert context.num_discrete_state_groups() == 0
    assert type(plant.ToAutoDiffXd()) is Plant_[AutoDiffXd]
    symbolic = plant.ToSymbolic()
    assert type(symbolic) is Plant_[Expression]
    # The symbolic derivatives evaluated at a point equal the float ones.
    x = np.linspace(0.1, 0.9, n)
    u_vars = [Variable(f"u{i}") for i in range(model.num_inputs)]
    sym_context = symbolic.CreateDefaultContext()
    sym_context.SetContinuousState(x)
    symbolic.get_input_port().FixValue(sym_context, u_vars)
    u = np.linspace(-0.5, 0.5, model.num_inputs)
    env = dict(zip(u_vars, u, strict=True))
    xdot_sym = [e.Evaluate(env) for e in symbolic.EvalTimeDerivatives(sym_context).CopyToVector()]
    np.testing.assert_allclose(xdot_sym, model.f(x, u), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("key", CONTINUOUS)
def test_batch_dynamics_equal_leaf_system_derivatives(key, rng):
    model, *_ = CONTINUOUS[key]
    plant = Plant(model)
    context = plant.CreateDefaultContext()
    xs = rng.normal(size=(16, model.num_states))
    us = rng.normal(size=(16, model.num_inputs))
    batch = model.f(xs, us)
    assert batch.shape == xs.shape
    for x, u, expected in zip(xs, us, batch, strict=True):
        context.SetContinuousState(x)
        plant.get_input_port().FixValue(context, u)
        np.testing.assert_allclose(
            plant.EvalTimeDerivatives(context).CopyToVector(), expected, rtol=1e-13, atol=1e-13
        )


def test_discrete_motor_is_the_course_recurrence_with_saturation():
    motor = DiscreteMotor()
    plant = Plant(motor)
    context = plant.CreateDefaultContext()
    assert context.num_discrete_state_groups() == 1
    assert context.num_continuous_states() == 0
    context.SetDiscreteState([10.0])
    plant.get_input_port().FixValue(context, [100.0])  # saturated to 12 V
    update = plant.EvalUniquePeriodicDiscreteUpdate(context).get_vector().CopyToVector()
    np.testing.assert_allclose(update, [0.98 * 10.0 + 0.4 * 12.0])
    np.testing.assert_allclose(
        motor.f(np.array([[1.0], [2.0]]), np.array([[-1.0], [-20.0]])).ravel(), [0.58, 1.96 - 4.8]
    )
    assert type(plant.ToAutoDiffXd()) is Plant_[AutoDiffXd]


def test_non_finite_input_applies_the_safe_input():
    plant = Plant(Unicycle())
    context = plant.CreateDefaultContext()
    plant.get_input_port().FixValue(context, [np.nan, 1.0])
    np.testing.assert_array_equal(plant.EvalTimeDerivatives(context).CopyToVector(), np.zeros(3))


def test_unicycle_constant_command_closes_a_circle_of_radius_v_over_omega(session):
    v, w = 0.4, 0.8
    logs = run_open_loop(Unicycle(), [v, w], 2 * np.pi / w, session=session, logged=("pose",))
    _, pose = logs["pose"]
    _, radius = fit_circle(pose[:, :2])
    # Error-controlled RK3 at relative accuracy 1e-6 (Session.simulate): the circle
    # closes to well under a millimetre and θ reaches 2π to the same accuracy.
    assert radius == pytest.approx(v / w, rel=1e-6)
    assert np.linalg.norm(pose[-1, :2] - pose[0, :2]) < 1e-4
    assert pose[-1, 2] == pytest.approx(2 * np.pi, rel=1e-6)


def test_unicycle_wheel_kinematics_round_trip(rng):
    robot = Unicycle(wheel_radius=0.05, track_width=0.3)
    commands = rng.normal(size=(50, 2))
    wheels = robot.wheel_speeds_from_command(commands)
    np.testing.assert_allclose(robot.command_from_wheel_speeds(wheels), commands, atol=1e-14)
    # Turn in place: equal and opposite wheels; straight: equal wheels.
    np.testing.assert_allclose(robot.wheel_speeds_from_command(np.array([0.0, 1.0])), [-3.0, 3.0])
    np.testing.assert_allclose(robot.wheel_speeds_from_command(np.array([0.5, 0.0])), [10.0, 10.0])


def test_unicycle_lag_wheel_speed_reaches_63_percent_at_tau(session):
    tau = 0.1
    robot = Unicycle(input="wheel_speeds", motor_time_constant=tau)
    t, wheels = run_open_loop(
        robot, [2.0, 2.0], 5 * tau, session=session, logged=("wheel_speeds",)
    )["wheel_speeds"]
    # Linear interpolation of the 1/256 s log: error h²/8·|y''| ≈ 1.1e-4 relative here.
    assert np.interp(tau, t, wheels[:, 0]) == pytest.approx(2.0 * (1 - np.exp(-1)), rel=3e-4)


@pytest.mark.parametrize("steering", [0.1, 0.3, -0.45])
def test_ackermann_turning_radius_is_l_over_tan_phi(steering, session):
    car = Ackermann(wheelbase=0.3, steering_max=np.pi / 6)
    expected = 0.3 / np.tan(abs(steering))
    t_final = 2 * np.pi * expected / 0.5
    _, pose = run_open_loop(car, [0.5, steering], t_final, session=session, logged=("pose",))[
        "pose"
    ]
    _, radius = fit_circle(pose[:, :2])
    assert radius == pytest.approx(expected, rel=1e-6)
    assert car.turning_radius(steering) == pytest.approx(expected)


def test_ackermann_min_radius_and_saturation():
    car = Ackermann(wheelbase=0.3, steering_max=np.deg2rad(30))
    assert car.min_turning_radius == pytest.approx(0.3 * np.sqrt(3), rel=1e-12)  # ≈ 0.52 m
    x = np.zeros(3)
    np.testing.assert_allclose(car.f(x, np.array([1.0, 1.2])), car.f(x, np.array([1.0, np.pi / 6])))


def test_mecanum_inverse_then_forward_is_identity(rng):
    base = Holonomic(wheel_radius=0.05, half_length=0.2, half_width=0.15)
    commands = rng.normal(size=(40, 3))
    wheels = base.wheel_speeds_from_command(commands)
    np.testing.assert_allclose(base.command_from_wheel_speeds(wheels), commands, atol=1e-12)
    # Pure sideways motion: front-left and rear-right turn backwards.
    np.testing.assert_allclose(
        base.wheel_speeds_from_command(np.array([0.0, 1.0, 0.0])), [-20.0, 20.0, 20.0, -20.0]
    )


def test_holonomic_moves_sideways_in_the_world_frame():
    base = Holonomic()
    x = np.array([0.0, 0.0, np.pi / 2])  # facing +y, so body +y is world −x
    np.testing.assert_allclose(base.f(x, np.array([0.0, 1.0, 0.0])), [-1.0, 0.0, 0.0], atol=1e-15)


def test_arm_fk_of_ik_is_identity_for_both_elbows(rng):
    arm = PlanarArm(link_lengths=(1.0, 0.8))
    r_min, r_max = arm.reach
    for _ in range(100):
        r, a = rng.uniform(r_min + 1e-6, r_max - 1e-6), rng.uniform(-np.pi, np.pi)
        target = np.array([r * np.cos(a), r * np.sin(a)])
        down, up = arm.inverse_kinematics(target)
        assert down[1] >= 0 >= up[1]
        np.testing.assert_allclose(
            arm.forward_kinematics(np.array([down, up])), [target, target], atol=1e-12
        )


def test_arm_jacobian_matches_finite_differences_and_multibody(rng):
    arm = PlanarArm(link_lengths=(0.9, 0.6, 0.4))
    q = rng.uniform(-np.pi, np.pi, size=3)
    eps = 1e-6
    numeric = np.column_stack(
        [
            (arm.forward_kinematics(q + eps * e) - arm.forward_kinematics(q - eps * e)) / (2 * eps)
            for e in np.eye(3)
        ]
    )
    np.testing.assert_allclose(arm.jacobian(q), numeric, atol=1e-8)
    plant = MakePlanarArmMultibody(arm, tip_masses=[1.0, 0.5, 0.2])
    assert plant.num_positions() == 3 and plant.num_actuators() == 3
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    tip = plant.GetFrameByName("tip").CalcPoseInWorld(context).translation()
    np.testing.assert_allclose(tip[:2], arm.forward_kinematics(q), atol=1e-12)


def test_arm_multibody_hanging_equilibrium_and_gravity_torque():
    arm = PlanarArm(link_lengths=(1.0,))
    plant = MakePlanarArmMultibody(arm, tip_masses=[2.0], gravity=9.81)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, [0.0])  # horizontal: gravity torque m g l
    tau_g = plant.CalcGravityGeneralizedForces(context)
    assert tau_g[0] == pytest.approx(-2.0 * 9.81 * 1.0)


def test_arm_workspace_and_unreachable_target():
    arm = PlanarArm(link_lengths=(1.0, 0.8))
    assert arm.reach == pytest.approx((0.2, 1.8))
    with pytest.raises(UnreachableError, match=r"expected a distance in \[0.2, 1.8\]"):
        arm.inverse_kinematics([2.0, 0.0])
    with pytest.raises(UnreachableError):
        arm.inverse_kinematics([0.1, 0.0])
    with pytest.raises(ValueError, match="needs 2 links"):
        PlanarArm(link_lengths=(1.0, 1.0, 1.0)).inverse_kinematics([1.0, 0.0])


def test_pendulum_energy_is_conserved_without_damping(session):
    pendulum = Pendulum(damping=0.0)
    _, x = run_open_loop(pendulum, [0.0], 5.0, session=session, x0=[1.0, 0.0])["state"]
    energy = pendulum.energy(x)
    # Error-controlled RK3 at 1e-6 relative accuracy: the energy drifts by < 1e-4.
    assert np.ptp(energy) / energy[0] < 1e-4


def test_linearisations_match_closed_forms():
    pendulum = Pendulum(mass=2.0, length=0.5, damping=0.3)
    eq = pendulum.upright()
    linear = linearize(Plant(pendulum), eq.x, eq.u)
    ml2 = 2.0 * 0.25
    np.testing.assert_allclose(linear.A(), [[0, 1], [9.81 / 0.5, -0.3 / ml2]], atol=1e-12)
    np.testing.assert_allclose(linear.B(), [[0], [1 / ml2]], atol=1e-12)

    cart_pole = CartPole(cart_mass=1.0, pole_mass=0.1, length=0.5)
    eq = cart_pole.upright()
    linear = linearize(Plant(cart_pole), eq.x, eq.u)
    g, mc, mp, l = 9.81, 1.0, 0.1, 0.5
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2, 1] = mp * g / mc
    A[3, 1] = (mc + mp) * g / (mc * l)
    np.testing.assert_allclose(linear.A(), A, atol=1e-12)
    np.testing.assert_allclose(linear.B().ravel(), [0, 0, 1 / mc, 1 / (mc * l)], atol=1e-12)


def test_linearize_names_ports_and_handles_discrete_and_off_equilibrium():
    motor = linearize(Plant(DiscreteMotor()), [0.0], [0.0])
    assert motor.time_period() == 1 / 64
    np.testing.assert_allclose(motor.A(), [[0.98]])
    with pytest.raises(ValueError, match="3 output ports; name one of: state, pose, wheel_speeds"):
        linearize(Plant(Unicycle()), np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="unknown output port 'posture'; valid: state, pose"):
        linearize(Plant(Unicycle()), np.zeros(3), np.zeros(2), output_port="posture")
    moving = linearize(
        Plant(Unicycle()), [0, 0, 0.3], [1.0, 0.0], output_port="pose", equilibrium=False
    )
    np.testing.assert_allclose(moving.A()[:2, 2], [-np.sin(0.3), np.cos(0.3)])
    # Affine form ẋ ≈ A x + B u + f0: exact at the expansion point.
    x0, u0 = np.array([0, 0, 0.3]), np.array([1.0, 0.0])
    np.testing.assert_allclose(
        moving.A() @ x0 + moving.B() @ u0 + moving.f0(), [np.cos(0.3), np.sin(0.3), 0.0]
    )


def test_first_order_motor_reaches_63_percent_at_one_over_a(session):
    motor = DcMotor(a=5.0, b=10.0)
    t, w = run_open_loop(motor, [1.0], 1.0, session=session)["state"]
    assert np.interp(0.2, t, w[:, 0]) == pytest.approx(2.0 * (1 - np.exp(-1)), rel=1e-4)
    assert motor.steady_state(1.0).x[0] == pytest.approx(2.0)


def test_two_state_motor_steady_state_speed():
    motor = DcMotorCurrent()
    # Steady state: ω/u = K / (b R + K²).
    K, b, R = motor.torque_constant, motor.friction, motor.resistance
    x_ss = -np.linalg.solve(motor.A, motor.B.ravel())
    assert x_ss[0] == pytest.approx(K / (b * R + K**2))
    np.testing.assert_allclose(motor.f(x_ss, np.array([1.0])), [0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize(
    ("factory", "match"),
    [
        (lambda: Unicycle(wheel_radius=-1.0), "wheel_radius must be finite and > 0; found -1.0"),
        (lambda: Unicycle(input="speed"), "unknown input 'speed'; valid: command, wheel_speeds"),
        (lambda: Unicycle(motor_time_constant=float("nan")), "motor_time_constant"),
        (lambda: Ackermann(steering_max=2.0), "steering_max must be < π/2"),
        (lambda: PlanarArm(link_lengths=()), "at least one length"),
        (lambda: PlanarArm(link_lengths=(1.0, 0.0)), r"link_lengths\[1\] must be finite and > 0"),
        (lambda: DcMotor(a="5"), "a must be a real number; found str"),
        (lambda: Pendulum(mass=0.0), "mass must be finite and > 0"),
        (lambda: Plant("pendulum"), "Plant expects a PlantModel; found str"),
    ],
)
def test_bad_parameters_fail_at_construction(factory, match):
    with pytest.raises((ValueError, TypeError), match=match):
        factory()


def test_bad_batch_shapes_are_rejected():
    with pytest.raises(ValueError, match=r"x must have shape \(3,\) or \(N, 3\); found \(2,\)"):
        Unicycle().f(np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match=r"u must have shape \(2,\)"):
        Unicycle().f(np.zeros(3), np.zeros(3))


def test_multicopter_velocity_loop_poles_match_the_closed_form():
    model = MulticopterVelocity()
    c = model.vehicle
    hover = model.hover()
    np.testing.assert_allclose(model.f(hover.x, hover.u), 0.0, atol=1e-12)
    np.testing.assert_allclose(c.f(c.hover().x, c.hover().u), 0.0, atol=1e-12)
    A = linearize(Plant(model), hover.x, hover.u).A()
    # Horizontal: v̇ = gθ − (c/m)v, τθ̇ = (K(v_ref − v) + (c/m)v)/g − θ
    #   -> s² + (1/τ + c/m)s + K/τ = 0 (x and y); vertical: s = −K_z; position, yaw: 0.
    tau, k, kv = c.attitude_time_constant, c.drag / c.mass, model.horizontal_gain
    horizontal = np.roots([1.0, 1.0 / tau + k, kv / tau])
    expected = np.r_[horizontal, horizontal, -model.vertical_gain, np.zeros(4)]
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(A)), np.sort_complex(expected), atol=1e-9
    )


def test_velocity_loop_attitude_gives_exactly_the_requested_force():
    model = MulticopterVelocity()
    c = model.vehicle
    rng = np.random.default_rng(5)
    for _ in range(50):
        x = np.zeros(9)
        x[3:6] = rng.uniform(-1, 1, 3)
        x[8] = rng.uniform(-np.pi, np.pi)
        command = np.r_[x[3:6] + rng.uniform(-0.5, 0.5, 3), 0.0]  # within the tilt limit
        roll, pitch, _, thrust = model.attitude_command(x, command)
        x[6:8] = roll, pitch  # attitude reached: the thrust acts along the new body z
        accel = c.f(x, [roll, pitch, 0.0, thrust])[3:6]
        wanted = model.horizontal_gain * (command[:3] - x[3:6])
        wanted[2] = model.vertical_gain * (command[2] - x[5])
        np.testing.assert_allclose(accel, wanted, atol=1e-9)


def test_multicopter_validates_its_parameters():
    with pytest.raises(ValueError, match="max_thrust must exceed the weight"):
        Multicopter(mass=2.0, max_thrust=10.0)
    with pytest.raises(ValueError, match="max_tilt"):
        Multicopter(max_tilt=2.0)


def test_simulated_copter_lands_without_crossing_the_ground():
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

    from modelfirst.systems.plants import MakeSimulatedCopter

    builder = DiagramBuilder()
    copter = builder.AddSystem(MakeSimulatedCopter())
    command = builder.AddSystem(ConstantVectorSource([1.0, 0.0, 0.0, 0.0]))  # ignored
    land = builder.AddSystem(ConstantVectorSource([1.0]))
    builder.Connect(command.get_output_port(), copter.GetInputPort("command"))
    builder.Connect(land.get_output_port(), copter.GetInputPort("land"))
    log = LogVectorOutput(copter.GetOutputPort("state"), builder, 0.01)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    diagram.GetSubsystemContext(copter, context).SetContinuousState(
        MulticopterVelocity().hover((0.0, 0.0, 2.0)).x
    )
    Simulator(diagram, context).AdvanceTo(15.0)
    z = log.FindLog(context).data()[2]
    assert z.min() >= 0.0 and z[-1] < 0.01
    np.testing.assert_allclose(log.FindLog(context).data()[:2, -1], 0.0, atol=1e-9)
    descent = -np.diff(z) / 0.01
    assert descent.max() <= 0.5 + 1e-3  # never faster than the land speed
