"""Bang-bang minimum time and energy swing-up + LQR (challenge ★★★)."""

import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from modelfirst.diagrams.cli import main
from modelfirst.diagrams.registry import get_scenario
from modelfirst.systems.controllers.bang_bang import BangBang, BangBangMode
from modelfirst.systems.controllers.swing_up import EnergySwingUp
from modelfirst.systems.plants import Pendulum


def run_json(capsys, *argv):
    assert main(["run", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("x0", [3.0, 1.0])
def test_bang_bang_reaches_the_origin_in_two_sqrt_x0(capsys, x0):
    m = run_json(capsys, "bang-bang", "--set", f"x0={x0}")["metrics"]
    # Sampled at 1/1024 s and stopped in the |x| + |ẋ| ≤ 1e-2 ball (the course's test),
    # the time is 2√x₀ to within 0.05 s; exactly one switch, no chattering.
    assert m["time_to_origin_s"] == pytest.approx(2 * np.sqrt(x0), abs=0.05)
    assert m["switches"] == 1
    assert m["lqr_time_to_origin_s"] > 1.5 * m["time_to_origin_s"]


def test_bang_bang_law_on_the_switching_curve():
    block = BangBang(u_max=1.0)
    # Above the curve (s > 0): brake; below: accelerate; on it: follow ẋ.
    assert block.law(1.0, 0.0, BangBangMode.BANG)[0] == -1.0
    assert block.law(-1.0, 0.0, BangBangMode.BANG)[0] == 1.0
    assert block.law(0.5, -1.0, BangBangMode.BANG)[0] == 1.0  # x = ½ on the curve, decelerate
    u, mode = block.law(1e-3, 0.0, BangBangMode.BANG)
    assert mode == BangBangMode.TERMINAL and abs(u) < 1.0


def test_bang_bang_safe_output_on_nan():
    block = BangBang()
    context = block.CreateDefaultContext()
    block.get_input_port().FixValue(context, [np.nan, 0.0])
    Simulator(block, context).AdvanceTo(0.01)  # ten samples of a NaN state
    assert block.GetOutputPort("control").Eval(context)[0] == 0.0


@pytest.mark.parametrize("name", ["pendulum-swingup", "cartpole-swingup"])
def test_swing_up_balances_from_seeded_initial_states_and_stays_in_lqr(capsys, name):
    rng = np.random.default_rng(5)
    u_max = get_scenario(name).parameters["u_max"]
    for theta0 in rng.uniform(-0.2, 0.2, 2):
        m = run_json(capsys, name, "--set", f"theta0={theta0}")["metrics"]
        assert m["balanced"] and m["final_angle_error_rad"] < 1e-3
        assert m["mode_switches"] == 1  # entered LQR once and never left
        assert m["max_abs_u"] <= u_max + 1e-12
        assert np.isfinite(m["time_to_balance_s"])


def test_weak_pendulum_torque_cannot_lift_it_statically():
    pendulum = Pendulum()
    u_max = get_scenario("pendulum-swingup").parameters["u_max"]
    assert u_max < pendulum.mass * pendulum.gravity * pendulum.length  # hence the swing


def test_swing_up_configuration_errors():
    with pytest.raises(ValueError, match="release_angle must exceed catch_angle"):
        EnergySwingUp(Pendulum(), [[1.0, 1.0]], u_max=1.0, catch_angle=0.5, release_angle=0.4)
    with pytest.raises(TypeError, match="model must be a Pendulum or a CartPole"):
        EnergySwingUp("pendulum", [[1.0, 1.0]], u_max=1.0)
