"""Kinematics scenarios of the course (module L21, part 01 and exercises 1–2)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource

from modelfirst.analysis.fit import fit_circle, fit_first_order_step
from modelfirst.diagrams.registry import ScenarioResult, register
from modelfirst.planners.profiles import TrapezoidalProfile
from modelfirst.systems.plants import (
    Ackermann,
    DcMotor,
    MakePlanarArmMultibody,
    PlanarArm,
    Unicycle,
    UnreachableError,
)
from modelfirst.systems.sensors import WheelOdometry, odometry_step
from modelfirst.systems.simulation import LOG_PERIOD, run_open_loop
from modelfirst.systems.visualizers import (
    MakeArmPainter,
    MakeMobileBasePainter,
    paint_path,
    set_top_view,
)


def _xy_figure(title, curves, *, equal=True):
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for label, (xy, style) in curves.items():
        ax.plot(xy[:, 0], xy[:, 1], style, label=label)
    ax.set(xlabel="x [m]", ylabel="y [m]", title=title)
    if equal:
        ax.set_aspect("equal")
    ax.grid(True)
    ax.legend()
    return fig


@register("diffdrive-circle")
def diffdrive_circle(p, session):
    robot = Unicycle(
        wheel_radius=p.wheel_radius,
        track_width=p.track_width,
        motor_time_constant=p.motor_time_constant,
    )
    if p.omega == 0.0 or p.laps <= 0.0:
        raise ValueError(f"omega must be non-zero and laps > 0; found {p.omega}, {p.laps}")
    t_final = p.laps * 2.0 * np.pi / abs(p.omega)
    radius = p.v / p.omega
    if session.meshcat is not None:
        circle = np.linspace(0, 2 * np.pi, 200)
        paint_path(
            session.meshcat,
            np.column_stack([radius * np.sin(circle), radius * (1 - np.cos(circle))]),
        )
        set_top_view(
            session.meshcat,
            -abs(radius) - 0.3,
            abs(radius) + 0.3,
            -0.3 - abs(radius),
            2 * abs(radius) + 0.3,
        )

    def odometry(builder, plant):
        encoders = builder.AddSystem(WheelOdometry(robot, ticks_per_rev=p.ticks_per_rev))
        builder.Connect(plant.GetOutputPort("wheel_speeds"), encoders.get_input_port())
        return {"odometry": encoders.GetOutputPort("pose")}

    logs = run_open_loop(
        robot,
        [p.v, p.omega],
        t_final,
        session=session,
        logged=("pose", "wheel_speeds"),
        painter=lambda meshcat: MakeMobileBasePainter(meshcat, radius=0.5 * p.track_width + 0.02),
        extra=odometry,
    )
    t, pose = logs["pose"]
    _, odo = logs["odometry"]
    settled = t > 5.0 * p.motor_time_constant
    _, fitted = fit_circle(pose[settled, :2])
    # A logged estimate is the one of the encoders' previous sample (Drake publishes
    # before the update at the same instant): compare it with the truth then.
    period = WheelOdometry.DEFAULT_PERIOD
    stamp = period * (np.ceil(t[-1] / period - 1e-9) - 1.0)
    truth = np.array([np.interp(stamp, t, pose[:, i]) for i in range(3)])
    heading_error = np.angle(np.exp(1j * (odo[-1, 2] - truth[2])))
    metrics = {
        "radius_m": fitted,
        "expected_radius_m": abs(radius),
        "closure_error_m": float(np.linalg.norm(pose[-1, :2] - pose[0, :2])),
        "odometry_position_error_m": float(np.linalg.norm(odo[-1, :2] - truth[:2])),
        "odometry_heading_error_rad": float(abs(heading_error)),
    }
    fig_path = _xy_figure(
        "Ground truth and encoder odometry",
        {"truth": (pose[:, :2], "-"), "odometry": (odo[:, :2], "--")},
    )
    fig_w, ax = plt.subplots(figsize=(6, 3))
    ax.plot(t, logs["wheel_speeds"][1])
    ax.set(xlabel="t [s]", ylabel="wheel speed [rad/s]", title="Wheel speeds (first-order lag)")
    ax.legend(["left", "right"])
    ax.grid(True)
    return ScenarioResult(metrics, {"Path": fig_path, "Wheel speeds": fig_w})


@register("odometry-uncertainty")
def odometry_uncertainty(p, session):
    rng = np.random.default_rng(p.seed)
    ticks = p.step / (2 * np.pi * p.wheel_radius) * p.ticks_per_rev
    poses = np.zeros((p.runs, 3))
    steps = round(p.distance / p.step)
    geometry = dict(
        ticks_per_rev=p.ticks_per_rev, wheel_radius=p.wheel_radius, track_width=p.track_width
    )
    for k in range(steps):
        errors = 1.0 + rng.normal(0.0, p.wheel_error, size=(p.runs, 2))
        poses = odometry_step(poses, ticks * errors[:, 0], ticks * errors[:, 1], **geometry)
        session.progress((k + 1) / steps, "odometry Monte Carlo")
    lateral, longitudinal = poses[:, 1].std(), poses[:, 0].std()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.scatter(poses[:, 0], poses[:, 1], s=4, alpha=0.5)
    ax.set(xlabel="x (longitudinal) [m]", ylabel="y (lateral) [m]", title="Final positions")
    ax.set_aspect("equal")
    ax.grid(True)
    return ScenarioResult(
        {
            "lateral_std_m": float(lateral),
            "longitudinal_std_m": float(longitudinal),
            "lateral_to_longitudinal_ratio": float(lateral / longitudinal),
        },
        {"Final positions": fig},
    )


def _simulate_profile(profile: TrapezoidalProfile, session):
    """Log the source for the motion plus 0.25 s of rest; peak speed also at the breaks."""
    trajectory = profile.trajectory()
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(trajectory, output_derivative_order=1))
    logger = LogVectorOutput(source.get_output_port(), builder, LOG_PERIOD)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    session.simulate(diagram, context, profile.duration + 0.25, label="profile", steps=10)
    log = logger.FindLog(context)
    breaks = np.asarray(trajectory.get_segment_times())
    peak = max(
        np.abs(log.data()[1]).max(),
        max(abs(trajectory.EvalDerivative(b, 1)[0, 0]) for b in breaks),
    )
    return log.sample_times(), log.data(), float(peak)


@register("trapezoid-profile")
def trapezoid_profile(p, session):
    metrics, fig = {}, plt.figure(figsize=(7, 4))
    ax_pos, ax_vel = fig.subplots(2, 1, sharex=True)
    for prefix, distance in (("", p.distance), ("triangular_", p.short_distance)):
        profile = TrapezoidalProfile(distance, p.v_max, p.a_max)
        t, data, peak = _simulate_profile(profile, session)
        metrics[f"{prefix}final_position_m"] = float(data[0, -1])
        metrics[f"{prefix}peak_velocity_m_s"] = peak
        metrics[f"{prefix}duration_s"] = profile.duration
        label = f"d = {distance} m ({'triangular' if profile.triangular else 'trapezoidal'})"
        ax_pos.plot(t, data[0], label=label)
        ax_vel.plot(t, data[1], label=label)
    ax_pos.set(ylabel="position [m]")
    ax_vel.set(xlabel="t [s]", ylabel="velocity [m/s]")
    for ax in (ax_pos, ax_vel):
        ax.grid(True)
        ax.legend()
    return ScenarioResult(metrics, {"Velocity profiles": fig})


@register("ackermann-min-radius")
def ackermann_min_radius(p, session):
    car = Ackermann(wheelbase=p.wheelbase, steering_max=np.deg2rad(p.steering_max_deg))
    radius = car.min_turning_radius
    t_final = 2 * np.pi * radius / abs(p.v)
    if session.meshcat is not None:
        set_top_view(session.meshcat, -radius - 0.3, radius + 0.3, -0.3, 2 * radius + 0.3)
    logs = run_open_loop(
        car,
        [p.v, np.deg2rad(p.requested_steering_deg)],
        t_final,
        session=session,
        logged=("pose",),
        painter=lambda meshcat: MakeMobileBasePainter(meshcat, radius=0.5 * p.wheelbase),
    )
    _, pose = logs["pose"]
    _, fitted = fit_circle(pose[:, :2])
    fig = _xy_figure(f"Full lock, R = {fitted:.4f} m", {"rear axle": (pose[:, :2], "-")})
    return ScenarioResult(
        {"min_turning_radius_m": fitted, "min_turning_radius_formula_m": radius},
        {"Full-lock circle": fig},
    )


@register("arm-kinematics")
def arm_kinematics(p, session):
    arm = PlanarArm(link_lengths=(p.link1, p.link2))
    rng = np.random.default_rng(p.seed)
    r_min, r_max = arm.reach
    radii = np.sqrt(rng.uniform(r_min**2, r_max**2, p.targets))
    angles = rng.uniform(-np.pi, np.pi, p.targets)
    targets = np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])
    solutions = np.array([arm.inverse_kinematics(target) for target in targets])
    fk = arm.forward_kinematics(solutions)
    fk_error = np.abs(fk - targets[:, None, :]).max()

    q = rng.uniform(-np.pi, np.pi, (p.targets, 2))
    eps = 1e-6
    numeric = np.stack(
        [
            (arm.forward_kinematics(q + eps * e) - arm.forward_kinematics(q - eps * e)) / (2 * eps)
            for e in np.eye(2)
        ],
        axis=-1,
    )
    jac_error = np.abs(arm.jacobian(q) - numeric).max()

    multibody = MakePlanarArmMultibody(arm)
    mb_context = multibody.CreateDefaultContext()
    tip = multibody.GetFrameByName("tip")
    mb_errors = []
    for qi in q[:20]:
        multibody.SetPositions(mb_context, qi)
        p_tip = tip.CalcPoseInWorld(mb_context).translation()[:2]
        mb_errors.append(np.abs(p_tip - arm.forward_kinematics(qi)).max())
    try:
        arm.inverse_kinematics([r_max * 1.01, 0.0])
        rejected = False
    except UnreachableError:
        rejected = True

    start, goal = solutions[0]
    if session.meshcat is not None:
        set_top_view(session.meshcat, -r_max - 0.2, r_max + 0.2, -r_max - 0.2, r_max + 0.2)
        run_open_loop(
            arm,
            (goal - start) / p.duration,
            p.duration,
            session=session,
            x0=start,
            painter=lambda meshcat: MakeArmPainter(meshcat, arm),
        )
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for r in (r_min, r_max):
        circle = np.linspace(0, 2 * np.pi, 200)
        ax.plot(r * np.cos(circle), r * np.sin(circle), "k:", lw=1)
    for qs, style, label in ((start, "-o", "elbow down"), (goal, "--o", "elbow up")):
        pts = arm.joint_positions(qs)
        ax.plot(pts[:, 0], pts[:, 1], style, label=label)
    ax.plot(*targets[0], "r*", ms=12, label="target")
    ax.set(xlabel="x [m]", ylabel="y [m]", title="Workspace and both IK solutions")
    ax.set_aspect("equal")
    ax.grid(True)
    ax.legend()
    return ScenarioResult(
        {
            "max_fk_ik_error_m": float(fk_error),
            "max_jacobian_error": float(jac_error),
            "multibody_fk_error_m": float(max(mb_errors)),
            "reach_min_m": r_min,
            "reach_max_m": r_max,
            "unreachable_rejected": rejected,
        },
        {"Workspace": fig},
    )


@register("motor-step")
def motor_step(p, session):
    motor = DcMotor(a=p.a, b=p.b)
    logs = run_open_loop(motor, [p.voltage], p.duration, session=session)
    t, omega = logs["state"]
    fit = fit_first_order_step(t, omega[:, 0], step_size=p.voltage)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t, omega[:, 0], label="ω(t)")
    ax.axvline(fit.time_constant, color="k", ls=":", label=f"τ = {fit.time_constant * 1e3:.1f} ms")
    ax.axhline((1 - np.exp(-1)) * omega[-1, 0], color="grey", ls=":", label="63.2 %")
    ax.set(xlabel="t [s]", ylabel="ω [rad/s]", title="Voltage step")
    ax.grid(True)
    ax.legend()
    return ScenarioResult(
        {
            "time_constant_s": fit.time_constant,
            "time_constant_expected_s": motor.time_constant,
            "static_gain": fit.gain,
            "static_gain_expected": p.b / p.a,
        },
        {"Step response": fig},
    )
