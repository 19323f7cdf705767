r"""MAVLink bridges: LeafSystems with the ports of the plant they replace.

* :class:`RoverBridge` — the ``Unicycle``'s ports: ``command`` (v [m/s], ω [rad/s])
  in, ``pose`` (x, y, θ) out; ArduPilot Rover GUIDED, BODY_NED forward speed +
  yaw rate.
* :class:`CopterBridge` — the ``MulticopterVelocity``'s ports: ``command``
  (v_x, v_y, v_z [m/s] world frame, ψ̇ [rad/s]) in, or with
  ``control="attitude"`` the ``Multicopter``'s ``attitude`` (φ, θ [rad],
  ψ̇ [rad/s], thrust [N]) sent as SET_ATTITUDE_TARGET; ``state`` (x, y, z,
  velocities, φ, θ, ψ) out; plus a ``land`` input (> 0.5: land). ArduPilot
  Copter (GUIDED, MAV_CMD_NAV_TAKEOFF to ``takeoff_altitude`` before any
  setpoint, LAND) or PX4 (setpoints pre-streamed for 1 s before OFFBOARD is
  requested, AUTO.LAND).
* :class:`MotorBridge` — the ``DcMotor``'s ports: ``control`` (voltage [V]) in,
  ``state`` (ω [rad/s]) out; SET_ACTUATOR_CONTROL_TARGET (group 0,
  ``controls[0]`` = u / 12 V) in, NAMED_VALUE_FLOAT ``"omega"`` out.

Every bridge adds ``link_status`` (:data:`LINK_STATUS_FIELDS`) and
``telemetry`` (:data:`TELEMETRY_FIELDS`: SYS_STATUS, ATTITUDE,
LOCAL_POSITION_NED or ODOMETRY, GLOBAL_POSITION_INT, SERVO_OUTPUT_RAW, as
sent: NED / FRD frames, SI units). STATUSTEXT messages are kept (the last 20,
with severity) and handed to ``on_statustext``.

Receiving happens in a periodic unrestricted update (non-blocking poll, the
vehicle's state goes into abstract state); sending happens in publish events:
the heartbeat at 1 Hz **only while the controller is healthy** (the MAVLink
guide: a heartbeat must mean it), setpoints at ``setpoint_rate`` in the phase
ACTIVE (and, for PX4, a stop setpoint while the mode is being requested) while
it is healthy. Healthy means a finite command and, when the optional input
``controller_ok`` is connected, a value above 0.5 there: wire it to what knows
that the command is fresh and sound (an MPC's status, an estimator's
consistency check, the watchdog of a network-fed command). Otherwise the
bridge brakes — the profile's :meth:`~MavlinkBridge.brake_setpoint` (zero
velocity; nothing for attitude control) for :data:`BRAKE_TIME` — then the
stream stops so the autopilot's own timeout (GUID_TIMEOUT, COM_OF_LOSS_T) takes
over; the reason is ``link_status``'s ``command_fault`` (:class:`CommandFault`).
Requests (mode, arming, take-off, landing, message intervals) go as COMMAND_LONG
and are re-sent every second until COMMAND_ACK accepts: DENIED / FAILED answers
are counted as denials, TEMPORARILY_REJECTED ones as rejections, and both are
retried; a re-send with no answer is a timeout. After ``link_loss_heartbeats``
missed heartbeats the link is lost: failsafe is raised and setpoints stop; when
heartbeats return the link recovers, but the bridge never re-arms by itself.
If the autopilot leaves the guided mode on its own (its failsafe, the pilot),
the phase becomes OVERRIDDEN and the bridge does not take control back.
"""

from __future__ import annotations

import enum
import math
import time
from copy import copy, deepcopy
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from modelfirst.hw.link import MavlinkLink
from modelfirst.hw.protocol import (
    ARDUPILOT,
    ATTITUDE_YAW_RATE_MASK,
    AUTOPILOTS,
    COPTER_MODES,
    OFFBOARD_PRESTREAM,
    PX4,
    ROVER_GUIDED,
    M,
    euler_to_quaternion,
    quaternion_to_euler,
    rotate_yaw,
    set_mode_params,
    velocity_setpoint,
    world_to_ned,
)
from modelfirst.systems.plants import Multicopter
from modelfirst.systems.validation import check_choice, check_positive


class Phase(enum.IntEnum):
    WAIT_HEARTBEAT = 0
    SET_MODE = 1
    ARM = 2
    ACTIVE = 3
    LINK_LOST = 4
    TAKEOFF = 5
    LANDING = 6
    LANDED = 7
    OVERRIDDEN = 8  # the autopilot left the guided mode by itself


class CommandFault(enum.IntEnum):
    """Why a command is not followed (``link_status``'s ``command_fault``)."""

    NONE = 0
    NOT_FINITE = 1  # NaN, infinite or beyond float32 (what MAVLink carries) in the command
    NOT_OK = 2  # ``controller_ok`` at or below 0.5: stale or unsound, says its source


BRAKE_TIME = 0.3  # [s] of the profile's brake setpoint when a command fault begins
FLOAT32_MAX = float(np.finfo(np.float32).max)  # a larger command cannot be packed
INTERVAL_TRIES = 3  # MAV_CMD_SET_MESSAGE_INTERVAL requests sent before one is given up


LINK_STATUS_FIELDS = (
    "connected",
    "armed",
    "mode_ok",
    "heartbeat_age_s",
    "rejected_frames",
    "signing",
    "failsafe",
    "phase",
    "denials",
    "temporary_rejections",
    "messages_lost",
    "command_fault",  # CommandFault: why the controller is not being followed
    "request_timeouts",  # requests re-sent because no COMMAND_ACK came
)
TELEMETRY_FIELDS = (
    "battery_voltage_v",
    "battery_remaining_pct",
    "cpu_load_pct",
    "sensors_healthy",
    "roll",
    "pitch",
    "yaw",
    "roll_rate",
    "pitch_rate",
    "yaw_rate",
    "north",
    "east",
    "down",
    "v_north",
    "v_east",
    "v_down",
    "latitude_deg",
    "longitude_deg",
    "altitude_msl_m",
    "relative_altitude_m",
    *(f"servo{k}_us" for k in range(1, 9)),
)
T = {name: k for k, name in enumerate(TELEMETRY_FIELDS)}
STATUSTEXT_KEPT = 20


def decode_telemetry(message, telemetry: np.ndarray) -> bool:
    """Write the fields of a standard telemetry message into ``telemetry`` (in place);
    False when the message is not one of them."""
    kind = message.get_type()
    if kind == "ATTITUDE":
        telemetry[T["roll"] : T["yaw_rate"] + 1] = (
            message.roll,
            message.pitch,
            message.yaw,
            message.rollspeed,
            message.pitchspeed,
            message.yawspeed,
        )
    elif kind == "LOCAL_POSITION_NED":
        telemetry[T["north"] : T["v_down"] + 1] = (
            message.x,
            message.y,
            message.z,
            message.vx,
            message.vy,
            message.vz,
        )
    elif kind == "ODOMETRY":
        if message.frame_id != M.MAV_FRAME_LOCAL_NED:
            return True  # another frame (e.g. a vision frame): not ours to mix in
        roll, pitch, yaw = quaternion_to_euler(message.q)
        velocity = np.array([message.vx, message.vy, message.vz])
        if message.child_frame_id == M.MAV_FRAME_BODY_FRD:  # body velocity -> NED
            velocity[:2] = rotate_yaw(velocity[0], velocity[1], yaw)
        telemetry[T["roll"] : T["v_down"] + 1] = (
            roll,
            pitch,
            yaw,
            message.rollspeed,
            message.pitchspeed,
            message.yawspeed,
            message.x,
            message.y,
            message.z,
            *velocity,
        )
    elif kind == "GLOBAL_POSITION_INT":
        telemetry[T["latitude_deg"] : T["relative_altitude_m"] + 1] = (
            message.lat * 1e-7,
            message.lon * 1e-7,
            message.alt * 1e-3,
            message.relative_alt * 1e-3,
        )
    elif kind == "SYS_STATUS":
        enabled = message.onboard_control_sensors_enabled
        telemetry[: T["sensors_healthy"] + 1] = (
            message.voltage_battery * 1e-3,
            message.battery_remaining,
            message.load * 0.1,
            float((message.onboard_control_sensors_health & enabled) == enabled),
        )
    elif kind == "SERVO_OUTPUT_RAW":
        telemetry[T["servo1_us"] :] = [getattr(message, f"servo{k}_raw") for k in range(1, 9)]
    else:
        return False
    return True


@dataclass
class VehicleState:
    """What the bridge knows of the vehicle (abstract state; Drake hands each update a
    clone, which the update changes in place)."""

    phase: Phase = Phase.WAIT_HEARTBEAT
    last_heartbeat: float = -np.inf  # wall clock [s]
    armed: bool = False
    ever_armed: bool = False
    mode: int = -1
    telemetry: np.ndarray = field(default_factory=lambda: np.full(len(TELEMETRY_FIELDS), np.nan))
    named: dict = field(default_factory=dict)  # NAMED_VALUE_FLOAT values by name
    phase_since: float = -np.inf  # wall clock when the phase was entered
    lost_from: Phase = Phase.WAIT_HEARTBEAT  # the phase the link was lost in
    last_request: float = -np.inf
    accepted: frozenset = frozenset()  # commands acknowledged in the current phase
    intervals: tuple = ()  # (message id, interval [µs]) still to be acknowledged
    last_interval_request: float = -np.inf
    interval_tries: int = 0  # requests sent for intervals[0]
    answered: frozenset = frozenset()  # commands with an ACK since they were last sent
    timeouts: int = 0  # requests re-sent because no ACK came
    denials: int = 0
    rejections: int = 0
    statustext: tuple = ()  # (severity, text), the last STATUSTEXT_KEPT
    command_fault: CommandFault = CommandFault.NONE
    fault_since: float = np.inf  # wall clock when the current command fault began

    def __deepcopy__(self, memo):
        # Drake clones abstract state (a Python deepcopy) for every unrestricted update;
        # the members are immutable but these two, so a shallow copy is a deep one.
        clone = copy(self)
        clone.telemetry, clone.named = self.telemetry.copy(), dict(self.named)
        return clone


class MavlinkBridge(LeafSystem):
    """Profile-independent part: link state machine, heartbeat, requests, failsafe,
    ``link_status`` and ``telemetry``.

    A profile (subclass) sets ``input_name``/``input_size``,
    ``output_name``/``output_size``, ``guided_mode`` (the custom mode it needs;
    None: none), ``autopilot``, ``message_rates`` ({message name: Hz}, requested
    with MAV_CMD_SET_MESSAGE_INTERVAL after the first heartbeat) and implements
    :meth:`output` and :meth:`setpoint`; it may extend :meth:`after_arming`,
    :meth:`advance_profile` and :meth:`request`.
    """

    input_name = "command"
    input_size = 2
    output_name = "pose"
    output_size = 3
    guided_mode: int | None = ROVER_GUIDED
    autopilot = ARDUPILOT
    message_rates: ClassVar[dict[str, float]] = {}
    prestream_time = 0.0  # [s] of zero setpoints streamed before the mode request (PX4)

    def __init__(
        self,
        link: MavlinkLink,
        *,
        setpoint_rate: float = 20.0,
        receive_period: float = 0.01,
        link_loss_heartbeats: int = 4,
        target_system: int = 1,
        target_component: int = 1,
        on_statustext=None,
        clock=time.monotonic,
    ):
        super().__init__()
        self.link = link  # an I/O resource, not state
        self.clock = clock
        self.on_statustext = on_statustext
        self.loss_timeout = float(link_loss_heartbeats)  # heartbeats are 1 Hz
        self.target = (target_system, target_component)
        self._command_input = self.DeclareVectorInputPort(self.input_name, self.input_size)
        self._controller_ok = self.DeclareVectorInputPort("controller_ok", 1)
        self.declare_profile_inputs()
        self._vehicle = self.DeclareAbstractState(AbstractValue.Make(VehicleState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            check_positive("receive_period", receive_period), 0.0, self._receive
        )
        self.DeclarePeriodicPublishEvent(
            1.0 / check_positive("setpoint_rate", setpoint_rate), 0.0, self._send_setpoint
        )
        self.DeclarePeriodicPublishEvent(1.0, 0.0, self._send_heartbeat)
        ticket = {self.abstract_state_ticket(self._vehicle)}
        self.DeclareVectorOutputPort(
            self.output_name,
            self.output_size,
            lambda context, out: out.SetFromVector(self.output(self.vehicle_state(context))),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "link_status", len(LINK_STATUS_FIELDS), self._calc_status, prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "telemetry",
            len(TELEMETRY_FIELDS),
            lambda context, out: out.SetFromVector(self.vehicle_state(context).telemetry),
            prerequisites_of_calc=ticket,
        )

    # --- the profile ------------------------------------------------------------------

    def declare_profile_inputs(self):
        """Extra input ports of a profile (default: none)."""

    def output(self, vehicle: VehicleState) -> np.ndarray:
        """The plant-like output port's value."""
        raise NotImplementedError

    def setpoint(self, value, vehicle: VehicleState) -> tuple:
        """(message name, *fields) streamed for an input value."""
        raise NotImplementedError

    def stop_setpoint(self, vehicle: VehicleState) -> tuple:
        """The zero-input setpoint (zero velocity; for attitude control level with zero
        thrust), streamed only before and while arming, on the ground (PX4)."""
        return self.setpoint(np.zeros(self.input_size), vehicle)

    def after_arming(self) -> Phase:
        return Phase.ACTIVE

    def advance_profile(self, vehicle: VehicleState, now, context) -> Phase:
        """Profile transitions (take-off, landing); returns the phase."""
        return vehicle.phase

    def request(self, vehicle: VehicleState) -> tuple | None:
        """The COMMAND_LONG ``(command, p1, ..., p7)`` the phase waits for, or None."""
        if vehicle.phase == Phase.SET_MODE:
            return (M.MAV_CMD_DO_SET_MODE, *set_mode_params(self.autopilot, self.guided_mode))
        if vehicle.phase == Phase.ARM:
            return (M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        return None

    @classmethod
    def safe_stop_messages(cls, target=(1, 1), autopilot: str = ARDUPILOT) -> list[tuple]:
        """What a session sends at its end, on an error or on Ctrl-C: a stop, then disarm."""
        return [("command_long", *target, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)]

    # --- receive (state) ------------------------------------------------------------

    def vehicle_state(self, context) -> VehicleState:
        return context.get_abstract_state(self._vehicle).get_value()

    def _ack(self, vehicle: VehicleState, message):
        result, command = message.result, message.command
        vehicle.answered = vehicle.answered | {command}
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            if result != M.MAV_RESULT_TEMPORARILY_REJECTED and vehicle.intervals:
                self._next_interval(vehicle)  # accepted or unsupported
            return
        if result == M.MAV_RESULT_ACCEPTED:
            vehicle.accepted = vehicle.accepted | {command}
            if command == M.MAV_CMD_DO_SET_MODE and vehicle.phase == Phase.SET_MODE:
                vehicle.mode = self.guided_mode  # the next heartbeat confirms
            elif command == M.MAV_CMD_COMPONENT_ARM_DISARM and vehicle.phase == Phase.ARM:
                vehicle.armed = True
        elif result == M.MAV_RESULT_TEMPORARILY_REJECTED:
            vehicle.rejections += 1
        elif result != M.MAV_RESULT_IN_PROGRESS:
            vehicle.denials += 1

    def _receive(self, context, state):
        vehicle = state.get_mutable_abstract_state(self._vehicle).get_mutable_value()  # a clone
        for request in self._update(vehicle, self.link.poll(), self.clock(), context):
            self._command_long(*request)

    def _update(self, vehicle: VehicleState, messages, now: float, context) -> list[tuple]:
        """Apply received messages, then advance the state machine (both in place);
        returns the COMMAND_LONGs ``(command, p1, ...)`` to send. No I/O."""
        for message in messages:
            kind = message.get_type()
            if kind == "HEARTBEAT":
                if message.get_srcSystem() == self.target[0] and message.type != M.MAV_TYPE_GCS:
                    first = not np.isfinite(vehicle.last_heartbeat)
                    vehicle.last_heartbeat = now
                    vehicle.mode = int(message.custom_mode)
                    vehicle.armed = bool(message.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                    if first:
                        vehicle.intervals = tuple(
                            (getattr(M, f"MAVLINK_MSG_ID_{name}"), int(1e6 / rate))
                            for name, rate in self.message_rates.items()
                        )
            elif kind == "COMMAND_ACK":
                self._ack(vehicle, message)
            elif kind == "STATUSTEXT":
                text = message.text.rstrip("\x00")
                kept = (*vehicle.statustext, (int(message.severity), text))
                vehicle.statustext = kept[-STATUSTEXT_KEPT:]
                if self.on_statustext is not None:
                    self.on_statustext(int(message.severity), text)
            elif kind == "NAMED_VALUE_FLOAT":
                vehicle.named[message.name.rstrip("\x00")] = message.value
            else:
                decode_telemetry(message, vehicle.telemetry)
        vehicle.ever_armed = vehicle.ever_armed or vehicle.armed
        fault = self._command(context)[0]
        if not fault:
            vehicle.fault_since = np.inf
        elif not vehicle.command_fault:
            vehicle.fault_since = now
        vehicle.command_fault = fault
        return self._advance(vehicle, now, context)

    def mode_ok(self, vehicle) -> bool:
        return self.guided_mode is None or vehicle.mode == self.guided_mode

    def _enter(self, vehicle: VehicleState, phase: Phase, now):
        if phase != vehicle.phase:
            vehicle.phase, vehicle.phase_since = phase, now
            vehicle.last_request, vehicle.accepted = -np.inf, frozenset()

    def _advance(self, vehicle: VehicleState, now: float, context) -> list[tuple]:
        """The connection state machine (in place); returns the requests to send (each
        re-sent every second until acknowledged)."""
        if now - vehicle.last_heartbeat > self.loss_timeout:
            if vehicle.phase not in (Phase.WAIT_HEARTBEAT, Phase.LINK_LOST):
                vehicle.lost_from = vehicle.phase
                self._enter(vehicle, Phase.LINK_LOST, now)
            return []
        phase = vehicle.phase
        if phase in (Phase.WAIT_HEARTBEAT, Phase.LINK_LOST):
            # Recovery never re-arms by itself: back where it was only if still armed.
            if phase == Phase.LINK_LOST and vehicle.ever_armed:
                if vehicle.armed:
                    self._enter(vehicle, vehicle.lost_from, now)
                elif vehicle.lost_from == Phase.LANDING:
                    self._enter(vehicle, Phase.LANDED, now)
                return []
            self._enter(vehicle, Phase.SET_MODE, now)
        if vehicle.phase == Phase.SET_MODE and self.mode_ok(vehicle):
            self._enter(vehicle, Phase.ARM, now)
        if vehicle.phase == Phase.ARM and vehicle.armed:
            self._enter(vehicle, self.after_arming(), now)
        if vehicle.phase == Phase.ACTIVE and not self.mode_ok(vehicle):
            self._enter(vehicle, Phase.OVERRIDDEN, now)
        self._enter(vehicle, self.advance_profile(vehicle, now, context), now)
        # PX4 wants a setpoint stream before it accepts OFFBOARD: no request until then.
        streaming = vehicle.phase == Phase.SET_MODE and now - vehicle.phase_since < (
            self.prestream_time
        )
        request = None if streaming else self.request(vehicle)
        requests = []
        if request is not None and now - vehicle.last_request >= 1.0:
            self._count_timeout(vehicle, request[0], np.isfinite(vehicle.last_request))
            requests.append(request)
            vehicle.last_request = now
        if vehicle.intervals and now - vehicle.last_interval_request >= 0.5:
            if vehicle.interval_tries >= INTERVAL_TRIES:  # never answered: the next one
                self._next_interval(vehicle)
        if vehicle.intervals and now - vehicle.last_interval_request >= 0.5:
            interval = M.MAV_CMD_SET_MESSAGE_INTERVAL
            self._count_timeout(vehicle, interval, vehicle.interval_tries > 0)
            requests.append((interval, *vehicle.intervals[0]))
            vehicle.last_interval_request, vehicle.interval_tries = now, vehicle.interval_tries + 1
        return requests

    @staticmethod
    def _count_timeout(vehicle: VehicleState, command: int, resent: bool):
        """Before a request goes out: a re-send with no ACK since the last one is a timeout."""
        if resent and command not in vehicle.answered:
            vehicle.timeouts += 1
        vehicle.answered = vehicle.answered - {command}

    @staticmethod
    def _next_interval(vehicle: VehicleState):
        vehicle.intervals = vehicle.intervals[1:]
        vehicle.last_interval_request, vehicle.interval_tries = -np.inf, 0

    def _command_long(self, command, *params):
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.link.send("command_long", *self.target, command, 0, *p)

    # --- send (publish) -------------------------------------------------------------

    def _command(self, context) -> tuple[CommandFault, np.ndarray | None]:
        """(fault, the command or None when there is a fault): a non-finite command,
        or ``controller_ok`` (when connected) at or below 0.5."""
        ok = self._controller_ok
        if ok.HasValue(context) and not ok.Eval(context)[0] > 0.5:
            return CommandFault.NOT_OK, None
        command = self._command_input.Eval(context)
        if all(math.isfinite(c) and abs(c) <= FLOAT32_MAX for c in command):
            return CommandFault.NONE, command
        return CommandFault.NOT_FINITE, None

    def _send_heartbeat(self, context):
        if self._command(context)[1] is not None:
            self.link.send(
                "heartbeat", M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE
            )

    def brake_setpoint(self, vehicle: VehicleState) -> tuple | None:
        """What is streamed for :data:`BRAKE_TIME` when a command fault begins in ACTIVE
        (default: the zero-input setpoint, zero velocity), then nothing; None: nothing."""
        return self.stop_setpoint(vehicle)

    def _setpoint_message(self, context) -> tuple | None:
        """The (message name, *fields) this step streams, or None."""
        fault, command = self._command(context)
        vehicle = self.vehicle_state(context)
        if fault:  # brake at once, then let the autopilot's timeout take over
            braking = self.clock() - vehicle.fault_since < BRAKE_TIME
            return (
                self.brake_setpoint(vehicle) if braking and vehicle.phase == Phase.ACTIVE else None
            )
        if vehicle.phase == Phase.ACTIVE:
            return self.setpoint(command, vehicle)
        if self.prestream_time > 0 and vehicle.phase in (Phase.SET_MODE, Phase.ARM):
            return self.stop_setpoint(vehicle)
        return None

    def _send_setpoint(self, context):
        if (message := self._setpoint_message(context)) is not None:
            self.link.send(*message)

    def idle(self, context):
        """What a paced loop calls while it waits for its next tick
        (``Session.idle``): parse what arrives (:meth:`MavlinkLink.prefetch`), and
        rehearse the step — the update on a scratch copy of the state, the setpoint
        evaluated and encoded; nothing is sent and the state does not change — so
        that the tick finds that code in cache. Inputs are evaluated at the time of
        the last step, where their values are cached.

        On this 2-core VM code left alone for 10 ms runs ~15x slower (a pack: 90 µs
        instead of 5), and the bridge step measured 220 µs without the rehearsal."""
        self.link.prefetch()
        self._update(deepcopy(self.vehicle_state(context)), (), self.clock(), context)
        if (message := self._setpoint_message(context)) is not None:
            self.link.encode(*message)

    def stamp_ms(self) -> int:
        return int(self.clock() * 1e3) & 0xFFFFFFFF

    # --- outputs --------------------------------------------------------------------

    def _calc_status(self, context, output):
        vehicle = self.vehicle_state(context)
        age = self.clock() - vehicle.last_heartbeat
        output.SetFromVector(
            [
                float(np.isfinite(vehicle.last_heartbeat) and age <= self.loss_timeout),
                float(vehicle.armed),
                float(self.mode_ok(vehicle)),
                min(age, 1e9),
                float(self.link.rejected),
                float(self.link.signing),
                float(vehicle.phase == Phase.LINK_LOST),
                float(vehicle.phase),
                float(vehicle.denials),
                float(vehicle.rejections),
                float(self.link.connection.mav_loss),  # sequence-number gaps (pymavlink)
                float(vehicle.command_fault),
                float(vehicle.timeouts),
            ]
        )


def _ned_pose(telemetry) -> np.ndarray:
    """(x, y, θ) in our world frame from NED telemetry (NaN before the first message)."""
    return np.array([telemetry[T["north"]], -telemetry[T["east"]], -telemetry[T["yaw"]]])


class RoverBridge(MavlinkBridge):
    """ArduPilot Rover in GUIDED, with the ``Unicycle`` plant's ports."""

    message_rates: ClassVar[dict[str, float]] = {
        "LOCAL_POSITION_NED": 20.0,
        "ATTITUDE": 20.0,
        "SYS_STATUS": 1.0,
    }

    def output(self, vehicle):
        return np.nan_to_num(_ned_pose(vehicle.telemetry))

    def setpoint(self, value, vehicle):
        v, omega = (float(c) for c in value)
        frame = M.MAV_FRAME_BODY_NED
        return velocity_setpoint(self.stamp_ms(), self.target, frame, (v, 0.0, 0.0), -omega)

    @classmethod
    def safe_stop_messages(cls, target=(1, 1), autopilot=ARDUPILOT):
        stop = velocity_setpoint(0, target, M.MAV_FRAME_BODY_NED, (0.0, 0.0, 0.0), 0.0)
        return [stop, *super().safe_stop_messages(target)]


class CopterBridge(MavlinkBridge):
    """A multicopter with the ``MulticopterVelocity`` (or ``Multicopter``) ports.

    ``autopilot``: ``"ardupilot"`` (Copter GUIDED) or ``"px4"`` (OFFBOARD);
    ``control``: ``"velocity"`` (input ``command``, SET_POSITION_TARGET_LOCAL_NED in
    LOCAL_NED with velocity + yaw-rate type mask) or ``"attitude"`` (input
    ``attitude``, SET_ATTITUDE_TARGET: quaternion from (φ, θ, current ψ), body yaw
    rate, thrust / ``max_thrust`` in [0, 1]). ``takeoff_altitude`` [m]: the
    ArduPilot take-off height, reached before setpoints stream. ``prestream_time``
    [s]: PX4 only, how long zero setpoints stream before OFFBOARD is requested
    (PX4 wants 1 s of them; the default keeps a 0.5 s margin for the link).
    """

    output_name = "state"
    output_size = 9
    input_size = 4
    message_rates: ClassVar[dict[str, float]] = {
        "LOCAL_POSITION_NED": 20.0,
        "ATTITUDE": 20.0,
        "GLOBAL_POSITION_INT": 5.0,
        "SYS_STATUS": 2.0,
        "SERVO_OUTPUT_RAW": 5.0,
    }

    def __init__(
        self,
        link,
        *,
        autopilot: str = ARDUPILOT,
        control: str = "velocity",
        takeoff_altitude: float = 2.0,
        max_thrust: float = Multicopter().max_thrust,
        prestream_time: float = OFFBOARD_PRESTREAM + 0.5,
        **kwargs,
    ):
        self.autopilot = check_choice("autopilot", autopilot, AUTOPILOTS)
        self.control = check_choice("control", control, ("velocity", "attitude"))
        self.input_name = "command" if control == "velocity" else "attitude"
        modes = COPTER_MODES[self.autopilot]
        self.guided_mode, self.land_mode = modes.guided, modes.land
        prestream_time = check_positive("prestream_time", prestream_time, allow_zero=True)
        self.prestream_time = prestream_time if autopilot == PX4 else 0.0
        self.takeoff_altitude = check_positive("takeoff_altitude", takeoff_altitude)
        self.max_thrust = check_positive("max_thrust", max_thrust)
        super().__init__(link, **kwargs)

    def declare_profile_inputs(self):
        self._land = self.DeclareVectorInputPort("land", 1)

    def output(self, vehicle):
        t = vehicle.telemetry
        position = world_to_ned(t[T["north"] : T["down"] + 1])
        velocity = world_to_ned(t[T["v_north"] : T["v_down"] + 1])
        attitude = (t[T["roll"]], -t[T["pitch"]], -t[T["yaw"]])
        return np.nan_to_num(np.concatenate([position, velocity, attitude]))

    def setpoint(self, value, vehicle):
        if self.control == "velocity":
            velocity = world_to_ned(value[:3])
            frame = M.MAV_FRAME_LOCAL_NED
            return velocity_setpoint(self.stamp_ms(), self.target, frame, velocity, -value[3])
        roll, pitch, yaw_rate, thrust = (float(v) for v in value)
        yaw = float(np.nan_to_num(vehicle.telemetry[T["yaw"]]))
        q = euler_to_quaternion(roll, -pitch, yaw)
        level = float(np.clip(thrust / self.max_thrust, 0.0, 1.0))
        mask = ATTITUDE_YAW_RATE_MASK
        return (
            "set_attitude_target",
            self.stamp_ms(),
            *self.target,
            mask,
            q,
            0,
            0,
            -yaw_rate,
            level,
        )

    def brake_setpoint(self, vehicle):
        """Zero velocity; under attitude control nothing (zero thrust would drop it):
        PX4 leaves OFFBOARD after COM_OF_LOSS_T, ArduPilot levels after its timeout."""
        return super().brake_setpoint(vehicle) if self.control == "velocity" else None

    def after_arming(self):
        return Phase.ACTIVE if self.autopilot == PX4 else Phase.TAKEOFF

    def advance_profile(self, vehicle, now, context):
        phase = vehicle.phase
        land = self._land.HasValue(context) and self._land.Eval(context)[0] > 0.5
        if land and phase in (Phase.TAKEOFF, Phase.ACTIVE, Phase.OVERRIDDEN):
            return Phase.LANDING
        if phase == Phase.TAKEOFF:
            altitude = -vehicle.telemetry[T["down"]]
            if M.MAV_CMD_NAV_TAKEOFF in vehicle.accepted and altitude >= 0.95 * (
                self.takeoff_altitude
            ):
                return Phase.ACTIVE
        if phase == Phase.LANDING and not vehicle.armed:
            return Phase.LANDED
        return phase

    def mode_ok(self, vehicle):
        return vehicle.mode == self.guided_mode or (
            vehicle.phase in (Phase.LANDING, Phase.LANDED) and vehicle.mode == self.land_mode
        )

    def request(self, vehicle):
        if vehicle.phase == Phase.TAKEOFF and M.MAV_CMD_NAV_TAKEOFF not in vehicle.accepted:
            return (M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, self.takeoff_altitude)
        if vehicle.phase == Phase.LANDING and vehicle.mode != self.land_mode:
            return (M.MAV_CMD_DO_SET_MODE, *set_mode_params(self.autopilot, self.land_mode))
        return super().request(vehicle)

    @classmethod
    def safe_stop_messages(cls, target=(1, 1), autopilot: str = ARDUPILOT):
        """A copter is never disarmed in the air: it is told to land (the autopilot
        disarms after touch-down)."""
        params = set_mode_params(autopilot, COPTER_MODES[autopilot].land)
        return [("command_long", *target, M.MAV_CMD_DO_SET_MODE, 0, *params, 0, 0, 0, 0)]


class MotorBridge(MavlinkBridge):
    """A motor board with the ``DcMotor`` plant's ports (voltage in, speed out)."""

    input_name = "control"
    input_size = 1
    output_name = "state"
    output_size = 1
    guided_mode = None
    u_max = 12.0

    def output(self, vehicle):
        return np.array([vehicle.named.get("omega", 0.0)])

    def setpoint(self, value, vehicle):
        controls = [float(np.clip(value[0] / self.u_max, -1.0, 1.0))] + [0.0] * 7
        return ("set_actuator_control_target", int(self.clock() * 1e6), 0, *self.target, controls)

    @classmethod
    def safe_stop_messages(cls, target=(1, 1), autopilot=ARDUPILOT):
        stop = ("set_actuator_control_target", 0, 0, *target, [0.0] * 8)
        return [stop, *super().safe_stop_messages(target)]


BRIDGES = {"rover": RoverBridge, "copter": CopterBridge, "motor": MotorBridge}
"""The bridge of each simulated board (``modelfirst simboard --vehicle``)."""
