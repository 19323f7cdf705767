r"""Occupancy grids, obstacle inflation, A* (4/8-connected) and replanning.

Cell ``(i, j)`` is row ``i`` (y) and column ``j`` (x); its centre is
``origin + ((j + ½)·res, (i + ½)·res)`` [m]. Inflation by the robot radius
plus a margin turns the robot into a point (the Minkowski sum of the course).
A* runs compiled (numba) with the octile heuristic: on a 1000×1000 map it is
measured against scipy's Dijkstra in ``modelfirst bench planners``.

Moves: 4-connected (cost 1) or 8-connected (cost √2 on diagonals). A diagonal
move is allowed only when both orthogonal neighbours are free, so a path never
squeezes between two obstacles that touch at a corner.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy import ndimage

from modelfirst.systems.validation import check_positive, check_vector

SQRT2 = float(np.sqrt(2.0))


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """Boolean occupancy (True = obstacle) with a resolution [m/cell] and an origin [m]."""

    occupied: np.ndarray
    resolution: float = 0.1
    origin: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        occupied = np.asarray(self.occupied)
        if occupied.ndim != 2 or occupied.size == 0:
            raise ValueError(
                f"occupied must be a non-empty 2-D array; found shape {occupied.shape}"
            )
        object.__setattr__(self, "occupied", occupied.astype(bool))
        check_positive("resolution", self.resolution)
        object.__setattr__(self, "origin", tuple(check_vector("origin", self.origin, 2)))

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape

    @classmethod
    def from_image(cls, path, *, resolution: float, threshold: float = 0.5, origin=(0.0, 0.0)):
        """Dark pixels (grey level < ``threshold``) are obstacles; the image's top row is the
        largest y (as a map is drawn)."""
        import matplotlib.image

        image = np.asarray(matplotlib.image.imread(path), float)
        grey = image[..., :3].mean(axis=-1) if image.ndim == 3 else image
        grey = grey / grey.max() if grey.max() > 1.0 else grey
        return cls(np.flipud(grey < threshold), resolution, origin)

    @classmethod
    def from_shapes(cls, size, *, resolution: float, circles=(), polygons=(), origin=(0.0, 0.0)):
        """Rasterise circles ``(x, y, r)`` and polygons (vertex lists) [m] on a grid of
        ``size = (width, height)`` [m]: a cell is occupied when its centre is inside."""
        width, height = check_vector("size", size, 2)
        cols, rows = round(width / resolution), round(height / resolution)
        grid = cls(np.zeros((rows, cols), bool), resolution, origin)
        centres = grid.cell_centres()
        occupied = np.zeros((rows, cols), bool)
        for cx, cy, r in np.asarray(circles, float).reshape(-1, 3):
            # Only the circle's bounding window of cells.
            j0 = max(0, int((cx - r - origin[0]) / resolution) - 1)
            j1 = min(cols, int((cx + r - origin[0]) / resolution) + 2)
            i0 = max(0, int((cy - r - origin[1]) / resolution) - 1)
            i1 = min(rows, int((cy + r - origin[1]) / resolution) + 2)
            window = centres[i0:i1, j0:j1]
            occupied[i0:i1, j0:j1] |= np.hypot(window[..., 0] - cx, window[..., 1] - cy) <= r
        from matplotlib.path import Path

        for polygon in polygons:
            inside = Path(np.asarray(polygon, float)).contains_points(centres.reshape(-1, 2))
            occupied |= inside.reshape(rows, cols)
        return cls(occupied, resolution, origin)

    def cell_centres(self) -> np.ndarray:
        """World coordinates of every cell centre, shape (rows, cols, 2) [m]."""
        rows, cols = self.shape
        jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
        return np.stack(self.cell_to_world(np.stack([ii, jj], axis=-1)), axis=-1)

    def cell_to_world(self, cells):
        """Cell indices ``(..., 2)`` = (i, j) -> (x, y) of the centres [m]."""
        cells = np.asarray(cells, float)
        x = self.origin[0] + (cells[..., 1] + 0.5) * self.resolution
        y = self.origin[1] + (cells[..., 0] + 0.5) * self.resolution
        return x, y

    def world_to_cell(self, point, *, name="point") -> tuple[int, int]:
        """The cell containing a world point; a ``ValueError`` names it when outside the map."""
        x, y = check_vector(name, point, 2)
        j = int(np.floor((x - self.origin[0]) / self.resolution))
        i = int(np.floor((y - self.origin[1]) / self.resolution))
        rows, cols = self.shape
        if not (0 <= i < rows and 0 <= j < cols):
            width, height = cols * self.resolution, rows * self.resolution
            raise ValueError(
                f"{name} ({x:.4g}, {y:.4g}) is outside the map; expected x in "
                f"[{self.origin[0]:.4g}, {self.origin[0] + width:.4g}) and y in "
                f"[{self.origin[1]:.4g}, {self.origin[1] + height:.4g})"
            )
        return i, j

    def inflate(self, radius: float) -> OccupancyGrid:
        """Disk dilation: every cell whose centre is within ``radius`` [m] of an occupied
        cell's centre becomes occupied (exact Euclidean distance transform)."""
        check_positive("radius", radius, allow_zero=True)
        if not self.occupied.any():
            return self
        distance = ndimage.distance_transform_edt(~self.occupied) * self.resolution
        return OccupancyGrid(
            distance <= radius + 1e-9 * self.resolution, self.resolution, self.origin
        )


@dataclass(frozen=True, eq=False)
class GridPath:
    """A* result. ``success`` False means "no path" (``reason`` says why), not an error."""

    success: bool
    cells: np.ndarray  # (k, 2) cell indices (i, j), start first
    cost: float  # [m]
    expansions: int
    reason: str = ""
    points: np.ndarray = field(default=None)  # (k, 2) world coordinates of the cells [m]


@njit(cache=True)
def _sift_up(hkey, hnode, pos, i, key, node):
    while i > 0:
        parent = (i - 1) >> 1
        if hkey[parent] <= key:
            break
        hkey[i] = hkey[parent]
        hnode[i] = hnode[parent]
        pos[hnode[i]] = i
        i = parent
    hkey[i] = key
    hnode[i] = node
    pos[node] = i


@njit(cache=True)
def _sift_down(hkey, hnode, pos, size, key, node):
    i = 0
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        if child + 1 < size and hkey[child + 1] < hkey[child]:
            child += 1
        if hkey[child] >= key:
            break
        hkey[i] = hkey[child]
        hnode[i] = hnode[child]
        pos[hnode[i]] = i
        i = child
    hkey[i] = key
    hnode[i] = node
    pos[node] = i


@njit(cache=True)
def _astar(free, start, goal, diagonal):
    """Compiled A* on a grid padded with one ring of obstacles (no bounds checks),
    with an indexed binary heap holding (key, cell) pairs (decrease-key: each
    cell is queued at most once).

    ``free`` is the padded grid; ``start`` and ``goal`` are padded flat indices.
    Returns (parent, g, expansions); parent == −1 means not reached.
    """
    width = free.shape[1]
    flat = free.ravel()
    n = flat.size
    g = np.full(n, np.inf)
    parent = np.full(n, -1, np.int32)
    pos = np.full(n, -1, np.int32)  # heap index; −2 once expanded
    hkey = np.empty(n)
    hnode = np.empty(n, np.int32)
    gi, gj = goal // width, goal % width
    offsets = np.array([-width, width, -1, 1, -width - 1, -width + 1, width - 1, width + 1])
    side_a = np.array([0, 0, 0, 0, -1, 1, -1, 1])  # diagonal: the two orthogonal cells
    side_b = np.array([0, 0, 0, 0, -width, -width, width, width])
    moves = 8 if diagonal else 4
    g[start] = 0.0
    parent[start] = start
    hkey[0] = 0.0
    hnode[0] = start
    pos[start] = 0
    size = 1
    expansions = 0
    while size > 0:
        node = hnode[0]
        size -= 1
        pos[node] = -2
        if size > 0:
            _sift_down(hkey, hnode, pos, size, hkey[size], hnode[size])
        expansions += 1
        if node == goal:
            break
        g_node = g[node]
        for m in range(moves):
            nxt = node + offsets[m]
            if not flat[nxt] or pos[nxt] == -2:
                continue
            if m >= 4:
                if not (flat[node + side_a[m]] and flat[node + side_b[m]]):
                    continue  # no corner cutting
                cost = g_node + 1.4142135623730951
            else:
                cost = g_node + 1.0
            if cost < g[nxt]:
                g[nxt] = cost
                parent[nxt] = node
                dx = abs(nxt % width - gj)
                dy = abs(nxt // width - gi)
                if diagonal:
                    h = dx + dy + (1.4142135623730951 - 2.0) * min(dx, dy)
                else:
                    h = dx + dy
                # Ties on f go to the deeper node (fewer expansions).
                key = (cost + h) * (1.0 + 1e-9) - cost * 1e-9
                if pos[nxt] < 0:
                    size += 1
                    _sift_up(hkey, hnode, pos, size - 1, key, nxt)
                else:
                    _sift_up(hkey, hnode, pos, pos[nxt], key, nxt)
    return parent, g, expansions


def astar(grid: OccupancyGrid, start, goal, *, connectivity: int = 8) -> GridPath:
    """Optimal grid path between two world points [m] on ``grid`` (already inflated).

    Raises ``ValueError`` naming the start or the goal when it lies outside the
    map or in an obstacle; an unreachable goal gives ``success=False``.
    Cost in metres (cells × resolution, √2 per diagonal).
    """
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8; found {connectivity}")
    s = grid.world_to_cell(start, name="start")
    t = grid.world_to_cell(goal, name="goal")
    for name, (i, j), (x, y) in (("start", s, start), ("goal", t, goal)):
        if grid.occupied[i, j]:
            raise ValueError(f"{name} ({x:.4g}, {y:.4g}) is in collision (cell {i}, {j})")
    return astar_cells(grid, s, t, connectivity=connectivity)


def astar_cells(grid: OccupancyGrid, start, goal, *, connectivity: int = 8) -> GridPath:
    """A* between two free cells (i, j)."""
    width = grid.shape[1] + 2
    free = np.zeros((grid.shape[0] + 2, width), bool)
    free[1:-1, 1:-1] = ~grid.occupied
    s = (start[0] + 1) * width + start[1] + 1
    t = (goal[0] + 1) * width + goal[1] + 1
    parent, g, expansions = _astar(free, s, t, connectivity == 8)
    if parent[t] < 0:
        return GridPath(False, np.zeros((0, 2), int), np.inf, int(expansions), "goal unreachable")
    nodes = [t]
    while nodes[-1] != s:
        nodes.append(int(parent[nodes[-1]]))
    padded = np.array(nodes[::-1])
    cells = np.column_stack([padded // width - 1, padded % width - 1])
    x, y = grid.cell_to_world(cells)
    return GridPath(
        True, cells, float(g[t]) * grid.resolution, int(expansions), "", np.column_stack([x, y])
    )


def _support(cells) -> set:
    """Cells a path needs free: its own, and both orthogonal neighbours of each diagonal step."""
    support = {tuple(c) for c in cells}
    for (i0, j0), (i1, j1) in itertools.pairwise(cells):
        if i0 != i1 and j0 != j1:
            support |= {(i0, j1), (i1, j0)}
    return support


class GridReplanner:
    """Keeps a plan and updates it when cells change (incremental).

    New obstacles off the cells the current path needs (its cells and the
    corners of its diagonal steps) cannot make it suboptimal (costs only
    grow), so the plan is kept; any freed cell, or a blocked
    cell on the path, triggers a new search. The result always equals a
    fresh A* on the updated map (the tests check it).
    """

    def __init__(self, grid: OccupancyGrid, start, goal, *, connectivity: int = 8):
        self.grid = grid
        self.connectivity = connectivity
        self.start = grid.world_to_cell(start, name="start")
        self.goal = grid.world_to_cell(goal, name="goal")
        self.path = astar(grid, start, goal, connectivity=connectivity)
        self.searches = 1

    def update(self, cells, occupied, *, start=None) -> GridPath:
        """Set ``cells`` ((k, 2) indices) to ``occupied`` (bool or (k,) bools); replan if needed.

        ``start`` (x, y) [m], optional: plan from there from now on (a robot on its way);
        a start in another cell always searches again."""
        moved = False
        if start is not None:
            cell = self.grid.world_to_cell(start, name="start")
            moved, self.start = cell != self.start, cell
        cells = np.asarray(cells, int).reshape(-1, 2)
        values = np.broadcast_to(np.asarray(occupied, bool), (len(cells),))
        grid = self.grid.occupied.copy()
        before = grid[cells[:, 0], cells[:, 1]].copy()
        grid[cells[:, 0], cells[:, 1]] = values
        self.grid = OccupancyGrid(grid, self.grid.resolution, self.grid.origin)
        freed = np.any(before & ~values)
        on_path = False
        if self.path.success:
            support = _support(self.path.cells)
            on_path = any(tuple(c) in support for c, v in zip(cells, values, strict=True) if v)
        if moved or freed or on_path or not self.path.success:
            if grid[self.start] or grid[self.goal]:
                blocked = "start" if grid[self.start] else "goal"
                self.path = GridPath(
                    False, np.zeros((0, 2), int), np.inf, 0, f"{blocked} now in collision"
                )
            else:
                self.path = astar_cells(
                    self.grid, self.start, self.goal, connectivity=self.connectivity
                )
                self.searches += 1
        return self.path
