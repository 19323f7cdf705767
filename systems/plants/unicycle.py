"""Differential-drive robot (unicycle kinematics) with optional wheel-motor lag, and the
cascade of its wheel-speed loops."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from modelfirst.systems.numerics import stack
from modelfirst.systems.plants.base import OutputSpec, PlantModel, pose_output
from modelfirst.systems.plants.dc_motor import DcMotor
from modelfirst.systems.validation import check_choice, check_positive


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


_SIZE = 10  # the cascade's discrete state: x, y, θ, ω_L, ω_R, I_L, I_R, r_L, r_R, t_last


@njit(cache=True)
def _cascade_advance(s, steps, partial, T, kp, ki, v_max, a, b, r, width, out):
    """The wheel-speed PI loop from the cascade's state ``s`` (x, y, θ, ω_L, ω_R, I_L,
    I_R, refs r_L, r_R, ...) over ``steps`` whole periods T, then ``partial`` [s] of the
    next: ``out`` = (x, y, θ, ω_L, ω_R, I_L, I_R) at the end and the voltage (u_L, u_R) of
    the period in progress. Each period's voltage u = sat(Kp e + Ki I), e = r − ω at its
    start, I += T e at its end, drives the motors exactly, ω(τ) = ω + (b u − a ω)(1 −
    e^{−aτ})/a, and the pose by RK4 on that ω(τ)."""
    x = s[:7].copy()
    error, u = np.empty(2), np.empty(2)
    wheels, slopes, probe = np.empty((3, 2)), np.empty((4, 3)), np.empty(3)
    for k in range(steps + 1):
        for i in range(2):
            error[i] = s[7 + i] - x[3 + i]
            u[i] = min(max(kp * error[i] + ki * x[5 + i], -v_max), v_max)
        h = T if k < steps else partial
        if h <= 0.0:
            break
        for j in range(3):  # ω at τ = 0, h/2, h
            grow = -math.expm1(-a * 0.5 * j * h) / a
            for i in range(2):
                wheels[j, i] = x[3 + i] + (b * u[i] - a * x[3 + i]) * grow
        for stage in range(4):  # RK4 stages at τ = 0, h/2, h/2, h
            j = (stage + 1) // 2
            for n in range(3):
                probe[n] = x[n] + (0.5 * j * h * slopes[stage - 1, n] if stage else 0.0)
            v = 0.5 * r * (wheels[j, 0] + wheels[j, 1])
            slopes[stage, 0] = v * math.cos(probe[2])
            slopes[stage, 1] = v * math.sin(probe[2])
            slopes[stage, 2] = r * (wheels[j, 1] - wheels[j, 0]) / width
        for n in range(3):
            x[n] += h / 6.0 * (slopes[0, n] + 2.0 * (slopes[1, n] + slopes[2, n]) + slopes[3, n])
        x[3:5] = wheels[2]
        if k < steps:
            x[5:7] += T * error
    out[:7] = x
    out[7:] = u


class CascadedDiffDrive(LeafSystem):
    r"""A differential drive whose wheels are DC motors under a discrete wheel-speed PI
    loop (the cascade's inner loop), with the ``Unicycle``'s ports: ``command`` (v [m/s],
    ω [rad/s]) in; ``state`` and ``pose`` (x, y, θ), ``wheel_speeds`` (actual ω_L, ω_R
    [rad/s]) and ``voltage`` (V, per wheel) out.

    .. pydrake_system::

        name: CascadedDiffDrive
        input_ports:
        - command
        output_ports:
        - state
        - pose
        - wheel_speeds
        - voltage

    The command becomes wheel-speed references (inverse kinematics of ``robot``); each
    wheel's PI, sampled every ``period`` T [s] (1/1024 s: about 1 kHz; e_k = e(kT), held),
    :math:`u_k = \mathrm{sat}_{\pm V_{max}}(K_p e_k + K_i T \sum_{j<k} e_j)`, held over
    [kT, (k+1)T), drives its motor :math:`\dot\omega = -a\omega + b u` (``motor``,
    default ``DcMotor()``: a = 5 s⁻¹, b = 10), exactly (the motor under a held voltage has
    a closed form); the pose follows by RK4 on the wheels' exact ω(t) within each period
    (error ~1e-15 m per period). The defaults place the continuous closed loop's poles at
    ω_n = 30 rad/s, ζ = 0.9 (s² + (a + b K_p) s + b K_i). ``robot`` (default
    ``Unicycle()``) gives r and W; its own input and lag are not used (the motors are the
    lag). The integral is not clamped while the voltage saturates: keep the commanded
    accelerations within what ``voltage_max`` gives (the velocity smoother does).

    **Timing.** The command is read every ``command_period`` P (a multiple of T), at
    :math:`T + kP`: one inner period after the ticks of an upstream discrete block of
    period P, so the loop sees each of its commands from the next inner sample on, as a
    1 kHz sampler would. Between reads the block runs the inner loop itself (compiled),
    and its outputs at any time t are the loop advanced from the last read to t: one Drake
    event per P instead of one per T (the whole loop at thousands × real time). It equals a
    1 kHz loop sampling the command exactly when the command only changes at multiples of
    P (the navigation stack's last safety layer, ``NavigationConfig.safety_period``); a
    command changing in between reaches the wheels at the next read (a hold of P). A
    non-finite command stops the wheels (references 0).
    """

    def __init__(
        self,
        robot: Unicycle | None = None,
        motor: DcMotor | None = None,
        *,
        kp: float = 4.9,
        ki: float = 90.0,
        voltage_max: float = 12.0,
        period: float = 1.0 / 1024.0,
        command_period: float = 1.0 / 64.0,
    ):
        super().__init__()
        self.robot = robot or Unicycle()
        self.motor = motor or DcMotor()
        if not isinstance(self.robot, Unicycle):
            raise TypeError(f"robot must be a Unicycle; found {type(self.robot).__name__}")
        if not isinstance(self.motor, DcMotor):
            raise TypeError(f"motor must be a DcMotor; found {type(self.motor).__name__}")
        check_positive("kp", kp, allow_zero=True)
        check_positive("ki", ki, allow_zero=True)
        check_positive("voltage_max", voltage_max)
        self.period = check_positive("period", period)
        self.command_period = check_positive("command_period", command_period)
        self.steps = round(command_period / period)
        if self.steps < 1 or abs(self.steps * period - command_period) > 1e-9 * command_period:
            raise ValueError(
                f"command_period ({command_period}) must be a whole multiple of period ({period})"
            )
        self._constants = (
            float(period),
            float(kp),
            float(ki),
            float(voltage_max),
            float(self.motor.a),
            float(self.motor.b),
            float(self.robot.wheel_radius),
            float(self.robot.track_width),
        )
        # (v, ω) -> (ω_L, ω_R): Unicycle.wheel_speeds_from_command as a matrix
        self._inverse = self.robot.wheel_speeds_from_command(np.eye(2)).T
        self._command = self.DeclareVectorInputPort("command", 2)
        self._state = self.DeclareDiscreteState(_SIZE)
        self.DeclareInitializationDiscreteUpdateEvent(self._read)
        self.DeclarePeriodicDiscreteUpdateEvent(command_period, period, self._read)
        self._now = self.DeclareCacheEntry(
            "loop now",
            ValueProducer(allocate=AbstractValue.Make(np.zeros(9)).Clone, calc=self._calc_now),
            {self.time_ticket(), self.xd_ticket()},
        )
        for name, (start, size) in {
            "state": (0, 3),
            "pose": (0, 3),
            "wheel_speeds": (3, 2),
            "voltage": (7, 2),
        }.items():
            self.DeclareVectorOutputPort(
                name,
                size,
                lambda c, out, a=start, z=start + size: out.SetFromVector(self._now.Eval(c)[a:z]),
                prerequisites_of_calc={self._now.ticket()},
            )

    def _advance(self, context, out, *, at_sample: bool):
        """The loop advanced to the context's time. ``at_sample``: over whole periods,
        with the sample at that time taken (a read); otherwise as the outputs show it
        between samples, where a sample time still belongs to the period it ends (Drake's
        convention: a discrete block's output changes after its update at that time)."""
        s = context.get_discrete_state(self._state).get_value()
        elapsed = max(context.get_time() - s[9], 0.0) / self.period
        if at_sample:  # whole periods (a start off the grid of T ends in a partial one)
            steps = math.floor(elapsed + 1e-9)
            partial = max(elapsed - steps, 0.0) * self.period
        else:
            steps = max(math.ceil(elapsed - 1e-9) - 1, 0)
            partial = max(elapsed - steps, 0.0) * self.period
        _cascade_advance(s, steps, partial, *self._constants, out[:9])

    def _calc_now(self, context, value):
        self._advance(context, value.get_mutable_value(), at_sample=False)

    def _read(self, context, discrete_state):
        state = np.empty(_SIZE)
        self._advance(context, state, at_sample=True)  # fills 0..8; 7, 8 overwritten
        refs = self._inverse @ self._command.Eval(context)
        state[7:9] = refs if math.isfinite(refs[0]) and math.isfinite(refs[1]) else 0.0
        state[9] = context.get_time()
        discrete_state.get_mutable_vector(self._state).SetFromVector(state)

    def set_pose(self, context, pose) -> None:
        """Place the robot at ``pose`` (x [m], y [m], θ [rad]) in this block's ``context``
        (before the simulation starts)."""
        state = context.get_mutable_discrete_state(self._state)
        state.SetAtIndex(0, pose[0])
        state.SetAtIndex(1, pose[1])
        state.SetAtIndex(2, pose[2])
