"""The differential drive's cascade (discrete wheel-speed PI at 1/1024 s on DC motors)
against an exact discrete-time oracle, and its kinematics against the closed form."""

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, ZeroOrderHold

from modelfirst.systems.plants import DcMotor, Unicycle
from modelfirst.systems.plants.unicycle import MakeCascadedDiffDrive

T = 1.0 / 1024.0


def _run(command, duration, **kwargs):
    builder = DiagramBuilder()
    drive = builder.AddSystem(MakeCascadedDiffDrive(**kwargs))
    source = builder.AddSystem(ConstantVectorSource(command))
    hold = builder.AddSystem(ZeroOrderHold(1.0 / 64.0, 2))
    builder.Connect(source.get_output_port(), hold.get_input_port())
    builder.Connect(hold.get_output_port(), drive.GetInputPort("command"))
    wheels = LogVectorOutput(drive.GetOutputPort("wheel_speeds"), builder, T)
    poses = LogVectorOutput(drive.GetOutputPort("pose"), builder, T)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.get_mutable_integrator().set_target_accuracy(1e-9)
    simulator.AdvanceTo(duration)
    context = simulator.get_context()
    return wheels.FindLog(context), poses.FindLog(context)


def _oracle(reference, steps, motor, kp, ki, voltage_max):
    """The sampled loop in closed form: ZOH motor ω⁺ = e^{−aT} ω + (b/a)(1 − e^{−aT}) u,
    u_k = sat(Kp e_k + Ki T Σ_{j<k} e_j)."""
    decay = np.exp(-motor.a * T)
    gain = motor.b / motor.a * (1.0 - decay)
    omega, integral, out = np.zeros(2), np.zeros(2), []
    for k in range(steps):
        out.append(omega.copy())
        # The command's hold and the wheel sampler both update at t = 0: the sampler
        # reads the hold's value from before its update (zero), so the step enters at T.
        error = (reference if k > 0 else 0.0) - omega
        u = np.clip(kp * error + ki * integral, -voltage_max, voltage_max)
        integral += T * error
        omega = decay * omega + gain * u
    return np.array(out)


def test_wheel_speeds_follow_the_exact_sampled_loop():
    robot, motor = Unicycle(), DcMotor()
    command = np.array([0.3, 1.0])
    wheels, _ = _run(command, 1.0)
    reference = robot.wheel_speeds_from_command(command)
    expected = _oracle(reference, len(wheels.sample_times()), motor, 4.9, 90.0, 12.0)
    np.testing.assert_allclose(wheels.data().T, expected, atol=1e-6)
    # Integral action: no static error (after the windup of the saturated start).
    np.testing.assert_allclose(wheels.data()[:, -1], reference, rtol=1e-6)


def test_voltage_saturation_is_what_the_oracle_predicts():
    # A 1 m/s step needs 30 rad/s per wheel: Kp e = 147 V, clipped at 12 V.
    command = np.array([1.0, 0.0])
    wheels, _ = _run(command, 0.3)
    reference = Unicycle().wheel_speeds_from_command(command)
    expected = _oracle(reference, len(wheels.sample_times()), DcMotor(), 4.9, 90.0, 12.0)
    np.testing.assert_allclose(wheels.data().T, expected, atol=1e-6)


def test_circle_radius_is_v_over_omega_and_nan_stops_the_wheels():
    v, omega = 0.2, 0.8
    _, poses = _run([v, omega], 12.0)
    xy = poses.data()[:2, poses.sample_times() > 2.0].T
    # Algebraic circle fit: x² + y² + D x + E y + F = 0.
    coefficients = np.linalg.lstsq(
        np.column_stack([xy, np.ones(len(xy))]), -np.sum(xy**2, axis=1), rcond=None
    )[0]
    centre = -coefficients[:2] / 2
    radius = np.linalg.norm(xy - centre, axis=1)
    np.testing.assert_allclose(radius, v / omega, rtol=2e-3)
    wheels, poses = _run([np.nan, 0.0], 0.5)
    assert np.all(np.isfinite(poses.data()))
    np.testing.assert_array_equal(wheels.data(), 0.0)
