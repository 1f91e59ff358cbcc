"""Helpers of the deployment and benchmark tests: tiny randomly initialised policies, synthetic frames,
reference-layout checkpoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

# Small but complete configs: equality checks need no trained weights.
TINY = {
    "strnet": dict(encoding_size=64, down_dims=[16, 32], image_size=[32, 32], context_size=2),
    "nomad": dict(encoding_size=32, down_dims=[16, 32], image_size=[32, 32], context_size=2, mha_num_attention_layers=1),
    "vint": dict(obs_encoding_size=32, image_size=[32, 32], context_size=2, mha_num_attention_layers=1),
}
_POLICIES: dict[str, object] = {}


def tiny_policy(arch: str):
    """One shared eval-mode policy per architecture (seeded, so every run builds the same weights)."""
    import torch

    import strnet

    if arch not in _POLICIES:
        torch.manual_seed(0)
        _POLICIES[arch] = strnet.build_policy(arch, **TINY[arch]).eval()
    return _POLICIES[arch]


def frames(count: int, seed: int = 0, size: tuple[int, int] = (48, 64)) -> list[np.ndarray]:
    """Random-texture RGB frames (H, W, 3) uint8, each distinct."""
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (*size, 3), dtype=np.uint8) for _ in range(count)]


def save_checkpoint(policy, folder: Path) -> Path:
    """Reference-layout checkpoint plus config.yaml (for the image size) in `folder`."""
    from strnet.models.official import save_official

    folder.mkdir(parents=True, exist_ok=True)
    path = save_official(policy, folder / "policy.pth")
    (folder / "config.yaml").write_text(yaml.safe_dump(policy.config.to_dict()))
    return path
