"""Planar robot geometry as pure functions on arrays (docs/design.md, "Data and labels").

Conventions used across strnet:

* A pose is a position `(x, y)` in metres in a fixed world (odometry) frame and a yaw in radians,
  counter-clockwise from the world x axis.
* The robot frame at a pose has x forward and y to the left. A world point `p` seen from the pose
  `(o, yaw)` is `R(-yaw) (p - o)`; as row vectors that is `(p - o) @ R(yaw)`, the form the reference
  `to_local_coords` uses.
* Yaw differences are *not* wrapped unless a function says so: the GNM labels use the raw difference
  `yaw_t+k - yaw_t` and only ever consume it through cos/sin.

Functions accept NumPy arrays; `positions_to_deltas` and `deltas_to_positions` also accept torch
tensors so the diffusion code can share them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "wrap_angle",
    "yaw_rotation",
    "to_local_frame",
    "to_global_frame",
    "relative_yaw",
    "yaw_to_cos_sin",
    "quaternion_to_yaw",
    "forward_progress",
    "wrap_angle_as_reference",
    "positions_to_deltas",
    "deltas_to_positions",
]


def wrap_angle(angle: Any) -> np.ndarray:
    """Wrap angles to [-pi, pi). Shape is preserved."""
    angle = np.asarray(angle, dtype=np.float64)
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def wrap_angle_as_reference(theta: float) -> float:
    """Wrap one angle to [-pi, pi) with the reference controller's operations (its `clip_angle`):
    theta mod 2 pi, minus 2 pi unless strictly inside (-pi, pi); a heading of exactly pi becomes -pi.
    The interval of `wrap_angle`, rounded as the reference rounds, so the PD command is bit-equal to it."""
    theta = float(theta) % (2 * np.pi)
    return theta if -np.pi < theta < np.pi else theta - 2 * np.pi


def yaw_rotation(yaw: Any) -> np.ndarray:
    """Rotation matrices of the yaws: (...,) -> (..., 2, 2), `[[cos, -sin], [sin, cos]]`."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)


def to_local_frame(points: Any, origin: Any, yaw: float) -> np.ndarray:
    """World points expressed in the robot frame at pose (origin, yaw).

    Args:
        points: (..., 2) world positions in metres.
        origin: (2,) world position of the robot.
        yaw: robot heading in radians.

    Returns:
        (..., 2) points with x forward and y left of the robot.
    """
    points = np.asarray(points, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)
    if points.shape[-1] != 2 or origin.shape != (2,):
        raise ValueError(
            f"to_local_frame expects points (..., 2) and origin (2,), got {points.shape} and {origin.shape}"
        )
    return (points - origin) @ yaw_rotation(float(yaw))


def to_global_frame(points: Any, origin: Any, yaw: float) -> np.ndarray:
    """Inverse of `to_local_frame`: robot-frame points (..., 2) back to world coordinates (..., 2)."""
    points = np.asarray(points, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)
    if points.shape[-1] != 2 or origin.shape != (2,):
        raise ValueError(
            f"to_global_frame expects points (..., 2) and origin (2,), got {points.shape} and {origin.shape}"
        )
    return points @ yaw_rotation(float(yaw)).T + origin


def relative_yaw(yaws: Any, reference_yaw: float, wrap: bool = False) -> np.ndarray:
    """Yaw of each entry relative to `reference_yaw`: (...,) -> (...,); wrapped to [-pi, pi) if asked."""
    delta = np.asarray(yaws, dtype=np.float64) - float(reference_yaw)
    return wrap_angle(delta) if wrap else delta


def yaw_to_cos_sin(yaw: Any) -> np.ndarray:
    """(...,) angles -> (..., 2) `(cos, sin)`, the angle encoding of the GNM action labels."""
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)


def quaternion_to_yaw(x: Any, y: Any, z: Any, w: Any) -> np.ndarray:
    """Yaw (rotation about z) of unit quaternions given component-wise; broadcasts.

    Uses atan2(2(wz + xy), 1 - 2(y^2 + z^2)), exact for any rotation, not only pure yaw.
    """
    x, y, z, w = (np.asarray(v, dtype=np.float64) for v in (x, y, z, w))
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def forward_progress(positions: Any, yaws: Any) -> np.ndarray:
    """Signed distance moved along the heading at each step.

    Args:
        positions: (N, 2) world positions.
        yaws: (N,) headings.

    Returns:
        (N - 1,) with entry k = (p[k+1] - p[k]) . (cos yaw[k], sin yaw[k]); negative means reversing.
    """
    positions = np.asarray(positions, dtype=np.float64)
    yaws = np.asarray(yaws, dtype=np.float64).reshape(-1)
    if positions.ndim != 2 or positions.shape[1] != 2 or positions.shape[0] != yaws.shape[0]:
        raise ValueError(
            f"forward_progress expects positions (N, 2) and yaws (N,), got {positions.shape} and {yaws.shape}"
        )
    steps = positions[1:] - positions[:-1]
    return steps[:, 0] * np.cos(yaws[:-1]) + steps[:, 1] * np.sin(yaws[:-1])


def positions_to_deltas(positions: Any) -> Any:
    """Waypoints (..., L, 2) -> deltas (..., L, 2) with a zero waypoint prepended before differencing.

    The first delta is the first waypoint itself (the trajectory starts at the robot, the origin).
    NumPy arrays and torch tensors are both accepted and the type is preserved.
    """
    out = positions.clone() if hasattr(positions, "clone") else np.array(positions, copy=True)
    out[..., 1:, :] = positions[..., 1:, :] - positions[..., :-1, :]
    return out


def deltas_to_positions(deltas: Any) -> Any:
    """Inverse of `positions_to_deltas`: cumulative sum over the waypoint axis, (..., L, 2) -> (..., L, 2)."""
    return deltas.cumsum(-2)
