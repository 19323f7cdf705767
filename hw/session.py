"""The hardware session API: where a session talks and how it ends."""

from __future__ import annotations

from dataclasses import dataclass

from modelfirst.hw.copter import CopterProfile
from modelfirst.hw.link import MavlinkLink
from modelfirst.hw.machine import Profile
from modelfirst.hw.motor import MotorProfile
from modelfirst.hw.protocol import ARDUPILOT
from modelfirst.hw.rover import RoverProfile
from modelfirst.systems.validation import check_choice

PROFILES = {"rover": RoverProfile, "copter": CopterProfile, "motor": MotorProfile}
"""The profile of each simulated board (``modelfirst simboard --vehicle``)."""

SAFE_STOP_REPEATS = 3  # sends of the safe stop (UDP may drop one)


@dataclass(frozen=True)
class HardwareLink:
    """Where a hardware session talks: a mavutil URL, an optional signing key, a .tlog path."""

    url: str
    signing_key: bytes | None = None
    tlog: str | None = None


def vehicle_profile(vehicle: str, autopilot: str = ARDUPILOT) -> Profile:
    """The default profile of a ``vehicle`` (one of :data:`PROFILES`) under ``autopilot``."""
    return PROFILES[check_choice("vehicle", vehicle, PROFILES)](autopilot=autopilot)


def safe_stop(link: MavlinkLink, profile: Profile, *, target=(1, 1)) -> None:
    """Stop the vehicle as its profile requires, then close the link.

    What a session does at its end, on an error and on Ctrl-C (``modelfirst hw`` calls
    it): the profile's :meth:`~modelfirst.hw.machine.Profile.safe_stop_messages` —
    rover, motor: a zero command, then disarm; copter: LAND (the autopilot's land
    mode), never a disarm in the air — sent :data:`SAFE_STOP_REPEATS` times (UDP may
    drop one), then :meth:`MavlinkLink.close` (which sends what is queued first). Send
    it on the session's own link when there is one: its .tlog then records the stop.

    Nothing confirms the stop yet: a message sent is not a message received (a
    radio drops frames; a closed TCP client's last bytes may never be executed).

    Parameters
    ----------
    link : MavlinkLink
        Where to send; closed on return.
    profile : Profile
        The vehicle's profile (a bridge's ``bridge.profile``, or
        :func:`vehicle_profile`).
    target : tuple[int, int]
        (system, component) of the autopilot.

    Example
    -------
    >>> from modelfirst.hw.copter import CopterProfile
    >>> from modelfirst.hw.link import MavlinkLink, free_udp_port
    >>> link = MavlinkLink(f"udpout:127.0.0.1:{free_udp_port()}")
    >>> safe_stop(link, CopterProfile(autopilot="px4"))  # LAND, three times; link closed

    With a bridge: ``safe_stop(bridge.link, bridge.profile, target=bridge.machine.target)``.
    """
    messages = profile.safe_stop_messages(target)
    for _ in range(SAFE_STOP_REPEATS):
        for message in messages:
            link.send(*message)
    link.close()
