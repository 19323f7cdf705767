"""Test oracles written independently of the package (DESIGN.md: oracles live in tests/)."""

import heapq
import math


def grid_distance(free, start, goal, *, diagonal: bool) -> float:
    """Shortest path length in cells on a boolean grid by textbook Dijkstra: unit moves
    along the axes, √2 diagonals only when both side cells are free (no corner cutting);
    ``inf`` when the goal cannot be reached."""
    rows, cols = free.shape
    moves = [(0, 1), (1, 0), (0, -1), (-1, 0)]
    if diagonal:
        moves += [(1, 1), (1, -1), (-1, 1), (-1, -1)]
    best = {start: 0.0}
    queue = [(0.0, start)]
    while queue:
        d, (i, j) = heapq.heappop(queue)
        if (i, j) == goal:
            return d
        if d > best[(i, j)]:
            continue
        for di, dj in moves:
            a, b = i + di, j + dj
            if not (0 <= a < rows and 0 <= b < cols and free[a, b]):
                continue
            if di and dj and not (free[i, b] and free[a, j]):
                continue
            step = d + (math.sqrt(2.0) if di and dj else 1.0)
            if step < best.get((a, b), math.inf):
                best[(a, b)] = step
                heapq.heappush(queue, (step, (a, b)))
    return math.inf
