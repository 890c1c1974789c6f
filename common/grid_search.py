"""Grid search on a 2D occupancy grid: traversable cells, A*, one-to-all travel costs, paths.

The planner (paper §5.2: "if the candidate viewpoint is unreachable, the corresponding traveling
cost will be infinite") and the baselines need travel costs through known space only: a disc
robot may stand on a cell when the cell is known free and no obstacle cell (the undilated layer
of :class:`common.messages.OccupancyGrid`) lies within the robot radius of its centre. Moves are
8-connected with costs 1 and sqrt(2) cells; a diagonal move needs both cells it cuts past to be
traversable, so a path never squeezes between two blocked cells.

- :func:`astar` answers one start-goal query (octile heuristic, exact on this graph);
- :func:`cost_field` answers one start to every cell at once (Dijkstra in scipy's C code), which is
  what ranking many candidate views needs; both give the same costs;
- :func:`simplify_path` replaces a cell path by the fewest straight legs that stay on traversable
  cells (exact segment-cell traversal), which is what the base drives.

Grid convention (docs/conventions.md): row = y, column = x, cell (i, j) spans
``origin + [j, j + 1] x [i, i + 1] * resolution``; cell indices are ``(row, column)``.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph

SQRT2 = math.sqrt(2.0)
_MOVES = ((0, 1, 1.0), (1, 0, 1.0), (0, -1, 1.0), (-1, 0, 1.0),
          (1, 1, SQRT2), (1, -1, SQRT2), (-1, 1, SQRT2), (-1, -1, SQRT2))
"""(row step, column step, cost in cells) of the 8 moves."""


def _check_grid(grid: np.ndarray, name: str) -> np.ndarray:
    grid = np.asarray(grid)
    if grid.ndim != 2 or grid.size == 0:
        raise ValueError(f"{name}: expected a non-empty (H, W) grid, got {grid.shape}")
    return grid


def inflate_obstacles(obstacles: np.ndarray, resolution: float, radius_m: float) -> np.ndarray:
    """Cells (H, W) bool whose centre lies within ``radius_m`` of an obstacle cell's centre.

    ``obstacles``: (H, W), non-zero where an obstacle was seen (undilated); ``resolution``: cell
    side (m). Uses the Euclidean distance transform, so the inflation is a true disc.
    """
    obstacles = _check_grid(obstacles, "obstacles") != 0
    if resolution <= 0 or radius_m < 0:
        raise ValueError(f"expected resolution > 0 and radius >= 0, got {resolution}, {radius_m}")
    if not obstacles.any():
        return np.zeros_like(obstacles)
    distance_m = ndimage.distance_transform_edt(~obstacles) * resolution
    return distance_m <= radius_m + 1e-9


def traversable_cells(known_free: np.ndarray, obstacles: np.ndarray, resolution: float,
                      radius_m: float) -> np.ndarray:
    """Cells (H, W) bool where a disc robot of ``radius_m`` may stand: known free and clear of
    every obstacle cell by more than the radius."""
    known_free = _check_grid(known_free, "known_free").astype(bool)
    if np.shape(obstacles) != known_free.shape:
        raise ValueError(f"obstacles: expected {known_free.shape}, got {np.shape(obstacles)}")
    return known_free & ~inflate_obstacles(obstacles, resolution, radius_m)


def octile_distance(a: tuple[int, int], b: tuple[int, int]) -> float:
    """Length in cells of the shortest 8-connected move sequence between two cells on an open grid."""
    dr, dc = abs(a[0] - b[0]), abs(a[1] - b[1])
    return float(max(dr, dc) + (SQRT2 - 1) * min(dr, dc))


def astar(traversable: np.ndarray, start: tuple[int, int], goal: tuple[int, int]
          ) -> tuple[list[tuple[int, int]] | None, float]:
    """Shortest 8-connected cell path from ``start`` to ``goal`` over ``traversable`` (H, W) bool.

    Returns ``(cells, cost)`` with cost in cells, or ``(None, inf)`` when the goal cannot be
    reached (or either end is not traversable).
    """
    traversable = _check_grid(traversable, "traversable").astype(bool)
    height, width = traversable.shape
    for name, cell in (("start", start), ("goal", goal)):
        if not (0 <= cell[0] < height and 0 <= cell[1] < width):
            raise ValueError(f"{name}: expected a cell inside {traversable.shape}, got {cell}")
    if not (traversable[start] and traversable[goal]):
        return None, math.inf
    padded_width = width + 2
    free = np.pad(traversable, 1).ravel().tolist()  # a blocked border: no bounds checks below
    start_index = (start[0] + 1) * padded_width + start[1] + 1
    goal_index = (goal[0] + 1) * padded_width + goal[1] + 1
    goal_row, goal_col = goal[0] + 1, goal[1] + 1
    moves = [(dr * padded_width + dc, dr * padded_width, dc, cost) for dr, dc, cost in _MOVES]
    cost_so_far = {start_index: 0.0}
    parent = {start_index: -1}
    frontier = [(0.0, 0.0, start_index)]
    closed = set()
    while frontier:
        _, cost, index = heapq.heappop(frontier)
        if index == goal_index:
            break
        if index in closed:
            continue
        closed.add(index)
        for step, row_step, col_step, move_cost in moves:
            neighbour = index + step
            if not free[neighbour] or neighbour in closed:
                continue
            if row_step and col_step and not (free[index + row_step] and free[index + col_step]):
                continue
            new_cost = cost + move_cost
            if new_cost < cost_so_far.get(neighbour, math.inf):
                cost_so_far[neighbour] = new_cost
                parent[neighbour] = index
                row, col = divmod(neighbour, padded_width)
                dr, dc = abs(row - goal_row), abs(col - goal_col)
                heuristic = max(dr, dc) + (SQRT2 - 1) * min(dr, dc)
                heapq.heappush(frontier, (new_cost + heuristic, new_cost, neighbour))
    if goal_index not in parent:
        return None, math.inf
    cells = []
    index = goal_index
    while index != -1:
        row, col = divmod(index, padded_width)
        cells.append((row - 1, col - 1))
        index = parent[index]
    return cells[::-1], cost_so_far[goal_index]


def _move_graph(traversable: np.ndarray) -> sparse.csr_matrix:
    """The undirected move graph of the traversable cells (nodes = flat cell indices)."""
    height, width = traversable.shape
    index = np.arange(height * width).reshape(height, width)
    rows, cols, weights = [], [], []
    for dr, dc, cost in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, SQRT2), (1, -1, SQRT2)):
        r0, r1 = slice(0, height - dr), slice(dr, height)
        c0, c1 = (slice(0, width - dc), slice(dc, width)) if dc >= 0 else (slice(-dc, width), slice(0, width + dc))
        ok = traversable[r0, c0] & traversable[r1, c1]
        if dr and dc:  # both cells the diagonal cuts past
            ok &= traversable[r1, c0] & traversable[r0, c1]
        rows.append(index[r0, c0][ok])
        cols.append(index[r1, c1][ok])
        weights.append(np.full(int(ok.sum()), cost))
    size = height * width
    return sparse.csr_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(size, size))


def cost_field(traversable: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """Travel cost (H, W) in cells from ``start`` to every cell (inf where unreachable).

    Same graph and costs as :func:`astar`; an untraversable start reaches nothing.
    """
    traversable = _check_grid(traversable, "traversable").astype(bool)
    height, width = traversable.shape
    if not (0 <= start[0] < height and 0 <= start[1] < width):
        raise ValueError(f"start: expected a cell inside {traversable.shape}, got {start}")
    costs = np.full((height, width), np.inf)
    if not traversable[start]:
        return costs
    distances = csgraph.dijkstra(_move_graph(traversable), directed=False,
                                 indices=start[0] * width + start[1])
    costs = distances.reshape(height, width)
    costs[~traversable] = np.inf
    return costs


def nearest_traversable(traversable: np.ndarray, cell: tuple[int, int], max_cells: float
                        ) -> tuple[int, int] | None:
    """The traversable cell nearest ``cell`` (Euclidean, in cells) within ``max_cells``, or None."""
    traversable = _check_grid(traversable, "traversable").astype(bool)
    if not traversable.any():
        return None
    if traversable[cell]:
        return cell
    distance, (rows, cols) = ndimage.distance_transform_edt(~traversable, return_indices=True)
    if distance[cell] > max_cells:
        return None
    return int(rows[cell]), int(cols[cell])


def segment_cells(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Every cell (K, 2) (row, column) the segment between cell-coordinate points ``a`` and ``b``
    (each (2,) as (row, column), cell centres at integers) passes through, in order."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != (2,) or b.shape != (2,):
        raise ValueError(f"expected two (2,) points, got {a.shape} and {b.shape}")
    delta = b - a
    crossings = [np.array([0.0, 1.0])]
    for axis in range(2):
        if abs(delta[axis]) > 1e-12:
            low, high = sorted((a[axis], b[axis]))
            lines = np.arange(math.floor(low - 0.5) + 0.5, high, 1.0)
            crossings.append((lines[lines > low] - a[axis]) / delta[axis])
    ts = np.unique(np.clip(np.concatenate(crossings), 0.0, 1.0))
    middles = (ts[:-1] + ts[1:]) / 2 if len(ts) > 1 else np.array([0.0])
    cells = np.floor(a + middles[:, None] * delta + 0.5).astype(np.int64)
    keep = np.ones(len(cells), dtype=bool)
    keep[1:] = np.any(cells[1:] != cells[:-1], axis=1)
    return cells[keep]


def line_of_sight(traversable: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> bool:
    """True when every cell the straight segment between cell centres ``a`` and ``b`` crosses is traversable."""
    cells = segment_cells(np.asarray(a), np.asarray(b))
    height, width = traversable.shape
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < height) & (cells[:, 1] >= 0) & (cells[:, 1] < width)
    return bool(inside.all() and traversable[cells[:, 0], cells[:, 1]].all())


def simplify_path(traversable: np.ndarray, cells: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Few cells of ``cells`` (kept in order, ends included) joined by straight legs that stay on
    traversable cells.

    From each kept cell, the farthest later cell in line of sight is found by doubling then
    bisection (O(log N) checks per leg); every leg is checked, so the result is always valid even
    where line of sight along the path is not monotone.
    """
    if len(cells) <= 2:
        return list(cells)
    kept = [cells[0]]
    anchor, last = 0, len(cells) - 1
    while anchor < last:
        seen, step = anchor + 1, 1
        while seen + step <= last and line_of_sight(traversable, cells[anchor], cells[seen + step]):
            seen += step
            step *= 2
        blocked = min(seen + step, last + 1)
        while blocked - seen > 1:
            middle = (seen + blocked) // 2
            if line_of_sight(traversable, cells[anchor], cells[middle]):
                seen = middle
            else:
                blocked = middle
        kept.append(cells[seen])
        anchor = seen
    return kept


@dataclass(frozen=True)
class GridFrame:
    """Where a grid lies in the world: the corner of cell (0, 0) and the cell side."""

    origin: np.ndarray
    """World x, y (m) of the corner of cell (0, 0)."""
    resolution: float
    """Cell side (m)."""
    shape: tuple[int, int]
    """(rows, columns)."""

    def to_cell(self, xy: np.ndarray) -> np.ndarray:
        """Cells (..., 2) (row, column) holding world points (..., 2); may lie outside the grid."""
        xy = np.asarray(xy, dtype=np.float64)
        if xy.shape[-1:] != (2,):
            raise ValueError(f"xy: expected (..., 2), got {xy.shape}")
        column_row = np.floor((xy - self.origin) / self.resolution).astype(np.int64)
        return column_row[..., ::-1]

    def to_world(self, cells: np.ndarray) -> np.ndarray:
        """World x, y (..., 2) of the centres of cells (..., 2) (row, column)."""
        cells = np.asarray(cells, dtype=np.float64)
        if cells.shape[-1:] != (2,):
            raise ValueError(f"cells: expected (..., 2), got {cells.shape}")
        return self.origin + (cells[..., ::-1] + 0.5) * self.resolution

    def contains(self, cells: np.ndarray) -> np.ndarray:
        """Mask (...,) of the cells (..., 2) inside the grid."""
        cells = np.asarray(cells)
        return ((cells[..., 0] >= 0) & (cells[..., 0] < self.shape[0])
                & (cells[..., 1] >= 0) & (cells[..., 1] < self.shape[1]))


@dataclass(frozen=True)
class GridPath:
    """A planned drive: waypoints from the start to the goal and its length."""

    waypoints: np.ndarray
    """(N, 2) world x, y (m), the start first; empty when unreachable."""
    length_m: float
    """Length of the polyline (m); inf when unreachable."""

    @property
    def reachable(self) -> bool:
        return math.isfinite(self.length_m)


UNREACHABLE = GridPath(np.zeros((0, 2)), math.inf)


def plan_path(traversable: np.ndarray, frame: GridFrame, start_xy: np.ndarray, goal_xy: np.ndarray,
              snap_m: float = 0.5) -> GridPath:
    """A* from world point ``start_xy`` to ``goal_xy`` (each (2,), m), simplified to straight legs.

    A start off the traversable cells (the robot's own footprint is often unseen) is joined to
    the nearest traversable cell within ``snap_m``; the goal must be traversable. The waypoints
    begin at ``start_xy`` and end at ``goal_xy``.
    """
    start_xy, goal_xy = np.asarray(start_xy, dtype=np.float64), np.asarray(goal_xy, dtype=np.float64)
    if start_xy.shape != (2,) or goal_xy.shape != (2,):
        raise ValueError(f"expected (2,) start and goal, got {start_xy.shape} and {goal_xy.shape}")
    if np.shape(traversable) != frame.shape:
        raise ValueError(f"traversable: expected {frame.shape}, got {np.shape(traversable)}")
    start_cell, goal_cell = (tuple(int(v) for v in frame.to_cell(p)) for p in (start_xy, goal_xy))
    if not (frame.contains(np.array(start_cell)) and frame.contains(np.array(goal_cell))):
        return UNREACHABLE
    snapped = nearest_traversable(traversable, start_cell, snap_m / frame.resolution)
    if snapped is None:
        return UNREACHABLE
    cells, _ = astar(traversable, snapped, goal_cell)
    if cells is None:
        return UNREACHABLE
    corners = frame.to_world(np.array(simplify_path(traversable, cells)))
    first = 0 if snapped != start_cell else 1  # keep the snapped cell as the first leg's end
    waypoints = np.vstack([start_xy, corners[first:-1], goal_xy])
    length = float(np.linalg.norm(np.diff(waypoints, axis=0), axis=1).sum())
    return GridPath(waypoints, length)
