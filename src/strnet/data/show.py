"""A picture of one training sample (`strnet data show`): what the model sees and is asked to predict.

Top row: the context frames (oldest first) and the goal frame, after the training crop and resize.
Bottom: the action labels in the robot frame at the current frame (x forward drawn upwards, y left
drawn leftwards), in metres and in the normalised units the model is trained on, with the goal
position and the robot's heading at each waypoint when the yaws differ.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from strnet.data.image import load_frame
from strnet.data.labels import action_labels, distance_label, goal_position_label
from strnet.data.trajectory import frame_path, read_poses


def render_sample(
    data_dir: str | os.PathLike,
    trajectory: str,
    index: int,
    out: str | os.PathLike,
    context_size: int = 3,
    len_traj_pred: int = 8,
    waypoint_spacing: int = 1,
    goal_offset: int = 10,
    image_size: Sequence[int] = (96, 96),
    metric_waypoint_spacing: float = 1.0,
) -> Path:
    """Draw the sample at frame `index` of `trajectory` with the goal `goal_offset` waypoints ahead.

    The goal is clamped to the last frame that is a whole number of waypoints ahead.

    Raises:
        ValueError naming the index, the trajectory length and the frames the context needs.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(data_dir) / trajectory
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such trajectory folder")
    poses = read_poses(folder)
    n, ws = len(poses), waypoint_spacing
    if not context_size * ws <= index < n:
        raise ValueError(
            f"{folder}: --index {index} must be in [{context_size * ws}, {n - 1}] "
            f"(the trajectory has {n} frames and the context needs {context_size * ws} before it)"
        )
    if goal_offset < 0:
        raise ValueError(f"--goal-offset must be >= 0, got {goal_offset}")
    goal = index + min(goal_offset, (n - 1 - index) // ws) * ws
    scale = metric_waypoint_spacing * ws
    actions = action_labels(poses.position, poses.yaw, index, ws, len_traj_pred, 1.0, learn_angle=True)
    goal_xy = goal_position_label(poses.position, poses.yaw, index, goal)
    context = [index - k * ws for k in range(context_size, -1, -1)]

    columns = len(context) + 1
    figure = plt.figure(figsize=(2.2 * columns, 6.4))
    grid = figure.add_gridspec(2, columns, height_ratios=[1, 2])
    for col, frame in enumerate(context + [goal]):
        axis = figure.add_subplot(grid[0, col])
        axis.imshow(load_frame(frame_path(folder, frame), image_size))
        axis.set_title(("goal " if col == len(context) else "obs ") + f"t={frame}", fontsize=9)
        axis.axis("off")
    axis = figure.add_subplot(grid[1, :])
    # Robot frame drawn with x (forward) up and y (left) to the left: plot (y, x), then invert the y axis.
    path = np.vstack([np.zeros(2), actions[:, :2]])
    axis.plot(path[:, 1], path[:, 0], "-o", color="tab:blue", label="action labels (waypoints)")
    heading = actions[:, 2:4]
    axis.quiver(actions[:, 1], actions[:, 0], heading[:, 1], heading[:, 0], color="tab:blue", alpha=0.4, angles="xy", scale_units="xy", scale=4)
    axis.plot([goal_xy[1]], [goal_xy[0]], "*", color="tab:red", markersize=14, label=f"goal (t={goal})")
    axis.plot([0], [0], "^", color="black", markersize=10, label="robot at t")
    for k, (x, y) in enumerate(actions[:, :2], start=1):
        axis.annotate(f"{k}: ({x / scale:.2f}, {y / scale:.2f})", (y, x), fontsize=7, xytext=(4, 2), textcoords="offset points")
    distance = distance_label(index, goal, ws, 0)
    axis.set_title(
        f"{trajectory} t={index}, goal distance {distance}; labels in metres, annotated in model units "
        f"(/ {scale:g} = metric_waypoint_spacing x waypoint_spacing)",
        fontsize=9,
    )
    axis.set_xlabel("y (m, robot's left drawn to the left)")
    axis.set_ylabel("x (m, forward)")
    axis.set_aspect("equal", adjustable="datalim")
    axis.invert_xaxis()
    axis.grid(True, alpha=0.3)
    axis.legend(fontsize=8, loc="best")
    figure.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=100)
    plt.close(figure)
    return out
