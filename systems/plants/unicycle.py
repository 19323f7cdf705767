"""Differential-drive robot (unicycle kinematics) with optional wheel-motor lag."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modelfirst.systems.numerics import stack
from modelfirst.systems.plants.base import OutputSpec, PlantModel, pose_output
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
