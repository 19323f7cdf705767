r"""MAVLink bridges: LeafSystems with the ports of the plant they replace.

* :class:`RoverBridge` — the ``Unicycle``'s ports: ``command`` (v [m/s], ω [rad/s])
  in, ``pose`` (x, y, θ) out, decoded from LOCAL_POSITION_NED and ATTITUDE
  (north = x, east = −y, yaw = −θ); ArduPilot Rover GUIDED.
* :class:`MotorBridge` — the ``DcMotor``'s ports: ``control`` (voltage [V]) in,
  ``state`` (ω [rad/s]) out; the motor-board profile uses standard messages:
  SET_ACTUATOR_CONTROL_TARGET (group 0, ``controls[0]`` = u / 12 V) in,
  NAMED_VALUE_FLOAT ``"omega"`` out.

Both add ``link_status`` = (connected, armed, mode ok, heartbeat age [s],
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
    telemetry: tuple = ()  # the profile's decoded outputs
    last_request: float = -np.inf
    denials: int = 0
    statustext: tuple = field(default_factory=tuple)
    ever_armed: bool = False


class MavlinkBridge(LeafSystem):
    """Profile-independent part: link state machine, heartbeat, failsafe, link_status.

    A profile (subclass) sets ``input_name``/``input_size``,
    ``output_name``/``output_size``, ``guided_mode`` (None: no mode needed)
    and implements :meth:`decode`, :meth:`setpoint` and :meth:`stop_setpoint`.
    """

    input_name = "command"
    input_size = 2
    output_name = "pose"
    output_size = 3
    guided_mode: int | None = ROVER_GUIDED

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
        self._command = self.DeclareVectorInputPort(self.input_name, self.input_size)
        initial = VehicleState(telemetry=(0.0,) * self.output_size)
        self._vehicle = self.DeclareAbstractState(AbstractValue.Make(initial))
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            check_positive("receive_period", receive_period), 0.0, self._receive
        )
        self.DeclarePeriodicPublishEvent(
            1.0 / check_positive("setpoint_rate", setpoint_rate), 0.0, self._send_setpoint
        )
        self.DeclarePeriodicPublishEvent(1.0, 0.0, self._send_heartbeat)
        ticket = {self.abstract_state_ticket(self._vehicle)}
        self.DeclareVectorOutputPort(
            self.output_name, self.output_size, self._calc_telemetry, prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "link_status", 8, self._calc_status, prerequisites_of_calc=ticket
        )

    # --- the profile ------------------------------------------------------------------

    def decode(self, message, telemetry: tuple) -> tuple:
        """Updated outputs from one telemetry message."""
        raise NotImplementedError

    def setpoint(self, value) -> tuple:
        """(message name, fields) streamed for an input value."""
        raise NotImplementedError

    def stop_setpoint(self) -> tuple:
        """The setpoint that stops the vehicle (safe stop)."""
        return self.setpoint(np.zeros(self.input_size))

    # --- receive (state) ------------------------------------------------------------

    def _vehicle_state(self, context) -> VehicleState:
        return context.get_abstract_state(self._vehicle).get_value()

    def _receive(self, context, state):
        vehicle = self._vehicle_state(context)
        now = self.clock()
        telemetry = vehicle.telemetry
        for message in self.link.poll():
            kind = message.get_type()
            if kind == "HEARTBEAT" and message.get_srcSystem() == self.target[0]:
                vehicle = replace(
                    vehicle,
                    last_heartbeat=now,
                    mode=int(message.custom_mode),
                    armed=bool(message.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED),
                )
            elif kind == "COMMAND_ACK":
                if message.result != M.MAV_RESULT_ACCEPTED:
                    vehicle = replace(vehicle, denials=vehicle.denials + 1)
                elif message.command == M.MAV_CMD_DO_SET_MODE and self.guided_mode is not None:
                    vehicle = replace(vehicle, mode=self.guided_mode)  # the next heartbeat confirms
                elif message.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
                    vehicle = replace(vehicle, armed=True)
            elif kind == "STATUSTEXT":
                vehicle = replace(vehicle, statustext=(*vehicle.statustext[-9:], message.text))
            else:
                telemetry = self.decode(message, telemetry)
        vehicle = replace(
            vehicle, telemetry=telemetry, ever_armed=vehicle.ever_armed or vehicle.armed
        )
        state.get_mutable_abstract_state(self._vehicle).set_value(self._advance(vehicle, now))

    def _mode_ok(self, vehicle) -> bool:
        return self.guided_mode is None or vehicle.mode == self.guided_mode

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
        if vehicle.phase == Phase.SET_MODE and self._mode_ok(vehicle):
            vehicle = replace(vehicle, phase=Phase.ARM, last_request=-np.inf)  # arm right away
        if vehicle.phase == Phase.ARM and vehicle.armed:
            vehicle = replace(vehicle, phase=Phase.ACTIVE)
        if vehicle.phase in (Phase.SET_MODE, Phase.ARM) and now - vehicle.last_request >= 1.0:
            if vehicle.phase == Phase.SET_MODE:
                flag = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                self._command_long(M.MAV_CMD_DO_SET_MODE, flag, self.guided_mode)
            else:
                self._command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            vehicle = replace(vehicle, last_request=now)
        return vehicle

    def _command_long(self, command, p1=0, p2=0):
        self.link.send("command_long", *self.target, command, 0, p1, p2, 0, 0, 0, 0, 0)

    # --- send (publish) -------------------------------------------------------------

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
        self.link.send(*self.setpoint(self._command.Eval(context)))

    def _stamp_ms(self) -> int:
        return int(self.clock() * 1e3) & 0xFFFFFFFF

    # --- outputs --------------------------------------------------------------------

    def _calc_telemetry(self, context, output):
        output.SetFromVector(np.array(self._vehicle_state(context).telemetry))

    def _calc_status(self, context, output):
        vehicle = self._vehicle_state(context)
        age = self.clock() - vehicle.last_heartbeat
        output.SetFromVector(
            [
                float(np.isfinite(vehicle.last_heartbeat) and age <= self.loss_timeout),
                float(vehicle.armed),
                float(self._mode_ok(vehicle)),
                min(age, 1e9),
                float(self.link.rejected),
                float(self.link.signing),
                float(vehicle.phase == Phase.LINK_LOST),
                float(vehicle.phase),
            ]
        )


class RoverBridge(MavlinkBridge):
    """ArduPilot Rover in GUIDED, with the ``Unicycle`` plant's ports."""

    def decode(self, message, telemetry):
        x, y, theta = telemetry
        kind = message.get_type()
        if kind == "LOCAL_POSITION_NED":
            x, y = message.x, -message.y
        elif kind == "ATTITUDE":
            theta = -message.yaw
        return (x, y, theta)

    def setpoint(self, value):
        v, omega = (float(c) for c in value)
        fields = (
            self._stamp_ms(),
            *self.target,
            M.MAV_FRAME_BODY_NED,
            BODY_VELOCITY_MASK,
            0,
            0,
            0,
            v,
            0,
            0,
            0,
            0,
            0,
            0,
            -omega,
        )
        return ("set_position_target_local_ned", *fields)


class MotorBridge(MavlinkBridge):
    """A motor board with the ``DcMotor`` plant's ports (voltage in, speed out)."""

    input_name = "control"
    input_size = 1
    output_name = "state"
    output_size = 1
    guided_mode = None
    u_max = 12.0

    def decode(self, message, telemetry):
        if message.get_type() == "NAMED_VALUE_FLOAT" and message.name.rstrip("\x00") == "omega":
            return (float(message.value),)
        return telemetry

    def setpoint(self, value):
        controls = [float(np.clip(value[0] / self.u_max, -1.0, 1.0))] + [0.0] * 7
        return ("set_actuator_control_target", int(self.clock() * 1e6), 0, *self.target, controls)
