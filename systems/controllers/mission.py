"""A velocity mission for a multicopter, and the autopilot's LAND mode as a block.

Both talk to a vehicle with the ``MulticopterVelocity`` ports (``command``
(v_x, v_y, v_z [m/s] world frame, ψ̇ [rad/s]) in, ``state`` (x, y, z, v, φ, θ, ψ)
out) plus ``land``: the simulated plant (:func:`MakeSimulatedCopter`) or the
``CopterBridge``.
"""

from __future__ import annotations

import enum

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from modelfirst.systems._util import check_positive
from modelfirst.systems.plants import MulticopterVelocity, Plant


class MissionPhase(enum.IntEnum):
    CLIMB = 0
    PATTERN = 1
    LAND = 2


class VelocityMission(LeafSystem):
    """Climb to ``altitude`` [m], fly timed velocity ``legs``, then ask to land.

    .. pydrake_system::

        name: VelocityMission
        input_ports:
        - state
        output_ports:
        - command
        - land

    ``legs`` is a sequence of ``(duration [s], v_x, v_y, v_z [m/s], ψ̇ [rad/s])``;
    the pattern's clock starts when the altitude reaches 95 % of ``altitude``
    (after an autopilot's own take-off too), so the legs are flown the same way
    on the plant and through a bridge. ``land`` is 1 after the last leg. The
    phase and its start time are abstract state (a periodic unrestricted update
    every ``period`` [s]). A non-finite state holds (zero command).
    """

    def __init__(self, legs, *, altitude=2.0, climb_rate=1.0, period=0.02):
        super().__init__()
        self.legs = np.asarray(legs, float).reshape(-1, 5)
        if np.any(self.legs[:, 0] <= 0):
            raise ValueError(f"leg durations must be > 0 s; found {self.legs[:, 0]}")
        self.altitude = check_positive("altitude", altitude)
        self.climb_rate = check_positive("climb_rate", climb_rate)
        self.ends = np.cumsum(self.legs[:, 0])
        self._state = self.DeclareVectorInputPort("state", 9)
        initial = (MissionPhase.CLIMB, 0.0)
        self._phase = self.DeclareAbstractState(AbstractValue.Make(initial))
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            check_positive("period", period), 0.0, self._advance
        )
        self.DeclareVectorOutputPort("command", 4, self._calc_command)
        self.DeclareVectorOutputPort("land", 1, self._calc_land)

    def _advance(self, context, state):
        phase, start = context.get_abstract_state(self._phase).get_value()
        x, t = self._state.Eval(context), context.get_time()
        if phase == MissionPhase.CLIMB and x[2] >= 0.95 * self.altitude:
            phase, start = MissionPhase.PATTERN, t
        elif phase == MissionPhase.PATTERN and t - start >= self.ends[-1]:
            phase, start = MissionPhase.LAND, t
        state.get_mutable_abstract_state(self._phase).set_value((phase, start))

    def leg(self, context) -> int | None:
        """Index of the leg being flown, None outside the pattern."""
        phase, start = context.get_abstract_state(self._phase).get_value()
        if phase != MissionPhase.PATTERN:
            return None
        return int(
            min(np.searchsorted(self.ends, context.get_time() - start, "right"), len(self.ends) - 1)
        )

    def _calc_command(self, context, output):
        phase, _ = context.get_abstract_state(self._phase).get_value()
        command = np.zeros(4)
        if not np.all(np.isfinite(self._state.Eval(context))):
            pass
        elif phase == MissionPhase.CLIMB:
            command[2] = self.climb_rate
        elif phase == MissionPhase.PATTERN:
            command = self.legs[self.leg(context), 1:]
        output.SetFromVector(command)

    def _calc_land(self, context, output):
        phase, _ = context.get_abstract_state(self._phase).get_value()
        output.SetFromVector([float(phase == MissionPhase.LAND)])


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
    plant = builder.AddNamedSystem("copter", Plant(model or MulticopterVelocity()))
    land = builder.AddNamedSystem("land_mode", LandMode(speed=land_speed))
    builder.Connect(land.get_output_port(), plant.get_input_port())
    builder.Connect(plant.GetOutputPort("state"), land.GetInputPort("state"))
    builder.ExportInput(land.GetInputPort("command"), "command")
    builder.ExportInput(land.GetInputPort("land"), "land")
    builder.ExportOutput(plant.GetOutputPort("state"), "state")
    return builder.Build()
