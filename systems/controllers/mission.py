"""A velocity mission for a multicopter.

Both talk to a vehicle with the ``MulticopterVelocity`` ports (``command``
(v_x, v_y, v_z [m/s] world frame, ψ̇ [rad/s]) in, ``state`` (x, y, z, v, φ, θ, ψ)
out) plus ``land``: the simulated vehicle
(:func:`modelfirst.systems.plants.MakeSimulatedCopter`) or the ``CopterBridge``.
"""

from __future__ import annotations

import enum

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from modelfirst.systems.validation import check_positive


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
        - clock (optional)
        output_ports:
        - command
        - land

    ``legs`` is a sequence of ``(duration [s], v_x, v_y, v_z [m/s], ψ̇ [rad/s])``;
    the pattern's clock starts when the altitude reaches 95 % of ``altitude``
    (after an autopilot's own take-off too), so the legs are flown the same way
    on the plant and through a bridge. The clock is the simulation time or, when
    ``clock`` [s] is connected, that input: a bridge's ``active_time`` (the time spent
    in ACTIVE) pauses the legs while the link is down, so none is skipped. ``land`` is 1
    after the last leg. The phase and its start time are abstract state (a periodic
    unrestricted update every ``period`` [s]). A non-finite state holds (zero command).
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
        self._clock = self.DeclareVectorInputPort("clock", 1)
        initial = (MissionPhase.CLIMB, 0.0)
        self._phase = self.DeclareAbstractState(AbstractValue.Make(initial))
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            check_positive("period", period), 0.0, self._advance
        )
        self.DeclareVectorOutputPort("command", 4, self._calc_command)
        self.DeclareVectorOutputPort("land", 1, self._calc_land)

    def time(self, context) -> float:
        """The mission's clock [s]: ``clock`` when connected, else the simulation time."""
        clock = self._clock
        return float(clock.Eval(context)[0]) if clock.HasValue(context) else context.get_time()

    def _advance(self, context, state):
        phase, start = context.get_abstract_state(self._phase).get_value()
        x, t = self._state.Eval(context), self.time(context)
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
            min(np.searchsorted(self.ends, self.time(context) - start, "right"), len(self.ends) - 1)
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
