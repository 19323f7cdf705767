"""DC motor models: first-order speed model, two-state (speed, current), discrete."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modelfirst.systems.numerics import clip, stack
from modelfirst.systems.plants.base import Equilibrium, PlantModel
from modelfirst.systems.validation import check_positive


@dataclass(frozen=True)
class DcMotor(PlantModel):
    r"""First-order speed model :math:`\dot\omega = -a\omega + b u`.

    Time constant ``τ = 1/a`` [s], static gain ``b/a`` [rad/s per V]. State
    ``ω`` [rad/s], input ``control`` = voltage ``u`` [V]. Defaults: the course's
    exercise 1 (a = 5 s⁻¹, b = 10).
    """

    a: float = 5.0
    b: float = 10.0

    state_names = ("omega",)
    input_names = ("voltage",)

    def __post_init__(self):
        check_positive("a", self.a)
        check_positive("b", self.b)

    @property
    def time_constant(self) -> float:
        return 1.0 / self.a

    def dynamics(self, x, u):
        return stack(-self.a * x[..., 0] + self.b * u[..., 0])

    def steady_state(self, voltage: float) -> Equilibrium:
        return Equilibrium(np.array([self.b * voltage / self.a]), np.array([voltage]))


@dataclass(frozen=True)
class DcMotorCurrent(PlantModel):
    r"""Armature-controlled DC motor with its current as a second state.

    .. math::

        J\dot\omega = -b\omega + K i,\qquad L\frac{di}{dt} = -R i - K\omega + u

    Parameters: rotor inertia ``J`` [kg·m²], viscous friction ``b`` [N·m·s],
    torque / back-EMF constant ``K`` [N·m/A = V·s], resistance ``R`` [Ω],
    inductance ``L`` [H]. State ``(ω [rad/s], i [A])``, input ``control`` = voltage [V].
    Defaults: the classic CTMS benchmark motor.
    """

    inertia: float = 0.01
    friction: float = 0.1
    torque_constant: float = 0.01
    resistance: float = 1.0
    inductance: float = 0.5

    state_names = ("omega", "current")
    input_names = ("voltage",)

    def __post_init__(self):
        for name in ("inertia", "torque_constant", "resistance", "inductance"):
            check_positive(name, getattr(self, name))
        check_positive("friction", self.friction, allow_zero=True)

    @property
    def A(self) -> np.ndarray:
        J, b, K, R, L = (
            self.inertia,
            self.friction,
            self.torque_constant,
            self.resistance,
            self.inductance,
        )
        return np.array([[-b / J, K / J], [-K / L, -R / L]])

    @property
    def B(self) -> np.ndarray:
        return np.array([[0.0], [1.0 / self.inductance]])

    def dynamics(self, x, u):
        A, B = self.A, self.B
        w, i, v = x[..., 0], x[..., 1], u[..., 0]
        return stack(A[0, 0] * w + A[0, 1] * i, A[1, 0] * w + A[1, 1] * i + B[1, 0] * v)


@dataclass(frozen=True)
class DiscreteMotor(PlantModel):
    r"""Sampled speed model :math:`v_{k+1} = \alpha v_k + \beta\,\mathrm{sat}(u_k)`.

    Defaults: the course's exercise 3, ``v[k+1] = 0.98 v[k] + 0.4 u[k]``,
    ``|u| ≤ 12`` V. ``period`` [s] is the sample time (1/64 s, exact in binary).
    State ``v`` (speed units of the exercise), input ``control`` = voltage [V].
    """

    alpha: float = 0.98
    beta: float = 0.4
    u_max: float = 12.0
    period: float = 1.0 / 64.0

    state_names = ("v",)
    input_names = ("voltage",)

    def __post_init__(self):
        check_positive("alpha", self.alpha, allow_zero=True)
        check_positive("beta", self.beta)
        check_positive("u_max", self.u_max)
        check_positive("period", self.period)

    def dynamics(self, x, u):
        u_sat = clip(u[..., 0], -self.u_max, self.u_max)
        return stack(self.alpha * x[..., 0] + self.beta * u_sat)
