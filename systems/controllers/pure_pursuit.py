r"""Regulated pure pursuit (Nav2's RPP) as a Drake block, for a unicycle or an Ackermann car.

The geometric law (Coulter 1992; course notes L21, §03 "Suivre une trajectoire" and
challenge ★(2)): with the look-ahead ("carrot") point at :math:`(x_r, y_r)` in the robot
frame, at distance :math:`d = \sqrt{x_r^2 + y_r^2}` and angle :math:`\alpha` (so
:math:`y_r = d \sin\alpha`), the arc tangent to the robot's heading through the carrot has
curvature

.. math::

    \kappa = \frac{2 y_r}{d^2} = \frac{2 \sin\alpha}{d}
    \;\; \Big(= \frac{2 \sin\alpha}{L_d} \text{ when the carrot is at } d = L_d\Big),
    \qquad \omega = v\,\kappa, \qquad
    \varphi = \mathrm{sat}_{\varphi_{max}}\big(\arctan(L\kappa)\big)
            = \mathrm{sat}_{\varphi_{max}}\Big(\arctan\frac{2 L \sin\alpha}{L_d}\Big)

(unicycle: yaw rate ω; Ackermann car of wheelbase L: steering angle φ, since
:math:`\dot\theta = v \tan\varphi / L`). The same arc is driven backwards with
:math:`v < 0`, so the law is unchanged on the reverse segments of a Reeds–Shepp path.

Pieces (usable on their own, vectorised over a batch):

* :func:`pursuit_curvature` — κ of a batch of poses and carrots; :func:`pursuit_steering`
  — the car's φ; :func:`curvature_limited_speed` and :func:`approach_limited_speed` —
  RPP's two speed regulations.
* :class:`PursuitPath` — a path prepared for following: points, arc length, per-segment
  direction of travel (+1 forward, −1 reverse), the cusps that split it into runs.
* :class:`PurePursuitLaw` — one controller step as a function of (path, memory, pose,
  obstacles), the memory being the block's discrete state: what Monte Carlo and benchmarks
  call without Drake.
* :class:`PurePursuit` — the LeafSystem.

References: R. C. Coulter, *Implementation of the Pure Pursuit Path Tracking Algorithm*,
CMU-RI-TR-92-01, 1992. S. Macenski, S. Singh, F. Martin, J. Ginés, *Regulated Pure Pursuit
for Robot Path Tracking*, Autonomous Robots, 2023 (Nav2's
``nav2_regulated_pure_pursuit_controller``, whose parameter names
:class:`PurePursuitConfig` keeps).
"""

from __future__ import annotations

import bisect
import enum
import math
from dataclasses import dataclass, fields

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.trajectories import Trajectory

from modelfirst.systems.plants.ackermann import Ackermann
from modelfirst.systems.safety.geometry import (
    MOVING_SIZE,
    GridDistance,
    Obstacles,
    moving_circles,
    signed_distances,
)
from modelfirst.systems.validation import check_choice, check_positive

_TINY = 1e-12  # [m²] below which the carrot is "on the robot" (no curvature)
_DUPLICATE = 1e-9  # [m] consecutive path points closer than this are one point


class PursuitStatus(enum.IntEnum):
    """What :class:`PurePursuit` is doing (its ``status`` output)."""

    TRACKING = 0  # following the path (curvature regulation may slow it)
    ROTATING = 1  # turning on the spot: to the path's heading, or to the goal's yaw
    APPROACHING = 2  # within approach_velocity_scaling_dist of a cusp or of the goal: slowing
    GOAL_REACHED = 3  # within the goal tolerances: command exactly zero (latched)
    COLLISION_AHEAD = 4  # the projected command hits an obstacle: stopped
    NO_PATH = 5  # no path yet: zero command
    INVALID_INPUT = 6  # non-finite pose or obstacles, or an unusable path on the port: zero
    GOAL_MISSED = 7  # passed the path's end farther than xy_goal_tolerance: stopped (latched)


# ---------------------------------------------------------------------------------------
# The law, vectorised


def _robot_frame(dx, dy, cos_t, sin_t):
    """(x_r, y_r, d²) of a world offset (dx, dy) seen from heading (cos θ, sin θ): plain
    arithmetic, so the same code runs on floats (the block) and on arrays (batches)."""
    xr = cos_t * dx + sin_t * dy
    yr = cos_t * dy - sin_t * dx
    return xr, yr, xr * xr + yr * yr


def pursuit_curvature(poses, carrots) -> np.ndarray:
    r"""Curvature :math:`\kappa = 2 y_r / d^2` [1/m] of the arc from each pose, tangent to
    its heading, through its carrot.

    Parameters
    ----------
    poses : (B, 3) or (3,)
        ``(x [m], y [m], θ [rad])``.
    carrots : (B, 2) or (2,)
        Look-ahead points ``(x, y)`` [m], world frame.

    Returns ``κ`` (B,) (a float for a single pose), positive when the carrot is on the
    left; 0 when a carrot is on the robot (:math:`d^2 < 10^{-12}` m²). With the carrot at
    :math:`(L_d\cos\alpha, L_d\sin\alpha)` in the robot frame it is exactly
    :math:`2\sin\alpha/L_d`.

    Example
    -------
    >>> float(pursuit_curvature([0.0, 0.0, 0.0], [0.0, 0.5]))  # carrot abeam at 0.5 m
    4.0
    """
    poses = np.asarray(poses, float)
    carrots = np.asarray(carrots, float)
    single = poses.ndim == 1 and carrots.ndim == 1
    poses, carrots = np.atleast_2d(poses), np.atleast_2d(carrots)
    if poses.shape[-1] != 3 or carrots.shape[-1] != 2:
        raise ValueError(
            f"poses must be (B, 3) and carrots (B, 2); found {poses.shape} and {carrots.shape}"
        )
    theta = poses[:, 2]
    _, yr, d2 = _robot_frame(
        carrots[:, 0] - poses[:, 0], carrots[:, 1] - poses[:, 1], np.cos(theta), np.sin(theta)
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.where(d2 > _TINY, 2.0 * yr / d2, 0.0)
    return float(kappa[0]) if single else kappa


def pursuit_steering(curvature, wheelbase: float, steering_max: float):
    r"""The car's steering angle for a curvature:
    :math:`\varphi = \mathrm{clip}(\arctan(L\kappa), \pm\varphi_{max})` [rad]
    (``wheelbase`` L [m], ``steering_max`` [rad]); vectorised over ``curvature``."""
    phi = np.clip(np.arctan(wheelbase * np.asarray(curvature, float)), -steering_max, steering_max)
    return float(phi) if phi.ndim == 0 else phi


def curvature_limited_speed(speed, curvature, min_radius: float):
    r"""RPP's curvature regulation: :math:`v\,R/R_{min}` when the turning radius
    :math:`R = 1/|\kappa|` is below ``min_radius`` :math:`R_{min}` [m], else ``speed``
    (vectorised). Nav2 writes it :math:`v (1 - |R - R_{min}| / R_{min})`."""
    speed = np.asarray(speed, float)
    with np.errstate(divide="ignore"):
        radius_scale = np.minimum(1.0, 1.0 / (np.abs(np.asarray(curvature, float)) * min_radius))
    out = speed * radius_scale
    return float(out) if out.ndim == 0 else out


def approach_limited_speed(
    speed, distance_to_end, remaining, scaling_dist: float, min_speed: float
):
    r"""RPP's slow-down before the end of a run (a cusp or the goal): when the length of
    path left ``remaining`` [m] is below ``scaling_dist`` [m], the speed becomes
    :math:`\min(v, \max(v\, e / d_s, v_{min}))` with :math:`e` the straight-line
    ``distance_to_end`` [m]; ``min_speed`` :math:`v_{min}` [m/s] keeps it moving
    (vectorised)."""
    speed = np.asarray(speed, float)
    scaled = np.maximum(speed * np.asarray(distance_to_end, float) / scaling_dist, min_speed)
    out = np.where(np.asarray(remaining) < scaling_dist, np.minimum(speed, scaled), speed)
    return float(out) if out.ndim == 0 else out


# ---------------------------------------------------------------------------------------
# Configuration


def _check_bool(name, value):
    if not isinstance(value, bool | np.bool_):
        raise TypeError(f"{name} must be a bool; found {type(value).__name__}")
    return bool(value)


@dataclass(frozen=True)
class PurePursuitConfig:
    r"""Parameters of :class:`PurePursuit`, with the names of Nav2's Regulated Pure Pursuit.

    Defaults are Nav2's, scaled for our small robot (Unicycle: 16 cm track; course Ex3:
    20 Hz, :math:`L_d \approx 0.3` m): distances halved (``lookahead_dist`` 0.6 → 0.3 m,
    ``regulated_linear_scaling_min_radius`` 0.9 → 0.45 m, ...), ``desired_linear_vel``
    0.5 → 0.3 m/s and the regulated floor in proportion (0.25 → 0.15 m/s), the goal
    tolerance that of :class:`~modelfirst.systems.controllers.WaypointFollower`
    (0.05 m); times, angles and rates kept. Unknown names are rejected (``TypeError``).

    Attributes
    ----------
    lookahead_dist : float
        :math:`L_d` [m], the carrot's distance from the robot (0.3).
    min_lookahead_dist, max_lookahead_dist : float
        Bounds [m] of the velocity-scaled look-ahead (0.15, 0.45); ``min ≤ lookahead_dist
        ≤ max`` is required.
    lookahead_time : float
        [s] with ``use_velocity_scaled_lookahead_dist``:
        :math:`L_d = \mathrm{clip}(|v| t_{la}, L_{min}, L_{max})`, :math:`v` the last
        commanded speed (1.5).
    use_velocity_scaled_lookahead_dist : bool
        Adaptive pure pursuit (False).
    desired_linear_vel : float
        [m/s] cruise speed (0.3). Nav2 renamed it ``max_linear_vel``.
    use_regulated_linear_velocity_scaling : bool
        Slow down in tight turns: :func:`curvature_limited_speed` (True).
    regulated_linear_scaling_min_radius : float
        :math:`R_{min}` [m] below which it slows (0.45).
    regulated_linear_scaling_min_speed : float
        [m/s] floor of the regulated speeds (0.15); the approach slow-down may go below.
    use_cost_regulated_linear_velocity_scaling : bool
        Slow down near obstacles (False, as Nav2's README): with a clearance
        :math:`c` [m] (distance of the robot disc to the nearest obstacle) below
        ``cost_scaling_dist``, :math:`v \leftarrow v\, g\, c / c_s`. Nav2 derives c from
        the inflation costs; here it is the exact distance.
    cost_scaling_dist : float
        :math:`c_s` [m] (0.3).
    cost_scaling_gain : float
        :math:`g` (1.0, at most 1).
    use_fixed_curvature_lookahead : bool
        Regulate the speed with the curvature to a second carrot at
        ``curvature_lookahead_dist`` (False).
    curvature_lookahead_dist : float
        [m] (0.3).
    use_rotate_to_heading : bool or None
        Turn on the spot towards the path when its heading is off by more than
        ``rotate_to_heading_min_angle``, and to the goal's yaw at the end. ``None`` (the
        default): True for the unicycle, False for the car. The car cannot turn on the
        spot: ``True`` with an Ackermann vehicle is rejected by :class:`PurePursuit`.
    rotate_to_heading_angular_vel : float
        [rad/s] turning rate on the spot (1.8).
    rotate_to_heading_min_angle : float
        [rad] in (0, π) (0.785).
    max_angular_accel : float
        [rad/s²] (3.2): the unicycle's yaw rate changes by at most this times the period
        between updates, in every mode (RPP applies it to rotations only); on the spot the
        rate is also kept below :math:`\sqrt{2 a |\Delta\theta|}` so that it stops on the
        heading. ``inf`` disables it. Not applied to the car's steering.
    approach_velocity_scaling_dist : float
        [m] of path left at which the slow-down before a cusp or the goal starts
        (:func:`approach_limited_speed`) (0.3; Nav2 0.6).
    min_approach_linear_velocity : float
        [m/s] floor of that slow-down (0.05).
    use_collision_detection : bool
        Project the command along its arc and stop (``COLLISION_AHEAD``) if the robot
        disc would touch an obstacle (True).
    max_allowed_time_to_collision_up_to_carrot : float
        [s] of that projection, bounded by the time to reach the carrot (1.0).
    allow_reversing : bool
        Drive reverse segments backwards (False). With True, the direction of travel of
        each segment comes from the path's headings θ (motion against θ: reverse) or from
        the block's ``directions`` argument. With False every segment is driven forward
        and θ only gives the goal yaw. (Nav2 forbids it together with
        ``use_rotate_to_heading`` because it guesses the direction from the carrot; here
        the direction is the path's, so both may be on.)
    xy_goal_tolerance : float
        [m] the goal (and a cusp) counts as reached within this distance (0.05; Nav2's
        goal checker 0.25 for a 0.5 m robot).
    yaw_goal_tolerance : float
        [rad] for the final rotation to the goal's yaw (0.25).
    max_robot_pose_search_dist : float
        [m] of path ahead of the last progress point searched for the closest point and
        the carrot (1.0; at least the largest look-ahead). Progress is monotone: a part
        of a self-crossing path farther along than this is never jumped to.
    """

    lookahead_dist: float = 0.3
    min_lookahead_dist: float = 0.15
    max_lookahead_dist: float = 0.45
    lookahead_time: float = 1.5
    use_velocity_scaled_lookahead_dist: bool = False
    desired_linear_vel: float = 0.3
    use_regulated_linear_velocity_scaling: bool = True
    regulated_linear_scaling_min_radius: float = 0.45
    regulated_linear_scaling_min_speed: float = 0.15
    use_cost_regulated_linear_velocity_scaling: bool = False
    cost_scaling_dist: float = 0.3
    cost_scaling_gain: float = 1.0
    use_fixed_curvature_lookahead: bool = False
    curvature_lookahead_dist: float = 0.3
    use_rotate_to_heading: bool | None = None
    rotate_to_heading_angular_vel: float = 1.8
    rotate_to_heading_min_angle: float = 0.785
    max_angular_accel: float = 3.2
    approach_velocity_scaling_dist: float = 0.3
    min_approach_linear_velocity: float = 0.05
    use_collision_detection: bool = True
    max_allowed_time_to_collision_up_to_carrot: float = 1.0
    allow_reversing: bool = False
    xy_goal_tolerance: float = 0.05
    yaw_goal_tolerance: float = 0.25
    max_robot_pose_search_dist: float = 1.0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "use_rotate_to_heading":
                if value is not None:
                    _check_bool(f.name, value)
            elif f.type == "bool":
                _check_bool(f.name, value)
        for name in (
            "lookahead_dist",
            "min_lookahead_dist",
            "max_lookahead_dist",
            "lookahead_time",
            "desired_linear_vel",
            "regulated_linear_scaling_min_radius",
            "cost_scaling_dist",
            "cost_scaling_gain",
            "curvature_lookahead_dist",
            "rotate_to_heading_angular_vel",
            "rotate_to_heading_min_angle",
            "approach_velocity_scaling_dist",
            "max_allowed_time_to_collision_up_to_carrot",
            "xy_goal_tolerance",
            "yaw_goal_tolerance",
            "max_robot_pose_search_dist",
        ):
            check_positive(name, getattr(self, name))
        check_positive("max_angular_accel", self.max_angular_accel, allow_inf=True)
        for name in ("regulated_linear_scaling_min_speed", "min_approach_linear_velocity"):
            check_positive(name, getattr(self, name), allow_zero=True)
        if not self.min_lookahead_dist <= self.lookahead_dist <= self.max_lookahead_dist:
            raise ValueError(
                "lookahead distances must satisfy min_lookahead_dist <= lookahead_dist <= "
                f"max_lookahead_dist; found {self.min_lookahead_dist} <= "
                f"{self.lookahead_dist} <= {self.max_lookahead_dist}"
            )
        for name in ("regulated_linear_scaling_min_speed", "min_approach_linear_velocity"):
            if getattr(self, name) > self.desired_linear_vel:
                raise ValueError(
                    f"{name} must be <= desired_linear_vel ({self.desired_linear_vel}); "
                    f"found {getattr(self, name)}"
                )
        if self.cost_scaling_gain > 1.0:
            raise ValueError(f"cost_scaling_gain must be <= 1; found {self.cost_scaling_gain}")
        if self.rotate_to_heading_min_angle >= math.pi:
            raise ValueError(
                f"rotate_to_heading_min_angle must be < π; found {self.rotate_to_heading_min_angle}"
            )
        if self.yaw_goal_tolerance >= math.pi:
            raise ValueError(f"yaw_goal_tolerance must be < π; found {self.yaw_goal_tolerance}")
        needed = max(
            self.max_lookahead_dist if self.use_velocity_scaled_lookahead_dist else 0.0,
            self.lookahead_dist,
            self.curvature_lookahead_dist if self.use_fixed_curvature_lookahead else 0.0,
        )
        if self.max_robot_pose_search_dist < needed:
            raise ValueError(
                f"max_robot_pose_search_dist must be >= the largest look-ahead ({needed} m); "
                f"found {self.max_robot_pose_search_dist}"
            )


# ---------------------------------------------------------------------------------------
# The path


def _frozen(array):
    array = np.ascontiguousarray(array)
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class PursuitPath:
    """A path prepared for following (immutable; build it with :meth:`from_array`).

    ``points`` (N, 2) [m] with no two consecutive ones equal; ``arclength`` (N,) [m] from
    the first point; ``unit`` (N−1, 2) and ``length`` (N−1,) [m] of each segment;
    ``directions`` (N−1,) the direction of travel of each segment (+1 forward, −1
    reverse); ``goal_yaw`` [rad] the last heading when the path gave headings, else
    ``None``. ``run_first`` / ``run_last`` (R,) are the first and last segment of each run
    (a stretch between cusps, driven in one direction ``run_sign`` (R,)): a cusp is where
    the direction changes or the path turns back on itself (successive segments with a
    negative dot product, as Nav2 detects them).
    """

    points: np.ndarray
    arclength: np.ndarray
    unit: np.ndarray
    length: np.ndarray
    directions: np.ndarray
    goal_yaw: float | None
    run_first: np.ndarray
    run_last: np.ndarray
    run_sign: np.ndarray

    def __post_init__(self):
        # Contiguous columns for the vectorised window searches, Python lists for the
        # scalar reads of the step (a list index is ~10x faster than a numpy one).
        put = object.__setattr__
        put(self, "_px", _frozen(self.points[:, 0]))
        put(self, "_py", _frozen(self.points[:, 1]))
        put(self, "_ux", _frozen(self.unit[:, 0]))
        put(self, "_uy", _frozen(self.unit[:, 1]))
        put(self, "_xs", self.points[:, 0].tolist())
        put(self, "_ys", self.points[:, 1].tolist())
        put(self, "_uxs", self.unit[:, 0].tolist())
        put(self, "_uys", self.unit[:, 1].tolist())
        put(self, "_lens", self.length.tolist())
        put(self, "_arcs", self.arclength.tolist())
        put(self, "_run_last", self.run_last.tolist())
        put(self, "_run_first", self.run_first.tolist())
        put(self, "_run_sign", self.run_sign.tolist())

    def __deepcopy__(self, memo):  # immutable: Drake's copies of the Context share it
        return self

    @property
    def cusps(self) -> np.ndarray:
        """Indices of the points where one run ends and the next begins."""
        return self.run_first[1:].copy()

    @property
    def total_length(self) -> float:
        return float(self.arclength[-1])

    @classmethod
    def from_array(
        cls, path, *, directions=None, allow_reversing: bool = False, samples: int | None = None
    ) -> PursuitPath:
        """Prepare ``path``: an array (N, 2) ``(x, y)`` or (N, 3) ``(x, y, θ)`` [m, m,
        rad], or a ``pydrake.trajectories.Trajectory`` with 2 or 3 rows (sampled at
        ``samples`` uniform times; default: about every 5 mm, 201 to 100001 samples).

        ``directions`` (N,) or (N−1,) of ±1, the direction of travel from each point to
        the next (the last value of an (N,) array is unused), needs ``allow_reversing``.
        Without it and with ``allow_reversing``, a segment is reverse when its motion is
        against the headings at its ends (:math:`\\Delta p \\cdot (u(\\theta_i) +
        u(\\theta_{i+1})) < 0`). Raises ``ValueError`` for a non-finite path or one with
        fewer than two distinct points.
        """
        if isinstance(path, Trajectory):
            path = _sample_trajectory(path, samples)
        array = np.asarray(path, dtype=float)
        if array.ndim != 2 or array.shape[1] not in (2, 3):
            raise ValueError(f"path must have shape (N, 2) or (N, 3); found {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError("path must be finite")
        xy = array[:, :2]
        step = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.zeros(0)
        keep = np.concatenate([[True], step > _DUPLICATE])
        kept = np.flatnonzero(keep)
        if len(kept) < 2:
            raise ValueError(f"path must hold at least two distinct points; found {len(kept)}")
        points = xy[kept]
        delta = np.diff(points, axis=0)
        length = np.hypot(delta[:, 0], delta[:, 1])
        unit = delta / length[:, None]
        # Original segment feeding each kept segment: the last non-degenerate one before
        # the kept end point.
        feeding = kept[1:] - 1
        if directions is not None:
            if not allow_reversing:
                raise ValueError("directions need config.allow_reversing=True")
            d = np.asarray(directions, float).ravel()
            if d.shape not in ((len(array),), (len(array) - 1,)):
                raise ValueError(
                    f"directions must have shape ({len(array)},) or ({len(array) - 1},); "
                    f"found {d.shape}"
                )
            if not np.all((d == 1.0) | (d == -1.0)):
                raise ValueError("directions must hold only +1 (forward) and -1 (reverse)")
            signs = d[feeding]
        elif allow_reversing and array.shape[1] == 3:
            theta = array[kept, 2]
            heading = np.cos(theta[:-1]) + np.cos(theta[1:]), np.sin(theta[:-1]) + np.sin(theta[1:])
            dot = delta[:, 0] * heading[0] + delta[:, 1] * heading[1]
            signs = np.where(dot < 0.0, -1.0, 1.0)
        else:
            signs = np.ones(len(length))
        folds = np.einsum("ij,ij->i", unit[:-1], unit[1:]) < 0.0
        flips = signs[:-1] != signs[1:]
        boundaries = np.flatnonzero(folds | flips) + 1  # first segment of each later run
        run_first = np.concatenate([[0], boundaries]).astype(np.int64)
        run_last = np.concatenate([boundaries - 1, [len(length) - 1]]).astype(np.int64)
        goal_yaw = float(array[-1, 2]) if array.shape[1] == 3 else None
        return cls(
            points=_frozen(points),
            arclength=_frozen(np.concatenate([[0.0], np.cumsum(length)])),
            unit=_frozen(unit),
            length=_frozen(length),
            directions=_frozen(signs),
            goal_yaw=goal_yaw,
            run_first=_frozen(run_first),
            run_last=_frozen(run_last),
            run_sign=_frozen(signs[run_first]),
        )


def _sample_trajectory(trajectory: Trajectory, samples):
    if trajectory.cols() != 1 or trajectory.rows() not in (2, 3):
        raise ValueError(
            "a path trajectory must have 2 rows (x, y) or 3 (x, y, θ) and one column; found "
            f"{trajectory.rows()}×{trajectory.cols()}"
        )
    t0, t1 = trajectory.start_time(), trajectory.end_time()
    if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
        raise ValueError(f"a path trajectory must span a finite time; found [{t0}, {t1}]")
    if samples is None:
        coarse = np.array([trajectory.value(t).ravel() for t in np.linspace(t0, t1, 201)])
        length = float(np.sum(np.hypot(*np.diff(coarse[:, :2], axis=0).T)))
        samples = int(np.clip(np.ceil(length / 0.005) + 1, 201, 100001))
    elif isinstance(samples, bool) or not isinstance(samples, int) or samples < 2:
        raise ValueError(f"samples must be an integer >= 2; found {samples!r}")
    return np.array([trajectory.value(t).ravel() for t in np.linspace(t0, t1, samples)])


# ---------------------------------------------------------------------------------------
# One step

# The memory (the block's discrete state): command, outputs and progress.
MEMORY_FIELDS = (
    "v",  # [m/s] commanded speed
    "turn",  # ω [rad/s] (unicycle) or φ [rad] (car)
    "status",  # PursuitStatus
    "carrot_x",  # [m] (NaN: none)
    "carrot_y",
    "cross_track_error",  # [m] distance to the path ahead of the progress point (NaN: none)
    "run",  # index of the run being followed
    "segment",  # index of the segment holding the progress point
    "progress",  # [m] arc length of the progress point
    "phase",  # 0 following, 1 at the goal (turning to its yaw), 2 done, 3 missed
    "yaw_rate",  # [rad/s] the commanded yaw rate, for the angular acceleration limit
)
_V, _TURN, _STATUS, _CX, _CY, _CTE, _RUN, _SEG, _S, _PHASE, _RATE = range(len(MEMORY_FIELDS))
_FOLLOW, _AT_GOAL, _DONE, _MISSED = 0.0, 1.0, 2.0, 3.0


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


class PurePursuitLaw:
    r"""One regulated-pure-pursuit step, a pure function of its arguments.

    ``step(path, memory, pose, moving=None) -> memory`` reads the previous memory (the
    :data:`MEMORY_FIELDS` vector, :meth:`initial_memory` at first), the pose
    ``(x, y, θ)`` and the moving obstacles (k·5 rows ``(x, y, r, vx, vy)``) and returns
    the next one, whose first two entries are the command. Nothing is kept on ``self``
    between calls. Per call the work is proportional to the number of path points within
    ``max_robot_pose_search_dist`` ahead of the progress point, not to the path's length.

    The step, in order:

    1. Non-finite pose or obstacles → zero command, ``INVALID_INPUT``; no path →
       ``NO_PATH``; latched ``GOAL_REACHED`` / ``GOAL_MISSED`` → zero.
    2. Progress: the closest point of the path to the robot among the segments starting
       within the search distance ahead of the last progress point, in the current run,
       never behind it.
    3. End of the run. A cusp is reached when the robot has passed it (crossed the normal
       to the run's last segment at its end): the next run starts there, so the
       direction flips only then. The goal is reached within ``xy_goal_tolerance`` of it
       (and within 3 tolerances of it along the path: passing by the end of a path that
       comes back to it does not count) or when passed: the robot stops, turns to the
       goal's yaw if the path gave one (unicycle with rotate-to-heading), then
       ``GOAL_REACHED`` (latched); passed farther than the tolerance: ``GOAL_MISSED``
       (latched).
    4. Carrot: the first point of the run at distance :math:`L_d` from the robot (circle ∩
       segment, as Nav2); if the run ends closer, the run's last segment is extended
       beyond its end to distance :math:`L_d` (the carrot never passes a cusp, and the
       curvature does not blow up as the end nears); if even the closest point is farther
       than :math:`L_d`, the carrot is the closest point.
    5. Unicycle with rotate-to-heading: the carrot more than ``rotate_to_heading_min_angle``
       off the direction of travel → turn on the spot (``ROTATING``).
    6. Otherwise :math:`v` = ``desired_linear_vel``, regulated by curvature, proximity and
       approach to the end of the run (``APPROACHING``), signed by the run's direction;
       :math:`\omega = v\kappa` or :math:`\varphi = \arctan(L\kappa)`.
    7. Unicycle: ω limited to the last ω ± ``max_angular_accel`` × period (tracking and
       turning on the spot; a stop brakes at once).
    8. Collision: the disc of ``robot_radius`` moved along the commanded arc for
       :math:`\min(T_{max}, d_{carrot}/|v|)` (static obstacles and, at their predicted
       positions, the moving ones) touching anything → zero command, ``COLLISION_AHEAD``.
    """

    def __init__(
        self,
        config: PurePursuitConfig = PurePursuitConfig(),
        *,
        vehicle="unicycle",
        period: float = 1 / 16,
        obstacles: Obstacles | None = None,
        grid: GridDistance | None = None,
        robot_radius: float = 0.1,
    ):
        if not isinstance(config, PurePursuitConfig):
            raise TypeError(f"config must be a PurePursuitConfig; found {type(config).__name__}")
        if isinstance(vehicle, str):
            check_choice("vehicle", vehicle, ("unicycle",))
            self.car = None
        elif isinstance(vehicle, Ackermann):
            self.car = vehicle
        else:
            raise TypeError(
                f"vehicle must be 'unicycle' or an Ackermann model; found {type(vehicle).__name__}"
            )
        if config.use_rotate_to_heading and self.car is not None:
            raise ValueError(
                "use_rotate_to_heading=True needs a vehicle that turns on the spot; an "
                "Ackermann car cannot (leave it None or set it False)"
            )
        if obstacles is not None and not isinstance(obstacles, Obstacles):
            raise TypeError(f"obstacles must be an Obstacles; found {type(obstacles).__name__}")
        if grid is not None and not isinstance(grid, GridDistance):
            raise TypeError(f"grid must be a GridDistance; found {type(grid).__name__}")
        self.config = config
        self.period = check_positive("period", period)
        self.robot_radius = check_positive("robot_radius", robot_radius)
        self.obstacles = obstacles if obstacles is not None and obstacles.count else None
        self.grid = grid
        self._bounds = None if self.obstacles is None else _bounding_circles(self.obstacles)
        self.rotates = self.car is None and config.use_rotate_to_heading is not False
        self.turn_step = config.max_angular_accel * self.period  # [rad/s] per update

    # -- memory ---------------------------------------------------------------------------

    @staticmethod
    def initial_memory(path: PursuitPath | None) -> np.ndarray:
        """The memory before the first step: zero command, progress at the path's start."""
        memory = np.zeros(len(MEMORY_FIELDS))
        memory[[_CX, _CY, _CTE]] = np.nan
        memory[_STATUS] = PursuitStatus.NO_PATH if path is None else PursuitStatus.TRACKING
        return memory

    @staticmethod
    def restart(memory: np.ndarray) -> np.ndarray:
        """The memory for a new path: progress back to its start (the next step finds the
        closest point within the search distance of it), goal latches cleared; the last
        command is kept (for the acceleration limit)."""
        memory = np.array(memory, float)
        memory[[_RUN, _SEG, _S, _PHASE]] = 0.0
        return memory

    # -- the step -------------------------------------------------------------------------

    def step(self, path: PursuitPath | None, memory, pose, moving=None) -> np.ndarray:
        """The next memory (see the class docstring); ``memory[:2]`` is the command."""
        m = memory.tolist() if isinstance(memory, np.ndarray) else [float(v) for v in memory]
        if isinstance(pose, np.ndarray):
            x, y, theta = pose.tolist()
        else:
            x, y, theta = (float(v) for v in pose)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(theta)):
            return self._stopped(m, PursuitStatus.INVALID_INPUT, clear=True)
        circles = velocities = None
        if moving is not None and len(moving):
            moving = np.asarray(moving, float)
            if not math.isfinite(float(moving.sum())):  # any NaN or inf (or overflow)
                return self._stopped(m, PursuitStatus.INVALID_INPUT, clear=True)
            circles, velocities = moving_circles(moving)
            if not len(circles):
                circles = None
        if path is None:
            return self._stopped(m, PursuitStatus.NO_PATH, clear=True)
        phase = m[_PHASE]
        cfg = self.config
        tolerance = cfg.xy_goal_tolerance
        window = cfg.max_robot_pose_search_dist
        run, segment, progress = int(m[_RUN]), int(m[_SEG]), m[_S]
        last_run = len(path._run_first) - 1
        while True:
            segment, progress, cte = _project(path, x, y, run, segment, progress, window)
            end_index = path._run_last[run] + 1
            ex, ey = path._xs[end_index], path._ys[end_index]
            to_end = math.hypot(x - ex, y - ey)
            # Within the tolerance of the end *and* near it along the path (a path that
            # passes by its own end earlier does not end there), or beyond its last normal.
            near = to_end <= tolerance and path._arcs[end_index] - progress <= 3.0 * tolerance
            passed = False
            if segment == end_index - 1:
                passed = (x - ex) * path._uxs[segment] + (y - ey) * path._uys[segment] > 0.0
            if phase == _FOLLOW and (passed or (near and run == last_run)):
                if run < last_run:  # a cusp, passed: the next run starts here
                    run += 1
                    segment = path._run_first[run]
                    progress = path._arcs[segment]
                    continue
                phase = _AT_GOAL if to_end <= tolerance else _MISSED
            break
        m[_RUN], m[_SEG], m[_S], m[_CTE] = float(run), float(segment), progress, cte
        cos_t, sin_t = math.cos(theta), math.sin(theta)
        if phase != _FOLLOW:
            m[_PHASE] = phase
            m[_CX], m[_CY] = ex, ey
            if phase == _MISSED:
                return self._stopped(m, PursuitStatus.GOAL_MISSED)
            if phase == _DONE:
                return self._stopped(m, PursuitStatus.GOAL_REACHED)
            if not self.rotates or path.goal_yaw is None:
                m[_PHASE] = _DONE
                return self._stopped(m, PursuitStatus.GOAL_REACHED)
            error = _wrap(path.goal_yaw - theta)
            if abs(error) <= cfg.yaw_goal_tolerance:
                m[_PHASE] = _DONE
                return self._stopped(m, PursuitStatus.GOAL_REACHED)
            return self._rotate(m, error)

        # Look-ahead and carrot.
        if cfg.use_velocity_scaled_lookahead_dist:
            lookahead = min(
                max(abs(m[_V]) * cfg.lookahead_time, cfg.min_lookahead_dist),
                cfg.max_lookahead_dist,
            )
        else:
            lookahead = cfg.lookahead_dist
        cx, cy = _carrot(path, x, y, run, segment, progress, lookahead, window)
        m[_CX], m[_CY] = cx, cy
        xr, yr, d2 = _robot_frame(cx - x, cy - y, cos_t, sin_t)
        kappa = 2.0 * yr / d2 if d2 > _TINY else 0.0
        sign = path._run_sign[run]
        if self.rotates:
            angle = math.atan2(yr, xr) if d2 > _TINY else 0.0
            if sign < 0.0:
                angle = _wrap(angle + math.pi)
            if abs(angle) > cfg.rotate_to_heading_min_angle:
                return self._rotate(m, angle)

        # Speed: curvature, proximity, approach regulation (RPP's applyConstraints).
        speed = cfg.desired_linear_vel
        regulated = speed
        if cfg.use_regulated_linear_velocity_scaling:
            curvature = kappa
            if cfg.use_fixed_curvature_lookahead:
                kx, ky = _carrot(
                    path, x, y, run, segment, progress, cfg.curvature_lookahead_dist, window
                )
                _, kyr, kd2 = _robot_frame(kx - x, ky - y, cos_t, sin_t)
                curvature = 2.0 * kyr / kd2 if kd2 > _TINY else 0.0
            if abs(curvature) * cfg.regulated_linear_scaling_min_radius > 1.0:
                regulated = speed / (abs(curvature) * cfg.regulated_linear_scaling_min_radius)
        if cfg.use_cost_regulated_linear_velocity_scaling:
            clearance = self._clearance(x, y, circles)
            if clearance < cfg.cost_scaling_dist:
                regulated = min(
                    regulated,
                    speed * cfg.cost_scaling_gain * max(clearance, 0.0) / cfg.cost_scaling_dist,
                )
        speed = max(regulated, cfg.regulated_linear_scaling_min_speed)
        status = PursuitStatus.TRACKING
        remaining = path._arcs[end_index] - progress
        if remaining < cfg.approach_velocity_scaling_dist:
            status = PursuitStatus.APPROACHING
            approach = max(
                speed * to_end / cfg.approach_velocity_scaling_dist,
                cfg.min_approach_linear_velocity,
            )
            speed = min(speed, approach)
        v = sign * min(speed, cfg.desired_linear_vel)
        if self.car is None:
            rate = v * kappa
            if self.turn_step < math.inf:
                rate = min(max(rate, m[_RATE] - self.turn_step), m[_RATE] + self.turn_step)
            turn = rate
        else:
            car = self.car
            turn = min(max(math.atan(car.wheelbase * kappa), -car.steering_max), car.steering_max)
            rate = v * math.tan(turn) / car.wheelbase
        if cfg.use_collision_detection and self._collides(
            x, y, theta, v, rate, math.sqrt(d2), circles, velocities
        ):
            return self._stopped(m, PursuitStatus.COLLISION_AHEAD)
        m[_V], m[_TURN], m[_RATE], m[_STATUS] = v, turn, rate, float(status)
        return np.array(m)

    # -- helpers --------------------------------------------------------------------------

    def _stopped(self, m, status, *, clear=False):
        m[_V] = m[_TURN] = m[_RATE] = 0.0
        m[_STATUS] = float(status)
        if clear:
            m[_CX] = m[_CY] = m[_CTE] = math.nan
        return np.array(m)

    def _rotate(self, m, angle):
        """Turn on the spot towards ``angle`` [rad] (robot frame), RPP's rotateToHeading."""
        cfg = self.config
        rate = math.copysign(cfg.rotate_to_heading_angular_vel, angle)
        if self.turn_step < math.inf:
            # The fastest rate from which braking by b = a·T per update stops within the
            # angle: ω (ω + b) = 2 a |Δθ| (→ √(2 a |Δθ|) as T → 0); it falls by exactly b
            # per update, so braking on it respects the acceleration limit.
            b = self.turn_step
            stop = 0.5 * (math.sqrt(b * b + 8.0 * cfg.max_angular_accel * abs(angle)) - b)
            if abs(rate) > stop:
                rate = math.copysign(stop, angle)
            rate = min(max(rate, m[_RATE] - b), m[_RATE] + b)
        m[_V], m[_TURN], m[_RATE] = 0.0, rate, rate
        m[_STATUS] = float(PursuitStatus.ROTATING)
        return np.array(m)

    def _clearance(self, x, y, circles) -> float:
        """Distance [m] from the robot disc to the nearest obstacle (inf: none)."""
        best = math.inf
        point = np.array([[x, y]])
        if self.obstacles is not None:
            best = min(best, float(signed_distances(point, self.obstacles)[0].min()))
        if self.grid is not None:
            best = min(best, float(self.grid(point)[0][0]))
        if circles is not None:
            gaps = np.hypot(circles[:, 0] - x, circles[:, 1] - y) - circles[:, 2]
            best = min(best, float(gaps.min()))
        return best - self.robot_radius

    def _collides(self, x, y, theta, v, rate, carrot_dist, circles, velocities) -> bool:
        """Does the disc, moved along the arc of (v, rate) for the projection time, touch
        an obstacle? Obstacles out of reach (bounding circles) are skipped; the arc is
        sampled every robot_radius / 4 of travel (between samples the disc can miss a
        corner by at most 0.8 % of its radius)."""
        if v == 0.0:
            return False
        cfg = self.config
        horizon = min(cfg.max_allowed_time_to_collision_up_to_carrot, carrot_dist / abs(v))
        radius = self.robot_radius
        reach = abs(v) * horizon + radius  # nothing farther from the robot can be touched
        static = self.obstacles is not None
        if static:
            bx, by, br = self._bounds
            static = bool((np.hypot(bx - x, by - y) - br).min() < reach)
        if circles is not None:
            drift = np.hypot(velocities[:, 0], velocities[:, 1]) * horizon
            near = np.hypot(circles[:, 0] - x, circles[:, 1] - y) - circles[:, 2] - drift < reach
            circles, velocities = (circles[near], velocities[near]) if near.any() else (None, None)
        if not static and circles is None and self.grid is None:
            return False
        count = max(1, math.ceil(abs(v) * horizon / (0.25 * radius)))
        t = np.arange(1.0, count + 1.0) * (horizon / count)
        heading = theta + rate * t
        if abs(rate) > 1e-9:
            px = x + v / rate * (np.sin(heading) - math.sin(theta))
            py = y - v / rate * (np.cos(heading) - math.cos(theta))
        else:
            px = x + v * t * math.cos(theta)
            py = y + v * t * math.sin(theta)
        if static:
            d, _ = signed_distances(np.column_stack([px, py]), self.obstacles)
            if d.min() < radius:
                return True
        if self.grid is not None:
            d, _ = self.grid(np.column_stack([px, py]))
            if d.min() < radius:
                return True
        if circles is not None:
            ox = circles[None, :, 0] + velocities[None, :, 0] * t[:, None]
            oy = circles[None, :, 1] + velocities[None, :, 1] * t[:, None]
            gaps = np.hypot(px[:, None] - ox, py[:, None] - oy) - circles[None, :, 2]
            if gaps.min() < radius:
                return True
        return False


def _bounding_circles(obstacles: Obstacles):
    """(x, y, r) arrays of a circle enclosing each obstacle, for a quick rejection."""
    centres, radii = [obstacles.circles[:, :2]], [obstacles.circles[:, 2]]
    for vertices in obstacles.polygons:
        centre = vertices.mean(axis=0)
        centres.append(centre[None])
        radii.append(np.array([np.hypot(*(vertices - centre).T).max()]))
    if len(obstacles.segments):
        middle = obstacles.segments.mean(axis=1)
        centres.append(middle)
        radii.append(0.5 * np.hypot(*(obstacles.segments[:, 1] - obstacles.segments[:, 0]).T))
    centres, radii = np.concatenate(centres), np.concatenate(radii)
    return centres[:, 0].copy(), centres[:, 1].copy(), radii


_SMALL = 16  # windows of at most this many segments are searched in plain Python


def _window_end(path: PursuitPath, run: int, progress: float, window: float) -> int:
    """Last segment of the run starting within ``window`` [m] of arc length ahead."""
    limit = bisect.bisect_right(path._arcs, progress + window) - 1
    return min(path._run_last[run], max(limit, 0))


def _project(path, x, y, run, segment, progress, window):
    """(segment, progress [m], distance [m]) of the closest point to (x, y) among the
    segments of the run within ``window`` ahead, not behind ``progress``."""
    last = _window_end(path, run, progress, window)
    xs, ys, uxs, uys, lens, arcs = path._xs, path._ys, path._uxs, path._uys, path._lens, path._arcs
    floor = progress - arcs[segment]  # the progress point's offset on its segment
    if last - segment < _SMALL:
        best, best_k, best_t = math.inf, segment, 0.0
        for k in range(segment, last + 1):
            rx, ry = x - xs[k], y - ys[k]
            ux, uy = uxs[k], uys[k]
            t = rx * ux + ry * uy
            t = 0.0 if t < 0.0 else (lens[k] if t > lens[k] else t)
            if k == segment and t < floor:
                t = floor
            dx, dy = rx - t * ux, ry - t * uy
            d2 = dx * dx + dy * dy
            if d2 < best:
                best, best_k, best_t = d2, k, t
        return best_k, arcs[best_k] + best_t, math.sqrt(best)
    window_slice = slice(segment, last + 1)
    ux, uy = path._ux[window_slice], path._uy[window_slice]
    rx = x - path._px[window_slice]
    ry = y - path._py[window_slice]
    t = np.minimum(np.maximum(rx * ux + ry * uy, 0.0), path.length[window_slice])
    if t[0] < floor:
        t[0] = floor
    rx -= t * ux
    ry -= t * uy
    rx *= rx
    ry *= ry
    rx += ry
    j = int(rx.argmin())
    return segment + j, arcs[segment + j] + float(t[j]), math.sqrt(float(rx[j]))


def _circle_exit(ax, ay, bx, by, x, y, radius):
    """Point of segment a→b at distance ``radius`` from (x, y), a inside, b outside (or
    on) the circle: the larger root of |a + t(b − a) − p|² = r²."""
    fx, fy, dx, dy = ax - x, ay - y, bx - ax, by - ay
    dd = dx * dx + dy * dy
    if dd <= 0.0:  # a and b the same point up to round-off
        return bx, by
    fd = fx * dx + fy * dy
    disc = max(fd * fd - dd * (fx * fx + fy * fy - radius * radius), 0.0)
    t = min(max((-fd + math.sqrt(disc)) / dd, 0.0), 1.0)
    return ax + t * dx, ay + t * dy


def _carrot(path, x, y, run, segment, progress, lookahead, window):
    """The carrot (x, y) [m] at ``lookahead`` from the robot on the current run (see
    :class:`PurePursuitLaw`, step 4)."""
    xs, ys = path._xs, path._ys
    offset = progress - path._arcs[segment]
    qx = xs[segment] + offset * path._uxs[segment]  # the progress point
    qy = ys[segment] + offset * path._uys[segment]
    r2 = lookahead * lookahead
    if (qx - x) ** 2 + (qy - y) ** 2 >= r2:
        return qx, qy
    end_point = path._run_last[run] + 1
    last = _window_end(path, run, progress, window) + 1  # last point searched
    found = -1
    if last - segment <= _SMALL:
        for k in range(segment + 1, last + 1):
            if (xs[k] - x) ** 2 + (ys[k] - y) ** 2 >= r2:
                found = k
                break
    else:
        px = path._px[segment + 1 : last + 1] - x
        py = path._py[segment + 1 : last + 1] - y
        px *= px
        py *= py
        px += py
        j = int((px >= r2).argmax())
        if px[j] >= r2:
            found = segment + 1 + j
    if found >= 0:
        ax, ay = (qx, qy) if found == segment + 1 else (xs[found - 1], ys[found - 1])
        return _circle_exit(ax, ay, xs[found], ys[found], x, y, lookahead)
    if last < end_point:  # the run curls up within the window: its farthest point searched
        return xs[last], ys[last]
    # The run ends within the look-ahead: extend its last segment beyond the end.
    ex, ey = xs[end_point], ys[end_point]
    ux, uy = path._uxs[end_point - 1], path._uys[end_point - 1]
    fx, fy = ex - x, ey - y
    fu = fx * ux + fy * uy
    tau = -fu + math.sqrt(max(fu * fu - (fx * fx + fy * fy - r2), 0.0))
    return ex + tau * ux, ey + tau * uy


# ---------------------------------------------------------------------------------------
# The block


@dataclass(frozen=True, eq=False)
class _Plan:
    """Abstract state: the path followed and the port value it came from (if any)."""

    path: PursuitPath | None
    source: object = None  # the last port value seen (identity shortcut)
    copy: np.ndarray | None = None  # its content when it was prepared
    invalid: bool = False

    def __deepcopy__(self, memo):  # immutable: Drake's copies of the Context share it
        return self


class PurePursuit(LeafSystem):
    r"""Regulated pure pursuit path follower (Nav2's RPP) for a unicycle or an Ackermann car.

    .. pydrake_system::

        name: PurePursuit
        input_ports:
        - pose
        - path (abstract, optional)
        - obstacles (only with max_moving > 0)
        output_ports:
        - command
        - status
        - lookahead_point
        - cross_track_error

    Input ports
    -----------
    pose : 3
        ``(x [m], y [m], θ [rad])`` of the robot (the rear axle for the car), world frame.
    path : abstract, numpy array (N, 2) or (N, 3)
        Optional replanning: when connected and holding a non-empty array, that array is
        the path (headings θ as for the ``path`` argument). A value different from the
        last one restarts the progress at the closest point within
        ``max_robot_pose_search_dist`` of its start and clears the goal latches. The same
        object as last time costs nothing; another object is compared by content (O(N)
        per update if the source makes a new array every time); an array changed in place
        is not noticed. An empty array (or ``None``) keeps the current path; an unusable
        one (NaN, wrong shape, fewer than two distinct points) gives ``INVALID_INPUT`` and
        a zero command until a good one arrives.
    obstacles : max_moving · 5
        Moving circles, rows ``(x, y, r, vx, vy)`` [m, m, m, m/s, m/s], world frame; rows
        with r ≤ 0 are empty slots; any non-finite value → ``INVALID_INPUT``.

    Output ports
    ------------
    command : 2
        ``(v [m/s], ω [rad/s])`` for the unicycle, ``(v [m/s], φ [rad])`` for the car,
        held between updates.
    status : 1
        A :class:`PursuitStatus` value.
    lookahead_point : 2
        The carrot ``(x, y)`` [m] (the goal once it is reached; NaN before the first
        update or without a path).
    cross_track_error : 1
        [m] distance from the robot to the path (ahead of the progress point).

    Parameters
    ----------
    path : array (N, 2) / (N, 3), Trajectory, or None
        The path (see :meth:`PursuitPath.from_array`); ``None``: only the ``path`` port
        gives one (``NO_PATH`` until then).
    config : PurePursuitConfig
    vehicle : "unicycle" or Ackermann
        The car's ``wheelbase`` and ``steering_max`` give φ; it never turns on the spot
        (``use_rotate_to_heading`` None → off, True → ValueError) and, at the goal, does not
        turn to the goal's yaw (``GOAL_REACHED`` on the distance alone).
    period : float
        [s] between updates (1/16; the course's 20 Hz is 0.05).
    obstacles : Obstacles, optional
        Static obstacles for the collision check and the proximity regulation.
    grid : GridDistance, optional
        An occupancy grid's distance field, likewise.
    max_moving : int
        Size k of the ``obstacles`` input (0: no port).
    robot_radius : float
        [m] the disc checked against obstacles (0.1).
    directions : array (N,) or (N−1,) of ±1, optional
        Direction of travel of each segment of ``path`` (needs ``allow_reversing``).

    The law (:class:`PurePursuitLaw` lists the step):

    .. math::

        \kappa = \frac{2 \sin\alpha}{d},\qquad
        v_r = \max\Big(v_d \min\big(1, \tfrac{1}{|\kappa| R_{min}}\big),\ v_{r,min}\Big),
        \qquad
        v = s \min\Big(v_r,\ \max\big(v_r \tfrac{e}{d_s},\ v_{a,min}\big)\Big),\qquad
        \omega = v\kappa \ \text{ or } \ \varphi = \mathrm{sat}(\arctan L\kappa)

    with :math:`v_d` = ``desired_linear_vel``, :math:`s = \pm 1` the direction of the
    current run, :math:`e` the distance to the end of the run (the approach term only
    within :math:`d_s` = ``approach_velocity_scaling_dist`` of path left; the proximity
    term, when enabled, also caps the first argument of :math:`v_r`).

    The update is a periodic unrestricted event (offset 0); the command, status, carrot,
    cross-track error and progress are discrete state (:data:`MEMORY_FIELDS`), the path
    abstract state. Outputs read the state only (no direct feedthrough).

    Example
    -------
    >>> from pydrake.systems.framework import DiagramBuilder
    >>> from modelfirst.systems.plants import Plant, Unicycle
    >>> builder = DiagramBuilder()
    >>> robot = builder.AddSystem(Plant(Unicycle()))
    >>> pursuit = builder.AddSystem(PurePursuit([[0.0, 0.0], [2.0, 0.0]]))
    >>> _ = builder.Connect(robot.GetOutputPort("pose"), pursuit.GetInputPort("pose"))
    >>> _ = builder.Connect(pursuit.GetOutputPort("command"), robot.GetInputPort("command"))
    >>> diagram = builder.Build()
    """

    def __init__(
        self,
        path=None,
        *,
        config: PurePursuitConfig = PurePursuitConfig(),
        vehicle="unicycle",
        period: float = 1 / 16,
        obstacles: Obstacles | None = None,
        grid: GridDistance | None = None,
        max_moving: int = 0,
        robot_radius: float = 0.1,
        directions=None,
    ):
        super().__init__()
        self.law = PurePursuitLaw(
            config,
            vehicle=vehicle,
            period=period,
            obstacles=obstacles,
            grid=grid,
            robot_radius=robot_radius,
        )
        self.config = config
        if isinstance(max_moving, bool) or not isinstance(max_moving, int) or max_moving < 0:
            raise ValueError(f"max_moving must be an integer >= 0; found {max_moving!r}")
        if path is None and directions is not None:
            raise ValueError("directions given without a path")
        self.path = (
            None
            if path is None
            else PursuitPath.from_array(
                path, directions=directions, allow_reversing=config.allow_reversing
            )
        )
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self._path_port = self.DeclareAbstractInputPort(
            "path", AbstractValue.Make(np.zeros((0, 2)))
        )
        self._moving = (
            self.DeclareVectorInputPort("obstacles", max_moving * MOVING_SIZE)
            if max_moving
            else None
        )
        self._memory = self.DeclareDiscreteState(PurePursuitLaw.initial_memory(self.path))
        # The path as given (an array), so that the same content on the port is no news.
        given = None if path is None or isinstance(path, Trajectory) else np.array(path, float)
        self._plan = self.DeclareAbstractState(AbstractValue.Make(_Plan(self.path, copy=given)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.law.period, 0.0, self._update)
        ticket = {self.discrete_state_ticket(self._memory)}
        for name, size, first in (
            ("command", 2, _V),
            ("status", 1, _STATUS),
            ("lookahead_point", 2, _CX),
            ("cross_track_error", 1, _CTE),
        ):
            self.DeclareVectorOutputPort(
                name, size, self._output(first, size), prerequisites_of_calc=ticket
            )

    def _output(self, first, size):
        def calc(context, output):
            output.SetFromVector(
                context.get_discrete_state(self._memory).get_value()[first : first + size]
            )

        return calc

    def _new_plan(self, plan: _Plan, value) -> _Plan | None:
        """The plan after reading the ``path`` port (None: unchanged)."""
        if value is None or value is plan.source:
            return None
        if (  # another object with the same content (compared without copying)
            isinstance(value, np.ndarray)
            and plan.copy is not None
            and value.shape == plan.copy.shape
            and np.array_equal(value, plan.copy, equal_nan=True)
        ):
            return _Plan(plan.path, value, plan.copy, plan.invalid)
        try:
            array = np.array(value, dtype=float, copy=True)
        except (ValueError, TypeError):
            return _Plan(None, value, None, invalid=True)
        if array.size == 0:
            return None
        if plan.copy is not None and array.shape == plan.copy.shape:
            if np.array_equal(array, plan.copy, equal_nan=True):
                return _Plan(plan.path, value, plan.copy, plan.invalid)
        try:
            path = PursuitPath.from_array(array, allow_reversing=self.config.allow_reversing)
        except ValueError:
            return _Plan(None, value, array, invalid=True)
        return _Plan(path, value, array)

    def _update(self, context, state):
        plan = context.get_abstract_state(self._plan).get_value()
        memory = context.get_discrete_state(self._memory).get_value()
        if self._path_port.HasValue(context):
            new = self._new_plan(plan, self._path_port.Eval(context))
            if new is not None:
                if new.path is not plan.path:
                    memory = PurePursuitLaw.restart(memory)
                plan = new
                state.get_mutable_abstract_state(self._plan).set_value(plan)
        pose = self._pose.Eval(context)
        moving = self._moving.Eval(context) if self._moving is not None else None
        if plan.invalid:
            memory = self.law._stopped(list(memory), PursuitStatus.INVALID_INPUT, clear=True)
        else:
            memory = self.law.step(plan.path, memory, pose, moving)
        state.get_mutable_discrete_state(self._memory).set_value(memory)
