"""The course's control exercises as scenarios, and `modelfirst analyze`."""

import json

import numpy as np
import pytest

from modelfirst.analysis.design import place
from modelfirst.diagrams.cli import main
from modelfirst.diagrams.registry import scenarios

LOOPS = [
    "motor-p",
    "motor-pi",
    "pendulum-pole-placement",
    "pid-discrete-tuning",
    "luenberger-motor",
    "cartpole-lqr",
    "pendulum-kalman",
    "delay-instability",
]


def run_json(capsys, command, *argv):
    assert main([command, *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize(("kp", "tau", "error"), [(1.0, 1 / 15, 1 / 3), (5.0, 1 / 55, 5 / 55)])
def test_motor_p_course_figures(capsys, kp, tau, error):
    # Course: τ = 67 ms and 33 % for Kp = 1; 18 ms and 9 % for Kp = 5.
    m = run_json(capsys, "run", "motor-p", "--set", f"kp={kp}")["metrics"]
    # Measured on the simulated step (the scenario's `*_expected_s` restate its formula).
    assert m["time_constant_s"] == pytest.approx(tau, rel=2e-3)  # 1/256 s log, interpolated
    assert m["static_error_ratio"] == pytest.approx(error, rel=1e-4)


def test_motor_pi_course_figures(capsys):
    m = run_json(capsys, "run", "motor-pi")["metrics"]
    assert m["ki"] == pytest.approx(15**2 / (4 * 0.49 * 10))  # ≈ 11.5 in the course
    assert m["damping_ratio"] == pytest.approx(0.7, rel=1e-9)
    assert m["natural_frequency_rad_s"] == pytest.approx(np.sqrt(10 * m["ki"]))
    assert abs(m["static_error_ratio"]) < 1e-3  # Theorem 3: integral action
    # The PI zero adds overshoot beyond the pure second-order formula.
    assert m["overshoot_percent"] > m["second_order_overshoot_percent"]


def test_pendulum_pole_placement_gains(capsys):
    m = run_json(capsys, "run", "pendulum-pole-placement")["metrics"]
    assert (m["k1"], m["k2"]) == pytest.approx((7.0, 5.0))
    assert m["open_loop_unstable_pole"] == pytest.approx(1.0)
    A = np.array([[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]], float)
    B = np.array([[0], [1], [0], [1]], float)
    K = np.array([[m["k_x"], m["k_x_dot"], m["k_theta"], m["k_theta_dot"]]])
    np.testing.assert_allclose(
        np.sort(np.linalg.eigvals(A - B @ K).real), [-4, -3, -2, -1], atol=1e-8
    )
    np.testing.assert_allclose(K, place(A, B, [-1, -2, -3, -4]))


def test_pid_discrete_tuning_meets_the_course_requirement(capsys):
    m = run_json(capsys, "run", "pid-discrete-tuning")["metrics"]
    assert m["steps_to_95_percent"] < 40
    assert m["overshoot_percent"] <= 5.0
    assert m["kp"] in (0.1, 0.2, 0.3, 0.5, 0.8, 1.2)


def test_luenberger_motor_converges_like_the_observer_poles(capsys):
    m = run_json(capsys, "run", "luenberger-motor")["metrics"]
    # Slowest pole 0.6: the error falls below 1 % after ln(0.01)/ln(0.6) ≈ 9 steps
    # times a modal factor; a few tens of steps as the course says.
    assert 5 <= m["steps_to_converge"] <= 40
    assert m["final_current_error_a"] < 1e-6


def test_cartpole_lqr_basin_is_a_real_boundary(capsys):
    from types import SimpleNamespace

    from modelfirst.diagrams.registry import get_scenario
    from modelfirst.diagrams.scenarios.control import _cartpole_lqr, _recovers
    from modelfirst.systems.controllers import StateFeedback
    from modelfirst.systems.simulation import Session

    out = run_json(capsys, "run", "cartpole-lqr", "--set", "bisection_steps=6")
    width = out["metrics"]["basin_half_width_rad"]
    p = SimpleNamespace(**get_scenario("cartpole-lqr").resolve({"bisection_steps": 6}))
    cart_pole, eq, K = _cartpole_lqr(p)
    # Bisection over [0, π/2] in 6 steps: the boundary lies within π/2⁷ above `width`.
    inside, _ = _recovers(
        cart_pole, StateFeedback(K, x_ref=eq.x, u_max=p.u_max), width, p, Session()
    )
    outside, _ = _recovers(
        cart_pole, StateFeedback(K, x_ref=eq.x, u_max=p.u_max), width + np.pi / 2**6, p, Session()
    )
    assert inside and not outside


def test_pendulum_kalman_beats_the_raw_derivative(capsys):
    m = run_json(capsys, "run", "pendulum-kalman")["metrics"]
    # Same angle regulation within a factor 2, at a small fraction of the effort:
    # the raw derivative carries σ√2/T = 1.8 rad/s of velocity noise into u.
    assert m["rms_velocity_error_derivative"] == pytest.approx(0.01 * np.sqrt(2) * 128, rel=0.1)
    assert m["rms_velocity_error_kalman"] < m["rms_velocity_error_derivative"] / 10
    assert m["rms_control_kalman"] < m["rms_control_derivative"] / 10
    assert m["rms_angle_error_kalman_rad"] < 2 * m["rms_angle_error_derivative_rad"]
    assert m["nis_mean"] == pytest.approx(1.0, abs=0.2)


def critical_delay_by_polynomial(A, B, K, max_steps=200):
    """Oracle, by transfer functions rather than an augmented state: with u_k = −K x_{k−d}
    on a 2-state, 1-input plant the closed-loop poles (besides z = 0) are the roots of
    z^d p(z) + n(z), p(z) = det(zI − A), n(z) = K adj(zI − A) B = (K B) z − K (tr A I − A) B.
    The first d with a root on or outside the unit circle."""
    n = np.array([(K @ B).item(), -(K @ (np.trace(A) * np.eye(2) - A) @ B).item()])
    for d in range(max_steps + 1):
        poly = np.concatenate([np.poly(A), np.zeros(d)])
        poly[-2:] += n
        if np.abs(np.roots(poly)).max() >= 1.0:
            return d
    return None


def test_delay_instability_poles_agree_with_simulation(capsys):
    from types import SimpleNamespace

    from modelfirst.diagrams.registry import get_scenario
    from modelfirst.diagrams.scenarios.control import _pendulum_design

    out = run_json(capsys, "run", "delay-instability")
    m = out["metrics"]
    assert m["critical_delay_sim_s"] == m["critical_delay_s"]  # same sample
    # The scenario's design (its LQR), the critical delay found independently.
    p = SimpleNamespace(**get_scenario("delay-instability").resolve({}))
    _, _, Ad, Bd, K = _pendulum_design(p)
    d_crit = critical_delay_by_polynomial(Ad, Bd, K)
    assert m["critical_delay_steps"] == d_crit == 22  # README: 22 samples at 1/128 s
    assert m["critical_delay_s"] == d_crit * p.period
    # The continuous delay margin of the same loop predicts it to within a sample or two.
    analysis = run_json(capsys, "analyze", "delay-instability")
    assert analysis["critical_delay_s"] == m["critical_delay_s"]
    assert abs(analysis["margins"]["delay_s"] - m["critical_delay_s"]) < 2 * m["period_s"]


@pytest.mark.parametrize("name", LOOPS)
def test_analyze_json_shape(capsys, name, tmp_path):
    out = run_json(capsys, "analyze", name, "--out", str(tmp_path))
    for key in (
        "scenario",
        "poles",
        "stable",
        "controllable",
        "observable",
        "uncontrollable_modes",
        "unobservable_modes",
    ):
        assert key in out, key
    assert out["stable"] is True
    assert all({"re", "im", "damping", "natural_frequency"} <= set(p) for p in out["poles"])
    if name != "luenberger-motor":
        assert {"gain_db", "phase_deg", "delay_s"} <= set(out["margins"])
    page = (tmp_path / "report.html").read_text()
    assert page.count("data:image/png;base64,") >= 2


def test_analyze_motor_p_closed_form(capsys):
    out = run_json(capsys, "analyze", "motor-p")
    assert [p["re"] for p in out["poles"]] == [pytest.approx(-15.0)]
    # L = b Kp/(s + a): |L| = 1 at ω = √((bKp)² − a²) = √75, phase margin 180° − atan(ω/a).
    w = np.sqrt(75.0)
    assert out["margins"]["gain_crossover_rad_s"] == pytest.approx(w)
    assert out["margins"]["phase_deg"] == pytest.approx(180 - np.rad2deg(np.arctan(w / 5)))
    assert out["step"]["static_error_ratio"] == pytest.approx(1 / 3, rel=1e-3)


def test_analyze_rejects_scenarios_without_a_loop(capsys):
    assert main(["analyze", "motor-step"]) == 2
    err = capsys.readouterr().err
    assert "scenario 'motor-step' defines no loop; valid:" in err and "cartpole-lqr" in err


def test_every_loop_scenario_is_registered_with_its_loop():
    table = scenarios()
    assert all(table[name].loop is not None for name in LOOPS)
