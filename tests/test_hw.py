"""The rover bridge against the simulated board on loopback (real-time runs of a few
seconds: the protocol's clocks are wall clocks).

Tests that run in real time (a paced loop against a board on sockets) are marked
``realtime`` and carry a per-test timeout (pytest-timeout; the module's default below
covers the socket tests that are not paced). They assert protocol facts — phases,
messages sent and received, counts, sequence numbers, ticks of the simulated clock —
never a rate or a duration measured on the wall clock, so that they hold on a slow,
busy machine: the simulated time of a paced run never runs ahead of the wall clock
that the board and the bridge's machine use, so "by simulated time t" is a lower bound
on what they have done. Ports come from the OS (``free_udp_port``); every wait on a
socket or on another thread is bounded and fails with an assertion.
"""

import collections
import copy
import itertools
import select
import time
from types import SimpleNamespace

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput
from pymavlink import mavutil

from modelfirst.hw.bridge import CopterBridge, MavlinkBridge, RoverBridge
from modelfirst.hw.link import MavlinkLink, TelemetryLog, free_udp_port, load_signing_key
from modelfirst.hw.machine import INTERVAL_TRIES, LINK_STATUS_FIELDS, CommandFault, Phase
from modelfirst.hw.probe import StepTimer
from modelfirst.hw.protocol import (
    COPTER_GUIDED,
    PX4_LAND,
    PX4_LOITER,
    PX4_OFFBOARD,
    ROVER_GUIDED,
    ROVER_HOLD,
    M,
    custom_mode_from_params,
    euler_to_quaternion,
    px4_mode,
    quaternion_to_euler,
    set_mode_params,
)
from modelfirst.hw.rover import RoverProfile
from modelfirst.hw.session import end_session
from modelfirst.hw.simboard import HOME, CopterBoard, Faults, RoverBoard
from modelfirst.hw.telemetry import TELEMETRY_FIELDS, decode_telemetry

pytestmark = pytest.mark.timeout(60)  # sockets: a hang fails the test, it does not stall
Rig = collections.namedtuple("Rig", "board bridge command simulator log context land ok sends")
TELEMETRY = {name: k for k, name in enumerate(TELEMETRY_FIELDS)}
HANG_GUARD = 10.0  # [s] a bounded wait for another thread or process (only a bug reaches it)


def wait_until(condition, what: str, timeout: float = HANG_GUARD):
    """Poll ``condition()`` until it holds (a wait for another thread, e.g. the board's,
    to catch up); an AssertionError naming ``what`` after ``timeout`` [s] of wall clock
    (a hang guard: it never decides the outcome of a correct program)."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"{what}: not within {timeout} s"
        time.sleep(0.002)


def count_sends(link) -> collections.Counter:
    """What ``link`` is asked to send, by message name, counted synchronously as the
    bridge's publish events (or a session's stop) call :meth:`MavlinkLink.send`."""
    sends = collections.Counter()
    send = link.send

    def counting(name, *fields):
        sends[name] += 1
        return send(name, *fields)

    link.send = counting
    return sends


def received_from_autopilot(tlog, kind=None) -> list:
    """The messages (of ``kind``) that the link received from the autopilot (system 1),
    in order, as its .tlog recorded them when they were parsed."""
    replay = mavutil.mavlink_connection(str(tlog))
    messages = []
    while (message := replay.recv_match(type=kind)) is not None:
        if message.get_srcSystem() == 1:
            messages.append(message)
    return messages


class Command(LeafSystem):
    """A vector that a test can change between runs."""

    def __init__(self, value):
        super().__init__()
        self.value = np.array(value, float)
        self.DeclareVectorOutputPort(
            "command", self.value.size, lambda c, out: out.SetFromVector(self.value)
        )


@pytest.fixture
def rig(tmp_path):
    made = []

    def make(
        *,
        faults=None,
        key=None,
        require=False,
        bridge_key=None,
        board=RoverBoard,
        bridge=RoverBridge,
        command=(0.3, 0.2),
    ):
        port = free_udp_port()
        board = board(
            f"udpin:127.0.0.1:{port}", faults=faults, signing_key=key, require_signing=require
        ).start()
        link = MavlinkLink(
            f"udpout:127.0.0.1:{port}", signing_key=bridge_key, log=tmp_path / "session.tlog"
        )
        sends = count_sends(link)
        builder = DiagramBuilder()
        bridge = builder.AddSystem(bridge(link))
        command = builder.AddSystem(Command(command))
        builder.Connect(command.get_output_port(), bridge.get_input_port(0))
        land = None
        if bridge.HasInputPort("land"):
            land = builder.AddSystem(Command([0.0]))
            builder.Connect(land.get_output_port(), bridge.GetInputPort("land"))
        ok = builder.AddSystem(Command([1.0]))
        builder.Connect(ok.get_output_port(), bridge.GetInputPort("controller_ok"))
        status = LogVectorOutput(bridge.GetOutputPort("link_status"), builder, 0.25)
        diagram = builder.Build()
        context = diagram.CreateDefaultContext()
        simulator = Simulator(diagram, context)
        simulator.set_target_realtime_rate(1.0)
        made.append((board, link))
        return Rig(
            board,
            bridge,
            command,
            simulator,
            lambda: status.FindLog(context).data().T,
            context,
            land,
            ok,
            sends,
        )

    yield make
    for board, link in made:
        board.stop()
        link.close()


def tlog_of(r):
    return r.bridge.link.log.path


def phase(log):
    return Phase(int(log()[-1, 7]))


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_handshake_mode_arming_and_setpoint_tracking(rig):
    r = rig()
    r.simulator.AdvanceTo(3.0)
    assert phase(r.log) == Phase.ACTIVE
    assert r.board.mode == ROVER_GUIDED and r.board.armed
    assert r.board.setpoints > 10
    pose = r.bridge.GetOutputPort("pose").Eval(r.bridge.GetMyContextFromRoot(r.context))
    # The pose is the last position and attitude received (x north, y west, θ = −yaw),
    # float32 as they travelled; the board moved on since (by how much is a matter of
    # scheduling, not of the protocol).
    position = received_from_autopilot(tlog_of(r), "LOCAL_POSITION_NED")[-1]
    attitude = received_from_autopilot(tlog_of(r), "ATTITUDE")[-1]
    np.testing.assert_array_equal(pose, [position.x, -position.y, -attitude.yaw])
    assert pose[0] > 0.05 and r.board.state[0] >= pose[0]  # it drove forward
    # The idle rehearsal (what a paced loop calls between ticks) sends and changes nothing.
    bridge_context = r.bridge.GetMyContextFromRoot(r.context)
    seq, before = r.bridge.link.mav.seq, copy.deepcopy(r.bridge.vehicle_state(bridge_context))
    for _ in range(50):
        r.bridge.idle(bridge_context)
    after = r.bridge.vehicle_state(bridge_context)
    assert r.bridge.link.mav.seq == seq
    assert (after.phase, after.last_heartbeat, after.last_request) == (
        before.phase,
        before.last_heartbeat,
        before.last_request,
    )


def test_idle_rehearsal_evaluates_the_upstream_no_more_often():
    """The rehearsal reads the command input between ticks: an expensive controller
    upstream must not run more often, nor at other times, than without it."""

    class Recording(LeafSystem):
        def __init__(self, times):
            super().__init__()
            self.DeclareVectorOutputPort("command", 2, self.calc)
            self.times = times

        def calc(self, context, out):
            self.times.append(context.get_time())
            out.SetFromVector([0.1, 0.2])

    runs = []
    for rehearse in (False, True):
        times = []
        builder = DiagramBuilder()
        link = MavlinkLink(f"udpout:127.0.0.1:{free_udp_port()}")
        bridge = builder.AddSystem(RoverBridge(link))
        source = builder.AddSystem(Recording(times))
        builder.Connect(source.get_output_port(), bridge.GetInputPort("command"))
        diagram = builder.Build()
        context = diagram.CreateDefaultContext()
        simulator = Simulator(diagram, context)
        bridge_context = bridge.GetMyContextFromRoot(context)
        for k in range(1, 51):
            simulator.AdvanceTo(0.01 * k)
            for _ in range(20 if rehearse else 0):
                bridge.idle(bridge_context)
        link.close()
        runs.append(times)
    assert len(runs[0]) >= 50 and runs[1] == runs[0]


def test_frames_are_byte_identical_to_pymavlink_signed_or_not():
    rng = np.random.default_rng(11)
    link = MavlinkLink(f"udpout:127.0.0.1:{free_udp_port()}")
    mav = link.mav

    def draws():
        f = lambda: float(np.float32(rng.normal(0.0, 10.0)))  # noqa: E731
        u8 = lambda: int(rng.integers(0, 256))  # noqa: E731
        yield "heartbeat", (u8(), u8(), u8(), int(rng.integers(0, 2**32)), u8())  # default 6th
        yield (
            "command_long",
            (u8(), u8(), int(rng.integers(0, 2**16)), u8(), *[f() for _ in range(7)]),
        )
        yield (
            "set_attitude_target",
            (
                int(rng.integers(0, 2**32)),
                u8(),
                u8(),
                u8(),
                [f() for _ in range(4)],
                f(),
                f(),
                f(),
                f(),
            ),
        )
        yield (
            "set_position_target_local_ned",
            (int(rng.integers(0, 2**32)), u8(), u8(), 1, 3527, *[f() for _ in range(11)]),
        )
        yield (
            "statustext",
            (u8(), bytes(rng.integers(65, 91, int(rng.integers(1, 51))).astype(np.uint8))),
        )
        yield "command_ack", (0, 0)  # an all-zero payload: MAVLink 2 keeps one byte
        yield (
            "servo_output_raw",
            (int(rng.integers(0, 2**32)), u8(), *[int(rng.integers(0, 2**16)) for _ in range(8)]),
        )

    compared = 0
    for key in (None, bytes(rng.integers(0, 256, 32).astype(np.uint8))):
        if key is not None:
            link.connection.setup_signing(key, sign_outgoing=True)
        for _ in range(20):
            for name, fields in draws():
                mav.seq = int(rng.integers(0, 256))
                ours = link.encode(name, *fields)
                theirs = getattr(mav, f"{name}_encode")(*fields).pack(mav)  # advances the stamp
                assert ours == theirs, name
                compared += 1
    assert compared == 2 * 20 * 7
    link.close()


def test_send_hands_frames_over_in_order_and_close_sends_them_all(tmp_path):
    port, key = free_udp_port(), bytes(range(32))
    peer = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega")
    peer.setup_signing(key, sign_outgoing=False)  # unsigned or replayed frames are dropped
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", signing_key=key, log=tmp_path / "out.tlog")
    frames = [link.send("named_value_float", k, b"n", float(k)) for k in range(100)]
    link.close()  # waits for the writer thread
    received = []
    while (message := peer.recv_msg()) is not None:
        received.append(message)
    assert [bytes(m.get_msgbuf()) for m in received] == frames  # all, in order, signed
    assert [m.get_seq() for m in received] == [k % 256 for k in range(100)]
    replay = mavutil.mavlink_connection(str(tmp_path / "out.tlog"))
    logged, stamps = [], []
    while (message := replay.recv_msg()) is not None:
        logged.append(bytes(message.get_msgbuf()))
        stamps.append(message._timestamp)
    assert logged == frames and np.all(np.diff(stamps) >= 0)
    peer.close()


def test_on_written_reports_every_frame_in_order_after_it_was_queued():
    port = free_udp_port()
    peer = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega")
    written = []
    link = MavlinkLink(
        f"udpout:127.0.0.1:{port}", on_written=lambda *frame_times: written.append(frame_times)
    )
    frames = [link.send("named_value_float", k, b"n", float(k)) for k in range(20)]
    link.close()  # waits for the writer thread
    assert [frame for frame, _, _ in written] == frames
    assert all(queued <= wrote for _, queued, wrote in written)
    peer.close()


def test_a_refused_send_is_counted_and_never_raised():
    link = MavlinkLink(f"udpout:127.0.0.1:{free_udp_port()}")  # nobody listens there
    link.send("heartbeat", 6, 8, 0, 0, 4)
    # The datagram draws an ICMP port unreachable, which leaves a pending error on the
    # connected socket (select reports it readable): wait for it, however long the
    # writer thread and the kernel take, rather than hope it came back in time.
    readable, _, _ = select.select([link.connection.port], [], [], HANG_GUARD)
    assert readable, "no ICMP port unreachable came back"
    for _ in range(4):
        link.send("heartbeat", 6, 8, 0, 0, 4)
    link.close()  # waits for the writer thread
    # The send after the error is refused: counted (the status line shows them), never
    # raised, and the loop goes on. The first send cannot have been refused (no error
    # was pending), and each refusal clears the error, so at most the 4 later ones.
    assert 1 <= link.send_errors <= 4


def test_fuzzed_datagrams_never_raise_and_the_parser_recovers():
    import socket

    rng = np.random.default_rng(5)
    port = free_udp_port()
    link = MavlinkLink(f"udpin:127.0.0.1:{port}")
    sender = MavlinkLink(f"udpout:127.0.0.1:{port}")
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for k in range(2000):
        garbage = bytearray(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8))
        if k % 2:  # a MAVLink 2 start byte and a plausible length: deeper into the parser
            garbage[0], garbage[1:2] = 0xFD, bytes([int(rng.integers(0, 256))])
        raw.sendto(bytes(garbage), ("127.0.0.1", port))
        if k % 100 == 99:
            assert select.select([link.connection.port], [], [], HANG_GUARD)[0]
            link.poll()  # must not raise
    # The parser may be holding a garbage frame (up to 280 bytes): the heartbeats that
    # complete it are lost with it, the next ones come through.
    for _ in range(30):
        sender.send("heartbeat", 6, 8, 0, 0, 4)
        assert select.select([link.connection.port], [], [], HANG_GUARD)[0]
        if any(m.get_type() == "HEARTBEAT" for m in link.poll()):
            break
    else:
        raise AssertionError("no heartbeat parsed after the garbage")
    assert link.rejected > 0
    raw.close()
    sender.close()
    link.close()


def test_poll_after_prefetch_returns_what_was_prefetched():
    port = free_udp_port()
    peer = MavlinkLink(f"udpin:127.0.0.1:{port}")
    link = MavlinkLink(f"udpout:127.0.0.1:{port}")

    def readable(end=link):  # wait (HANG_GUARD at most) for a datagram in end's socket
        return select.select([end.connection.port], [], [], HANG_GUARD)[0]

    link.send("heartbeat", 6, 8, 0, 0, 4)  # the udpin side learns where to answer
    assert readable(peer), "the heartbeat never reached the peer"
    assert [m.get_type() for m in peer.poll()] == ["HEARTBEAT"]
    peer.send("command_ack", 1, 0)
    assert readable()
    link.prefetch()
    peer.send("command_ack", 2, 0)
    assert readable()
    assert [m.command for m in link.poll()] == [1]  # the tick does not read the socket
    assert [m.command for m in link.poll()] == [2]  # the next poll does
    peer.close()
    link.close()


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_link_loss_raises_failsafe_and_recovers_without_rearming(rig):
    r = rig()
    r.simulator.AdvanceTo(3.0)
    assert phase(r.log) == Phase.ACTIVE
    r.board.faults.drop_rate = 1.0  # the board goes silent
    r.simulator.AdvanceTo(8.5)
    assert phase(r.log) == Phase.LINK_LOST and r.log()[-1, 6] == 1.0
    lost_at = r.simulator.get_context().get_time()
    r.board.faults.drop_rate = 0.0
    r.board.reboot(downtime=0.1)  # it comes back disarmed: the bridge must not re-arm it
    r.simulator.AdvanceTo(lost_at + 2.5)
    assert r.log()[-1, 0] == 1.0  # connected again
    assert phase(r.log) == Phase.LINK_LOST and not r.board.armed


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_after_a_blackout_the_rover_holds_still_and_does_not_resume(rig):
    r = rig()
    r.simulator.AdvanceTo(3.0)
    assert phase(r.log) == Phase.ACTIVE and r.board.command_value[0] == pytest.approx(0.3)
    bridge_context = r.bridge.GetMyContextFromRoot(r.context)
    before = r.bridge.vehicle_state(bridge_context)
    active, updated = before.active_time, before.updated_at
    r.board.faults.drop_rate = 1.0  # silent for 5 s: the board keeps its GUIDED target
    r.simulator.AdvanceTo(8.5)
    assert phase(r.log) == Phase.LINK_LOST
    # The mission's clock stopped one heartbeat period after the last heartbeat heard,
    # on the machine's own clock (whatever the scheduling made of the wall time between).
    lost = r.bridge.vehicle_state(r.bridge.GetMyContextFromRoot(r.context))
    assert lost.active_time == pytest.approx(
        active + (lost.last_heartbeat + 1.0 - updated), abs=1e-9
    )
    r.board.faults.drop_rate = 0.0
    r.simulator.AdvanceTo(11.0)
    assert phase(r.log) == Phase.HOLD and r.board.armed  # still GUIDED, still armed
    assert np.all(r.board.command_value == 0.0)  # braked: zero velocity, not the command
    assert "HOLD" in Phase(int(r.log()[-1, 7])).name


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_unhealthy_controller_stops_heartbeat_and_setpoints(rig):
    r = rig()
    r.simulator.AdvanceTo(3.0)
    assert r.board.command_value[0] == pytest.approx(0.3)
    r.command.value = np.array([np.nan, 0.0])
    r.simulator.AdvanceTo(3.5)  # the brake (BRAKE_TIME = 0.3 s of the bridge's clock)
    assert r.log()[-1, 11] == CommandFault.NOT_FINITE
    # What the bridge sent, counted as it sent it; the board handles each setpoint it
    # receives (none is lost on loopback): wait for it to catch up with the stream.
    sent = r.sends["set_position_target_local_ned"]

    def board_has_all():
        return r.board.setpoints == sent

    wait_until(board_has_all, "the board handling every setpoint sent")
    # Zero velocity at once (not the last command for GUID_TIMEOUT), the reason reported.
    assert np.all(r.board.command_value == 0.0)
    r.simulator.AdvanceTo(4.5)
    # Then nothing streamed while the command is not finite (the brake ended within 0.3 s
    # of the bridge's clock, which runs at least as fast as the simulated time).
    assert r.sends["set_position_target_local_ned"] == sent and r.board.setpoints == sent
    r.command.value = np.array([0.3, 0.2])
    r.ok.value = np.array([0.0])  # finite, but its source says it is stale
    r.simulator.AdvanceTo(9.5)
    assert r.sends["set_position_target_local_ned"] == sent and r.board.setpoints == sent
    assert r.log()[-1, 11] == CommandFault.NOT_OK
    # No heartbeat either since t = 3 s: the board's GCS failsafe (5 s) put it in HOLD,
    # and the bridge does not take control back.
    assert r.board.mode == ROVER_HOLD and phase(r.log) == Phase.OVERRIDDEN
    assert "GCS failsafe: no heartbeat from the GCS" in r.board.statustexts
    # The session's end leaves the vehicle to the autopilot: nothing sent, still armed.
    stop = end_session(r.bridge.link, r.bridge.profile, r.bridge.vehicle_state(r.context))
    assert stop.left_to_autopilot and not stop.confirmed and stop.sends == 0
    assert r.board.armed and r.board.mode == ROVER_HOLD
    replay = mavutil.mavlink_connection(str(tlog_of(r)))
    sent = []
    while (message := replay.recv_match(type="COMMAND_LONG")) is not None:
        sent.append((message.command, message.param1))
    assert (M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) not in sent  # no disarm, ever
    assert sent.count((M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)) >= 1  # the session's arming


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_the_session_end_is_confirmed_by_the_board_or_reported_unconfirmed(rig):
    r = rig()
    r.simulator.AdvanceTo(2.0)
    assert phase(r.log) == Phase.ACTIVE and r.board.armed
    stop = end_session(r.bridge.link, r.bridge.profile, r.bridge.vehicle_state(r.context))
    assert stop.confirmed and stop.acknowledged and stop.armed_at_end is False
    assert not r.board.armed and stop.mode_at_end == r.board.mode
    r = rig()
    r.simulator.AdvanceTo(2.0)
    r.board.faults.drop_rate = 1.0  # from now on nothing the board sends arrives
    stop = end_session(r.bridge.link, r.bridge.profile, None, timeout=2.0)
    assert not stop.confirmed and stop.sends >= 2
    assert stop.reason == "no COMMAND_ACK accepting the stop within 2 s"
    assert not r.board.armed  # it did disarm: only the confirmation was lost


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_a_command_beyond_float32_is_a_fault_not_a_crash(rig):
    r = rig()
    r.simulator.AdvanceTo(3.0)
    assert phase(r.log) == Phase.ACTIVE
    r.command.value = np.array([1e39, 0.0])  # finite, but no MAVLink float holds it
    r.simulator.AdvanceTo(3.5)  # would raise OverflowError when packed
    assert r.log()[-1, 11] == CommandFault.NOT_FINITE and np.all(r.board.command_value == 0.0)


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_arming_denial_is_counted_and_retried(rig):
    r = rig(faults=Faults(deny_arming=True))
    r.simulator.AdvanceTo(3.5)
    vehicle = r.bridge.vehicle_state(r.bridge.GetMyContextFromRoot(r.context))
    assert vehicle.phase == Phase.ARM and vehicle.denials >= 2 and not r.board.armed
    assert r.log()[-1, 8] == vehicle.denials  # on link_status
    assert any(text.startswith("PreArm:") for _, text in vehicle.statustext)  # surfaced


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_lost_messages_are_counted_from_sequence_gaps(rig):
    r = rig(faults=Faults(drop_rate=0.3))
    r.simulator.AdvanceTo(3.0)
    lost = r.log()[-1, 10]
    received = r.bridge.link.connection.mav_count
    # Oracle: the gaps in the sequence numbers of what was received, from the .tlog (the
    # board spends a sequence number on each message it drops).
    seqs = [m.get_seq() for m in received_from_autopilot(tlog_of(r))]
    gaps = sum((b - a - 1) % 256 for a, b in itertools.pairwise(seqs))
    assert received == len(seqs) and lost == gaps == r.bridge.link.connection.mav_loss
    assert received > 50 and 0.15 < lost / (lost + received) < 0.45  # 0.3 dropped


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_lost_acks_are_timeouts_and_the_heartbeat_still_confirms(rig):
    r = rig()
    send = r.board._send
    r.board._send = lambda name, *fields: None if name == "command_ack" else send(name, *fields)
    r.simulator.AdvanceTo(6.0)
    # Mode and arming are seen in the heartbeat; each of the 3 message intervals is sent
    # INTERVAL_TRIES times (0.5 s apart), its re-sends counted, then given up.
    assert phase(r.log) == Phase.ACTIVE and r.board.armed
    vehicle = r.bridge.vehicle_state(r.bridge.GetMyContextFromRoot(r.context))
    assert vehicle.intervals == ()
    assert vehicle.timeouts >= 3 * (INTERVAL_TRIES - 1) and r.log()[-1, 12] == vehicle.timeouts
    assert vehicle.denials == vehicle.rejections == 0


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_garbage_bytes_never_crash_the_bridge(rig):
    r = rig(faults=Faults(garbage=0.3))
    r.simulator.AdvanceTo(3.5)
    assert phase(r.log) == Phase.ACTIVE
    assert r.log()[-1, 4] > 0  # the bad frames were counted


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_signing_rejects_unsigned_traffic(rig):
    import hashlib

    key = load_signing_key(env="NO_SUCH_VARIABLE") or hashlib.sha256(b"test").digest()
    r = rig(key=key, require=True)
    r.simulator.AdvanceTo(2.5)
    assert not r.board.armed  # the unsigned bridge is ignored by a board that requires signing
    assert phase(r.log) != Phase.ACTIVE


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_signed_bridge_is_accepted_by_a_board_that_requires_signing(rig):
    import hashlib

    key = hashlib.sha256(b"test").digest()
    r = rig(key=key, require=True, bridge_key=key)
    r.simulator.AdvanceTo(3.0)
    assert phase(r.log) == Phase.ACTIVE and r.board.armed
    assert r.log()[-1, 5] == 1.0  # signing reported on link_status


def odometry_rover(link):
    """Also asks for ODOMETRY, which the board streams only on request."""
    rates = {**RoverProfile().message_rates, "ODOMETRY": 10.0}
    return MavlinkBridge(link, RoverProfile(message_rates=rates))


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_tlog_replays_with_pymavlink(rig, tmp_path):
    r = rig(bridge=odometry_rover)
    r.simulator.AdvanceTo(3.0)
    kinds = set()
    replay = mavutil.mavlink_connection(str(tmp_path / "session.tlog"))
    while (message := replay.recv_match()) is not None:
        kinds.add(message.get_type())
    assert {
        "HEARTBEAT",
        "COMMAND_LONG",
        "COMMAND_ACK",
        "SET_POSITION_TARGET_LOCAL_NED",
        "LOCAL_POSITION_NED",
        "ODOMETRY",  # requested with MAV_CMD_SET_MESSAGE_INTERVAL
    } <= kinds


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_simboard_cli_rejects_unknown_vehicles_and_addresses(capsys):
    from modelfirst.diagrams.cli import main

    assert main(["simboard", "--vehicle", "blimp"]) == 2
    assert "unknown vehicle 'blimp'; valid: rover, copter, motor" in capsys.readouterr().err
    assert main(["simboard", "--listen", "tcp:1.2.3.4:5"]) == 2
    assert "--listen expects udp:HOST:PORT" in capsys.readouterr().err
    listen = f"udp:127.0.0.1:{free_udp_port()}"
    assert main(["simboard", "--listen", listen, "--duration", "0.2"]) == 0


@pytest.mark.realtime
@pytest.mark.timeout(120)
def test_the_same_scenario_runs_on_the_plant_and_through_the_bridge(tmp_path, capsys):
    import json

    from modelfirst.diagrams.cli import main

    assert main(["run", "rover-square", "--set", "side=0.3", "--json"]) == 0
    simulated = json.loads(capsys.readouterr().out)["metrics"]
    assert simulated["corners_reached"] == 4
    out = tmp_path / "session"
    assert (
        main(
            [
                "hw",
                "rover-square",
                "--set",
                "side=0.3",
                "--duration",
                "12",  # ≈ 8.5 s of driving and turning, with margin
                "--json",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    m = report["metrics"]
    assert report["simulated_board"] and m["corners_reached"] == 4 and m["link_losses"] == 0
    # Stopped as the board itself says: the disarm acknowledged, a disarmed heartbeat.
    assert report["stop_confirmed"] and report["armed_at_end"] is False
    assert report["failed"] is None and "stop: confirmed: disarmed (mode 15)" in captured.err
    status = [line for line in captured.err.splitlines() if " ACTIVE " in line]
    assert len(status) >= 5 and all("link=up armed=1" in line for line in status)
    assert "COMMAND=" not in captured.err and "SEND_ERRORS" not in captured.err
    arrays = np.load(out / "arrays.npz")
    assert arrays["pose"].shape[1] == 3
    # The paced loop ran every tick of the simulated clock, 0 to 12 s at 10 ms, each
    # stamped once and in order (how long a tick took is `modelfirst bench hw`'s business).
    stamps = arrays["loop_stamps"]
    assert stamps.size == round(12 / 0.01) + 1 and np.all(np.diff(stamps) > 0)
    assert_tlog_ends_with_the_rover_safe_stop(out / "session.tlog")


def assert_tlog_ends_with_the_rover_safe_stop(tlog):
    """Sent on the session's own link, so logged: a zero velocity, then a disarm."""
    replay = mavutil.mavlink_connection(str(tlog))
    sent = []
    while (
        message := replay.recv_match(type=["SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"])
    ) is not None:
        sent.append(message)
    last = sent[-1]
    assert last.get_type() == "COMMAND_LONG" and last.command == M.MAV_CMD_COMPONENT_ARM_DISARM
    assert last.param1 == 0.0 and sent[-2].vx == 0.0


@pytest.mark.realtime
@pytest.mark.timeout(120)
def test_ctrl_c_stops_the_vehicle_and_keeps_the_logs_arrays_and_report(tmp_path):
    import json
    import signal
    import subprocess
    import sys

    out = tmp_path / "session"
    command = [sys.executable, "-m", "modelfirst.diagrams.cli", "hw", "rover-square", "--json"]
    process = subprocess.Popen(
        [*command, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        for line in process.stderr:  # the status lines, one a second (EOF if it exits)
            if " ACTIVE " in line:
                break
        process.send_signal(signal.SIGINT)  # Ctrl-C (SIGTERM does the same)
        stdout, _ = process.communicate(timeout=90)  # a hang guard: it stops in seconds
    finally:  # a failure or the test's timeout: the session stops its board on SIGTERM
        if process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
    assert process.returncode == 130
    report = json.loads(stdout)
    assert report["stop_confirmed"] and report["armed_at_end"] is False  # waited for it
    assert 0.0 < report["interrupted_at_s"] < 16.0  # after the start, before the end
    arrays = np.load(out / "arrays.npz")
    assert arrays["pose"].shape[0] > 100 and arrays["link_status"].shape[1] == 13
    assert (out / "report.html").stat().st_size > 0
    assert_tlog_ends_with_the_rover_safe_stop(out / "session.tlog")


@pytest.mark.realtime
@pytest.mark.timeout(90)
def test_motor_identification_and_speed_loop_through_the_board(capsys, tmp_path):
    import json

    from modelfirst.diagrams.cli import main

    assert main(["hw", "motor-identify", "--json", "--out", str(tmp_path)]) == 0
    payload = json.loads(capsys.readouterr().out)
    m, voltage = payload["metrics"], payload["parameters"]["voltage"]
    # DcMotor(a = 5, b = 10) behind a 20 ms board delay. The static gain does not depend
    # on when samples were taken: 2 (rad/s)/V.
    assert m["gain"] == pytest.approx(2.0, rel=0.02)
    # The session samples the speed at ticks of the simulated clock, which a busy host
    # paces late: its τ and θ measure the host's scheduling as much as the motor, so they
    # are only required to be a model. The motor's own time constant is in the board's
    # timestamps: after the step, ln(1 − ω/ω∞) falls linearly with slope −1/τ, τ = 1/a.
    assert m["time_constant_s"] > 0 and m["delay_s"] >= 0
    speed = [
        (message.time_boot_ms * 1e-3, message.value)
        for message in received_from_autopilot(tmp_path / "session.tlog", "NAMED_VALUE_FLOAT")
    ]
    t, omega = np.array(speed).T
    final = 2.0 * voltage  # ω∞ = b/a · V
    settled = np.argmax(omega > 0.95 * final)  # (the tlog goes on with the safe stop)
    rising = np.flatnonzero(omega[:settled] > 0.05 * final)
    assert settled > 0 and rising.size >= 20  # 100 Hz samples over the rise (≈ 0.6 s)
    slope = np.polyfit(t[rising], np.log(1.0 - omega[rising] / final), 1)[0]
    assert -1.0 / slope == pytest.approx(0.2, rel=0.01)  # float32 values, ms stamps
    assert omega[settled:].max() == pytest.approx(final, rel=1e-3)  # 2 s = 10 τ after it
    assert main(["hw", "motor-speed-control", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)["metrics"]
    assert abs(m["static_error_ratio"]) < 1e-3 and m["overshoot_percent"] < 5.0


def test_first_order_plus_delay_fit_is_exact_on_its_model():
    from modelfirst.analysis.fit import fit_first_order_plus_delay

    t = np.linspace(0, 3, 30001)
    y = np.where(t > 1.05, 2.0 * (1 - np.exp(-(t - 1.05) / 0.2)), 0.0)
    model = fit_first_order_plus_delay(t, y, step_size=1.0, step_time=1.0)
    assert (model.gain, model.time_constant, model.delay) == pytest.approx(
        (2.0, 0.2, 0.05), rel=1e-3
    )


# --- the bridge's events, on a link without a network ---------------------------------


class AcceptingLink:
    """A link whose far end is a rover board that accepts every request at once: the
    COMMAND_ACK comes with the next poll, with a heartbeat every poll. Each send is
    recorded with the bridge event it happened in (``event``, set by :class:`InEvent`)."""

    signing = False
    rejected = 0

    def __init__(self):
        self.connection = SimpleNamespace(mav_loss=0)
        self.mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mode, self.armed, self.replies, self.sent, self.event = ROVER_HOLD, False, [], [], None

    def _message(self, name, *fields):
        message = getattr(self.mav, f"{name}_encode")(*fields)
        message.pack(self.mav)  # the header: srcSystem 1
        return message

    def poll(self):
        base = M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        heartbeat = self._message("heartbeat", M.MAV_TYPE_GROUND_ROVER, 3, base, self.mode, 4)
        replies, self.replies = self.replies, []
        return [*replies, heartbeat]

    def prefetch(self):
        pass

    def encode(self, name, *fields):
        return b""

    def send(self, name, *fields):
        self.sent.append((self.event, name, fields))
        if name == "command_long":
            command, p1, p2 = fields[2], fields[4], fields[5]
            if command == M.MAV_CMD_DO_SET_MODE:
                self.mode = int(p2)
            elif command == M.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = p1 == 1.0
            self.replies.append(self._message("command_ack", command, M.MAV_RESULT_ACCEPTED))


class InEvent:
    """A step timer that tells the link which of the bridge's events is running."""

    def __init__(self, link):
        self.link = link

    def timed(self, event, handler):
        def run(*args):
            self.link.event = event
            try:
                return handler(*args)
            finally:
                self.link.event = None

        return run


def accepting_rover(step_timer_of, duration):
    """A rover bridge on an AcceptingLink, its clock the simulated time, run (not paced)."""
    link = AcceptingLink()
    root = []
    builder = DiagramBuilder()
    bridge = builder.AddSystem(
        RoverBridge(link, clock=lambda: root[0].get_time(), step_timer=step_timer_of(link))
    )
    source = builder.AddSystem(Command([0.3, 0.2]))
    builder.Connect(source.get_output_port(), bridge.GetInputPort("command"))
    diagram = builder.Build()
    root.append(diagram.CreateDefaultContext())
    Simulator(diagram, root[0]).AdvanceTo(duration)
    return link, bridge, bridge.GetMyContextFromRoot(root[0])


def test_every_send_happens_in_a_publish_event_and_each_request_once():
    link, bridge, context = accepting_rover(InEvent, 2.0)
    assert bridge.vehicle_state(context).phase == Phase.ACTIVE
    events = collections.defaultdict(set)
    for event, name, _ in link.sent:
        events[name].add(event)
    assert dict(events) == {
        "heartbeat": {"heartbeat"},
        "command_long": {"requests"},  # decided by the update, sent by the next publish
        "set_position_target_local_ned": {"setpoint"},
    }
    commands = [fields[2] for _, name, fields in link.sent if name == "command_long"]
    # Accepted at once, so each request goes out once: mode, arming, 3 message intervals.
    assert sorted(commands) == sorted(
        [M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_COMPONENT_ARM_DISARM]
        + [M.MAV_CMD_SET_MESSAGE_INTERVAL] * 3
    )


def test_link_status_reads_the_state_not_the_clock_or_the_link():
    link, bridge, context = accepting_rover(InEvent, 1.0)
    bridge.clock = None  # a read would raise
    link.rejected, link.connection.mav_loss = 5, 9  # counted after the last update
    values = bridge.GetOutputPort("link_status").Eval(context)
    status = dict(zip(LINK_STATUS_FIELDS, values, strict=True))
    assert status["connected"] == 1.0 and status["heartbeat_age_s"] == 0.0
    assert status["rejected_frames"] == 0.0 and status["messages_lost"] == 0.0


def test_the_step_timer_records_each_event_call():
    timer = StepTimer()
    accepting_rover(lambda link: timer, 0.5)
    counts = {event: len(costs) for event, costs in timer.costs.items()}
    # Updates at 0, ..., 0.49 s; publishes at 0, ..., 0.5 s (the first at initialization).
    assert counts == {"receive": 50, "requests": 51, "setpoint": 11, "heartbeat": 1}
    assert timer.step_costs().shape == (11,) and np.all(timer.step_costs() > 0)
    with pytest.raises(ValueError, match="unknown event 'send'; valid: receive, requests"):
        timer.timed("send", print)


# --- protocol facts and decoding (no network) ---------------------------------------


def test_mode_numbers_round_trip_for_both_autopilots():
    assert PX4_OFFBOARD == 393216  # 6 << 16, what PX4's HEARTBEAT reports in OFFBOARD
    for autopilot, mode in (("px4", px4_mode(4, 6)), ("ardupilot", COPTER_GUIDED)):
        _, p2, p3 = set_mode_params(autopilot, mode)
        assert custom_mode_from_params(autopilot, p2, p3) == mode
    assert set_mode_params("px4", px4_mode(4, 6))[1:] == (4, 6)  # PX4: main, sub


def test_quaternion_and_euler_round_trip():
    rng = np.random.default_rng(3)
    for roll, pitch, yaw in rng.uniform([-3, -1.5, -3], [3, 1.5, 3], (50, 3)):
        q = euler_to_quaternion(roll, pitch, yaw)
        assert np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(quaternion_to_euler(q), (roll, pitch, yaw), atol=1e-9)


def test_odometry_in_body_velocity_decodes_to_the_same_ned_velocity():
    mav = M.MAVLink(None)
    yaw = 0.7
    v_ned = np.array([1.0, -0.5, 0.2])
    c, s = np.cos(yaw), np.sin(yaw)
    v_body = (c * v_ned[0] + s * v_ned[1], -s * v_ned[0] + c * v_ned[1], v_ned[2])
    q = euler_to_quaternion(0.1, -0.2, yaw)
    nan = [float("nan")] * 21
    odometry = mav.odometry_encode(
        0, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 1, 2, -3, q, *v_body, 0, 0, 0, nan, nan
    )
    local = mav.local_position_ned_encode(0, 1, 2, -3, *v_ned)
    a, b = np.full(len(TELEMETRY_FIELDS), np.nan), np.full(len(TELEMETRY_FIELDS), np.nan)
    assert decode_telemetry(odometry, a) and decode_telemetry(local, b)
    sl = slice(TELEMETRY["north"], TELEMETRY["v_down"] + 1)
    np.testing.assert_allclose(a[sl], b[sl], atol=1e-6)
    assert a[TELEMETRY["pitch"]] == pytest.approx(-0.2, abs=1e-6)
    status = mav.sys_status_encode(7, 5, 5, 150, 16100, -1, 80, 0, 0, 0, 0, 0, 0)
    assert decode_telemetry(status, a)
    assert a[TELEMETRY["battery_voltage_v"]] == pytest.approx(16.1)
    assert a[TELEMETRY["cpu_load_pct"]] == pytest.approx(15.0)
    assert a[TELEMETRY["sensors_healthy"]] == 1.0
    assert decode_telemetry(mav.sys_status_encode(7, 5, 4, 0, 0, -1, 0, 0, 0, 0, 0, 0, 0), a)
    assert a[TELEMETRY["sensors_healthy"]] == 0.0  # an enabled sensor is unhealthy


# --- the copter profile against the simulated board ----------------------------------


def ardupilot_copter(link):
    return CopterBridge(link, takeoff_altitude=1.0)


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_ardupilot_copter_takes_off_flies_the_velocity_and_lands(rig):
    r = rig(board=CopterBoard, bridge=ardupilot_copter, command=(0.5, 0.0, 0.0, 0.0))
    r.simulator.AdvanceTo(2.0)  # handshake, arming, take-off requested
    vehicle = r.bridge.vehicle_state(r.bridge.GetMyContextFromRoot(r.context))
    assert r.board.mode == COPTER_GUIDED and vehicle.phase in (Phase.TAKEOFF, Phase.ACTIVE)
    assert r.board.setpoints == 0 or vehicle.phase == Phase.ACTIVE  # nothing before take-off
    r.simulator.AdvanceTo(5.0)
    context = r.bridge.GetMyContextFromRoot(r.context)
    vehicle = r.bridge.vehicle_state(context)
    assert vehicle.phase == Phase.ACTIVE and r.board.setpoints > 10
    state = r.bridge.GetOutputPort("state").Eval(context)
    # The position is the last LOCAL_POSITION_NED received (x north, y west, z up).
    position = received_from_autopilot(tlog_of(r), "LOCAL_POSITION_NED")[-1]
    np.testing.assert_array_equal(state[:3], [position.x, -position.y, -position.z])
    assert state[2] == pytest.approx(1.0, abs=0.1) and state[3] == pytest.approx(0.5, abs=0.1)
    # The message intervals it asked for were applied by the board.
    assert r.board.periods["LOCAL_POSITION_NED"] == pytest.approx(0.05)
    assert r.board.periods["SERVO_OUTPUT_RAW"] == pytest.approx(0.2)
    telemetry = r.bridge.GetOutputPort("telemetry").Eval(context)
    assert telemetry[TELEMETRY["latitude_deg"]] == pytest.approx(HOME[0], abs=1e-4)
    assert telemetry[TELEMETRY["relative_altitude_m"]] == pytest.approx(state[2], abs=0.1)
    assert telemetry[TELEMETRY["servo1_us"]] > 1400  # hovering at about half throttle
    assert 15.0 < telemetry[TELEMETRY["battery_voltage_v"]] < 16.8
    r.land.value = np.array([1.0])
    r.simulator.AdvanceTo(9.5)  # 1 m at 0.5 m/s, then 1 s on the ground before disarming
    vehicle = r.bridge.vehicle_state(r.bridge.GetMyContextFromRoot(r.context))
    assert vehicle.phase == Phase.LANDED and not r.board.armed and r.board.state[2] == 0.0
    texts = [text for _, text in vehicle.statustext]
    assert "Takeoff to 1.0 m" in texts and "Land complete, disarmed" in texts


def px4_attitude(link):
    return CopterBridge(link, autopilot="px4", control="attitude", prestream_time=0.3)


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_px4_prestream_rejection_attitude_target_and_offboard_loss(rig):
    hover = 1.5 * 9.81
    r = rig(
        board=lambda url, **kw: CopterBoard(url, autopilot="px4", **kw),
        bridge=px4_attitude,
        command=(0.0, 0.1, 0.0, 1.05 * hover),  # pitch 0.1 rad, climbing
    )
    r.simulator.AdvanceTo(4.0)
    status = r.log()[-1]
    # 0.3 s of pre-streaming is less than PX4 wants: TEMPORARILY_REJECTED, counted, retried.
    assert status[9] >= 1 and phase(r.log) == Phase.ACTIVE and r.board.mode == PX4_OFFBOARD
    assert r.board.attitude_target
    assert r.board.state[7] == pytest.approx(0.1, abs=0.01)  # the pitch it was given
    assert r.board.state[3] > 0.3 and r.board.state[2] > 0.1  # forward and up
    r.command.value = np.full(4, np.nan)  # the controller fails: heartbeat and setpoints stop
    r.simulator.AdvanceTo(6.5)
    # PX4 leaves OFFBOARD after COM_OF_LOSS_T; the bridge does not take control back.
    assert r.board.mode == PX4_LOITER and phase(r.log) == Phase.OVERRIDDEN
    assert r.log()[-1, 2] == 0.0  # mode_ok is down on link_status


@pytest.mark.realtime
@pytest.mark.timeout(150)
def test_copter_velocity_runs_on_the_plant_and_through_the_px4_board(capsys):
    import json

    from modelfirst.diagrams.cli import main

    short = ["--set", "leg=1.0", "--set", "altitude=1.0"]
    assert main(["run", "copter-velocity", *short, "--json"]) == 0
    simulated = json.loads(capsys.readouterr().out)["metrics"]
    # ≈ 2.5 s of handshake and pre-streaming, 1.5 s climb, 11 s of legs, 3.5 s landing.
    hw = ["hw", "copter-velocity", *short, "--set", "autopilot=px4", "--duration", "22"]
    assert main([*hw, "--json"]) == 0
    captured = capsys.readouterr()
    payload = json.loads(captured.out)
    flown = payload["metrics"]
    for m in (simulated, flown):
        assert m["yaw_turn_rad"] == pytest.approx(0.5 * 3.0, abs=0.06)  # ψ̇ 0.5 rad/s for 3 s
        assert m["square_closure_m"] < 0.1  # ∫v = ∫v_cmd once the velocity loop settles
        assert 0.0 <= m["final_altitude_m"] < 0.01
    # The same model flies behind the board: the tracking matches the plant run's
    # (1 s legs leave the velocity loop's lag, τ ≈ 0.6 s, in the error of both).
    assert flown["velocity_error_rms"] == pytest.approx(simulated["velocity_error_rms"], abs=0.05)
    assert flown["max_altitude_m"] == pytest.approx(simulated["max_altitude_m"], abs=0.1)
    assert payload["stop_confirmed"] and payload["armed_at_end"] is False  # the board says
    assert payload["stop"]["mode_at_end"] == PX4_LAND and flown["link_losses"] == 0
    assert "Land complete, disarmed" in flown["statustext"]
    assert "LANDED" in captured.err and "loop=" in captured.err  # the live status lines


@pytest.mark.realtime
@pytest.mark.timeout(90)
def test_board_faults_reach_the_simulated_board_process(capsys):
    import json

    from modelfirst.diagrams.cli import main

    hw = ["hw", "rover-square", "--duration", "4", "--board-fault", "deny-arming", "--json"]
    assert main(hw) == 1  # a session that never flew fails, and says why
    captured = capsys.readouterr()
    payload = json.loads(captured.out)
    m = payload["metrics"]
    assert m["distance_m"] == 0.0 and m["active_time_s"] == 0.0  # never armed, never moved
    assert m["corners_reached"] == 0 and m["max_corner_error_m"] is None  # NaN: not driven
    assert "PreArm: check failed (injected fault)" in m["statustext"]
    assert payload["stop_confirmed"] and payload["armed_at_end"] is False
    assert payload["failed"].startswith("never reached ACTIVE (phase ARM, ")
    assert "last autopilot message: 'PreArm: check failed (injected fault)'" in payload["failed"]
    assert "session failed: never reached ACTIVE" in captured.err
    # An EKF that never converges: the autopilot's own reason is what the session reports.
    slow = ["hw", "rover-square", "--duration", "3", "--board-fault", "position-delay=100"]
    assert main([*slow, "--json"]) == 1
    payload = json.loads(capsys.readouterr().out)
    assert "'Arm: Need Position Estimate'" in payload["failed"]
    assert payload["metrics"]["active_time_s"] == 0.0 and payload["stop_confirmed"]
    assert main(["hw", "rover-square", "--board-fault", "drop-rate=2"]) == 2
    assert "drop_rate must be in [0, 1]; found 2.0" in capsys.readouterr().err


def test_a_serial_link_over_a_pseudo_terminal_sends_and_receives():
    """``DEVICE,BAUD`` (a telemetry radio, the autopilot's USB port) goes through pyserial;
    a pseudo-terminal pair stands for the cable, the test holds the autopilot's end."""
    import os
    import select
    import tty

    from pymavlink.dialects.v20 import ardupilotmega

    master, slave = os.openpty()
    tty.setraw(master)
    link = MavlinkLink(f"{os.ttyname(slave)},57600")
    try:
        link.send("heartbeat", M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4)
        parser, received = ardupilotmega.MAVLink(None), []
        for _ in range(50):  # bounded: each wait ends when bytes arrive (or after 1 s)
            if received or not select.select([master], [], [], 1.0)[0]:
                break
            received += parser.parse_buffer(os.read(master, 1024)) or []
        assert [m.get_type() for m in received] == ["HEARTBEAT"]
        assert received[0].type == M.MAV_TYPE_GCS and received[0].get_srcSystem() == 255
        autopilot = ardupilotmega.MAVLink(None, srcSystem=1, srcComponent=1)
        rover = autopilot.heartbeat_encode(M.MAV_TYPE_GROUND_ROVER, 3, 0, ROVER_GUIDED, 4)
        os.write(master, rover.pack(autopilot))
        messages = []
        for _ in range(50):
            if messages or not select.select([slave], [], [], 1.0)[0]:
                break
            messages = link.poll()
        assert [(m.get_type(), m.custom_mode) for m in messages] == [("HEARTBEAT", ROVER_GUIDED)]
    finally:
        link.close()
        os.close(master)
        os.close(slave)


@pytest.mark.realtime
@pytest.mark.timeout(120)
def test_a_car_steered_rover_flies_the_square_through_its_board(capsys):
    """`--set steering=car`: the board is car-steered (it cannot turn on the spot) and the
    follower flies arcs within its turning radius; all four corners, reached in order."""
    import json

    from modelfirst.diagrams.cli import main

    hw = ["hw", "rover-square", "--set", "steering=car", "--duration", "18", "--json"]
    assert main(hw) == 0
    payload = json.loads(capsys.readouterr().out)
    m = payload["metrics"]
    assert m["corners_reached"] == 4 and m["max_corner_error_m"] < 0.1 + 0.52 * (2**0.5 - 1)
    assert payload["stop_confirmed"] and payload["armed_at_end"] is False


@pytest.mark.realtime
@pytest.mark.timeout(180)
def test_resume_after_a_radio_blackout_flies_every_leg_once_the_link_is_back(capsys):
    """`--on-link-recovery resume` through a 6 s blackout of the board (nothing heard or
    sent either way; its GCS failsafe off, so it stays GUIDED): the mission's clock
    pauses, so the legs resume where they were and the last one, the yaw turn, is flown
    whole; the session lands and its stop is confirmed."""
    import json

    from modelfirst.diagrams.cli import main

    blackout = ["blackout-at=8", "blackout-for=6", "gcs-failsafe=none"]
    hw = ["hw", "copter-velocity", "--set", "leg=1.0", "--set", "altitude=1.0", "--json"]
    hw += ["--on-link-recovery", "resume", "--duration", "32"]
    hw += [item for fault in blackout for item in ("--board-fault", fault)]
    assert main(hw) == 0
    captured = capsys.readouterr()
    payload = json.loads(captured.out)
    m = payload["metrics"]
    phases = [line.split()[2] for line in captured.err.splitlines() if line.startswith("t=")]
    lost = phases.index("LINK_LOST")
    assert "ACTIVE" in phases[lost:] and "HOLD" not in phases  # resumed, not held
    assert m["link_losses"] == 1 and m["final_phase"] == "LANDED"
    assert m["yaw_turn_rad"] == pytest.approx(1.5, abs=0.06)  # ψ̇ 0.5 rad/s for 3 s, after it
    assert m["square_closure_m"] < 0.1 and payload["stop_confirmed"]


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_an_interrupt_while_the_report_is_made_still_stops_and_reports(capsys, monkeypatch):
    """Ctrl-C / SIGTERM outside the paced loop (here: while the scenario computes its
    metrics): the vehicle is stopped and confirmed, the JSON still comes out, exit 130."""
    import json

    from modelfirst.diagrams.cli import main
    from modelfirst.diagrams.scenarios import hardware

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(hardware, "corners_in_order", interrupted)
    assert main(["hw", "rover-square", "--duration", "3", "--json"]) == 130
    payload = json.loads(capsys.readouterr().out)
    assert payload["stop_confirmed"] and payload["armed_at_end"] is False
    assert payload["interrupted_at_s"] == pytest.approx(3.0) and payload["metrics"] == {}


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_a_failing_tlog_never_stops_the_link_or_the_safe_stop(rig):
    """A full disk (/dev/full) under the session's .tlog: frames are counted as not
    logged, and everything is still sent and received — the safe stop included."""
    from pathlib import Path

    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full on this system")
    r = rig()
    r.bridge.link.log.close()
    r.bridge.link.log = TelemetryLog("/dev/full")
    r.simulator.AdvanceTo(2.0)
    assert phase(r.log) == Phase.ACTIVE and r.bridge.link.log.errors > 0
    assert "No space left on device" in r.bridge.link.log.error
    stop = end_session(r.bridge.link, r.bridge.profile, r.bridge.vehicle_state(r.context))
    assert stop.confirmed and not r.board.armed
