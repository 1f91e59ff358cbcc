"""Sample visualisations: observation, goal and predicted vs. label waypoints (matplotlib, Agg).

One row per sample: the newest observation frame, the goal image, and a top-down plot of the label
waypoints, the predicted waypoints (all sampled trajectories for the diffusion policies) and the
goal position, in the robot frame at the current time (x forward, drawn upwards; y left, drawn to
the left), with the distance label and prediction in the title.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from strnet.data.image import IMAGENET_MEAN, IMAGENET_STD


def to_display(image: torch.Tensor, normalized: bool = True) -> np.ndarray:
    """(3, H, W) model input -> (H, W, 3) float in [0, 1]."""
    image = image.detach().float().cpu()
    if normalized:
        image = image * torch.tensor(IMAGENET_STD).view(3, 1, 1) + torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    return image.clamp(0, 1).permute(1, 2, 0).numpy()


def plot_samples(
    path: Path,
    obs_image: torch.Tensor,
    goal_image: torch.Tensor,
    label_waypoints: torch.Tensor,
    pred_waypoints: torch.Tensor,
    dist_label: torch.Tensor,
    dist_pred: torch.Tensor,
    goal_pos: torch.Tensor | None = None,
    title: str = "",
) -> Path:
    """Write a PNG of up to B samples.

    Args:
        obs_image: (B, 3*(c+1), H, W); goal_image: (B, 3, H, W) (ImageNet-normalised).
        label_waypoints: (B, L, >=2); pred_waypoints: (B, S, L, 2) (S samples per observation).
        dist_label: (B,); dist_pred: (B,); goal_pos: (B, 2) or None.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    count = obs_image.shape[0]
    fig, axes = plt.subplots(count, 3, figsize=(9, 3 * count), squeeze=False)
    for i in range(count):
        axes[i, 0].imshow(to_display(obs_image[i, -3:]))
        axes[i, 0].set_title("observation (newest)")
        axes[i, 1].imshow(to_display(goal_image[i]))
        axes[i, 1].set_title("goal")
        for ax in axes[i, :2]:
            ax.axis("off")
        ax = axes[i, 2]
        for s, trajectory in enumerate(pred_waypoints[i].detach().float().cpu().numpy()):
            ax.plot(-trajectory[:, 1], trajectory[:, 0], "-o", color="tab:red", alpha=0.4, markersize=2, label="predicted" if s == 0 else None)
        label = label_waypoints[i, :, :2].detach().float().cpu().numpy()
        ax.plot(-label[:, 1], label[:, 0], "-o", color="tab:green", markersize=3, label="label")
        if goal_pos is not None:
            g = goal_pos[i].detach().float().cpu().numpy()
            ax.plot(-g[1], g[0], "*", color="tab:blue", markersize=10, label="goal")
        ax.plot(0, 0, "ks", markersize=5)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"distance {float(dist_label[i]):.0f} / predicted {float(dist_pred[i]):.1f}")
        if i == 0:
            ax.legend(loc="best", fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
