r"""From a grid path to a trajectory a robot can follow.

1. :func:`string_pull` drops waypoints while the straight segment stays free
   on the inflated grid (the course's "suppression des points intermédiaires").
2. :func:`fillet` rounds each corner with a circular arc tangent to both
   segments, shrinking the radius until the arc is free (down to zero: a turn
   on the spot). The result is a sequence of lines and arcs with exact
   curvature.
3. :func:`feasibility` checks it against a unicycle (v ≤ v_max,
   |ω| = v·κ ≤ ω_max, turning on the spot at reduced speed) and a car
   (R ≥ R_min).
4. :func:`time_parameterize` gives the fastest speed profile under
   v ≤ min(v_max, ω_max/|κ|) and |a| ≤ a_max (forward–backward pass; on a
   straight line it is the trapezoidal profile) and a Drake
   ``PiecewisePolynomial`` of (x, y, θ).

Free-space checks are exact for segments (every cell the segment crosses) and
use chords within resolution/1000 of the arc for arcs.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from modelfirst.planners.grid import OccupancyGrid
from modelfirst.systems.validation import check_positive


def points_free(grid: OccupancyGrid, points) -> bool:
    """True when every point (k, 2) [m] lies in a free cell inside the map."""
    pts = np.asarray(points, float).reshape(-1, 2)
    j = np.floor((pts[:, 0] - grid.origin[0]) / grid.resolution).astype(int)
    i = np.floor((pts[:, 1] - grid.origin[1]) / grid.resolution).astype(int)
    rows, cols = grid.shape
    inside = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
    return bool(inside.all() and not grid.occupied[i, j].any())


def segment_cells(grid: OccupancyGrid, a, b) -> np.ndarray:
    """Every cell (i, j) the segment a→b [m] passes through (Amanatides–Woo traversal)."""
    res, (ox, oy) = grid.resolution, grid.origin
    a = (np.asarray(a, float) - (ox, oy)) / res
    b = (np.asarray(b, float) - (ox, oy)) / res
    cell = np.floor(a).astype(int)
    last = np.floor(b).astype(int)
    d = b - a
    step = np.sign(d).astype(int)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_delta = np.where(d != 0, np.abs(1.0 / d), np.inf)
        boundary = np.where(step > 0, cell + 1 - a, a - cell)
        t_max = np.where(d != 0, boundary * t_delta, np.inf)
    cells = [cell.copy()]
    for _ in range(int(np.abs(last - cell).sum())):
        axis = int(np.argmin(t_max))
        cell[axis] += step[axis]
        t_max[axis] += t_delta[axis]
        cells.append(cell.copy())
    return np.array(cells)[:, ::-1]  # (x, y) index order -> (i, j)


def cells_free(grid: OccupancyGrid, cells) -> bool:
    cells = np.asarray(cells, int).reshape(-1, 2)
    rows, cols = grid.shape
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < rows) & (cells[:, 1] >= 0) & (cells[:, 1] < cols)
    return bool(inside.all() and not grid.occupied[cells[:, 0], cells[:, 1]].any())


def segment_free(grid: OccupancyGrid, a, b) -> bool:
    """Exact: no cell crossed by the segment is occupied or off the map."""
    return cells_free(grid, segment_cells(grid, a, b))


def polyline_free(grid: OccupancyGrid, points) -> bool:
    pts = np.asarray(points, float)
    return all(segment_free(grid, p, q) for p, q in itertools.pairwise(pts))


def string_pull(grid: OccupancyGrid, points) -> np.ndarray:
    """Greedy shortcut: from each kept waypoint, jump to the farthest visible one."""
    pts = np.asarray(points, float)
    if len(pts) <= 2:
        return pts.copy()
    kept, i = [pts[0]], 0
    while i < len(pts) - 1:
        j = len(pts) - 1
        while j > i + 1 and not segment_free(grid, pts[i], pts[j]):
            j -= 1
        kept.append(pts[j])
        i = j
    return np.array(kept)


@dataclass(frozen=True)
class Piece:
    """A line (curvature 0) or an arc: start point, start heading, length [m], curvature [1/m]."""

    start: np.ndarray
    heading: float
    length: float
    curvature: float

    def chords(self, resolution: float) -> np.ndarray:
        """Points whose chords stay within resolution/1000 (the sagitta) of an arc."""
        if self.curvature == 0.0:
            points, _, _ = self.sample(np.array([0.0, self.length]))
            return points
        r = 1.0 / abs(self.curvature)
        step = 2.0 * np.sqrt(2.0 * r * resolution / 1000.0)  # chord for a given sagitta
        points, _, _ = self.sample(
            np.linspace(0.0, self.length, int(np.ceil(self.length / step)) + 2)
        )
        return points

    def sample(self, s):
        """Points, headings and curvature at arc lengths ``s`` (array) along the piece."""
        s = np.asarray(s, float)
        theta = self.heading + self.curvature * s
        if self.curvature == 0.0:
            x = self.start[0] + s * np.cos(self.heading)
            y = self.start[1] + s * np.sin(self.heading)
        else:
            r = 1.0 / self.curvature
            x = self.start[0] + r * (np.sin(theta) - np.sin(self.heading))
            y = self.start[1] - r * (np.cos(theta) - np.cos(self.heading))
        return np.column_stack([x, y]), theta, np.full_like(s, self.curvature)


@dataclass(frozen=True)
class SmoothPath:
    """Lines and arcs; ``turns_in_place`` lists (index, angle) of zero-radius corners."""

    pieces: tuple[Piece, ...]
    turns_in_place: tuple[tuple[int, float], ...]

    @property
    def length(self) -> float:
        return float(sum(p.length for p in self.pieces))

    def sample(self, step: float):
        """(points (k,2), heading (k,), curvature (k,), s (k,)) every ``step`` [m] or less."""
        out_p, out_t, out_k, out_s, offset = [], [], [], [], 0.0
        for piece in self.pieces:
            count = max(2, int(np.ceil(piece.length / step)) + 1)
            s = np.linspace(0.0, piece.length, count)
            p, t, k = piece.sample(s)
            out_p.append(p)
            out_t.append(t)
            out_k.append(k)
            out_s.append(offset + s)
            offset += piece.length
        return (
            np.vstack(out_p),
            np.concatenate(out_t),
            np.concatenate(out_k),
            np.concatenate(out_s),
        )

    @property
    def min_radius(self) -> float:
        curvatures = [abs(p.curvature) for p in self.pieces if p.curvature != 0.0]
        radius = 1.0 / max(curvatures) if curvatures else np.inf
        return 0.0 if self.turns_in_place else radius


def _corner(a, b, c, radius):
    """Tangent points, arc and turn angle for the corner at b (radius may be 0)."""
    u, w = (b - a) / np.linalg.norm(b - a), (c - b) / np.linalg.norm(c - b)
    turn = float(np.arctan2(u[0] * w[1] - u[1] * w[0], u @ w))
    tangent = radius * np.tan(abs(turn) / 2.0)
    return b - tangent * u, b + tangent * w, turn, tangent


def fillet(grid: OccupancyGrid, waypoints, radius: float, *, attempts: int = 12) -> SmoothPath:
    """Round every corner with an arc of at most ``radius`` [m] that stays free.

    The radius of a corner is capped so its tangent points stay within half of
    each adjacent segment, then halved until the sampled arc is free (after
    ``attempts`` halvings the corner becomes a turn on the spot).
    """
    check_positive("radius", radius, allow_zero=True)
    pts = np.asarray(waypoints, float)
    if len(pts) < 2:
        raise ValueError(f"a path needs at least 2 waypoints; found {len(pts)}")
    pieces, turns, cursor = [], [], pts[0]
    for k in range(1, len(pts)):
        b = pts[k]
        heading = float(np.arctan2(*(b - pts[k - 1])[::-1]))
        if k == len(pts) - 1:
            pieces.append(Piece(cursor, heading, float(np.linalg.norm(b - cursor)), 0.0))
            break
        a, c = pts[k - 1], pts[k + 1]
        _, _, turn, _ = _corner(a, b, c, 1.0)
        half = 0.5 * min(np.linalg.norm(b - a), np.linalg.norm(c - b))
        r = min(radius, half / np.tan(abs(turn) / 2.0)) if abs(turn) > 1e-12 else 0.0
        for _ in range(attempts):
            if r <= 0.0:
                break
            t_in, t_out, _, _ = _corner(a, b, c, r)
            arc = Piece(t_in, heading, r * abs(turn), np.sign(turn) / r)
            if polyline_free(grid, arc.chords(grid.resolution)):
                break
            r *= 0.5
        else:
            r = 0.0
        if r > 0.0:
            t_in, t_out, _, _ = _corner(a, b, c, r)
            pieces.append(Piece(cursor, heading, float(np.linalg.norm(t_in - cursor)), 0.0))
            pieces.append(Piece(t_in, heading, r * abs(turn), np.sign(turn) / r))
            cursor = t_out
        else:
            pieces.append(Piece(cursor, heading, float(np.linalg.norm(b - cursor)), 0.0))
            if abs(turn) > 1e-12:
                turns.append((len(pieces), turn))
            cursor = b
    return SmoothPath(tuple(pieces), tuple(turns))


@dataclass(frozen=True)
class Feasibility:
    min_radius_m: float
    max_curvature: float
    unicycle_feasible: bool  # always, with v ≤ ω_max·R on arcs and turns on the spot
    unicycle_arc_speed_limit_m_s: float  # the slowest arc speed ω_max·R_min
    car_feasible: bool  # R ≥ R_min everywhere (no turn on the spot)


def feasibility(
    path: SmoothPath, *, v_max: float, omega_max: float, car_min_radius: float
) -> Feasibility:
    """Check the path against a unicycle's (v_max, ω_max) and a car's minimum radius."""
    check_positive("v_max", v_max)
    check_positive("omega_max", omega_max)
    radius = path.min_radius
    curvature = np.inf if radius == 0.0 else (0.0 if radius == np.inf else 1.0 / radius)
    return Feasibility(
        min_radius_m=radius,
        max_curvature=curvature,
        unicycle_feasible=True,
        unicycle_arc_speed_limit_m_s=min(v_max, omega_max * radius) if radius > 0 else 0.0,
        car_feasible=bool(radius >= car_min_radius),
    )


@dataclass(frozen=True)
class TimedPath:
    trajectory: PiecewisePolynomial  # (x, y, θ) [m, m, rad] vs time [s]
    duration: float
    times: np.ndarray
    speeds: np.ndarray


def time_parameterize(
    path: SmoothPath, *, v_max: float, a_max: float, omega_max: float, step: float = 0.01
) -> TimedPath:
    r"""Fastest rest-to-rest timing with :math:`v \le \min(v_{max}, \omega_{max}/|\kappa|)`
    and :math:`|\dot v| \le a_{max}`; the robot stops at each turn on the spot and rotates
    at ω_max. On a straight line this is the trapezoidal (or triangular) profile.
    The (x, y, θ) trajectory is piecewise linear between samples ``step`` [m] apart."""
    for name, value in (("v_max", v_max), ("a_max", a_max), ("omega_max", omega_max)):
        check_positive(name, value)
    points, heading, curvature, s = path.sample(step)
    heading = np.unwrap(heading)
    ds = np.diff(s)
    turn = np.where(ds < 1e-12, np.diff(heading), 0.0)  # a heading jump at a junction
    spin = np.abs(turn) > 1e-9
    with np.errstate(divide="ignore"):
        v = np.minimum(v_max, omega_max / np.abs(curvature))
    v[np.flatnonzero(spin)] = v[np.flatnonzero(spin) + 1] = 0.0
    v[0] = v[-1] = 0.0
    for k in range(1, len(v)):  # forward pass: acceleration limit
        v[k] = min(v[k], np.sqrt(v[k - 1] ** 2 + 2 * a_max * ds[k - 1]))
    for k in range(len(v) - 2, -1, -1):  # backward pass: deceleration limit
        v[k] = min(v[k], np.sqrt(v[k + 1] ** 2 + 2 * a_max * ds[k]))
    with np.errstate(divide="ignore", invalid="ignore"):
        dt = np.where(ds > 1e-12, 2.0 * ds / (v[:-1] + v[1:]), np.abs(turn) / omega_max)
    times = np.concatenate([[0.0], np.cumsum(dt)])
    keep = np.concatenate([[True], dt > 1e-12])  # drop duplicate junction samples
    knots = np.column_stack([points, heading])[keep]
    trajectory = PiecewisePolynomial.FirstOrderHold(times[keep], knots.T)
    return TimedPath(trajectory, float(times[-1]), times[keep], v[keep])
