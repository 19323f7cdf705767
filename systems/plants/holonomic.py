"""Holonomic base (mecanum wheels): moves sideways as easily as forwards."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modelfirst.systems.numerics import stack
from modelfirst.systems.plants.base import PlantModel, pose_output
from modelfirst.systems.validation import check_choice, check_positive


@dataclass(frozen=True)
class Holonomic(PlantModel):
    r"""Planar base commanded in its body frame, with the 4-wheel mecanum mapping.

    .. math::

        \dot x = v_x\cos\theta - v_y\sin\theta,\quad
        \dot y = v_x\sin\theta + v_y\cos\theta,\quad \dot\theta = \omega

    Wheels in the order front-left, front-right, rear-left, rear-right, rollers
    at 45°, ``k = l_x + l_y``:

    .. math::

        \begin{bmatrix}\omega_{FL}\\ \omega_{FR}\\ \omega_{RL}\\ \omega_{RR}\end{bmatrix}
        = \frac{1}{r}\begin{bmatrix}1&-1&-k\\ 1&1&k\\ 1&1&-k\\ 1&-1&k\end{bmatrix}
        \begin{bmatrix}v_x\\ v_y\\ \omega\end{bmatrix}

    Parameters
    ----------
    wheel_radius : float
        ``r`` [m].
    half_length, half_width : float
        ``l_x``, ``l_y``: wheel contact point offsets from the centre [m].
    input : {"command", "wheel_speeds"}
        ``command`` = ``(v_x [m/s], v_y [m/s], ω [rad/s])`` in the body frame,
        or the four wheel speeds [rad/s].
    """

    wheel_radius: float = 0.05
    half_length: float = 0.2
    half_width: float = 0.15
    input: str = "command"

    state_names = ("x", "y", "theta")

    def __post_init__(self):
        check_positive("wheel_radius", self.wheel_radius)
        check_positive("half_length", self.half_length)
        check_positive("half_width", self.half_width)
        check_choice("input", self.input, ("command", "wheel_speeds"))

    @property
    def input_port_name(self):
        return self.input

    @property
    def input_names(self):
        if self.input == "command":
            return ("vx", "vy", "omega")
        return ("omega_fl", "omega_fr", "omega_rl", "omega_rr")

    @property
    def inverse_matrix(self) -> np.ndarray:
        """4×3 matrix mapping body command to wheel speeds."""
        k = self.half_length + self.half_width
        return np.array([[1, -1, -k], [1, 1, k], [1, 1, -k], [1, -1, k]]) / self.wheel_radius

    def wheel_speeds_from_command(self, command):
        """Inverse kinematics ``(v_x, v_y, ω) -> (ω_FL, ω_FR, ω_RL, ω_RR)``."""
        return command @ self.inverse_matrix.T

    def command_from_wheel_speeds(self, wheel_speeds):
        """Forward kinematics (least-squares inverse of the 4×3 map, exact when consistent)."""
        return wheel_speeds @ np.linalg.pinv(self.inverse_matrix).T

    def dynamics(self, x, u):
        body = self.command_from_wheel_speeds(u) if self.input == "wheel_speeds" else u
        vx, vy, w, theta = body[..., 0], body[..., 1], body[..., 2], x[..., 2]
        c, s = np.cos(theta), np.sin(theta)
        return stack(vx * c - vy * s, vx * s + vy * c, w)

    def outputs(self):
        return (*super().outputs(), pose_output())
