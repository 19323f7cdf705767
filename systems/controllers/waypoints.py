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
    :math:`v = v_{max}\max(0, \cos\alpha)` (no motion while facing away, turning
    on the spot); the next waypoint becomes current within ``tolerance`` [m]; after
    the last one the command is (0, 0). The index is an abstract state advanced by
    a periodic unrestricted update. A non-finite pose commands (0, 0).

    With ``min_turn_radius`` R [m] (a car-steered rover, which cannot turn on the
    spot) it drives arcs it can fly instead: :math:`v = v_{max}` while a waypoint
    is left and :math:`|\omega| \le \min(\omega_{max}, v/R)`; a corner of turn
    angle β becomes the next one at :math:`R\tan(\beta/2)` from it, where the arc
    of radius R tangent to both legs begins, so a car arriving along a leg passes the
    corner no farther than :math:`R(1/\cos(\beta/2) - 1)` (0.215 m for R = 0.52 m and
    β = 90°; closer when it cuts towards the next waypoint), and a waypoint it has
    passed (behind it, within 2R) is not circled for.
    """

    def __init__(
        self,
        waypoints,
        *,
        v_max=0.3,
        omega_max=1.5,
        gain=2.0,
        tolerance=0.05,
        period=1 / 64,
        min_turn_radius=None,
    ):
        super().__init__()
        self.waypoints = np.asarray(waypoints, float).reshape(-1, 2)
        if len(self.waypoints) == 0:
            raise ValueError("waypoints must hold at least one point; found none")
        self.v_max = check_positive("v_max", v_max)
        self.omega_max = check_positive("omega_max", omega_max)
        self.gain = check_positive("gain", gain)
        self.tolerance = check_positive("tolerance", tolerance)
        self.min_turn_radius = (
            None if min_turn_radius is None else check_positive("min_turn_radius", min_turn_radius)
        )
        self.switch = np.full(len(self.waypoints), self.tolerance)  # [m] per waypoint
        if self.min_turn_radius is not None:
            legs = np.diff(self.waypoints, axis=0)
            heading = np.arctan2(legs[:, 1], legs[:, 0])
            turn = np.abs(np.angle(np.exp(1j * np.diff(heading))))  # β at waypoints 1..n-2
            self.switch[1:-1] = np.maximum(self.tolerance, self.min_turn_radius * np.tan(turn / 2))
            # A turn begins R tan(β/2) before its corner: a leg shorter than that would
            # have the car switch past the next waypoint at once.
            needed = np.maximum(np.r_[0.0, self.switch[1:-1]], np.r_[self.switch[1:-1], 0.0])
            short = np.nonzero(np.linalg.norm(legs, axis=1) < needed)[0]
            if short.size:
                k = int(short[0])
                raise ValueError(
                    f"leg {k} is {np.linalg.norm(legs[k]):.3g} m, shorter than the "
                    f"{needed[k]:.3g} m before a corner where a car with min_turn_radius "
                    f"{self.min_turn_radius:.3g} m starts turning (R tan(β/2)); space the "
                    "waypoints out or plan a Dubins / Reeds-Shepp path"
                )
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
            offset = self.waypoints[index] - pose[:2]
            distance = np.linalg.norm(offset)
            passed = (
                self.min_turn_radius is not None
                and distance <= 2.0 * self.min_turn_radius
                and np.dot(offset, [np.cos(pose[2]), np.sin(pose[2])]) < 0.0
            )
            if distance <= self.switch[index] or passed:
                state.get_mutable_abstract_state(self._index).set_value(index + 1)

    def _calc(self, context, output):
        pose = self._pose.Eval(context)
        index = context.get_abstract_state(self._index).get_value()
        if index >= len(self.waypoints) or not np.all(np.isfinite(pose)):
            output.SetFromVector([0.0, 0.0])
            return
        dx, dy = self.waypoints[index] - pose[:2]
        alpha = np.angle(np.exp(1j * (np.arctan2(dy, dx) - pose[2])))
        if self.min_turn_radius is None:
            omega = float(np.clip(self.gain * alpha, -self.omega_max, self.omega_max))
            output.SetFromVector([self.v_max * max(0.0, np.cos(alpha)), omega])
            return
        bound = min(self.omega_max, self.v_max / self.min_turn_radius)
        output.SetFromVector([self.v_max, float(np.clip(self.gain * alpha, -bound, bound))])
