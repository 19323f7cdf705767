"""Scenarios and the CLI: metrics against closed forms, JSON shape, reports, errors."""

import base64
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from modelfirst.diagrams.cli import main
from modelfirst.diagrams.registry import get_scenario

FOUNDATION = {
    "odometry-uncertainty",
    "trapezoid-profile",
    "ackermann-min-radius",
    "diffdrive-circle",
    "arm-kinematics",
    "motor-step",
}


def run_json(capsys, *argv):
    assert main(["run", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_list_json_names_every_scenario(capsys):
    assert main(["list", "--json"]) == 0
    table = json.loads(capsys.readouterr().out)
    assert FOUNDATION <= {row["name"] for row in table}
    assert all(row["description"] and row["metrics"] for row in table)


def test_odometry_uncertainty_against_the_random_walk_closed_form(capsys):
    out = run_json(capsys, "odometry-uncertainty")
    assert out["parameters"]["runs"] == 500
    m, p = out["metrics"], out["parameters"]
    s, sigma, w = p["step"], p["wheel_error"], p["track_width"]
    n = round(p["distance"] / s)
    # Small-angle oracle: heading is a random walk with step s·σ·√2/W and y = Σ s·θ
    # (midpoint heading), so Var y = (s²σ√2/W)² Σ (m + ½)²; x adds s(e_L + e_R)/2.
    lateral = s * s * sigma * np.sqrt(2) / w * np.sqrt(sum((k + 0.5) ** 2 for k in range(n)))
    longitudinal = s * sigma / np.sqrt(2) * np.sqrt(n)
    # 500 samples: a std estimate has 3.2 % standard error; 10 % is 3σ. The small-angle
    # longitudinal oracle omits the cos θ term (≈ +6 % here): 15 %.
    assert m["lateral_std_m"] == pytest.approx(lateral, rel=0.10)
    assert m["longitudinal_std_m"] == pytest.approx(longitudinal, rel=0.15)
    assert m["lateral_to_longitudinal_ratio"] > 5


def test_odometry_uncertainty_is_reproducible_from_its_seed(capsys):
    first = run_json(capsys, "odometry-uncertainty", "--set", "runs=50")
    second = run_json(capsys, "odometry-uncertainty", "--set", "runs=50")
    other = run_json(capsys, "odometry-uncertainty", "--set", "runs=50", "--set", "seed=1")
    assert first["metrics"] == second["metrics"] != other["metrics"]


def test_trapezoid_profile_metrics(capsys):
    m = run_json(capsys, "trapezoid-profile")["metrics"]
    assert m["final_position_m"] == pytest.approx(1.0, abs=1e-12)
    assert m["peak_velocity_m_s"] == pytest.approx(0.5, abs=1e-12)
    assert m["duration_s"] == pytest.approx(2.5)
    assert m["triangular_final_position_m"] == pytest.approx(0.2, abs=1e-12)
    assert m["triangular_peak_velocity_m_s"] == pytest.approx(np.sqrt(0.2), abs=1e-12)
    assert m["triangular_duration_s"] == pytest.approx(2 * np.sqrt(0.2))


def test_ackermann_min_radius_is_l_over_tan_phi_max(capsys):
    m = run_json(capsys, "ackermann-min-radius")["metrics"]
    # The radius of the simulated full-lock circle against the closed form L / tan φ_max
    # (the scenario's `*_formula_m` restates that formula from its parameters).
    assert m["min_turning_radius_m"] == pytest.approx(0.3 / np.tan(np.pi / 6), rel=1e-6)


def test_diffdrive_circle_without_lag_closes(capsys):
    m = run_json(capsys, "diffdrive-circle", "--set", "motor_time_constant=0")["metrics"]
    assert m["radius_m"] == pytest.approx(0.5, rel=1e-6)
    assert m["closure_error_m"] < 1e-4
    # 1024 ticks on a 33 mm wheel: 0.2 mm per tick.
    assert m["odometry_position_error_m"] < 2 * (2 * np.pi * 0.033 / 1024)


def test_diffdrive_circle_with_lag_keeps_the_radius_and_falls_behind(capsys):
    m = run_json(capsys, "diffdrive-circle")["metrics"]
    assert m["radius_m"] == pytest.approx(0.5, rel=1e-6)
    # A first-order lag of τ delays the motion by τ: the robot stops ≈ v·τ short.
    assert m["closure_error_m"] == pytest.approx(0.3 * 0.05, rel=0.1)


def test_arm_kinematics_metrics(capsys):
    m = run_json(capsys, "arm-kinematics")["metrics"]
    assert m["max_fk_ik_error_m"] < 1e-12
    assert m["max_jacobian_error"] < 1e-8
    assert m["multibody_fk_error_m"] < 1e-12
    assert (m["reach_min_m"], m["reach_max_m"]) == pytest.approx((0.2, 1.8))
    assert m["unreachable_rejected"] is True


def test_motor_step_time_constant_is_one_over_a(capsys):
    out = run_json(capsys, "motor-step", "--set", "a=8", "--set", "b=4")
    m = out["metrics"]
    # 63.2 % crossing interpolated in a 1/256 s log: ~1e-4 relative.
    assert m["time_constant_s"] == pytest.approx(1 / 8, rel=1e-3)
    assert m["static_gain"] == pytest.approx(0.5, rel=1e-4)
    assert out["parameters"]["a"] == 8.0


def test_report_is_self_contained_and_replay_is_written(tmp_path, capsys):
    out = run_json(capsys, "ackermann-min-radius", "--out", str(tmp_path))
    page = (tmp_path / "report.html").read_text()
    assert Path(out["report"]) == tmp_path / "report.html"
    assert json.loads((tmp_path / "result.json").read_text())["metrics"] == out["metrics"]
    assert "data:image/png;base64," in page
    # Offline: no script, stylesheet or image is fetched from the network.
    assert not re.search(r"(src|href)=[\"']https?://", page)
    replay = (tmp_path / "replay.html").read_text()
    # StaticHtml embeds the scene as base64 msgpack commands; one is the animation.
    commands = [base64.b64decode(c) for c in re.findall(r"base64,(g[A-Za-z0-9+/=]+)", replay)]
    assert any(b"set_animation" in c and b"robot/rod0" in c for c in commands)


def test_unknown_scenario_and_parameter_list_valid_names(capsys):
    assert main(["run", "cartpol"]) == 2
    error = capsys.readouterr().err
    assert "unknown scenario 'cartpol'; valid:" in error and "motor-step" in error
    assert main(["run", "motor-step", "--set", "gain=3"]) == 2
    assert "unknown parameter 'gain' for scenario 'motor-step'; valid: a, b, duration" in (
        capsys.readouterr().err
    )
    assert main(["run", "motor-step", "--set", "a=fast"]) == 2
    assert "parameter 'a' expects float (default 5.0); found 'fast'" in capsys.readouterr().err
    assert main(["run", "motor-step", "--set", "a"]) == 2
    assert "--set expects key=value" in capsys.readouterr().err


def test_unknown_benchmark_lists_valid_names(capsys):
    assert main(["bench", "planets"]) == 2
    assert (
        "unknown benchmark 'planets'; valid: cli, hw, mpc, planners, plants"
        in capsys.readouterr().err
    )


def test_bad_parameter_values_surface_as_errors(capsys):
    assert main(["run", "motor-step", "--set", "a=-1"]) == 2
    assert "a must be finite and > 0; found -1.0" in capsys.readouterr().err


def test_registry_api_matches_cli():
    scenario = get_scenario("motor-step")
    params, result = scenario.run({"a": 10.0})
    assert params["a"] == 10.0
    # The time constant measured on the simulated step, against the closed form 1/a (not
    # the scenario's `time_constant_expected_s`, which is 1/a computed from the parameter).
    assert result.metrics["time_constant_s"] == pytest.approx(1 / 10.0, rel=1e-3)


def test_console_script_is_installed():
    exe = Path(sys.executable).with_name("modelfirst")
    done = subprocess.run([str(exe), "list", "--json"], capture_output=True, text=True, check=True)
    assert "motor-step" in {row["name"] for row in json.loads(done.stdout)}
