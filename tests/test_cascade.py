"""The differential drive's cascade (discrete wheel-speed PI at 1/1024 s on DC motors)
against an exact discrete-time oracle, between samples too, its pose against scipy's
integration of the oracle's wheel speeds, and its kinematics against the closed form."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, ZeroOrderHold
from scipy.integrate import solve_ivp

from modelfirst.systems.plants import CascadedDiffDrive, DcMotor, Unicycle

T = 1.0 / 1024.0
KP, KI, V_MAX = 4.9, 90.0, 12.0


class _StepAt(LeafSystem):
    """``value`` from ``t0`` [s] on, zero before."""

    def __init__(self, t0, value):
        super().__init__()
        self.DeclareVectorOutputPort(
            "y", 2, lambda c, out: out.SetFromVector(value if c.get_time() >= t0 else [0, 0])
        )


def _run(command, duration, *, hold=1.0 / 64.0, log=T, step_at=None, **kwargs):
    builder = DiagramBuilder()
    drive = builder.AddSystem(CascadedDiffDrive(**kwargs))
    source = builder.AddSystem(
        ConstantVectorSource(command) if step_at is None else _StepAt(step_at, command)
    )
    held = builder.AddSystem(ZeroOrderHold(hold, 2))
    builder.Connect(source.get_output_port(), held.get_input_port())
    builder.Connect(held.get_output_port(), drive.GetInputPort("command"))
    names = ("wheel_speeds", "pose", "voltage")
    logs = [LogVectorOutput(drive.GetOutputPort(n), builder, log) for n in names]
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration)
    return [logger.FindLog(simulator.get_context()) for logger in logs]


def _oracle(reference, steps, motor, *, start=1):
    """The sampled loop in closed form: ZOH motor ω⁺ = e^{−aT} ω + (b/a)(1 − e^{−aT}) u,
    u_k = sat(Kp e_k + Ki T Σ_{j<k} e_j), the reference r_k from step ``start`` on (before:
    zero). Returns ω_k and u_k, k < steps."""
    decay = np.exp(-motor.a * T)
    gain = motor.b / motor.a * (1.0 - decay)
    omega, integral, speeds, voltages = np.zeros(2), np.zeros(2), [], []
    for k in range(steps):
        speeds.append(omega.copy())
        error = (reference if k >= start else 0.0) - omega
        u = np.clip(KP * error + KI * integral, -V_MAX, V_MAX)
        voltages.append(u)
        integral += T * error
        omega = decay * omega + gain * u
    return np.array(speeds), np.array(voltages)


def _between(speeds, voltages, t, motor):
    """ω at times t from the oracle's samples, ω(kT + h) = ω_k + (b u_k − a ω_k)(1 −
    e^{−ah})/a, a sample time belonging to the period it ends."""
    k = np.maximum(np.ceil(t / T - 1e-9).astype(int) - 1, 0)
    h = t - k * T
    grow = -np.expm1(-motor.a * h)[:, None] / motor.a
    return speeds[k] + (motor.b * voltages[k] - motor.a * speeds[k]) * grow


def test_wheel_speeds_follow_the_exact_sampled_loop():
    # The command's hold and the cascade's first read are at t = 0, where the hold still
    # gives zero: the command is read at T (one inner period after the hold's tick).
    robot, motor = Unicycle(), DcMotor()
    command = np.array([0.3, 1.0])
    wheels, _, voltage = _run(command, 1.0)
    reference = robot.wheel_speeds_from_command(command)
    expected, voltages = _oracle(reference, len(wheels.sample_times()), motor)
    np.testing.assert_allclose(wheels.data().T, expected, rtol=0, atol=1e-11)
    # At a sample time kT the voltage is still the one of the period it ends, u_{k−1}
    # (Drake's convention: a discrete output changes after its update at that time).
    np.testing.assert_allclose(voltage.data()[:, 1:].T, voltages[:-1], rtol=0, atol=1e-9)
    # Integral action: no static error (after the windup of the saturated start).
    np.testing.assert_allclose(wheels.data()[:, -1], reference, rtol=1e-6)


def test_between_samples_and_in_saturation_the_outputs_are_the_exact_loop():
    # A 1 m/s step needs 30 rad/s per wheel: Kp e = 147 V, clipped at 12 V. Logged every
    # 1/100 s, between the inner samples.
    motor = DcMotor()
    command = np.array([1.0, 0.0])
    wheels, *_ = _run(command, 0.6, log=0.01)
    reference = Unicycle().wheel_speeds_from_command(command)
    speeds, voltages = _oracle(reference, 700, motor)
    assert np.any(voltages == V_MAX)
    t = wheels.sample_times()
    np.testing.assert_allclose(wheels.data().T, _between(speeds, voltages, t, motor), atol=1e-11)


def test_pose_is_the_integral_of_the_oracle_wheel_speeds():
    robot, motor = Unicycle(), DcMotor()
    command = np.array([0.25, 0.6])
    _, poses, _ = _run(command, 2.0, log=1 / 50)
    speeds, voltages = _oracle(robot.wheel_speeds_from_command(command), 2100, motor)

    def pose_dot(t, pose):
        wheels = _between(speeds, voltages, np.array([t]), motor)[0]
        v, w = robot.command_from_wheel_speeds(wheels)
        return [v * np.cos(pose[2]), v * np.sin(pose[2]), w]

    t = poses.sample_times()
    sol = solve_ivp(pose_dot, (0, t[-1]), [0, 0, 0], t_eval=t, rtol=1e-11, atol=1e-12,
                    max_step=T / 2)  # fmt: skip
    np.testing.assert_allclose(poses.data(), sol.y, rtol=0, atol=1e-8)


def test_a_command_between_reads_reaches_the_wheels_at_the_next_read():
    # An upstream held every 1/20 s (the pursuit's rate) whose command changes at its
    # tick 0.05 s, and a cascade reading every 1/64 s: the read at T + 3/64 s = 49 T
    # still sees zero; the command is read at T + 4/64 s = 65 T (a hold of P at most).
    motor = DcMotor()
    command = np.array([0.3, 0.0])
    wheels, *_ = _run(command, 0.3, hold=0.05, step_at=0.05)
    reference = Unicycle().wheel_speeds_from_command(command)
    expected, _ = _oracle(reference, len(wheels.sample_times()), motor, start=65)
    np.testing.assert_allclose(wheels.data().T, expected, rtol=0, atol=1e-11)
    assert np.all(wheels.data()[:, :66] == 0.0) and np.all(wheels.data()[:, 66] > 0.0)


def test_circle_radius_is_v_over_omega_and_nan_stops_the_wheels():
    v, omega = 0.2, 0.8
    _, poses, _ = _run([v, omega], 12.0)
    xy = poses.data()[:2, poses.sample_times() > 2.0].T
    # Algebraic circle fit: x² + y² + D x + E y + F = 0.
    coefficients = np.linalg.lstsq(
        np.column_stack([xy, np.ones(len(xy))]), -np.sum(xy**2, axis=1), rcond=None
    )[0]
    centre = -coefficients[:2] / 2
    radius = np.linalg.norm(xy - centre, axis=1)
    np.testing.assert_allclose(radius, v / omega, rtol=2e-3)
    wheels, poses, _ = _run([np.nan, 0.0], 0.5)
    assert np.all(np.isfinite(poses.data()))
    np.testing.assert_array_equal(wheels.data(), 0.0)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(command_period=1 / 100), ValueError, "whole multiple of period"),
        (dict(period=0.0), ValueError, "period must be"),
        (dict(kp=-1.0), ValueError, "kp must be"),
        (dict(robot=DcMotor()), TypeError, "robot must be a Unicycle"),
    ],
)
def test_bad_parameters_are_rejected(kwargs, error, match):
    with pytest.raises(error, match=match):
        CascadedDiffDrive(**kwargs)
