"""Start/goal routes with a length range, and the topological-map nodes along them.

A route is drawn from a scene's free space: a goal cell with some extra clearance, a start among the
cells whose cost-to-go lies in range, and the smoothed expert path between them, accepted when its
length falls in [min_length, max_length]. Topological-map nodes are poses every `node_spacing` metres
along the path, facing along it (`topomap_nodes`), or poses of a drive along the route every
`node_spacing` metres driven (`drive_nodes`: the images a robot records driving it, as the reference's
maps are made).
`sample_route_from` draws another goal for a given start: routes that share a start (branches) differ
only in where they go, so the goal is what tells their first frames' actions apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from strnet.sim.geometry import polyline_headings, polyline_length, resample_polyline, wrap_angle
from strnet.sim.planner import CostToGo, OccupancyGrid


@dataclass
class Route:
    start: np.ndarray  # (3,) x, y, yaw
    goal: np.ndarray  # (3,)
    path: np.ndarray  # (N, 2) smoothed expert path
    length: float
    field: CostToGo


def sample_route(grid: OccupancyGrid, rng: np.random.Generator, min_length: float, max_length: float,
                 yaw_jitter: float = 0.5, goal_tries: int = 8, start_tries: int = 12) -> Route | None:
    """A route of length in [min_length, max_length] (metres), or None when the scene has none."""
    if not 0 <= min_length < max_length:
        raise ValueError(f"route length range must satisfy 0 <= min < max, got {min_length}, {max_length}")
    roomy = np.argwhere(grid.clearance >= grid.inflation + 0.1)
    if len(roomy) == 0:
        return None
    for _ in range(goal_tries):
        goal_cell = tuple(roomy[rng.integers(len(roomy))])
        goal_xy = grid.to_point(goal_cell)
        field = CostToGo(grid, goal_xy)
        # Path length <= cost (cost >= 1 per metre), and cost <= (1 + soft_weight) * length.
        upper = max_length * (1.0 + grid.config.soft_weight)
        ok = (grid.clearance >= grid.inflation + 0.1) & (field.distance >= min_length) & (field.distance <= upper)
        candidates = np.argwhere(ok)
        if len(candidates) == 0:
            continue
        for _ in range(start_tries):
            start_xy = grid.to_point(tuple(candidates[rng.integers(len(candidates))]))
            path = field.path(start_xy)
            length = polyline_length(path)
            if min_length <= length <= max_length:
                heading = polyline_headings(path)
                start = np.array([*start_xy, wrap_angle(heading[0] + rng.uniform(-yaw_jitter, yaw_jitter))])
                goal = np.array([*goal_xy, heading[-2] if len(path) > 1 else 0.0])
                return Route(start=start, goal=goal, path=path, length=length, field=field)
    return None


def sample_route_from(grid: OccupancyGrid, rng: np.random.Generator, start: np.ndarray, min_length: float,
                      max_length: float, goal_tries: int = 16) -> Route | None:
    """A route from the pose `start` (x, y, yaw; the yaw is kept) to a new goal, or None when none fits."""
    if not 0 <= min_length < max_length:
        raise ValueError(f"route length range must satisfy 0 <= min < max, got {min_length}, {max_length}")
    roomy = np.argwhere(grid.clearance >= grid.inflation + 0.1)
    start_cell = grid.nearest_free(start[:2])
    if len(roomy) == 0 or start_cell is None:
        return None
    upper = max_length * (1.0 + grid.config.soft_weight)
    for _ in range(goal_tries):
        goal_xy = grid.to_point(tuple(roomy[rng.integers(len(roomy))]))
        field = CostToGo(grid, goal_xy)
        if not min_length <= field.distance[start_cell] <= upper:
            continue
        path = field.path(start[:2])
        length = polyline_length(path)
        if min_length <= length <= max_length:
            heading = polyline_headings(path)
            goal = np.array([*goal_xy, heading[-2] if len(path) > 1 else 0.0])
            return Route(start=np.asarray(start, dtype=float).copy(), goal=goal, path=path, length=length, field=field)
    return None


def topomap_nodes(path: np.ndarray, spacing: float, goal_yaw: float | None = None) -> np.ndarray:
    """Node poses (K, 3) every `spacing` metres along `path`, facing along it; the last node is the goal."""
    points = resample_polyline(path, spacing)
    yaws = polyline_headings(points)
    if goal_yaw is not None:
        yaws[-1] = goal_yaw
    return np.concatenate([points, yaws[:, None]], axis=1)


def drive_nodes(poses: np.ndarray, spacing: float, goal: np.ndarray) -> np.ndarray:
    """Node poses (K, 3) of a drive's poses (N, 3): its first pose, then the first pose at or past every
    further `spacing` metres driven, then the goal pose (3,) as the last node; a drive pose nearer than
    half a spacing to the goal gives way to it."""
    if spacing <= 0:
        raise ValueError(f"node spacing must be positive, got {spacing}")
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    goal = np.asarray(goal, dtype=float).reshape(3)
    driven = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1))])
    chosen, station = [], 0
    for pose, distance in zip(poses, driven):
        if distance >= station * spacing:
            chosen.append(pose)
            station = int(np.floor(distance / spacing)) + 1
    nodes = [pose for pose in chosen if np.linalg.norm(pose[:2] - goal[:2]) >= 0.5 * spacing]
    return np.stack([*nodes, goal])
