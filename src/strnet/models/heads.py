"""The temporal-distance head (docs/design.md, "Distance head")."""

from __future__ import annotations

import torch
from torch import nn


class DistanceHead(nn.Module):
    """Condition (B, D) -> predicted temporal distance to the goal (B, 1), in frames."""

    def __init__(self, encoding_size: int) -> None:
        super().__init__()
        if encoding_size < 16:
            raise ValueError(f"encoding_size must be at least 16 for the distance head, got {encoding_size}")
        self.network = nn.Sequential(
            nn.Linear(encoding_size, encoding_size // 4),
            nn.ReLU(),
            nn.Linear(encoding_size // 4, encoding_size // 16),
            nn.ReLU(),
            nn.Linear(encoding_size // 16, 1),
        )

    def forward(self, cond: torch.Tensor) -> torch.Tensor:
        return self.network(cond)
