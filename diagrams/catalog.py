"""Every scenario and benchmark by name, with what ``modelfirst list`` and ``--help`` show.

This is the one place a scenario's metadata lives: its name, the module that
implements it (``modelfirst.diagrams.scenarios.<module>``), its description, its
default parameters (``--set key=value`` overrides them; values are parsed by the
default's type), the metrics it must report, its kind (``run``; ``plan``: also for
``modelfirst plan``, reports a path; ``hw``: also for ``modelfirst hw``) and whether it
has a loop for ``modelfirst analyze``. The module registers the function that runs it
(``@register("name", loop=...)``, :mod:`modelfirst.diagrams.registry`) and is imported
only when the scenario runs: this file imports nothing heavy, so listing the scenarios
or printing the help never imports Drake.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

KINDS = ("run", "plan", "hw")
VEHICLES = ("rover", "copter", "motor")


@dataclass(frozen=True)
class Entry:
    """One scenario's metadata (see the module docstring)."""

    name: str
    module: str
    description: str
    metrics: tuple[str, ...]
    parameters: Any = field(default_factory=dict)
    kind: str = "run"
    analyze: bool = False
    roa: bool = False  # a region-of-attraction loop (``modelfirst analyze NAME --roa``)
    vehicle: str | None = None  # kind "hw": the vehicle profile (rover, copter, motor)
    board_options: tuple[str, ...] = ()  # parameters the simulated board takes too (hw)

    def __post_init__(self):
        object.__setattr__(self, "parameters", MappingProxyType(dict(self.parameters)))
        if self.kind not in KINDS:
            raise ValueError(f"scenario {self.name!r}: unknown kind {self.kind!r}; valid: {KINDS}")
        if (self.kind == "hw") != (self.vehicle in VEHICLES):
            raise ValueError(
                f"scenario {self.name!r}: a hw scenario names its vehicle, one of {VEHICLES}, "
                f"and no other does; found {self.vehicle!r}"
            )


BENCHMARKS = {
    "plants": "plant dynamics and simulation: batch numpy vs per-state Drake, Python vs C++",
    "planners": "grid A* vs scipy Dijkstra and heapq A*; OMPL sampling planners",
    "mpc": "MPC QP solvers (ours, daqp, proxsuite, OSQP, Clarabel) on one closed loop's QPs",
    "safety": "pure pursuit, CBF filter (vs OSQP, Clarabel), DWA steps; nav-grid-20 speed",
    "roa": "SOS regions of attraction (ours, alternations) vs Drake's RegionOfAttraction",
    "hw": "MAVLink bridge step and loop jitter in the paced loop vs a pymavlink round trip",
    "cli": "start-up of modelfirst --help and list vs importing pydrake.systems.framework",
}
"""``modelfirst bench NAME``: the benchmarks of :mod:`modelfirst.diagrams.benchmarks`."""

NAV_PARAMETERS = dict(
    duration=30.0,
    controller="pursuit",  # or "dwa"
    lookahead=0.3,
    period=0.05,  # the course's 20 Hz
    v_max=0.3,
    robot_radius=0.15,
    margin=0.05,
    corner_radius=0.3,
    cbf=True,
    cbf_gain=2.0,
    collision_monitor=True,
    safety_period=1.0 / 64.0,  # the filter, smoother, watchdog and monitor
    plant="cascade",  # or "kinematic" (the Unicycle plant, no inner loop)
)
"""The navigation stack's parameters (:mod:`modelfirst.diagrams.navigation`)."""

NAV_METRICS = (
    "goal_reached",
    "collisions",
    "min_clearance_m",
    "max_cross_track_error_m",
    "duration_s",
    "filter_active_fraction",
)

PENDULUM_LQR = dict(period=1.0 / 128.0, q_theta=10.0, q_theta_dot=1.0, r=0.1)

SWING_PARAMETERS = dict(duration=20.0, gain=1.0, r=1.0, theta0=0.05)

MPC_PARAMETERS = dict(duration=6.0, period=1.0 / 64.0, horizon=30, r=0.1, solver="daqp")

PLAN_PARAMETERS = dict(
    connectivity=8,
    corner_radius=0.3,
    v_max=0.5,
    a_max=1.0,
    omega_max=2.0,
    car_min_radius=0.3 / math.tan(math.pi / 6),
)

CAR_PARAMETERS = dict(
    wheelbase=0.3,
    steering_max_deg=30.0,
    car_radius=0.2,
    start_x=1.0,
    start_y=1.0,
    start_theta=0.0,
    goal_x=9.0,
    goal_y=9.0,
    goal_theta=math.pi / 2,
    max_time=1.0,  # [s] wall-clock budget
    max_checks=0,  # collision checks budget (0: none; deterministic for a seed)
    seed=0,
)


SCENARIOS: tuple[Entry, ...] = (
    Entry(
        "diffdrive-circle",
        module="kinematics",
        description=(
            "Differential drive with wheel-motor lag on a constant (v, ω): the circle of radius "
            "v/ω, with quantising encoders and exact-arc odometry riding along."
        ),
        metrics=(
            "radius_m",
            "expected_radius_m",
            "closure_error_m",
            "odometry_position_error_m",
            "odometry_heading_error_rad",
        ),
        parameters={
            "v": 0.3,
            "omega": 0.6,
            "laps": 1.0,
            "wheel_radius": 0.033,
            "track_width": 0.16,
            "motor_time_constant": 0.05,
            "ticks_per_rev": 1024,
        },
    ),
    Entry(
        "odometry-uncertainty",
        module="kinematics",
        description=(
            "Course exercise 1: 500 runs of 'straight 2 m' with a random ±2 % error on each wheel"
            " at every step; lateral spread grows much faster than longitudinal."
        ),
        metrics=("lateral_std_m", "longitudinal_std_m", "lateral_to_longitudinal_ratio"),
        parameters={
            "runs": 500,
            "distance": 2.0,
            "step": 0.05,
            "wheel_error": 0.02,
            "wheel_radius": 0.033,
            "track_width": 0.16,
            "ticks_per_rev": 1024,
            "seed": 0,
        },
    ),
    Entry(
        "trapezoid-profile",
        module="kinematics",
        description=(
            "Course exercise 2: trapezoidal velocity profile (accelerate, cruise, decelerate, "
            "stop exactly) and the triangular case, from a Drake TrajectorySource."
        ),
        metrics=(
            "final_position_m",
            "peak_velocity_m_s",
            "duration_s",
            "triangular_final_position_m",
            "triangular_peak_velocity_m_s",
            "triangular_duration_s",
        ),
        parameters={"distance": 1.0, "short_distance": 0.2, "v_max": 0.5, "a_max": 1.0},
    ),
    Entry(
        "ackermann-min-radius",
        module="kinematics",
        description=(
            "Course challenge ★ (3): car at full lock (the request exceeds φ_max and is "
            "saturated); minimum turning radius from the simulated circle and from L/tan φ_max."
        ),
        metrics=("min_turning_radius_m", "min_turning_radius_formula_m"),
        parameters={
            "wheelbase": 0.3,
            "steering_max_deg": 30.0,
            "requested_steering_deg": 45.0,
            "v": 0.5,
        },
    ),
    Entry(
        "arm-kinematics",
        module="kinematics",
        description=(
            "2-link planar arm: FK∘IK on random reachable targets (both elbows), Jacobian vs "
            "finite differences, MultibodyPlant FK agreement, unreachable target rejected, and a "
            "Meshcat move from the elbow-down to the elbow-up solution."
        ),
        metrics=(
            "max_fk_ik_error_m",
            "max_jacobian_error",
            "multibody_fk_error_m",
            "reach_min_m",
            "reach_max_m",
            "unreachable_rejected",
        ),
        parameters={"duration": 2.0, "link1": 1.0, "link2": 0.8, "targets": 200, "seed": 0},
    ),
    Entry(
        "motor-step",
        module="kinematics",
        description=(
            "Open-loop voltage step on the first-order motor ω̇ = −aω + bu; time constant and "
            "static gain identified from the response (63 % crossing) against 1/a and b/a."
        ),
        metrics=(
            "time_constant_s",
            "time_constant_expected_s",
            "static_gain",
            "static_gain_expected",
        ),
        parameters={"duration": 2.0, "a": 5.0, "b": 10.0, "voltage": 1.0},
    ),
    Entry(
        "motor-p",
        module="control",
        analyze=True,
        description=(
            "Course exercise 1: P speed control of ω̇ = −aω + bu (a = 5 s⁻¹, b = 10). Closed-loop"
            " pole −(a + b Kp): τ = 1/(a + b Kp), static error a/(a + b Kp)."
        ),
        metrics=(
            "time_constant_s",
            "time_constant_expected_s",
            "static_error_ratio",
            "static_error_ratio_expected",
        ),
        parameters={"duration": 1.0, "a": 5.0, "b": 10.0, "kp": 1.0, "reference": 1.0},
    ),
    Entry(
        "motor-pi",
        module="control",
        analyze=True,
        description=(
            "Course exercise 1 (PI): zero static error (Theorem 3); characteristic polynomial s² "
            "+ (a + b Kp)s + b Ki, Ki chosen for the requested damping ζ."
        ),
        metrics=(
            "ki",
            "damping_ratio",
            "natural_frequency_rad_s",
            "static_error_ratio",
            "overshoot_percent",
            "second_order_overshoot_percent",
        ),
        parameters={"duration": 1.0, "a": 5.0, "b": 10.0, "kp": 1.0, "zeta": 0.7, "reference": 1.0},
    ),
    Entry(
        "pendulum-pole-placement",
        module="control",
        analyze=True,
        description=(
            "Course exercise 2: θ̈ = θ + u is unstable (poles ±1); u = −k1θ − k2θ̇ places the θ "
            "poles at −2, −3 (k1 = 7, k2 = 5); then all four poles with cart feedback."
        ),
        metrics=("k1", "k2", "open_loop_unstable_pole", "k_x", "k_x_dot", "k_theta", "k_theta_dot"),
        parameters={
            "duration": 8.0,
            "theta_pole_1": -2.0,
            "theta_pole_2": -3.0,
            "pole_1": -1.0,
            "pole_2": -2.0,
            "pole_3": -3.0,
            "pole_4": -4.0,
            "theta0": 0.1,
        },
    ),
    Entry(
        "pid-discrete-tuning",
        module="control",
        analyze=True,
        description=(
            "Course exercise 3: discrete PID with anti-windup on the saturated discrete motor, "
            "gains from a grid search minimising Σ|e| with overshoot and final-error penalties; "
            "the winner must reach 95 % in under 40 steps without overshooting 5 %."
        ),
        metrics=("kp", "ki", "kd", "steps_to_95_percent", "overshoot_percent", "cost"),
        parameters={
            "reference": 100.0,
            "steps": 300,
            "kp_grid": (0.1, 0.2, 0.3, 0.5, 0.8, 1.2),
            "ki_grid": (0.0, 0.01, 0.02, 0.05, 0.1),
            "kd_grid": (0.0, 0.1, 0.5),
        },
    ),
    Entry(
        "luenberger-motor",
        module="control",
        analyze=True,
        description=(
            "Course exercise 4: the two-state motor (ω, i) measured by ω only; a discrete "
            "Luenberger observer (gain by duality) recovers the current from a wrong guess."
        ),
        metrics=(
            "steps_to_converge",
            "final_current_error_a",
            "observer_pole_1",
            "observer_pole_2",
        ),
        parameters={
            "period": 1.0 / 64.0,
            "voltage": 6.0,
            "steps": 200,
            "observer_pole_1": 0.5,
            "observer_pole_2": 0.6,
            "omega0": 0.5,
            "current0": 1.0,
        },
    ),
    Entry(
        "cartpole-lqr",
        module="control",
        analyze=True,
        roa=True,
        description=(
            "Challenge ★★ (1): LQR designed on the linearised cart-pole, applied to the nonlinear"
            " plant with |u| ≤ u_max; the largest initial angle it recovers, by bisection."
        ),
        metrics=("basin_half_width_rad", "k_x", "k_theta", "k_x_dot", "k_theta_dot"),
        parameters={
            "duration": 10.0,
            "u_max": 10.0,
            "q_x": 1.0,
            "q_theta": 1.0,
            "q_x_dot": 1.0,
            "q_theta_dot": 1.0,
            "r": 1.0,
            "bisection_steps": 10,
        },
    ),
    Entry(
        "pendulum-kalman",
        module="control",
        analyze=True,
        description=(
            "Challenge ★★ (2): only the angle is measured (σ = 0.01 rad). Discrete LQR on an "
            "extended Kalman filter's estimate vs on a raw numerical derivative of the angle."
        ),
        metrics=(
            "rms_angle_error_kalman_rad",
            "rms_angle_error_derivative_rad",
            "rms_control_kalman",
            "rms_control_derivative",
            "rms_velocity_error_kalman",
            "rms_velocity_error_derivative",
            "nis_mean",
        ),
        parameters={
            "duration": 5.0,
            "sigma": 0.01,
            "theta0": 0.1,
            "u_max": 30.0,
            "process_noise": 1e-4,
            "seed": 0,
            **PENDULUM_LQR,
        },
    ),
    Entry(
        "delay-instability",
        module="control",
        analyze=True,
        description=(
            "Challenge ★★ (3): discrete LQR on the pendulum with a measurement delay. The delay "
            "adds d copies of the state; the critical delay from the poles vs from simulation "
            "with Drake's DiscreteTimeDelay in the loop."
        ),
        metrics=("critical_delay_s", "critical_delay_steps", "critical_delay_sim_s", "period_s"),
        parameters={"duration": 6.0, "theta0": 0.02, "max_steps": 60, **PENDULUM_LQR},
    ),
    Entry(
        "bang-bang",
        module="optimal",
        description=(
            "Challenge ★★★ (1): ẍ = u, |u| ≤ 1 from (x₀, 0) to the origin. Bang-bang on the "
            "switching curve x = −½ẋ|ẋ| (one switch, time 2√x₀) vs a saturated LQR."
        ),
        metrics=("time_to_origin_s", "time_optimal_s", "lqr_time_to_origin_s", "switches"),
        parameters={"duration": 12.0, "x0": 3.0, "u_max": 1.0, "tolerance": 1e-2},
    ),
    Entry(
        "pendulum-swingup",
        module="optimal",
        analyze=True,
        roa=True,
        description=(
            "Challenge ★★★ (3): a pendulum with a torque too weak to lift it (u_max < m g l) "
            "pumps energy, u = sat(k (E_top − E) θ̇), then an LQR catches it near the top "
            "(hysteresis 0.3 / 0.6 rad)."
        ),
        metrics=("time_to_balance_s", "max_abs_u", "mode_switches"),
        parameters={"u_max": 3.0, "q": (10.0, 1.0), **SWING_PARAMETERS},
    ),
    Entry(
        "cartpole-swingup",
        module="optimal",
        analyze=True,
        roa=True,
        description=(
            "Challenge ★★★ (3): the cart-pole swung up by the course's energy law on the cart "
            "acceleration, a = k (E − E_top) θ̇ cos θ (partial feedback linearisation), then LQR."
        ),
        metrics=("time_to_balance_s", "max_abs_u", "mode_switches"),
        parameters={"u_max": 20.0, "q": (10.0, 10.0, 1.0, 1.0), **SWING_PARAMETERS},
    ),
    Entry(
        "cartpole-mpc",
        module="optimal",
        description=(
            "Constrained linear MPC (|u| ≤ u_max, |x| ≤ x_max soft, Riccati terminal cost, "
            "daqp, exact) on the nonlinear cart-pole, started near the track limit; every applied "
            "input checked against Clarabel's solve of the same QP."
        ),
        metrics=(
            "max_abs_u",
            "max_abs_x",
            "final_angle_error_rad",
            "solve_time_median_ms",
            "steps_fallback",
            "max_u_error_vs_exact",
        ),
        parameters={
            "u_max": 10.0,
            "x_max": 1.0,
            "q": (10.0, 10.0, 1.0, 1.0),
            "x0": 0.6,
            "v0": 1.5,
            "theta0": 0.3,
            **MPC_PARAMETERS,
        },
    ),
    Entry(
        "pendulum-mpc",
        module="optimal",
        description=("Constrained linear MPC for the torque-limited pendulum near the top."),
        metrics=(
            "max_abs_u",
            "final_angle_error_rad",
            "solve_time_median_ms",
            "steps_fallback",
            "max_u_error_vs_exact",
        ),
        parameters={
            "u_max": 5.0,
            "x_max": math.inf,
            "q": (10.0, 1.0),
            "x0": 0.0,
            "theta0": 0.4,
            **MPC_PARAMETERS,
        },
    ),
    Entry(
        "mpc-solvers",
        module="optimal",
        description=(
            "Challenge ★★★ (2): the pendulum MPC as a QP in the input sequence (|u| ≤ u_max), "
            "solved along a closed-loop run by our FISTA (accelerated projected gradient) and our"
            " ADMM, against OSQP, daqp and an exact interior-point solve: error, iterations, "
            "time per step against the 20 ms budget."
        ),
        metrics=(
            "fista_max_u_error",
            "admm_max_u_error",
            "osqp_max_u_error",
            "daqp_max_u_error",
            "fista_median_ms",
            "admm_median_ms",
            "osqp_median_ms",
            "steps_over_budget",
        ),
        parameters={
            "steps": 200,
            "horizon": 30,
            "period": 1.0 / 64.0,
            "u_max": 5.0,
            "theta0": 0.4,
            "budget_ms": 20.0,
            "r": 0.1,
            "q": (10.0, 1.0),
        },
    ),
    Entry(
        "robot-mpc",
        module="optimal",
        description=(
            "LTV MPC for the differential-drive robot tracking the grid-20 plan (A*, string "
            "pulling, arcs, timing): linearised along the reference each step, with limits on v, "
            "ω and their accelerations; started off the path."
        ),
        metrics=(
            "max_tracking_error_m",
            "rms_tracking_error_m",
            "max_abs_v",
            "max_abs_omega",
            "steps_fallback",
        ),
        parameters={
            "horizon": 20,
            "period": 1.0 / 32.0,
            "v_max": 0.6,
            "omega_max": 2.5,
            "a_max": 1.5,
            "alpha_max": 6.0,
            "offset_y": 0.05,
            "offset_theta": 0.2,
        },
    ),
    Entry(
        "grid-20",
        module="planning",
        kind="plan",
        description=(
            "Course exercise 3: 20×20 grid of 10 cm cells, robot radius 15 cm + 5 cm margin "
            "(2-cell inflation), A* 8-connected with the octile heuristic, string pulling, arcs, "
            "feasibility for a unicycle and a car, timed trajectory."
        ),
        metrics=("path_cost_m", "expansions", "inflation_cells", "smoothed_length_m", "duration_s"),
        parameters={
            "robot_radius": 0.15,
            "margin": 0.05,
            "start_x": 0.25,
            "start_y": 0.25,
            "goal_x": 1.75,
            "goal_y": 1.75,
            **PLAN_PARAMETERS,
        },
    ),
    Entry(
        "grid-large",
        module="planning",
        kind="plan",
        description=(
            "A 1000×1000 map (100 m at 10 cm) of seeded random circular obstacles: the same "
            "pipeline at scale (see `modelfirst bench planners` for A* against scipy)."
        ),
        metrics=("path_cost_m", "expansions", "inflation_cells", "smoothed_length_m", "duration_s"),
        parameters={
            "obstacles": 400,
            "seed": 0,
            "robot_radius": 0.25,
            "margin": 0.05,
            "start_x": 1.0,
            "start_y": 1.0,
            "goal_x": 99.0,
            "goal_y": 99.0,
            **PLAN_PARAMETERS,
        },
    ),
    Entry(
        "arm-rrt",
        module="planning",
        kind="plan",
        description=(
            "Challenge ★ (1): a 2-link arm planned in its C-space SO(2)² (angles wrap) with OMPL;"
            " exact motion validation, simplification, densified re-check; the C-space with the "
            "tree and the path, 10 poses in the workspace, a Meshcat animation."
        ),
        metrics=("path_length_rad", "collision_checks", "colliding_states_in_densified_path"),
        parameters={
            "planner": "rrtconnect",
            "link1": 1.0,
            "link2": 0.8,
            "half_width": 0.03,
            "start_q1": 0.0,
            "start_q2": -0.5,
            "goal_q1": 0.5,
            "goal_q2": 1.5,
            "max_time": 1.0,
            "max_checks": 0,
            "seed": 0,
        },
    ),
    Entry(
        "car-dubins",
        module="planning",
        kind="plan",
        description=(
            "Challenge ★ (2): the Ackermann car (L = 0.3 m, φ_max = 30°) planned with Dubins "
            "curves (forward only) around obstacles."
        ),
        metrics=("path_length_m", "free_space_length_m", "colliding_states_in_densified_path"),
        parameters={**CAR_PARAMETERS},
    ),
    Entry(
        "car-reeds-shepp",
        module="planning",
        kind="plan",
        description=("Challenge ★ (2): the same car allowed to reverse: Reeds–Shepp curves, RRT*."),
        metrics=(
            "path_length_m",
            "free_space_length_m",
            "colliding_states_in_densified_path",
            "reverse_fraction",
        ),
        parameters={**CAR_PARAMETERS},
    ),
    Entry(
        "car-kinodynamic",
        module="planning",
        kind="plan",
        description=(
            "Kinodynamic RRT for the Ackermann car: OMPL control planning with our plant's "
            "dynamics as the propagator and (v, φ) limits as the control space; the controls are "
            "re-simulated on the Drake plant and checked."
        ),
        metrics=(
            "success",
            "replay_error_m",
            "max_abs_steering_rad",
            "colliding_states_in_replay",
            "goal_error_m",
        ),
        parameters={
            "v_max": 1.0,
            "goal_tolerance": 0.3,
            **{k: v for k, v in CAR_PARAMETERS.items() if k != "max_checks"}
            | {
                "max_time": 30.0,
                "max_propagations": 0,  # calls of the state propagator (0: no budget)
                "goal_x": 8.5,
                "goal_y": 5.0,
                "goal_theta": math.pi / 2,
            },
        },
    ),
    Entry(
        "nav-grid-20",
        module="navigation",
        description=(
            "Course exercise 3 end to end: the 20×20 grid (10 cm cells, robot radius 15 cm + 5 cm"
            " margin) planned with A* on the inflated map, string-pulled and filleted, followed "
            "by pure pursuit at 20 Hz with L_d = 0.3 m, through the CBF filter, the velocity "
            "smoother, the command watchdog and the collision monitor, on the differential "
            "drive with its 1 kHz wheel-speed PI loop (cascade)."
        ),
        metrics=NAV_METRICS,
        parameters=NAV_PARAMETERS,
    ),
    Entry(
        "nav-replan",
        module="navigation",
        description=(
            "The grid-20 stack with obstacles the map lacks: they appear on the planned path "
            "during the run, the robot sees them within 1 m, the grid replanner searches again "
            "from where the robot is and pure pursuit follows the new path to the goal."
        ),
        metrics=(*NAV_METRICS, "replans"),
        parameters=NAV_PARAMETERS | {"duration": 40.0},
    ),
    Entry(
        "ackermann-pursuit",
        module="navigation",
        description=(
            "Challenge ★ (2): pure pursuit on the Ackermann car, φ = arctan(2 L sin α / L_d) "
            "saturated at φ_max, along a Reeds-Shepp path with a cusp (a reverse segment "
            "followed in reverse), L = 0.3 m, φ_max = 30°."
        ),
        metrics=(
            "goal_reached",
            "max_abs_steering_rad",
            "steering_max_rad",
            "max_cross_track_error_m",
            "cusps",
            "duration_s",
        ),
        parameters={
            "duration": 40.0,
            "lookahead": 0.4,
            "period": 0.05,
            "v_max": 0.4,
            "wheelbase": 0.3,
            "steering_max_deg": 30.0,
            "turning_radius": 0.8,
            "goal_x": 2.0,
            "goal_y": 1.5,
            "goal_theta_deg": 180.0,
        },
    ),
    Entry(
        "dwa-corridor",
        module="navigation",
        description=(
            "The dynamic window through a cluttered corridor (8 m × 1.6 m, seeded circles): "
            "20 × 20 (v, ω) samples, 1 s rollouts, score = heading + clearance + speed, with "
            "hysteresis against switching between near-equal candidates."
        ),
        metrics=("goal_reached", "collisions", "min_clearance_m", "switches", "duration_s"),
        parameters={
            "duration": 60.0,
            "obstacles": 10,
            "seed": 3,
            "v_max": 0.5,
            "robot_radius": 0.15,
            "hysteresis": 0.05,
        },
    ),
    Entry(
        "cbf-crossing",
        module="safety",
        description=(
            "A nominal go-to-goal controller that drives straight through obstacles (circles, a "
            "polygon, a wall segment); the CBF safety filter (unicycle, look-ahead point) keeps "
            "the robot out with a minimal change of command."
        ),
        metrics=(
            "goal_reached",
            "collisions",
            "min_clearance_m",
            "margin_m",
            "filter_active_fraction",
            "collisions_without_filter",
        ),
        parameters={"duration": 25.0, "v_max": 0.4, "gain": 1.0, "margin": 0.05, "seed": 0},
    ),
    Entry(
        "cbf-moving-obstacle",
        module="safety",
        description=(
            "An obstacle crossing the robot's way at constant, known velocity: the filter's "
            "barrier carries its motion (∂h/∂t) and the robot yields, then goes on to the goal."
        ),
        metrics=("goal_reached", "collisions", "min_clearance_m", "filter_active_fraction"),
        parameters={"duration": 20.0, "v_max": 0.4, "obstacle_speed": 0.3, "margin": 0.05},
    ),
    Entry(
        "watchdog-stop",
        module="safety",
        description=(
            "The command stream stops mid-run (the controller dies); the watchdog sees no fresh "
            "command within 0.2 s and brakes to v = 0 at its deceleration limit, then resumes "
            "when commands return."
        ),
        metrics=("stop_time_s", "expected_stop_time_s", "stopped", "resumed"),
        parameters={
            "duration": 6.0,
            "v": 0.4,
            "stop_at": 2.0,
            "resume_at": 4.5,
            "timeout": 0.2,
            "decel": 1.0,
        },
    ),
    Entry(
        "collision-monitor",
        module="safety",
        description=(
            "An obstacle appears in front of the robot: first inside the slowdown zone (speed "
            "scaled), then inside the stop zone (zero), independently of the controller; the "
            "approach zone slows the robot so that the time to collision stays ≥ 1.2 s."
        ),
        metrics=("slowdown_ratio_measured", "stopped", "min_clearance_m", "collisions"),
        parameters={"duration": 8.0, "v": 0.3},
    ),
    Entry(
        "safety-montecarlo",
        module="safety",
        description=(
            "1000 seeded random worlds (circles) with random nominal commands, with and without "
            "the CBF filter (batch form, unicycle in numpy), in parallel processes or on a Dask "
            "cluster (executor=dask, or dask=tcp://HOST:PORT for a running scheduler) with a "
            "progress bar; identical results on any executor: no collision with the filter."
        ),
        metrics=(
            "worlds",
            "collisions_with_filter",
            "collisions_without_filter",
            "min_clearance_m",
            "relaxed_steps",
        ),
        parameters={
            "worlds": 1000,
            "obstacles": 8,
            "steps": 400,
            "seed": 0,
            "workers": 2,
            "executor": "process",  # analysis.montecarlo.make_executor spec
        },
    ),
    Entry(
        "rover-nav",
        module="hardware",
        kind="hw",
        vehicle="rover",
        description=(
            "The nav-grid-20 stack (A*, pure pursuit at 20 Hz, CBF filter, smoother, watchdog, "
            "collision monitor; the map in the rover's local frame, armed at the start) on "
            "the Unicycle plant with `run`, or through the rover bridge with `modelfirst hw "
            "rover-nav` (the simulated board by default)."
        ),
        metrics=NAV_METRICS,
        parameters={k: v for k, v in NAV_PARAMETERS.items() if k != "plant"}
        | {"safety_period": 0.02},  # on the session's 10 ms tick
    ),
    Entry(
        "rover-square",
        module="hardware",
        kind="hw",
        vehicle="rover",
        description=(
            "Drive a square with the waypoint follower: on the Unicycle plant with `run`, or "
            "through the rover bridge with `modelfirst hw rover-square` (the same ports). "
            "steering=car: a car-steered rover (L = 0.3 m, 30°, R_min 0.52 m), which "
            "cannot turn on the spot, flies arcs within its turning radius."
        ),
        metrics=("corners_reached", "max_corner_error_m", "distance_m"),
        parameters={"duration": 16.0, "side": 1.0, "v_max": 0.3, "steering": "skid"},
        board_options=("steering",),
    ),
    Entry(
        "motor-identify",
        module="hardware",
        kind="hw",
        vehicle="motor",
        description=(
            "Step the motor (board) and fit a first-order-plus-delay model — gain, time constant,"
            " delay — from the logged speed (Smith's two-point method)."
        ),
        metrics=("gain", "time_constant_s", "delay_s"),
        parameters={"duration": 3.5, "voltage": 6.0, "step_time": 1.5},
    ),
    Entry(
        "motor-speed-control",
        module="hardware",
        kind="hw",
        vehicle="motor",
        description=(
            "A PI speed loop designed from the identified model (IMC tuning: Kp = τ/(K(λ + θ)), "
            "Ki = Kp/τ) at 100 Hz, against the motor (board)."
        ),
        metrics=("kp", "ki", "overshoot_percent", "settling_time_s", "static_error_ratio"),
        parameters={
            "duration": 4.0,
            "reference": 10.0,
            "step_time": 1.5,
            "gain": 2.0,
            "time_constant": 0.2,
            "delay": 0.03,
            "closed_loop_time_constant": 0.1,
        },
    ),
    Entry(
        "copter-velocity",
        module="hardware",
        kind="hw",
        vehicle="copter",
        description=(
            "Take off, fly a velocity pattern (a square, up and down, a yaw turn), land: on the "
            "MulticopterVelocity plant with `run`, or through the copter bridge (ArduPilot GUIDED"
            " or PX4 OFFBOARD: `--set autopilot=px4`) with `modelfirst hw copter-velocity`."
        ),
        metrics=(
            "max_altitude_m",
            "velocity_error_rms",
            "square_closure_m",
            "yaw_turn_rad",
            "final_altitude_m",
        ),
        parameters={
            "duration": 34.0,
            "autopilot": "ardupilot",
            "altitude": 2.0,
            "speed": 1.0,
            "leg": 3.0,
        },
    ),
)
