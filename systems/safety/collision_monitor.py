r"""Collision monitor: Nav2's stop / slowdown / approach / limit zones on the final command.

The monitor is independent of the planner and the controller: it reads the robot's
``pose``, the ``command`` about to be sent and the obstacles, and scales the command down
when an obstacle is in one of its zones. Nav2 counts sensor points inside a zone; here the
obstacles are exact shapes (:class:`~modelfirst.systems.safety.geometry.Obstacles`:
circles, polygons, segments; and moving circles on a port), and an obstacle is in a zone
when the two shapes intersect (closed sets: touching counts).

* :class:`Zone` — one zone, Nav2's ``action_type`` and parameters;
  :meth:`Zone.intersects` tells which obstacles touch it at a pose.
* :func:`zone_intersects`, :func:`segments_intersect` — the exact intersection tests
  (compiled with numba; a bounding-circle pre-filter skips far obstacles).
* :func:`time_to_collision` — the approach zone's time to collision along the current
  ``(v, ω)``.
* :class:`CollisionMonitor` — the block.

Course notes (L21, §04 Sécurité): "la sécurité (arrêt d'urgence sur distance minimale)
court-circuite tout"; zone de sécurité lidar.
"""

from __future__ import annotations

import enum
import functools
import math
import numbers
from dataclasses import dataclass

import numpy as np
from numba import njit
from pydrake.systems.framework import BasicVector, LeafSystem

from modelfirst.systems.safety.geometry import (
    MOVING_SIZE,
    Obstacles,
    inside_polygon,
    moving_circles,
    segment_offset,
    segments_meet,
)
from modelfirst.systems.validation import as_matrix, check_choice, check_positive

ACTIONS = ("stop", "slowdown", "approach", "limit")
_REFINE_ROUNDS = 5  # approach: each round splits the bracketing interval in 16
_REFINE_SPLIT = 16
_NO_VERTICES = np.zeros((0, 2))  # the polygon argument of a disc zone


class MonitorStatus(enum.IntEnum):
    """Value of :class:`CollisionMonitor`'s ``status`` port: the acting zone's action."""

    CLEAR = 0  # no zone acts: the command passes unchanged
    SLOWDOWN = 1
    APPROACH = 2
    LIMIT = 3
    STOP = 4
    INVALID_INPUT = 5  # non-finite pose, command or obstacles: zero command


_STATUS = {
    "stop": MonitorStatus.STOP,
    "slowdown": MonitorStatus.SLOWDOWN,
    "approach": MonitorStatus.APPROACH,
    "limit": MonitorStatus.LIMIT,
}


# --- exact 2-D predicates (compiled; closed sets: touching counts) -----------------------


@njit(cache=True)
def _segments_meet_many(a, b, c, d, out):
    for i in range(out.shape[0]):
        out[i] = segments_meet(
            a[i, 0], a[i, 1], b[i, 0], b[i, 1], c[i, 0], c[i, 1], d[i, 0], d[i, 1]
        )


def segments_intersect(a, b, c, d) -> np.ndarray:
    """Do the closed segments a–b and c–d (arrays (..., 2), broadcast) share a point?

    Orientation tests; a touching endpoint and collinear overlap count."""
    arrays = np.broadcast_arrays(*(np.asarray(x, float) for x in (a, b, c, d)))
    shape = arrays[0].shape[:-1]
    flat = [np.ascontiguousarray(x.reshape(-1, 2)) for x in arrays]
    out = np.empty(flat[0].shape[0], np.bool_)
    _segments_meet_many(*flat, out)
    return out.reshape(shape)


@njit(cache=True)
def _distance(px, py, ax, ay, bx, by):
    """Distance [m] from the point p to the segment a–b (``hypot`` of the offset)."""
    ex, ey = segment_offset(px, py, ax, ay, bx, by)
    return np.hypot(ex, ey)


@njit(cache=True)
def _boundary_distance(px, py, E, start, stop):
    """Distance [m] from p to the polygon of edges ``E[start:stop]``."""
    best = np.inf
    for e in range(start, stop):
        best = min(best, _distance(px, py, E[e, 0, 0], E[e, 0, 1], E[e, 1, 0], E[e, 1, 1]))
    return best


@njit(cache=True)
def _segment_meets_boundary(ax, ay, bx, by, E, start, stop):
    """Does the closed segment a–b meet an edge of ``E[start:stop]``?"""
    for e in range(start, stop):
        if segments_meet(ax, ay, bx, by, E[e, 0, 0], E[e, 0, 1], E[e, 1, 0], E[e, 1, 1]):
            return True
    return False


@njit(cache=True)
def _hits_kernel(radius, Z, reach, circles, edges, offsets, segs, bounds, poses, out):
    """out[b, k]: does the zone — a disc of ``radius`` about the robot (radius > 0), or
    the polygon Z (robot frame) — at ``poses[b]`` touch obstacle k (world frame)?
    Polygons are the ``edges``/``offsets`` of :meth:`Obstacles.packed`. Obstacles whose
    bounding circle (``bounds`` rows cx, cy, r) is beyond ``reach`` are skipped."""
    m = Z.shape[0]
    W = np.empty((max(m, 1), 2, 2))  # the zone's edges in the world frame
    num_circles, num_polygons = circles.shape[0], offsets.shape[0] - 1
    for b in range(poses.shape[0]):
        px, py = poses[b, 0], poses[b, 1]
        c, s = np.cos(poses[b, 2]), np.sin(poses[b, 2])
        for i in range(m):  # the polygon zone in the world frame: vertex i ends edge i − 1
            x, y = px + c * Z[i, 0] - s * Z[i, 1], py + s * Z[i, 0] + c * Z[i, 1]
            W[i, 0, 0], W[i, 0, 1] = x, y
            W[i - 1, 1, 0], W[i - 1, 1, 1] = x, y
        for k in range(out.shape[1]):
            if np.hypot(bounds[k, 0] - px, bounds[k, 1] - py) - bounds[k, 2] > reach:
                out[b, k] = False
                continue
            if k < num_circles:
                cx, cy, r = circles[k, 0], circles[k, 1], circles[k, 2]
                if radius > 0.0:
                    hit = np.hypot(cx - px, cy - py) - r <= radius
                else:
                    hit = (
                        inside_polygon(cx, cy, W, 0, m) or _boundary_distance(cx, cy, W, 0, m) <= r
                    )
            elif k < num_circles + num_polygons:
                q = k - num_circles
                start, stop = offsets[q], offsets[q + 1]
                if radius > 0.0:
                    hit = inside_polygon(px, py, edges, start, stop) or (
                        _boundary_distance(px, py, edges, start, stop) <= radius
                    )
                else:
                    hit = inside_polygon(
                        edges[start, 0, 0], edges[start, 0, 1], W, 0, m
                    ) or inside_polygon(W[0, 0, 0], W[0, 0, 1], edges, start, stop)
                    for e in range(start, stop):
                        if hit:
                            break
                        hit = _segment_meets_boundary(
                            edges[e, 0, 0], edges[e, 0, 1], edges[e, 1, 0], edges[e, 1, 1],
                            W, 0, m,
                        )  # fmt: skip
            else:
                j = k - num_circles - num_polygons
                ax, ay, bx, by = segs[j, 0, 0], segs[j, 0, 1], segs[j, 1, 0], segs[j, 1, 1]
                if radius > 0.0:
                    hit = _distance(px, py, ax, ay, bx, by) <= radius
                else:
                    hit = inside_polygon(ax, ay, W, 0, m) or _segment_meets_boundary(
                        ax, ay, bx, by, W, 0, m
                    )
            out[b, k] = hit


def _check_simple(vertices, name):
    """Raise unless the polygon (m, 2) is simple (no two edges meet except neighbours
    at their shared vertex) and has a non-zero area."""
    m = len(vertices)
    a, b = vertices, np.roll(vertices, -1, axis=0)
    hit = segments_intersect(a[:, None], b[:, None], a[None], b[None])
    i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    neighbours = (j == i) | (j == (i + 1) % m) | (i == (j + 1) % m)
    if np.any(hit & ~neighbours):
        raise ValueError(f"{name} must be a simple polygon (its edges cross or touch)")
    for k in range(m):  # neighbours may only share their vertex (no fold-back)
        u, w = b[k] - a[k], b[(k + 1) % m] - a[(k + 1) % m]
        if u[0] * w[1] - u[1] * w[0] == 0.0 and np.dot(u, w) < 0.0:
            raise ValueError(f"{name} must be a simple polygon (edge {k} folds back)")
    area = 0.5 * np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1])
    if area == 0.0:
        raise ValueError(f"{name} must have a non-zero area; found vertices {vertices.tolist()}")


# --- zones ------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Zone:
    r"""One zone of a :class:`CollisionMonitor`, with Nav2's semantics.

    Parameters
    ----------
    name : str
        Unique within a monitor.
    action : {"stop", "slowdown", "approach", "limit"}
        What an obstacle in the zone does to the command (:math:`u = (v, \omega)`):
        ``stop`` → 0; ``slowdown`` → ``slowdown_ratio``·u; ``limit`` → u scaled by
        :math:`\min(1, \text{linear\_limit}/|v|, \text{angular\_limit}/|\omega|)` (one
        factor: the curvature is kept); ``approach`` → the shape is the robot
        *footprint*: u scaled by :math:`t_c/\text{time\_before\_collision}` when the
        footprint, moved along the current (v, ω), would touch an obstacle after
        :math:`t_c \le` time_before_collision (:func:`time_to_collision`), so that the
        time to collision at the new speed is time_before_collision.
    shape : float or array (m, 2)
        A radius [m] (a circle centred on the robot's origin) or a simple polygon's
        vertices [m] in the robot frame (x forward, y left).
    slowdown_ratio : float in [0, 1]
        ``slowdown`` factor (Nav2 default 0.5).
    time_before_collision : float
        [s], ``approach`` (Nav2 default 2.0).
    simulation_time_step : float
        [s], ``approach``: the footprint is checked every step (Nav2 default 0.1); the
        first contact found is then refined to about step·10⁻⁶.
    linear_limit, angular_limit : float
        [m/s], [rad/s], ``limit`` (Nav2 defaults 0.5, 0.5).
    """

    name: str
    action: str = "stop"
    shape: object = 0.5
    slowdown_ratio: float = 0.5
    time_before_collision: float = 2.0
    simulation_time_step: float = 0.1
    linear_limit: float = 0.5
    angular_limit: float = 0.5

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"name must be a non-empty str; found {self.name!r}")
        check_choice("action", self.action, ACTIONS)
        if isinstance(self.shape, numbers.Real) and not isinstance(self.shape, bool):
            object.__setattr__(self, "shape", check_positive("shape (a radius)", self.shape))
        else:
            vertices = np.ascontiguousarray(as_matrix("shape (a polygon)", self.shape, (None, 2)))
            if len(vertices) < 3:
                raise ValueError(
                    f"shape (a polygon) must have at least 3 vertices; found {len(vertices)}"
                )
            _check_simple(vertices, f"zone {self.name!r} shape")
            vertices.setflags(write=False)
            object.__setattr__(self, "shape", vertices)
        ratio = self.slowdown_ratio
        if isinstance(ratio, bool) or not isinstance(ratio, numbers.Real) or not 0 <= ratio <= 1:
            raise ValueError(f"slowdown_ratio must be in [0, 1]; found {ratio!r}")
        check_positive("time_before_collision", self.time_before_collision)
        check_positive("simulation_time_step", self.simulation_time_step)
        if self.simulation_time_step > self.time_before_collision:
            raise ValueError(
                "simulation_time_step must be <= time_before_collision; found "
                f"{self.simulation_time_step} > {self.time_before_collision}"
            )
        check_positive("linear_limit", self.linear_limit, allow_zero=True, allow_inf=True)
        check_positive("angular_limit", self.angular_limit, allow_zero=True, allow_inf=True)

    @property
    def is_circle(self) -> bool:
        return not isinstance(self.shape, np.ndarray)

    @property
    def reach(self) -> float:
        """Radius [m] of the smallest disc about the robot's origin holding the shape."""
        if self.is_circle:
            return float(self.shape)
        return float(np.hypot(self.shape[:, 0], self.shape[:, 1]).max())

    def ratio(self, command) -> float:
        """The factor a triggered non-approach zone applies to ``command`` (v, ω)."""
        return float(_zone_ratio(_KINDS[self.action], self._parameters, *map(float, command)))

    @property
    def _parameters(self) -> np.ndarray:
        """slowdown_ratio, time_before_collision, linear_limit, angular_limit."""
        return np.array(
            [self.slowdown_ratio, self.time_before_collision, self.linear_limit,
             self.angular_limit],
        )  # fmt: skip

    def intersects(self, obstacles: Obstacles, pose=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Which obstacles (world frame) touch the zone of a robot at ``pose`` (x, y, θ):
        (K,) bool in :func:`~modelfirst.systems.safety.geometry.signed_distances`'s
        column order (circles, polygons, segments)."""
        return _hits(self, _Scene.of(obstacles), pose)[0]


class _Scene:
    """World obstacles packed for the compiled tests: circles (C, 3), the polygons' edges
    and offsets (:meth:`Obstacles.packed`), segments (S, 2, 2), and a bounding circle per
    obstacle (K, 3) (x, y, r), columns in the hit order."""

    def __init__(self, obstacles: Obstacles):
        circles, edges, offsets, segments = obstacles.packed()
        self.circles = np.ascontiguousarray(circles)
        self.num_polygons = len(obstacles.polygons)
        self.edges = np.ascontiguousarray(edges)
        self.offsets = np.ascontiguousarray(offsets)
        self.segments = np.ascontiguousarray(segments)
        rows = [self.circles]
        for vertices in obstacles.polygons:
            middle = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
            rows.append([[*middle, np.hypot(*(vertices - middle).T).max()]])
        half = 0.5 * np.hypot(*(self.segments[:, 1] - self.segments[:, 0]).T)
        rows.append(np.column_stack([self.segments.mean(axis=1), half]))
        self.bounds = np.ascontiguousarray(np.concatenate(rows).reshape(-1, 3))

    @classmethod
    def of(cls, obstacles: Obstacles):
        return cls(obstacles)

    def with_circles(self, extra):
        """The same scene with more circles (moving obstacles) after the static ones."""
        if extra is None or len(extra) == 0:
            return self
        scene = object.__new__(_Scene)
        scene.__dict__.update(self.__dict__)
        count = len(self.circles)
        scene.circles = np.ascontiguousarray(np.concatenate([self.circles, extra]))
        scene.bounds = np.concatenate([self.bounds[:count], extra, self.bounds[count:]])
        return scene

    @property
    def count(self) -> int:
        return len(self.bounds)


def _kernel_shape(zone: Zone) -> tuple:
    """The zone as :func:`_hits_kernel` takes it: (radius, polygon Z, reach)."""
    if zone.is_circle:
        return zone.shape, _NO_VERTICES, zone.reach
    return 0.0, zone.shape, zone.reach


def _hits_at(shape: tuple, scene: _Scene, poses: np.ndarray) -> np.ndarray:
    """:func:`_hits` for a zone's :func:`_kernel_shape` and C-contiguous float poses
    (B, 3)."""
    radius, Z, reach = shape
    out = np.empty((poses.shape[0], len(scene.bounds)), np.bool_)
    _hits_kernel(
        radius, Z, reach, scene.circles, scene.edges, scene.offsets, scene.segments,
        scene.bounds, poses, out,
    )  # fmt: skip
    return out


def _hits(zone: Zone, scene: _Scene, poses) -> np.ndarray:
    """(B, K) bool: does the zone at each pose (B, 3) touch each obstacle of the scene?"""
    poses = np.ascontiguousarray(np.asarray(poses, float).reshape(-1, 3))
    return _hits_at(_kernel_shape(zone), scene, poses)


def zone_intersects(shape, obstacles: Obstacles) -> np.ndarray:
    """Which obstacles touch a zone ``shape`` (a radius [m]: circle at the origin, or a
    simple polygon (m, 2)), both in the same frame: (K,) bool, columns in the order of
    :func:`~modelfirst.systems.safety.geometry.signed_distances` (circles, polygons,
    segments). Exact up to round-off (closed sets: touching counts).

    Example
    -------
    >>> zone_intersects(0.5, Obstacles(circles=[(0.7, 0.0, 0.25), (2.0, 0.0, 0.1)])).tolist()
    [True, False]
    """
    return Zone("zone", "stop", shape).intersects(obstacles)


def poses_along(pose, command, times) -> np.ndarray:
    r"""Poses (len(times), 3) of a unicycle starting at ``pose`` (x, y, θ) with the
    constant ``command`` (v, ω), exact arcs:

    .. math::

        \theta(t) = \theta_0 + \omega t,\qquad
        \begin{pmatrix}x\\y\end{pmatrix}(t) = \begin{pmatrix}x_0\\y_0\end{pmatrix}
        + v t\,\mathrm{sinc}\big(\tfrac{\omega t}{2}\big)
        \begin{pmatrix}\cos(\theta_0 + \omega t/2)\\ \sin(\theta_0 + \omega t/2)\end{pmatrix}
    """
    x, y, theta = (float(p) for p in pose)
    return _poses(x, y, theta, float(command[0]), float(command[1]), np.asarray(times, float))


@njit(cache=True)
def _poses_kernel(x, y, theta, v, w, t, out):
    """:func:`poses_along` of floats and a 1-D float array ``t`` into ``out`` (len(t), 3)."""
    for i in range(t.shape[0]):
        half = 0.5 * w * t[i]
        sinc = math.sin(half) / half if half != 0.0 else 1.0
        heading = theta + half
        out[i, 0] = x + v * t[i] * sinc * math.cos(heading)
        out[i, 1] = y + v * t[i] * sinc * math.sin(heading)
        out[i, 2] = theta + w * t[i]


def _poses(x: float, y: float, theta: float, v: float, w: float, t: np.ndarray) -> np.ndarray:
    out = np.empty((t.shape[0], 3))
    _poses_kernel(x, y, theta, v, w, t, out)
    return out


@njit(cache=True)
def _first_hit(radius, Z, reach, circles, edges, offsets, segs, bounds, x, y, theta, v, w, t):
    """The first index of ``t`` at which the zone moved along (v, ω) touches an obstacle
    (−1: none)."""
    poses = np.empty((t.shape[0], 3))
    _poses_kernel(x, y, theta, v, w, t, poses)
    out = np.empty((t.shape[0], bounds.shape[0]), np.bool_)
    _hits_kernel(radius, Z, reach, circles, edges, offsets, segs, bounds, poses, out)
    for i in range(t.shape[0]):
        for k in range(bounds.shape[0]):
            if out[i, k]:
                return i
    return -1


@njit(cache=True)
def _contact_time(radius, Z, reach, circles, edges, offsets, segs, bounds, pose, command, times):
    """:func:`time_to_collision` on the check ``times``: the coarse scan, then
    ``_REFINE_ROUNDS`` splits of the bracketing interval in ``_REFINE_SPLIT``."""
    x, y, theta, v, w = pose[0], pose[1], pose[2], command[0], command[1]
    scene = (radius, Z, reach, circles, edges, offsets, segs, bounds)
    k = _first_hit(*scene, x, y, theta, v, w, times)
    if k < 0:
        return np.inf
    if k == 0:
        return 0.0
    lo, hi = times[k - 1], times[k]
    ts = np.empty(_REFINE_SPLIT - 1)
    for _ in range(_REFINE_ROUNDS):
        for i in range(ts.shape[0]):
            fraction = (i + 1) / _REFINE_SPLIT
            ts[i] = lo + (hi - lo) * fraction
        j = _first_hit(*scene, x, y, theta, v, w, ts)
        if j >= 0:
            hi = ts[j]
            lo = ts[j - 1] if j > 0 else lo
        else:
            lo = ts[-1]
    return lo


_KINDS = {"stop": 0, "slowdown": 1, "approach": 2, "limit": 3}


@njit(cache=True)
def _zone_ratio(kind, parameters, v, w):
    """:meth:`Zone.ratio`: stop 0, slowdown its ratio, otherwise (limit) one factor
    min(1, linear_limit/|v|, angular_limit/|ω|)."""
    if kind == 0:
        return 0.0
    if kind == 1:
        return parameters[0]
    ratio = 1.0
    if v != 0.0:
        ratio = min(ratio, parameters[2] / abs(v))
    if w != 0.0:
        ratio = min(ratio, parameters[3] / abs(w))
    return min(max(ratio, 0.0), 1.0)


@njit(cache=True)
def _evaluate_kernel(zones, circles, edges, offsets, segs, bounds, pose, command):
    """:meth:`CollisionMonitor.evaluate` on finite input: (the factor ρ, the acting row of
    the zone table, −1 for none). ``zones`` = (kinds, radii, vertices, vertex offsets,
    reaches, parameters (Zone._parameters rows), check times, time offsets), rows in the
    monitor's order (stop zones first)."""
    kinds, radii, vertices, vertex_offsets, reaches, parameters, times, time_offsets = zones
    clearance = np.inf  # a lower bound on every obstacle's distance (bounding circles)
    for k in range(bounds.shape[0]):
        d = math.hypot(bounds[k, 0] - pose[0], bounds[k, 1] - pose[1]) - bounds[k, 2]
        clearance = min(clearance, d)
    at = np.empty((1, 3))
    at[0] = pose
    hit = np.empty((1, bounds.shape[0]), np.bool_)
    best, acting = 1.0, -1
    for z in range(kinds.shape[0]):
        Z = vertices[vertex_offsets[z] : vertex_offsets[z + 1]]
        reach = reaches[z]
        if kinds[z] == 2:  # approach: the footprint travels |v|·t in t
            reach += abs(command[0]) * parameters[z, 1]
        if clearance > reach:
            continue
        if kinds[z] == 2:
            t_c = _contact_time(
                radii[z], Z, reaches[z], circles, edges, offsets, segs, bounds, pose, command,
                times[time_offsets[z] : time_offsets[z + 1]],
            )  # fmt: skip
            if not math.isfinite(t_c):
                continue
            ratio = min(1.0, t_c / parameters[z, 1])
        else:
            _hits_kernel(radii[z], Z, reaches[z], circles, edges, offsets, segs, bounds, at, hit)
            if not hit.any():
                continue
            ratio = _zone_ratio(kinds[z], parameters[z], command[0], command[1])
        if ratio < best:  # strict: ties keep the zone listed first
            best, acting = ratio, z
        if kinds[z] == 0:  # a triggered stop (ratio 0): nothing is more restrictive
            break
    return best, acting


@functools.lru_cache(maxsize=64)
def _check_times(horizon: float, step: float) -> np.ndarray:
    """The approach check's times: every ``step`` up to ``horizon``, and the horizon."""
    n = int(np.floor(horizon / step + 1e-9))
    times = step * np.arange(n + 1)
    if times[-1] < horizon * (1 - 1e-12):
        times = np.append(times, horizon)
    times.setflags(write=False)
    return times


def _time_to_collision(zone: Zone, scene: _Scene, pose, command, shape=None) -> float:
    times = _check_times(zone.time_before_collision, zone.simulation_time_step)
    radius, Z, reach = _kernel_shape(zone) if shape is None else shape
    t_c = _contact_time(
        radius, Z, reach, scene.circles, scene.edges, scene.offsets, scene.segments,
        scene.bounds, np.asarray(pose, float), np.asarray(command, float), times,
    )  # fmt: skip
    return float(t_c)


def time_to_collision(zone: Zone, pose, command, obstacles: Obstacles) -> float:
    r"""Time [s] before the zone's shape (the footprint), moved from ``pose`` along the
    constant ``command`` (v, ω) (:func:`poses_along`), first touches an obstacle; +inf
    when it does not within ``zone.time_before_collision``; 0 when it touches already.

    The footprint is checked every ``simulation_time_step`` (Nav2's scheme) up to the
    horizon; the first step found in contact is refined by splitting the bracketing
    interval in 16, five times: the value returned is the last time found free, at most
    step/16⁵ ≈ 10⁻⁶·step before the first contact (a contact that begins and ends within
    one step is missed, as in Nav2). Obstacles are frozen at their current positions.
    """
    return _time_to_collision(zone, _Scene.of(obstacles), pose, command)


class CollisionMonitor(LeafSystem):
    r"""Nav2's collision monitor on exact shapes: the last safety layer on the command.

    .. pydrake_system::

        name: CollisionMonitor
        input_ports:
        - pose
        - command
        - obstacles (optional, when max_moving > 0)
        output_ports:
        - command
        - status
        - action_zone

    Ports
    -----
    pose : (3,)
        Robot pose (x [m], y [m], θ [rad]), world frame.
    command : (2,)
        The command (v [m/s], ω [rad/s]) about to be sent (after the controller and the
        smoother).
    obstacles : (max_moving · 5,), optional
        Moving circles, rows (x, y, r, vx, vy) [m, m, m, m/s, m/s] world frame; r ≤ 0 is
        an empty slot. Declared only when ``max_moving > 0``; unconnected: none.
    command (output) : (2,)
        The safe command :math:`\rho\,u`.
    status : (1,)
        A :class:`MonitorStatus`: the acting zone's action, CLEAR, or INVALID_INPUT.
    action_zone : (1,)
        Index (in ``zones``) of the acting zone, −1 when none.

    Parameters
    ----------
    zones : sequence of :class:`Zone`
        Non-empty, unique names; shapes in the robot frame.
    obstacles : :class:`~modelfirst.systems.safety.geometry.Obstacles`, optional
        Static obstacles (world frame).
    max_moving : int
        Slots of the ``obstacles`` port (0: no port).
    period : float
        [s] between updates.

    Every ``period`` the zones are checked at the current pose; each triggered zone gives
    a factor :math:`\rho_z \in [0, 1]` (:meth:`Zone.ratio`; approach:
    :math:`t_c / T_{bc}`) and the most restrictive wins:

    .. math::

        u_{safe} = \rho\,u,\qquad \rho = \min\big(1, \min_{z\ \text{triggered}} \rho_z\big)

    (one factor for both axes, so the path's curvature is kept, as in Nav2). A zone
    acts when its factor is below 1; ties go to the zone listed first, and a triggered
    stop zone ends the search (Nav2). Moving obstacles count at their current
    positions, also for approach (scaling the command stretches the time to a static
    obstacle; for a moving one, slowing down is not always safer — the CBF filter is the
    tool for that). A non-finite pose, command or obstacle row gives a zero command and
    INVALID_INPUT. The output is held until the next update (one sample of delay).

    References
    ----------
    Nav2 ``nav2_collision_monitor`` (A. Merzlyakov, S. Macenski): polygons, action
    types stop / slowdown / limit / approach, ``time_before_collision``,
    ``simulation_time_step``; course notes L21 §04.

    Example
    -------
    >>> monitor = CollisionMonitor(
    ...     [Zone("stop", "stop", 0.3), Zone("slow", "slowdown", 0.8, slowdown_ratio=0.5)],
    ...     obstacles=Obstacles(circles=[(1.0, 0.0, 0.1)]),
    ... )
    >>> command, status, zone = monitor.evaluate((0.3, 0.0, 0.0), (0.4, 0.2))
    >>> command.tolist(), MonitorStatus(status).name, zone
    ([0.2, 0.1], 'SLOWDOWN', 1)
    """

    def __init__(self, zones, *, obstacles: Obstacles | None = None, max_moving=0, period=1 / 64):
        super().__init__()
        zones = tuple(zones)
        if not zones:
            raise ValueError("zones must hold at least one Zone; found none")
        for k, zone in enumerate(zones):
            if not isinstance(zone, Zone):
                raise TypeError(f"zones[{k}] must be a Zone; found {type(zone).__name__}")
        names = [zone.name for zone in zones]
        duplicates = sorted({name for name in names if names.count(name) > 1})
        if duplicates:
            raise ValueError(f"zone names must be unique; found duplicates {duplicates}")
        if obstacles is None:
            obstacles = Obstacles()
        if not isinstance(obstacles, Obstacles):
            raise TypeError(f"obstacles must be an Obstacles; found {type(obstacles).__name__}")
        if isinstance(max_moving, bool) or not isinstance(max_moving, numbers.Integral):
            raise TypeError(f"max_moving must be an int; found {type(max_moving).__name__}")
        if max_moving < 0:
            raise ValueError(f"max_moving must be >= 0; found {max_moving}")
        self.zones = zones
        self.obstacles = obstacles
        self.max_moving = int(max_moving)
        self.period = check_positive("period", period)
        self._scene = _Scene.of(obstacles)
        # Stop zones first: a triggered one ends the search.
        self._order = [k for k, z in enumerate(zones) if z.action == "stop"] + [
            k for k, z in enumerate(zones) if z.action != "stop"
        ]
        ordered = [zones[k] for k in self._order]
        shapes = [_kernel_shape(zone) for zone in ordered]
        times = [_check_times(z.time_before_collision, z.simulation_time_step) for z in ordered]
        self._table = (
            np.array([_KINDS[zone.action] for zone in ordered], np.int64),
            np.array([radius for radius, _, _ in shapes]),
            np.ascontiguousarray(np.concatenate([Z for _, Z, _ in shapes]).reshape(-1, 2)),
            np.cumsum([0] + [len(Z) for _, Z, _ in shapes]).astype(np.int64),
            np.array([reach for _, _, reach in shapes]),
            np.array([zone._parameters for zone in ordered]),
            np.concatenate(times),
            np.cumsum([0] + [len(t) for t in times]).astype(np.int64),
        )
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self._command = self.DeclareVectorInputPort("command", 2)
        self._moving = (
            self.DeclareVectorInputPort("obstacles", self.max_moving * MOVING_SIZE)
            if self.max_moving
            else None
        )
        self._output = self.DeclareDiscreteState(2)
        self._info = self.DeclareDiscreteState(BasicVector([float(MonitorStatus.CLEAR), -1.0]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)
        self.DeclareStateOutputPort("command", self._output)
        for name, index in (("status", 0), ("action_zone", 1)):
            self.DeclareVectorOutputPort(
                name,
                1,
                lambda c, out, index=index: out.SetFromVector(
                    [c.get_discrete_state(self._info).GetAtIndex(index)]
                ),
                prerequisites_of_calc={self.xd_ticket()},
            )

    def evaluate(self, pose, command, moving=None) -> tuple[np.ndarray, MonitorStatus, int]:
        """The safe command, status and acting zone index (−1: none) for a ``pose``
        (x, y, θ), a ``command`` (v, ω) and moving obstacle rows ``moving`` (k·5 values,
        or None) — what one update computes."""
        pose = np.asarray(pose, float).reshape(3)
        command = np.asarray(command, float).reshape(2)
        rows = None if moving is None else np.asarray(moving, float).ravel()
        x, y, theta = pose.tolist()
        v, w = command.tolist()
        finite = (
            math.isfinite(x)
            and math.isfinite(y)
            and math.isfinite(theta)
            and math.isfinite(v)
            and math.isfinite(w)
        )
        if not finite or (rows is not None and not np.isfinite(rows).all()):
            return np.zeros(2), MonitorStatus.INVALID_INPUT, -1
        scene = self._scene
        if rows is not None and rows.size:
            scene = scene.with_circles(moving_circles(rows)[0])
        best, row = _evaluate_kernel(
            self._table, scene.circles, scene.edges, scene.offsets, scene.segments, scene.bounds,
            pose, command,
        )  # fmt: skip
        if row < 0:
            return command.copy(), MonitorStatus.CLEAR, -1
        acting = self._order[row]
        return best * command, _STATUS[self.zones[acting].action], acting

    def _update(self, context, state):
        moving = None
        if self._moving is not None and self._moving.HasValue(context):
            moving = self._moving.Eval(context)
        command, status, zone = self.evaluate(
            self._pose.Eval(context), self._command.Eval(context), moving
        )
        state.get_mutable_discrete_state(self._output).set_value(command)
        state.get_mutable_discrete_state(self._info).set_value([float(status), float(zone)])


__all__ = [
    "ACTIONS",
    "CollisionMonitor",
    "MonitorStatus",
    "Zone",
    "poses_along",
    "segments_intersect",
    "time_to_collision",
    "zone_intersects",
]
