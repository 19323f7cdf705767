"""Cart-pole: a pole hinged on a cart pushed by a horizontal force."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modelfirst.systems.numerics import stack
from modelfirst.systems.plants.base import Equilibrium, PlantModel
from modelfirst.systems.validation import check_positive


@dataclass(frozen=True)
class CartPole(PlantModel):
    r"""Cart of mass ``m_c``, point mass ``m_p`` at distance ``l`` (Tedrake, ch. 3).

    .. math::

        \ddot x = \frac{f + m_p \sin\theta\,(l\dot\theta^2 + g\cos\theta)}
                       {m_c + m_p\sin^2\theta},\qquad
        \ddot\theta = \frac{-f\cos\theta - m_p l\dot\theta^2\cos\theta\sin\theta
                            - (m_c + m_p) g\sin\theta}{l\,(m_c + m_p\sin^2\theta)}

    ``θ = 0`` hangs down, ``θ = π`` upright. State ``(x [m], θ [rad], ẋ [m/s],
    θ̇ [rad/s])``, input ``control`` = force ``f`` [N].

    References: R. Tedrake, *Underactuated Robotics*, "Acrobots, Cart-Poles".
    """

    cart_mass: float = 1.0
    pole_mass: float = 0.1
    length: float = 0.5
    gravity: float = 9.81

    state_names = ("x", "theta", "x_dot", "theta_dot")
    input_names = ("force",)

    def __post_init__(self):
        check_positive("cart_mass", self.cart_mass)
        check_positive("pole_mass", self.pole_mass)
        check_positive("length", self.length)
        check_positive("gravity", self.gravity, allow_zero=True)

    def dynamics(self, x, u):
        theta, x_dot, theta_dot = x[..., 1], x[..., 2], x[..., 3]
        f = u[..., 0]
        mc, mp, l, g = self.cart_mass, self.pole_mass, self.length, self.gravity
        s, c = np.sin(theta), np.cos(theta)
        den = mc + mp * s**2
        x_ddot = (f + mp * s * (l * theta_dot**2 + g * c)) / den
        theta_ddot = (-f * c - mp * l * theta_dot**2 * c * s - (mc + mp) * g * s) / (l * den)
        return stack(x_dot, theta_dot, x_ddot, theta_ddot)

    def upright(self) -> Equilibrium:
        return Equilibrium(np.array([0.0, np.pi, 0.0, 0.0]), np.zeros(1))

    def hanging(self) -> Equilibrium:
        return Equilibrium(np.zeros(4), np.zeros(1))
