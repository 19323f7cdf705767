"""The bridge's state machine and vehicle profiles on their own: no Drake, no sockets,
no clock (the test's ``now`` is the time). Messages are duck-typed like pymavlink's;
times are multiples of 1/4 s, exact in binary, so every comparison is exact."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from modelfirst.hw.copter import CopterProfile
from modelfirst.hw.machine import (
    BRAKE_TIME,
    FLOAT32_MAX,
    HEARTBEAT,
    INTERVAL_TRIES,
    LINK_RECOVERY,
    LINK_STATUS_FIELDS,
    REQUEST_PERIOD,
    STATUSTEXT_KEPT,
    STOP_TIMEOUT,
    BridgeMachine,
    CommandFault,
    Phase,
    VehicleState,
    command_fault,
)
from modelfirst.hw.motor import MotorProfile
from modelfirst.hw.protocol import (
    COPTER_GUIDED,
    COPTER_LAND,
    COPTER_STABILIZE,
    PX4_LAND,
    PX4_OFFBOARD,
    PX4_POSCTL,
    ROVER_GUIDED,
    ROVER_HOLD,
    M,
)
from modelfirst.hw.rover import RoverProfile
from modelfirst.hw.session import PROFILES, left_to_autopilot, safe_stop, vehicle_profile
from modelfirst.hw.telemetry import TELEMETRY_INDEX

SET_MODE, ARM = M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_COMPONENT_ARM_DISARM
TAKEOFF, INTERVAL = M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_SET_MESSAGE_INTERVAL
STATUS = {name: k for k, name in enumerate(LINK_STATUS_FIELDS)}
ATTITUDE_FIELDS = ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")


class Message:
    """A received message as the machine reads it: ``get_type()``, ``get_srcSystem()``
    and the fields as attributes."""

    def __init__(self, kind, *, src=1, component=1, **fields):
        self._kind, self._src, self._component = kind, src, component
        self.__dict__.update(fields)

    def get_type(self):
        return self._kind

    def get_srcSystem(self):
        return self._src

    def get_srcComponent(self):
        return self._component


def heartbeat(
    mode,
    armed=False,
    *,
    src=1,
    component=1,
    kind=M.MAV_TYPE_GROUND_ROVER,
    autopilot=M.MAV_AUTOPILOT_ARDUPILOTMEGA,
):
    base = M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    return Message(
        "HEARTBEAT",
        src=src,
        component=component,
        type=kind,
        autopilot=autopilot,
        custom_mode=mode,
        base_mode=base,
    )


def ack(command, result=M.MAV_RESULT_ACCEPTED):
    return Message("COMMAND_ACK", command=command, result=result)


def local_position(down):
    return Message("LOCAL_POSITION_NED", x=0.0, y=0.0, z=down, vx=0.0, vy=0.0, vz=0.0)


class Drive:
    """A machine and its state, stepped at times the test chooses."""

    def __init__(self, profile, **options):
        self.machine = BridgeMachine(profile, **options)
        self.vehicle = VehicleState()
        self.now = 0.0

    def step(self, *messages, at, fault=CommandFault.NONE, land=False) -> list[int]:
        """One update at ``at`` [s]; returns the commands of the COMMAND_LONGs to send."""
        self.now = at
        self.texts = self.machine.update(self.vehicle, messages, at, fault, land=land)
        return [message[3] for message in self.vehicle.outbox]

    @property
    def phase(self):
        return self.vehicle.phase

    def setpoint(self, command, fault=CommandFault.NONE, *, at=None):
        return self.machine.setpoint(self.vehicle, command, fault, self.now if at is None else at)

    def status(self, name):
        return self.machine.link_status(self.vehicle)[STATUS[name]]


def quiet(profile_type, **options):
    """A profile that asks for no message intervals (the outbox holds phase requests)."""
    return profile_type(message_rates={}, **options)


def active_rover() -> Drive:
    """WAIT_HEARTBEAT -> SET_MODE -> ARM -> ACTIVE, every step checked; at t = 0.5 s."""
    d = Drive(quiet(RoverProfile))
    assert d.phase == Phase.WAIT_HEARTBEAT
    assert d.step(at=0.0) == [] and d.phase == Phase.WAIT_HEARTBEAT  # nothing heard yet
    assert d.step(heartbeat(ROVER_HOLD), at=0.0) == [SET_MODE] and d.phase == Phase.SET_MODE
    mode_request = d.vehicle.outbox[0]
    assert mode_request == ("command_long", 1, 1, SET_MODE, 0, 1.0, 15.0, *[0.0] * 5)
    # Accepted: the mode is taken as set (the next heartbeat confirms), arming is asked.
    assert d.step(ack(SET_MODE), at=0.25) == [ARM] and d.phase == Phase.ARM
    assert d.vehicle.outbox[0][5] == 1.0  # arm
    assert d.step(ack(ARM), at=0.5) == [] and d.phase == Phase.ACTIVE
    assert d.vehicle.armed and d.vehicle.ever_armed
    d.step(heartbeat(ROVER_GUIDED, armed=True), at=0.5)
    assert d.phase == Phase.ACTIVE
    return d


# --- the library alone --------------------------------------------------------------


def test_the_machine_profiles_and_safe_stop_import_no_drake_and_open_no_socket():
    probe = (
        "import socket, sys\n"
        "class Refused(socket.socket):\n"
        "    def __init__(self, *args, **kwargs):\n"
        "        raise AssertionError('a socket was opened')\n"
        "socket.socket = Refused\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "import test_hw_machine as t\n"
        "t.active_rover()\n"
        "t.test_the_safe_stop_is_confirmed_by_the_ack_and_a_disarmed_heartbeat()\n"
        "print('DRAKE', sorted(m for m in sys.modules if m.split('.')[0] == 'pydrake'))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "DRAKE []"


# --- handshake, requests, acknowledgements --------------------------------------------


def test_rover_handshake_and_setpoints():
    d = active_rover()
    name, stamp, system, component, frame, mask, *rest = d.setpoint([0.3, 0.2], at=2.0)
    assert (name, stamp, system, component) == ("set_position_target_local_ned", 2000, 1, 1)
    assert (frame, mask) == (M.MAV_FRAME_BODY_NED, 0b101_1100_0111)  # velocity + yaw rate
    vx, vy, vz, yaw_rate = rest[3], rest[4], rest[5], rest[-1]
    assert (vx, vy, vz, yaw_rate) == (0.3, 0.0, 0.0, -0.2)  # NED yaw is clockwise


def test_no_setpoint_before_active_without_prestream():
    d = Drive(quiet(RoverProfile))
    d.step(heartbeat(ROVER_HOLD), at=0.0)
    assert d.phase == Phase.SET_MODE and d.setpoint([0.3, 0.2]) is None
    d.step(ack(SET_MODE), at=0.25)
    assert d.phase == Phase.ARM and d.setpoint([0.3, 0.2]) is None


def test_heartbeats_of_other_systems_and_ground_stations_are_ignored():
    d = Drive(quiet(RoverProfile))
    assert d.step(heartbeat(ROVER_HOLD, src=2), at=0.0) == []
    assert d.step(heartbeat(ROVER_HOLD, kind=M.MAV_TYPE_GCS), at=0.25) == []
    assert d.phase == Phase.WAIT_HEARTBEAT and d.status("connected") == 0.0
    other = Drive(quiet(RoverProfile), target=(2, 1))
    assert other.step(heartbeat(ROVER_HOLD, src=2), at=0.0) == [SET_MODE]
    assert other.vehicle.outbox[0][1:3] == (2, 1)


def test_requests_are_resent_every_second_until_accepted_and_resends_are_timeouts():
    d = Drive(quiet(RoverProfile))
    sent = {}
    for k in range(13):  # 0 .. 3 s, a heartbeat every step, never an ACK
        at = 0.25 * k
        sent[at] = d.step(heartbeat(ROVER_HOLD), at=at)
    assert [at for at, commands in sent.items() if commands] == [0.0, 1.0, 2.0, 3.0]
    assert d.vehicle.timeouts == 3 and d.status("request_timeouts") == 3.0
    # An answer, even a refusal, makes the next re-send no timeout.
    d.step(ack(SET_MODE, M.MAV_RESULT_DENIED), at=3.25)
    assert d.step(heartbeat(ROVER_HOLD), at=4.0) == [SET_MODE] and d.vehicle.timeouts == 3


@pytest.mark.parametrize(
    ("result", "denials", "rejections"),
    [
        (M.MAV_RESULT_DENIED, 1, 0),
        (M.MAV_RESULT_FAILED, 1, 0),
        (M.MAV_RESULT_UNSUPPORTED, 1, 0),
        (M.MAV_RESULT_TEMPORARILY_REJECTED, 0, 1),
        (M.MAV_RESULT_IN_PROGRESS, 0, 0),
    ],
)
def test_refusals_are_counted_and_retried(result, denials, rejections):
    d = Drive(quiet(RoverProfile))
    d.step(heartbeat(ROVER_HOLD), at=0.0)
    d.step(ack(SET_MODE), heartbeat(ROVER_GUIDED), at=0.25)
    assert d.phase == Phase.ARM
    d.step(ack(ARM, result), at=0.5)
    assert (d.vehicle.denials, d.vehicle.rejections) == (denials, rejections)
    assert (d.status("denials"), d.status("temporary_rejections")) == (denials, rejections)
    assert d.phase == Phase.ARM and not d.vehicle.armed  # not accepted: still asking
    assert d.step(heartbeat(ROVER_GUIDED), at=1.25) == [ARM]  # 1 s after the last one
    assert d.vehicle.timeouts == 0  # it was answered


def test_the_armed_heartbeat_confirms_without_an_ack():
    d = Drive(quiet(RoverProfile))
    d.step(heartbeat(ROVER_HOLD), at=0.0)
    d.step(heartbeat(ROVER_GUIDED), at=0.25)
    assert d.phase == Phase.ARM
    d.step(heartbeat(ROVER_GUIDED, armed=True), at=0.5)
    assert d.phase == Phase.ACTIVE


def test_message_intervals_one_at_a_time_given_up_after_their_tries():
    rates = {"LOCAL_POSITION_NED": 20.0, "ATTITUDE": 4.0}
    d = Drive(RoverProfile(message_rates=rates))
    intervals = []
    for k in range(17):  # 0 .. 4 s; heartbeats keep the link up, no ACK
        d.step(heartbeat(ROVER_HOLD), at=0.25 * k)
        intervals += [(0.25 * k, *m[5:7]) for m in d.vehicle.outbox if m[3] == INTERVAL]
    position, attitude = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE
    assert intervals == [
        (0.0, position, 50_000),
        (0.5, position, 50_000),
        (1.0, position, 50_000),  # INTERVAL_TRIES = 3 of them, 0.5 s apart
        (1.5, attitude, 250_000),
        (2.0, attitude, 250_000),
        (2.5, attitude, 250_000),
    ]
    assert INTERVAL_TRIES == 3 and d.vehicle.intervals == ()
    assert d.vehicle.timeouts == 2 * (INTERVAL_TRIES - 1) + 4  # + the mode re-sends at 1..4 s


def test_an_acknowledged_interval_moves_on_and_a_rejected_one_is_retried():
    rates = {"LOCAL_POSITION_NED": 20.0, "ATTITUDE": 4.0, "SYS_STATUS": 1.0}
    d = Drive(RoverProfile(message_rates=rates))
    d.step(heartbeat(ROVER_HOLD), at=0.0)
    d.step(ack(INTERVAL, M.MAV_RESULT_TEMPORARILY_REJECTED), at=0.25)
    assert d.vehicle.intervals[0][0] == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED  # kept
    d.step(ack(INTERVAL), at=0.5)  # accepted: the next one goes out at once
    assert d.vehicle.outbox[-1][5] == M.MAVLINK_MSG_ID_ATTITUDE
    d.step(ack(INTERVAL, M.MAV_RESULT_UNSUPPORTED), at=0.75)  # unsupported: the next
    assert d.vehicle.outbox[-1][5] == M.MAVLINK_MSG_ID_SYS_STATUS
    assert d.vehicle.timeouts == 0  # every one answered


# --- link loss, recovery, override ----------------------------------------------------


def test_link_lost_after_the_heartbeats_and_recovered_if_still_armed():
    d = active_rover()  # last heartbeat at 0.5 s
    d.step(at=4.5)
    assert d.phase == Phase.ACTIVE and d.status("connected") == 1.0  # 4 s: not yet
    assert d.step(at=4.75) == [] and d.phase == Phase.LINK_LOST
    assert d.status("failsafe") == 1.0 and d.status("connected") == 0.0
    assert d.status("heartbeat_age_s") == 4.25
    assert d.setpoint([0.3, 0.2]) is None  # no setpoints while lost
    assert d.step(at=8.0) == []  # nothing is requested either
    d.step(heartbeat(ROVER_GUIDED, armed=True), at=8.25)
    # The default policy holds: zero velocity, whatever the controller asks, until the end.
    assert d.phase == Phase.HOLD and d.status("connected") == 1.0
    for k in range(5):
        assert d.step(heartbeat(ROVER_GUIDED, armed=True), at=8.5 + k) == []
        hold = d.setpoint([0.3, 0.2])
        assert d.phase == Phase.HOLD and hold[0] == "set_position_target_local_ned"
        assert not any(hold[9:12]) and hold[-1] == 0.0  # vx, vy, vz and yaw rate zero


def test_resume_after_a_link_loss_is_explicit_and_the_mission_clock_pauses():
    d = Drive(quiet(RoverProfile), on_link_recovery="resume")
    d.step(heartbeat(ROVER_HOLD), at=0.0)
    d.step(ack(SET_MODE), heartbeat(ROVER_GUIDED), at=0.25)
    d.step(ack(ARM), heartbeat(ROVER_GUIDED, armed=True), at=0.5)
    assert d.phase == Phase.ACTIVE and d.vehicle.active_time == 0.0
    for k in range(1, 9):  # ACTIVE until 2.5 s, heartbeats stop after 0.5 s
        d.step(at=0.5 + 0.25 * k)
    assert d.phase == Phase.ACTIVE and d.vehicle.active_time == pytest.approx(2.0)
    d.step(at=4.75)  # lost: credited only up to 1 s after the last heartbeat (0.5 s)
    assert d.phase == Phase.LINK_LOST and d.vehicle.active_time == pytest.approx(1.0)
    for k in range(8):  # 6 s down: the clock does not move
        d.step(at=5.0 + k * 0.75)
    assert d.vehicle.active_time == pytest.approx(1.0)
    d.step(heartbeat(ROVER_GUIDED, armed=True), at=11.0)
    assert d.phase == Phase.ACTIVE and d.setpoint([0.3, 0.2])[9] == 0.3
    d.step(heartbeat(ROVER_GUIDED, armed=True), at=12.0)
    assert d.vehicle.active_time == pytest.approx(2.0)
    with pytest.raises(ValueError, match="unknown on_link_recovery 'retry'; valid: hold, resume"):
        BridgeMachine(RoverProfile(), on_link_recovery="retry")


def test_recovery_never_rearms():
    d = active_rover()
    d.step(at=5.0)
    assert d.phase == Phase.LINK_LOST
    for k in range(8):  # the board rebooted: disarmed, in its boot mode
        assert d.step(heartbeat(ROVER_HOLD), at=5.25 + 0.5 * k) == []
    assert d.phase == Phase.LINK_LOST and d.status("connected") == 1.0
    assert not d.vehicle.armed


def test_a_link_lost_before_arming_starts_the_handshake_again():
    d = Drive(quiet(RoverProfile))
    d.step(heartbeat(ROVER_HOLD), at=0.0)
    d.step(at=4.25)
    assert d.phase == Phase.LINK_LOST and d.vehicle.lost_from == Phase.SET_MODE
    assert d.step(heartbeat(ROVER_HOLD), at=5.0) == [SET_MODE] and d.phase == Phase.SET_MODE


def test_the_autopilot_leaving_guided_overrides_for_good():
    d = active_rover()
    d.step(heartbeat(ROVER_HOLD, armed=True), at=1.0)  # its failsafe, or the pilot
    assert d.phase == Phase.OVERRIDDEN and d.status("mode_ok") == 0.0
    assert d.setpoint([0.3, 0.2]) is None
    for k in range(4):  # back in GUIDED: still not taken back, nothing requested
        assert d.step(heartbeat(ROVER_GUIDED, armed=True), at=1.25 + k) == []
    assert d.phase == Phase.OVERRIDDEN
    assert d.step(at=20.0) == [] and d.phase == Phase.OVERRIDDEN  # a link loss changes nothing
    assert d.step(heartbeat(ROVER_HOLD), at=21.0) == [] and d.phase == Phase.OVERRIDDEN


def test_an_override_in_take_off_landing_or_hold_is_final_and_no_land_follows():
    copter = M.MAV_TYPE_QUADROTOR
    rtl = 6  # ArduPilot Copter RTL: its GCS failsafe
    d = ardupilot_copter()  # in TAKEOFF
    d.step(heartbeat(rtl, armed=True, kind=copter), at=1.0)
    assert d.phase == Phase.OVERRIDDEN
    assert d.step(heartbeat(rtl, armed=True, kind=copter), at=2.0, land=True) == []
    assert d.phase == Phase.OVERRIDDEN and d.setpoint([0.0, 0.0, 0.0, 0.0]) is None
    d = ardupilot_copter()
    d.step(ack(TAKEOFF), local_position(-2.0), at=1.0)
    assert d.step(heartbeat(COPTER_GUIDED, armed=True, kind=copter), at=1.25, land=True) == [
        SET_MODE
    ]
    assert d.phase == Phase.LANDING
    d.step(heartbeat(rtl, armed=True, kind=copter), at=1.5, land=True)  # RTL while landing
    assert d.phase == Phase.OVERRIDDEN
    assert d.step(heartbeat(rtl, armed=True, kind=copter), at=3.0, land=True) == []
    d = active_rover()
    d.step(at=5.0)
    d.step(heartbeat(ROVER_GUIDED, armed=True), at=5.25)
    assert d.phase == Phase.HOLD
    d.step(heartbeat(ROVER_HOLD, armed=True), at=5.5)
    assert d.phase == Phase.OVERRIDDEN and d.setpoint([0.3, 0.2]) is None


# --- the copter profile ------------------------------------------------------------------


def ardupilot_copter(altitude=2.0) -> Drive:
    """An ArduPilot copter to TAKEOFF: the take-off request at t = 0.5 s."""
    d = Drive(quiet(CopterProfile, takeoff_altitude=altitude))
    copter = M.MAV_TYPE_QUADROTOR
    assert d.step(heartbeat(COPTER_STABILIZE, kind=copter), at=0.0) == [SET_MODE]
    assert d.vehicle.outbox[0][6] == COPTER_GUIDED
    assert d.step(ack(SET_MODE), at=0.25) == [ARM]
    assert d.step(ack(ARM), at=0.5) == [TAKEOFF] and d.phase == Phase.TAKEOFF
    assert d.vehicle.outbox[0][-1] == altitude  # param7: the altitude [m]
    return d


def test_ardupilot_copter_takes_off_before_any_setpoint():
    d = ardupilot_copter()
    assert d.setpoint([0.5, 0.0, 0.0, 0.0]) is None
    assert d.step(ack(TAKEOFF), local_position(-1.0), at=0.75) == []
    assert d.phase == Phase.TAKEOFF  # accepted, not yet at 95 % of 2 m
    assert d.step(local_position(-1.875), at=1.0) == [] and d.phase == Phase.TAKEOFF
    d.step(local_position(-1.9), at=1.25)
    assert d.phase == Phase.ACTIVE
    _, _, _, _, frame, _, _, _, _, vx, vy, vz, *_, yaw_rate = d.setpoint([0.5, 0.25, 1.0, 0.5])
    assert frame == M.MAV_FRAME_LOCAL_NED
    assert (vx, vy, vz, yaw_rate) == (0.5, -0.25, -1.0, -0.5)  # world (x N, y W, z up) -> NED


def test_an_unaccepted_takeoff_is_resent_and_altitude_alone_does_not_end_it():
    d = ardupilot_copter()
    assert d.step(local_position(-2.0), at=1.0) == []
    assert d.phase == Phase.TAKEOFF
    assert d.step(local_position(-2.0), at=1.5) == [TAKEOFF]


def test_landing_from_takeoff_or_active_then_landed_when_disarmed():
    for active in (False, True):
        d = ardupilot_copter()
        if active:
            d.step(ack(TAKEOFF), local_position(-2.0), at=0.75)
            assert d.phase == Phase.ACTIVE
        assert d.step(at=1.0, land=True) == [SET_MODE] and d.phase == Phase.LANDING
        assert d.vehicle.outbox[0][6] == COPTER_LAND
        copter = M.MAV_TYPE_QUADROTOR
        d.step(heartbeat(COPTER_LAND, armed=True, kind=copter), at=1.25, land=True)
        assert d.phase == Phase.LANDING and d.status("mode_ok") == 1.0
        assert d.step(at=2.5, land=True) == []  # in LAND: nothing more to ask
        d.step(heartbeat(COPTER_LAND, armed=False, kind=copter), at=2.75, land=True)
        assert d.phase == Phase.LANDED


def test_a_copter_disarmed_while_the_link_was_lost_in_landing_is_landed():
    d = ardupilot_copter()
    d.step(at=1.0, land=True)
    assert d.phase == Phase.LANDING
    d.step(at=5.0, land=True)
    assert d.phase == Phase.LINK_LOST and d.vehicle.lost_from == Phase.LANDING
    d.step(heartbeat(COPTER_LAND, kind=M.MAV_TYPE_QUADROTOR), at=6.0, land=True)
    assert d.phase == Phase.LANDED


def test_px4_prestreams_before_offboard_then_goes_active_after_arming():
    d = Drive(quiet(CopterProfile, autopilot="px4", prestream_time=1.0))
    quad = M.MAV_TYPE_QUADROTOR
    assert d.step(heartbeat(PX4_POSCTL, kind=quad), at=0.0) == [] and d.phase == Phase.SET_MODE
    stop = d.setpoint([0.5, 0.0, 0.0, 0.0])  # the stop setpoint, not the command
    assert stop[0] == "set_position_target_local_ned" and stop[9:12] == (0.0, 0.0, 0.0)
    assert d.step(heartbeat(PX4_POSCTL, kind=quad), at=0.75) == []
    assert d.step(heartbeat(PX4_POSCTL, kind=quad), at=1.0) == [SET_MODE]
    assert d.vehicle.outbox[0][5:8] == (1.0, 6.0, 0.0)  # PX4: main mode 6, sub 0
    assert d.step(ack(SET_MODE), at=1.25) == [ARM] and d.phase == Phase.ARM
    assert d.setpoint([0.5, 0.0, 0.0, 0.0])[9] == 0.0  # still the stop setpoint
    d.step(ack(ARM), heartbeat(PX4_OFFBOARD, armed=True, kind=quad), at=1.5)
    assert d.phase == Phase.ACTIVE and d.setpoint([0.5, 0.0, 0.0, 0.0])[9] == 0.5
    d.step(at=2.0, land=True)
    assert d.phase == Phase.LANDING
    assert d.vehicle.outbox[0][5:8] == (1.0, 4.0, 6.0)  # AUTO.LAND
    d.step(heartbeat(PX4_LAND, armed=True, kind=quad), at=2.25, land=True)
    assert d.status("mode_ok") == 1.0


def test_ardupilot_copters_do_not_prestream():
    profile = CopterProfile(prestream_time=1.0)
    assert profile.prestream_time == 0.0
    d = Drive(profile)
    d.step(heartbeat(COPTER_STABILIZE, kind=M.MAV_TYPE_QUADROTOR), at=0.0)
    assert d.phase == Phase.SET_MODE and d.setpoint(np.zeros(4)) is None


def test_attitude_setpoint_quaternion_yaw_rate_and_thrust_level():
    d = Drive(quiet(CopterProfile, autopilot="px4", control="attitude", max_thrust=20.0))
    d.vehicle.phase = Phase.ACTIVE
    d.vehicle.telemetry[TELEMETRY_INDEX["yaw"]] = 0.5  # NED yaw: kept in the quaternion
    name, stamp, _, _, mask, q, _, _, yaw_rate, level = d.setpoint([0.0, 0.0, 0.25, 10.0], at=1.5)
    assert (name, stamp, mask) == ("set_attitude_target", 1500, 0b11)  # roll, pitch rates ignored
    np.testing.assert_allclose(q, [np.cos(0.25), 0.0, 0.0, np.sin(0.25)])
    assert (yaw_rate, level) == (-0.25, 0.5)
    assert d.setpoint([0.0, 0.0, 0.0, 50.0])[-1] == 1.0  # clipped to full throttle
    assert d.machine.profile.input_name == "attitude"


# --- command faults, brake, heartbeat ----------------------------------------------------


def test_command_fault_classification():
    assert command_fault([0.3, -0.2]) == CommandFault.NONE
    assert command_fault([FLOAT32_MAX, -FLOAT32_MAX]) == CommandFault.NONE
    for bad in (np.nan, np.inf, -np.inf, 1e39):  # 1e39: finite, but no float32 holds it
        assert command_fault([0.0, bad]) == CommandFault.NOT_FINITE
    assert command_fault(None, ok=False) == CommandFault.NOT_OK
    assert command_fault([np.nan], ok=False) == CommandFault.NOT_OK


def test_a_fault_brakes_for_the_brake_time_then_the_stream_stops():
    d = active_rover()
    d.step(heartbeat(ROVER_GUIDED, armed=True), at=1.0, fault=CommandFault.NOT_FINITE)
    assert d.vehicle.fault_since == 1.0 and d.status("command_fault") == CommandFault.NOT_FINITE
    brake = d.setpoint(None, CommandFault.NOT_FINITE, at=1.0 + BRAKE_TIME / 2)
    assert brake[0] == "set_position_target_local_ned" and brake[9:12] == (0.0, 0.0, 0.0)
    assert brake[-1] == 0.0  # no yaw rate either
    d.step(at=1.25, fault=CommandFault.NOT_OK)  # still a fault: its start is kept
    assert d.vehicle.fault_since == 1.0 and d.vehicle.command_fault == CommandFault.NOT_OK
    assert d.setpoint(None, CommandFault.NOT_OK, at=1.0 + BRAKE_TIME) is None
    assert d.setpoint(None, CommandFault.NOT_OK, at=3.0) is None
    d.step(at=3.0)  # healthy again: the command streams
    assert d.vehicle.fault_since == np.inf and d.setpoint([0.3, 0.2])[9] == 0.3


def test_no_brake_outside_active_and_none_under_attitude_control():
    d = Drive(quiet(RoverProfile))
    d.step(heartbeat(ROVER_HOLD), at=0.0, fault=CommandFault.NOT_OK)
    assert d.setpoint(None, CommandFault.NOT_OK, at=0.0) is None
    d = Drive(quiet(CopterProfile, autopilot="px4", control="attitude", max_thrust=20.0))
    d.vehicle.phase = Phase.ACTIVE
    d.step(heartbeat(PX4_OFFBOARD, armed=True), at=0.0, fault=CommandFault.NOT_FINITE)
    assert d.setpoint(None, CommandFault.NOT_FINITE, at=0.0) is None  # zero thrust: never


def test_the_heartbeat_only_while_healthy():
    assert BridgeMachine.heartbeat(CommandFault.NONE) == HEARTBEAT
    assert HEARTBEAT[1] == M.MAV_TYPE_GCS
    assert BridgeMachine.heartbeat(CommandFault.NOT_FINITE) is None
    assert BridgeMachine.heartbeat(CommandFault.NOT_OK) is None


# --- received data -----------------------------------------------------------------------


def test_statustext_is_returned_and_the_last_ones_kept():
    d = Drive(quiet(RoverProfile))
    texts = [Message("STATUSTEXT", severity=k % 7, text=f"message {k}\x00\x00") for k in range(25)]
    d.step(*texts[:3], at=0.0)
    assert d.texts == [(0, "message 0"), (1, "message 1"), (2, "message 2")]
    d.step(*texts[3:], at=0.25)
    assert len(d.texts) == 22 and len(d.vehicle.statustext) == STATUSTEXT_KEPT == 20
    assert d.vehicle.statustext[0] == (5, "message 5") and d.vehicle.statustext[-1][1] == (
        "message 24"
    )


def test_named_values_are_the_motor_output():
    d = Drive(MotorProfile())
    assert d.machine.profile.output(d.vehicle).tolist() == [0.0]
    d.step(Message("NAMED_VALUE_FLOAT", name="omega\x00", value=12.5), at=0.0)
    assert d.machine.profile.output(d.vehicle).tolist() == [12.5]


def test_motor_has_no_mode_to_set_and_scales_the_voltage():
    d = Drive(MotorProfile(u_max=10.0))
    assert d.step(heartbeat(0), at=0.0) == [ARM] and d.phase == Phase.ARM  # no mode
    d.step(ack(ARM), at=0.25)
    assert d.phase == Phase.ACTIVE and d.status("mode_ok") == 1.0
    name, stamp, group, *target, controls = d.setpoint([-20.0], at=0.5)
    assert (name, stamp, group, target) == ("set_actuator_control_target", 500_000, 0, [1, 1])
    assert controls == [-1.0] + [0.0] * 7  # clipped to full scale


def test_rover_and_copter_outputs_are_in_our_world_frame():
    rover = Drive(RoverProfile())
    assert rover.machine.profile.output(rover.vehicle).tolist() == [0.0, 0.0, 0.0]  # no NaN
    rover.step(
        local_position(0.0), Message("ATTITUDE", **dict.fromkeys(ATTITUDE_FIELDS, 0.25)), at=0
    )
    rover.vehicle.telemetry[TELEMETRY_INDEX["east"]] = 2.0
    assert rover.machine.profile.output(rover.vehicle).tolist() == [0.0, -2.0, -0.25]
    copter = Drive(CopterProfile())
    copter.step(
        Message("ATTITUDE", **dict.fromkeys(ATTITUDE_FIELDS, 0.25)), local_position(-3.0), at=0
    )
    state = copter.machine.profile.output(copter.vehicle)
    assert state.tolist() == [0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 0.25, -0.25, -0.25]


def test_link_status_depends_on_the_state_only():
    d = Drive(quiet(RoverProfile))
    before = d.machine.link_status(d.vehicle, signing=True)
    assert before[STATUS["connected"]] == 0.0 and before[STATUS["heartbeat_age_s"]] == 1e9
    assert before[STATUS["signing"]] == 1.0
    d.step(heartbeat(ROVER_HOLD), at=10.0)
    d.step(at=12.5)
    d.vehicle.rejected_frames, d.vehicle.messages_lost = 3, 7  # what the bridge copies
    status = dict(zip(LINK_STATUS_FIELDS, d.machine.link_status(d.vehicle), strict=True))
    assert status["heartbeat_age_s"] == 2.5 and status["connected"] == 1.0
    assert (status["rejected_frames"], status["messages_lost"], status["signing"]) == (3, 7, 0)
    assert status["phase"] == Phase.SET_MODE and status["armed"] == 0.0


# --- safe stop and configuration --------------------------------------------------------


class FakeAutopilot:
    """A link to a scripted autopilot on a fake clock (no socket, no sleeping):
    ``answer(sent, now)`` returns what it sends back for each message it receives
    (a lost one: nothing); ``later(now)`` what it sends by itself then."""

    def __init__(self, answer, later=lambda now: []):
        self.now, self.sent, self.inbox, self.closed = 0.0, [], [], False
        self.answer, self.later = answer, later

    def clock(self):
        return self.now

    def sleep(self, seconds):
        self.now += seconds

    def send(self, name, *fields):
        assert not self.closed
        self.sent.append((self.now, name, *fields))
        self.inbox += self.answer((name, *fields), self.now)

    def poll(self):
        messages, self.inbox = self.inbox + self.later(self.now), []
        return messages

    def close(self):
        self.closed = True

    def stop(self, profile, **options):
        return safe_stop(self, profile, clock=self.clock, sleep=self.sleep, **options)


def commands_sent(link):
    return [m[1:] for m in link.sent if m[1] == "command_long"]


def test_the_safe_stop_is_confirmed_by_the_ack_and_a_disarmed_heartbeat():
    state = {"armed": True}

    def rover(message, now):
        if message[0] == "command_long" and message[3] == ARM and message[5] == 0:
            state["armed"] = False
            return [ack(ARM)]
        return []

    link = FakeAutopilot(rover, later=lambda now: [heartbeat(15, state["armed"])])
    result = link.stop(RoverProfile())
    assert result.confirmed and result.acknowledged and result.sends == 1
    assert (result.armed_at_end, result.mode_at_end) == (False, 15) and link.closed
    zero, disarm = [m for m in link.sent if m[1] != "heartbeat"]
    assert zero[1] == "set_position_target_local_ned" and not any(zero[10:13])
    assert disarm[1:] == ("command_long", 1, 1, ARM, 0, *[0.0] * 7)


def test_a_lost_stop_is_sent_again_every_second_until_acknowledged():
    received = []

    def lossy(message, now):
        if message[0] != "command_long":
            return []
        received.append(now)
        return [ack(ARM)] if len(received) == 3 else []  # the first two are lost

    link = FakeAutopilot(lossy, later=lambda now: [heartbeat(15, len(received) < 3)])
    result = link.stop(MotorProfile())
    assert result.confirmed and result.sends == 3
    assert np.diff(received) == pytest.approx([REQUEST_PERIOD] * 2, abs=0.011)


def test_an_unanswered_stop_is_not_confirmed_and_says_why():
    link = FakeAutopilot(lambda message, now: [])
    result = link.stop(RoverProfile())
    assert not result.confirmed and result.armed_at_end is None and link.closed
    assert result.reason == f"no COMMAND_ACK accepting the stop within {STOP_TIMEOUT:g} s"
    assert result.elapsed_s == pytest.approx(STOP_TIMEOUT, abs=0.02)
    assert result.sends == pytest.approx(STOP_TIMEOUT / REQUEST_PERIOD, abs=1)
    beats = [m[0] for m in link.sent if m[1] == "heartbeat"]  # the GCS failsafe stays off
    assert len(beats) == pytest.approx(STOP_TIMEOUT, abs=1) and max(np.diff(beats)) < 1.01
    armed = FakeAutopilot(
        lambda m, now: [ack(ARM)] if m[0] == "command_long" else [],
        later=lambda now: [heartbeat(15, True)],
    ).stop(RoverProfile(), timeout=3.0)
    assert not armed.confirmed and armed.acknowledged and "armed=True mode=15" in armed.reason


def test_a_copter_stop_is_land_then_the_autopilots_disarm_never_ours():
    for autopilot in ("ardupilot", "px4"):
        profile = vehicle_profile("copter", autopilot)
        state = {"mode": profile.guided_mode, "landing_since": None}

        def copter(message, now, state=state, profile=profile):
            if message[0] == "command_long" and message[3] == SET_MODE:
                if state["landing_since"] is None:  # LAND again while landing: no change
                    state["mode"], state["landing_since"] = profile.land_mode, now
                return [ack(SET_MODE)]
            return []

        def beat(now, state=state):
            since = state["landing_since"]
            return [heartbeat(state["mode"], since is None or now - since < 6.0)]

        vehicle = VehicleState()
        vehicle.telemetry[TELEMETRY_INDEX["down"]] = -2.0  # 2 m up: 4 s more to land
        link = FakeAutopilot(copter, later=beat)
        result = link.stop(profile, vehicle=vehicle)
        assert result.confirmed and result.mode_at_end == profile.land_mode
        assert result.elapsed_s == pytest.approx(6.0, abs=0.02)
        assert profile.stop_timeout(vehicle) == STOP_TIMEOUT + 2.0 / 0.5
        assert all(m[3] == SET_MODE for m in commands_sent(link))  # never a disarm


def test_left_to_the_autopilot_sends_nothing_and_says_so():
    vehicle = VehicleState(phase=Phase.OVERRIDDEN, armed=True, mode=6)
    result = left_to_autopilot(vehicle)
    assert result.left_to_autopilot and not result.confirmed and result.sends == 0
    assert result.armed_at_end and "left to the autopilot" in result.reason
    rebooted = left_to_autopilot(VehicleState(phase=Phase.OVERRIDDEN, armed=False, mode=4))
    assert "disarmed in mode 4 by it, its pilot or a reboot" in rebooted.reason


def test_configuration_errors_name_the_parameter():
    with pytest.raises(ValueError, match="unknown control 'rate'; valid: velocity, attitude"):
        CopterProfile(control="rate")
    with pytest.raises(ValueError, match="unknown autopilot 'px5'; valid: ardupilot, px4"):
        CopterProfile(autopilot="px5")
    with pytest.raises(ValueError, match="unknown autopilot 'px4'; valid: ardupilot"):
        RoverProfile(autopilot="px4")
    with pytest.raises(ValueError, match="max_thrust"):
        CopterProfile(control="attitude")
    with pytest.raises(ValueError, match="takeoff_altitude must be finite and > 0"):
        CopterProfile(takeoff_altitude=0.0)
    with pytest.raises(ValueError, match="unknown MAVLink message 'POSE'"):
        RoverProfile(message_rates={"POSE": 10.0})
    with pytest.raises(ValueError, match=r"message_rates\['ATTITUDE'\] must be"):
        RoverProfile(message_rates={"ATTITUDE": -1.0})
    with pytest.raises(TypeError, match="message_rates must be a mapping"):
        RoverProfile(message_rates=[("ATTITUDE", 1.0)])
    with pytest.raises(ValueError, match="u_max must be"):
        MotorProfile(u_max=0.0)
    with pytest.raises(TypeError, match="profile must be a Profile"):
        BridgeMachine("rover")
    with pytest.raises(ValueError, match="target must be"):
        BridgeMachine(RoverProfile(), target=(1, 300))
    with pytest.raises(ValueError, match="link_loss_heartbeats must be"):
        BridgeMachine(RoverProfile(), link_loss_heartbeats=0)
    with pytest.raises(ValueError, match="unknown vehicle 'blimp'; valid: rover, copter, motor"):
        vehicle_profile("blimp")
    assert set(PROFILES) == {"rover", "copter", "motor"}


def test_profiles_are_immutable_configuration():
    profile = RoverProfile()
    with pytest.raises(AttributeError):
        profile.autopilot = "px4"
    with pytest.raises(TypeError):
        profile.message_rates["ODOMETRY"] = 10.0
    rates = {"ATTITUDE": 10.0}
    copy = RoverProfile(message_rates=rates)
    rates["ODOMETRY"] = 5.0  # the caller's dict is not the profile's
    assert dict(copy.message_rates) == {"ATTITUDE": 10.0}


# --- found by an independent check ------------------------------------------------------


def test_a_companion_heartbeat_is_not_the_autopilots():
    d = active_rover()
    companion = heartbeat(
        ROVER_HOLD,
        component=191,
        kind=M.MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot=M.MAV_AUTOPILOT_INVALID,
    )
    d.step(companion, at=1.0)
    assert d.phase == Phase.ACTIVE and d.vehicle.mode == ROVER_GUIDED
    d.step(heartbeat(ROVER_HOLD, armed=True, component=2), at=1.25)  # another component
    assert d.phase == Phase.ACTIVE


def test_a_disarm_by_someone_else_in_active_is_a_take_over():
    d = active_rover()  # ACTIVE since 0.5 s
    d.step(heartbeat(ROVER_GUIDED, armed=False), at=0.75)  # older than our arming: ignored
    assert d.phase == Phase.ACTIVE
    d.step(heartbeat(ROVER_GUIDED, armed=False), at=2.0)  # the pilot disarmed it
    assert d.phase == Phase.OVERRIDDEN and d.setpoint([0.3, 0.2]) is None
    d.step(heartbeat(ROVER_GUIDED, armed=True), at=3.0)  # re-armed: still not ours
    assert d.phase == Phase.OVERRIDDEN and d.setpoint([0.3, 0.2]) is None


def test_a_take_over_during_a_link_loss_sends_no_setpoint_on_recovery():
    for policy in LINK_RECOVERY:
        d = Drive(quiet(RoverProfile), on_link_recovery=policy)
        d.step(heartbeat(ROVER_HOLD), at=0.0)
        d.step(ack(SET_MODE), heartbeat(ROVER_GUIDED), at=0.25)
        d.step(ack(ARM), heartbeat(ROVER_GUIDED, armed=True), at=0.5)
        d.step(at=5.0)
        assert d.phase == Phase.LINK_LOST
        d.step(heartbeat(ROVER_HOLD, armed=True), at=6.0)  # its failsafe took it meanwhile
        assert d.phase == Phase.OVERRIDDEN and d.setpoint([0.3, 0.2]) is None


def test_a_link_lost_in_take_off_comes_back_to_the_take_off_under_way():
    d = ardupilot_copter()
    d.step(ack(TAKEOFF), local_position(-1.0), at=0.75)
    d.step(at=5.0)
    assert d.phase == Phase.LINK_LOST
    copter = M.MAV_TYPE_QUADROTOR
    assert d.step(heartbeat(COPTER_GUIDED, armed=True, kind=copter), at=6.0) == []
    assert d.phase == Phase.TAKEOFF  # no second NAV_TAKEOFF (an airborne copter refuses it)
    d.step(heartbeat(COPTER_GUIDED, armed=True, kind=copter), local_position(-1.95), at=6.25)
    assert d.phase == Phase.ACTIVE


def test_a_stale_ack_and_an_old_heartbeat_do_not_confirm_a_stop():
    """The arming's ACK (the same command id) and a heartbeat from before the stop arrive
    first; the board disarms only at the second send: confirmed after that, not before."""
    state = {"armed": True, "disarms": 0}

    def slow(message, now):
        if message[0] != "command_long" or message[3] != ARM:
            return []
        state["disarms"] += 1
        if state["disarms"] >= 2:
            state["armed"] = False
            return [ack(ARM)]
        return []

    link = FakeAutopilot(slow, later=lambda now: [heartbeat(ROVER_GUIDED, state["armed"])])
    link.inbox = [heartbeat(ROVER_GUIDED, False), ack(ARM)]  # stale: before the stop
    result = link.stop(RoverProfile())
    assert result.confirmed and result.sends == 2 and not state["armed"]
    never = FakeAutopilot(lambda m, now: [], later=lambda now: [heartbeat(ROVER_GUIDED, True)])
    never.inbox = [ack(ARM)]
    result = never.stop(RoverProfile(), timeout=3.0)
    assert not result.confirmed and result.armed_at_end and result.sends == 3
