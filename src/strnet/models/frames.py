"""How the context frames are stacked, without PyTorch: one definition for the torch and onnxruntime paths.

A policy's observation input stacks its context_size + 1 RGB frames as channels, oldest first:
(B, 3 * (context_size + 1), H, W). The goal trunk sees the `goal_frames` newest of them stacked before
the goal image (docs/design.md, "How many frames the goal trunk sees").
"""

from __future__ import annotations

from typing import TypeVar

Stack = TypeVar("Stack")  # a torch.Tensor or a numpy.ndarray: both slice alike


def newest_frames(obs_stack: Stack, count: int) -> Stack:
    """The `count` newest frames of a (B, 3 * frames, H, W) stack, oldest first: (B, 3 * count, H, W)."""
    return obs_stack[:, -3 * count :]
