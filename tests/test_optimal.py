"""Bang-bang minimum time and energy swing-up + LQR (challenge ★★★)."""

import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from modelfirst.analysis.design import lqr
from modelfirst.analysis.linear import linearize
from modelfirst.diagrams.cli import main
from modelfirst.diagrams.registry import get_scenario
from modelfirst.systems.controllers.bang_bang import BangBang, BangBangMode
from modelfirst.systems.controllers.swing_up import EnergySwingUp, SwingUpMode
from modelfirst.systems.plants import CartPole, Pendulum, Plant
from modelfirst.systems.simulation import feedback, simulate_plant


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
        # The limit is the block's own clip (checked against the course's laws in
        # test_swing_up_laws_are_the_courses). The pendulum's torque is too weak to lift
        # it: its swing needs all of it (the cart-pole's force stays below, 4–6 N of 20).
        if name == "pendulum-swingup":
            assert m["max_abs_u"] == pytest.approx(u_max)
        assert np.isfinite(m["time_to_balance_s"])


def _swing_up_block(model, u_max):
    eq = model.upright()
    linear = linearize(Plant(model), eq.x, eq.u)
    K, _ = lqr(linear.A(), linear.B(), np.eye(model.num_states), [[1.0]])
    return EnergySwingUp(model, K, u_max=u_max, gain=1.0), K


def _control(block, x, mode=SwingUpMode.SWING):
    context = block.CreateDefaultContext()
    context.get_mutable_abstract_state(0).set_value(mode)
    block.get_input_port().FixValue(context, x)
    return block.GetOutputPort("control").Eval(context)[0]


def test_swing_up_laws_are_the_courses(rng):
    """The block's output on seeded states against the laws written out here: the
    pendulum's u = sat(k (E_top − E) θ̇), E = ½ m l² θ̇² + m g l (1 − cos θ); the cart-pole's
    force is the one that gives the cart the course's acceleration
    a = k (E − m_p g l) θ̇ cos θ − k_p x − k_d ẋ, E = ½ m_p l² θ̇² − m_p g l cos θ, checked
    through the plant's own dynamics (ẍ is increasing in the force: a saturated force
    falls short of a); the LQR law −K Δx with the angle wrapped about the top."""
    pendulum = Pendulum()
    m, g, l = pendulum.mass, pendulum.gravity, pendulum.length
    block, K = _swing_up_block(pendulum, u_max=3.0)
    saturated = 0
    for x in rng.uniform([-np.pi, -6.0], [np.pi, 6.0], (200, 2)):
        energy = 0.5 * m * l**2 * x[1] ** 2 + m * g * l * (1.0 - np.cos(x[0]))
        expected = np.clip(1.0 * (2.0 * m * g * l - energy) * x[1], -3.0, 3.0)
        assert _control(block, x) == pytest.approx(expected, rel=1e-12, abs=1e-12)
        saturated += abs(expected) == 3.0
        top = x.copy()
        top[0] = np.pi + 0.1 * x[0] / np.pi  # near the top, on either side
        balance = np.clip(-(K @ (top - [np.pi, 0.0]))[0], -3.0, 3.0)
        assert _control(
            block, top + np.array([2 * np.pi, 0.0]), SwingUpMode.BALANCE
        ) == pytest.approx(balance, rel=1e-9, abs=1e-12)
    assert 20 <= saturated <= 180  # both branches of the saturation were compared

    cart = CartPole()
    mp, l, g = cart.pole_mass, cart.length, cart.gravity
    block, _ = _swing_up_block(cart, u_max=20.0)
    kp, kd = block.cart_gains
    outcomes = {"exact": 0, "saturated": 0}
    for x in rng.uniform([-10.0, -np.pi, -10.0, -8.0], [10.0, np.pi, 10.0, 8.0], (200, 4)):
        energy = 0.5 * mp * l**2 * x[3] ** 2 - mp * g * l * np.cos(x[1])
        a = (energy - mp * g * l) * x[3] * np.cos(x[1]) - kp * x[0] - kd * x[2]
        u = _control(block, x)
        x_ddot = cart.dynamics(x, np.array([u]))[2]
        if abs(u) < 20.0:
            outcomes["exact"] += 1
            assert x_ddot == pytest.approx(a, rel=1e-9, abs=1e-9)
        else:
            outcomes["saturated"] += 1
            assert (x_ddot <= a) if u > 0 else (x_ddot >= a)
    assert min(outcomes.values()) >= 20


def test_energy_pumping_never_loses_energy_while_far_below_the_top(session):
    """The course's Lyapunov argument, in closed loop on the damped pendulum: while
    swinging with E_top − E ≥ b/k, Ė = u θ̇ − b θ̇² ≥ 0 (saturated: u_max |θ̇| − b θ̇² ≥ 0
    for |θ̇| ≤ u_max / b; not: (k ΔE − b) θ̇² ≥ 0), so the energy never decreases; then the
    LQR catches the pendulum at the top."""
    pendulum = Pendulum()
    block, _ = _swing_up_block(pendulum, u_max=3.0)

    def drive(builder, plant):
        ports = feedback(block, controller_input="state")(builder, plant)
        ports["mode"] = block.GetOutputPort("mode")
        return ports

    logs = simulate_plant(pendulum, 15.0, session=session, drive=drive, x0=[0.05, 0.0])
    _, x = logs["state"]
    _, mode = logs["mode"]
    m, g, l, b = pendulum.mass, pendulum.gravity, pendulum.length, pendulum.damping
    energy = 0.5 * m * l**2 * x[:, 1] ** 2 + m * g * l * (1.0 - np.cos(x[:, 0]))
    far = (mode[:, 0] == SwingUpMode.SWING) & (2.0 * m * g * l - energy >= b / 1.0)
    pumping = np.flatnonzero(far[:-1] & far[1:])
    assert pumping.size > 100  # seconds of swinging from the bottom
    assert np.all(np.diff(energy)[pumping] >= -1e-6)  # the integrator's accuracy, 1e-6
    assert mode[-1, 0] == SwingUpMode.BALANCE
    assert abs(np.angle(np.exp(1j * (x[-1, 0] - np.pi)))) < 1e-3


def test_weak_pendulum_torque_cannot_lift_it_statically():
    pendulum = Pendulum()
    u_max = get_scenario("pendulum-swingup").parameters["u_max"]
    assert u_max < pendulum.mass * pendulum.gravity * pendulum.length  # hence the swing


def test_swing_up_configuration_errors():
    with pytest.raises(ValueError, match="release_angle must exceed catch_angle"):
        EnergySwingUp(Pendulum(), [[1.0, 1.0]], u_max=1.0, catch_angle=0.5, release_angle=0.4)
    with pytest.raises(TypeError, match="model must be a Pendulum or a CartPole"):
        EnergySwingUp("pendulum", [[1.0, 1.0]], u_max=1.0)
