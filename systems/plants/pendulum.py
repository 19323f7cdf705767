"""Damped pendulum driven by a torque at its pivot."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modelfirst.systems.numerics import stack
from modelfirst.systems.plants.base import Equilibrium, PlantModel
from modelfirst.systems.validation import check_positive


@dataclass(frozen=True)
class Pendulum(PlantModel):
    r"""Point mass ``m`` on a massless rod of length ``l``, viscous damping ``b``.

    .. math::

        m l^2 \ddot\theta = u - b\dot\theta - m g l \sin\theta

    ``θ = 0`` hangs down, ``θ = π`` is upright. State ``(θ [rad], θ̇ [rad/s])``,
    input ``control`` = torque ``u`` [N·m].
    """

    mass: float = 1.0
    length: float = 1.0
    damping: float = 0.1
    gravity: float = 9.81

    state_names = ("theta", "theta_dot")
    input_names = ("torque",)

    def __post_init__(self):
        check_positive("mass", self.mass)
        check_positive("length", self.length)
        check_positive("damping", self.damping, allow_zero=True)
        check_positive("gravity", self.gravity, allow_zero=True)

    @property
    def inertia(self) -> float:
        return self.mass * self.length**2

    def energy(self, x):
        """Total energy [J], zero hanging at rest; ``E_top = 2 m g l`` upright at rest."""
        theta, theta_dot = x[..., 0], x[..., 1]
        m, g, l = self.mass, self.gravity, self.length
        return 0.5 * self.inertia * theta_dot**2 + m * g * l * (1.0 - np.cos(theta))

    def dynamics(self, x, u):
        theta, theta_dot = x[..., 0], x[..., 1]
        m, g, l = self.mass, self.gravity, self.length
        accel = (u[..., 0] - self.damping * theta_dot - m * g * l * np.sin(theta)) / self.inertia
        return stack(theta_dot, accel)

    def upright(self) -> Equilibrium:
        return Equilibrium(np.array([np.pi, 0.0]), np.zeros(1))

    def hanging(self) -> Equilibrium:
        return Equilibrium(np.zeros(2), np.zeros(1))
