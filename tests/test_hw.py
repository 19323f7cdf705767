"""The rover bridge against the simulated board on loopback (real-time runs of a few
seconds: the protocol's clocks are wall clocks)."""

import collections
import itertools

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput
from pymavlink import mavutil

from hw.bridge import Phase, RoverBridge
from hw.link import MavlinkLink, load_signing_key
from hw.simboard import ROVER_GUIDED, Faults, SimBoard

PORTS = itertools.count(14600)
Rig = collections.namedtuple("Rig", "board bridge command simulator log context")


class Command(LeafSystem):
    """(v, ω) that a test can change between runs."""

    def __init__(self):
        super().__init__()
        self.value = np.array([0.3, 0.2])
        self.DeclareVectorOutputPort("command", 2, lambda c, out: out.SetFromVector(self.value))


@pytest.fixture
def rig(tmp_path):
    made = []

    def make(*, faults=None, key=None, require=False, bridge_key=None):
        port = next(PORTS)
        board = SimBoard(
            f"udpin:127.0.0.1:{port}", faults=faults, signing_key=key, require_signing=require
        ).start()
        link = MavlinkLink(
            f"udpout:127.0.0.1:{port}", signing_key=bridge_key, log=tmp_path / "session.tlog"
        )
        builder = DiagramBuilder()
        bridge = builder.AddSystem(RoverBridge(link))
        command = builder.AddSystem(Command())
        builder.Connect(command.get_output_port(), bridge.GetInputPort("command"))
        status = LogVectorOutput(bridge.GetOutputPort("link_status"), builder, 0.25)
        diagram = builder.Build()
        context = diagram.CreateDefaultContext()
        simulator = Simulator(diagram, context)
        simulator.set_target_realtime_rate(1.0)
        made.append((board, link))
        return Rig(
            board, bridge, command, simulator, lambda: status.FindLog(context).data().T, context
        )

    yield make
    for board, link in made:
        board.stop()
        link.close()


def phase(log):
    return Phase(int(log()[-1, 7]))


def test_handshake_mode_arming_and_setpoint_tracking(rig):
    r = rig()
    r.simulator.AdvanceTo(3.0)
    assert phase(r.log) == Phase.ACTIVE
    assert r.board.mode == ROVER_GUIDED and r.board.armed
    assert r.board.setpoints > 10
    pose = r.bridge.GetOutputPort("pose").Eval(r.bridge.GetMyContextFromRoot(r.context))
    np.testing.assert_allclose(pose, r.board.state, atol=0.05)  # telemetry at 10 Hz
    assert r.board.state[0] > 0.05  # it drove forward


def test_link_loss_raises_failsafe_and_recovers_without_rearming(rig):
    r = rig()
    r.simulator.AdvanceTo(3.0)
    assert phase(r.log) == Phase.ACTIVE
    r.board.faults.drop_rate = 1.0  # the board goes silent
    r.simulator.AdvanceTo(8.5)
    assert phase(r.log) == Phase.LINK_LOST and r.log()[-1, 6] == 1.0
    lost_at = r.simulator.get_context().get_time()
    r.board.faults.drop_rate = 0.0
    r.board.armed = False  # it disarmed meanwhile: the bridge must not re-arm by itself
    r.simulator.AdvanceTo(lost_at + 2.5)
    assert r.log()[-1, 0] == 1.0  # connected again
    assert phase(r.log) == Phase.LINK_LOST and not r.board.armed


def test_non_finite_commands_stop_heartbeat_and_setpoints(rig):
    r = rig()
    r.simulator.AdvanceTo(3.0)
    r.command.value = np.array([np.nan, 0.0])
    r.simulator.AdvanceTo(3.2)  # let a setpoint already in flight land
    sent = r.board.setpoints
    r.simulator.AdvanceTo(4.5)
    assert r.board.setpoints == sent  # nothing streamed while the controller is unhealthy


def test_arming_denial_is_counted_and_retried(rig):
    r = rig(faults=Faults(deny_arming=True))
    r.simulator.AdvanceTo(3.5)
    vehicle = r.bridge._vehicle_state(r.bridge.GetMyContextFromRoot(r.context))
    assert vehicle.phase == Phase.ARM and vehicle.denials >= 2 and not r.board.armed


def test_garbage_bytes_never_crash_the_bridge(rig):
    r = rig(faults=Faults(garbage=True))
    r.simulator.AdvanceTo(3.0)
    assert phase(r.log) == Phase.ACTIVE


def test_signing_rejects_unsigned_traffic(rig):
    import hashlib

    key = load_signing_key(env="NO_SUCH_VARIABLE") or hashlib.sha256(b"test").digest()
    r = rig(key=key, require=True)
    r.simulator.AdvanceTo(2.5)
    assert not r.board.armed  # the unsigned bridge is ignored by a board that requires signing
    assert phase(r.log) != Phase.ACTIVE


def test_signed_bridge_is_accepted_by_a_board_that_requires_signing(rig):
    import hashlib

    key = hashlib.sha256(b"test").digest()
    r = rig(key=key, require=True, bridge_key=key)
    r.simulator.AdvanceTo(3.0)
    assert phase(r.log) == Phase.ACTIVE and r.board.armed
    assert r.log()[-1, 5] == 1.0  # signing reported on link_status


def test_tlog_replays_with_pymavlink(rig, tmp_path):
    r = rig()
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
    } <= kinds


def test_simboard_cli_rejects_unknown_vehicles_and_addresses(capsys):
    from diagrams.cli import main

    assert main(["simboard", "--vehicle", "blimp"]) == 2
    assert "unknown vehicle 'blimp'; valid: rover, motor" in capsys.readouterr().err
    assert main(["simboard", "--listen", "tcp:1.2.3.4:5"]) == 2
    assert "--listen expects udp:HOST:PORT" in capsys.readouterr().err
    assert main(["simboard", "--listen", f"udp:127.0.0.1:{next(PORTS)}", "--duration", "0.2"]) == 0


def test_the_same_scenario_runs_on_the_plant_and_through_the_bridge(tmp_path, capsys):
    import json

    from diagrams.cli import main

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
    report = json.loads(capsys.readouterr().out)
    m = report["metrics"]
    assert report["simulated_board"] and m["corners_reached"] == 4 and m["link_losses"] == 0
    assert 95 < m["loop_rate_hz"] < 105
    arrays = np.load(out / "arrays.npz")
    assert arrays["pose"].shape[1] == 3 and (out / "session.tlog").stat().st_size > 0


def test_motor_identification_and_speed_loop_through_the_board(capsys):
    import json

    from diagrams.cli import main

    assert main(["hw", "motor-identify", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)["metrics"]
    # DcMotor(a = 5, b = 10) behind a 20 ms board delay, sampled at 100 Hz over UDP in
    # real time: stretched loop periods (up to ~5 ms, see bench hw) shift the two
    # crossing times of the fit, so τ is good to ~10 % here (0.197–0.210 s seen).
    assert m["gain"] == pytest.approx(2.0, rel=0.02)
    assert m["time_constant_s"] == pytest.approx(0.2, rel=0.1)
    assert 0.015 < m["delay_s"] < 0.06
    assert main(["hw", "motor-speed-control", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)["metrics"]
    assert abs(m["static_error_ratio"]) < 1e-3 and m["overshoot_percent"] < 5.0


def test_first_order_plus_delay_fit_is_exact_on_its_model():
    from analysis.fit import fit_first_order_plus_delay

    t = np.linspace(0, 3, 30001)
    y = np.where(t > 1.05, 2.0 * (1 - np.exp(-(t - 1.05) / 0.2)), 0.0)
    model = fit_first_order_plus_delay(t, y, step_size=1.0, step_time=1.0)
    assert (model.gain, model.time_constant, model.delay) == pytest.approx(
        (2.0, 0.2, 0.05), rel=1e-3
    )
