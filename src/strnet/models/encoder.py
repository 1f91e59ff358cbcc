"""The encoder factorisation every policy shares (docs/design.md, "Public API").

An encoder turns each observation frame into a token (`encode_observations`, independent of the
goal, so deployment encodes a frame once), the newest frame (the `goal_frames` newest ones) plus the
goal image into a goal token (`encode_goals`, once per candidate goal) and the tokens into the
condition (`fuse`). `encode` is their composition and is what training and the golden tests run.
"""

from __future__ import annotations

import abc

import torch
from torch import nn

from strnet.models.frames import newest_frames


class FactorisedEncoder(nn.Module, abc.ABC):
    """Subclasses set `context_size`, `token_size` and `goal_frames` and define the three steps."""

    context_size: int
    token_size: int
    goal_frames: int = 1

    @abc.abstractmethod
    def encode_observations(self, frames: torch.Tensor) -> torch.Tensor:  # (N, 3, H, W) -> (N, D)
        ...

    @abc.abstractmethod
    def encode_goals(self, recent: torch.Tensor, goal_img: torch.Tensor) -> torch.Tensor:
        """recent (B, 3*goal_frames, H, W), the newest frames oldest first; goal_img (B, 3, H, W) -> (B, D)."""

    @abc.abstractmethod
    def fuse(self, obs_tokens: torch.Tensor, goal_tokens: torch.Tensor, goal_mask: torch.Tensor | None = None) -> torch.Tensor:
        ...

    def encode(self, obs_img: torch.Tensor, goal_img: torch.Tensor, goal_mask: torch.Tensor | None = None) -> torch.Tensor:
        """obs_img (B, 3*(c+1), H, W) oldest first, goal_img (B, 3, H, W), goal_mask (B,) or None -> (B, D')."""
        b, _, h, w = obs_img.shape
        frames = obs_img.reshape(b * (self.context_size + 1), 3, h, w)
        obs_tokens = self.encode_observations(frames).reshape(b, self.context_size + 1, self.token_size)
        return self.fuse(obs_tokens, self.encode_goals(newest_frames(obs_img, self.goal_frames), goal_img), goal_mask)
