"""A simple waypoint follower for a differential drive (the "simple tracker")."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from modelfirst.systems.validation import check_positive


class WaypointFollower(LeafSystem):
    r"""Drive to each waypoint in turn: turn towards it, then go.

    .. pydrake_system::

        name: WaypointFollower
        input_ports:
        - pose
        output_ports:
        - command

    With α the heading error to the current waypoint,
    :math:`\omega = \mathrm{sat}_{\omega_{max}}(k\alpha)` and
    :math:`v = v_{max}\max(0, \cos\alpha)` (no motion while facing away); the
    next waypoint becomes current within ``tolerance`` [m]; after the last one
    the command is (0, 0). The index is an abstract state advanced by a
    periodic unrestricted update. A non-finite pose commands (0, 0).
    """

    def __init__(
        self, waypoints, *, v_max=0.3, omega_max=1.5, gain=2.0, tolerance=0.05, period=1 / 64
    ):
        super().__init__()
        self.waypoints = np.asarray(waypoints, float).reshape(-1, 2)
        if len(self.waypoints) == 0:
            raise ValueError("waypoints must hold at least one point; found none")
        self.v_max = check_positive("v_max", v_max)
        self.omega_max = check_positive("omega_max", omega_max)
        self.gain = check_positive("gain", gain)
        self.tolerance = check_positive("tolerance", tolerance)
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self._index = self.DeclareAbstractState(AbstractValue.Make(0))
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            check_positive("period", period), 0.0, self._advance
        )
        self.DeclareVectorOutputPort("command", 2, self._calc)

    def _advance(self, context, state):
        pose = self._pose.Eval(context)
        index = context.get_abstract_state(self._index).get_value()
        if index < len(self.waypoints) and np.all(np.isfinite(pose)):
            if np.linalg.norm(self.waypoints[index] - pose[:2]) <= self.tolerance:
                state.get_mutable_abstract_state(self._index).set_value(index + 1)

    def _calc(self, context, output):
        pose = self._pose.Eval(context)
        index = context.get_abstract_state(self._index).get_value()
        if index >= len(self.waypoints) or not np.all(np.isfinite(pose)):
            output.SetFromVector([0.0, 0.0])
            return
        dx, dy = self.waypoints[index] - pose[:2]
        alpha = np.angle(np.exp(1j * (np.arctan2(dy, dx) - pose[2])))
        omega = float(np.clip(self.gain * alpha, -self.omega_max, self.omega_max))
        output.SetFromVector([self.v_max * max(0.0, np.cos(alpha)), omega])
