"""Training labels of one GNM sample as pure functions (docs/design.md, "Data and labels").

Given a trajectory's poses, the current frame `t`, the waypoint spacing `ws` (frames per waypoint)
and the horizon `len_traj_pred = L`:

* actions: the poses at t + ws, ..., t + L*ws in the robot frame at t (`to_local_frame`), padded with
  the last pose when they run past the end, divided by `scale = metric_waypoint_spacing * ws` when
  normalising; with `learn_angle` each row also carries (cos, sin) of the yaw relative to yaw_t
  (unwrapped, as the reference) -> (L, 4), else (L, 2).
  With `actions_end_at_goal` (not the reference) they stop at a goal of the same trajectory within the
  horizon: the goal frame's pose repeats after it.
* goal position: the goal pose's position in the same frame, same scale; (2,).
* goal choice (`goal_choices`): as the reference, the goal offset is drawn uniformly and offset 0
  means "negative" (a goal from another trajectory), so positive goals are at least 1 category ahead.
* distance: the goal offset in categories ((goal - t) / ws), or the largest category
  (`largest_distance_category`) for a negative.
* action mask: 1 exactly when min_action < distance < max_action (strict) and the goal is not a negative.
"""

from __future__ import annotations

import numpy as np

from strnet.geometry import relative_yaw, to_local_frame, yaw_to_cos_sin


def future_pose_indices(length: int, t: int, spacing: int, horizon: int, last: int | None = None) -> np.ndarray:
    """Frame indices t, t + ws, ..., t + L*ws, clamped to the last frame (end padding), or to frame
    `last` when given (`actions_end_at_goal`: the goal frame): (L + 1,) int."""
    if not 0 <= t < length:
        raise ValueError(f"current index {t} is outside the trajectory of {length} frames")
    if last is not None and not t <= last < length:
        raise ValueError(f"last frame {last} is outside frames {t}..{length - 1} of the trajectory")
    return np.minimum(t + spacing * np.arange(horizon + 1), length - 1 if last is None else last)


def action_labels(
    position: np.ndarray,
    yaw: np.ndarray,
    t: int,
    spacing: int,
    horizon: int,
    scale: float = 1.0,
    learn_angle: bool = False,
    last: int | None = None,
) -> np.ndarray:
    """Future waypoints in the robot frame at t.

    Args:
        position: (N, 2) world positions; yaw: (N,) headings.
        t: current frame; spacing: frames per waypoint; horizon: number of waypoints L.
        scale: divisor of x, y (metric_waypoint_spacing * spacing when normalising, else 1).
        learn_angle: append (cos, sin) of the relative yaw.
        last: no waypoint past this frame (its pose repeats instead); None: the trajectory's end.

    Returns:
        (L, 2) or (L, 4) float64.
    """
    idx = future_pose_indices(len(position), t, spacing, horizon, last)
    local = to_local_frame(position[idx], position[t], yaw[t])[1:] / scale
    if not learn_angle:
        return local
    return np.concatenate([local, yaw_to_cos_sin(relative_yaw(yaw[idx[1:]], yaw[t]))], axis=-1)


def goal_position_label(position: np.ndarray, yaw: np.ndarray, t: int, goal: int, scale: float = 1.0) -> np.ndarray:
    """The goal frame's position in the robot frame at t, divided by `scale`: (2,)."""
    return to_local_frame(position[goal], position[t], yaw[t]) / scale


def largest_distance_category(min_dist_cat: int, max_dist_cat: int, spacing: int) -> int:
    """The reference's effective `max_dist_cat`: the last entry of range(min_dist_cat, max_dist_cat + 1, ws).

    It is the negatives' distance label and the cap of positive goals. With ws > 1 it can be below the
    configured value (ws 2, 0..15 -> 14): the reference steps through the categories by ws.
    """
    if spacing < 1 or min_dist_cat > max_dist_cat:
        raise ValueError(f"need spacing >= 1 and min_dist_cat <= max_dist_cat, got {spacing}, {min_dist_cat}, {max_dist_cat}")
    return min_dist_cat + (max_dist_cat - min_dist_cat) // spacing * spacing


def smallest_positive_category(min_dist_cat: int) -> int:
    """Positive goals start at 1 category (offset 0 is the reference's negative), or at min_dist_cat if larger."""
    return max(1, min_dist_cat)


def goal_choices(max_cat: int, min_dist_cat: int, negative_mining: bool = True) -> list[int]:
    """The equally likely goal offsets (categories) of a sample whose farthest feasible goal is `max_cat`.

    0 stands for a negative, as in the reference's `randint(0, max + 1)`; without negative mining there
    is no 0. Positives run from `smallest_positive_category(min_dist_cat)` to `max_cat`.
    """
    return ([0] if negative_mining else []) + list(range(smallest_positive_category(min_dist_cat), max_cat + 1))


def distance_label(t: int, goal: int | None, spacing: int, max_dist_cat: int) -> int:
    """Goal distance in categories; `goal=None` marks a negative (goal from another trajectory), labelled
    `max_dist_cat` (pass `largest_distance_category(...)` for the reference's label)."""
    if goal is None:
        return int(max_dist_cat)
    offset = goal - t
    if offset < 0 or offset % spacing:
        raise ValueError(f"goal {goal} is not a whole number of waypoints (spacing {spacing}) after t={t}")
    return offset // spacing


def action_mask_label(distance: int, is_negative: bool, min_action: int, max_action: int) -> bool:
    """Whether the action loss uses this sample: min_action < distance < max_action, not a negative."""
    return (not is_negative) and (min_action < distance < max_action)
