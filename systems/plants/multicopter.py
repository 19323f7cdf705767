r"""Multicopter: translational dynamics under an attitude-tracking inner loop.

Frames: the world is x north, y west, z up (the planar robots' x, y, θ lifted
to 3-D; MAVLink's NED is north = x, east = −y, down = −z) and the body is
forward-left-up. Euler angles ``(φ, θ, ψ)`` are roll, pitch, yaw in the ZYX
order; a positive pitch tilts the thrust forward (MAVLink's FRD pitch is −θ,
its yaw −ψ).

* :class:`Multicopter` — what an autopilot's attitude mode gives: input
  ``attitude`` = (φ_ref [rad], θ_ref [rad], ψ̇_ref [rad/s], thrust T [N]); roll
  and pitch follow their references with a first-order lag τ (the attitude
  loop), yaw follows its rate, thrust acts along the body z axis, with linear
  drag. SET_ATTITUDE_TARGET drives this level.
* :class:`MulticopterVelocity` — the same vehicle under the autopilot's
  velocity loop (GUIDED / OFFBOARD velocity setpoints): input ``command`` =
  (v_x, v_y, v_z [m/s] in the world frame, ψ̇ [rad/s]). The loop asks for
  ``a = K (v_ref − v) + (c/m) v`` (horizontal norm limited by the tilt limit),
  and turns ``f = m (a + g e_z)`` into a thrust and a tilt, exactly.

.. math::

    \dot p = v,\quad
    \dot v = \frac{T}{m} R(\phi,\theta,\psi)\,e_z - g\,e_z - \frac{c}{m} v,\quad
    \dot\phi = \frac{\phi_{ref} - \phi}{\tau},\quad
    \dot\theta = \frac{\theta_{ref} - \theta}{\tau},\quad
    \dot\psi = \dot\psi_{ref}

There is no ground in these models; the simulated board adds one. :func:`MakeSimulatedCopter`
puts the autopilot's LAND mode (:class:`LandMode`) in front of a ``MulticopterVelocity``: the
vehicle a copter scenario flies when it is not flying the real one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from modelfirst.systems.numerics import clip, stack
from modelfirst.systems.plants.base import Equilibrium, Plant, PlantModel
from modelfirst.systems.validation import check_positive

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw")


def _sqrt(value):
    return value**0.5


def _atan2(y, x):
    import pydrake.math as drake_math

    if np.asarray(y).dtype == object or np.asarray(x).dtype == object:
        return np.vectorize(drake_math.atan2, otypes=[object])(y, x)
    return np.arctan2(y, x)


@dataclass(frozen=True)
class Multicopter(PlantModel):
    """Attitude-level multicopter (see the module text).

    Parameters: ``mass`` [kg], ``drag`` c [N·s/m], ``attitude_time_constant`` τ [s],
    ``max_tilt`` [rad] (roll/pitch references are clipped to it), ``max_thrust``
    [N] (default 2 m g: hover at half throttle), ``max_yaw_rate`` [rad/s],
    ``gravity`` [m/s²]. State ``(x, y, z, v_x, v_y, v_z, φ, θ, ψ)``.
    """

    mass: float = 1.5
    drag: float = 0.3
    attitude_time_constant: float = 0.08
    max_tilt: float = np.radians(35.0)
    max_thrust: float | None = None
    max_yaw_rate: float = np.radians(200.0)
    gravity: float = 9.81

    state_names = STATE_NAMES
    input_port_name = "attitude"
    input_names = ("roll_ref", "pitch_ref", "yaw_rate_ref", "thrust")

    def __post_init__(self):
        check_positive("mass", self.mass)
        check_positive("drag", self.drag, allow_zero=True)
        check_positive("attitude_time_constant", self.attitude_time_constant)
        check_positive("max_yaw_rate", self.max_yaw_rate)
        check_positive("gravity", self.gravity)
        if not 0.0 < self.max_tilt < np.pi / 2:
            raise ValueError(f"max_tilt must be in (0, π/2) rad; found {self.max_tilt}")
        if self.max_thrust is None:
            object.__setattr__(self, "max_thrust", 2.0 * self.mass * self.gravity)
        if check_positive("max_thrust", self.max_thrust) <= self.mass * self.gravity:
            raise ValueError(
                f"max_thrust must exceed the weight {self.mass * self.gravity:.3g} N; "
                f"found {self.max_thrust}"
            )

    def dynamics(self, x, u):
        vx, vy, vz = x[..., 3], x[..., 4], x[..., 5]
        roll, pitch, yaw = x[..., 6], x[..., 7], x[..., 8]
        roll_ref = clip(u[..., 0], -self.max_tilt, self.max_tilt)
        pitch_ref = clip(u[..., 1], -self.max_tilt, self.max_tilt)
        yaw_rate = clip(u[..., 2], -self.max_yaw_rate, self.max_yaw_rate)
        thrust = clip(u[..., 3], 0.0, self.max_thrust)
        cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
        cy, sy = np.cos(yaw), np.sin(yaw)
        a = thrust / self.mass
        k = self.drag / self.mass
        tau = self.attitude_time_constant
        return stack(
            vx,
            vy,
            vz,
            a * (cy * sp * cr + sy * sr) - k * vx,
            a * (sy * sp * cr - cy * sr) - k * vy,
            a * cp * cr - self.gravity - k * vz,
            (roll_ref - roll) / tau,
            (pitch_ref - pitch) / tau,
            yaw_rate,
        )

    def hover(self, position=(0.0, 0.0, 1.0), yaw: float = 0.0) -> Equilibrium:
        x = np.zeros(9)
        x[:3], x[8] = position, yaw
        return Equilibrium(x, np.array([0.0, 0.0, 0.0, self.mass * self.gravity]))


@dataclass(frozen=True)
class MulticopterVelocity(PlantModel):
    """:class:`Multicopter` under the autopilot's velocity loop (see the module text).

    ``horizontal_gain`` / ``vertical_gain`` K [1/s] of the velocity loop;
    ``max_climb_acceleration`` [m/s²] bounds the vertical acceleration request.
    """

    vehicle: Multicopter = field(default_factory=Multicopter)
    horizontal_gain: float = 1.5
    vertical_gain: float = 3.0
    max_climb_acceleration: float = 4.0

    state_names = STATE_NAMES
    input_port_name = "command"
    input_names = ("vx", "vy", "vz", "yaw_rate")

    def __post_init__(self):
        check_positive("horizontal_gain", self.horizontal_gain)
        check_positive("vertical_gain", self.vertical_gain)
        check_positive("max_climb_acceleration", self.max_climb_acceleration)

    def attitude_command(self, x, command):
        """The velocity loop: attitude input ``(φ_ref, θ_ref, ψ̇_ref, T)`` for ``command``."""
        c = self.vehicle
        k = c.drag / c.mass
        v, yaw = x[..., 3:6], x[..., 8]
        ax = self.horizontal_gain * (command[..., 0] - v[..., 0]) + k * v[..., 0]
        ay = self.horizontal_gain * (command[..., 1] - v[..., 1]) + k * v[..., 1]
        az = self.vertical_gain * (command[..., 2] - v[..., 2]) + k * v[..., 2]
        a_max = c.gravity * np.tan(c.max_tilt)
        norm = _sqrt(ax * ax + ay * ay + 1e-12)
        scale = a_max / clip(norm, a_max, np.inf)
        az = clip(az, -0.8 * c.gravity, self.max_climb_acceleration)
        fx, fy, fz = c.mass * scale * ax, c.mass * scale * ay, c.mass * (az + c.gravity)
        cy, sy = np.cos(yaw), np.sin(yaw)
        fbx, fby = cy * fx + sy * fy, -sy * fx + cy * fy
        pitch = _atan2(fbx, fz)
        roll = _atan2(-fby, _sqrt(fbx * fbx + fz * fz))
        thrust = _sqrt(fx * fx + fy * fy + fz * fz)
        return stack(roll, pitch, command[..., 3], thrust)

    def dynamics(self, x, u):
        return self.vehicle.dynamics(x, self.attitude_command(x, u))

    def hover(self, position=(0.0, 0.0, 1.0), yaw: float = 0.0) -> Equilibrium:
        return Equilibrium(self.vehicle.hover(position, yaw).x, np.zeros(4))


class LandMode(LeafSystem):
    """The autopilot's LAND mode in front of a simulated copter.

    .. pydrake_system::

        name: LandMode
        input_ports:
        - command
        - land
        - state
        output_ports:
        - command

    Passes ``command`` through until ``land`` > 0.5, then descends at
    ``min(speed, z / flare_time)`` [m/s] with no horizontal motion. The plant has
    no ground: near it the descent slows so that z reaches 0 without crossing it,
    which holds while the flare loop (z → v_z,ref → v_z, gains 1/flare_time and
    K_z) is overdamped: ``flare_time ≥ 4 / K_z`` (4/3 s for the default K_z = 3 /s).
    """

    def __init__(self, *, speed=0.5, flare_time=2.0):
        super().__init__()
        self.speed = check_positive("speed", speed)
        self.flare_time = check_positive("flare_time", flare_time)
        self._command = self.DeclareVectorInputPort("command", 4)
        self._land = self.DeclareVectorInputPort("land", 1)
        self._state = self.DeclareVectorInputPort("state", 9)
        self.DeclareVectorOutputPort("command", 4, self._calc)

    def _calc(self, context, output):
        if self._land.Eval(context)[0] <= 0.5:
            output.SetFromVector(self._command.Eval(context))
            return
        z = max(float(self._state.Eval(context)[2]), 0.0)
        output.SetFromVector([0.0, 0.0, -min(self.speed, z / self.flare_time), 0.0])


def MakeSimulatedCopter(model: MulticopterVelocity | None = None, *, land_speed=0.5) -> Diagram:
    """A Diagram with the ``CopterBridge``'s ports (``command``, ``land`` in; ``state``
    out): :class:`LandMode` in front of ``Plant(MulticopterVelocity)``."""
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem(
        "copter", Plant(model or MulticopterVelocity(), count_input_faults=True)
    )
    land = builder.AddNamedSystem("land_mode", LandMode(speed=land_speed))
    builder.Connect(land.get_output_port(), plant.get_input_port())
    builder.Connect(plant.GetOutputPort("state"), land.GetInputPort("state"))
    builder.ExportInput(land.GetInputPort("command"), "command")
    builder.ExportInput(land.GetInputPort("land"), "land")
    builder.ExportOutput(plant.GetOutputPort("state"), "state")
    return builder.Build()
