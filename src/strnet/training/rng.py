"""Seeding and random-number-generator state.

`seed_everything(seed, rank)` seeds Python, NumPy and torch (CPU and CUDA) with a per-rank seed, so
dropout masks differ between processes while a run stays reproducible. The states are captured into
plain Python and tensor values (`capture_rng_state`) that `torch.load(weights_only=True)` reads
back, and restored exactly on resume.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch

# Offset between the per-rank seeds; large and odd so nearby run seeds do not collide across ranks.
RANK_SEED_STRIDE = 1_000_003


def rank_seed(seed: int, rank: int) -> int:
    return (int(seed) + RANK_SEED_STRIDE * int(rank)) % (2**32)


def seed_everything(seed: int, rank: int = 0) -> int:
    """Seed Python, NumPy and torch for this process; returns the seed used."""
    value = rank_seed(seed, rank)
    random.seed(value)
    np.random.seed(value)
    torch.manual_seed(value)  # also seeds every CUDA device
    return value


def capture_rng_state() -> dict[str, Any]:
    """The global generators' states as tensors, lists and numbers."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    python_version, python_internal, python_gauss = random.getstate()
    state: dict[str, Any] = {
        "python": [python_version, list(python_internal), python_gauss],
        "numpy": [kind, torch.from_numpy(np.asarray(keys, dtype=np.int64)), int(pos), int(has_gauss), float(cached)],
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict[str, Any]) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
