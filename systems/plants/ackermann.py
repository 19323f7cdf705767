"""Car-like robot: the kinematic bicycle (Ackermann steering)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modelfirst.systems.numerics import clip, stack
from modelfirst.systems.plants.base import PlantModel, pose_output
from modelfirst.systems.validation import check_positive


@dataclass(frozen=True)
class Ackermann(PlantModel):
    r"""Kinematic bicycle with a steering limit.

    .. math::

        \dot x = v\cos\theta,\quad \dot y = v\sin\theta,\quad
        \dot\theta = \frac{v \tan\varphi}{L},\qquad
        |\varphi| \le \varphi_{max}

    Parameters
    ----------
    wheelbase : float
        ``L``, rear to front axle [m].
    steering_max : float
        ``φ_max`` [rad], in (0, π/2). A requested angle beyond it is saturated.

    Input ``command`` = ``(v [m/s], φ [rad])``; state and ``pose`` ``(x, y, θ)``.
    """

    wheelbase: float = 0.3
    steering_max: float = np.pi / 6

    state_names = ("x", "y", "theta")
    input_port_name = "command"
    input_names = ("v", "steering")

    def __post_init__(self):
        check_positive("wheelbase", self.wheelbase)
        check_positive("steering_max", self.steering_max)
        if self.steering_max >= np.pi / 2:
            raise ValueError(f"steering_max must be < π/2 rad; found {self.steering_max}")

    @property
    def min_turning_radius(self) -> float:
        """``R_min = L / tan(φ_max)`` [m] (rear-axle centre)."""
        return self.wheelbase / np.tan(self.steering_max)

    def turning_radius(self, steering):
        """``R = L / tan φ`` [m] for a steering angle (inf when straight)."""
        with np.errstate(divide="ignore"):
            return self.wheelbase / np.tan(np.abs(steering))

    def dynamics(self, x, u):
        v, theta = u[..., 0], x[..., 2]
        phi = clip(u[..., 1], -self.steering_max, self.steering_max)
        return stack(v * np.cos(theta), v * np.sin(theta), v * np.tan(phi) / self.wheelbase)

    def outputs(self):
        return (*super().outputs(), pose_output())
