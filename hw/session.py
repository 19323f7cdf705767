"""The hardware session API: where a session talks and how it ends."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from modelfirst.hw.copter import CopterProfile
from modelfirst.hw.link import MavlinkLink
from modelfirst.hw.machine import (
    HEARTBEAT,
    HEARTBEAT_PERIOD,
    LINK_RECOVERY,
    REQUEST_PERIOD,
    Phase,
    Profile,
    VehicleState,
    from_autopilot,
)
from modelfirst.hw.motor import MotorProfile
from modelfirst.hw.protocol import ARDUPILOT, M
from modelfirst.hw.rover import RoverProfile
from modelfirst.systems.validation import check_choice, check_positive

PROFILES = {"rover": RoverProfile, "copter": CopterProfile, "motor": MotorProfile}
"""The profile of each simulated board (``modelfirst simboard --vehicle``)."""


CONFIRMING_HEARTBEATS = 2  # end-state heartbeats in a row after the ACK that confirm a stop


class SessionError(RuntimeError):
    """A hardware session could not do what it must (its board never answered): the
    command line says it in one line and exits 1."""


@dataclass(frozen=True)
class HardwareLink:
    """Where a hardware session talks — a mavutil URL, an optional signing key, a .tlog
    path — and what it does when a lost link comes back (``on_link_recovery``: ``"hold"``
    or ``"resume"``, :class:`~modelfirst.hw.machine.BridgeMachine`)."""

    url: str
    signing_key: bytes | None = None
    tlog: str | None = None
    on_link_recovery: str = "hold"

    def __post_init__(self):
        check_choice("on_link_recovery", self.on_link_recovery, LINK_RECOVERY)


def vehicle_profile(vehicle: str, autopilot: str = ARDUPILOT) -> Profile:
    """The default profile of a ``vehicle`` (one of :data:`PROFILES`) under ``autopilot``."""
    return PROFILES[check_choice("vehicle", vehicle, PROFILES)](autopilot=autopilot)


@dataclass(frozen=True)
class StopResult:
    """How a session ended, as the autopilot's own messages tell it.

    ``confirmed``: the stop's COMMAND_ACK accepted it and a heartbeat showed the end
    state (:meth:`~modelfirst.hw.machine.Profile.stopped`: disarmed; a copter landed
    and disarmed in its land mode). ``armed_at_end`` and ``mode_at_end``: from the last
    heartbeat received (None: none came). ``left_to_autopilot``: the autopilot had
    taken over (phase OVERRIDDEN), so nothing was sent. ``reason``: one line for the
    operator."""

    confirmed: bool
    acknowledged: bool
    armed_at_end: bool | None
    mode_at_end: int | None
    elapsed_s: float
    sends: int
    reason: str
    left_to_autopilot: bool = False

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def left_to_autopilot(vehicle: VehicleState) -> StopResult:
    """The end of a session the autopilot took over (phase OVERRIDDEN): nothing is sent,
    the vehicle is left to it (its failsafe, its pilot)."""
    return StopResult(
        confirmed=False,
        acknowledged=False,
        armed_at_end=vehicle.armed,
        mode_at_end=vehicle.mode,
        elapsed_s=0.0,
        sends=0,
        reason=(
            f"left to the autopilot, which took over (mode {vehicle.mode}); nothing sent"
            if vehicle.armed
            else f"left to the autopilot, disarmed in mode {vehicle.mode} by it, its pilot or "
            "a reboot; nothing sent"
        ),
        left_to_autopilot=True,
    )


def safe_stop(
    link: MavlinkLink,
    profile: Profile,
    *,
    target=(1, 1),
    vehicle: VehicleState | None = None,
    timeout: float | None = None,
    clock=time.monotonic,
    sleep=time.sleep,
    poll_period: float = 0.005,
) -> StopResult:
    """Stop the vehicle as its profile requires and wait until the autopilot confirms
    it, then close the link.

    What a session does at its end, on an error and on Ctrl-C (``modelfirst hw`` calls
    it): send the profile's :meth:`~modelfirst.hw.machine.Profile.safe_stop_messages`
    — rover, motor: a zero command, then disarm; copter: LAND (the autopilot's land
    mode), never a disarm in the air — then keep the link open and keep reading: the
    stop is confirmed when the autopilot's COMMAND_ACK has accepted its command and
    :data:`CONFIRMING_HEARTBEATS` of its heartbeats in a row *received after that* show
    the end state (:meth:`Profile.stopped
    <modelfirst.hw.machine.Profile.stopped>`) — an ACK can be an older request's (the
    arming's: the same command id) and a heartbeat can predate the stop; the second one
    in a row comes a heartbeat period later, after the stop. Until then the
    messages are re-sent every
    :data:`~modelfirst.hw.machine.REQUEST_PERIOD` (a radio drops frames; a TCP client's
    last bytes may never be executed once it closes) and the ground station's heartbeat
    goes on at 1 Hz (so the autopilot's GCS failsafe does not fire while a copter
    lands). A message sent is not a message received: only what comes back counts.

    Parameters
    ----------
    link : MavlinkLink
        The session's link (its .tlog then records the stop); closed on return.
    profile : Profile
        The vehicle's profile (a bridge's ``bridge.profile``, or
        :func:`vehicle_profile`).
    target : tuple[int, int]
        (system, component) of the autopilot.
    vehicle : VehicleState or None
        The bridge's last state (a copter's altitude sets the landing time).
    timeout : float or None
        [s] give up then (default :meth:`Profile.stop_timeout
        <modelfirst.hw.machine.Profile.stop_timeout>`: 10 s, a copter's landing time
        more).
    clock, sleep : callable
        Monotonic time [s] and how to wait ``poll_period`` [s] (a test passes a fake
        clock and a sleep that advances it).
    poll_period : float
        [s] between two reads of the link.

    Returns
    -------
    StopResult
        ``confirmed`` False when the timeout ran out (or Ctrl-C cut the wait): the
        operator must check the vehicle.

    Example
    -------
    >>> from modelfirst.hw.copter import CopterProfile
    >>> from modelfirst.hw.link import MavlinkLink, free_udp_port
    >>> link = MavlinkLink(f"udpout:127.0.0.1:{free_udp_port()}")
    >>> result = safe_stop(link, CopterProfile(autopilot="px4"), timeout=0.05)
    >>> result.confirmed, result.reason  # nobody listens there
    (False, 'no COMMAND_ACK accepting the stop within 0.05 s')

    With a bridge: ``safe_stop(bridge.link, bridge.profile, target=bridge.machine.target,
    vehicle=bridge.vehicle_state(context))``.
    """
    messages = profile.safe_stop_messages(target)
    commands = {m[3] for m in messages if m[0] == "command_long"}
    wait = profile.stop_timeout(vehicle) if timeout is None else timeout
    check_positive("timeout", wait)
    start = clock()
    acknowledged, sends = set(), 0
    armed, mode = (None, None) if vehicle is None else (vehicle.armed, vehicle.mode)
    streak = 0  # the autopilot's heartbeats in a row showing the end state since the ACK
    last_send = last_heartbeat = -np.inf
    reason = ""
    try:
        while True:
            now = clock()
            for message in link.poll():
                kind = message.get_type()
                if kind == "COMMAND_ACK" and message.command in commands:
                    if message.result == M.MAV_RESULT_ACCEPTED:
                        acknowledged.add(message.command)
                elif kind == "HEARTBEAT" and from_autopilot(message, target):
                    armed = bool(message.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                    mode = int(message.custom_mode)
                    done = acknowledged == commands and profile.stopped(armed, mode)
                    streak = streak + 1 if done else 0
            if streak >= CONFIRMING_HEARTBEATS:
                break
            if now - start > wait:
                reason = _unconfirmed(acknowledged == commands, streak, armed, mode, wait)
                break
            if now - last_heartbeat >= HEARTBEAT_PERIOD:
                link.send(*HEARTBEAT)
                last_heartbeat = now
            if now - last_send >= REQUEST_PERIOD:  # until the autopilot shows it done
                for message in messages:
                    link.send(*message)
                last_send, sends = now, sends + 1
            sleep(poll_period)
    except KeyboardInterrupt:
        reason = "interrupted while waiting for the stop's confirmation"
    finally:
        link.close()
    confirmed = not reason
    return StopResult(
        confirmed=confirmed,
        acknowledged=acknowledged == commands,
        armed_at_end=armed,
        mode_at_end=mode,
        elapsed_s=clock() - start,
        sends=sends,
        reason=reason or f"confirmed: disarmed (mode {mode})",
    )


def _unconfirmed(acknowledged: bool, streak: int, armed, mode, wait: float) -> str:
    if not acknowledged:
        return f"no COMMAND_ACK accepting the stop within {wait:g} s"
    if streak:
        return f"one heartbeat shows the stop, none after it within {wait:g} s"
    return (
        f"acknowledged, but the autopilot still reports armed={armed} mode={mode} after {wait:g} s"
    )


def never_active(vehicle: VehicleState | None) -> str | None:
    """Why a session never flew (None if it reached ACTIVE): its phase, the denials and
    the autopilot's last message (e.g. "Arm: Need Position Estimate")."""
    if vehicle is not None and vehicle.active_time > 0:
        return None
    if vehicle is None:
        return "never reached ACTIVE (the session ended before its bridge reported)"
    last = vehicle.statustext[-1][1] if vehicle.statustext else "none"
    return (
        f"never reached ACTIVE (phase {Phase(vehicle.phase).name}, {vehicle.denials} denials, "
        f"{vehicle.rejections} temporary rejections; last autopilot message: {last!r})"
    )


def end_session(link: MavlinkLink, profile: Profile, vehicle: VehicleState | None, **options):
    """The end of a hardware session: the confirmed :func:`safe_stop` — unless the
    autopilot had taken over (phase OVERRIDDEN, final): then nothing is sent, the link is
    closed and the vehicle is left to the autopilot (:func:`left_to_autopilot`).
    ``options`` go to :func:`safe_stop`."""
    if vehicle is not None and vehicle.phase == Phase.OVERRIDDEN:
        link.close()
        return left_to_autopilot(vehicle)
    return safe_stop(link, profile, vehicle=vehicle, **options)
