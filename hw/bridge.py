r"""The rover bridge: a LeafSystem with the ``Unicycle`` plant's ports, over MAVLink.

.. pydrake_system::

    name: RoverBridge
    input_ports:
    - command
    output_ports:
    - pose
    - link_status

``command`` is (v [m/s], ω [rad/s]) like the plant's; ``pose`` (x, y, θ) is
decoded from LOCAL_POSITION_NED and ATTITUDE (north = x, east = −y,
yaw = −θ). ``link_status`` = (connected, armed, GUIDED, heartbeat age [s],
rejected frames, signing, failsafe, phase); see :class:`Phase`.

Receiving happens in a periodic unrestricted update (non-blocking poll, the
decoded vehicle state goes into abstract state); sending happens in publish
events: the heartbeat at 1 Hz **only while the command is finite** (the
MAVLink guide: a heartbeat must mean the controller is healthy), setpoints
(SET_POSITION_TARGET_LOCAL_NED, BODY_NED, forward speed + yaw rate, as
ArduPilot Rover GUIDED takes them) at ``setpoint_rate`` while the link is up,
the vehicle armed in GUIDED and the command finite — a stale or non-finite
command stops the stream so the autopilot's own GUIDED timeout takes over.
The bridge sets GUIDED and arms with COMMAND_LONG, retrying every second
until COMMAND_ACK accepts (a denial is counted and retried). After
``link_loss_heartbeats`` missed heartbeats the link is lost: failsafe is
raised and setpoints stop; when heartbeats return the link recovers, but the
bridge never re-arms by itself.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pymavlink import mavutil

from hw.link import MavlinkLink
from hw.simboard import BODY_VELOCITY_MASK, ROVER_GUIDED
from systems._util import check_positive

M = mavutil.mavlink


class Phase(enum.IntEnum):
    WAIT_HEARTBEAT = 0
    SET_MODE = 1
    ARM = 2
    ACTIVE = 3
    LINK_LOST = 4


@dataclass(frozen=True)
class VehicleState:
    """What the bridge knows of the vehicle (abstract state; immutable updates)."""

    phase: Phase = Phase.WAIT_HEARTBEAT
    last_heartbeat: float = -np.inf  # wall clock [s]
    armed: bool = False
    mode: int = -1
    pose: tuple = (0.0, 0.0, 0.0)
    last_request: float = -np.inf
    denials: int = 0
    statustext: tuple = field(default_factory=tuple)
    ever_armed: bool = False


class RoverBridge(LeafSystem):
    def __init__(
        self,
        link: MavlinkLink,
        *,
        setpoint_rate: float = 20.0,
        receive_period: float = 0.01,
        link_loss_heartbeats: int = 4,
        target_system: int = 1,
        target_component: int = 1,
        clock=time.monotonic,
    ):
        super().__init__()
        self.link = link  # an I/O resource, not state
        self.clock = clock
        self.loss_timeout = float(link_loss_heartbeats)  # heartbeats are 1 Hz
        self.target = (target_system, target_component)
        self._command = self.DeclareVectorInputPort("command", 2)
        self._vehicle = self.DeclareAbstractState(AbstractValue.Make(VehicleState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            check_positive("receive_period", receive_period), 0.0, self._receive
        )
        self.DeclarePeriodicPublishEvent(
            1.0 / check_positive("setpoint_rate", setpoint_rate), 0.0, self._send_setpoint
        )
        self.DeclarePeriodicPublishEvent(1.0, 0.0, self._send_heartbeat)
        self.DeclareVectorOutputPort(
            "pose",
            3,
            self._calc_pose,
            prerequisites_of_calc={self.abstract_state_ticket(self._vehicle)},
        )
        self.DeclareVectorOutputPort(
            "link_status",
            8,
            self._calc_status,
            prerequisites_of_calc={self.abstract_state_ticket(self._vehicle)},
        )

    def _vehicle_state(self, context) -> VehicleState:
        return context.get_abstract_state(self._vehicle).get_value()

    # --- receive (state) -----------------------------------------------------------

    def _receive(self, context, state):
        vehicle = self._vehicle_state(context)
        now = self.clock()
        x, y, theta = vehicle.pose
        for message in self.link.poll():
            kind = message.get_type()
            if kind == "HEARTBEAT" and message.get_srcSystem() == self.target[0]:
                vehicle = replace(
                    vehicle,
                    last_heartbeat=now,
                    mode=int(message.custom_mode),
                    armed=bool(message.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED),
                )
            elif kind == "LOCAL_POSITION_NED":
                x, y = message.x, -message.y
            elif kind == "ATTITUDE":
                theta = -message.yaw
            elif kind == "COMMAND_ACK":
                if message.result != M.MAV_RESULT_ACCEPTED:
                    vehicle = replace(vehicle, denials=vehicle.denials + 1)
                elif message.command == M.MAV_CMD_DO_SET_MODE:
                    vehicle = replace(vehicle, mode=ROVER_GUIDED)  # confirmed by the next heartbeat
                elif message.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
                    vehicle = replace(vehicle, armed=True)
            elif kind == "STATUSTEXT":
                vehicle = replace(vehicle, statustext=(*vehicle.statustext[-9:], message.text))
        vehicle = replace(
            vehicle, pose=(x, y, theta), ever_armed=vehicle.ever_armed or vehicle.armed
        )
        vehicle = self._advance(vehicle, now)
        state.get_mutable_abstract_state(self._vehicle).set_value(vehicle)

    def _advance(self, vehicle: VehicleState, now: float) -> VehicleState:
        """The connection state machine; requests are re-sent every second until accepted."""
        if now - vehicle.last_heartbeat > self.loss_timeout:
            if vehicle.phase != Phase.WAIT_HEARTBEAT:
                return replace(vehicle, phase=Phase.LINK_LOST)
            return vehicle
        if vehicle.phase in (Phase.WAIT_HEARTBEAT, Phase.LINK_LOST):
            # Recovery never re-arms by itself: back to ACTIVE only if still armed.
            if vehicle.phase == Phase.LINK_LOST and vehicle.ever_armed:
                return replace(vehicle, phase=Phase.ACTIVE if vehicle.armed else Phase.LINK_LOST)
            vehicle = replace(vehicle, phase=Phase.SET_MODE)
        if vehicle.phase == Phase.SET_MODE and vehicle.mode == ROVER_GUIDED:
            vehicle = replace(vehicle, phase=Phase.ARM, last_request=-np.inf)  # arm right away
        if vehicle.phase == Phase.ARM and vehicle.armed:
            vehicle = replace(vehicle, phase=Phase.ACTIVE)
        if vehicle.phase in (Phase.SET_MODE, Phase.ARM) and now - vehicle.last_request >= 1.0:
            if vehicle.phase == Phase.SET_MODE:
                self._command_long(
                    M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ROVER_GUIDED
                )
            else:
                self._command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            vehicle = replace(vehicle, last_request=now)
        return vehicle

    def _command_long(self, command, p1=0, p2=0):
        self.link.send("command_long", *self.target, command, 0, p1, p2, 0, 0, 0, 0, 0)

    # --- send (publish) ------------------------------------------------------------

    def _healthy(self, context) -> bool:
        return bool(np.all(np.isfinite(self._command.Eval(context))))

    def _send_heartbeat(self, context):
        if self._healthy(context):
            self.link.send(
                "heartbeat", M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE
            )

    def _send_setpoint(self, context):
        vehicle = self._vehicle_state(context)
        if vehicle.phase != Phase.ACTIVE or not self._healthy(context):
            return
        v, omega = self._command.Eval(context)
        ms = int(self.clock() * 1e3) & 0xFFFFFFFF
        self.link.send(
            "set_position_target_local_ned",
            ms,
            *self.target,
            M.MAV_FRAME_BODY_NED,
            BODY_VELOCITY_MASK,
            0,
            0,
            0,
            float(v),
            0,
            0,
            0,
            0,
            0,
            0,
            float(-omega),
        )

    # --- outputs --------------------------------------------------------------------

    def _calc_pose(self, context, output):
        output.SetFromVector(np.array(self._vehicle_state(context).pose))

    def _calc_status(self, context, output):
        vehicle = self._vehicle_state(context)
        age = self.clock() - vehicle.last_heartbeat
        output.SetFromVector(
            [
                float(np.isfinite(vehicle.last_heartbeat) and age <= self.loss_timeout),
                float(vehicle.armed),
                float(vehicle.mode == ROVER_GUIDED),
                min(age, 1e9),
                float(self.link.rejected),
                float(self.link.signing),
                float(vehicle.phase == Phase.LINK_LOST),
                float(vehicle.phase),
            ]
        )
