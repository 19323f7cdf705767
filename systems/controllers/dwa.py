r"""Dynamic window approach (DWA): a local planner for a differential drive.

Every period T the planner samples the velocities the robot can reach within one period
(the *dynamic window*), predicts each as an exact constant-(v, ω) arc, drops the ones
that collide or could not brake in time, scores the rest (heading to the target,
clearance, speed, path) and commands the best (Fox, Burgard & Thrun 1997; course notes
L21, "Fenêtre dynamique"). The pieces are public pure functions — :func:`dynamic_window`,
:func:`window_samples`, :func:`rollouts`, :func:`stop_distance`, :func:`evaluate_window`,
:func:`freest_heading` — and :class:`DynamicWindow` is the Drake block around them (goal
latch, hysteresis, stuck detection and recovery in its Context).

Beyond the textbook script (PythonRobotics) and Nav2 DWB's essentials:

* rollouts are exact arcs (closed form, no Euler drift), vectorised over the window;
* clearances are *lower bounds along the continuous arc* (from the samples of a
  Lipschitz distance), so nothing slips between two samples;
* each curvature is checked along a fixed arc length (Fox et al.'s dist, the free arc
  along it) as well as along the rollout in time: the clearance term judges directions,
  so it does not reward slowing down (a time-based clearance does: measured, it stopped
  the robot 0.5 m before a gap it fits through);
* braking keeps the curvature (v and ω brake together, so the stop stays on the checked
  arc) and counts the period at the chosen speed;
* moving circles are predicted along the rollout time, and a recovery that would be run
  into gives way to driving on;
* the speed term follows a braking profile to the goal (it arrives slowly, stops, latches);
* the hysteresis keeps the side the robot turns to among near-equal candidates (the
  course's pitfall: "DWA qui oscille entre deux candidats");
* about 1 ms per step for 420 candidates and 20 circles within reach (compiled distance
  kernel, no gradients).
"""

from __future__ import annotations

import enum
import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace

import numpy as np
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from modelfirst.systems.safety.geometry import (
    MOVING_SIZE,
    Obstacles,
    min_signed_distance,
    moving_circles,
)
from modelfirst.systems.validation import as_matrix, check_positive, check_vector

_HEADING_TOLERANCE = 0.05  # [rad] a recovery rotation is done within this of its heading
_RAYS = 32  # directions probed for the freest one (recovery)
_RAY_POINTS = 8  # points per probe ray
_GRID_LIPSCHITZ = math.sqrt(2.0)  # bound on |∇d| of a bilinear distance field


class DwaStatus(enum.IntEnum):
    """Value of :class:`DynamicWindow`'s ``status`` output."""

    OK = 0  # the best admissible candidate is commanded
    GOAL_REACHED = 1  # within goal_tolerance: braking to (0, 0), latched for this goal
    NO_ADMISSIBLE = 2  # every candidate collides or cannot stop: braking
    RECOVERY = 3  # stuck (no progress, or no admissible candidate once stopped):
    # recovery request; braking, then rotating in place towards the freest direction
    INVALID_INPUT = 4  # non-finite pose / velocity / obstacles, or a bad path: (0, 0)


def _check_count(name, value, minimum):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer; found {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}; found {value}")
    return int(value)


@dataclass(frozen=True)
class DwaWeights:
    """Weights of the four score terms (all ≥ 0, not all 0; each term is normalised over
    the window first: :func:`evaluate_window`).

    heading : π − |angle between the robot's heading at the rollout's end and the
        direction from there to the target| (the goal, or the point ``lookahead`` ahead on
        the path) — Fox et al.'s heading, DWB's GoalAlign.
    clearance : the free arc length along the candidate's curvature (Fox et al.'s dist)
        plus the rollout's smallest clearance capped at ``clearance_cap`` (DWB's
        BaseObstacle).
    speed : −|v − v_ref|, v_ref = v_max far from the goal and a braking profile near it.
    path : −(distance of the rollout's end to the path) (only with a path; DWB's PathDist).
    """

    heading: float = 0.6
    clearance: float = 1.0
    speed: float = 1.0
    path: float = 0.6

    def __post_init__(self):
        for f in fields(self):
            value = check_positive(f"weights.{f.name}", getattr(self, f.name), allow_zero=True)
            object.__setattr__(self, f.name, value)
        if self.heading + self.clearance + self.speed + self.path == 0.0:
            raise ValueError("at least one weight must be > 0; found all zero")


@dataclass(frozen=True)
class DwaConfig:
    r"""Limits, sampling, horizon, score and recovery of a :class:`DynamicWindow`.

    Parameters
    ----------
    v_min, v_max : float
        Forward speed limits [m/s], ``v_min ≤ 0 < v_max`` (``v_min < 0`` allows reversing).
    omega_max : float
        Turn rate limit |ω| ≤ ω_max [rad/s].
    a_max, alpha_max : float
        Linear [m/s²] and angular [rad/s²] acceleration limits: the window's half-widths
        are ``a_max·T`` and ``alpha_max·T``; they are also the braking decelerations.
    v_samples, omega_samples : int
        Grid of the window (≥ 3 each): its corners, v = 0 and ω = 0 when inside, are samples;
        one more column holds the previous turn rate (moved into the window).
    horizon, rollout_step : float
        Rollout length and sample spacing [s]; horizon must be a multiple of the step.
    robot_radius : float
        Radius [m] of the disc the robot is checked as.
    weights : DwaWeights or mapping
        Score weights (:class:`DwaWeights`; a mapping of its field names is accepted).
    clearance_cap : float
        Clearance [m] beyond which a rollout's smallest clearance no longer adds to the
        score.
    hysteresis : float
        In [0, 1): the best candidate turning the way the previous command turned (or at
        its turn rate) is kept unless the overall best beats it by this fraction of the
        window's score range.
    stuck_time, stuck_distance : float
        Stuck when the remaining distance to the goal (along the path when there is one)
        has not dropped by ``stuck_distance`` [m] within ``stuck_time`` [s] (inf: never).
    goal_tolerance : float
        Goal reached within this distance [m] (latched).
    lookahead : float
        Distance [m] along the path of the local target; also the path term's scale.
    recovery_time : float
        Longest recovery (brake, then rotate in place) [s].
    arc_length : float, optional
        Arc length [m] along which each curvature is checked (:attr:`reach`); default
        twice the farthest a rollout goes, 2 max(v_max, −v_min) H: far enough to start
        going round an obstacle before it is in the way.
    """

    v_min: float = 0.0
    v_max: float = 0.5
    omega_max: float = 1.5
    a_max: float = 0.5
    alpha_max: float = 2.0
    v_samples: int = 20
    omega_samples: int = 20
    horizon: float = 1.0
    rollout_step: float = 1 / 16
    robot_radius: float = 0.15
    weights: DwaWeights = field(default_factory=DwaWeights)
    clearance_cap: float = 0.3
    hysteresis: float = 0.1
    stuck_time: float = 4.0
    stuck_distance: float = 0.05
    goal_tolerance: float = 0.05
    lookahead: float = 0.5
    recovery_time: float = 4.0
    arc_length: float | None = None

    def __post_init__(self):
        if isinstance(self.v_min, bool) or not isinstance(self.v_min, numbers.Real):
            raise TypeError(f"v_min must be a real number; found {type(self.v_min).__name__}")
        if not (np.isfinite(self.v_min) and self.v_min <= 0.0):
            raise ValueError(f"v_min must be finite and <= 0; found {self.v_min}")
        object.__setattr__(self, "v_min", float(self.v_min))
        for name in ("v_max", "omega_max", "a_max", "alpha_max", "horizon", "rollout_step"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for name in ("robot_radius", "clearance_cap", "goal_tolerance", "lookahead"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        object.__setattr__(
            self, "recovery_time", check_positive("recovery_time", self.recovery_time)
        )
        if self.arc_length is not None:
            object.__setattr__(self, "arc_length", check_positive("arc_length", self.arc_length))
        object.__setattr__(
            self, "stuck_time", check_positive("stuck_time", self.stuck_time, allow_inf=True)
        )
        object.__setattr__(
            self,
            "stuck_distance",
            check_positive("stuck_distance", self.stuck_distance, allow_zero=True),
        )
        hysteresis = check_positive("hysteresis", self.hysteresis, allow_zero=True)
        if hysteresis >= 1.0:
            raise ValueError(f"hysteresis must be in [0, 1); found {hysteresis}")
        object.__setattr__(self, "hysteresis", hysteresis)
        _check_count("v_samples", self.v_samples, 3)
        _check_count("omega_samples", self.omega_samples, 3)
        steps = round(self.horizon / self.rollout_step)
        if steps < 1 or abs(steps * self.rollout_step - self.horizon) > 1e-9 * self.horizon:
            raise ValueError(
                f"horizon must be a multiple of rollout_step; found horizon {self.horizon} "
                f"and rollout_step {self.rollout_step}"
            )
        weights = self.weights
        if isinstance(weights, Mapping):
            valid = [f.name for f in fields(DwaWeights)]
            unknown = sorted(set(weights) - set(valid))
            if unknown:
                raise ValueError(f"unknown weights {unknown}; valid: {', '.join(valid)}")
            weights = DwaWeights(**weights)
        if not isinstance(weights, DwaWeights):
            raise TypeError(
                f"weights must be a DwaWeights or a mapping; found {type(weights).__name__}"
            )
        object.__setattr__(self, "weights", weights)

    @property
    def steps(self) -> int:
        """Samples per rollout: ``horizon / rollout_step``."""
        return round(self.horizon / self.rollout_step)

    @property
    def reach(self) -> float:
        """Arc length [m] each curvature is checked along: ``arc_length``, by default twice
        the farthest a rollout goes, 2 max(v_max, −v_min) H."""
        fastest = max(self.v_max, -self.v_min)
        return 2.0 * fastest * self.horizon if self.arc_length is None else self.arc_length

    @property
    def arc_steps(self) -> int:
        """Samples along each checked arc: spaced at most as a rollout at full speed."""
        fastest = max(self.v_max, -self.v_min)
        return max(1, math.ceil(self.reach / (fastest * self.rollout_step) - 1e-9))

    @property
    def num_candidates(self) -> int:
        """Candidates per window: the grid and the column at the previous turn rate."""
        return self.v_samples * (self.omega_samples + 1)


# --------------------------------------------------------------------------- pure functions


def rollouts(pose, v, omega, step: float, steps: int) -> np.ndarray:
    r"""Poses (S, steps, 3) reached at :math:`t_k = k\,\text{step}`, k = 1..steps, from
    ``pose`` (x, y, θ) under each constant command (v[s], ω[s]) — the exact arcs of the
    unicycle :math:`\dot x = v\cos\theta,\ \dot y = v\sin\theta,\ \dot\theta = \omega`:

    .. math::

        \begin{bmatrix}x\\y\end{bmatrix}(t) = \begin{bmatrix}x_0\\y_0\end{bmatrix}
        + v\,t\,\operatorname{sinc}\!\Big(\frac{\omega t}{2}\Big)
        \begin{bmatrix}\cos(\theta_0 + \omega t/2)\\ \sin(\theta_0 + \omega t/2)\end{bmatrix},
        \qquad \theta(t) = \theta_0 + \omega t

    (:math:`\operatorname{sinc} u = \sin u / u`: the chord of the arc, exact and smooth
    through ω = 0). θ is not wrapped. Vectorised over all commands at once.

    Example
    -------
    >>> p = rollouts([0.0, 0.0, 0.0], [1.0], [np.pi / 2], 1.0, 1)
    >>> np.round(p[0, 0], 6).tolist()  # a quarter circle of radius 2/π
    [0.63662, 0.63662, 1.570796]
    """
    pose = check_vector("pose", pose, 3)
    v = np.atleast_1d(np.asarray(v, float))
    omega = np.atleast_1d(np.asarray(omega, float))
    v, omega = np.broadcast_arrays(v, omega)
    if v.ndim != 1:
        raise ValueError(f"v and omega must be 1-D; found shape {v.shape}")
    check_positive("step", step)
    steps = _check_count("steps", steps, 1)
    return _arcs(pose[0], pose[1], pose[2], v, omega, step, steps)


def _arcs(x0, y0, theta0, v, omega, step, steps):
    """The closed form of :func:`rollouts`; the start may be one pose or one per command."""
    t = step * np.arange(1, steps + 1)
    turn = omega[:, None] * t
    half = 0.5 * turn
    chord = np.sin(half)
    np.divide(chord, half, out=chord, where=half != 0.0)
    chord[half == 0.0] = 1.0
    chord *= v[:, None] * t  # v t sinc(ωt/2)
    x0, y0, theta0 = (np.reshape(a, (-1, 1)) for a in (x0, y0, theta0))
    middle = theta0 + 0.5 * turn
    out = np.empty((len(v), steps, 3))
    out[..., 0] = x0 + chord * np.cos(middle)
    out[..., 1] = y0 + chord * np.sin(middle)
    out[..., 2] = theta0 + turn
    return out


def _interval(center, reach, lo, hi):
    """[center ± reach] ∩ [lo, hi]; when they do not meet (a velocity beyond its limit),
    the reachable value nearest the limits."""
    a, b = center - reach, center + reach
    if b < lo:
        return b, b
    if a > hi:
        return a, a
    return max(a, lo), min(b, hi)


def dynamic_window(velocity, config: DwaConfig, period: float) -> np.ndarray:
    r"""The window ``(v_lo, v_hi, ω_lo, ω_hi)`` reachable from ``velocity`` (v, ω) in one
    ``period`` T:

    .. math::

        [v_0 - a_{max}T,\ v_0 + a_{max}T] \cap [v_{min}, v_{max}],\qquad
        [\omega_0 - \alpha_{max}T,\ \omega_0 + \alpha_{max}T] \cap [-\omega_{max}, \omega_{max}]

    A velocity so far beyond a limit that the two intervals do not meet gives the
    reachable value nearest the limit (a one-point interval).
    """
    v0, w0 = check_vector("velocity", velocity, 2)
    period = check_positive("period", period)
    v_lo, v_hi = _interval(v0, config.a_max * period, config.v_min, config.v_max)
    w_lo, w_hi = _interval(w0, config.alpha_max * period, -config.omega_max, config.omega_max)
    return np.array([v_lo, v_hi, w_lo, w_hi])


def _grid(lo, hi, n):
    """n samples from lo to hi (both included); 0 replaces the nearest inner sample when
    it lies strictly inside (the order is kept)."""
    values = np.linspace(lo, hi, n)
    if lo < 0.0 < hi and not np.any(values == 0.0):
        inner = 1 + int(np.argmin(np.abs(values[1:-1])))
        values[inner] = 0.0
    return values


def window_samples(velocity, config: DwaConfig, period: float, previous=None):
    """Candidates of the window around ``velocity`` (v, ω): a ``v_samples × omega_samples``
    grid (v-major) with the window's corners and, when inside, v = 0 and ω = 0 exactly,
    then one more column — the grid's v values at the previous turn rate (``previous``
    = the last command, default ``velocity``, its ω moved into the window): the
    hysteresis keeps that turn. Returns ``(v, omega)``, each of shape
    (:attr:`DwaConfig.num_candidates`,)."""
    v_lo, v_hi, w_lo, w_hi = dynamic_window(velocity, config, period)
    v_axis = _grid(v_lo, v_hi, config.v_samples)
    vv, ww = np.meshgrid(v_axis, _grid(w_lo, w_hi, config.omega_samples), indexing="ij")
    previous = velocity if previous is None else previous
    _, pw = check_vector("previous", previous, 2)
    v = np.concatenate([vv.ravel(), v_axis])
    w = np.concatenate([ww.ravel(), np.full(config.v_samples, np.clip(pw, w_lo, w_hi))])
    return v, w


def _wrap(angle):
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True, eq=False)
class PathGeometry:
    """A polyline (N, 2) [m] with its segments and arc lengths (consecutive duplicate
    points dropped)."""

    points: np.ndarray

    def __post_init__(self):
        points = np.asarray(self.points, float)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 1:
            raise ValueError(f"path must have shape (N >= 1, 2); found {points.shape}")
        if not np.all(np.isfinite(points)):
            raise ValueError("path must be finite")
        keep = np.r_[True, np.any(np.diff(points, axis=0) != 0.0, axis=1)]
        points = points[keep]
        object.__setattr__(self, "points", points)
        segments = np.diff(points, axis=0)
        lengths = np.hypot(segments[:, 0], segments[:, 1])
        object.__setattr__(self, "_segments", segments)
        object.__setattr__(self, "_lengths", lengths)
        object.__setattr__(self, "arc", np.r_[0.0, np.cumsum(lengths)])

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    @property
    def goal(self) -> np.ndarray:
        return self.points[-1]

    def project(self, points, arc_range=None):
        """Distance (P,) of ``points`` (P, 2) to the polyline and the arc position (P,) of
        their nearest points; ``arc_range`` (lo, hi) restricts to the segments meeting it."""
        points = np.asarray(points, float).reshape(-1, 2)
        if len(self.points) == 1:
            offset = points - self.points[0]
            return np.hypot(offset[:, 0], offset[:, 1]), np.zeros(len(points))
        index = np.arange(len(self._lengths))
        if arc_range is not None:
            index = index[(self.arc[1:] >= arc_range[0]) & (self.arc[:-1] <= arc_range[1])]
            if index.size == 0:
                index = np.array([len(self._lengths) - 1])
        start, seg, length = self.points[index], self._segments[index], self._lengths[index]
        rel = points[:, None, :] - start[None]
        t = np.clip(np.einsum("pij,ij->pi", rel, seg) / length**2, 0.0, 1.0)
        gap = rel - t[..., None] * seg[None]
        distance = np.hypot(gap[..., 0], gap[..., 1])
        nearest = np.argmin(distance, axis=1)
        rows = np.arange(len(points))
        arc = self.arc[index][nearest] + t[rows, nearest] * length[nearest]
        return distance[rows, nearest], arc

    def at(self, arc: float) -> np.ndarray:
        """The point at arc position ``arc`` [m] (clamped to the path)."""
        if len(self.points) == 1:
            return self.points[0]
        arc = min(max(arc, 0.0), self.length)
        return np.array(
            [
                np.interp(arc, self.arc, self.points[:, 0]),
                np.interp(arc, self.arc, self.points[:, 1]),
            ]
        )


@dataclass(frozen=True, eq=False)
class DwaEvaluation:
    """One window evaluated by :func:`evaluate_window` (S candidates).

    ``v``, ``omega`` (S,) the candidates, from ``pose`` (:attr:`trajectories` (S, steps, 3)
    gives their rollouts over the horizon); ``free`` (S,) [m] the verified free arc length
    along each candidate's curvature (Fox et al.'s dist, at most ``reach``); ``clearance``
    (S,) [m] a lower bound of the robot disc's distance to the obstacles along its rollout
    over the horizon; ``admissible`` (S,) bool; ``terms`` (S, 4) the normalised
    heading, clearance, speed and path terms; ``score`` (S,) their weighted sum (−inf when
    inadmissible); ``best`` the argmax, ``choice`` the index chosen after the hysteresis
    (``best``, or the best candidate keeping the previous turn when it is within the
    hysteresis margin); ``target`` (2,) the point the heading term aims at; ``reach`` [m] the arc
    length checked per curvature. ``best`` and ``choice`` are −1 when no candidate is
    admissible.
    """

    v: np.ndarray
    omega: np.ndarray
    pose: np.ndarray
    step: float
    steps: int
    free: np.ndarray
    clearance: np.ndarray
    admissible: np.ndarray
    terms: np.ndarray
    score: np.ndarray
    best: int
    choice: int
    target: np.ndarray
    reach: float

    @property
    def any_admissible(self) -> bool:
        return self.best >= 0

    @property
    def trajectories(self) -> np.ndarray:
        """The candidates' rollouts (S, steps, 3) (:func:`rollouts`; computed on demand)."""
        return rollouts(self.pose, self.v, self.omega, self.step, self.steps)


def _within(circles, position, distance, velocities=None, horizon=0.0):
    """Rows of ``circles`` that can come within ``distance`` [m] of ``position`` (within
    ``horizon`` [s] at their ``velocities``)."""
    offset = circles[:, :2] - position
    gap = np.hypot(offset[:, 0], offset[:, 1]) - circles[:, 2]
    if velocities is not None:
        gap = gap - np.hypot(velocities[:, 0], velocities[:, 1]) * horizon
    return gap <= distance


def _segment_bounds(d, lipschitz_step):
    """Lower bounds (..., n) of an L-Lipschitz function on each piece between consecutive
    samples d (..., n+1) spaced by ``lipschitz_step`` = L·Δs: (d_k + d_{k+1} − LΔs)/2."""
    return 0.5 * (d[..., :-1] + d[..., 1:] - lipschitz_step)


@njit(cache=True)
def _arc_points(x0, y0, theta0, speed, rate, step, count):
    """Points (c, count, 2) of constant-(speed, rate) arcs from (x0, y0, θ0) (each (c,)) at
    t = step·1..count: :func:`rollouts`' arcs, with cos/sin of ωt by the exact rotation
    recurrence (one cos/sin pair per arc instead of per point)."""
    c = speed.shape[0]
    out = np.empty((c, count, 2))
    for i in range(c):
        u, w = speed[i], rate[i]
        ct, st = math.cos(theta0[i]), math.sin(theta0[i])
        c1, s1 = math.cos(w * step), math.sin(w * step)
        ck, sk = 1.0, 0.0
        for k in range(count):
            ck, sk = ck * c1 - sk * s1, sk * c1 + ck * s1
            t = (k + 1) * step
            if abs(w * t) < 1e-9:
                fx, fy = u * t, 0.5 * u * t * (w * t)
            else:
                vers = sk * sk / (1.0 + ck) if ck > 0.0 else 1.0 - ck  # 1 − cos ωt
                fx, fy = u * sk / w, u * vers / w
            out[i, k, 0] = x0[i] + ct * fx - st * fy
            out[i, k, 1] = y0[i] + st * fx + ct * fy
    return out


def _static_distance(points, obstacles):
    """Smallest signed distance (P,) of ``points`` (P, 2) to the static obstacles — the
    row minimum of :func:`~modelfirst.systems.safety.geometry.signed_distances`, compiled
    and without the gradients (which cost it 5–10× more on a DWA's ~10⁴ points)."""
    circles, edges, offsets, segments = obstacles.packed()
    return min_signed_distance(
        np.ascontiguousarray(points, dtype=float), circles, edges, offsets, segments
    )


def _grid_margin(grid):
    return getattr(grid, "resolution", 0.0) / math.sqrt(2.0)


def point_clearance(points, *, obstacles=None, grid=None, moving=None, times=None):
    """Signed distance [m] of ``points`` (..., 2) to the nearest obstacle (+inf: none):
    static ``obstacles`` (:class:`Obstacles`), ``grid`` (a ``GridDistance``, made
    conservative by ``resolution/√2``) and ``moving`` = (circles (j, 3), velocities
    (j, 2)) at ``times`` [s] (broadcast against the points' leading shape; 0 by default)."""
    points = np.asarray(points, float)
    shape = points.shape[:-1]
    flat = points.reshape(-1, 2)
    best = np.full(len(flat), np.inf)
    if obstacles is not None and obstacles.count:
        best = np.minimum(best, _static_distance(flat, obstacles))
    if grid is not None:
        best = np.minimum(best, grid(flat)[0] - _grid_margin(grid))
    best = best.reshape(shape)
    if moving is not None and len(moving[0]):
        circles, velocities = moving
        t = np.zeros(shape) if times is None else np.broadcast_to(times, shape)
        centres = circles[:, :2] + velocities * t[..., None, None]
        offset = points[..., None, :] - centres
        d = np.hypot(offset[..., 0], offset[..., 1]) - circles[:, 2]
        best = np.minimum(best, d.min(axis=-1))
    return best


def _static_bounds(
    pose, arcs, arc_step, spins, spin_step, onward, onward_step, radius, obstacles, grid
):
    """Lower bounds of the disc's clearance to the static obstacles and the grid on each
    piece between consecutive samples (+inf without obstacles), every distance evaluated
    in one vectorised call per source:

    - ``arcs`` (c, m, 2): chains from the pose, samples ``arc_step`` [m] apart;
    - ``spins`` (s, n, 2): chains from the pose, samples ``spin_step`` (s,) [m] apart;
    - ``onward`` (s, q, 2): chains from the last sample of each spin, ``onward_step`` apart.

    Returns the bounds (c, m), (s, n), (s, q)."""
    sources = []
    if obstacles is not None and obstacles.count:
        sources.append((lambda p: _static_distance(p, obstacles), 1.0))
    if grid is not None:
        sources.append((lambda p: grid(p)[0] - _grid_margin(grid), _GRID_LIPSCHITZ))
    c, s = len(arcs), len(spins)
    m, n, q = arcs.shape[1], spins.shape[1], onward.shape[1]
    out = [np.full((c, m), np.inf), np.full((s, n), np.inf), np.full((s, q), np.inf)]
    if not sources:
        return out
    flat = np.vstack(
        [pose[None, :2], arcs.reshape(-1, 2), spins.reshape(-1, 2), onward.reshape(-1, 2)]
    )
    for distance, lipschitz in sources:
        d = distance(flat)
        d_arc = d[1 : 1 + c * m].reshape(c, m)
        d_spin = d[1 + c * m : 1 + c * m + s * n].reshape(s, n)
        d_onward = d[1 + c * m + s * n :].reshape(s, q)
        chains = (
            (np.full(c, d[0]), d_arc, arc_step),
            (np.full(s, d[0]), d_spin, spin_step),
            (d_spin[:, -1], d_onward, onward_step),
        )
        for bounds, (first, body, spacing) in zip(out, chains, strict=True):
            chain = np.concatenate([first[:, None], body], axis=1)
            step = lipschitz * np.broadcast_to(spacing, (len(body),))
            np.minimum(bounds, _segment_bounds(chain, step[:, None]), out=bounds)
    return [bounds - radius for bounds in out]


def _moving_bound(pose, traj, v, step, radius, moving):
    """Lower bound (S,) of the disc's clearance to the moving circles along each rollout
    in time (each circle at constant velocity; +inf without them)."""
    S, n = traj.shape[:2]
    if moving is None or not len(moving[0]):
        return np.full(S, np.inf)
    circles, velocities = moving
    t = step * np.arange(n + 1)
    centres = circles[None, :, :2] + velocities[None] * t[:, None, None]  # (n+1, j, 2)
    chain = np.concatenate([np.broadcast_to(pose[:2], (S, 1, 2)), traj[..., :2]], axis=1)
    offset = chain[:, :, None, :] - centres[None]  # (S, n+1, j, 2)
    d = np.moveaxis(np.hypot(offset[..., 0], offset[..., 1]) - circles[:, 2], 1, 2)
    relative = (np.abs(v)[:, None] + np.hypot(velocities[:, 0], velocities[:, 1])) * step
    return _segment_bounds(d, relative[..., None]).min(axis=(1, 2)) - radius


def stop_distance(v, omega, config: DwaConfig, period: float):
    r"""Arc length [m] the robot covers if it holds (v, ω) for one period, then brakes
    both at their limits *proportionally* (so it stays on the same arc):
    :math:`|v|\,(T + t_b/2)` with :math:`t_b = \max(|v|/a_{max}, |\omega|/\alpha_{max})`."""
    v, omega = np.abs(np.asarray(v, float)), np.abs(np.asarray(omega, float))
    brake = np.maximum(v / config.a_max, omega / config.alpha_max)
    return v * (period + 0.5 * brake)


def _normalise(raw, admissible, scale):
    lo, hi = raw[admissible].min(), raw[admissible].max()
    return (raw - lo) / max(hi - lo, scale)


def evaluate_window(
    config: DwaConfig,
    pose,
    velocity,
    period: float,
    *,
    goal=None,
    path: PathGeometry | None = None,
    obstacles: Obstacles | None = None,
    grid: Callable | None = None,
    moving=None,
    previous=None,
) -> DwaEvaluation:
    r"""Sample, roll out, check and score the dynamic window around ``velocity`` (v, ω).

    ``goal`` (2,) [m] or ``path`` (:class:`PathGeometry`; its end is the goal and the
    target is the point ``lookahead`` ahead of the robot's projection on it); static
    ``obstacles``, a ``grid`` distance field (``GridDistance``, or any callable
    ``points (P, 2) -> (d (P,), grad (P, 2))`` with a ``resolution``) and ``moving`` =
    (circles (j, 3), velocities (j, 2)) predicted along the rollout time; ``previous`` the
    last command (the hysteresis anchor; default ``velocity``).

    **Checks.** From the samples :math:`d_k` of a distance that is L-Lipschitz along a
    chain of points :math:`\Delta s` apart (L = 1 for exact distances, √2 for a bilinear
    grid, which also loses ``resolution/√2``; relative speed for a moving circle),
    :math:`(d_k + d_{k+1} - L\Delta s)/2 - r` bounds the disc's clearance on each piece
    from below. Each candidate's curvature κ = ω/v is followed for the arc length
    :math:`L_{arc}` = :attr:`DwaConfig.reach`; the *verified free arc* dist(v, ω) is the
    arc length up to its first piece whose bound is ≤ 0 (Fox et al.'s dist). A candidate
    that turns more than half a circle within :math:`L_{arc}` (v = 0 included) is a turn
    on the spot: its rollout in time is checked as it is, and its direction is the
    straight line on from the rollout's end. A candidate is admissible when

    - its rollout over the horizon is clear (the clearance bound c > 0): the prefix
      :math:`|v|H` of its arc, or the rollout itself for a turn on the spot, and the
      rollout in time against the moving circles;
    - it can still brake on the verified free arc — Fox et al.'s
      :math:`v \le \sqrt{2\,\mathrm{dist}\,a_{brake}}`, here with the period at speed and
      curvature-keeping braking: :func:`stop_distance` ≤ dist (for a turn on the spot:
      within its rollout).

    **Score**, of the admissible candidates,

    .. math::

        G = w_h\,\overline{\pi - |\angle(\text{target} - p_H) - \theta_H|}
          + w_c\,\overline{\mathrm{dist} + \min(c, c_{cap})}
          + w_s\,\overline{-|v - v_{ref}|}
          + w_p\,\overline{-d_{path}(p_H)},\qquad
        v_{ref} = \min\!\big(v_{max}, \sqrt{2 a_{max} \max(0, r - \text{tol}/2)}\big)

    with :math:`p_H, \theta_H` the rollout's end, r the remaining distance to the goal
    (along the path when there is one) and
    :math:`\bar x = (x - \min x)/\max(\max x - \min x,\ x_{scale})` over the admissible
    candidates, the full scales being π, :math:`L_{arc}` + c_cap, v_max − v_min and
    ``lookahead``: the window's spread when it exceeds the full scale, else the full scale
    (Fox et al.'s [0, 1] ranges; dividing by the window's spread alone blows millimetre
    differences up to the full weight). The choice is the argmax, unless the best
    candidate that keeps the previous turn — same sign of ω, or the previous ω — scores
    within ``hysteresis`` × (score range) of it: then that one.

    Example
    -------
    >>> ev = evaluate_window(DwaConfig(), [0, 0, 0], [0, 0], 1 / 16, goal=[2.0, 0.0])
    >>> float(ev.v[ev.choice]), float(ev.omega[ev.choice])  # from rest, straight at it
    (0.03125, 0.0)
    """
    pose = check_vector("pose", pose, 3)
    if (goal is None) == (path is None):
        raise ValueError("give exactly one of goal and path")
    v, omega = window_samples(velocity, config, period, previous)
    S, n, H = len(v), config.steps, config.horizon
    end = rollouts(pose, v, omega, H, 1)[:, 0, :]

    # Each curvature κ = ω/v is followed for the arc length L. A curvature that turns more
    # than half a circle within L (and v = 0) is a turn on the spot: its rollout in time is
    # checked as such, and its direction is the straight line on from the rollout's end.
    reach, m, step = config.reach, config.arc_steps, config.rollout_step
    arc_step = reach / m
    rate = arc_step / step  # the arcs are generated as rollouts at this speed
    with np.errstate(divide="ignore", invalid="ignore"):
        turn = np.where(v != 0.0, omega * rate / np.abs(v), np.inf)
    curve = np.abs(turn) * m * step <= np.pi
    spin = ~curve
    speed = np.where(v < 0.0, -rate, rate)
    c, k = int(curve.sum()), int(spin.sum())
    arcs = _arc_points(
        np.full(c, pose[0]),
        np.full(c, pose[1]),
        np.full(c, pose[2]),
        speed[curve],
        turn[curve],
        step,
        m,
    )
    spins = _arc_points(
        np.full(k, pose[0]), np.full(k, pose[1]), np.full(k, pose[2]), v[spin], omega[spin], step, n
    )
    # The line on from a spin only scores its direction: half as many samples.
    q = max(1, m // 2)
    onward_step = reach / q
    onward = _arc_points(
        end[spin, 0].copy(),
        end[spin, 1].copy(),
        end[spin, 2].copy(),
        np.where(v[spin] < 0.0, -1.0, 1.0) * (onward_step / step),
        np.zeros(k),
        step,
        q,
    )

    near = reach + config.clearance_cap + config.robot_radius  # nothing farther matters
    if obstacles is not None and len(obstacles.circles):
        keep = _within(obstacles.circles, pose[:2], near)
        if not keep.all():
            obstacles = Obstacles(obstacles.circles[keep], obstacles.polygons, obstacles.segments)
    if moving is not None and len(moving[0]):
        keep = _within(moving[0], pose[:2], near, moving[1], H)
        moving = (moving[0][keep], moving[1][keep])
    bounds_arc, bounds_spin, bounds_onward = _static_bounds(
        pose,
        arcs,
        arc_step,
        spins,
        np.abs(v[spin]) * config.rollout_step,
        onward,
        onward_step,
        config.robot_radius,
        obstacles,
        grid,
    )

    def first_blocked(bounds, spacing):
        blocked = bounds <= 0.0
        return np.where(blocked.any(axis=1), blocked.argmax(axis=1) * spacing, reach)

    free = np.empty(S)
    clearance = np.empty(S)
    can_stop = np.empty(S, bool)
    stop = stop_distance(v, omega, config, period)
    # A curve: the rollout in time is the arc's prefix of length |v| H, its pieces k < m.
    free[curve] = first_blocked(bounds_arc, arc_step)
    pieces = np.ceil(np.abs(v[curve]) * H / arc_step - 1e-9).astype(int)
    clearance[curve] = np.where(np.arange(m) < pieces[:, None], bounds_arc, np.inf).min(axis=1)
    can_stop[curve] = stop[curve] <= free[curve] + 1e-12
    # A spin: its rollout in time, then the straight line on.
    clearance[spin] = bounds_spin.min(axis=1)
    free[spin] = first_blocked(bounds_onward, onward_step)
    can_stop[spin] = stop[spin] <= np.abs(v[spin]) * H + 1e-12
    if moving is not None and len(moving[0]):
        traj = rollouts(pose, v, omega, step, n)
        clearance = np.minimum(
            clearance, _moving_bound(pose, traj, v, step, config.robot_radius, moving)
        )
    admissible = (clearance > 0.0) & can_stop

    if path is None:
        goal = check_vector("goal", goal, 2)
        target = goal
        remaining = float(np.hypot(*(goal - pose[:2])))
    else:
        _, arc = path.project(pose[None, :2])
        s_robot = float(arc[0])
        remaining = path.length - s_robot
        if np.hypot(*(path.goal - pose[:2])) <= config.lookahead:
            target = path.goal
        else:
            target = path.at(s_robot + config.lookahead)

    path_raw = np.zeros(S)
    if path is not None:
        window = (s_robot - reach - config.lookahead, s_robot + reach + config.lookahead)
        path_raw = -path.project(end[:, :2], window)[0]

    terms = np.zeros((S, 4))
    if admissible.any():
        bearing = np.arctan2(target[1] - end[:, 1], target[0] - end[:, 0])
        heading_raw = np.pi - np.abs(_wrap(bearing - end[:, 2]))
        v_ref = min(
            config.v_max,
            math.sqrt(2.0 * config.a_max * max(0.0, remaining - 0.5 * config.goal_tolerance)),
        )
        speed_raw = -np.abs(v - v_ref)
        clear_raw = free + np.minimum(clearance, config.clearance_cap)
        terms[:, 0] = _normalise(heading_raw, admissible, np.pi)
        terms[:, 1] = _normalise(clear_raw, admissible, reach + config.clearance_cap)
        terms[:, 2] = _normalise(speed_raw, admissible, config.v_max - config.v_min)
        if path is not None:
            terms[:, 3] = _normalise(path_raw, admissible, config.lookahead)
        w = config.weights
        score = terms @ np.array([w.heading, w.clearance, w.speed, w.path])
        score = np.where(admissible, score, -np.inf)
        best = int(np.argmax(score))
        # The candidates that keep the previous turn: its column, and every candidate
        # turning the same way (the choice kept is a side, not a speed).
        previous_turn = omega[-1]
        same = omega * previous_turn > 0.0
        same[S - config.v_samples :] = True
        anchor = int(np.argmax(np.where(same, score, -np.inf)))
        choice = best
        spread = score[best] - score[admissible].min()
        if admissible[anchor] and score[best] - score[anchor] <= config.hysteresis * spread:
            choice = anchor
    else:
        score = np.full(S, -np.inf)
        best = choice = -1
    return DwaEvaluation(
        v=v,
        omega=omega,
        pose=pose,
        step=config.rollout_step,
        steps=n,
        free=free,
        clearance=clearance,
        admissible=admissible,
        terms=terms,
        score=score,
        best=best,
        choice=choice,
        target=np.asarray(target, float),
        reach=reach,
    )


def freest_heading(pose, probe: float, *, obstacles=None, grid=None, moving=None, radius=0.0):
    """World heading [rad] of the freest of 32 directions around ``pose``: the longest free
    run along a ray of length ``probe`` [m] (8 points; free: clearance > ``radius``), then
    the largest smallest clearance along it, then the smallest turn from θ."""
    pose = check_vector("pose", pose, 3)
    turns = _wrap(2.0 * np.pi * np.arange(_RAYS) / _RAYS)
    headings = pose[2] + turns
    distances = probe * np.arange(1, _RAY_POINTS + 1) / _RAY_POINTS
    points = (
        pose[:2]
        + distances[None, :, None]
        * np.stack([np.cos(headings), np.sin(headings)], axis=-1)[:, None, :]
    )
    clearance = point_clearance(points, obstacles=obstacles, grid=grid, moving=moving) - radius
    blocked = clearance <= 0.0
    first = np.where(blocked.any(axis=1), blocked.argmax(axis=1), _RAY_POINTS)
    free = np.r_[0.0, distances][first]
    worst = np.where(np.isfinite(clearance), clearance, probe).min(axis=1)
    order = np.lexsort((np.abs(turns), -worst, -free))
    return float(_wrap(headings[order[0]]))


# --------------------------------------------------------------------------- the block


class _Mode(enum.Enum):
    DRIVE = "drive"
    BRAKE = "brake"  # recovery, first phase
    ROTATE = "rotate"  # recovery, second phase
    GOAL = "goal"


@dataclass(frozen=True)
class _Memory:
    mode: _Mode = _Mode.DRIVE
    goal: tuple | None = None  # the goal the latch and the progress refer to
    progress: float = math.inf  # best remaining distance since progress_time [m]
    progress_time: float = 0.0
    recovery_start: float = 0.0
    recovery_heading: float = 0.0


class DynamicWindow(LeafSystem):
    r"""Dynamic window approach local planner for a differential drive (command (v, ω)).

    .. pydrake_system::

        name: DynamicWindow
        input_ports:
        - pose
        - path (optional)
        - velocity (optional)
        - obstacles (only with max_moving > 0)
        output_ports:
        - command
        - status
        - best_rollout
        - rollouts
        - score

    Inputs
    ------
    pose : 3
        (x [m], y [m], θ [rad]) in the world frame.
    path : abstract (N, 2) numpy array, optional
        When connected, replaces the constructor's path (the goal is its end; a new end
        releases the goal latch).
    velocity : 2, optional
        Measured (v [m/s], ω [rad/s]); when connected, the window is centred on it instead
        of the block's last command.
    obstacles : max_moving · 5, optional
        Moving circles, rows (x, y, r [m], vx, vy [m/s]) in the world frame (r ≤ 0: empty
        slot), predicted at constant velocity along the rollouts.

    Outputs
    -------
    command : 2
        (v [m/s], ω [rad/s]), held between updates.
    status : 1
        A :class:`DwaStatus`.
    best_rollout : steps · 2
        x, y [m] of the commanded rollout, flattened (x₁, y₁, x₂, y₂, …) — for Meshcat.
    rollouts : abstract (S, steps, 2) array
        x, y of every candidate's rollout of the last evaluation (empty when none ran).
    score : 1
        The chosen candidate's score (0 when no candidate was scored).

    Every ``period`` T [s] the window is evaluated (:func:`evaluate_window`): within the
    acceleration limits of the last command (or of the measured velocity), clipped to the
    velocity limits, a grid of candidates and a column at the previous turn rate are
    checked along exact arcs, the admissible ones scored, and the best commanded — unless
    the best one that keeps turning the same way scores within ``hysteresis`` × (score
    range) of it: then that one (no chattering between two equal gaps). Within
    ``goal_tolerance`` of the goal the block brakes to (0, 0) at the acceleration limits
    and latches ``GOAL_REACHED`` (a new goal, on the ``path`` input, releases it). Without
    an admissible candidate it brakes (``NO_ADMISSIBLE``); when it is stuck — the
    remaining distance has not dropped by ``stuck_distance`` within ``stuck_time``, or
    nothing is admissible once stopped — it raises ``RECOVERY``: brake to rest, then
    rotate in place towards :func:`freest_heading` (rate limited to stop on it), for at
    most ``recovery_time``, then drive again; a recovery command whose rollout a moving
    circle would run into gives way to the best admissible candidate. A non-finite pose,
    velocity or obstacle value, a malformed path or no goal at all commands (0, 0) with
    ``INVALID_INPUT``. Only the status, the command and the scores say what happened: the
    block counts nothing (a scenario counts switches from the ``command`` log).

    .. math::

        (v, \omega)_k = \arg\max_{(v,\omega)\in V_d \cap V_a} G(v, \omega),\qquad
        V_d = [v_{k-1} \pm a_{max}T] \times [\omega_{k-1} \pm \alpha_{max}T]

    Parameters
    ----------
    config : DwaConfig
    goal : (2,), optional
        Goal [m] (world frame) — or ``path``, or a connected ``path`` input.
    path : (N, 2), optional
        Path [m] to follow to its end.
    obstacles : Obstacles, optional
        Static circles, polygons and segments.
    grid : GridDistance or callable, optional
        A distance field (costmap): ``grid(points (P, 2)) -> (d (P,), grad (P, 2))``.
    max_moving : int
        Rows of the ``obstacles`` input (0: no input).
    period : float
        T [s], default 1/16.

    References
    ----------
    D. Fox, W. Burgard, S. Thrun, "The dynamic window approach to collision avoidance",
    IEEE Robotics & Automation Magazine 4(1), 1997. Course notes L21 ("Fenêtre dynamique").
    Nav2 DWB critics (GoalAlign, PathAlign, BaseObstacle) for the score's terms.

    Example
    -------
    >>> from pydrake.systems.framework import DiagramBuilder
    >>> from modelfirst.systems.plants import Plant, Unicycle
    >>> builder = DiagramBuilder()
    >>> robot = builder.AddSystem(Plant(Unicycle()))
    >>> dwa = builder.AddSystem(DynamicWindow(goal=[2.0, 0.0]))
    >>> _ = builder.Connect(robot.GetOutputPort("pose"), dwa.GetInputPort("pose"))
    >>> _ = builder.Connect(dwa.GetOutputPort("command"), robot.GetInputPort("command"))
    """

    def __init__(
        self,
        config: DwaConfig | None = None,
        *,
        goal=None,
        path=None,
        obstacles: Obstacles | None = None,
        grid: Callable | None = None,
        max_moving: int = 0,
        period: float = 1 / 16,
    ):
        super().__init__()
        config = DwaConfig() if config is None else config
        if not isinstance(config, DwaConfig):
            raise TypeError(f"config must be a DwaConfig; found {type(config).__name__}")
        self.config = config
        if goal is not None and path is not None:
            raise ValueError("give goal or path, not both (the goal of a path is its end)")
        self.goal = None if goal is None else check_vector("goal", goal, 2)
        self.path = None if path is None else PathGeometry(as_matrix("path", path, (None, 2)))
        if obstacles is not None and not isinstance(obstacles, Obstacles):
            raise TypeError(f"obstacles must be an Obstacles; found {type(obstacles).__name__}")
        self.obstacles = obstacles
        if grid is not None and not callable(grid):
            raise TypeError(f"grid must be a GridDistance (callable); found {type(grid).__name__}")
        self.grid = grid
        self.max_moving = _check_count("max_moving", max_moving, 0)
        self.period = check_positive("period", period)
        if self.period > config.horizon:
            raise ValueError(
                f"period must not exceed the horizon {config.horizon}; found {self.period}"
            )
        steps = config.steps
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self._path = self.DeclareAbstractInputPort("path", AbstractValue.Make(np.zeros((0, 2))))
        self._velocity = self.DeclareVectorInputPort("velocity", 2)
        self._moving = (
            self.DeclareVectorInputPort("obstacles", self.max_moving * MOVING_SIZE)
            if self.max_moving
            else None
        )
        self._command = self.DeclareDiscreteState(BasicVector(np.zeros(2)))
        self._info = self.DeclareDiscreteState(BasicVector([float(DwaStatus.OK), 0.0]))
        self._best = self.DeclareDiscreteState(BasicVector(np.zeros(2 * steps)))
        # (pose, v, omega) of the last evaluation: the rollouts output is computed on demand.
        self._rollouts = self.DeclareAbstractState(AbstractValue.Make(None))
        self._memory = self.DeclareAbstractState(AbstractValue.Make(_Memory()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)
        self.DeclareStateOutputPort("command", self._command)
        info = {self.discrete_state_ticket(self._info)}
        self.DeclareVectorOutputPort(
            "status", 1, lambda c, out: out.SetFromVector([self._info_value(c, 0)]), info
        )
        self.DeclareStateOutputPort("best_rollout", self._best)
        self.DeclareAbstractOutputPort(
            "rollouts",
            lambda: AbstractValue.Make(np.zeros((0, steps, 2))),
            self._calc_rollouts,
            prerequisites_of_calc={self.abstract_state_ticket(self._rollouts)},
        )
        self.DeclareVectorOutputPort(
            "score", 1, lambda c, out: out.SetFromVector([self._info_value(c, 1)]), info
        )

    def _info_value(self, context, index):
        return context.get_discrete_state(self._info).GetAtIndex(index)

    # -- inputs

    def _read(self, context):
        """(pose, velocity or None, goal, path or None, moving or None), or None when an
        input is bad."""
        pose = np.asarray(self._pose.Eval(context), float)
        if not np.all(np.isfinite(pose)):
            return None
        velocity = None
        if self._velocity.HasValue(context):
            velocity = np.asarray(self._velocity.Eval(context), float)
            if not np.all(np.isfinite(velocity)):
                return None
        moving = None
        if self._moving is not None and self._moving.HasValue(context):
            rows = np.asarray(self._moving.Eval(context), float)
            if not np.all(np.isfinite(rows)):
                return None
            moving = moving_circles(rows)
        path = self.path
        if self._path.HasValue(context):
            value = self._path.Eval(context)
            try:
                path = PathGeometry(value)
            except (ValueError, TypeError):
                return None
        if path is not None:
            goal = path.goal
        elif self.goal is not None:
            goal = self.goal
        else:
            return None
        return pose, velocity, goal, path, moving

    # -- update

    def _update(self, context, state):
        t = context.get_time()
        last = context.get_discrete_state(self._command).CopyToVector()
        memory = context.get_abstract_state(self._memory).get_value()
        best = context.get_discrete_state(self._best).CopyToVector()
        inputs = self._read(context)
        if inputs is None:
            self._write(state, np.zeros(2), DwaStatus.INVALID_INPUT, 0.0, best, None, memory)
            return
        pose, velocity, goal, path, moving = inputs
        center = last if velocity is None else velocity
        if memory.goal is None or not np.array_equal(memory.goal, goal):
            memory = _Memory(goal=tuple(goal), progress=math.inf, progress_time=t)
        cfg = self.config
        distance = float(np.hypot(*(goal - pose[:2])))
        remaining = distance
        if path is not None:
            remaining = path.length - float(path.project(pose[None, :2])[1][0])
        brake = self._brake(center)
        if memory.mode is _Mode.GOAL or distance <= cfg.goal_tolerance:
            memory = replace(memory, mode=_Mode.GOAL)
            self._finish(state, pose, brake, DwaStatus.GOAL_REACHED, 0.0, None, memory)
            return

        def evaluate():
            return evaluate_window(
                cfg,
                pose,
                center,
                self.period,
                goal=None if path is not None else goal,
                path=path,
                obstacles=self.obstacles,
                grid=self.grid,
                moving=moving,
                previous=last,
            )

        def drive(ev, memory):
            command = np.array([ev.v[ev.choice], ev.omega[ev.choice]])
            seen = (pose, ev.v, ev.omega)
            self._finish(state, pose, command, DwaStatus.OK, ev.score[ev.choice], seen, memory)

        if memory.mode is _Mode.DRIVE:
            if remaining < memory.progress - cfg.stuck_distance or not np.isfinite(memory.progress):
                memory = replace(memory, progress=remaining, progress_time=t)
            if t - memory.progress_time >= cfg.stuck_time:
                memory = replace(memory, mode=_Mode.BRAKE, recovery_start=t)
            else:
                ev = evaluate()
                if ev.any_admissible:
                    drive(ev, memory)
                    return
                seen = (pose, ev.v, ev.omega)
                if np.any(last != 0.0) or np.any(brake != 0.0):
                    self._finish(state, pose, brake, DwaStatus.NO_ADMISSIBLE, 0.0, seen, memory)
                    return
                memory = replace(memory, mode=_Mode.BRAKE, recovery_start=t)
        command, memory = self._recover(t, pose, center, brake, remaining, moving, memory)
        if not self._clear(pose, command, moving):
            # The recovery would be run into (a moving obstacle): drive on if possible.
            ev = evaluate()
            if ev.any_admissible:
                drive(ev, replace(memory, mode=_Mode.DRIVE, progress=remaining, progress_time=t))
                return
        self._finish(state, pose, command, DwaStatus.RECOVERY, 0.0, None, memory)

    def _clear(self, pose, command, moving):
        """Whether the rollout of ``command`` keeps the disc clear (static and moving)."""
        cfg = self.config
        v = np.array([command[0]])
        traj = rollouts(pose, v, [command[1]], cfg.rollout_step, cfg.steps)
        _, bounds, _ = _static_bounds(
            pose,
            np.zeros((0, 1, 2)),
            1.0,
            traj[..., :2],
            np.abs(v) * cfg.rollout_step,
            traj[:, -1:, :2],  # no line on: its bound is not used
            1.0,
            cfg.robot_radius,
            self.obstacles,
            self.grid,
        )
        moving_bound = _moving_bound(pose, traj, v, cfg.rollout_step, cfg.robot_radius, moving)
        return bool(min(bounds.min(), moving_bound[0]) > 0.0)

    def _brake(self, center):
        """Decelerate along the current curve (ω/v kept while v > 0), which is what the
        admissibility check (Fox et al.'s braking distance along each curvature) assumed;
        braking each axis on its own would straighten the path onto the obstacle. The
        angular acceleration limit wins where the curve cannot be kept."""
        v_lo, v_hi, w_lo, w_hi = dynamic_window(center, self.config, self.period)
        v0, w0 = center
        v = float(np.clip(0.0, v_lo, v_hi))
        w = w0 * v / v0 if v0 != 0.0 else 0.0
        return np.array([v, float(np.clip(w, w_lo, w_hi))])

    def _recover(self, t, pose, center, brake, remaining, moving, memory):
        cfg = self.config
        if t - memory.recovery_start >= cfg.recovery_time:
            return brake, replace(memory, mode=_Mode.DRIVE, progress=remaining, progress_time=t)
        if memory.mode is _Mode.BRAKE:
            if np.any(brake != 0.0):
                return brake, memory
            probe = cfg.v_max * cfg.horizon + cfg.clearance_cap
            heading = freest_heading(
                pose,
                probe,
                obstacles=self.obstacles,
                grid=self.grid,
                moving=moving,
                radius=cfg.robot_radius,
            )
            memory = replace(memory, mode=_Mode.ROTATE, recovery_heading=heading)
        error = float(_wrap(memory.recovery_heading - pose[2]))
        _, _, w_lo, w_hi = dynamic_window(center, cfg, self.period)
        if abs(error) <= _HEADING_TOLERANCE and w_lo <= 0.0 <= w_hi:
            done = replace(memory, mode=_Mode.DRIVE, progress=remaining, progress_time=t)
            return np.zeros(2), done
        rate = min(
            cfg.omega_max, math.sqrt(2.0 * cfg.alpha_max * abs(error)), abs(error) / self.period
        )
        return np.array([brake[0], float(np.clip(math.copysign(rate, error), w_lo, w_hi))]), memory

    def _calc_rollouts(self, context, output):
        seen = context.get_abstract_state(self._rollouts).get_value()
        if seen is None:
            output.set_value(np.zeros((0, self.config.steps, 2)))
            return
        pose, v, omega = seen
        traj = rollouts(pose, v, omega, self.config.rollout_step, self.config.steps)
        output.set_value(traj[..., :2])

    def _finish(self, state, pose, command, status, score, seen, memory):
        best = rollouts(
            pose, [command[0]], [command[1]], self.config.rollout_step, self.config.steps
        )
        self._write(state, command, status, score, best[0, :, :2].ravel(), seen, memory)

    def _write(self, state, command, status, score, best, seen, memory):
        state.get_mutable_discrete_state(self._command).SetFromVector(command)
        state.get_mutable_discrete_state(self._info).SetFromVector([float(status), float(score)])
        state.get_mutable_discrete_state(self._best).SetFromVector(best)
        state.get_mutable_abstract_state(self._rollouts).set_value(seen)
        state.get_mutable_abstract_state(self._memory).set_value(memory)
