r"""The navigation stack as one Drake diagram (the course's "pile de navigation").

map → grid A* on the inflated map → string pulling and arcs → pure pursuit or DWA →
CBF safety filter → velocity smoother → command watchdog → collision monitor → the
differential drive's cascade (wheel-speed PI at 1/1024 s on DC motors). Obstacles unknown
to the planner appear during the run; the :class:`Replanner` sees them within its sensor
range and replans on the grid (:class:`~modelfirst.planners.grid.GridReplanner`) when
they block the path. Each layer runs at its own rate and each assumes the one above can
be wrong: the filter does not trust the follower, the monitor trusts neither.

:func:`build_navigation` wires it into a ``DiagramBuilder``; :func:`clearances` measures,
from the logged poses and the world alone, how far the robot stayed from every obstacle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import matplotlib.pyplot as plt
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from modelfirst.diagrams.registry import ScenarioResult
from modelfirst.planners.grid import GridReplanner, OccupancyGrid
from modelfirst.planners.smoothing import fillet, string_pull
from modelfirst.systems.controllers.dwa import DwaConfig, DwaStatus, DynamicWindow
from modelfirst.systems.controllers.pure_pursuit import (
    PurePursuit,
    PurePursuitConfig,
    PursuitStatus,
)
from modelfirst.systems.plants import CascadedDiffDrive, Plant, Unicycle
from modelfirst.systems.safety.cbf import CbfConfig, CbfStatus, SafetyFilter, UnicycleCbf
from modelfirst.systems.safety.collision_monitor import CollisionMonitor, Zone
from modelfirst.systems.safety.geometry import (
    MOVING_SIZE,
    MovingObstacleSource,
    Obstacles,
    moving_circles,
    signed_distances,
)
from modelfirst.systems.safety.limits import VelocitySmoother, VelocitySmootherConfig
from modelfirst.systems.safety.watchdog import CommandStamp, CommandWatchdog
from modelfirst.systems.validation import check_choice, check_positive
from modelfirst.systems.visualizers import (
    MakeMobileBasePainter,
    MakeNavigationPainter,
    paint_obstacles,
    paint_occupancy,
    paint_path,
    set_top_view,
)
from modelfirst.systems.visualizers.painters import PURPLE

LOG_PERIOD = 1.0 / 64.0  # [s] the navigation scenarios' logging period

GOAL_TOLERANCE = 0.1  # [m] the follower said "goal reached" and the robot ended this close


@dataclass(frozen=True, eq=False)
class NavWorld:
    """A navigation problem.

    ``grid`` is the map the planner knows and ``obstacles`` the same obstacles as exact
    shapes (what the filter, the monitor and the clearance use); ``unknown`` circles
    (k, 3) are not on the map and appear at ``appear`` (k,) [s]; ``moving`` circles (j, 3)
    move at ``velocities`` (j, 2) [m/s] from t = 0. ``start`` (x, y, θ), ``goal`` (x, y).
    """

    grid: OccupancyGrid
    obstacles: Obstacles
    start: tuple
    goal: tuple
    unknown: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    appear: np.ndarray = field(default_factory=lambda: np.zeros(0))
    moving: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    velocities: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def __post_init__(self):
        unknown = np.asarray(self.unknown, float).reshape(-1, 3)
        moving = np.asarray(self.moving, float).reshape(-1, 3)
        object.__setattr__(self, "unknown", unknown)
        object.__setattr__(self, "appear", np.asarray(self.appear, float).reshape(len(unknown)))
        object.__setattr__(self, "moving", moving)
        object.__setattr__(
            self, "velocities", np.asarray(self.velocities, float).reshape(len(moving), 2)
        )

    @property
    def dynamic_count(self) -> int:
        """Slots on the ``obstacles`` port: the unknown circles, then the moving ones."""
        return len(self.unknown) + len(self.moving)

    def dynamic_circles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Circles (k, 3), velocities (k, 2) and appear times (k,) of the port's slots."""
        circles = np.vstack([self.unknown, self.moving])
        velocities = np.vstack([np.zeros((len(self.unknown), 2)), self.velocities])
        appear = np.concatenate([self.appear, np.zeros(len(self.moving))])
        return circles, velocities, appear

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        rows, cols = self.grid.shape
        x0, y0 = self.grid.origin
        return x0, x0 + cols * self.grid.resolution, y0, y0 + rows * self.grid.resolution

    def as_json(self) -> dict:
        """The obstacles, start and goal as JSON (the report's ``result.json``)."""
        circles, velocities, appear = self.dynamic_circles()
        return {
            "circles": self.obstacles.circles.tolist(),
            "polygons": [p.tolist() for p in self.obstacles.polygons],
            "segments": self.obstacles.segments.tolist(),
            "dynamic_circles": circles.tolist(),
            "dynamic_velocities": velocities.tolist(),
            "dynamic_appear_s": appear.tolist(),
            "start": list(self.start),
            "goal": list(self.goal),
        }


def plan_path(grid: OccupancyGrid, start, goal, *, corner_radius: float, sample: float):
    """A* on ``grid`` (already inflated), string pulling and arcs of ``corner_radius`` [m],
    sampled every ``sample`` [m]: the points (N, 2), or None when the goal is unreachable."""
    return _smoothed(GridReplanner(grid, start, goal), corner_radius, sample)


def _smoothed(planner: GridReplanner, corner_radius: float, sample: float):
    if not planner.path.success:
        return None
    pulled = string_pull(planner.grid, planner.path.points)
    samples, *_ = fillet(planner.grid, pulled, corner_radius).sample(sample)
    return samples


class Replanner(LeafSystem):
    r"""Sees the obstacles the map lacks and replans around them.

    .. pydrake_system::

        name: Replanner
        input_ports:
        - pose
        - obstacles
        output_ports:
        - path
        - replans

    Every ``period`` [s], each present ``obstacles`` circle (rows x, y, r, vx, vy; only
    its current position counts) within ``sensor_range`` [m] of the robot is drawn onto the
    inflated map (cells whose centre is within r + ``inflation`` of its centre); when a new
    cell lies on what the path needs, the :class:`~modelfirst.planners.grid.GridReplanner`
    searches again from the robot's cell and the smoothed path replaces the old one on
    ``path`` (an abstract (N, 2) array [m]). ``replans`` counts the new paths. A robot
    whose cell is in the inflated region (it cut a corner) plans from the nearest free
    cell; an unreachable goal keeps the last path (the filter and the monitor still stop
    the robot short of the obstacle). A non-finite pose or obstacle row skips the update.
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        goal,
        *,
        start,
        inflation: float,
        corner_radius: float,
        obstacle_slots: int,
        sensor_range: float = 1.0,
        period: float = 0.25,
        sample: float = 0.025,
    ):
        super().__init__()
        self.inflated = grid.inflate(check_positive("inflation", inflation, allow_zero=True))
        self.inflation = inflation
        self.goal = tuple(goal)
        self.corner_radius = check_positive("corner_radius", corner_radius)
        self.sensor_range = check_positive("sensor_range", sensor_range)
        self.sample = check_positive("sample", sample)
        path = plan_path(self.inflated, start, goal, corner_radius=corner_radius, sample=sample)
        if path is None:
            raise ValueError(f"no path from {tuple(start)} to {self.goal} on the inflated map")
        self.initial_path = path
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self._obstacles = self.DeclareVectorInputPort("obstacles", obstacle_slots * MOVING_SIZE)
        # (((t, path), ...), GridReplanner): every path with the time it was published;
        # the planner holds the map seen so far.
        self._plan = self.DeclareAbstractState(AbstractValue.Make((((0.0, path),), None)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            check_positive("period", period), 0.0, self._update
        )
        self.DeclareAbstractOutputPort(
            "path",
            lambda: AbstractValue.Make(path),
            lambda c, out: out.set_value(c.get_abstract_state(self._plan).get_value()[0][-1][1]),
            prerequisites_of_calc={self.all_state_ticket()},
        )
        self.DeclareVectorOutputPort(
            "replans",
            1,
            lambda c, out: out.SetFromVector(
                [len(c.get_abstract_state(self._plan).get_value()[0]) - 1]
            ),
            prerequisites_of_calc={self.all_state_ticket()},
        )

    def paths(self, context) -> tuple:
        """Every path published so far, as ``(time [s], (N, 2) points)``, the first at 0."""
        return context.get_abstract_state(self._plan).get_value()[0]

    def _seen_cells(self, pose, rows):
        circles, _ = moving_circles(rows)
        near = np.hypot(*(circles[:, :2] - pose[:2]).T) <= self.sensor_range + circles[:, 2]
        centres = self.inflated.cell_centres()
        cells = []
        for x, y, r in circles[near]:
            inside = np.hypot(centres[..., 0] - x, centres[..., 1] - y) <= r + self.inflation
            cells.append(np.argwhere(inside))
        return np.concatenate(cells) if cells else np.zeros((0, 2), int)

    def _free_start(self, grid, pose):
        cell = np.array(grid.world_to_cell(pose[:2], name="pose"))
        free = np.argwhere(~grid.occupied)
        nearest = free[np.argmin(np.sum((free - cell) ** 2, axis=1))]
        x, y = grid.cell_to_world(nearest[None, :])
        return float(x[0]), float(y[0])

    def _update(self, context, state):
        pose = self._pose.Eval(context)
        rows = self._obstacles.Eval(context)
        paths, planner = context.get_abstract_state(self._plan).get_value()
        if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(rows))):
            return
        cells = self._seen_cells(pose, rows)
        if planner is None:
            if len(cells) == 0:
                return
            planner = GridReplanner(self.inflated, self._free_start(self.inflated, pose), self.goal)
        grid = planner.grid
        new = cells[~grid.occupied[cells[:, 0], cells[:, 1]]] if len(cells) else cells
        if len(new) == 0:
            state.get_mutable_abstract_state(self._plan).set_value((paths, planner))
            return
        marked = grid.occupied.copy()
        marked[new[:, 0], new[:, 1]] = True
        start = self._free_start(OccupancyGrid(marked, grid.resolution, grid.origin), pose)
        searches = planner.searches
        planner.update(new, True, start=start)
        if planner.searches > searches and planner.path.success:
            path = _smoothed(planner, self.corner_radius, self.sample)
            paths = (*paths, (context.get_time(), path))
        state.get_mutable_abstract_state(self._plan).set_value((paths, planner))


def clearances(world: NavWorld, t, xy, radius: float) -> np.ndarray:
    """Clearance [m] of a disc of ``radius`` at positions ``xy`` (T, 2) at times ``t`` (T,)
    to every obstacle of ``world`` present then (static shapes, unknown circles once they
    appeared, moving circles where they are): min over obstacles of the signed distance
    minus the radius. Negative means a collision."""
    t, xy = np.asarray(t, float), np.asarray(xy, float).reshape(-1, 2)
    static = signed_distances(xy, world.obstacles)[0]
    best = static.min(axis=1) if static.shape[1] else np.full(len(xy), np.inf)
    circles, velocities, appear = world.dynamic_circles()
    for (x, y, r), (vx, vy), t0 in zip(circles, velocities, appear, strict=True):
        d = np.hypot(xy[:, 0] - (x + vx * t), xy[:, 1] - (y + vy * t)) - r
        best = np.minimum(best, np.where(t >= t0, d, np.inf))
    return best - radius


def collisions(clearance) -> int:
    """Number of contacts: maximal runs of samples with negative clearance."""
    hit = np.asarray(clearance) < 0.0
    return int(np.count_nonzero(hit[1:] & ~hit[:-1]) + hit[:1].sum())


def cross_track_errors(xy, path) -> np.ndarray:
    """Distance [m] from each position (T, 2) to the polyline ``path`` (N, 2)."""
    path = np.asarray(path, float)
    segments = np.stack([path[:-1], path[1:]], axis=1)
    d, _ = signed_distances(xy, Obstacles(segments=segments))
    return d.min(axis=1)


@dataclass(frozen=True)
class NavigationConfig:
    """The stack's layers and rates.

    ``controller`` "pursuit" (:class:`~modelfirst.systems.controllers.pure_pursuit.PurePursuit`
    with ``pursuit``) or "dwa" (:class:`~modelfirst.systems.controllers.dwa.DynamicWindow`
    with ``dwa``), updated every ``period`` [s]; ``cbf`` the filter's configuration (None:
    no filter) with a look-ahead point ``cbf_lookahead`` [m]; ``smoother``; the watchdog's
    ``watchdog_timeout`` [s]; the monitor's ``zones`` (None: no monitor); every safety layer
    runs every ``safety_period`` [s]. ``robot_radius`` + ``margin`` [m] inflate the map;
    ``corner_radius`` [m] fillets the path; the replanner looks ``sensor_range`` [m] around
    the robot every ``replan_period`` [s]. ``stream_stop`` [s]: the follower's command
    stream stops then (a fault to rehearse the watchdog; inf: never).
    """

    controller: str = "pursuit"
    pursuit: object = None
    dwa: object = None
    period: float = 0.05
    robot_radius: float = 0.15
    margin: float = 0.05
    corner_radius: float = 0.3
    cbf: object = None
    cbf_lookahead: float = 0.02
    smoother: object = None
    watchdog_timeout: float = 0.2
    zones: tuple | None = None
    safety_period: float = 1.0 / 64.0
    sensor_range: float = 1.0
    replan_period: float = 0.25
    stream_stop: float = np.inf

    def __post_init__(self):
        check_choice("controller", self.controller, ("pursuit", "dwa"))
        for name in ("period", "robot_radius", "corner_radius", "safety_period"):
            check_positive(name, getattr(self, name))
        for name in ("margin", "cbf_lookahead", "watchdog_timeout", "sensor_range"):
            check_positive(name, getattr(self, name), allow_zero=name != "watchdog_timeout")
        check_positive("replan_period", self.replan_period)


GOAL_STATUS = {"pursuit": PursuitStatus.GOAL_REACHED, "dwa": DwaStatus.GOAL_REACHED}
"""The follower's ``status`` at its goal, by ``NavigationConfig.controller``."""


def goal_status(follower) -> int:
    """The ``status`` value by which ``follower`` (pure pursuit or the dynamic window) says
    it reached its goal."""
    return GOAL_STATUS["dwa" if isinstance(follower, DynamicWindow) else "pursuit"]


def arrived(follower, root_context) -> bool:
    """Whether ``follower`` reports its goal reached in ``root_context``."""
    context = follower.GetMyContextFromRoot(root_context)
    return follower.GetOutputPort("status").Eval(context)[0] == goal_status(follower)


@dataclass
class Navigation:
    """What :func:`build_navigation` added: the systems by layer (None when absent), the
    plant's ``pose`` output port and the ``command`` the plant receives."""

    replanner: Replanner
    follower: LeafSystem
    stamp: LeafSystem
    cbf: LeafSystem | None
    smoother: LeafSystem
    watchdog: LeafSystem
    monitor: LeafSystem | None
    obstacles: LeafSystem
    pose: object
    command: object
    loggers: dict = field(default_factory=dict)

    def arrived(self, root_context) -> bool:
        """Whether the follower reports the goal reached (``Session.simulate``'s ``until``)."""
        return arrived(self.follower, root_context)

    def add_loggers(self, builder, period: float) -> None:
        """Log, every ``period`` [s]: the pose, the command at each stage (follower,
        filter, plant), the statuses and the replans (read back by :meth:`logs`)."""
        ports = {
            "pose": self.pose,
            "command": self.command,
            "nominal": self.follower.GetOutputPort("command"),
            "follower_status": self.follower.GetOutputPort("status"),
            "replans": self.replanner.GetOutputPort("replans"),
        }
        if isinstance(self.follower, PurePursuit):
            ports["lookahead"] = self.follower.GetOutputPort("lookahead_point")
        else:
            ports["best_rollout"] = self.follower.GetOutputPort("best_rollout")
        if self.cbf is not None:
            ports["cbf_status"] = self.cbf.GetOutputPort("status")
            ports["safe"] = self.cbf.GetOutputPort("safe_command")
        ports["smoothed"] = self.smoother.GetOutputPort("command")
        ports["watchdog"] = self.watchdog.GetOutputPort("command")
        if self.monitor is not None:
            ports["monitor_status"] = self.monitor.GetOutputPort("status")
        self.loggers = {
            name: LogVectorOutput(port, builder, period) for name, port in ports.items()
        }

    def logs(self, root_context) -> dict:
        """The logged arrays by name (:func:`collect_logs`: row k is the state at t_k and
        the discrete outputs computed then) and the replanner's
        ``initial_path`` and ``final_path`` (N, 2), and all of them with the time each
        was published (``paths``, :meth:`Replanner.paths`)."""
        held = [name for name in self.loggers if name != "pose"]  # all but the plant's
        out = collect_logs(self.loggers, root_context, held)
        replanner = self.replanner.GetMyContextFromRoot(root_context)
        out["initial_path"] = self.replanner.initial_path
        out["paths"] = self.replanner.paths(replanner)
        out["final_path"] = out["paths"][-1][1]
        return out


def collect_logs(loggers: dict, context, held=()) -> dict:
    """The loggers' data as ``{"t": (T,), name: (T, n)}``, aligned on the update instants.

    A logger's periodic publish at :math:`t_k` runs before the discrete updates at
    :math:`t_k` (and the final forced publish repeats the last time), so a discrete
    (``held``) output logged at :math:`t_{k+1}` is the value computed at :math:`t_k` and
    held over :math:`[t_k, t_{k+1})`. Here row k holds, for every name, the value at
    :math:`t_k`: the state and feedthrough outputs as logged, the ``held`` ones from the
    next sample (the last sample, which has no successor, is dropped)."""
    first = next(iter(loggers.values())).FindLog(context)
    t = first.sample_times()
    keep = np.flatnonzero(np.concatenate([[True], np.diff(t) > 0.0]))
    now, after = keep[:-1], keep[1:]
    out = {"t": t[now]}
    for name, logger in loggers.items():
        data = logger.FindLog(context).data().T
        out[name] = data[after] if name in held else data[now]
    return out


def simulate_to_goal(session, diagram, context, duration, *, arrived, label, realtime=None):
    """``session.simulate`` for up to ``duration`` [s], asking ``arrived(context)`` every
    half second (every second in real time) and stopping once it says True."""
    session.simulate(
        diagram,
        context,
        duration,
        label=label,
        steps=max(1, round(2 * duration)),
        realtime=realtime,
        until=arrived,
    )


def build_navigation(builder, world: NavWorld, config: NavigationConfig, plant) -> Navigation:
    """Add the stack of :class:`NavigationConfig` for ``world`` to ``builder``, driving
    ``plant`` (a system already in the builder, with a ``command`` (v, ω) input and a
    ``pose`` output: ``Plant(Unicycle())``,
    :class:`~modelfirst.systems.plants.CascadedDiffDrive` or the rover bridge)."""
    inflation = config.robot_radius + config.margin
    slots = max(world.dynamic_count, 1)
    circles, velocities, appear = world.dynamic_circles()
    if len(circles) == 0:  # one empty slot keeps every port the same size
        circles, velocities, appear = np.array([[0.0, 0.0, 1.0]]), np.zeros((1, 2)), [np.inf]
    obstacles = builder.AddNamedSystem(
        "obstacles", MovingObstacleSource(circles, velocities, appear=appear)
    )
    replanner = builder.AddNamedSystem(
        "replanner",
        Replanner(
            world.grid,
            world.goal,
            start=world.start[:2],
            inflation=inflation,
            corner_radius=config.corner_radius,
            obstacle_slots=slots,
            sensor_range=config.sensor_range,
            period=config.replan_period,
        ),
    )
    pose = plant.GetOutputPort("pose")
    if config.controller == "pursuit":
        follower = PurePursuit(
            replanner.initial_path,
            config=config.pursuit or PurePursuitConfig(),
            period=config.period,
            obstacles=world.obstacles,
            max_moving=slots,
            robot_radius=config.robot_radius,
        )
    else:
        follower = DynamicWindow(
            config.dwa or DwaConfig(robot_radius=config.robot_radius),
            path=replanner.initial_path,
            obstacles=world.obstacles,
            max_moving=slots,
            period=config.period,
        )
    follower = builder.AddNamedSystem("follower", follower)
    stamp = builder.AddNamedSystem(
        "command_stamp",
        CommandStamp(2, period=config.period, stop_time=config.stream_stop),
    )
    for system in (replanner, follower):
        builder.Connect(pose, system.GetInputPort("pose"))
        builder.Connect(obstacles.get_output_port(), system.GetInputPort("obstacles"))
    builder.Connect(replanner.GetOutputPort("path"), follower.GetInputPort("path"))
    builder.Connect(follower.GetOutputPort("command"), stamp.GetInputPort("command"))
    command = stamp.GetOutputPort("command")
    cbf = None
    if config.cbf is not None:
        smoother_config = config.smoother or VelocitySmootherConfig()
        model = UnicycleCbf(
            radius=config.robot_radius,
            lookahead=config.cbf_lookahead,
            v_min=smoother_config.min_velocity[0],
            v_max=smoother_config.max_velocity[0],
            omega_max=smoother_config.max_velocity[1],
        )
        cbf = builder.AddNamedSystem(
            "cbf",
            SafetyFilter(
                model,
                obstacles=world.obstacles,
                max_moving=slots,
                config=config.cbf,
                period=config.safety_period,
            ),
        )
        builder.Connect(pose, cbf.GetInputPort("state"))
        builder.Connect(command, cbf.GetInputPort("command"))
        builder.Connect(obstacles.get_output_port(), cbf.GetInputPort("obstacles"))
        command = cbf.GetOutputPort("safe_command")
    smoother = builder.AddNamedSystem(
        "smoother",
        VelocitySmoother(config.smoother or VelocitySmootherConfig(), period=config.safety_period),
    )
    builder.Connect(command, smoother.GetInputPort("command"))
    builder.Connect(stamp.GetOutputPort("stamp"), smoother.GetInputPort("stamp"))
    watchdog = builder.AddNamedSystem(
        "watchdog",
        CommandWatchdog(2, timeout=config.watchdog_timeout, period=config.safety_period),
    )
    builder.Connect(smoother.GetOutputPort("command"), watchdog.GetInputPort("command"))
    builder.Connect(stamp.GetOutputPort("stamp"), watchdog.GetInputPort("stamp"))
    command = watchdog.GetOutputPort("command")
    monitor = None
    if config.zones is not None:
        monitor = builder.AddNamedSystem(
            "collision_monitor",
            CollisionMonitor(
                config.zones,
                obstacles=world.obstacles,
                max_moving=slots,
                period=config.safety_period,
            ),
        )
        builder.Connect(pose, monitor.GetInputPort("pose"))
        builder.Connect(command, monitor.GetInputPort("command"))
        builder.Connect(obstacles.get_output_port(), monitor.GetInputPort("obstacles"))
        command = monitor.GetOutputPort("command")
    builder.Connect(command, plant.GetInputPort("command"))
    return Navigation(
        replanner, follower, stamp, cbf, smoother, watchdog, monitor, obstacles, pose, command
    )


def navigation_plant(kind: str, command_period: float):
    """The robot of the navigation scenarios: ``"cascade"``, the
    :class:`~modelfirst.systems.plants.CascadedDiffDrive` reading its command every
    ``command_period`` [s] (the rate of the block that drives it), or ``"kinematic"``,
    ``Plant(Unicycle())``."""
    check_choice("plant", kind, ("cascade", "kinematic"))
    if kind == "cascade":
        return CascadedDiffDrive(command_period=command_period)
    return Plant(Unicycle(), count_input_faults=True)


def set_pose(plant, root_context, pose) -> None:
    """Place ``plant`` (a ``Plant`` of a mobile base, or the cascade) at ``pose``
    (x, y, θ) in ``root_context``."""
    context = plant.GetMyMutableContextFromRoot(root_context)
    if isinstance(plant, CascadedDiffDrive):
        plant.set_pose(context, pose)
        return
    state = context.get_mutable_continuous_state_vector()
    state.SetAtIndex(0, pose[0])
    state.SetAtIndex(1, pose[1])
    state.SetAtIndex(2, pose[2])


def run_navigation(
    world: NavWorld, config: NavigationConfig, session, *, plant: str, duration: float, label
):
    """Build the stack on the :func:`navigation_plant` ``plant``, simulate up to
    ``duration`` [s] (less when the goal is reached) from ``world.start``, logging every
    :data:`LOG_PERIOD`; returns :meth:`Navigation.logs`."""
    builder = DiagramBuilder()
    robot = builder.AddNamedSystem("robot", navigation_plant(plant, config.safety_period))
    nav = build_navigation(builder, world, config, robot)
    nav.add_loggers(builder, LOG_PERIOD)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    set_pose(robot, context, world.start)
    simulate_to_goal(session, diagram, context, duration, arrived=nav.arrived, label=label)
    return nav.logs(context)


def navigation_config(p) -> NavigationConfig:
    """The stack of the ``nav-*`` scenarios from their parameters."""
    smoother = VelocitySmootherConfig(
        max_velocity=(p.v_max, 2.0),
        min_velocity=(-p.v_max, -2.0),
        max_accel=(1.0, 4.0),
        max_decel=(-1.0, -4.0),
    )
    # Regulated pure pursuit: L_d = v · lookahead_time (= p.lookahead at v_max) within
    # [0.15 m, p.lookahead], so the slower the robot in a turn, the less it cuts it.
    pursuit = PurePursuitConfig(
        lookahead_dist=p.lookahead,
        min_lookahead_dist=min(p.lookahead, 0.15),
        max_lookahead_dist=p.lookahead,
        use_velocity_scaled_lookahead_dist=True,
        lookahead_time=p.lookahead / p.v_max,
        desired_linear_vel=p.v_max,
        xy_goal_tolerance=0.05,
        # The filter and the monitor are the safety layers: the follower's own check of
        # the arc to the carrot (robot disc, no margin) stops it for good where that arc
        # cuts a corner the path rounds at the margin.
        use_collision_detection=False,
    )
    return NavigationConfig(
        controller=p.controller,
        pursuit=pursuit,
        period=p.period,
        robot_radius=p.robot_radius,
        margin=p.margin,
        corner_radius=p.corner_radius,
        cbf=CbfConfig(alpha=p.cbf_gain, weights=(1.0, 0.02)) if p.cbf else None,
        smoother=smoother,
        zones=default_zones(p.robot_radius, p.margin) if p.collision_monitor else None,
        safety_period=p.safety_period,
    )


def default_zones(robot_radius: float, margin: float) -> tuple:
    """The monitor's zones for a disc robot whose plans keep ``margin`` [m] from obstacles:
    stop within a quarter of the margin of its edge, slow down to half within half the
    margin, and an approach footprint (the disc) keeping 1 s to collision."""
    return (
        Zone("stop", action="stop", shape=robot_radius + 0.25 * margin),
        Zone("slowdown", action="slowdown", shape=robot_radius + 0.5 * margin, slowdown_ratio=0.5),
        Zone("approach", action="approach", shape=robot_radius, time_before_collision=1.0),
    )


def replay_poses(session, trajectory, bounds, *, path_xy=None, radius=0.15, obstacles=None):
    """Meshcat replay of a mobile base following a (x, y, θ) trajectory, top view."""
    set_top_view(session.meshcat, *bounds)
    if path_xy is not None:
        paint_path(session.meshcat, path_xy)
    if obstacles is not None:
        paint_obstacles(session.meshcat, obstacles)
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(trajectory))
    painter = builder.AddSystem(MakeMobileBasePainter(session.meshcat, radius=radius))
    builder.Connect(source.get_output_port(), painter.get_input_port())
    diagram = builder.Build()
    duration = trajectory.end_time() - trajectory.start_time()
    session.simulate(diagram, diagram.CreateDefaultContext(), duration, label="replay", steps=10)


def longest_stall(t, nominal_v, v, *, moving=0.05, still=1e-3) -> float:
    """The longest time [s] the follower asked to move (|v_nom| > ``moving`` [m/s]) while
    the plant got no speed (|v| < ``still``): a safety layer holding the robot (a CBF-QP
    equilibrium in front of an obstacle, a monitor's stop zone) that no status names."""
    stalled = (np.abs(nominal_v) > moving) & (np.abs(v) < still)
    longest, start = 0.0, None
    for k, flag in enumerate(stalled):
        if flag and start is None:
            start = t[k]
        elif not flag and start is not None:
            longest, start = max(longest, t[k] - start), None
    if start is not None:
        longest = max(longest, t[-1] - start)
    return float(longest)


def filter_acting(status) -> np.ndarray:
    """Where the CBF filter changed the command: its ``status`` ACTIVE or RELAXED."""
    return np.isin(status, (CbfStatus.ACTIVE, CbfStatus.RELAXED))


def navigation_metrics(world: NavWorld, config: NavigationConfig, logs) -> dict:
    """Goal, collisions and clearance (from the world's exact shapes, independently of the
    stack), cross-track error to the path in force, filter activity."""
    t, pose = logs["t"], logs["pose"]
    clearance = clearances(world, t, pose[:, :2], config.robot_radius)
    distance = np.hypot(*(pose[:, :2] - world.goal).T)
    at_goal = np.flatnonzero(logs["follower_status"][:, 0] == GOAL_STATUS[config.controller])
    reached = bool(len(at_goal)) and distance[-1] <= GOAL_TOLERANCE
    moving = t <= (t[at_goal[0]] if reached else t[-1])
    # The cross-track error to the path in force: each path from its publication on.
    cross_track = np.zeros(len(t))
    times = [start for start, _ in logs["paths"]] + [np.inf]
    for (start, path), end in zip(logs["paths"], times[1:], strict=True):
        now = (t >= start) & (t < end)
        cross_track[now] = cross_track_errors(pose[now, :2], path) if now.any() else 0.0
    metrics = {
        "goal_reached": reached,
        "collisions": collisions(clearance),
        "min_clearance_m": float(clearance.min()),
        "max_cross_track_error_m": float(cross_track[moving].max()),
        "duration_s": float(t[at_goal[0]]) if reached else float("nan"),
        "final_distance_to_goal_m": float(distance[-1]),
        "filter_active_fraction": float(np.mean(filter_acting(logs["cbf_status"][:, 0])))
        if "cbf_status" in logs
        else 0.0,
        "replans": int(logs["replans"][-1, 0]),
        "stalled_s": longest_stall(t, logs["nominal"][:, 0], logs["command"][:, 0]),
    }
    if "monitor_status" in logs:
        metrics["monitor_active_fraction"] = float(np.mean(logs["monitor_status"][:, 0] != 0))
    return metrics


def navigation_figures(world: NavWorld, config, logs, clearance) -> dict:
    fig, (ax_map, ax_u) = plt.subplots(1, 2, figsize=(12, 5.5))
    grid = world.grid
    x0, x1, y0, y1 = world.bounds
    inflated = grid.inflate(config.robot_radius + config.margin)
    ax_map.imshow(
        inflated.occupied * 0.35 + grid.occupied * 0.65,
        origin="lower",
        extent=(x0, x1, y0, y1),
        cmap="Greys",
        vmin=0,
        vmax=1,
    )
    circles, velocities, appear = world.dynamic_circles()
    for (cx, cy, r), (vx, vy), t0 in zip(circles, velocities, appear, strict=True):
        if np.any((vx, vy)):
            ax_map.plot([cx, cx + vx * logs["t"][-1]], [cy, cy + vy * logs["t"][-1]], "m:")
        ax_map.add_patch(plt.Circle((cx, cy), r, color="m", alpha=0.4))
        ax_map.annotate(f"t ≥ {t0:.1f} s", (cx, cy), fontsize=7)
    ax_map.plot(*logs["initial_path"].T, "--", color="tab:red", label="plan")
    for k, (start, path) in enumerate(logs["paths"][1:], start=1):
        ax_map.plot(
            *path.T,
            "--",
            color="tab:purple",
            alpha=0.4 + 0.6 * k / (len(logs["paths"]) - 1),
            label=f"replan {k} (t = {start:.1f} s)",
        )
    pose = logs["pose"]
    ax_map.plot(pose[:, 0], pose[:, 1], color="tab:blue", label="robot")
    if "cbf_status" in logs:
        active = filter_acting(logs["cbf_status"][:, 0])
        ax_map.plot(
            pose[active, 0], pose[active, 1], ".", ms=3, color="tab:orange", label="CBF acting"
        )
    ax_map.plot(*world.goal, "g*", ms=12)
    ax_map.set(xlabel="x [m]", ylabel="y [m]", title="Map (inflated grey), plan and robot")
    ax_map.set_aspect("equal")
    ax_map.legend(loc="lower right", fontsize=8)
    t = logs["t"]
    ax_u.plot(t, logs["nominal"][:, 0], label="v follower [m/s]", alpha=0.6)
    ax_u.plot(t, logs["command"][:, 0], label="v to the wheels [m/s]")
    ax_u.plot(t, logs["command"][:, 1] / 4, label="ω to the wheels / 4 [rad/s]")
    ax_u.plot(t, clearance, label="clearance [m]", color="k")
    ax_u.axhline(0.0, color="k", lw=0.5)
    ax_u.set(xlabel="t [s]", title="Commands through the safety layers, clearance")
    ax_u.legend(fontsize=8)
    return {"Navigation: map, plan, robot; commands and clearance": fig}


def replay_navigation(session, world: NavWorld, config, logs):
    """Meshcat replay: the map, obstacles (unknown ones appear, moving ones move), the
    plans, and the robot with its look-ahead point and the filter's activity."""
    meshcat = session.meshcat
    set_top_view(meshcat, *world.bounds)
    grid = world.grid
    paint_occupancy(meshcat, grid.occupied, grid.resolution, grid.origin)
    paint_path(meshcat, logs["initial_path"], name="plan")
    for k, (_, path) in enumerate(logs["paths"][1:], start=1):  # every replan
        paint_path(meshcat, path, name=f"replan/{k}", rgba=PURPLE)
    circles, velocities, appear = world.dynamic_circles()
    paint_obstacles(meshcat, circles, name="dynamic")
    t = logs["t"]
    for k, ((cx, cy, _), (vx, vy), t0) in enumerate(zip(circles, velocities, appear, strict=True)):
        for time in t[::2]:
            meshcat.SetTransform(
                f"dynamic/{k}", RigidTransform([cx + vx * time, cy + vy * time, 0.1]), time
            )
            meshcat.SetProperty(f"dynamic/{k}", "visible", bool(time >= t0), time)
    active = (
        filter_acting(logs["cbf_status"][:, 0]).astype(float)
        if "cbf_status" in logs
        else np.zeros(len(t))
    )
    lookahead = logs.get("lookahead", logs["pose"][:, :2])
    trace = [logs["pose"], lookahead, active[:, None]]
    points = 0
    if "best_rollout" in logs:  # the dynamic window's choice: 8 of its rollout's points
        rollout = logs["best_rollout"].reshape(len(t), -1, 2)
        pick = np.linspace(0, rollout.shape[1] - 1, 8).round().astype(int)
        trace.append(rollout[:, pick].reshape(len(t), -1))
        points = len(pick)
    trace = np.hstack(trace)
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(t, trace.T)))
    painter = builder.AddSystem(
        MakeNavigationPainter(meshcat, radius=config.robot_radius, rollout_points=points)
    )
    builder.Connect(source.get_output_port(), painter.get_input_port())
    diagram = builder.Build()
    session.simulate(diagram, diagram.CreateDefaultContext(), t[-1], label="replay", steps=10)


def navigation_result(world: NavWorld, config: NavigationConfig, logs, session) -> ScenarioResult:
    """A scenario's result from :meth:`Navigation.logs`: :func:`navigation_metrics`, the
    figures, the logged arrays (``arrays.npz``), the world as JSON (``result.json``, to
    recheck the clearance with other tools) and, with Meshcat, the replay."""
    metrics = navigation_metrics(world, config, logs)
    clearance = clearances(world, logs["t"], logs["pose"][:, :2], config.robot_radius)
    figures = navigation_figures(world, config, logs, clearance)
    if session.meshcat is not None:
        replay_navigation(session, world, config, logs)
    # Every stage's command (v, ω); every path the replanner published, as rows (index,
    # x, y) with their publication times.
    stages = {"follower_command": "nominal", "filter_command": "safe"}
    stages |= {"smoother_command": "smoothed", "watchdog_command": "watchdog"}
    arrays = {"t": logs["t"], "pose": logs["pose"], "command": logs["command"]}
    arrays |= {key: logs[name] for key, name in stages.items() if name in logs}
    arrays |= {"clearance": clearance, "initial_path": logs["initial_path"]}
    arrays["final_path"] = logs["final_path"]
    arrays["path_times"] = np.array([start for start, _ in logs["paths"]])
    arrays["paths"] = np.vstack(
        [np.column_stack([np.full(len(p), k), p]) for k, (_, p) in enumerate(logs["paths"])]
    )
    data = {"world": world.as_json(), "robot_radius_m": config.robot_radius}
    return ScenarioResult(metrics, figures, data, arrays)
