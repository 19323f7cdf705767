"""The simulated boards' autopilot behaviours, on a synthetic clock: a board and a GCS link
on loopback UDP, the board stepped with explicit times (``Board.step(now=...)``), so a
minute of flight takes no minute and no assertion reads the wall clock. Loopback
``sendto`` queues the datagram before it returns; the ``select`` calls only wait for
what the board's writer thread sends, each for at most ``HANG_GUARD`` (a wait that only
a bug exhausts; on a busy machine the writer thread may lag, never by seconds). Ports
come from the OS; not paced in real time, so not marked ``realtime``, but sockets and
threads: the module's timeout turns a hang into a failure."""

import select
import time
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega

from modelfirst.diagrams.cli import main
from modelfirst.hw import simboard
from modelfirst.hw.link import free_udp_port
from modelfirst.hw.protocol import (
    COPTER_GUIDED,
    COPTER_LAND,
    COPTER_RTL,
    PX4_LOITER,
    PX4_OFFBOARD,
    PX4_RTL,
    ROVER_GUIDED,
    ROVER_HOLD,
    ROVER_RTL,
    M,
    px4_mode,
    set_mode_params,
    velocity_setpoint,
    world_to_ned,
)
from modelfirst.hw.simboard import CopterBoard, RoverBoard

ARM, SET_MODE, TAKEOFF = (
    M.MAV_CMD_COMPONENT_ARM_DISARM,
    M.MAV_CMD_DO_SET_MODE,
    M.MAV_CMD_NAV_TAKEOFF,
)
pytestmark = pytest.mark.timeout(120)
HANG_GUARD = 10.0  # [s] the longest wait for a datagram from the board's writer thread
GUIDED_STOP = "target not received last 3secs, stopping"
GCS_LOST = "GCS failsafe: no heartbeat from the GCS"


class Rig:
    """A board and a GCS on loopback UDP; the board's clock is ``t`` [s] from its first
    boot, advanced in ticks of ``DT``. While ``heartbeat`` is set the GCS sends a
    heartbeat every second, and ``setpoint`` (fields of a ``<name>_send``) every 0.1 s."""

    DT = 0.02

    def __init__(self, board_class, **options):
        port = free_udp_port()
        self.board = board_class(f"udpin:127.0.0.1:{port}", **options)
        self.gcs = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=255, dialect="ardupilotmega"
        )
        self.origin, self.ticks = self.board.boot_time, 0
        self.received = []
        self.heartbeat, self.setpoint = True, None
        self.send_heartbeat()  # the board learns where the GCS is
        self.step()

    @property
    def t(self) -> float:
        return self.ticks * self.DT

    @property
    def now(self) -> float:
        return self.origin + self.t

    def close(self):
        self.board.stop()
        self.gcs.close()

    def send(self, name, *fields):
        getattr(self.gcs.mav, f"{name}_send")(*fields)
        readable = select.select([self.board.link.connection.port], [], [], HANG_GUARD)[0]
        assert readable, f"{name} did not reach the board's socket"

    def send_heartbeat(self):
        self.send("heartbeat", M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def step(self):
        self.board.step(now=self.now)
        self.drain()

    def drain(self):
        while (message := self.gcs.recv_msg()) is not None:
            self.received.append(message)

    def advance(self, duration) -> np.ndarray:
        """Step ``duration`` [s]; the board's state after each tick. Synced every second:
        the board's send queue stays shorter than what the GCS socket's buffer holds."""
        states = []
        for _ in range(round(duration / self.DT)):
            self.ticks += 1
            if self.heartbeat and self.ticks % 50 == 0:
                self.send_heartbeat()
            if self.setpoint is not None and self.ticks % 5 == 0:
                self.send(*self.setpoint)
            self.step()
            states.append(self.board.state.copy())
            if self.ticks % 50 == 0:
                self.sync()
        return np.array(states)

    def stream(self, setpoint):
        """Start streaming ``setpoint`` now (None: stop)."""
        self.setpoint = setpoint
        if setpoint is not None:
            self.send(*setpoint)
            self.step()

    def wait_for(self, kind, since=0, timeout=HANG_GUARD, **fields):
        """The first ``kind`` message at index ``since`` or later with these field values
        (None if none comes within ``timeout`` [s] of I/O waiting: only ever awaited for
        a message that must come, so the timeout is a hang guard, not a verdict)."""
        deadline = time.monotonic() + timeout
        while True:
            for message in self.received[since:]:
                if message.get_type() == kind and all(
                    getattr(message, k) == v for k, v in fields.items()
                ):
                    return message
            since = len(self.received)
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not select.select([self.gcs.port], [], [], remaining)[0]:
                return None
            self.drain()

    def command(self, command, *params) -> int:
        """COMMAND_LONG -> the result of its COMMAND_ACK."""
        since = len(self.received)
        params = (*params, *[0.0] * (7 - len(params)))
        self.send("command_long", 1, 1, command, 0, *params)
        self.step()
        ack = self.wait_for("COMMAND_ACK", since, command=command)
        assert ack is not None, f"no COMMAND_ACK for {command}"
        return ack.result

    def sync(self) -> int:
        """Wait until every frame the board has queued is received (its writer thread may
        lag behind a loop that never sleeps; it sends in order, so the answer to a command
        comes after them all); the number of messages received."""
        assert self.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) == (M.MAV_RESULT_UNSUPPORTED)
        return len(self.received)

    def set_mode(self, mode) -> int:
        return self.command(SET_MODE, *set_mode_params(self.board.autopilot, mode))

    def heartbeat_modes(self, since) -> set:
        """The modes of the heartbeats received from ``since`` up to now (synced)."""
        self.sync()
        return {m.custom_mode for m in self.received[since:] if m.get_type() == "HEARTBEAT"}


@pytest.fixture
def rig():
    made = []

    def make(board_class, **options):
        made.append(Rig(board_class, **options))
        return made[-1]

    yield make
    for r in made:
        r.close()


def rover_setpoint(v, omega):
    """Forward speed [m/s] and yaw rate [rad/s, counter-clockwise] as the rover profile
    sends them (BODY_NED: NED yaw rate is clockwise)."""
    return velocity_setpoint(0, (1, 1), M.MAV_FRAME_BODY_NED, (v, 0.0, 0.0), -omega)


def copter_setpoint(velocity):
    """A world-frame velocity (x north, y west, z up) [m/s] in LOCAL_NED."""
    return velocity_setpoint(0, (1, 1), M.MAV_FRAME_LOCAL_NED, world_to_ned(velocity), 0.0)


def driving_rover(rig, **options):
    r = rig(RoverBoard, **options)
    assert r.set_mode(ROVER_GUIDED) == M.MAV_RESULT_ACCEPTED
    assert r.command(ARM, 1) == M.MAV_RESULT_ACCEPTED
    return r


def flying_copter(rig, altitude=2.0, **options):
    """An ArduPilot copter in GUIDED that has taken off to ``altitude`` [m]."""
    r = rig(CopterBoard, **options)
    assert r.set_mode(COPTER_GUIDED) == M.MAV_RESULT_ACCEPTED
    assert r.command(ARM, 1) == M.MAV_RESULT_ACCEPTED
    assert r.command(TAKEOFF, *[0.0] * 6, altitude) == M.MAV_RESULT_ACCEPTED
    r.advance(5.0)
    assert r.board.state[2] == pytest.approx(altitude, abs=0.1)  # velocity loop overshoot
    return r


def test_rtl_mode_numbers_are_the_autopilots():
    assert ROVER_RTL == ardupilotmega.ROVER_MODE_RTL == 11
    assert COPTER_RTL == ardupilotmega.COPTER_MODE_RTL == 6
    _, main_mode, sub_mode = mavutil.px4_map["RTL"]
    assert PX4_RTL == px4_mode(main_mode, sub_mode)
    # The modes the boards already used agree with pymavlink's enums.
    assert (ROVER_HOLD, ROVER_GUIDED) == (
        ardupilotmega.ROVER_MODE_HOLD,
        ardupilotmega.ROVER_MODE_GUIDED,
    )
    assert (COPTER_GUIDED, COPTER_LAND) == (
        ardupilotmega.COPTER_MODE_GUIDED,
        ardupilotmega.COPTER_MODE_LAND,
    )


# --- position estimate before arming -------------------------------------------------


@pytest.mark.parametrize(
    ("board", "options", "reason"),
    [
        (RoverBoard, {}, "Arm: Need Position Estimate"),
        (CopterBoard, {}, "Arm: Need Position Estimate"),
        (CopterBoard, {"autopilot": "px4"}, "Preflight Fail: No valid local position estimate"),
    ],
)
def test_arming_is_denied_until_the_position_estimate_also_after_a_reboot(
    rig, board, options, reason
):
    r = rig(board, position_delay=20.0, **options)

    def arm():
        if board is RoverBoard:  # it arms in GUIDED only; a reboot leaves it in HOLD
            assert r.set_mode(ROVER_GUIDED) == M.MAV_RESULT_ACCEPTED
        return r.command(ARM, 1)

    r.advance(1.0)
    assert arm() == M.MAV_RESULT_DENIED and not r.board.armed
    assert r.wait_for("STATUSTEXT", text=reason, severity=M.MAV_SEVERITY_CRITICAL)
    r.sync()
    kinds = {m.get_type() for m in r.received}
    assert "ATTITUDE" in kinds and "SYS_STATUS" in kinds  # the board is up...
    assert not kinds & {"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"}  # ...with no position
    status = [m for m in r.received if m.get_type() == "SYS_STATUS"][-1]
    assert not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
    r.advance(18.9)  # t = 19.9 s: still none
    assert arm() == M.MAV_RESULT_DENIED
    r.advance(0.2)
    since = r.sync()
    assert arm() == M.MAV_RESULT_ACCEPTED and r.board.armed
    r.advance(0.2)
    assert r.wait_for("LOCAL_POSITION_NED", since) and r.wait_for("GLOBAL_POSITION_INT", since)
    # After a reboot the estimate starts again: denied more than 20 s after the first boot.
    rebooted = r.t
    r.board.reboot(downtime=0.5, now=r.now)
    r.advance(1.0)
    boot = r.board.boot_time - r.origin
    assert not r.board.armed and boot == pytest.approx(rebooted + 0.5, abs=r.DT)
    assert arm() == M.MAV_RESULT_DENIED
    r.advance(boot + 19.9 - r.t)
    assert arm() == M.MAV_RESULT_DENIED
    r.advance(0.2)
    assert arm() == M.MAV_RESULT_ACCEPTED


def test_without_a_position_delay_the_position_streams_from_boot(rig):
    r = rig(RoverBoard)
    r.advance(0.5)
    assert r.wait_for("LOCAL_POSITION_NED") and r.wait_for("GLOBAL_POSITION_INT")
    status = r.wait_for("SYS_STATUS")
    assert status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS


# --- the GCS failsafe ------------------------------------------------------------------


@pytest.mark.parametrize(("action", "mode"), [("hold", ROVER_HOLD), ("rtl", ROVER_RTL)])
def test_rover_gcs_failsafe_takes_the_vehicle_for_good(rig, action, mode):
    r = driving_rover(rig, gcs_failsafe=action)
    r.stream(rover_setpoint(0.3, 0.2))
    r.advance(4.0)  # the last heartbeat at t = 4 s
    assert np.hypot(*r.board.state[:2]) > 1.0
    r.heartbeat = False  # the GCS is gone; its companion still streams setpoints
    r.advance(4.9)
    assert r.board.mode == ROVER_GUIDED
    r.advance(0.2)  # more than FS_GCS_TIMEOUT = 5 s since the last heartbeat
    assert r.board.mode == mode and r.board.armed
    assert r.board.statustexts[-2:] == [GCS_LOST, f"GCS failsafe: switching to {action.upper()}"]
    fired = r.board.state.copy()
    since = r.sync()
    r.heartbeat = True  # the GCS comes back, setpoints go on: the autopilot keeps its mode
    r.advance(25.0)
    assert r.wait_for("HEARTBEAT", since, custom_mode=mode)
    assert r.heartbeat_modes(since) == {mode} and r.board.armed
    assert np.all(r.board.applied == 0.0)  # stopped
    if action == "hold":
        np.testing.assert_array_equal(r.board.state, fired)  # where it was
    else:
        assert np.hypot(*r.board.state[:2]) < RoverBoard.rtl_radius  # home, the start
        assert "Reached destination" in r.board.statustexts


def test_rover_gcs_failsafe_none_keeps_guided(rig):
    r = driving_rover(rig, gcs_failsafe="none")
    r.stream(rover_setpoint(0.3, 0.2))
    r.advance(2.0)
    r.heartbeat = False
    since = r.sync()
    start = r.board.state.copy()
    r.advance(10.0)
    assert r.board.mode == ROVER_GUIDED and r.board.armed
    assert r.heartbeat_modes(since) == {ROVER_GUIDED}
    assert np.hypot(*(r.board.state[:2] - start[:2])) > 1.0  # still following the setpoints
    assert GCS_LOST not in r.board.statustexts


def test_copter_gcs_failsafe_rtl_climbs_returns_lands_at_home_and_disarms(rig):
    r = flying_copter(rig, gcs_failsafe="rtl", rtl_altitude=4.0)
    r.stream(copter_setpoint((1.0, 0.0, 0.0)))
    r.advance(3.0)
    r.heartbeat = False  # the GCS dies: no heartbeat, no setpoint
    r.stream(None)
    r.advance(5.1)
    assert r.board.mode == COPTER_RTL
    assert r.board.statustexts[-2:] == [GCS_LOST, "GCS failsafe: switching to RTL"]
    away = np.hypot(*r.board.state[:2])
    since = r.sync()
    flight = r.advance(25.0)
    assert r.wait_for("HEARTBEAT", since, custom_mode=COPTER_RTL)
    assert r.heartbeat_modes(since) == {COPTER_RTL}
    climbed = np.argmax(flight[:, 2] >= 4.0 - 0.02)
    assert climbed > 0 and flight[:, 2].max() < 4.0 + 0.15  # up to RTL altitude...
    assert np.hypot(*flight[climbed, :2]) >= away - 0.01  # ...before it heads home
    assert not r.board.armed and r.board.state[2] == 0.0
    assert np.hypot(*r.board.state[:2]) < 0.05  # landed at home
    assert r.board.statustexts[-1] == "Land complete, disarmed"


def test_copter_gcs_failsafe_land_lands_in_place(rig):
    r = flying_copter(rig)  # ArduPilot's default action: land
    r.stream(copter_setpoint((1.0, 0.0, 0.0)))
    r.advance(3.0)
    r.heartbeat = False
    r.stream(None)
    r.advance(5.1)
    assert r.board.mode == COPTER_LAND
    assert r.board.statustexts[-3:] == [GCS_LOST, "GCS failsafe: switching to LAND", "Landing"]
    fired = r.board.state.copy()
    since = r.sync()
    r.advance(8.0)  # 2 m at 0.5 m/s, then 1 s on the ground
    assert r.heartbeat_modes(since) == {COPTER_LAND}
    assert not r.board.armed and r.board.state[2] == 0.0
    # GUID_TIMEOUT braked it 2 s before the failsafe (velocity loop 1.5/s: e^-3 m/s left).
    assert np.hypot(*(r.board.state[:2] - fired[:2])) < 0.05
    assert np.hypot(*fired[:2]) > 2.5  # not at home


def test_copter_gcs_failsafe_none_keeps_guided_and_hovers(rig):
    r = flying_copter(rig, gcs_failsafe="none")
    hover = r.board.state[2]
    r.heartbeat = False
    since = r.sync()
    r.advance(10.0)
    assert r.board.mode == COPTER_GUIDED and r.board.armed
    assert r.heartbeat_modes(since) == {COPTER_GUIDED}
    assert r.board.state[2] == pytest.approx(hover, abs=0.05)  # holding where it was
    assert GCS_LOST not in r.board.statustexts


def offboard_px4(rig, **options):
    """A PX4 copter in OFFBOARD (after 1.5 s of pre-streaming), armed, climbing 1 m/s."""
    r = rig(CopterBoard, autopilot="px4", **options)
    r.stream(copter_setpoint((0.0, 0.0, 0.0)))
    r.advance(1.5)
    assert r.set_mode(PX4_OFFBOARD) == M.MAV_RESULT_ACCEPTED
    assert r.command(ARM, 1) == M.MAV_RESULT_ACCEPTED
    r.stream(copter_setpoint((0.0, 0.0, 1.0)))
    r.advance(2.0)
    return r


def test_px4_data_link_loss_rtl_after_com_dl_loss_t(rig):
    r = offboard_px4(rig, gcs_failsafe="rtl", rtl_altitude=3.0)
    r.stream(copter_setpoint((1.0, 0.0, 0.0)))
    r.advance(1.5)  # the last heartbeat at t = 5 s
    r.heartbeat = False  # setpoints go on (a companion computer)
    r.advance(9.9)
    assert r.board.mode == PX4_OFFBOARD
    r.advance(0.2)  # COM_DL_LOSS_T = 10 s
    assert r.board.mode == PX4_RTL
    since = r.sync()
    r.advance(25.0)
    assert r.wait_for("HEARTBEAT", since, custom_mode=PX4_RTL)
    assert r.heartbeat_modes(since) == {PX4_RTL}
    assert not r.board.armed and r.board.state[2] == 0.0
    assert np.hypot(*r.board.state[:2]) < 0.05


def test_px4_offboard_loss_holds_for_good(rig):
    r = offboard_px4(rig)
    r.stream(None)
    r.advance(0.9)
    assert r.board.mode == PX4_OFFBOARD
    r.advance(0.2)  # COM_OF_LOSS_T = 1 s
    assert r.board.mode == PX4_LOITER
    assert r.board.statustexts[-1] == "Failsafe: offboard signal lost, holding"
    since = r.sync()
    r.stream(copter_setpoint((1.0, 0.0, 0.0)))  # setpoints again: PX4 stays in AUTO.LOITER
    r.advance(5.0)
    assert r.wait_for("HEARTBEAT", since, custom_mode=PX4_LOITER)
    assert r.heartbeat_modes(since) == {PX4_LOITER} and r.board.armed


# --- GUIDED timeouts -------------------------------------------------------------------


def test_rover_guided_timeout_stops_with_the_autopilots_message_and_resumes(rig):
    r = driving_rover(rig)
    r.stream(rover_setpoint(0.3, 0.2))
    r.advance(2.0)  # the last setpoint at t = 2 s
    r.stream(None)
    r.advance(2.9)
    assert r.board.applied == pytest.approx([0.3, 0.2], rel=1e-6)  # float32 on the wire
    assert GUIDED_STOP not in r.board.statustexts
    since = r.sync()
    r.advance(0.2)  # more than 3 s
    assert np.all(r.board.applied == 0.0)
    assert r.board.mode == ROVER_GUIDED and r.board.armed
    text = r.wait_for("STATUSTEXT", since, text=GUIDED_STOP)
    assert text.severity == M.MAV_SEVERITY_WARNING
    still = r.board.state.copy()
    r.advance(5.0)
    np.testing.assert_array_equal(r.board.state, still)  # it holds still...
    assert r.board.statustexts.count(GUIDED_STOP) == 1  # ...and says it once
    r.stream(rover_setpoint(0.2, -0.1))  # until a new setpoint comes
    r.advance(1.0)
    assert r.board.applied == pytest.approx([0.2, -0.1], rel=1e-6)
    assert np.hypot(*(r.board.state[:2] - still[:2])) == pytest.approx(0.2, rel=0.01)


def test_a_blackout_silences_both_ways_while_the_rover_flies_its_last_setpoint(rig):
    r = driving_rover(rig)
    r.stream(rover_setpoint(0.3, 0.0))
    r.advance(1.0)
    since = r.sync()
    r.board.blackout(2.0, now=r.now)
    r.stream(rover_setpoint(0.1, 0.5))  # lost: the board hears nothing
    start = r.board.state.copy()
    for _ in range(95):  # 1.9 s, without the rig's syncs (nothing can answer them)
        r.ticks += 1
        r.step()
    r.drain()
    assert r.received[since:] == []  # and says nothing
    assert r.board.applied == pytest.approx([0.3, 0.0], rel=1e-6)  # still the last target
    assert np.hypot(*(r.board.state[:2] - start[:2])) == pytest.approx(0.3 * 1.9, rel=0.02)
    r.advance(0.5)  # the blackout is over: the stream is heard and heartbeats come back
    assert r.board.applied == pytest.approx([0.1, 0.5], rel=1e-6)
    assert r.wait_for("HEARTBEAT", since) is not None
    with pytest.raises(ValueError, match="blackout duration must be finite and > 0"):
        r.board.blackout(0.0)


def test_copter_guided_timeout_holds_without_a_message(rig):
    r = flying_copter(rig)
    texts = list(r.board.statustexts)
    r.stream(copter_setpoint((1.0, 0.0, 0.0)))
    r.advance(2.0)
    r.stream(None)
    r.advance(6.0)  # GUID_TIMEOUT 3 s, then 3 s of braking at 1.5/s
    assert r.board.mode == COPTER_GUIDED and r.board.armed
    assert np.linalg.norm(r.board.state[3:6]) < 0.02
    assert r.board.statustexts == texts  # ArduPilot Copter says nothing


# --- steering --------------------------------------------------------------------------


def test_car_rover_cannot_turn_standing_still_and_turns_on_its_minimum_radius(rig):
    r = driving_rover(rig, steering="car")
    r.stream(rover_setpoint(0.0, 1.0))
    r.advance(2.0)
    np.testing.assert_array_equal(r.board.state, np.zeros(3))  # no turn at v = 0
    r.stream(rover_setpoint(0.3, 2.0))  # more yaw rate than 30° of steering gives
    path = r.advance(5.0)
    radius = 0.3 / np.tan(np.pi / 6)  # L / tan φ_max
    v = float(np.float32(0.3))  # as the setpoint carries it
    assert r.board.applied == pytest.approx([v, v / radius], rel=1e-12)
    assert path[-1, 2] > 2.5  # most of a half turn, to the left
    # A circle of radius R about (0, R). The law itself is exact (R = v / ω_applied); what
    # is left is RK4's error on the unicycle, h = 5 ms, ω h ≈ 3e-3 rad: about (ω h)^5 R / 120
    # ≈ 1e-15 m a step, 1e-14 m measured over these 1000 steps. 1e-9 m leaves a wide margin
    # and would still catch any other radius (a wrong law is off by millimetres or more).
    np.testing.assert_allclose(np.hypot(path[:, 0], path[:, 1] - radius), radius, atol=1e-9)


def test_car_rover_below_the_limit_and_skid_rover_turning_on_the_spot(rig):
    car = driving_rover(rig, steering="car")
    car.stream(rover_setpoint(0.3, 0.2))  # 0.2 rad/s < 0.3 / 0.52: as commanded
    car.advance(0.2)
    assert car.board.applied == pytest.approx([0.3, 0.2], rel=1e-6)
    skid = driving_rover(rig)
    skid.stream(rover_setpoint(0.0, 1.0))
    skid.advance(2.0)
    np.testing.assert_array_equal(skid.board.state[:2], 0.0)
    assert skid.board.state[2] == pytest.approx(2.0, rel=1e-6)  # 1 rad/s for 2 s


@pytest.mark.parametrize("start", [(2.0, 1.0, 0.0), (-1.5, 0.3, 2.5), (-0.2, 0.37, 1.0)])
@pytest.mark.parametrize("steering", ["skid", "car"])
def test_rover_rtl_reaches_home_from_any_pose(rig, steering, start):
    """From (-0.2, 0.37, 1.0) home lies inside the car's turning circle: it drives on first."""
    r = driving_rover(rig, steering=steering)
    r.board.state = np.array(start)
    assert r.set_mode(ROVER_RTL) == M.MAV_RESULT_ACCEPTED
    r.advance(30.0)
    assert np.hypot(*r.board.state[:2]) < RoverBoard.rtl_radius
    assert np.all(r.board.applied == 0.0) and r.board.armed and r.board.mode == ROVER_RTL


# --- commands take effect once received ------------------------------------------------


def test_a_command_is_executed_when_parsed_and_never_after_stop(rig, monkeypatch):
    r = driving_rover(rig)
    disarm = (1, 1, ARM, 0, 0.0, 0, 0, 0, 0, 0, 0)
    since = r.sync()
    r.send("command_long", *disarm)
    assert r.board.armed  # on the board's socket, not yet read
    r.step()
    assert not r.board.armed
    assert r.wait_for("COMMAND_ACK", since, command=ARM).result == M.MAV_RESULT_ACCEPTED
    assert r.command(ARM, 1) == M.MAV_RESULT_ACCEPTED
    # stop() called while a step reads the link: what that step read is not executed.
    read = r.board.link.poll

    def read_then_stop(*args):
        messages = read(*args)
        r.board.stop()  # flushes what the board had queued and closes its link
        return messages

    since = r.sync()
    monkeypatch.setattr(r.board.link, "poll", read_then_stop)
    r.send("command_long", *disarm)
    r.step()  # the board's frames are all on the wire once stop() has closed its link
    assert r.board.armed and [m for m in r.received[since:] if m.get_type() == "COMMAND_ACK"] == []


# --- the command line ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("flags", "error"),
    [
        (["--steering", "boat"], "unknown steering 'boat'; valid: skid, car"),
        (["--gcs-failsafe", "land"], "unknown gcs_failsafe 'land'; valid: hold, rtl, none"),
        (
            ["--vehicle", "copter", "--gcs-failsafe", "hold"],
            "unknown gcs_failsafe 'hold'; valid: land, rtl, none",
        ),
        (["--position-delay", "-1"], "position_delay must be finite and >= 0; found -1.0"),
        (["--vehicle", "copter", "--rtl-altitude", "0"], "rtl_altitude must be finite and > 0"),
        (["--steering", "car", "--steering-max", "2"], "steering_max must be < π/2 rad"),
        (["--steering", "car", "--wheelbase", "-1"], "wheelbase must be finite and > 0"),
        (["--wheelbase", "0.5"], "--wheelbase needs --steering car; found --steering skid"),
        (
            ["--vehicle", "copter", "--steering", "car"],
            "--steering is a rover option; found --vehicle copter",
        ),
        (["--rtl-altitude", "5"], "--rtl-altitude is a copter option; found --vehicle rover"),
        (
            ["--vehicle", "motor", "--position-delay", "3"],
            "--position-delay is a rover / copter option; found --vehicle motor",
        ),
    ],
)
def test_simboard_cli_rejects_bad_options_in_one_line(capsys, flags, error):
    listen = ["--listen", f"udp:127.0.0.1:{free_udp_port()}", "--duration", "0"]
    assert main(["simboard", *flags, *listen]) == 2
    err = capsys.readouterr().err
    assert error in err and err.count("\n") == 1


def test_simboard_cli_passes_the_options_to_the_board(monkeypatch):
    made = []

    class Recording:
        def __init__(self, url, **options):
            self.options, self.link = options, SimpleNamespace(close=lambda: None)
            made.append(self)

        def serve(self, duration, **timed_faults):
            self.timed = timed_faults

    monkeypatch.setitem(simboard.BOARDS, "rover", Recording)
    monkeypatch.setitem(simboard.BOARDS, "copter", Recording)
    rover = ["--steering", "car", "--wheelbase", "0.4", "--steering-max", "0.5"]
    assert main(["simboard", *rover, "--gcs-failsafe", "rtl", "--position-delay", "40"]) == 0
    copter = ["--vehicle", "copter", "--autopilot", "px4", "--rtl-altitude", "4"]
    assert main(["simboard", *copter, "--gcs-failsafe", "land"]) == 0
    assert main(["simboard"]) == 0  # nothing given: the boards' defaults
    expected = [
        {
            "steering": "car",
            "wheelbase": 0.4,
            "steering_max": 0.5,
            "gcs_failsafe": "rtl",
            "position_delay": 40.0,
        },
        {"autopilot": "px4", "rtl_altitude": 4.0, "gcs_failsafe": "land"},
        {},
    ]
    for board, options in zip(made, expected, strict=True):
        assert {k: board.options[k] for k in options} == options
    assert not {"steering", "gcs_failsafe", "position_delay"} & set(made[2].options)
