r"""The MAVLink bridge's state machine, in plain Python: no Drake, no sockets, no clock.

:class:`BridgeMachine` is what :class:`~modelfirst.hw.bridge.MavlinkBridge` runs; a
Python user can drive it from any loop. Its inputs are the time ``now`` [s] (one
monotonic clock; the setpoints' stamps come from it), the messages received (pymavlink
message objects, or anything with ``get_type()``, ``get_srcSystem()`` and the fields),
the command's health (:class:`CommandFault`, from :func:`command_fault`) and, for a
copter, whether to land. Its state is a :class:`VehicleState`, changed in place. Its
outputs are the messages to send, each ``(pymavlink message name, *fields)`` in the
argument order of ``<name>_encode``, ready for :meth:`MavlinkLink.send
<modelfirst.hw.link.MavlinkLink.send>`: the COMMAND_LONGs of a step (``outbox``), the
setpoint (:meth:`BridgeMachine.setpoint`) and the heartbeat
(:meth:`BridgeMachine.heartbeat`). What is vehicle-specific — the mode it needs, what
comes after arming, take-off and landing, setpoints, brake, the plant-like output, the
safe stop — is a :class:`Profile`, one module per vehicle: :mod:`modelfirst.hw.rover`,
:mod:`modelfirst.hw.copter`, :mod:`modelfirst.hw.motor`.

Phases: WAIT_HEARTBEAT → SET_MODE → ARM → ACTIVE (the profile may put TAKEOFF between
ARM and ACTIVE and add LANDING → LANDED). Requests (mode, arming, take-off, landing)
go as COMMAND_LONG and are re-sent every :data:`REQUEST_PERIOD` until COMMAND_ACK
accepts: DENIED / FAILED answers are counted as denials, TEMPORARILY_REJECTED ones as
rejections, and both are retried; a re-send with no answer since the last one is a
timeout. The message intervals the profile wants (MAV_CMD_SET_MESSAGE_INTERVAL) are
requested after the first heartbeat, one at a time every :data:`INTERVAL_PERIOD`, each
given up after :data:`INTERVAL_TRIES` unanswered requests. A profile that pre-streams
(PX4: OFFBOARD is refused without a setpoint stream) streams its stop setpoint for
``prestream_time`` in SET_MODE before the mode is requested. After
``link_loss_heartbeats`` seconds without a heartbeat (heartbeats come at 1 Hz) the
phase is LINK_LOST; when heartbeats return the machine goes back where it was only if
the vehicle is still armed (a copter that was landing and is disarmed: LANDED), and it
never re-arms by itself. A link lost in ACTIVE comes back under an explicit policy,
``on_link_recovery``: ``"hold"`` (the default) enters HOLD — the profile's brake setpoint
(zero velocity) streams and the machine waits for the session's end — and ``"resume"``
goes back to ACTIVE (a mission driven by the machine's ``active_time`` then resumes
where it paused, not where a wall clock has run to: the time in ACTIVE counts up to one
heartbeat period after the last heartbeat heard, so the few seconds before a loss is
declared, flown blind, are flown again rather than skipped). If the autopilot leaves the guided
mode on its own (its failsafe, the pilot) in TAKEOFF, ACTIVE, LANDING or HOLD, the phase
becomes OVERRIDDEN, which is final: no setpoint, mode, landing or arming request
follows, and the session's end leaves the vehicle to the autopilot.

The heartbeat means the controller is healthy (the MAVLink guide): it goes out only
while :func:`command_fault` is NONE. When a fault begins in ACTIVE the profile's brake
setpoint streams for :data:`BRAKE_TIME`, then nothing, so that the autopilot's own
timeout (GUID_TIMEOUT, COM_OF_LOSS_T) takes over.

Example
-------
>>> from modelfirst.hw.rover import RoverProfile
>>> machine = BridgeMachine(RoverProfile())
>>> vehicle = VehicleState()
>>> machine.update(vehicle, [], now=0.0)  # no heartbeat yet: nothing to do
[]
>>> vehicle.phase.name, vehicle.outbox
('WAIT_HEARTBEAT', ())
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping
from copy import copy
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import ClassVar

import numpy as np

from modelfirst.hw.protocol import ARDUPILOT, M, set_mode_params
from modelfirst.hw.telemetry import TELEMETRY_FIELDS, decode_telemetry
from modelfirst.systems.validation import check_choice, check_positive


class Phase(enum.IntEnum):
    """Where the machine is in the session (``link_status``'s ``phase``)."""

    WAIT_HEARTBEAT = 0
    SET_MODE = 1
    ARM = 2
    ACTIVE = 3
    LINK_LOST = 4
    TAKEOFF = 5
    LANDING = 6
    LANDED = 7
    OVERRIDDEN = 8  # the autopilot left the guided mode by itself: final for the session
    HOLD = 9  # back after a link loss under on_link_recovery="hold": brake, wait for the end


class CommandFault(enum.IntEnum):
    """Why a command is not followed (``link_status``'s ``command_fault``)."""

    NONE = 0
    NOT_FINITE = 1  # NaN, infinite or beyond float32 (what MAVLink carries) in the command
    NOT_OK = 2  # ``controller_ok`` at or below 0.5: stale or unsound, says its source


BRAKE_TIME = 0.3  # [s] of the profile's brake setpoint when a command fault begins
FLOAT32_MAX = float(np.finfo(np.float32).max)  # a larger command cannot be packed
INTERVAL_TRIES = 3  # MAV_CMD_SET_MESSAGE_INTERVAL requests sent before one is given up
HEARTBEAT_PERIOD = 1.0  # [s] between two heartbeats, ours and the autopilot's
REQUEST_PERIOD = 1.0  # [s] between two sends of a request that is not yet accepted
INTERVAL_PERIOD = 0.5  # [s] between two message-interval requests
STATUSTEXT_KEPT = 20  # STATUSTEXT messages kept in the state (the last ones)
LINK_RECOVERY = ("hold", "resume")  # what ACTIVE becomes when a lost link comes back
CONTROLLED = (Phase.TAKEOFF, Phase.ACTIVE, Phase.LANDING, Phase.HOLD)  # in the guided mode
STOP_TIMEOUT = 10.0  # [s] a safe stop waits this long (plus a copter's landing) to be confirmed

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

HEARTBEAT = ("heartbeat", M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
"""The ground station's heartbeat (what :meth:`BridgeMachine.heartbeat` sends)."""


def from_autopilot(message, target) -> bool:
    """Whether a HEARTBEAT is the autopilot's: from ``target`` (system, component) and an
    autopilot (a companion computer, camera or ground station of the same system is not)."""
    return (
        message.get_srcSystem() == target[0]
        and message.get_srcComponent() == target[1]
        and message.autopilot != M.MAV_AUTOPILOT_INVALID
        and message.type != M.MAV_TYPE_GCS
    )


def command_long(target, command: int, *params) -> tuple:
    """The COMMAND_LONG ``("command_long", system, component, command, 0, p1, ..., p7)``
    to ``target`` = (system, component), the parameters padded with zeros."""
    padded = [float(p) for p in params] + [0.0] * (7 - len(params))
    return ("command_long", *target, command, 0, *padded)


def command_fault(command, ok: bool = True) -> CommandFault:
    """The health of a command: NOT_OK when its source says it is not (``ok`` False; the
    command is then not looked at and may be None), NOT_FINITE when an entry is NaN,
    infinite or beyond float32 (MAVLink's floats), NONE otherwise."""
    if not ok:
        return CommandFault.NOT_OK
    if all(math.isfinite(c) and abs(c) <= FLOAT32_MAX for c in command):
        return CommandFault.NONE
    return CommandFault.NOT_FINITE


@dataclass
class VehicleState:
    """What the machine knows of the vehicle; times [s] are on the clock of ``now``.

    In a :class:`~modelfirst.hw.bridge.MavlinkBridge` it is the abstract state: Drake
    hands each update a clone (:meth:`__deepcopy__`), which the update changes in place.
    """

    phase: Phase = Phase.WAIT_HEARTBEAT
    last_heartbeat: float = -np.inf  # when the last heartbeat of the vehicle arrived
    armed: bool = False
    ever_armed: bool = False
    mode: int = -1  # the custom mode of the last heartbeat (or of an accepted request)
    telemetry: np.ndarray = field(default_factory=lambda: np.full(len(TELEMETRY_FIELDS), np.nan))
    named: dict = field(default_factory=dict)  # NAMED_VALUE_FLOAT values by name
    phase_since: float = -np.inf  # when the phase was entered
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
    fault_since: float = np.inf  # when the current command fault began
    outbox: tuple = ()  # the COMMAND_LONG messages the last update decided to send
    updated_at: float = -np.inf  # the ``now`` of the last update
    active_time: float = 0.0  # [s] in ACTIVE with the link up: a mission's clock (module text)
    rejected_frames: int = 0  # the link's count at the last update (set by its owner)
    messages_lost: int = 0  # the link's sequence-number gaps at the last update (idem)

    def __deepcopy__(self, memo):
        # Drake clones abstract state (a Python deepcopy) for every unrestricted update;
        # the members are immutable but these two, so a shallow copy is a deep one.
        clone = copy(self)
        clone.telemetry, clone.named = self.telemetry.copy(), dict(self.named)
        return clone


@dataclass(frozen=True, kw_only=True)
class Profile:
    """A vehicle profile: the vehicle-specific part of the machine (a base class).

    A profile sets the ports it stands for (``input_name``/``input_size``,
    ``output_name``/``output_size``, ``land_input``: whether it has a ``land`` input),
    ``guided_mode`` (the custom mode it needs; None: none), ``prestream_time`` [s] and
    ``autopilots`` (the valid ``autopilot`` values), and implements :meth:`output` and
    :meth:`setpoint`; it may override the other methods.

    Parameters
    ----------
    autopilot : str
        ``"ardupilot"`` or, where the profile allows it, ``"px4"``.
    message_rates : Mapping[str, float]
        {MAVLink message name: rate [Hz]} requested with MAV_CMD_SET_MESSAGE_INTERVAL
        after the first heartbeat.
    """

    autopilot: str = ARDUPILOT
    message_rates: Mapping[str, float] = field(default_factory=dict)

    autopilots: ClassVar[tuple[str, ...]] = (ARDUPILOT,)
    input_name: ClassVar[str] = "command"
    input_size: ClassVar[int]
    output_name: ClassVar[str]
    output_size: ClassVar[int]
    land_input: ClassVar[bool] = False
    guided_mode: ClassVar[int | None] = None
    prestream_time: ClassVar[float] = 0.0

    def __post_init__(self):
        check_choice("autopilot", self.autopilot, self.autopilots)
        if not isinstance(self.message_rates, Mapping):
            found = type(self.message_rates).__name__
            raise TypeError(f"message_rates must be a mapping {{name: Hz}}; found {found}")
        for name, rate in self.message_rates.items():
            if not hasattr(M, f"MAVLINK_MSG_ID_{name}"):
                raise ValueError(f"message_rates: unknown MAVLink message {name!r}")
            check_positive(f"message_rates[{name!r}]", rate)
        object.__setattr__(self, "message_rates", MappingProxyType(dict(self.message_rates)))

    @property
    def intervals(self) -> tuple[tuple[int, int], ...]:
        """``message_rates`` as (message id, interval [µs]) pairs, in their order."""
        return tuple(
            (getattr(M, f"MAVLINK_MSG_ID_{name}"), int(1e6 / rate))
            for name, rate in self.message_rates.items()
        )

    def output(self, vehicle: VehicleState) -> np.ndarray:
        """The plant-like output port's value."""
        raise NotImplementedError

    def setpoint(self, value, vehicle: VehicleState, now: float, target) -> tuple:
        """The message streamed for an input ``value``; ``now`` [s] stamps it."""
        raise NotImplementedError

    def stop_setpoint(self, vehicle: VehicleState, now: float, target) -> tuple:
        """The zero-input setpoint (zero velocity; for attitude control level with zero
        thrust), streamed only before and while arming, on the ground (PX4)."""
        return self.setpoint(np.zeros(self.input_size), vehicle, now, target)

    def brake_setpoint(self, vehicle: VehicleState, now: float, target) -> tuple | None:
        """What is streamed for :data:`BRAKE_TIME` when a command fault begins in ACTIVE
        (default: the zero-input setpoint, zero velocity), then nothing; None: nothing."""
        return self.stop_setpoint(vehicle, now, target)

    def after_arming(self) -> Phase:
        """The phase that follows ARM."""
        return Phase.ACTIVE

    def advance(self, vehicle: VehicleState, land: bool) -> Phase:
        """The profile's own transitions (take-off, landing); returns the phase."""
        return vehicle.phase

    def mode_ok(self, vehicle: VehicleState) -> bool:
        """Whether the vehicle is in the mode the phase wants."""
        return self.guided_mode is None or vehicle.mode == self.guided_mode

    def request(self, vehicle: VehicleState) -> tuple | None:
        """The COMMAND_LONG ``(command, p1, ..., p7)`` the phase waits for, or None."""
        if vehicle.phase == Phase.SET_MODE:
            return (M.MAV_CMD_DO_SET_MODE, *set_mode_params(self.autopilot, self.guided_mode))
        if vehicle.phase == Phase.ARM:
            return (M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        return None

    def safe_stop_messages(self, target=(1, 1)) -> list[tuple]:
        """What a session sends at its end, on an error or on Ctrl-C (see
        :func:`modelfirst.hw.session.safe_stop`): by default, disarm."""
        return [command_long(target, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)]

    def stopped(self, armed: bool, mode: int) -> bool:
        """Whether a heartbeat (``armed``, custom ``mode``) shows the safe stop done
        (default: disarmed)."""
        return not armed

    def stop_timeout(self, vehicle: VehicleState | None) -> float:
        """[s] how long the safe stop waits for its confirmation (default
        :data:`STOP_TIMEOUT`); ``vehicle``: the bridge's last state, if any."""
        return STOP_TIMEOUT


@dataclass(frozen=True)
class BridgeMachine:
    """The connection state machine of a MAVLink bridge (module text).

    Parameters
    ----------
    profile : Profile
        The vehicle profile (:class:`~modelfirst.hw.rover.RoverProfile`, ...).
    target : tuple[int, int]
        (system, component) of the autopilot: its heartbeats count, requests go to it.
    link_loss_heartbeats : float
        Heartbeats missed (so seconds: they come at 1 Hz) before the link is lost.
    on_link_recovery : str
        What a link lost in ACTIVE comes back to: ``"hold"`` (HOLD: brake and wait for
        the end) or ``"resume"`` (ACTIVE again).
    """

    profile: Profile
    target: tuple[int, int] = (1, 1)
    link_loss_heartbeats: float = 4
    on_link_recovery: str = "hold"

    def __post_init__(self):
        if not isinstance(self.profile, Profile):
            raise TypeError(
                "profile must be a Profile (RoverProfile, CopterProfile, MotorProfile); "
                f"found {type(self.profile).__name__}"
            )
        target = tuple(self.target)
        if len(target) != 2 or not all(isinstance(t, int) and 0 <= t <= 255 for t in target):
            raise ValueError(f"target must be (system, component) in 0..255; found {target}")
        object.__setattr__(self, "target", target)
        check_positive("link_loss_heartbeats", self.link_loss_heartbeats)
        check_choice("on_link_recovery", self.on_link_recovery, LINK_RECOVERY)

    # --- inputs -> state and requests -------------------------------------------------

    def update(
        self,
        vehicle: VehicleState,
        messages: Iterable,
        now: float,
        fault: CommandFault = CommandFault.NONE,
        *,
        land: bool = False,
    ) -> list[tuple[int, str]]:
        """Apply what was received, the command's health and the time, then advance the
        phase (all in place); ``vehicle.outbox`` becomes the COMMAND_LONG messages to send
        now (each request is re-sent every :data:`REQUEST_PERIOD` until accepted).

        Parameters
        ----------
        vehicle : VehicleState
            Changed in place.
        messages : iterable
            Received messages, in order (pymavlink's or duck-typed like them).
        now : float
            The time [s], monotonic.
        fault : CommandFault
            The command's health now (:func:`command_fault`).
        land : bool
            Land (profiles with a ``land`` input; ignored by the others).

        Returns
        -------
        list[tuple[int, str]]
            The STATUSTEXT messages (severity, text) received in this step; the last
            :data:`STATUSTEXT_KEPT` are also kept in ``vehicle.statustext``.
        """
        texts = []
        for message in messages:
            kind = message.get_type()
            if kind == "HEARTBEAT":
                if from_autopilot(message, self.target):
                    if not np.isfinite(vehicle.last_heartbeat):
                        vehicle.intervals = self.profile.intervals
                    vehicle.last_heartbeat = now
                    vehicle.mode = int(message.custom_mode)
                    vehicle.armed = bool(message.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == "COMMAND_ACK":
                self._ack(vehicle, message)
            elif kind == "STATUSTEXT":
                entry = (int(message.severity), message.text.rstrip("\x00"))
                vehicle.statustext = (*vehicle.statustext, entry)[-STATUSTEXT_KEPT:]
                texts.append(entry)
            elif kind == "NAMED_VALUE_FLOAT":
                vehicle.named[message.name.rstrip("\x00")] = message.value
            else:
                decode_telemetry(message, vehicle.telemetry)
        vehicle.ever_armed = vehicle.ever_armed or vehicle.armed
        if not fault:
            vehicle.fault_since = np.inf
        elif not vehicle.command_fault:
            vehicle.fault_since = now
        vehicle.command_fault = fault
        if vehicle.phase == Phase.ACTIVE and np.isfinite(vehicle.updated_at):
            vehicle.active_time += now - vehicle.updated_at  # since the last update
        vehicle.updated_at = now
        requests = self._advance(vehicle, now, land)
        vehicle.outbox = tuple(command_long(self.target, *request) for request in requests)
        return texts

    def _ack(self, vehicle: VehicleState, message):
        result, command = message.result, message.command
        vehicle.answered = vehicle.answered | {command}
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            if result != M.MAV_RESULT_TEMPORARILY_REJECTED and vehicle.intervals:
                _next_interval(vehicle)  # accepted or unsupported
            return
        if result == M.MAV_RESULT_ACCEPTED:
            vehicle.accepted = vehicle.accepted | {command}
            if command == M.MAV_CMD_DO_SET_MODE and vehicle.phase == Phase.SET_MODE:
                vehicle.mode = self.profile.guided_mode  # the next heartbeat confirms
            elif command == M.MAV_CMD_COMPONENT_ARM_DISARM and vehicle.phase == Phase.ARM:
                vehicle.armed = True
        elif result == M.MAV_RESULT_TEMPORARILY_REJECTED:
            vehicle.rejections += 1
        elif result != M.MAV_RESULT_IN_PROGRESS:
            vehicle.denials += 1

    def _advance(self, vehicle: VehicleState, now: float, land: bool) -> list[tuple]:
        """The phase transitions (in place); returns the requests ``(command, p1, ...)``
        due now."""
        if vehicle.phase == Phase.OVERRIDDEN:  # final: the autopilot has the vehicle
            return []
        if now - vehicle.last_heartbeat > self.link_loss_heartbeats:
            if vehicle.phase not in (Phase.WAIT_HEARTBEAT, Phase.LINK_LOST):
                if vehicle.phase == Phase.ACTIVE:  # the mission's clock: credited only up to
                    # the heartbeat that did not come (what was flown blind is flown again)
                    blind = now - vehicle.last_heartbeat - HEARTBEAT_PERIOD
                    vehicle.active_time = max(vehicle.active_time - max(blind, 0.0), 0.0)
                vehicle.lost_from, accepted = vehicle.phase, vehicle.accepted
                _enter(vehicle, Phase.LINK_LOST, now)
                vehicle.accepted = accepted  # what the lost phase had: kept for its return
            return []
        profile = self.profile
        phase = vehicle.phase
        if phase in (Phase.WAIT_HEARTBEAT, Phase.LINK_LOST):
            # Recovery never re-arms by itself: back where it was only if still armed.
            if phase == Phase.LINK_LOST and vehicle.ever_armed:
                if vehicle.armed and vehicle.lost_from in CONTROLLED:
                    back = vehicle.lost_from
                    if not profile.mode_ok(vehicle):  # it took over while we were away
                        back = Phase.OVERRIDDEN
                    elif back == Phase.ACTIVE and self.on_link_recovery == "hold":
                        back = Phase.HOLD
                    accepted = vehicle.accepted  # e.g. the take-off, already under way
                    _enter(vehicle, back, now)
                    vehicle.accepted = accepted
                elif vehicle.armed:
                    _enter(vehicle, vehicle.lost_from, now)
                elif vehicle.lost_from == Phase.LANDING:
                    _enter(vehicle, Phase.LANDED, now)
                return []
            _enter(vehicle, Phase.SET_MODE, now)
        if vehicle.phase == Phase.SET_MODE and profile.mode_ok(vehicle):
            _enter(vehicle, Phase.ARM, now)
        if vehicle.phase == Phase.ARM and vehicle.armed:
            _enter(vehicle, profile.after_arming(), now)
        disarmed = (  # by someone else: the pilot, the autopilot's own checks
            not vehicle.armed
            and vehicle.phase in (Phase.TAKEOFF, Phase.ACTIVE, Phase.HOLD)
            and now - vehicle.phase_since > HEARTBEAT_PERIOD  # not an older heartbeat
        )
        if vehicle.phase in CONTROLLED and (not profile.mode_ok(vehicle) or disarmed):
            _enter(vehicle, Phase.OVERRIDDEN, now)
            return []
        _enter(vehicle, profile.advance(vehicle, land), now)
        # PX4 wants a setpoint stream before it accepts OFFBOARD: no request until then.
        streaming = (
            vehicle.phase == Phase.SET_MODE and now - vehicle.phase_since < profile.prestream_time
        )
        request = None if streaming else profile.request(vehicle)
        requests = []
        if request is not None and now - vehicle.last_request >= REQUEST_PERIOD:
            _count_timeout(vehicle, request[0], np.isfinite(vehicle.last_request))
            requests.append(request)
            vehicle.last_request = now
        if vehicle.intervals and now - vehicle.last_interval_request >= INTERVAL_PERIOD:
            if vehicle.interval_tries >= INTERVAL_TRIES:  # never answered: the next one
                _next_interval(vehicle)
        if vehicle.intervals and now - vehicle.last_interval_request >= INTERVAL_PERIOD:
            interval = M.MAV_CMD_SET_MESSAGE_INTERVAL
            _count_timeout(vehicle, interval, vehicle.interval_tries > 0)
            requests.append((interval, *vehicle.intervals[0]))
            vehicle.last_interval_request, vehicle.interval_tries = now, vehicle.interval_tries + 1
        return requests

    # --- state -> messages and outputs ------------------------------------------------

    def setpoint(
        self, vehicle: VehicleState, command, fault: CommandFault, now: float
    ) -> tuple | None:
        """The setpoint message to stream now, or None.

        Parameters
        ----------
        vehicle : VehicleState
            Not changed.
        command : array_like or None
            The command (the profile's input); not looked at when ``fault`` is set.
        fault : CommandFault
            The command's health now.
        now : float
            The time [s]: the brake's clock and the setpoint's stamp.

        Returns
        -------
        tuple or None
            In ACTIVE with a healthy command, the profile's setpoint; with a fault,
            its brake setpoint for :data:`BRAKE_TIME` after the fault began, then None;
            while the mode is requested and while arming, the stop setpoint if the
            profile pre-streams; otherwise None.
        """
        profile = self.profile
        if fault:  # brake at once, then let the autopilot's timeout take over
            braking = now - vehicle.fault_since < BRAKE_TIME
            if braking and vehicle.phase == Phase.ACTIVE:
                return profile.brake_setpoint(vehicle, now, self.target)
            return None
        if vehicle.phase == Phase.ACTIVE:
            return profile.setpoint(command, vehicle, now, self.target)
        if vehicle.phase == Phase.HOLD:
            return profile.brake_setpoint(vehicle, now, self.target)
        if profile.prestream_time > 0 and vehicle.phase in (Phase.SET_MODE, Phase.ARM):
            return profile.stop_setpoint(vehicle, now, self.target)
        return None

    @staticmethod
    def heartbeat(fault: CommandFault) -> tuple | None:
        """The heartbeat (:data:`HEARTBEAT`, due at 1 Hz) while the command is healthy;
        None otherwise: a heartbeat must mean the controller is sound."""
        return None if fault else HEARTBEAT

    def link_status(self, vehicle: VehicleState, *, signing: bool = False) -> list[float]:
        """The values of :data:`LINK_STATUS_FIELDS`, from the state alone: the heartbeat's
        age is the one at the last update (``updated_at``), the link's counters those it
        had then; ``signing``: whether the link signs."""
        seen = np.isfinite(vehicle.last_heartbeat)
        age = vehicle.updated_at - vehicle.last_heartbeat if seen else np.inf
        return [
            float(age <= self.link_loss_heartbeats),
            float(vehicle.armed),
            float(self.profile.mode_ok(vehicle)),
            min(age, 1e9),
            float(vehicle.rejected_frames),
            float(signing),
            float(vehicle.phase == Phase.LINK_LOST),
            float(vehicle.phase),
            float(vehicle.denials),
            float(vehicle.rejections),
            float(vehicle.messages_lost),
            float(vehicle.command_fault),
            float(vehicle.timeouts),
        ]


def _enter(vehicle: VehicleState, phase: Phase, now: float):
    if phase != vehicle.phase:
        vehicle.phase, vehicle.phase_since = phase, now
        vehicle.last_request, vehicle.accepted = -np.inf, frozenset()


def _count_timeout(vehicle: VehicleState, command: int, resent: bool):
    """Before a request goes out: a re-send with no ACK since the last one is a timeout."""
    if resent and command not in vehicle.answered:
        vehicle.timeouts += 1
    vehicle.answered = vehicle.answered - {command}


def _next_interval(vehicle: VehicleState):
    vehicle.intervals = vehicle.intervals[1:]
    vehicle.last_interval_request, vehicle.interval_tries = -np.inf, 0
