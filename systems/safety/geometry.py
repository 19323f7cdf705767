r"""Obstacles in the plane and the distances the safety blocks and planners read.

* :class:`Obstacles` — circles ``(x, y, r)``, polygons (vertex lists, convex or not) and
  segments, in metres (the planners' collision checks use the same value).
* :func:`signed_distances` — the signed distance of points to each obstacle and its unit
  gradient, vectorised over points and obstacles: one column per circle, then per polygon,
  then per segment; negative inside a circle or a polygon (a segment has no inside).
* :class:`GridDistance` — the signed distance field of an occupancy grid (the costmap case)
  from the Euclidean distance transform between cell centres (exact along the grid's
  axes, up to 0.21 cell too far diagonally to a corner), bilinear between centres.
* Moving obstacles travel on ports as rows ``(x, y, radius, vx, vy)`` (:data:`MOVING_SIZE`
  values each, world frame); a row with radius ≤ 0 is an empty slot.
  :func:`moving_circles` unpacks them; :class:`MovingObstacleSource` produces them.
* Compiled (numba) scalar primitives shared by the planners' exact checks, the DWA, the
  collision monitor and the CBF kernels: :func:`segment_offset`, :func:`point_segment_sq`,
  :func:`orientation`, :func:`segments_meet` (closed: touching counts),
  :func:`segment_segment_sq`, :func:`crosses_ray` / :func:`inside_polygon` (even-odd),
  :func:`polygon_signed_distance`, :func:`unit_vector`, and the batch
  :func:`min_signed_distance`. Polygons are edge ranges of :meth:`Obstacles.packed`.
  numba's cache does not see edits made here from the callers' modules (numba#1833):
  after changing one of these kernels, delete the callers' ``__pycache__/*.nbi|*.nbc``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from pydrake.systems.framework import LeafSystem
from scipy.ndimage import distance_transform_edt

from modelfirst.systems.validation import as_matrix, check_positive, check_vector

MOVING_SIZE = 5
"""Values per moving obstacle on an ``obstacles`` port: x, y [m], radius [m], vx, vy [m/s]."""


@dataclass(frozen=True, eq=False)
class Obstacles:
    """Circles (k, 3) ``(x, y, r)``, polygons (tuple of (m, 2) vertex arrays, m ≥ 3),
    segments (k, 2, 2), all in metres (world frame).

    Example
    -------
    >>> obstacles = Obstacles(circles=[(1.0, 0.0, 0.2)], segments=[((0, 1), (2, 1))])
    >>> obstacles.count
    2
    """

    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    polygons: tuple = ()
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))

    def __post_init__(self):
        circles = np.asarray(self.circles, float).reshape(-1, 3)
        if not np.all(np.isfinite(circles)):
            raise ValueError("circles must be finite")
        if np.any(circles[:, 2] < 0):
            raise ValueError("circle radii must be >= 0")
        polygons = tuple(np.asarray(p, float) for p in self.polygons)
        for k, p in enumerate(polygons):
            if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3:
                raise ValueError(f"polygon {k} must have shape (m >= 3, 2); found {p.shape}")
            if not np.all(np.isfinite(p)):
                raise ValueError(f"polygon {k} must be finite")
        segments = np.asarray(self.segments, float).reshape(-1, 2, 2)
        if not np.all(np.isfinite(segments)):
            raise ValueError("segments must be finite")
        object.__setattr__(self, "circles", circles)
        object.__setattr__(self, "polygons", polygons)
        object.__setattr__(self, "segments", segments)
        edges = [np.stack([p, np.roll(p, -1, axis=0)], axis=1) for p in polygons]
        offsets = np.cumsum([0] + [len(p) for p in polygons]).astype(np.int64)
        all_edges = np.concatenate(edges) if edges else np.zeros((0, 2, 2))
        object.__setattr__(self, "_packed", (circles, all_edges, offsets, segments))

    @property
    def count(self) -> int:
        """Number of obstacles: the columns of :func:`signed_distances`."""
        return len(self.circles) + len(self.polygons) + len(self.segments)

    def packed(self):
        """Flat arrays for compiled kernels: circles, edges (e, 2, 2), polygon offsets
        (polygon k owns edges ``offsets[k]:offsets[k + 1]``), segments; built once, at
        construction (a local planner asks for them every step)."""
        return self._packed


# --- compiled scalar primitives (numba; one home for every kernel that needs them) ------


@njit(cache=True)
def segment_offset(px, py, ax, ay, bx, by):
    """``p`` minus its closest point on the segment a–b: (ex, ey) [m] (a–b may be a point).

    ``t = clip((p − a)·(b − a) / |b − a|², 0, 1)``, offset ``(p − a) − t (b − a)``: the
    arithmetic of :func:`signed_distances`' numpy path."""
    ux, uy = bx - ax, by - ay
    ex, ey = px - ax, py - ay
    length_sq = ux * ux + uy * uy
    if length_sq > 0.0:  # else t = 0: the offset is p − a (and this order is faster)
        t = min(1.0, max(0.0, (ex * ux + ey * uy) / length_sq))
        ex, ey = ex - t * ux, ey - t * uy
    return ex, ey


@njit(cache=True)
def point_segment_sq(px, py, ax, ay, bx, by):
    """Squared distance [m²] from the point p to the segment a–b."""
    ex, ey = segment_offset(px, py, ax, ay, bx, by)
    return ex * ex + ey * ey


@njit(cache=True)
def unit_vector(vx, vy):
    """``(norm, ux, uy)`` of the vector v; the unit vector is +x when v = 0 (the
    convention of :func:`signed_distances`' gradients)."""
    norm = math.sqrt(vx * vx + vy * vy)
    if norm > 0.0:
        return norm, vx / norm, vy / norm
    return norm, 1.0, 0.0


@njit(cache=True)
def orientation(ax, ay, bx, by, cx, cy):
    """z of (b − a) × (c − a): > 0 when c is left of a→b, 0 when collinear."""
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@njit(cache=True)
def _orientations(ax, ay, bx, by, cx, cy, dx, dy):
    """Orientations of a and b about c→d, then of c and d about a→b."""
    return (
        orientation(cx, cy, dx, dy, ax, ay),
        orientation(cx, cy, dx, dy, bx, by),
        orientation(ax, ay, bx, by, cx, cy),
        orientation(ax, ay, bx, by, dx, dy),
    )


@njit(cache=True)
def segments_meet(ax, ay, bx, by, cx, cy, dx, dy):
    """Do the closed segments a–b and c–d share a point? Touching endpoints and collinear
    overlaps count (orientation signs, then bounding boxes when all four are collinear)."""
    d1, d2, d3, d4 = _orientations(ax, ay, bx, by, cx, cy, dx, dy)
    if d1 * d2 > 0.0 or d3 * d4 > 0.0:
        return False
    if d1 == 0.0 and d2 == 0.0:  # collinear: the segments meet iff their boxes do
        return (
            max(ax, bx) >= min(cx, dx)
            and max(cx, dx) >= min(ax, bx)
            and max(ay, by) >= min(cy, dy)
            and max(cy, dy) >= min(ay, by)
        )
    return True


@njit(cache=True)
def segment_segment_sq(ax, ay, bx, by, cx, cy, dx, dy):
    """Squared distance [m²] between the segments a–b and c–d.

    0 when they cross, else the smallest of the four endpoint-to-segment distances. The
    crossing test only has to catch crossings inside both segments, so it compares signs
    (a zero orientation counts as negative) rather than using :func:`segments_meet`: a
    touching contact is found by the endpoint distances (≈ 0 up to a round-off residual;
    the closed test would turn that residual into an exact 0 and change the planners'
    results at contacts)."""
    d1, d2, d3, d4 = _orientations(ax, ay, bx, by, cx, cy, dx, dy)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)):
        return 0.0
    return min(
        min(point_segment_sq(ax, ay, cx, cy, dx, dy), point_segment_sq(bx, by, cx, cy, dx, dy)),
        min(point_segment_sq(cx, cy, ax, ay, bx, by), point_segment_sq(dx, dy, ax, ay, bx, by)),
    )


@njit(cache=True, inline="always")
def crosses_ray(px, py, ax, ay, bx, by):
    """Does the edge a–b cross the ray from p towards +x (half-open in y: the even-odd
    rule's crossing)? (Inlined by numba itself: compiled on its own, LLVM computes the
    division whatever the first test says, which cost the callers 15 %.)"""
    return (ay > py) != (by > py) and px < ax + (py - ay) * (bx - ax) / (by - ay)


@njit(cache=True)
def inside_polygon(px, py, edges, start, stop):
    """Even-odd rule: is p inside the polygon made of ``edges[start:stop]`` (edges
    (e, 2, 2) and polygon ranges of :meth:`Obstacles.packed`)?"""
    inside = False
    for e in range(start, stop):
        if crosses_ray(px, py, edges[e, 0, 0], edges[e, 0, 1], edges[e, 1, 0], edges[e, 1, 1]):
            inside = not inside
    return inside


@njit(cache=True)
def polygon_signed_distance(px, py, edges, start, stop):
    """Signed distance [m] of p to the polygon ``edges[start:stop]`` (negative inside,
    even-odd rule) and its unit gradient (gx, gy), from the first nearest edge: one column
    of :func:`signed_distances`."""
    best, bx, by = np.inf, 0.0, 0.0
    inside = False
    for e in range(start, stop):
        xa, ya, xb, yb = edges[e, 0, 0], edges[e, 0, 1], edges[e, 1, 0], edges[e, 1, 1]
        vx, vy = segment_offset(px, py, xa, ya, xb, yb)
        dist = math.sqrt(vx * vx + vy * vy)
        if dist < best:
            best, bx, by = dist, vx, vy
        if crosses_ray(px, py, xa, ya, xb, yb):
            inside = not inside
    norm, g0, g1 = unit_vector(bx, by)
    sign = -1.0 if inside else 1.0
    return sign * norm, sign * g0, sign * g1


@njit(cache=True)
def min_signed_distance(points, circles, edges, offsets, segments):
    """Smallest signed distance (P,) [m] of ``points`` (P, 2) to all obstacles of
    :meth:`Obstacles.packed` (+inf when there are none): the row minimum of
    :func:`signed_distances`, without the gradients."""
    out = np.empty(points.shape[0])
    for i in range(points.shape[0]):
        px, py = points[i, 0], points[i, 1]
        best = np.inf
        for k in range(circles.shape[0]):
            dx, dy = px - circles[k, 0], py - circles[k, 1]
            best = min(best, math.sqrt(dx * dx + dy * dy) - circles[k, 2])
        for k in range(segments.shape[0]):
            sq = point_segment_sq(
                px, py, segments[k, 0, 0], segments[k, 0, 1], segments[k, 1, 0], segments[k, 1, 1]
            )
            best = min(best, math.sqrt(sq))
        for j in range(offsets.shape[0] - 1):
            nearest, inside = np.inf, False  # one pass: boundary distance and even-odd
            for e in range(offsets[j], offsets[j + 1]):
                ax, ay, bx, by = edges[e, 0, 0], edges[e, 0, 1], edges[e, 1, 0], edges[e, 1, 1]
                nearest = min(nearest, point_segment_sq(px, py, ax, ay, bx, by))
                if crosses_ray(px, py, ax, ay, bx, by):
                    inside = not inside
            distance = math.sqrt(nearest)
            best = min(best, -distance if inside else distance)
        out[i] = best
    return out


def _to_segments(points, a, b):
    """Distance vectors from the closest points of segments a→b (E, 2) to points (P, 2):
    (P, E, 2)."""
    ab = b - a
    length_sq = np.einsum("ij,ij->i", ab, ab)
    ap = points[:, None, :] - a[None, :, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.einsum("pij,ij->pi", ap, ab) / length_sq
    t = np.clip(np.nan_to_num(t, nan=0.0), 0.0, 1.0)
    return ap - t[..., None] * ab[None, :, :]


def _unit(vectors, fallback):
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = vectors / norm
    return np.where(norm > 0.0, unit, fallback), norm[..., 0]


def _inside(points, vertices):
    """Even-odd rule: is each point (P, 2) inside the polygon (m, 2)?"""
    x, y = points[:, 0:1], points[:, 1:2]
    xa, ya = vertices[:, 0], vertices[:, 1]
    xb, yb = np.roll(xa, -1), np.roll(ya, -1)
    straddles = (ya > y) != (yb > y)
    with np.errstate(invalid="ignore", divide="ignore"):
        x_cross = xa + (y - ya) * (xb - xa) / (yb - ya)
    return np.count_nonzero(straddles & (x < x_cross), axis=1) % 2 == 1


def signed_distances(points, obstacles: Obstacles) -> tuple[np.ndarray, np.ndarray]:
    r"""Signed distances [m] of ``points`` (P, 2) to each obstacle, and their gradients.

    Returns ``d`` (P, K) and ``grad`` (P, K, 2), K = :attr:`Obstacles.count`, columns in the
    order circles, polygons, segments. ``d`` is negative inside a circle or a polygon;
    ``grad`` is the unit gradient :math:`\nabla_p d` (away from the obstacle), defined
    everywhere: at a circle's centre or on a segment it is an arbitrary unit vector (+x),
    which keeps :math:`\|\nabla d\| = 1`.

    Example
    -------
    >>> d, g = signed_distances([[2.0, 0.0]], Obstacles(circles=[(0.0, 0.0, 1.0)]))
    >>> float(d[0, 0]), g[0, 0].tolist()
    (1.0, [1.0, 0.0])
    """
    points = np.asarray(points, float).reshape(-1, 2)
    columns, gradients = [], []
    fallback = np.array([1.0, 0.0])
    if len(obstacles.circles):
        offset = points[:, None, :] - obstacles.circles[None, :, :2]
        unit, norm = _unit(offset, fallback)
        columns.append(norm - obstacles.circles[None, :, 2])
        gradients.append(unit)
    for vertices in obstacles.polygons:
        vectors = _to_segments(points, vertices, np.roll(vertices, -1, axis=0))
        distance = np.linalg.norm(vectors, axis=-1)
        nearest = np.argmin(distance, axis=1)
        rows = np.arange(len(points))
        unit, norm = _unit(vectors[rows, nearest], fallback)
        sign = np.where(_inside(points, vertices), -1.0, 1.0)
        columns.append((sign * norm)[:, None])
        gradients.append((sign[:, None] * unit)[:, None, :])
    if len(obstacles.segments):
        vectors = _to_segments(points, obstacles.segments[:, 0], obstacles.segments[:, 1])
        unit, norm = _unit(vectors, fallback)
        columns.append(norm)
        gradients.append(unit)
    if not columns:
        return np.zeros((len(points), 0)), np.zeros((len(points), 0, 2))
    return np.concatenate(columns, axis=1), np.concatenate(gradients, axis=1)


class GridDistance:
    r"""Signed distance field of an occupancy grid: distance [m] to the boundary of the
    occupied cells, negative inside them.

    Parameters
    ----------
    occupied : bool array (rows, cols)
        Row index along y, column along x; cell (i, j) covers
        ``[x0 + j·res, x0 + (j+1)·res) × [y0 + i·res, y0 + (i+1)·res)``.
    resolution : float
        Cell size [m].
    origin : (x0, y0)
        World position [m] of the grid's lower-left corner.

    At a cell centre the value is the Euclidean distance transform (distance between
    centres of a free cell and the nearest occupied one, less half a cell, so a free
    cell next to an occupied one reads 0.5 res); between centres it is bilinear, with the
    gradient of the bilinear patch. Outside the grid the nearest border value holds (the
    gradient's outward component is then zero). Callers wanting a conservative clearance
    subtract ``resolution / √2`` (the largest error at a cell centre is half a diagonal).

    Example
    -------
    >>> grid = np.zeros((10, 10), bool); grid[:, 5:] = True
    >>> d, g = GridDistance(grid, 0.1)([[0.25, 0.5]])
    >>> round(float(d[0]), 6), g[0].round(6).tolist()
    (0.25, [-1.0, 0.0])
    """

    def __init__(self, occupied, resolution: float, origin=(0.0, 0.0)):
        occupied = np.asarray(occupied)
        if occupied.ndim != 2 or occupied.dtype != bool:
            raise ValueError(
                f"occupied must be a 2-D bool array; found {occupied.dtype} {occupied.shape}"
            )
        self.resolution = check_positive("resolution", resolution)
        self.origin = check_vector("origin", origin, 2)
        self.occupied = occupied.copy()
        if not occupied.any():
            self.field = np.full(occupied.shape, np.inf)
        elif occupied.all():
            self.field = np.full(occupied.shape, -np.inf)
        else:
            outside = distance_transform_edt(~occupied) - 0.5
            inside = distance_transform_edt(occupied) - 0.5
            self.field = np.where(occupied, -inside, outside) * self.resolution

    def __call__(self, points) -> tuple[np.ndarray, np.ndarray]:
        """``d`` (P,) [m] and ``grad`` (P, 2) at ``points`` (P, 2) [m]."""
        points = np.asarray(points, float).reshape(-1, 2)
        rows, cols = self.field.shape
        if not np.isfinite(self.field[0, 0]):  # all free (+inf) or all occupied (-inf)
            return np.full(len(points), self.field[0, 0]), np.zeros((len(points), 2))
        # Continuous cell coordinates with centres at integers.
        u = (points[:, 0] - self.origin[0]) / self.resolution - 0.5
        w = (points[:, 1] - self.origin[1]) / self.resolution - 0.5
        inside_x = (u >= 0.0) & (u <= cols - 1)
        inside_y = (w >= 0.0) & (w <= rows - 1)
        u = np.clip(u, 0.0, cols - 1)
        w = np.clip(w, 0.0, rows - 1)
        j = np.minimum(np.floor(u).astype(int), max(cols - 2, 0))
        i = np.minimum(np.floor(w).astype(int), max(rows - 2, 0))
        j1, i1 = np.minimum(j + 1, cols - 1), np.minimum(i + 1, rows - 1)
        fu, fw = u - j, w - i
        f00, f01 = self.field[i, j], self.field[i, j1]
        f10, f11 = self.field[i1, j], self.field[i1, j1]
        d = (1 - fw) * ((1 - fu) * f00 + fu * f01) + fw * ((1 - fu) * f10 + fu * f11)
        gx = ((1 - fw) * (f01 - f00) + fw * (f11 - f10)) / self.resolution
        gy = ((1 - fu) * (f10 - f00) + fu * (f11 - f01)) / self.resolution
        grad = np.column_stack([np.where(inside_x, gx, 0.0), np.where(inside_y, gy, 0.0)])
        return d, grad


def moving_circles(vector) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``(x, y, r, vx, vy)`` of an ``obstacles`` port value -> circles (j, 3) and
    velocities (j, 2) of the rows with ``r > 0`` (``r ≤ 0`` marks an empty slot)."""
    rows = np.asarray(vector, float).reshape(-1, MOVING_SIZE)
    present = rows[:, 2] > 0.0
    return rows[present, :3], rows[present, 3:]


class MovingObstacleSource(LeafSystem):
    r"""Circles moving at constant velocity, each present between its appear and vanish
    times: the ``obstacles`` of a scenario in which obstacles unknown to the planner
    appear, or one crosses the robot's way.

    .. pydrake_system::

        name: MovingObstacleSource
        output_ports:
        - obstacles

    Parameters
    ----------
    circles : (k, 3)
        ``(x, y, r)`` [m] at time 0 (positions extrapolate backwards before it).
    velocities : (k, 2), optional
        ``(vx, vy)`` [m/s]; zeros by default.
    appear, vanish : (k,), optional
        Times [s] between which each circle is present (0 and +inf by default).

    Output ``obstacles`` (k · :data:`MOVING_SIZE`): row ``(x + vx t, y + vy t, r, vx, vy)``
    while present, zeros (an empty slot) otherwise.
    """

    def __init__(self, circles, velocities=None, *, appear=None, vanish=None):
        super().__init__()
        self.circles = as_matrix("circles", circles, (None, 3))
        k = len(self.circles)
        if np.any(self.circles[:, 2] <= 0):
            raise ValueError("circle radii must be > 0")
        self.velocities = (
            np.zeros((k, 2)) if velocities is None else as_matrix("velocities", velocities, (k, 2))
        )
        self.appear = np.zeros(k) if appear is None else np.asarray(appear, float).reshape(k)
        self.vanish = np.full(k, np.inf) if vanish is None else np.asarray(vanish, float).reshape(k)
        if np.any(np.isnan(self.appear)) or np.any(np.isnan(self.vanish)):
            raise ValueError("appear and vanish times must not be NaN")
        if np.any(self.vanish < self.appear):
            raise ValueError("each vanish time must be >= its appear time")
        # Per circle as floats, for _values: (x, y, r, vx, vy, appear, vanish).
        self._floats = tuple(
            zip(
                *self.circles.T.tolist(),
                *self.velocities.T.tolist(),
                self.appear.tolist(),
                self.vanish.tolist(),
                strict=True,
            )
        )
        self.DeclareVectorOutputPort("obstacles", k * MOVING_SIZE, self._calc)

    def _values(self, t: float) -> list:
        """The output at time ``t`` [s], flat: the arithmetic of the rows
        ``(x + vx t, y + vy t, r, vx, vy)`` on floats, zeros when absent."""
        t = float(t)
        values = []
        for x, y, r, vx, vy, appear, vanish in self._floats:
            if appear <= t and t < vanish:
                values += (x + vx * t, y + vy * t, r, vx, vy)
            else:
                values += (0.0, 0.0, 0.0, 0.0, 0.0)
        return values

    def at(self, t: float) -> np.ndarray:
        """The output at time ``t`` [s], (k, 5)."""
        return np.array(self._values(t), float).reshape(len(self.circles), MOVING_SIZE)

    def _calc(self, context, output):
        output.SetFromVector(self._values(context.get_time()))
