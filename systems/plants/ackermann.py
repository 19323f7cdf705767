"""Car-like robot: the kinematic bicycle (Ackermann steering)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from modelfirst.systems.numerics import clip, stack
from modelfirst.systems.plants.base import Plant, PlantModel, pose_output
from modelfirst.systems.plants.unicycle import Unicycle
from modelfirst.systems.validation import check_choice, check_positive


@dataclass(frozen=True)
class Ackermann(PlantModel):
    r"""Kinematic bicycle with a steering limit, driven by its speed or, with a speed
    state, by its acceleration.

    .. math::

        \dot x = v\cos\theta,\quad \dot y = v\sin\theta,\quad
        \dot\theta = \frac{v \tan\varphi}{L},\qquad
        |\varphi| \le \varphi_{max}
        \qquad (\text{and } \dot v = a \text{ with } \texttt{input="acceleration"})

    Parameters
    ----------
    wheelbase : float
        ``L``, rear to front axle [m].
    steering_max : float
        ``φ_max`` [rad], in (0, π/2). A requested angle beyond it is saturated.
    input : {"speed", "acceleration"}
        ``"speed"``: input ``command`` = ``(v [m/s], φ [rad])``, state ``(x, y, θ)``.
        ``"acceleration"``: input ``command`` = ``(a [m/s²], φ [rad])``, state
        ``(x, y, θ, v)`` (the car whose speed has inertia, for a high-order CBF:
        :class:`~modelfirst.systems.safety.cbf.AckermannHocbf`).

    Outputs ``state`` and ``pose`` ``(x [m], y [m], θ [rad])`` of the rear-axle centre.
    """

    wheelbase: float = 0.3
    steering_max: float = np.pi / 6
    input: str = "speed"

    input_port_name = "command"

    def __post_init__(self):
        check_positive("wheelbase", self.wheelbase)
        check_positive("steering_max", self.steering_max)
        if self.steering_max >= np.pi / 2:
            raise ValueError(f"steering_max must be < π/2 rad; found {self.steering_max}")
        check_choice("input", self.input, ("speed", "acceleration"))

    @property
    def has_speed_state(self) -> bool:
        return self.input == "acceleration"

    @property
    def state_names(self):
        return ("x", "y", "theta") + (("v",) if self.has_speed_state else ())

    @property
    def input_names(self):
        return ("a" if self.has_speed_state else "v", "steering")

    @property
    def min_turning_radius(self) -> float:
        """``R_min = L / tan(φ_max)`` [m] (rear-axle centre)."""
        return self.wheelbase / np.tan(self.steering_max)

    def limit_yaw_rate(self, v, omega):
        """The yaw rate [rad/s] a car can give at speed ``v`` [m/s] when ``omega`` is asked:
        ``clip(ω, ±|v|/R_min)`` (φ = arctan(L ω / v) clipped at φ_max; no turn at v = 0).
        What an autopilot's car-steered rover does with a (v, ω) setpoint."""
        bound = np.abs(v) / self.min_turning_radius
        return np.clip(omega, -bound, bound)

    def turning_radius(self, steering):
        """``R = L / tan φ`` [m] for a steering angle (inf when straight)."""
        with np.errstate(divide="ignore"):
            return self.wheelbase / np.tan(np.abs(steering))

    def dynamics(self, x, u):
        theta = x[..., 2]
        v = x[..., 3] if self.has_speed_state else u[..., 0]
        phi = clip(u[..., 1], -self.steering_max, self.steering_max)
        pose_dot = (v * np.cos(theta), v * np.sin(theta), v * np.tan(phi) / self.wheelbase)
        return stack(*pose_dot, u[..., 0]) if self.has_speed_state else stack(*pose_dot)

    def outputs(self):
        return (*super().outputs(), pose_output())


class YawRateLimit(LeafSystem):
    """(v, ω) → (v, ω limited to what ``car`` can turn at v): a car-steered rover seen
    through the (v, ω) ports of a :class:`~modelfirst.systems.plants.Unicycle`
    (:meth:`Ackermann.limit_yaw_rate`).

    .. pydrake_system::

        name: YawRateLimit
        input_ports:
        - command
        output_ports:
        - command
    """

    def __init__(self, car: Ackermann):
        super().__init__()
        self.car = car
        self._command = self.DeclareVectorInputPort("command", 2)
        self.DeclareVectorOutputPort("command", 2, self._calc)

    def _calc(self, context, output):
        v, omega = self._command.Eval(context)
        output.SetFromVector([v, self.car.limit_yaw_rate(v, omega)])


def MakeYawRateCar(car: Ackermann | None = None, robot=None) -> Diagram:
    """A car-steered rover with the ``Unicycle``'s ports — ``command`` (v [m/s],
    ω [rad/s]) in, ``state`` and ``pose`` (x, y, θ) out — as an autopilot drives one from
    velocity and yaw-rate setpoints: :class:`YawRateLimit` in front of
    ``Plant(robot, count_input_faults=True)`` (default ``Unicycle()``); ``car`` default
    ``Ackermann()`` (L = 0.3 m, φ_max = 30°, R_min ≈ 0.52 m)."""
    builder = DiagramBuilder()
    limit = builder.AddNamedSystem("yaw_rate_limit", YawRateLimit(car or Ackermann()))
    plant = builder.AddNamedSystem("rover", Plant(robot or Unicycle(), count_input_faults=True))
    builder.Connect(limit.get_output_port(), plant.GetInputPort("command"))
    builder.ExportInput(limit.get_input_port(), "command")
    for name in ("state", "pose"):
        builder.ExportOutput(plant.GetOutputPort(name), name)
    return builder.Build()
