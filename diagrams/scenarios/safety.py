r"""Safety scenarios (course notes L21, §04 Sécurité): each layer assumes the one above it
can be wrong.

* ``cbf-crossing`` — a go-to-goal controller (:class:`GoToGoal`) that drives straight
  through a circle, a polygon and a wall segment; the CBF safety filter
  (:class:`~modelfirst.systems.safety.cbf.SafetyFilter`, :class:`UnicycleCbf` on a
  look-ahead point) keeps the robot out with the smallest change of command, and the same
  run without the filter counts the contacts the nominal controller makes.
* ``cbf-moving-obstacle`` — a disc crosses the robot's way at a known velocity (the
  filter's barrier carries :math:`\partial_t h`): the robot yields, then reaches the goal.
* ``watchdog-stop`` — the command stream stops mid-run; the
  :class:`~modelfirst.systems.safety.watchdog.CommandWatchdog` brakes to v = 0 at its
  deceleration limit, at the time its sampled law gives in closed form, and resumes.
* ``collision-monitor`` — an obstacle appears in front of the robot: the monitor's
  slowdown zone halves the speed, its approach zone keeps 1.2 s to collision, its stop
  zone stops the robot.
* ``safety-montecarlo`` — random worlds and random nominal commands, the unicycle
  integrated in numpy on exact arcs, the filter in batch form
  (:meth:`~modelfirst.systems.safety.cbf.CbfFilter.filter_batch`), with and without the
  filter, in chunks on any executor (:mod:`modelfirst.analysis.montecarlo`: in process,
  a process pool, a Dask cluster; :func:`montecarlo_chunk` is the picklable task).

Clearances are measured from the logged poses and the exact shapes
(:func:`~modelfirst.diagrams.navigation.clearances`), independently of the blocks under
test; every scenario's ``data`` carries its obstacles (``NavWorld.as_json()``) so that
anyone can recheck them from ``arrays.npz``.
"""

from __future__ import annotations

import enum
import math
from types import SimpleNamespace

import matplotlib.pyplot as plt
import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from modelfirst.analysis.montecarlo import concatenate_chunks, make_executor, run_chunks
from modelfirst.diagrams.navigation import (
    NavWorld,
    clearances,
    collect_logs,
    collisions,
    filter_acting,
    replay_navigation,
)
from modelfirst.diagrams.registry import ScenarioResult, register
from modelfirst.planners.grid import OccupancyGrid
from modelfirst.systems.plants import Plant, Unicycle
from modelfirst.systems.safety.cbf import (
    CbfConfig,
    CbfFilter,
    CbfStatus,
    SafetyFilter,
    UnicycleCbf,
)
from modelfirst.systems.safety.collision_monitor import CollisionMonitor, MonitorStatus, Zone
from modelfirst.systems.safety.geometry import (
    MOVING_SIZE,
    MovingObstacleSource,
    Obstacles,
    signed_distances,
)
from modelfirst.systems.safety.watchdog import CommandStamp, CommandWatchdog, WatchdogStatus
from modelfirst.systems.validation import check_positive

PERIOD = 1.0 / 64.0
"""[s] period of the safety layers (filter, watchdog, stamp, monitor) and of the logs."""
ROBOT_RADIUS = 0.15  # [m] the robot's disc (the navigation stack's default)
CBF_LOOKAHEAD = 0.2
r"""[m] the filter's barrier point p ahead of the axle centre. In the point's velocity the
QP's cost is :math:`(\dot p_\parallel - v_{nom})^2 + (w/l^2)(\dot p_\perp - l\omega_{nom})^2`
(W = diag(1, w)): l² ≈ w (0.04 vs 0.05) makes it nearly isotropic, the single-integrator
CBF-QP, whose boundary equilibria (the robot stopped in front of an obstacle slightly off
its line) need the obstacle straight between p and where the nominal points. With
l = 0.1 (w/l² = 5) the go-to-goal robot of ``cbf-crossing`` stops at the first circle.
The price: the disc keeps ``margin`` + up to l when it passes an obstacle side-on."""
CBF_GAIN = 1.0  # [1/s] γ of α(h) = γ h
CBF_WEIGHTS = (1.0, 0.05)  # W = diag(1, 0.05): changing ω costs less than changing v
OMEGA_MAX = 2.0  # [rad/s] the nominal's and the filter's yaw-rate limit
GOAL_TOLERANCE = 0.05  # [m] the goal is reached when the centre ends this close
STILL_SPEED = 1e-3  # [m/s] below this over the last STILL_TIME the robot is at rest
STILL_TIME = 2.0  # [s]


# --- the nominal controller ------------------------------------------------------------


class GoToGoalStatus(enum.IntEnum):
    """Value of :class:`GoToGoal`'s ``status`` output."""

    DRIVING = 0
    GOAL_REACHED = 1  # within the tolerance: zero command
    INVALID_INPUT = 2  # non-finite pose: zero command


class GoToGoal(LeafSystem):
    r"""A go-to-goal law for a unicycle that ignores every obstacle: the nominal command a
    safety filter has to correct.

    .. pydrake_system::

        name: GoToGoal
        input_ports:
        - pose
        output_ports:
        - command
        - status

    Ports: ``pose`` (x [m], y [m], θ [rad]); ``command`` (v [m/s], ω [rad/s]);
    ``status`` (a :class:`GoToGoalStatus`). Direct feedthrough, no state.

    With ρ the distance to the goal and α the bearing of the goal in the robot frame
    (wrapped to (−π, π]):

    .. math::

        v = \min(v_{max},\ k\rho),\qquad
        \omega = \mathrm{sat}_{\pm\omega_{max}}(k\,\alpha)

    and zero within ``tolerance`` of the goal; the gain ``k`` [1/s] is the same on both
    axes. Behind a filter on a look-ahead point l (QP weights diag(1, w)), the robot
    stops for good where the nominal's turn back to the goal balances the filter's turn
    away: on an obstacle's boundary with v = 0 and
    :math:`\omega_{nom}/v_{nom} = (l/w)\tan\varphi`, φ the angle between the heading and
    the obstacle's normal. A stiff heading gain finds these equilibria (k = 4 stops at
    the first circle of ``cbf-crossing``, which reports it as ``deadlock``).

    Parameters: ``goal`` (x, y) [m], ``v_max`` [m/s], ``gain`` k [1/s], ``omega_max``
    [rad/s], ``tolerance`` [m]. A non-finite pose gives the zero command (INVALID_INPUT).

    Example
    -------
    >>> controller = GoToGoal((6.0, 0.0), v_max=0.4, gain=1.0)
    >>> controller.law([0.0, 0.0, 0.0])
    (array([0.4, 0. ]), <GoToGoalStatus.DRIVING: 0>)
    """

    def __init__(self, goal, *, v_max, gain, omega_max=OMEGA_MAX, tolerance=1e-3):
        super().__init__()
        self.goal = np.asarray(goal, float).reshape(2)
        if not np.all(np.isfinite(self.goal)):
            raise ValueError(f"goal must be finite; found {self.goal}")
        self.v_max = check_positive("v_max", v_max)
        self.gain = check_positive("gain", gain)
        self.omega_max = check_positive("omega_max", omega_max)
        self.tolerance = check_positive("tolerance", tolerance, allow_zero=True)
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self.DeclareVectorOutputPort("command", 2, self._calc_command)
        self.DeclareVectorOutputPort("status", 1, self._calc_status)

    def law(self, pose) -> tuple[np.ndarray, GoToGoalStatus]:
        """The command and status at ``pose``."""
        x, y, theta = np.asarray(pose, float).reshape(3)
        if not np.all(np.isfinite((x, y, theta))):
            return np.zeros(2), GoToGoalStatus.INVALID_INPUT
        dx, dy = self.goal[0] - x, self.goal[1] - y
        rho = math.hypot(dx, dy)
        if rho <= self.tolerance:
            return np.zeros(2), GoToGoalStatus.GOAL_REACHED
        alpha = math.remainder(math.atan2(dy, dx) - theta, 2.0 * math.pi)
        v = min(self.v_max, self.gain * rho)
        omega = min(max(self.gain * alpha, -self.omega_max), self.omega_max)
        return np.array([v, omega]), GoToGoalStatus.DRIVING

    def _calc_command(self, context, output):
        output.SetFromVector(self.law(self._pose.Eval(context))[0])

    def _calc_status(self, context, output):
        output.SetFromVector([float(self.law(self._pose.Eval(context))[1])])


# --- worlds ----------------------------------------------------------------------------

CROSSING_START = (0.0, 0.0, 0.0)
CROSSING_GOAL = (5.5, 0.0)
CROSSING_CIRCLE = (1.2, 0.15, 0.3)  # (x, y, r) [m]: 0.15 m left of the line
CROSSING_POLYGON = ((2.45, -0.15), (2.95, -0.1), (2.9, 0.35), (2.5, 0.33))
CROSSING_WALL = ((4.0, -0.25), (4.4, 0.6))  # 0.94 m, slanted 65° across the line
CROSSING_JITTER = 0.03  # [m] each obstacle moves by a seeded U(±0.03)² from the layout
CROSSING_BOUNDS = (-0.5, 6.0, -1.25, 1.0)  # [m] x0, x1, y0, y1 of the displayed map


def _grid(obstacles: Obstacles, bounds, resolution=0.05) -> OccupancyGrid:
    """The shapes rasterised on a grid (display and Meshcat only: every metric uses the
    exact shapes). A segment marks the cells it passes within half a diagonal of."""
    x0, x1, y0, y1 = bounds
    grid = OccupancyGrid.from_shapes(
        (x1 - x0, y1 - y0),
        resolution=resolution,
        circles=obstacles.circles,
        polygons=obstacles.polygons,
        origin=(x0, y0),
    )
    if not len(obstacles.segments):
        return grid
    centres = grid.cell_centres()
    d, _ = signed_distances(centres.reshape(-1, 2), Obstacles(segments=obstacles.segments))
    wall = (d.min(axis=1) <= resolution / math.sqrt(2.0)).reshape(grid.shape)
    return OccupancyGrid(grid.occupied | wall, resolution, grid.origin)


def crossing_world(seed: int) -> NavWorld:
    """The ``cbf-crossing`` world: start (0, 0, 0), goal (5.5, 0) and, across the straight
    line between them, a circle, a polygon and a wall segment, each slightly off the
    line (so that the CBF-QP's boundary equilibria are not on the robot's way), jittered
    by a seeded draw of at most ``CROSSING_JITTER`` per axis."""
    rng = np.random.default_rng(seed)
    shift = rng.uniform(-CROSSING_JITTER, CROSSING_JITTER, (3, 2))
    circle = np.array(CROSSING_CIRCLE)
    circle[:2] += shift[0]
    obstacles = Obstacles(
        circles=[circle],
        polygons=[np.array(CROSSING_POLYGON) + shift[1]],
        segments=[np.array(CROSSING_WALL) + shift[2]],
    )
    return NavWorld(_grid(obstacles, CROSSING_BOUNDS), obstacles, CROSSING_START, CROSSING_GOAL)


MOVING_START = (0.0, 0.0, 0.0)
MOVING_GOAL = (5.0, 0.0)
MOVING_CROSSING_X = 2.5  # [m] where the disc crosses the robot's line
MOVING_RADIUS = 0.3  # [m]
MOVING_BOUNDS = (-0.5, 5.5, -1.5, 1.5)


def moving_world(obstacle_speed: float, v_max: float) -> NavWorld:
    """The ``cbf-moving-obstacle`` world: a disc of radius 0.3 m crosses the line
    y = 0 at x = 2.5 m going +y at ``obstacle_speed``, timed to be there when the nominal
    robot (straight at ``v_max`` from x = 0) is: without a filter, a head-on collision."""
    check_positive("obstacle_speed", obstacle_speed)
    t_cross = MOVING_CROSSING_X / check_positive("v_max", v_max)
    circle = (MOVING_CROSSING_X, -obstacle_speed * t_cross, MOVING_RADIUS)
    grid = _grid(Obstacles(), MOVING_BOUNDS)
    return NavWorld(
        grid,
        Obstacles(),
        MOVING_START,
        MOVING_GOAL,
        moving=[circle],
        velocities=[(0.0, obstacle_speed)],
    )


# --- the shielded loop -----------------------------------------------------------------


def cbf_model(v_max: float) -> UnicycleCbf:
    """The filter's model of the robot: disc of ``ROBOT_RADIUS``, barrier point
    ``CBF_LOOKAHEAD`` ahead, −v_max ≤ v ≤ v_max, |ω| ≤ ``OMEGA_MAX``."""
    return UnicycleCbf(
        radius=ROBOT_RADIUS, lookahead=CBF_LOOKAHEAD, v_min=-v_max, v_max=v_max, omega_max=OMEGA_MAX
    )


def run_go_to_goal(
    world: NavWorld, p, session, *, shield: bool, label: str, weights=CBF_WEIGHTS
) -> dict:
    """Simulate :class:`GoToGoal` (``p.v_max``, gain ``p.gain`` or 1) on
    ``Plant(Unicycle())`` from ``world.start`` for ``p.duration`` [s], through a sampled
    :class:`SafetyFilter` (period ``PERIOD``, margin ``p.margin``, QP ``weights``) when
    ``shield``.
    Returns :func:`collect_logs` (every ``PERIOD``): ``t``, ``pose``, ``nominal`` and
    ``command`` (what the plant received over the next period), and with the filter
    ``status`` and ``min_barrier``."""
    builder = DiagramBuilder()
    robot = builder.AddNamedSystem("robot", Plant(Unicycle(), count_input_faults=True))
    nominal = builder.AddNamedSystem(
        "nominal",
        GoToGoal(world.goal, v_max=p.v_max, gain=getattr(p, "gain", 1.0), tolerance=1e-3),
    )
    pose = robot.GetOutputPort("pose")
    builder.Connect(pose, nominal.GetInputPort("pose"))
    command = nominal.GetOutputPort("command")
    logs = {"pose": LogVectorOutput(pose, builder, PERIOD)}
    logs["nominal"] = LogVectorOutput(command, builder, PERIOD)
    if shield:
        slots = world.dynamic_count
        config = CbfConfig(alpha=CBF_GAIN, margin=p.margin, weights=weights)
        cbf = builder.AddNamedSystem(
            "cbf",
            SafetyFilter(
                cbf_model(p.v_max),
                obstacles=world.obstacles,
                max_moving=slots,
                config=config,
                period=PERIOD,
            ),
        )
        builder.Connect(pose, cbf.GetInputPort("state"))
        builder.Connect(command, cbf.GetInputPort("command"))
        if slots:
            circles, velocities, appear = world.dynamic_circles()
            source = builder.AddNamedSystem(
                "obstacles", MovingObstacleSource(circles, velocities, appear=appear)
            )
            builder.Connect(source.get_output_port(), cbf.GetInputPort("obstacles"))
        command = cbf.GetOutputPort("safe_command")
        logs["status"] = LogVectorOutput(cbf.GetOutputPort("status"), builder, PERIOD)
        logs["min_barrier"] = LogVectorOutput(cbf.GetOutputPort("min_barrier"), builder, PERIOD)
    builder.Connect(command, robot.GetInputPort("command"))
    logs["command"] = LogVectorOutput(command, builder, PERIOD)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    robot.GetMyMutableContextFromRoot(context).SetContinuousState(np.asarray(world.start, float))
    session.simulate(diagram, context, p.duration, label=label, steps=max(1, round(p.duration)))
    held = ("status", "min_barrier", "command") if shield else ()
    return collect_logs(logs, context, held)


def look_ahead_points(pose, lookahead=CBF_LOOKAHEAD) -> np.ndarray:
    """The filter's barrier point of each pose (T, 3) -> (T, 2) [m]."""
    pose = np.asarray(pose, float)
    return pose[:, :2] + lookahead * np.column_stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])])


def _goal_metrics(world: NavWorld, logs, clearance) -> dict:
    """Goal, arrival time, contacts, clearance, filter activity (up to the arrival) and
    whether the robot ended at rest short of the goal (a CBF-QP deadlock)."""
    t, pose = logs["t"], logs["pose"]
    distance = np.hypot(*(pose[:, :2] - world.goal).T)
    reached = bool(distance[-1] <= GOAL_TOLERANCE)
    arrived = np.flatnonzero(distance <= GOAL_TOLERANCE)
    until = arrived[0] + 1 if reached else len(t)
    recent = t >= t[-1] - STILL_TIME
    speed = np.abs(logs["command"][recent, 0]).max()
    metrics = {
        "goal_reached": reached,
        "duration_s": float(t[arrived[0]]) if reached else float("nan"),
        "final_distance_to_goal_m": float(distance[-1]),
        "collisions": collisions(clearance),
        "min_clearance_m": float(clearance.min()),
        "deadlock": bool(not reached and speed < STILL_SPEED),
    }
    if "status" in logs:
        status = logs["status"][:until, 0]
        metrics["filter_active_fraction"] = float(np.mean(filter_acting(status)))
        metrics["relaxed_samples"] = int(
            np.count_nonzero(logs["status"][:, 0] == CbfStatus.RELAXED)
        )
        metrics["min_barrier_m"] = float(np.nanmin(logs["min_barrier"][:, 0]))
    return metrics


# --- figures ---------------------------------------------------------------------------


def draw_world(ax, world: NavWorld, t_end: float | None = None, snapshots=(), *, goal=True):
    """The exact shapes on ``ax``: circles, polygons, wall segments (grey), dynamic circles
    (magenta) at their positions at the ``snapshots`` times [s] (with their path up to
    ``t_end``), the start and (``goal``) the goal."""
    obstacles = world.obstacles
    for x, y, r in obstacles.circles:
        ax.add_patch(plt.Circle((x, y), r, color="0.55"))
    for vertices in obstacles.polygons:
        ax.add_patch(plt.Polygon(vertices, color="0.55"))
    for a, b in obstacles.segments:
        ax.plot([a[0], b[0]], [a[1], b[1]], color="0.35", lw=3, solid_capstyle="round")
    circles, velocities, appear = world.dynamic_circles()
    for (x, y, r), (vx, vy), t0 in zip(circles, velocities, appear, strict=True):
        if t_end is not None and np.any((vx, vy)):
            ax.plot([x, x + vx * t_end], [y, y + vy * t_end], "m:", lw=1)
        for k, time in enumerate(snapshots or (t0,)):
            if time < t0:
                continue
            centre = (x + vx * time, y + vy * time)
            ax.add_patch(plt.Circle(centre, r, color="m", alpha=0.25 if snapshots else 0.5))
            if snapshots:
                ax.annotate(f"{time:.1f} s", centre, fontsize=7, ha="center")
            if k == 0 and not snapshots and np.isfinite(t0) and t0 > 0:
                above = (centre[0], centre[1] + r + 0.05)
                ax.annotate(f"appears at {t0:.1f} s", above, fontsize=7, ha="center")
    ax.plot(*world.start[:2], "ks", ms=6)
    if goal:
        ax.plot(*world.goal, "g*", ms=12)
    ax.set(xlabel="x [m]", ylabel="y [m]")
    ax.set_aspect("equal")


def _shield_figures(world, filtered, unfiltered, clearance, clearance_free, margin, title,
                    *, snapshots=(), others=()):  # fmt: skip
    """Map with both runs and where the filter acted (the robot's disc at the
    ``snapshots`` times [s] with the dynamic obstacles, or now and then), ``others`` runs
    (label, pose) dotted; commands nominal vs safe; clearance vs time with the margin."""
    figures = {}
    t = filtered["t"]
    fig, ax = plt.subplots(figsize=(11, 4.8))
    draw_world(ax, world, t[-1], snapshots)
    pose, free = filtered["pose"], unfiltered["pose"]
    ax.plot(free[:, 0], free[:, 1], "--", color="tab:red", lw=1, label="without the filter")
    for (label, other), colour in zip(others, ("tab:purple", "tab:brown"), strict=False):
        ax.plot(other[:, 0], other[:, 1], ":", color=colour, lw=1.5, label=label)
    ax.plot(pose[:, 0], pose[:, 1], color="tab:blue", label="with the filter")
    point = look_ahead_points(pose)
    ax.plot(point[:, 0], point[:, 1], color="tab:cyan", lw=0.6, label="barrier point")
    active = filter_acting(filtered["status"][:, 0])
    ax.plot(pose[active, 0], pose[active, 1], ".", ms=3, color="tab:orange", label="filter acting")
    shown = (
        np.searchsorted(t, snapshots) if snapshots else np.linspace(0, len(t) - 1, 12).astype(int)
    )
    for k in np.minimum(shown, len(t) - 1):  # the disc, at the snapshots or now and then
        ax.add_patch(plt.Circle(pose[k, :2], ROBOT_RADIUS, fill=False, color="tab:blue", lw=0.7))
        if snapshots:
            ax.annotate(f"{t[k]:.1f} s", pose[k, :2] + (0, -0.3), fontsize=7, ha="center")
    x0, x1, y0, y1 = world.bounds
    ax.set(xlim=(x0, x1), ylim=(y0, y1), title=title)
    ax.legend(loc="lower right", fontsize=8)
    figures[f"{title}: map, robot with and without the filter"] = fig

    fig, (ax_v, ax_w) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for ax, k, unit in ((ax_v, 0, "v [m/s]"), (ax_w, 1, "ω [rad/s]")):
        ax.plot(t, filtered["nominal"][:, k], color="tab:red", alpha=0.7, label="nominal")
        ax.plot(t, filtered["command"][:, k], color="tab:blue", label="safe (filter output)")
        ax.fill_between(
            t, 0, 1, where=active, transform=ax.get_xaxis_transform(), color="tab:orange",
            alpha=0.12, lw=0, label="filter acting",
        )  # fmt: skip
        ax.set(ylabel=unit)
    ax_v.legend(fontsize=8)
    ax_v.set_title("Commands: nominal (go-to-goal) vs safe")
    ax_w.set(xlabel="t [s]")
    figures["Commands nominal vs safe"] = fig

    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, clearance, color="tab:blue", label="with the filter")
    ax.plot(unfiltered["t"], clearance_free, "--", color="tab:red", label="without the filter")
    ax.axhline(margin, color="k", ls=":", label=f"margin {margin:.2f} m")
    ax.axhline(0.0, color="k", lw=0.6)
    top = max(0.6, 3 * margin)
    ax.set(xlabel="t [s]", ylabel="clearance [m]", ylim=(min(-0.3, clearance_free.min()), top))
    ax.set_title("Clearance of the robot's disc to the nearest obstacle (exact shapes)")
    ax.legend(fontsize=8)
    figures["Clearance vs time"] = fig
    return figures


def _replay(session, world: NavWorld, t, pose, point, activity, plan):
    """Meshcat replay through :func:`~modelfirst.diagrams.navigation.replay_navigation`:
    the map, dynamic obstacles, the robot with its ``point`` (green post)
    and ``activity`` (0/1: red post), ``plan`` (k, 2) drawn as the path."""
    logs = {
        "t": t,
        "pose": pose,
        "lookahead": point,
        "cbf_status": np.asarray(activity, float).reshape(-1, 1),
        "initial_path": np.asarray(plan, float),
        "paths": ((0.0, np.asarray(plan, float)),),  # no replanning
    }
    replay_navigation(session, world, SimpleNamespace(robot_radius=ROBOT_RADIUS), logs)


def _shielded_scenario(world, p, session, name, *, weights, title, snapshots=(), others=()):
    """Both runs (with ``weights``), metrics, figures, replay, arrays and data; ``others``
    = (label, weights) runs drawn on the map too (their poses in ``arrays`` as
    ``pose_other_<k>``)."""
    filtered = run_go_to_goal(world, p, session, shield=True, label=name, weights=weights)
    unfiltered = run_go_to_goal(world, p, session, shield=False, label=f"{name} (no filter)")
    extra = [
        (label, run_go_to_goal(world, p, session, shield=True, label=label, weights=w)["pose"])
        for label, w in others
    ]
    clearance = clearances(world, filtered["t"], filtered["pose"][:, :2], ROBOT_RADIUS)
    free = clearances(world, unfiltered["t"], unfiltered["pose"][:, :2], ROBOT_RADIUS)
    metrics = _goal_metrics(world, filtered, clearance)
    metrics["margin_m"] = p.margin
    metrics["collisions_without_filter"] = collisions(free)
    metrics["min_clearance_without_filter_m"] = float(free.min())
    figures = _shield_figures(
        world, filtered, unfiltered, clearance, free, p.margin, title,
        snapshots=snapshots, others=extra,
    )  # fmt: skip
    point = look_ahead_points(filtered["pose"])
    if session.meshcat is not None:
        active = filter_acting(filtered["status"][:, 0])
        line = np.array([world.start[:2], world.goal])
        _replay(session, world, filtered["t"], filtered["pose"], point, active, line)
    arrays = {
        "t": filtered["t"],
        "pose": filtered["pose"],
        "command_nominal": filtered["nominal"],
        "command_safe": filtered["command"],
        "status": filtered["status"][:, 0],
        "min_barrier": filtered["min_barrier"][:, 0],
        "lookahead_point": point,
        "clearance": clearance,
        "pose_without_filter": unfiltered["pose"],
        "clearance_without_filter": free,
        **{f"pose_other_{k}": pose for k, (_, pose) in enumerate(extra)},
    }
    model = cbf_model(p.v_max)
    data = {
        "world": world.as_json(),
        "robot_radius_m": ROBOT_RADIUS,
        "cbf": {
            "lookahead_m": CBF_LOOKAHEAD,
            "barrier_margin_m": model.margin + p.margin,
            "gain_per_s": CBF_GAIN,
            "weights": list(weights),
            "period_s": PERIOD,
            "v_limits_m_s": [model.v_min, model.v_max],
            "omega_max_rad_s": OMEGA_MAX,
        },
        "other_runs": [{"label": label, "weights": list(w)} for label, w in others],
    }
    return ScenarioResult(metrics, figures, data, arrays)


@register("cbf-crossing")
def cbf_crossing(p, session):
    """Go-to-goal (gain ``p.gain``) through a circle, a polygon and a wall, with and without
    the filter (W = diag(1, 0.05): it steers round); ``p.seed`` jitters the obstacles."""
    title = "CBF filter vs a go-to-goal that ignores the obstacles"
    world = crossing_world(p.seed)
    return _shielded_scenario(world, p, session, "cbf-crossing", weights=CBF_WEIGHTS, title=title)


YIELD_WEIGHTS = (1.0, 1.0)
"""W of ``cbf-moving-obstacle``: a change of ω costs as much as one of v, so the filter
slows the robot down and lets the disc pass (with ``CBF_WEIGHTS`` it steers away from
the disc, which is the disc's own direction: it crosses ahead of it — drawn for
comparison)."""


@register("cbf-moving-obstacle")
def cbf_moving_obstacle(p, session):
    """A disc crosses at ``p.obstacle_speed``: the filter makes the robot yield."""
    world = moving_world(p.obstacle_speed, p.v_max)
    y, vy = world.moving[0, 1], world.velocities[0, 1]
    crossing = -y / vy  # [s] the disc's centre on the robot's line
    result = _shielded_scenario(
        world, p, session, "cbf-moving-obstacle", weights=YIELD_WEIGHTS,
        title="CBF filter: a disc crosses the robot's way",
        snapshots=tuple(t for t in crossing + np.array([-3.0, 0.0, 3.0]) if 0 < t < p.duration),
        others=[("steering instead (W = diag(1, 0.05))", CBF_WEIGHTS)],
    )  # fmt: skip
    t, pose = result.arrays["t"], result.arrays["pose"]
    result.metrics["robot_x_when_obstacle_crosses_m"] = float(np.interp(crossing, t, pose[:, 0]))
    result.metrics["obstacle_crossing_time_s"] = float(crossing)
    result.metrics["max_lateral_deviation_m"] = float(np.abs(pose[:, 1]).max())
    return result


# --- watchdog-stop ---------------------------------------------------------------------


def watchdog_stop_time(timeout: float, v: float, decel: float, period: float) -> float:
    r"""Time [s] from the last fresh sample to v = 0 of :class:`CommandWatchdog` with a
    :class:`CommandStamp` at the same ``period`` T, in closed form.

    The watchdog sees a stamp one period late, so the first stale update is
    :math:`t_b = t_s + (\lfloor \tau/T \rfloor + 1)T`; its output there is already
    :math:`v - dT` and reads 0 after :math:`\lceil v/(dT) \rceil` braking updates:

    .. math::

        t_0 - t_s = T\big(\lfloor \tau/T \rfloor + \lceil v/(dT) \rceil\big)

    within one period of the continuous :math:`\tau + v/d`, below the watchdog's bound
    :math:`\tau + T + v/d`."""
    braking = math.ceil(v / (decel * period) - 1e-9)
    return period * (math.floor(timeout / period) + braking)


def watchdog_braking_distance(timeout: float, v: float, decel: float, period: float) -> float:
    """Distance [m] the robot covers from the last fresh sample to rest: v held until the
    first stale update, then one held step per braking update (v − j d T, j ≥ 1)."""
    held = math.floor(timeout / period) + 1
    steps = math.ceil(v / (decel * period) - 1e-9)
    ramp = sum(max(v - j * decel * period, 0.0) for j in range(1, steps))
    return period * (held * v + ramp)


@register("watchdog-stop")
def watchdog_stop(p, session):
    """A constant command (p.v, 0) through a stamp that stops sampling at ``p.stop_at`` and
    resumes at ``p.resume_at``; the watchdog (``p.timeout``, ``p.decel``) brakes."""
    for name in ("v", "timeout", "decel", "duration"):
        check_positive(name, getattr(p, name))
    if not 0.0 <= p.stop_at < p.resume_at < p.duration:
        raise ValueError(
            "watchdog-stop needs 0 <= stop_at < resume_at < duration; found "
            f"{p.stop_at}, {p.resume_at}, {p.duration}"
        )
    builder = DiagramBuilder()
    robot = builder.AddNamedSystem("robot", Plant(Unicycle(), count_input_faults=True))
    source = builder.AddNamedSystem("controller", ConstantVectorSource([p.v, 0.0]))
    stamp = builder.AddNamedSystem(
        "command_stamp",
        CommandStamp(2, period=PERIOD, stop_time=p.stop_at, resume_time=p.resume_at),
    )
    watchdog = builder.AddNamedSystem(
        "watchdog", CommandWatchdog(2, timeout=p.timeout, period=PERIOD, decel=(p.decel, 3.2))
    )
    builder.Connect(source.get_output_port(), stamp.GetInputPort("command"))
    for port in ("command", "stamp"):
        builder.Connect(stamp.GetOutputPort(port), watchdog.GetInputPort(port))
    builder.Connect(watchdog.GetOutputPort("command"), robot.GetInputPort("command"))
    logs = {
        "pose": LogVectorOutput(robot.GetOutputPort("pose"), builder, PERIOD),
        "nominal": LogVectorOutput(source.get_output_port(), builder, PERIOD),
        "stamp": LogVectorOutput(stamp.GetOutputPort("stamp"), builder, PERIOD),
        "command": LogVectorOutput(watchdog.GetOutputPort("command"), builder, PERIOD),
        "status": LogVectorOutput(watchdog.GetOutputPort("status"), builder, PERIOD),
    }
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    session.simulate(diagram, context, p.duration, label="watchdog-stop", steps=12)
    log = collect_logs(logs, context, held=("stamp", "command", "status"))
    t, pose = log["t"], log["pose"]
    v_out, stamps, status = log["command"][:, 0], log["stamp"][:, 0], log["status"][:, 0]
    # The last fresh command: the last sample the stream took before it stopped.
    last = float(stamps[t <= p.stop_at].max())
    # Measured on the robot: it is at rest over [t_k, t_k+1] when its pose does not move.
    still = np.concatenate([np.all(np.diff(pose, axis=0) == 0.0, axis=1), [False]])
    outage = (t > last) & (t < p.resume_at)
    rest = np.flatnonzero(outage & still)
    stopped = bool(len(rest)) and bool(np.all(still[rest[0] : np.flatnonzero(outage)[-1]]))
    t_rest = float(t[rest[0]]) if stopped else float("nan")
    # The watchdog's output reads zero from the same instant (the plant has no lag).
    zero = np.flatnonzero(outage & (v_out == 0.0))
    t_zero = float(t[zero[0]]) if len(zero) else float("nan")
    index = {time: k for k, time in enumerate(t)}
    braking = (
        float(np.hypot(*(pose[index[t_rest], :2] - pose[index[last], :2])))
        if stopped
        else float("nan")
    )
    back = np.flatnonzero((t >= p.resume_at) & ~still[: len(t)])
    back = back[back < len(t) - 1]
    speed = np.hypot(*np.diff(pose[:, :2], axis=0).T) / np.diff(t)
    resumed = bool(len(back)) and bool(np.allclose(speed[back[0] :], p.v, rtol=1e-9))
    expected = watchdog_stop_time(p.timeout, p.v, p.decel, PERIOD)
    metrics = {
        "stop_time_s": t_rest - last,
        "expected_stop_time_s": expected,
        "stop_time_watchdog_output_s": t_zero - last,
        "stop_time_continuous_s": p.timeout + p.v / p.decel,
        "stop_time_bound_s": p.timeout + PERIOD + p.v / p.decel,
        "stopped": stopped,
        "resumed": resumed,
        "resume_latency_s": float(t[back[0]] - p.resume_at) if resumed else float("nan"),
        "braking_distance_m": braking,
        "expected_braking_distance_m": watchdog_braking_distance(p.timeout, p.v, p.decel, PERIOD),
        "stale_updates": int(np.count_nonzero(status == WatchdogStatus.STALE)),
    }

    fig, (ax_v, ax_s) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ax_v.plot(t, log["nominal"][:, 0], color="tab:red", alpha=0.7, label="controller v")
    ax_v.step(t, v_out, where="post", color="tab:blue", label="watchdog output v (held)")
    ax_v.plot(t[1:], speed, ".", ms=2, color="k", label="robot speed (from its pose)")
    ax_v.axvspan(p.stop_at, p.resume_at, color="0.9", label="stream stopped")
    ax_v.axvline(last, color="k", lw=0.6, ls=":")
    if stopped:
        ax_v.axvline(t_rest, color="tab:green", lw=1, label=f"at rest after {t_rest - last:.4f} s")
    ax_v.axvline(last + expected, color="tab:purple", ls="--", lw=1, label="closed form")
    ax_v.set(ylabel="v [m/s]", title="Watchdog: the command stream stops, the robot brakes")
    ax_v.legend(fontsize=8, loc="center right")
    age = t - np.concatenate([[np.nan], stamps[:-1]])  # the stamp the update at t reads
    ax_s.plot(t, age, color="tab:blue", label="age of the command the watchdog sees [s]")
    ax_s.axhline(p.timeout, color="k", ls=":", label=f"timeout {p.timeout} s")
    ax_s.step(
        t,
        status * 0.1,
        where="post",
        color="tab:orange",
        label="status × 0.1 (1: STALE, 2: NEVER_RECEIVED)",
    )
    ax_s.set(xlabel="t [s]", ylabel="[s]", ylim=(-0.05, max(0.5, 2 * p.timeout)))
    ax_s.legend(fontsize=8)
    figures = {"Watchdog stop: speed and command age": fig}
    world = NavWorld(
        _grid(Obstacles(), (-0.5, pose[:, 0].max() + 0.5, -0.5, 0.5)),
        Obstacles(),
        (0.0, 0.0, 0.0),
        tuple(pose[-1, :2]),
    )
    if session.meshcat is not None:
        braking_now = status != WatchdogStatus.OK
        _replay(session, world, t, pose, pose[:, :2], braking_now, pose[:, :2])
    arrays = {
        "t": t,
        "pose": pose,
        "command_nominal": log["nominal"],
        "command_safe": log["command"],
        "stamp": stamps,
        "status": status,
    }
    data = {"world": world.as_json(), "last_fresh_sample_s": last, "period_s": PERIOD}
    return ScenarioResult(metrics, figures, data, arrays)


# --- collision-monitor -----------------------------------------------------------------

MONITOR_STOP = ROBOT_RADIUS + 0.05  # [m] stop-zone radius: 5 cm around the disc
MONITOR_SLOWDOWN = 0.6  # [m] slowdown-zone radius
MONITOR_RATIO = 0.5
MONITOR_TTC = 1.2  # [s] approach zone's time_before_collision (footprint: the robot disc)
MONITOR_OBSTACLE = (1.25, 0.0, 0.1)  # appears on the robot's line ...
MONITOR_APPEAR = 2.0  # [s] ... then: 0.4 m from the disc at v = 0.3 m/s


def monitor_zones() -> tuple[Zone, ...]:
    """Stop (disc of ``MONITOR_STOP``), slowdown to ``MONITOR_RATIO`` (disc of
    ``MONITOR_SLOWDOWN``), approach (the robot's disc, ``MONITOR_TTC``)."""
    return (
        Zone("stop", "stop", MONITOR_STOP),
        Zone("slowdown", "slowdown", MONITOR_SLOWDOWN, slowdown_ratio=MONITOR_RATIO),
        Zone("approach", "approach", ROBOT_RADIUS, time_before_collision=MONITOR_TTC),
    )


@register("collision-monitor")
def collision_monitor(p, session):
    """A constant command (p.v, 0) through the monitor; an obstacle appears ahead."""
    check_positive("v", p.v)
    check_positive("duration", p.duration)
    world = NavWorld(
        _grid(Obstacles(), (-0.5, 2.0, -0.75, 0.75)),
        Obstacles(),
        (0.0, 0.0, 0.0),
        (MONITOR_OBSTACLE[0], 0.0),
        unknown=[MONITOR_OBSTACLE],
        appear=[MONITOR_APPEAR],
    )
    zones = monitor_zones()
    builder = DiagramBuilder()
    robot = builder.AddNamedSystem("robot", Plant(Unicycle(), count_input_faults=True))
    source = builder.AddNamedSystem("controller", ConstantVectorSource([p.v, 0.0]))
    circles, velocities, appear = world.dynamic_circles()
    obstacles = builder.AddNamedSystem(
        "obstacles", MovingObstacleSource(circles, velocities, appear=appear)
    )
    monitor = builder.AddNamedSystem(
        "collision_monitor", CollisionMonitor(zones, max_moving=len(circles), period=PERIOD)
    )
    pose = robot.GetOutputPort("pose")
    builder.Connect(pose, monitor.GetInputPort("pose"))
    builder.Connect(source.get_output_port(), monitor.GetInputPort("command"))
    builder.Connect(obstacles.get_output_port(), monitor.GetInputPort("obstacles"))
    builder.Connect(monitor.GetOutputPort("command"), robot.GetInputPort("command"))
    logs = {
        "pose": LogVectorOutput(pose, builder, PERIOD),
        "nominal": LogVectorOutput(source.get_output_port(), builder, PERIOD),
        "command": LogVectorOutput(monitor.GetOutputPort("command"), builder, PERIOD),
        "status": LogVectorOutput(monitor.GetOutputPort("status"), builder, PERIOD),
    }
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    session.simulate(diagram, context, p.duration, label="collision-monitor", steps=16)
    log = collect_logs(logs, context, held=("command", "status"))
    t = log["t"]
    pose, v_in, v_out = log["pose"], log["nominal"][:, 0], log["command"][:, 0]
    status = log["status"][:, 0].round().astype(int)
    clearance = clearances(world, t, pose[:, :2], ROBOT_RADIUS)
    slowing = status == MonitorStatus.SLOWDOWN
    ratio = v_out[slowing] / v_in[slowing]
    moving = (v_out > 0.0) & np.isfinite(clearance)
    # The obstacle is on the robot's line: the gap is the distance to go before contact,
    # and v_out is held from t_k: gap / v_out is the time to collision the update left.
    ttc = clearance[moving] / v_out[moving]
    approach = status[moving] == MonitorStatus.APPROACH
    stop = np.flatnonzero(status == MonitorStatus.STOP)
    recent = t >= t[-1] - 1.0
    stopped = bool(
        len(stop)
        and np.all(v_out[stop[0] :] == 0.0)
        and np.ptp(pose[recent, 0]) == 0.0
        and np.ptp(pose[recent, 1]) == 0.0
    )
    changes = np.flatnonzero(np.diff(status)) + 1
    phases = [(MonitorStatus(status[0]).name, float(t[0]))] + [
        (MonitorStatus(status[k]).name, float(t[k])) for k in changes
    ]
    metrics = {
        "slowdown_ratio_measured": float(np.median(ratio)) if len(ratio) else float("nan"),
        "slowdown_ratio_spread": float(np.ptp(ratio)) if len(ratio) else float("nan"),
        "stopped": stopped,
        "min_clearance_m": float(clearance.min()),
        "collisions": collisions(clearance),
        "stop_gap_m": float(clearance[stop[0]]) if len(stop) else float("nan"),
        "min_time_to_collision_s": float(ttc.min()) if len(ttc) else float("inf"),
        "approach_time_to_collision_s": float(np.median(ttc[approach]))
        if approach.any()
        else float("nan"),
    }

    fig, (ax_v, ax_c) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    ax_v.plot(t, v_in, color="tab:red", alpha=0.7, label="controller v")
    ax_v.plot(t, v_out, color="tab:blue", label="monitor output v")
    names = {1: "slowdown", 2: "approach", 4: "stop"}
    colours = {1: "tab:olive", 2: "tab:orange", 4: "tab:red"}
    for code, label in names.items():
        ax_v.fill_between(
            t, 0, 1, where=status == code, transform=ax_v.get_xaxis_transform(),
            color=colours[code], alpha=0.15, lw=0, label=f"{label} zone acting",
        )  # fmt: skip
    ax_v.axvline(MONITOR_APPEAR, color="m", ls=":", label="obstacle appears")
    ax_v.set(ylabel="v [m/s]", title="Collision monitor: slowdown, approach, stop")
    ax_v.legend(fontsize=8)
    finite = np.isfinite(clearance)
    ax_c.plot(t[finite], clearance[finite], color="k", label="gap to the obstacle [m]")
    ax_c.plot(t[moving], ttc / 10, color="tab:orange", label="time to collision / 10 [s]")
    ax_c.axhline(MONITOR_TTC / 10, color="tab:orange", ls=":", lw=1)
    ax_c.axhline(MONITOR_STOP - ROBOT_RADIUS, color="tab:red", ls=":", lw=1, label="stop zone")
    ax_c.set(xlabel="t [s]", ylim=(0.0, 0.5))
    ax_c.legend(fontsize=8)
    figures = {"Collision monitor: command and gap": fig}
    fig, ax = plt.subplots(figsize=(9, 3.5))
    draw_world(ax, world, goal=False)
    ax.plot(pose[:, 0], pose[:, 1], color="tab:blue")
    final = pose[-1, :2]
    for zone, colour in zip(zones, ("tab:red", "tab:olive", "tab:orange"), strict=True):
        label = f"{zone.name} ({'footprint' if zone.action == 'approach' else 'zone'})"
        ax.add_patch(plt.Circle(final, zone.shape, fill=False, color=colour, label=label))
    ax.set(xlim=(-0.5, 2.0), ylim=(-0.75, 0.75), title="Zones around the robot where it stopped")
    ax.legend(fontsize=8)
    figures["Collision monitor: zones at the stop"] = fig
    if session.meshcat is not None:
        acting = (status != MonitorStatus.CLEAR).astype(float)
        _replay(session, world, t, pose, pose[:, :2], acting, np.array([[0, 0], world.goal]))
    arrays = {
        "t": t,
        "pose": pose,
        "command_nominal": log["nominal"],
        "command_safe": log["command"],
        "status": status,
        "clearance": clearance,
    }
    data = {
        "world": world.as_json(),
        "robot_radius_m": ROBOT_RADIUS,
        "zones": [
            {
                "name": z.name,
                "action": z.action,
                "radius_m": float(z.shape),
                "slowdown_ratio": z.slowdown_ratio,
                "time_before_collision_s": z.time_before_collision,
            }
            for z in zones
        ],
        "phases": phases,
    }
    return ScenarioResult(metrics, figures, data, arrays)


# --- safety-montecarlo -----------------------------------------------------------------

MC_PERIOD = 1.0 / 32.0  # [s] the filter's sample period and the command hold
MC_SUBSTEPS = 8  # clearance checked at 8 points of each held arc
MC_SIZE = 4.0  # [m] obstacles' centres and the start uniform on a square of this side
MC_RADII = (0.15, 0.4)  # [m] obstacle radii
MC_V_MAX = 0.5  # [m/s]
MC_HOLD = 32  # steps each random nominal command is held (1 s)
MC_NOMINAL_OMEGA = 1.5  # [rad/s] nominal ω uniform in ±this
MC_MARGIN = 0.05  # [m] the filter's margin
MC_CHUNK = 100  # worlds per task
MC_KEEP = 64  # worlds whose trajectories are returned (the first ones)


def mc_filter(obstacles: int) -> CbfFilter:
    """The Monte Carlo's filter: the scenarios' unicycle model (v_max 0.5 m/s), each world's
    circles on the ``obstacles`` moving slots at zero velocity (so that one batch holds
    many worlds)."""
    return CbfFilter(
        cbf_model(MC_V_MAX),
        max_moving=obstacles,
        config=CbfConfig(alpha=CBF_GAIN, margin=MC_MARGIN, weights=CBF_WEIGHTS),
    )


def mc_world(seed: int, index: int, obstacles: int, steps: int):
    """World ``index`` of a run seeded ``seed``, from its own generator
    ``default_rng([seed, index])`` (so the results depend neither on the number of
    workers nor on the chunking): circles (obstacles, 3) on the square, a start pose
    whose disc is at least ``R + 2l + margin`` from every circle (any heading is then
    inside the safe set), and nominal commands (steps, 2) held ``MC_HOLD`` steps each,
    v ~ U(0.1, v_max), ω ~ U(±MC_NOMINAL_OMEGA)."""
    rng = np.random.default_rng([seed, index])
    circles = np.column_stack(
        [rng.uniform(0.0, MC_SIZE, (obstacles, 2)), rng.uniform(*MC_RADII, obstacles)]
    )
    need = ROBOT_RADIUS + 2 * CBF_LOOKAHEAD + MC_MARGIN
    while True:
        xy = rng.uniform(0.0, MC_SIZE, 2)
        if np.all(np.hypot(*(circles[:, :2] - xy).T) - circles[:, 2] >= need):
            break
    start = np.array([xy[0], xy[1], rng.uniform(-np.pi, np.pi)])
    segments = -(-steps // MC_HOLD)
    drawn = np.column_stack(
        [rng.uniform(0.1, MC_V_MAX, segments), rng.uniform(-1, 1, segments) * MC_NOMINAL_OMEGA]
    )
    return circles, start, np.repeat(drawn, MC_HOLD, axis=0)[:steps]


def unicycle_arcs(x, u, tau) -> np.ndarray:
    r"""Poses (B, S, 3) of unicycles ``x`` (B, 3) after times ``tau`` (S,) [s] under
    constant commands ``u`` (B, 2), exact arcs:
    :math:`\theta = \theta_0 + \omega\tau`, position + :math:`v\tau\,
    \mathrm{sinc}(\omega\tau/2)` along :math:`\theta_0 + \omega\tau/2`."""
    theta, v, w = x[:, None, 2], u[:, None, 0], u[:, None, 1]
    tau = np.asarray(tau, float)[None, :]
    half = 0.5 * w * tau
    chord = v * tau * np.sinc(half / np.pi)
    heading = theta + half
    return np.stack(
        [x[:, None, 0] + chord * np.cos(heading), x[:, None, 1] + chord * np.sin(heading),
         theta + w * tau], axis=-1,
    )  # fmt: skip


def _disc_clearance(xy, circles) -> np.ndarray:
    """Clearance [m] of the robot's disc at ``xy`` (B, S, 2) to circles (B, K, 3): (B, S)."""
    dx = xy[:, :, None, 0] - circles[:, None, :, 0]
    dy = xy[:, :, None, 1] - circles[:, None, :, 1]
    return (np.hypot(dx, dy) - circles[:, None, :, 2]).min(axis=2) - ROBOT_RADIUS


def montecarlo_chunk(
    chunk_seed: np.random.SeedSequence, first: int, count: int, obstacles: int, steps: int
) -> dict:
    """Worlds ``first .. first + count - 1`` (:func:`mc_world` of the run's seed,
    ``chunk_seed.entropy``: each world has its own generator, so the chunk's own stream is
    not used and the results do not depend on the chunking), each driven by its nominal
    commands for ``steps`` periods, with the filter (batch form, one batch = the chunk's
    worlds) and without. Returns per world: circles, start, min clearance of the disc
    (checked at ``MC_SUBSTEPS`` points per arc) with and without the filter, RELAXED and
    non-PASS step counts; and the poses (steps + 1) and commands of the worlds with index
    < ``MC_KEEP``. Module-level and picklable: the task of
    :func:`~modelfirst.analysis.montecarlo.run_chunks`."""
    seed = chunk_seed.entropy
    worlds = [mc_world(seed, first + i, obstacles, steps) for i in range(count)]
    circles = np.stack([w[0] for w in worlds])
    start = np.stack([w[1] for w in worlds])
    nominal = np.stack([w[2] for w in worlds])  # (count, steps, 2)
    rows = np.zeros((count, obstacles, MOVING_SIZE))
    rows[..., :3] = circles
    rows = rows.reshape(count, -1)
    cbf = mc_filter(obstacles)
    tau = MC_PERIOD * np.arange(1, MC_SUBSTEPS + 1) / MC_SUBSTEPS
    out = {"circles": circles, "start": start}
    keep = max(0, min(count, MC_KEEP - first))
    for name, shield in (("with_filter", True), ("without_filter", False)):
        x = start.copy()
        poses = np.empty((count, steps + 1, 3))
        safe = np.empty((count, steps, 2))
        poses[:, 0] = x
        lowest = _disc_clearance(x[:, None, :2], circles)[:, 0]
        relaxed = np.zeros(count, np.int64)
        active = np.zeros(count, np.int64)
        for k in range(steps):
            u = nominal[:, k]
            if shield:
                result = cbf.filter_batch(x, u, rows)
                u = result.safe_command
                relaxed += result.status == CbfStatus.RELAXED
                active += result.status != CbfStatus.PASS
            arc = unicycle_arcs(x, u, tau)
            lowest = np.minimum(lowest, _disc_clearance(arc[..., :2], circles).min(axis=1))
            x = arc[:, -1]
            poses[:, k + 1] = x
            safe[:, k] = u
        out[f"min_clearance_{name}"] = lowest
        out[f"pose_{name}"] = poses[:keep]
        if shield:
            out["relaxed_steps"] = relaxed
            out["active_steps"] = active
            out["command_safe"] = safe[:keep]
    out["command_nominal"] = nominal[:keep]
    return out


def run_montecarlo(
    worlds, obstacles, steps, seed, workers, progress=None, *, executor="process"
) -> dict:
    """:func:`montecarlo_chunk` over ``worlds`` worlds in chunks of ``MC_CHUNK``, run by
    :func:`~modelfirst.analysis.montecarlo.run_chunks` on the executor that the spec
    ``executor`` names (:func:`~modelfirst.analysis.montecarlo.make_executor`): for
    ``"process"`` and ``"dask"``, ``workers`` local processes (0: in this process); a spec
    with its own count or a scheduler address (``"dask=tcp://HOST:PORT"``) ignores
    ``workers``. Results in world order, bitwise identical for any executor, number of
    workers and ``MC_CHUNK``. ``progress(fraction)`` after each chunk."""
    for name, value in (("worlds", worlds), ("obstacles", obstacles), ("steps", steps)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive integer; found {value!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers must be an integer >= 0 (0: in-process); found {workers!r}")
    if executor in ("process", "dask"):
        spec, count = ("serial", None) if workers == 0 else (executor, workers)
    else:
        spec, count = executor, None
    with make_executor(spec, workers=count) as pool:
        results = run_chunks(
            montecarlo_chunk,
            worlds,
            chunk_size=MC_CHUNK,
            seed=seed,
            executor=pool,
            progress=progress,
            args=(obstacles, steps),
        )
    return concatenate_chunks(results)


@register("safety-montecarlo")
def safety_montecarlo(p, session):
    """Random worlds with random nominal commands, with and without the filter."""
    label = "safety-montecarlo"
    out = run_montecarlo(
        p.worlds,
        p.obstacles,
        p.steps,
        p.seed,
        p.workers,
        progress=lambda fraction: session.progress(fraction, label),
        executor=p.executor,
    )
    with_filter, without = out["min_clearance_with_filter"], out["min_clearance_without_filter"]
    metrics = {
        "worlds": p.worlds,
        "collisions_with_filter": int(np.count_nonzero(with_filter < 0.0)),
        "collisions_without_filter": int(np.count_nonzero(without < 0.0)),
        "min_clearance_m": float(with_filter.min()),
        "min_clearance_without_filter_m": float(without.min()),
        "relaxed_steps": int(out["relaxed_steps"].sum()),
        "filter_active_fraction": float(out["active_steps"].sum() / (p.worlds * p.steps)),
        "margin_m": MC_MARGIN,
    }
    figures = {}
    fig, ax = plt.subplots(figsize=(8, 4))
    bins = np.linspace(min(without.min(), 0.0), max(with_filter.max(), 0.5), 50)
    ax.hist(without, bins, color="tab:red", alpha=0.5, label="without the filter")
    ax.hist(with_filter, bins, color="tab:blue", alpha=0.6, label="with the filter")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.axvline(MC_MARGIN, color="k", ls=":", label=f"margin {MC_MARGIN} m")
    ax.set(xlabel="minimum clearance of a world's run [m] (< 0: collision)", ylabel="worlds")
    ax.set_title(f"{p.worlds} random worlds: {metrics['collisions_without_filter']} collide "
                 f"without the filter, {metrics['collisions_with_filter']} with it")  # fmt: skip
    ax.legend(fontsize=8)
    figures["Minimum clearance per world"] = fig
    shown = np.argsort(without[: len(out["pose_with_filter"])])[:4]  # the worst unfiltered
    fig, axes = plt.subplots(1, len(shown), figsize=(4 * len(shown), 4.2), squeeze=False)
    for ax, w in zip(axes[0], shown, strict=True):
        for x, y, r in out["circles"][w]:
            ax.add_patch(plt.Circle((x, y), r, color="0.55"))
        ax.plot(*out["pose_without_filter"][w][:, :2].T, "--", color="tab:red", lw=1)
        ax.plot(*out["pose_with_filter"][w][:, :2].T, color="tab:blue", lw=1.2)
        ax.plot(*out["start"][w][:2], "ks", ms=5)
        ax.set(title=f"world {w}", xlim=(-1, MC_SIZE + 1), ylim=(-1, MC_SIZE + 1))
        ax.set_aspect("equal")
    axes[0, 0].set(ylabel="y [m]  (blue: filter, red dashed: nominal only)")
    figures["Worlds where the nominal collides: with (blue) and without (red) the filter"] = fig
    if session.meshcat is not None and len(shown):
        w = int(shown[0])  # the kept world whose nominal run went deepest into a circle
        circles = out["circles"][w]
        bounds = (-1.0, MC_SIZE + 1.0, -1.0, MC_SIZE + 1.0)
        world = NavWorld(
            _grid(Obstacles(circles=circles), bounds), Obstacles(circles=circles),
            tuple(out["start"][w]), tuple(out["pose_with_filter"][w][-1, :2]),
        )  # fmt: skip
        pose = out["pose_with_filter"][w]
        changed = np.any(out["command_safe"][w] != out["command_nominal"][w], axis=1)
        _replay(
            session, world, MC_PERIOD * np.arange(len(pose)), pose, look_ahead_points(pose),
            np.append(changed, False), pose[:, :2],
        )  # fmt: skip
    t = MC_PERIOD * np.arange(p.steps + 1)
    arrays = {"t": t, **out}
    data = {
        "generation": (
            "world i: numpy.random.default_rng([seed, i]); circles (x, y) ~ U(0, "
            f"{MC_SIZE})², r ~ U{MC_RADII}; start ≥ R + 2l + margin from every circle, "
            f"θ ~ U(±π); nominal (v, ω) ~ (U(0.1, {MC_V_MAX}), U(±{MC_NOMINAL_OMEGA})) "
            f"held {MC_HOLD} steps of {MC_PERIOD} s; arrays.npz holds every world's "
            f"circles and start, and the poses of the first {MC_KEEP}"
        ),
        "robot_radius_m": ROBOT_RADIUS,
        "period_s": MC_PERIOD,
        "substeps": MC_SUBSTEPS,
        "cbf": {
            "lookahead_m": CBF_LOOKAHEAD,
            "margin_m": MC_MARGIN,
            "gain_per_s": CBF_GAIN,
            "weights": list(CBF_WEIGHTS),
        },
        "worst_world": {
            "index": int(np.argmin(with_filter)),
            "circles": out["circles"][int(np.argmin(with_filter))].tolist(),
            "start": out["start"][int(np.argmin(with_filter))].tolist(),
        },
    }
    return ScenarioResult(metrics, figures, data, arrays)


__all__ = [
    "GoToGoal",
    "GoToGoalStatus",
    "crossing_world",
    "draw_world",
    "mc_world",
    "montecarlo_chunk",
    "moving_world",
    "run_go_to_goal",
    "run_montecarlo",
    "unicycle_arcs",
    "watchdog_braking_distance",
    "watchdog_stop_time",
]
