r"""Exact collision checks in the plane, scalar (compiled) and batched.

Obstacles are circles ``(x, y, r)``, convex or concave polygons (vertex
lists) and segments. The robot is either a disc (a mobile base) or a planar
arm whose links are capsules (segments with a half-thickness); a ``margin``
[m] grows the robot for a safety distance. Motions are checked exactly:
a disc sweeps a capsule; an arm advances along a joint-space segment by
steps of clearance / (bound on the speed of its points), so no step can
reach an obstacle (no tunnelling through thin obstacles, whatever their
size).
"""

from __future__ import annotations

import itertools

import numpy as np
from numba import njit

from modelfirst.systems.plants.planar_arm import PlanarArm
from modelfirst.systems.safety.geometry import (
    Obstacles,
    inside_polygon,
    point_segment_sq,
    segment_segment_sq,
)
from modelfirst.systems.validation import check_positive


@njit(cache=True)
def capsule_collides(ax, ay, bx, by, radius, circles, edges, offsets, segments):
    """A capsule (segment a→b grown by ``radius``) against every obstacle."""
    for k in range(circles.shape[0]):
        reach = radius + circles[k, 2]
        if point_segment_sq(circles[k, 0], circles[k, 1], ax, ay, bx, by) < reach * reach:
            return True
    r2 = radius * radius
    # A zero-radius capsule (a point or a path) collides when it meets a segment or an
    # edge: d² = 0 is contact then, not clearance.
    for k in range(segments.shape[0]):
        s = segments[k]
        d2 = segment_segment_sq(ax, ay, bx, by, s[0, 0], s[0, 1], s[1, 0], s[1, 1])
        if d2 < r2 or (radius == 0.0 and d2 == 0.0):
            return True
    for p in range(offsets.size - 1):
        if inside_polygon(ax, ay, edges, offsets[p], offsets[p + 1]):
            return True
        for e in range(offsets[p], offsets[p + 1]):
            s = edges[e]
            d2 = segment_segment_sq(ax, ay, bx, by, s[0, 0], s[0, 1], s[1, 0], s[1, 1])
            if d2 < r2 or (radius == 0.0 and d2 == 0.0):
                return True
    return False


@njit(cache=True)
def capsule_clearance(ax, ay, bx, by, radius, circles, edges, offsets, segments):
    """Distance [m] from a capsule to the nearest obstacle (≤ 0 when touching or inside)."""
    best = np.inf
    for k in range(circles.shape[0]):
        d = np.sqrt(point_segment_sq(circles[k, 0], circles[k, 1], ax, ay, bx, by))
        best = min(best, d - radius - circles[k, 2])
    for k in range(segments.shape[0]):
        s = segments[k]
        d = np.sqrt(segment_segment_sq(ax, ay, bx, by, s[0, 0], s[0, 1], s[1, 0], s[1, 1]))
        best = min(best, d - radius)
    for p in range(offsets.size - 1):
        if inside_polygon(ax, ay, edges, offsets[p], offsets[p + 1]):
            return -radius
        for e in range(offsets[p], offsets[p + 1]):
            s = edges[e]
            d = np.sqrt(segment_segment_sq(ax, ay, bx, by, s[0, 0], s[0, 1], s[1, 0], s[1, 1]))
            best = min(best, d - radius)
    return best


@njit(cache=True)
def _arm_clearance(q, lengths, half_width, circles, edges, offsets, segments):
    x, y, angle, best = 0.0, 0.0, 0.0, np.inf
    for i in range(lengths.size):
        angle += q[i]
        nx, ny = x + lengths[i] * np.cos(angle), y + lengths[i] * np.sin(angle)
        best = min(
            best, capsule_clearance(x, y, nx, ny, half_width, circles, edges, offsets, segments)
        )
        x, y = nx, ny
    return best


@njit(cache=True)
def _folds(q, fold_limit):
    """A joint after the first bent beyond ±fold_limit (the link would hit its parent)."""
    for i in range(1, q.size):
        if abs(np.angle(np.exp(1j * q[i]))) > fold_limit:
            return True
    return False


@njit(cache=True)
def _motion_folds(q0, delta, fold_limit):
    """Does q0 + t·delta, t ∈ [0, 1], cross a fold band (limit, 2π − limit) + 2πk?"""
    for i in range(1, q0.size):
        lo, hi = min(q0[i], q0[i] + delta[i]), max(q0[i], q0[i] + delta[i])
        for k in range(-2, 2):
            band_lo = fold_limit + 2.0 * np.pi * k
            band_hi = 2.0 * np.pi - fold_limit + 2.0 * np.pi * k
            if lo <= band_hi and hi >= band_lo:
                return True
    return False


@njit(cache=True)
def _arm_motion_free(q0, delta, lengths, half_width, circles, edges, offsets, segments, tolerance):
    """Exact (conservative) check of q0 → q0 + delta: advance by clearance / speed bound.

    Any arm point moves at most K = Σ_i reach_i·|Δq_i| per unit of the motion
    parameter, so a step of clearance/K cannot reach an obstacle. A clearance
    below ``tolerance`` [m] counts as a collision. Returns (free, states checked).
    (The fold limit is checked by the caller, exactly, with :func:`_motion_folds`.)
    """
    n = lengths.size
    reach = np.zeros(n)
    acc = 0.0
    for i in range(n - 1, -1, -1):
        acc += lengths[i]
        reach[i] = acc
    speed = 0.0
    for i in range(n):
        speed += reach[i] * abs(delta[i])
    t, checks = 0.0, 0
    q = np.empty(n)
    while True:
        for i in range(n):
            q[i] = q0[i] + t * delta[i]
        c = _arm_clearance(q, lengths, half_width, circles, edges, offsets, segments)
        checks += 1
        if c <= tolerance:
            return False, checks
        if t >= 1.0 or speed == 0.0:
            return True, checks
        t = min(1.0, t + c / speed)


@njit(cache=True)
def _arm_collides(q, lengths, half_width, circles, edges, offsets, segments):
    x, y, angle = 0.0, 0.0, 0.0
    for i in range(lengths.size):
        angle += q[i]
        nx, ny = x + lengths[i] * np.cos(angle), y + lengths[i] * np.sin(angle)
        if capsule_collides(x, y, nx, ny, half_width, circles, edges, offsets, segments):
            return True
        x, y = nx, ny
    return False


@njit(cache=True)
def _arm_collides_batch(qs, lengths, half_width, fold_limit, circles, edges, offsets, segments):
    out = np.empty(qs.shape[0], np.bool_)
    for k in range(qs.shape[0]):
        out[k] = _folds(qs[k], fold_limit) or _arm_collides(
            qs[k], lengths, half_width, circles, edges, offsets, segments
        )
    return out


@njit(cache=True)
def _disc_collides_batch(xy, radius, circles, edges, offsets, segments):
    out = np.empty(xy.shape[0], np.bool_)
    for k in range(xy.shape[0]):
        x, y = xy[k, 0], xy[k, 1]
        out[k] = capsule_collides(x, y, x, y, radius, circles, edges, offsets, segments)
    return out


def wrap_angles(q):
    """Angles to (−π, π]."""
    return np.angle(np.exp(1j * np.asarray(q, float)))


class _Checker:
    """Shared counting and motion checks; subclasses define ``_batch``."""

    def __init__(self, obstacles: Obstacles, margin: float):
        if not isinstance(obstacles, Obstacles):
            raise TypeError(f"obstacles must be an Obstacles; found {type(obstacles).__name__}")
        self.obstacles = obstacles
        self.margin = check_positive("margin", margin, allow_zero=True)
        self._packed = obstacles.packed()
        self.checks = 0

    def collides(self, configurations) -> np.ndarray:
        """Bool per configuration (batch (N, d) or one (d,))."""
        q = np.atleast_2d(np.asarray(configurations, float))
        self.checks += len(q)
        out = self._batch(q)
        return out if np.ndim(configurations) > 1 else out[0]

    def interpolate(self, a, b, step: float) -> np.ndarray:
        """Configurations from a to b at most ``step`` apart (straight line)."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        delta = self.difference(a, b)
        count = max(2, int(np.ceil(np.abs(delta).max() / step)) + 1)
        return a + np.linspace(0.0, 1.0, count)[:, None] * delta

    def difference(self, a, b):
        return np.asarray(b, float) - np.asarray(a, float)

    def path_collisions(self, path, step: float) -> int:
        """Colliding configurations in ``path`` densified to ``step``."""
        dense = np.vstack(
            [self.interpolate(a, b, step)[:-1] for a, b in itertools.pairwise(path)] + [path[-1:]]
        )
        return int(np.count_nonzero(self.collides(dense)))


class ArmChecker(_Checker):
    """Planar arm links as capsules of half-thickness ``half_width`` [m] vs obstacles.

    Joint angles are periodic: :meth:`difference` takes the shortest way round.
    The base joint turns freely; every other joint folding beyond
    ±``fold_limit`` [rad] counts as a collision of the link with its parent
    (the self-collision of a planar chain).
    """

    def __init__(
        self, arm: PlanarArm, obstacles: Obstacles, *, half_width=0.02, margin=0.0, fold_limit=2.8
    ):
        super().__init__(obstacles, margin)
        self.arm = arm
        self.half_width = check_positive("half_width", half_width, allow_zero=True)
        self.fold_limit = check_positive("fold_limit", fold_limit)
        if self.fold_limit > np.pi:
            raise ValueError(f"fold_limit must be <= π; found {fold_limit}")
        self._lengths = np.asarray(arm.link_lengths, float)

    def _batch(self, q):
        return _arm_collides_batch(
            q, self._lengths, self.half_width + self.margin, self.fold_limit, *self._packed
        )

    def difference(self, a, b):
        return wrap_angles(np.asarray(b, float) - np.asarray(a, float))

    def clearance(self, q) -> float:
        """Distance [m] from the arm (links grown by half_width + margin) to the obstacles."""
        return float(
            _arm_clearance(
                np.asarray(q, float), self._lengths, self.half_width + self.margin, *self._packed
            )
        )

    def motion_free(self, a, b, *, tolerance: float = 1e-4) -> bool:
        """Exact check of the joint-space straight line a → b (shortest way round)."""
        a, delta = np.asarray(a, float), self.difference(a, b)
        if _motion_folds(a, delta, self.fold_limit):
            self.checks += 1
            return False
        free, checks = _arm_motion_free(
            a, delta, self._lengths, self.half_width + self.margin, *self._packed, tolerance
        )
        self.checks += checks
        return bool(free)

    def cspace_image(self, resolution: int = 181) -> np.ndarray:
        """Occupancy of the 2-link C-space on [−π, π)² (rows q2, columns q1)."""
        if self.arm.num_links != 2:
            raise ValueError(f"a C-space image needs 2 links; found {self.arm.num_links}")
        q = np.linspace(-np.pi, np.pi, resolution, endpoint=False)
        q1, q2 = np.meshgrid(q, q)
        grid = np.column_stack([q1.ravel(), q2.ravel()])
        return self._batch(grid).reshape(resolution, resolution)


class DiscChecker(_Checker):
    """A disc robot of ``radius`` [m] at positions (x, y) vs obstacles."""

    def __init__(self, radius: float, obstacles: Obstacles, *, margin=0.0):
        super().__init__(obstacles, margin)
        self.radius = check_positive("radius", radius, allow_zero=True)

    def _batch(self, q):
        return _disc_collides_batch(q[:, :2], self.radius + self.margin, *self._packed)

    def clearance(self, q) -> float:
        """Distance [m] from the disc (grown by the margin) to the nearest obstacle."""
        x, y = np.asarray(q, float)[:2]
        return float(capsule_clearance(x, y, x, y, self.radius + self.margin, *self._packed))

    def motion_free(self, a, b) -> bool:
        """Exact: the disc swept along a straight line is a capsule."""
        self.checks += 1
        (ax, ay), (bx, by) = np.asarray(a, float)[:2], np.asarray(b, float)[:2]
        return not capsule_collides(ax, ay, bx, by, self.radius + self.margin, *self._packed)
