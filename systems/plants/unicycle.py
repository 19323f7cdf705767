"""Differential-drive robot (unicycle kinematics) with optional wheel-motor lag, and the
cascade of its wheel-speed loops."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from pydrake.symbolic import MakeVectorVariable
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import (
    LinearSystem,
    MatrixGain,
    Multiplexer,
    Saturation,
    SymbolicVectorSystem,
    ZeroOrderHold,
)

from modelfirst.systems.numerics import stack
from modelfirst.systems.plants.base import OutputSpec, PlantModel, pose_output
from modelfirst.systems.plants.dc_motor import DcMotor
from modelfirst.systems.validation import check_choice, check_positive

I2 = np.eye(2)
ONES2 = np.ones(2)


@dataclass(frozen=True)
class Unicycle(PlantModel):
    r"""Differential drive: two wheels of radius ``r`` on an axle of width ``W``.

    .. math::

        \dot x = v\cos\theta,\quad \dot y = v\sin\theta,\quad \dot\theta = \omega,
        \qquad v = r\frac{\omega_R + \omega_L}{2},\quad
        \omega = r\frac{\omega_R - \omega_L}{W}

    Parameters
    ----------
    wheel_radius : float
        ``r`` [m].
    track_width : float
        ``W``, distance between the wheel contact points [m].
    input : {"command", "wheel_speeds"}
        Input port: body command ``(v [m/s], ω [rad/s])`` or wheel speeds
        ``(ω_L, ω_R)`` [rad/s].
    motor_time_constant : float
        τ [s] of a first-order lag between the requested and the actual wheel
        speeds (``τ ω̇_w = ω_w,ref − ω_w``); 0 means no lag. With a lag the state
        gains the two actual wheel speeds.

    State ``(x [m], y [m], θ [rad])`` (+ ``(ω_L, ω_R)`` with a lag). Outputs
    ``state``, ``pose`` (x, y, θ) and ``wheel_speeds`` (actual, rad/s).
    """

    wheel_radius: float = 0.033
    track_width: float = 0.16
    input: str = "command"
    motor_time_constant: float = 0.0

    def __post_init__(self):
        check_positive("wheel_radius", self.wheel_radius)
        check_positive("track_width", self.track_width)
        check_choice("input", self.input, ("command", "wheel_speeds"))
        check_positive("motor_time_constant", self.motor_time_constant, allow_zero=True)

    @property
    def has_lag(self) -> bool:
        return self.motor_time_constant > 0.0

    @property
    def state_names(self):
        return ("x", "y", "theta") + (("omega_l", "omega_r") if self.has_lag else ())

    @property
    def input_port_name(self):
        return self.input

    @property
    def input_names(self):
        return ("v", "omega") if self.input == "command" else ("omega_l", "omega_r")

    def wheel_speeds_from_command(self, command):
        """Inverse kinematics ``(v, ω) -> (ω_L, ω_R)`` [rad/s], batch over leading axes."""
        v, w = command[..., 0], command[..., 1]
        half = 0.5 * self.track_width * w
        return stack((v - half) / self.wheel_radius, (v + half) / self.wheel_radius)

    def command_from_wheel_speeds(self, wheel_speeds):
        """Forward kinematics ``(ω_L, ω_R) -> (v [m/s], ω [rad/s])``."""
        wl, wr = wheel_speeds[..., 0], wheel_speeds[..., 1]
        r = self.wheel_radius
        return stack(0.5 * r * (wr + wl), r * (wr - wl) / self.track_width)

    def _requested_wheel_speeds(self, u):
        return self.wheel_speeds_from_command(u) if self.input == "command" else u

    def _actual_wheel_speeds(self, x, u):
        return x[..., 3:5] if self.has_lag else self._requested_wheel_speeds(u)

    def dynamics(self, x, u):
        wheels = self._actual_wheel_speeds(x, u)
        body = self.command_from_wheel_speeds(wheels)
        v, w, theta = body[..., 0], body[..., 1], x[..., 2]
        pose_dot = stack(v * np.cos(theta), v * np.sin(theta), w)
        if not self.has_lag:
            return pose_dot
        lag = (self._requested_wheel_speeds(u) - wheels) / self.motor_time_constant
        return np.concatenate([pose_dot, lag], axis=-1)

    def outputs(self):
        return (
            *super().outputs(),
            pose_output(),
            OutputSpec("wheel_speeds", 2, self._actual_wheel_speeds, feedthrough=not self.has_lag),
        )


class FiniteCommand(LeafSystem):
    """``command`` in, ``command`` out: the input when every entry is finite, else zeros
    (stop). Its output is recomputed only when its input changes (its one prerequisite), so
    in front of a fast C++ inner loop fed by held commands it costs nothing per step.

    .. pydrake_system::

        name: FiniteCommand
        input_ports:
        - command
        output_ports:
        - command
    """

    def __init__(self, size: int = 2):
        super().__init__()
        self._command = self.DeclareVectorInputPort("command", size)
        self.DeclareVectorOutputPort(
            "command",
            size,
            self._calc,
            prerequisites_of_calc={self.input_port_ticket(self._command.get_index())},
        )

    def _calc(self, context, output):
        command = self._command.Eval(context)
        output.SetFromVector(command if np.all(np.isfinite(command)) else np.zeros(command.size))


def MakeCascadedDiffDrive(
    robot: Unicycle | None = None,
    motor: DcMotor | None = None,
    *,
    kp: float = 4.9,
    ki: float = 90.0,
    voltage_max: float = 12.0,
    period: float = 1.0 / 1024.0,
) -> Diagram:
    r"""A differential drive whose wheels are DC motors under a discrete wheel-speed PI
    loop (the cascade's inner loop), with the ``Unicycle``'s ports: ``command`` (v [m/s],
    ω [rad/s]) in; ``state`` and ``pose`` (x, y, θ), ``wheel_speeds`` (actual ω_L, ω_R
    [rad/s]) and ``voltage`` (V, per wheel) out.

    The command becomes wheel-speed references (inverse kinematics of ``robot``); each wheel's
    PI, sampled every ``period`` T [s] (1/1024 s: about 1 kHz; e_k = e(kT), held),
    :math:`u_k = \mathrm{sat}_{\pm V_{max}}(K_p e_k + K_i T \sum_{j<k} e_j)`, held over
    [kT, (k+1)T), drives its motor :math:`\dot\omega = -a\omega + b u` (``motor``,
    default ``DcMotor()``: a = 5 s⁻¹, b = 10). The defaults place the continuous closed
    loop's poles at ω_n = 30 rad/s, ζ = 0.9 (s² + (a + b K_p) s + b K_i). ``robot``
    (default ``Unicycle()``) gives r and W; its own input and lag are not used (the motors
    are the lag).

    Everything but :class:`FiniteCommand` (a non-finite command stops the wheels) is a
    C++ block — the kinematics a ``SymbolicVectorSystem`` of :meth:`Unicycle.dynamics`, the
    PI a discrete ``LinearSystem``, the motors a ``LinearSystem``, the limit a
    ``Saturation`` — so the 1 kHz loop runs at about 100× real time. The integral is not
    clamped while the voltage saturates (no anti-windup in Drake's primitives): keep the
    commanded accelerations within what ``voltage_max`` gives (the velocity smoother does).
    """
    robot = (
        Unicycle(input="wheel_speeds")
        if robot is None
        else replace(robot, input="wheel_speeds", motor_time_constant=0.0)
    )
    motor = motor or DcMotor()
    check_positive("kp", kp, allow_zero=True)
    check_positive("ki", ki, allow_zero=True)
    check_positive("voltage_max", voltage_max)
    check_positive("period", period)
    builder = DiagramBuilder()
    guard = builder.AddNamedSystem("finite_command", FiniteCommand())
    r, width = robot.wheel_radius, robot.track_width
    inverse = np.array([[1.0, -0.5 * width], [1.0, 0.5 * width]]) / r  # (v, ω) -> (ω_L, ω_R)
    references = builder.AddNamedSystem("wheel_references", MatrixGain(inverse))
    feedback = builder.AddNamedSystem("wheel_speed_error", MatrixGain(np.hstack([I2, -I2])))
    stack_ports = builder.AddNamedSystem("reference_and_speed", Multiplexer([2, 2]))
    sample = builder.AddNamedSystem("wheel_speed_sampler", ZeroOrderHold(period, 2))
    pi = builder.AddNamedSystem(
        "wheel_speed_pi",
        LinearSystem(I2, period * I2, ki * I2, kp * I2, time_period=period),
    )
    limit = builder.AddNamedSystem(
        "voltage_limit", Saturation(-voltage_max * ONES2, voltage_max * ONES2)
    )
    motors = builder.AddNamedSystem(
        "motors", LinearSystem(-motor.a * I2, motor.b * I2, I2, np.zeros((2, 2)))
    )
    x, u = MakeVectorVariable(3, "x"), MakeVectorVariable(2, "u")
    with np.errstate(invalid="ignore"):  # numpy's flags on object arrays mean nothing here
        dynamics = robot.dynamics(x, u)
    kinematics = builder.AddNamedSystem(
        "kinematics", SymbolicVectorSystem(state=x, input=u, dynamics=dynamics, output=x)
    )
    builder.Connect(guard.get_output_port(), references.get_input_port())
    builder.Connect(references.get_output_port(), stack_ports.get_input_port(0))
    builder.Connect(motors.get_output_port(), stack_ports.get_input_port(1))
    builder.Connect(stack_ports.get_output_port(), feedback.get_input_port())
    builder.Connect(feedback.get_output_port(), sample.get_input_port())
    builder.Connect(sample.get_output_port(), pi.get_input_port())
    builder.Connect(pi.get_output_port(), limit.get_input_port())
    builder.Connect(limit.get_output_port(), motors.get_input_port())
    builder.Connect(motors.get_output_port(), kinematics.get_input_port())
    builder.ExportInput(guard.get_input_port(), "command")
    builder.ExportOutput(kinematics.get_output_port(), "state")
    builder.ExportOutput(kinematics.get_output_port(), "pose")
    builder.ExportOutput(motors.get_output_port(), "wheel_speeds")
    builder.ExportOutput(limit.get_output_port(), "voltage")
    return builder.Build()
