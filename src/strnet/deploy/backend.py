"""The PyTorch inference backend of the Navigator, and loading a policy for deployment.

The Navigator works on NumPy arrays and calls a backend for the five model queries of the encoder
factorisation (docs/design.md, "Public API"): `encode_observations`, `encode_goals`, `fuse`,
`predict_distance`, `sample`; plus `encode` (their composition as the reference runs it, one batched
call over stacked contexts) and `sample_reference` (the sampling as the reference runs it; `sample`
uses strnet's CachedSampler, cached_sampler.py, which computes the same trajectories faster).
`OnnxBackend` (onnx_backend.py) has the same methods without PyTorch.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np


def load_policy(checkpoint: str | os.PathLike, config: str | os.PathLike | None = None, trust_pickle: bool = False, **overrides: Any):
    """A reference-layout checkpoint (.pth / .safetensors) -> eval-mode policy.

    Config values the weights do not determine (image size, len_traj_pred, ...) come from `config`
    (a reference training YAML or our config.yaml) or, when absent, a `config.yaml` next to the
    checkpoint; `overrides` win over both.
    """
    from strnet.config import read_yaml
    from strnet.models.official import EXTENSION_KEYS, detect_arch, infer_config, load_official, read_state_dict
    from strnet.config import CONFIGS, MODEL_TYPES

    checkpoint = Path(checkpoint)
    if _is_training_output(checkpoint):
        # A strnet run folder (its latest checkpoint), checkpoint folder or weights file: the EMA
        # weights (the live ones for a run trained with ema: false), with the policy config stored in
        # the checkpoint itself.
        from strnet.training.export import load_trained_policy

        if config is not None or overrides:
            raise ValueError(f"{checkpoint} is a strnet training checkpoint; its config is stored with it and cannot be overridden")
        return load_trained_policy(checkpoint, ema=None)[0]
    if checkpoint.is_dir():
        candidates = sorted(p for p in checkpoint.iterdir() if p.suffix in (".pth", ".pt", ".safetensors"))
        if len(candidates) != 1:
            raise FileNotFoundError(f"{checkpoint}: expected a strnet run/checkpoint folder or one .pth/.safetensors file, found {len(candidates)}")
        checkpoint = candidates[0]
    config_path = Path(config) if config is not None else checkpoint.parent / "config.yaml"
    values: dict[str, Any] = {}
    if config is not None or config_path.is_file():
        values = read_yaml(config_path)
    state, where = read_state_dict(checkpoint, trust_pickle=trust_pickle)
    arch = detect_arch(state)
    if arch is None:
        raise ValueError(f"{where}: not a STRNet, NoMaD or ViNT checkpoint")
    declared = values.get("arch", values.get("model_type"))
    if declared is not None and MODEL_TYPES.get(declared) != arch:
        raise ValueError(f"{config_path}: declares model {declared!r} but {where} holds a {arch} checkpoint")
    names = {f.name for f in dataclasses.fields(CONFIGS[arch])}
    inferred = infer_config(state, arch)
    # Keys the weights settle are left to load_official; the rest come from the YAML.
    chosen = {k: v for k, v in values.items() if k in names and k not in inferred}
    chosen.update(overrides)
    # Our extension keys (STRNet's learned null goal token) are not in the official layout: load the
    # rest the official way, then put them back, so exploration keeps the trained token.
    extensions = {k: state.pop(k) for k in EXTENSION_KEYS if k in state}
    policy = load_official(state, arch=arch, trust_pickle=trust_pickle, **chosen)
    if extensions:
        policy.load_state_dict(extensions, strict=False)
    return policy


def _is_training_output(path: Path) -> bool:
    """A run folder, a checkpoint folder or a weights file written by `strnet train`."""
    if path.is_dir():
        return (path / "checkpoints").is_dir() or (path / "model.safetensors").is_file()
    if path.suffix == ".safetensors" and path.is_file():
        from strnet.models.official import read_safetensors

        return "policy_config" in read_safetensors(path, metadata_only=True)[1]
    return False


class TorchBackend:
    """A policy (NavPolicy or VintPolicy) behind NumPy-in / NumPy-out calls, under no_grad."""

    name = "torch"

    def __init__(self, policy, device: str | None = None) -> None:
        import torch

        self.torch = torch
        self.policy = policy.eval()
        self.device = torch.device(device) if device is not None else next(policy.parameters()).device
        self.policy.to(self.device)
        config = policy.config
        self.arch = policy.arch
        self.context_size = int(config.context_size)
        self.image_size = tuple(int(v) for v in config.image_size)
        self.len_traj_pred = int(config.len_traj_pred)
        self.can_mask_goal = self.arch != "vint"
        self.sampler = None
        # The cached DDPM sampler; NaviBridger (no DDPM scheduler) samples through its own bridge sampler.
        if hasattr(policy, "noise_pred_net") and getattr(policy, "noise_scheduler", None) is not None:
            from strnet.deploy.cached_sampler import CachedSampler

            self.sampler = CachedSampler(self.policy)

    def _in(self, array: np.ndarray):
        return self.torch.from_numpy(np.ascontiguousarray(array)).to(self.device)

    @staticmethod
    def _out(tensor) -> np.ndarray:
        return tensor.detach().cpu().numpy()

    def _mask(self, goal_mask: np.ndarray | None):
        return None if goal_mask is None else self._in(np.asarray(goal_mask, dtype=np.int64))

    def encode_observations(self, frames: np.ndarray) -> np.ndarray:
        """frames (N, 3, H, W) -> (N, D)."""
        with self.torch.no_grad():
            return self._out(self.policy.encode_observations(self._in(frames)))

    def encode_goals(self, current: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """current (B, 3, H, W), goals (B, 3, H, W) -> (B, D)."""
        with self.torch.no_grad():
            return self._out(self.policy.encode_goals(self._in(current), self._in(goals)))

    def fuse(self, obs_tokens: np.ndarray, goal_tokens: np.ndarray, goal_mask: np.ndarray | None) -> np.ndarray:
        """obs_tokens (B, c+1, D), goal_tokens (B, D), goal_mask (B,) or None -> cond (B, D')."""
        with self.torch.no_grad():
            return self._out(self.policy.fuse(self._in(obs_tokens), self._in(goal_tokens), self._mask(goal_mask)))

    def encode(self, obs_img: np.ndarray, goal_img: np.ndarray, goal_mask: np.ndarray | None) -> np.ndarray:
        """The reference computation: obs_img (B, 3(c+1), H, W), goal_img (B, 3, H, W) -> cond."""
        with self.torch.no_grad():
            return self._out(self.policy.encode(self._in(obs_img), self._in(goal_img), self._mask(goal_mask)))

    def predict_distance(self, cond: np.ndarray) -> np.ndarray:
        """cond (B, D') -> (B,)."""
        with self.torch.no_grad():
            return self._out(self.policy.predict_distance(self._in(cond)))[:, 0]

    def make_generator(self, seed: int | None):
        generator = self.torch.Generator(device="cpu")
        if seed is None:
            generator.seed()
        else:
            generator.manual_seed(int(seed))
        return generator

    def sample(self, cond: np.ndarray, num_samples: int, generator=None) -> np.ndarray:
        """cond (1, D') -> waypoints (num_samples, L, 2) in normalised units."""
        if self.sampler is None:  # ViNT predicts its waypoints directly
            return self.sample_reference(cond, num_samples, generator)
        return self._out(self.sampler.sample(self._in(cond), num_samples, generator))

    def sample_reference(self, cond: np.ndarray, num_samples: int, generator=None) -> np.ndarray:
        """`sample` computed as the reference does: the condition repeated per trajectory, eager UNet calls."""
        with self.torch.no_grad():
            return self._out(self.policy.sample_from_cond(self._in(cond), num_samples, generator))[0]
