"""Training labels of one GNM sample as pure functions (DESIGN.md section 5).

Given a trajectory's poses, the current frame `t`, the waypoint spacing `ws` (frames per waypoint)
and the horizon `len_traj_pred = L`:

* actions: the poses at t + ws, ..., t + L*ws in the robot frame at t (`to_local_frame`), padded with
  the last pose when they run past the end, divided by `scale = metric_waypoint_spacing * ws` when
  normalising; with `learn_angle` each row also carries (cos, sin) of the yaw relative to yaw_t
  (unwrapped, as the reference) -> (L, 4), else (L, 2).
* goal position: the goal pose's position in the same frame, same scale; (2,).
* distance: the goal offset in categories ((goal - t) / ws), or `max_dist_cat` for a negative.
* action mask: 1 exactly when min_action < distance < max_action (strict) and the goal is not a negative.
"""

from __future__ import annotations

import numpy as np

from strnet.geometry import relative_yaw, to_local_frame, yaw_to_cos_sin


def future_pose_indices(length: int, t: int, spacing: int, horizon: int) -> np.ndarray:
    """Frame indices t, t + ws, ..., t + L*ws, clamped to the last frame (end padding): (L + 1,) int."""
    if not 0 <= t < length:
        raise ValueError(f"current index {t} is outside the trajectory of {length} frames")
    return np.minimum(t + spacing * np.arange(horizon + 1), length - 1)


def action_labels(
    position: np.ndarray,
    yaw: np.ndarray,
    t: int,
    spacing: int,
    horizon: int,
    scale: float = 1.0,
    learn_angle: bool = False,
) -> np.ndarray:
    """Future waypoints in the robot frame at t.

    Args:
        position: (N, 2) world positions; yaw: (N,) headings.
        t: current frame; spacing: frames per waypoint; horizon: number of waypoints L.
        scale: divisor of x, y (metric_waypoint_spacing * spacing when normalising, else 1).
        learn_angle: append (cos, sin) of the relative yaw.

    Returns:
        (L, 2) or (L, 4) float64.
    """
    idx = future_pose_indices(len(position), t, spacing, horizon)
    local = to_local_frame(position[idx], position[t], yaw[t])[1:] / scale
    if not learn_angle:
        return local
    return np.concatenate([local, yaw_to_cos_sin(relative_yaw(yaw[idx[1:]], yaw[t]))], axis=-1)


def goal_position_label(position: np.ndarray, yaw: np.ndarray, t: int, goal: int, scale: float = 1.0) -> np.ndarray:
    """The goal frame's position in the robot frame at t, divided by `scale`: (2,)."""
    return to_local_frame(position[goal], position[t], yaw[t]) / scale


def distance_label(t: int, goal: int | None, spacing: int, max_dist_cat: int) -> int:
    """Goal distance in categories; `goal=None` marks a negative (goal from another trajectory)."""
    if goal is None:
        return int(max_dist_cat)
    offset = goal - t
    if offset < 0 or offset % spacing:
        raise ValueError(f"goal {goal} is not a whole number of waypoints (spacing {spacing}) after t={t}")
    return offset // spacing


def action_mask_label(distance: int, is_negative: bool, min_action: int, max_action: int) -> bool:
    """Whether the action loss uses this sample: min_action < distance < max_action, not a negative."""
    return (not is_negative) and (min_action < distance < max_action)
