"""Pure 2-D geometry for the simulator: angles, frames and distances to walls and footprints.

World frame: x forward along the scene, y to the left, yaw counter-clockwise from +x (MiniWorld's x/z
plane with y = -z, so a yaw equals MiniWorld's `dir`). Every function works on plain arrays so the
planner, the collision model and the metrics share one definition of "distance to an obstacle".
Frames and angle wrapping come from `strnet.geometry`, shared with the data pipeline.
"""

from __future__ import annotations

import numpy as np

from strnet import geometry


def wrap_angle(angle):
    """Wrap angles to [-pi, pi): a float for a scalar (sim code does plain arithmetic on it), else an array."""
    wrapped = geometry.wrap_angle(angle)
    return float(wrapped) if wrapped.ndim == 0 else wrapped


def to_robot_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Express world points (..., 2) in the frame of `pose` = (x, y, yaw): x ahead, y to the left."""
    pose = np.asarray(pose, dtype=float)
    return geometry.to_local_frame(points, pose[:2], float(pose[2]))


def point_segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distances (N, M) from points (N, 2) to segments (M, 2, 2)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    segments = np.asarray(segments, dtype=float).reshape(-1, 2, 2)
    a = segments[None, :, 0, :]
    ab = segments[None, :, 1, :] - a
    ap = points[:, None, :] - a
    denom = np.maximum((ab * ab).sum(-1), 1e-12)
    t = np.clip((ap * ab).sum(-1) / denom, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.linalg.norm(points[:, None, :] - closest, axis=-1)


def point_box_distance(points: np.ndarray, centers: np.ndarray, half_sizes: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """Distances (N, K) from points (N, 2) to oriented boxes; 0 inside a box.

    Boxes: centres (K, 2), half sizes (K, 2) along the box's own x/y axes, yaws (K,).
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    centers = np.asarray(centers, dtype=float).reshape(-1, 2)
    half_sizes = np.asarray(half_sizes, dtype=float).reshape(-1, 2)
    yaws = np.asarray(yaws, dtype=float).reshape(-1)
    d = points[:, None, :] - centers[None, :, :]
    c, s = np.cos(yaws)[None, :], np.sin(yaws)[None, :]
    local = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)
    outside = np.maximum(np.abs(local) - half_sizes[None, :, :], 0.0)
    return np.linalg.norm(outside, axis=-1)


def point_circle_distance(points: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Distances (N, K) from points (N, 2) to discs; 0 inside a disc."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    centers = np.asarray(centers, dtype=float).reshape(-1, 2)
    radii = np.asarray(radii, dtype=float).reshape(-1)
    return np.maximum(np.linalg.norm(points[:, None, :] - centers[None], axis=-1) - radii[None], 0.0)


def box_corners(center: np.ndarray, half_size: np.ndarray, yaw: float) -> np.ndarray:
    """The four corners (4, 2) of an oriented box, counter-clockwise."""
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float) * np.asarray(half_size, dtype=float)
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.asarray(center, dtype=float)


def polyline_length(points: np.ndarray) -> float:
    """Length of a polyline (N, 2); 0 for fewer than two points."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(points) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def resample_polyline(points: np.ndarray, spacing: float) -> np.ndarray:
    """Points every `spacing` metres along a polyline, always including both ends."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if spacing <= 0:
        raise ValueError(f"resample spacing must be positive, got {spacing}")
    if len(points) < 2:
        return points.copy()
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    total = arc[-1]
    count = max(int(np.floor(total / spacing)), 1)
    stations = np.linspace(0.0, count * spacing, count + 1)
    if total - stations[-1] > 1e-6:
        stations = np.append(stations, total)
    stations = np.minimum(stations, total)
    xs = np.interp(stations, arc, points[:, 0])
    ys = np.interp(stations, arc, points[:, 1])
    return np.stack([xs, ys], axis=1)


def polyline_headings(points: np.ndarray) -> np.ndarray:
    """Heading (N,) of each vertex: direction of the next segment (the last vertex keeps the previous one)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(points) < 2:
        return np.zeros(len(points))
    d = np.diff(points, axis=0)
    headings = np.arctan2(d[:, 1], d[:, 0])
    return np.append(headings, headings[-1])
