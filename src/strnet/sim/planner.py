"""Expert planning on the scene's 2-D free space.

An occupancy grid marks cells whose centre lies inside a room and at least `robot radius + clearance`
from every wall and footprint (the exact clearance of `CollisionWorld`, so inflation is by distance, not
by a pixel kernel). Dijkstra from the goal over the 8-connected free cells, with a cost that grows near
obstacles so paths keep to the middle of corridors, gives a cost-to-go field: the path from any cell
follows the predecessor tree, so replanning after a disturbance is free. Paths are then shortened by
line-of-sight shortcuts checked against the same clearance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from strnet.sim.collision import CollisionWorld
from strnet.sim.geometry import polyline_length
from strnet.sim.layout import SceneLayout


@dataclass(frozen=True)
class PlannerConfig:
    """Grid resolution (m), extra clearance beyond the robot radius (m), and the near-obstacle cost."""

    resolution: float = 0.1
    clearance: float = 0.15
    soft_clearance: float = 0.8
    soft_weight: float = 2.0

    def __post_init__(self) -> None:
        if not 0.01 <= self.resolution <= 1.0:
            raise ValueError(f"planner resolution must be in [0.01, 1] m, got {self.resolution}")
        if self.clearance < 0 or self.soft_clearance < 0 or self.soft_weight < 0:
            raise ValueError("planner clearance, soft_clearance and soft_weight must be >= 0")


class OccupancyGrid:
    """Free-space grid of one scene for a robot of a given radius."""

    def __init__(self, layout: SceneLayout, world: CollisionWorld, robot_radius: float, config: PlannerConfig = PlannerConfig()):
        self.config = config
        self.world = world
        self.inflation = robot_radius + config.clearance
        x0, y0, x1, y1 = layout.bounds
        r = config.resolution
        self.origin = np.array([x0, y0], dtype=float)
        self.shape = (int(np.ceil((y1 - y0) / r)), int(np.ceil((x1 - x0) / r)))  # rows = y, cols = x
        rows, cols = np.indices(self.shape)
        centres = np.stack([x0 + (cols.ravel() + 0.5) * r, y0 + (rows.ravel() + 0.5) * r], axis=1)
        clearance = world.clearance(centres)
        clearance[~layout.inside(centres)] = 0.0
        self.clearance = clearance.reshape(self.shape)
        self.free = self.clearance >= self.inflation
        excess = np.clip((config.soft_clearance - (self.clearance - self.inflation)) / max(config.soft_clearance, 1e-9), 0, 1)
        self.cost = 1.0 + config.soft_weight * excess

    def to_cell(self, point: np.ndarray) -> tuple[int, int]:
        col, row = np.floor((np.asarray(point, dtype=float) - self.origin) / self.config.resolution).astype(int)
        return int(np.clip(row, 0, self.shape[0] - 1)), int(np.clip(col, 0, self.shape[1] - 1))

    def to_point(self, cell: tuple[int, int]) -> np.ndarray:
        row, col = cell
        return self.origin + (np.array([col, row], dtype=float) + 0.5) * self.config.resolution

    def nearest_free(self, point: np.ndarray, max_radius: float = 1.0) -> tuple[int, int] | None:
        """The free cell nearest to `point` within `max_radius` metres, or None."""
        row, col = self.to_cell(point)
        if self.free[row, col]:
            return row, col
        k = int(np.ceil(max_radius / self.config.resolution))
        r0, r1 = max(row - k, 0), min(row + k + 1, self.shape[0])
        c0, c1 = max(col - k, 0), min(col + k + 1, self.shape[1])
        sub = self.free[r0:r1, c0:c1]
        if not sub.any():
            return None
        rr, cc = np.nonzero(sub)
        d = (rr + r0 - row) ** 2 + (cc + c0 - col) ** 2
        i = int(np.argmin(d))
        return int(rr[i] + r0), int(cc[i] + c0)

    def segment_free(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether the straight segment a->b keeps the planning inflation from every obstacle."""
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        n = max(int(np.ceil(np.linalg.norm(b - a) / (0.5 * self.config.resolution))), 1) + 1
        pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        # Cheap rejection on the grid first; the exact clearance decides only segments that pass it.
        cells = np.floor((pts - self.origin) / self.config.resolution).astype(int)
        rows = np.clip(cells[:, 1], 0, self.shape[0] - 1)
        cols = np.clip(cells[:, 0], 0, self.shape[1] - 1)
        if self.clearance[rows, cols].min() < self.inflation - self.config.resolution:
            return False
        return bool(self.world.clearance(pts).min() >= self.inflation - 1e-6)


class CostToGo:
    """Dijkstra field towards one goal cell: cost per cell and the next cell towards the goal."""

    def __init__(self, grid: OccupancyGrid, goal: np.ndarray):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        self.grid = grid
        cell = grid.nearest_free(goal)
        if cell is None:
            raise ValueError(f"goal {tuple(np.round(goal, 2))} is not within 1 m of free space")
        self.goal_cell = cell
        self.goal = np.asarray(goal, dtype=float)
        rows, cols = grid.shape
        index = np.arange(rows * cols).reshape(grid.shape)
        free, cost = grid.free, grid.cost
        src, dst, weight = [], [], []
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a = (slice(max(-dr, 0), rows - max(dr, 0)), slice(max(-dc, 0), cols - max(dc, 0)))
            b = (slice(a[0].start + dr, a[0].stop + dr), slice(a[1].start + dc, a[1].stop + dc))
            ok = free[a] & free[b]
            step = grid.config.resolution * (np.sqrt(2.0) if dr and dc else 1.0)
            w = step * 0.5 * (cost[a] + cost[b])
            src.append(index[a][ok])
            dst.append(index[b][ok])
            weight.append(w[ok])
        src, dst, weight = np.concatenate(src), np.concatenate(dst), np.concatenate(weight)
        graph = coo_matrix((weight, (src, dst)), shape=(rows * cols, rows * cols)).tocsr()
        goal_index = int(index[cell])
        dist, pred = dijkstra(graph, directed=False, indices=goal_index, return_predecessors=True)
        self.distance = dist.reshape(grid.shape)
        self.predecessor = pred.reshape(grid.shape)

    def distance_from(self, point: np.ndarray) -> float:
        """Path cost from the free cell nearest `point` to the goal; inf when no path leads there."""
        cell = self.grid.nearest_free(point)
        return float("inf") if cell is None else float(self.distance[cell])

    def reachable(self, point: np.ndarray) -> bool:
        return bool(np.isfinite(self.distance_from(point)))

    def grid_path(self, start: np.ndarray) -> np.ndarray:
        """Cell-centre path (N, 2) from the free cell nearest `start` to the goal; raises when unreachable."""
        cell = self.grid.nearest_free(start)
        if cell is None or not np.isfinite(self.distance[cell]):
            raise ValueError(f"no path from {tuple(np.round(start, 2))} to goal {tuple(np.round(self.goal, 2))}")
        cols = self.grid.shape[1]
        flat = cell[0] * cols + cell[1]
        goal_flat = self.goal_cell[0] * cols + self.goal_cell[1]
        cells = [flat]
        while flat != goal_flat:
            flat = int(self.predecessor.flat[flat])
            if flat < 0:
                raise RuntimeError("broken predecessor tree in cost-to-go field")
            cells.append(flat)
        cells = np.array(cells)
        return np.stack([self.grid.to_point((c // cols, c % cols)) for c in cells])

    def path(self, start: np.ndarray) -> np.ndarray:
        """Smoothed path (N, 2) from `start` to the goal, beginning at `start` and ending at the goal."""
        raw = self.grid_path(start)
        points = np.concatenate([np.asarray(start, dtype=float)[None], raw, self.goal[None]])
        return shortcut_path(points, self.grid)


def shortcut_path(points: np.ndarray, grid: OccupancyGrid) -> np.ndarray:
    """Greedy line-of-sight shortening: from each kept vertex jump to the farthest visible vertex.

    The first and last points may sit slightly inside the inflation (start/goal off the grid); the
    segments touching them are accepted when the first/second grid cell is reached.
    """
    points = np.asarray(points, dtype=float)
    if len(points) <= 2:
        return points
    kept = [0]
    i = 0
    n = len(points)
    while i < n - 1:
        j = n - 1
        while j > i + 1:
            if grid.segment_free(points[i], points[j]):
                break
            j -= 1
        kept.append(j)
        i = j
    return points[kept]


def shortest_path_length(grid: OccupancyGrid, start: np.ndarray, goal: np.ndarray) -> float:
    """Length (m) of the smoothed expert path from start to goal (the SPL reference)."""
    return polyline_length(CostToGo(grid, goal).path(start))
