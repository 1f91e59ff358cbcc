"""Exponential moving average of a policy's weights, used for evaluation and export.

The decay follows the warm-up schedule of diffusers' `EMAModel` as the reference builds it
(`EMAModel(model, power=0.75)`): after optimisation step n (counting from 1), with k = n - 1,
decay = 0 for k = 0, else min(1 - (1 + k) ** -power, max_decay); the average starts as a copy of the
weights and closely tracks them early in training. Unlike diffusers, buffers (BatchNorm running
statistics) are averaged too when they are floating point, and copied otherwise, so an EMA state
dict is a complete policy state dict that loads with `strict=True`.
"""

from __future__ import annotations

from typing import Mapping

import torch
from torch import nn


class EMA:
    """Shadow copy of `model.state_dict()`, updated with `update(model)` after every optimiser step."""

    def __init__(self, model: nn.Module, power: float = 0.75, max_decay: float = 0.9999) -> None:
        self.power = power
        self.max_decay = max_decay
        self.num_updates = 0
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    def decay(self) -> float:
        """The decay applied by the next update."""
        k = self.num_updates  # diffusers: step = optimisation_step - 1
        if k <= 0:
            return 0.0
        return min(1.0 - (1.0 + k) ** -self.power, self.max_decay)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        decay = self.decay()
        for key, value in model.state_dict().items():
            shadow = self.shadow[key]
            if shadow.is_floating_point():
                shadow.lerp_(value.detach(), 1.0 - decay)
            else:
                shadow.copy_(value)
        self.num_updates += 1

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self.shadow

    def load_state_dict(self, weights: Mapping[str, torch.Tensor], num_updates: int) -> None:
        missing = sorted(set(self.shadow) - set(weights))
        unexpected = sorted(set(weights) - set(self.shadow))
        if missing or unexpected:
            raise ValueError(f"EMA weights do not match the policy: missing {missing[:5]}, unexpected {unexpected[:5]}")
        for key, value in weights.items():
            self.shadow[key].copy_(value)
        self.num_updates = int(num_updates)

    def copy_to(self, model: nn.Module) -> nn.Module:
        model.load_state_dict(self.shadow, strict=True)
        return model
