"""Trained policies out of run folders: load for evaluation, export in the reference layout.

`load_trained_policy(path)` accepts a run folder (its latest checkpoint), a checkpoint folder, or one
`model.safetensors` / `ema.safetensors` file; the policy config travels in the safetensors
metadata, so no other file is needed. The EMA weights are the default, as the reference deploys
`ema_*.pth`. `export_official` writes them with `strnet.save_official`, so the reference
deployment stacks load our checkpoints.
"""

from __future__ import annotations

import json
from pathlib import Path

from torch import nn

from strnet.config import make_policy_config
from strnet.models.policy import build_policy_from_config
from strnet.training import checkpoint as ckpt


def load_trained_policy(path: str | Path, ema: bool | None = True) -> tuple[nn.Module, dict]:
    """-> (eval-mode policy, {"step", "weights", "source"}).

    ema: True the EMA weights (an error when the run trained with ema: false), False the live weights,
    None the EMA weights when the checkpoint has them, else the live ones (what deployment loads).
    """
    path = Path(path)
    if path.is_file():
        weights_file = path
    else:
        folder = ckpt.resolve_checkpoint(path)
        if ema is None:
            ema = (folder / ckpt.EMA_FILE).is_file()
        weights_file = folder / (ckpt.EMA_FILE if ema else ckpt.MODEL_FILE)
        if ema and not weights_file.is_file():
            raise ckpt.CheckpointNotFound(f"{folder}: no {ckpt.EMA_FILE} (the run trained with ema: false); use the live weights instead")
    weights, metadata = ckpt.read_weights(weights_file)
    if "policy_config" not in metadata:
        raise ValueError(f"{weights_file}: no policy_config in its metadata; is it a strnet training checkpoint?")
    config = json.loads(metadata["policy_config"])
    policy = build_policy_from_config(make_policy_config(config.pop("arch"), **config))
    policy.load_state_dict(weights, strict=True)
    info = {"step": int(metadata.get("step", -1)), "weights": metadata.get("weights", "?"), "source": str(weights_file)}
    return policy.eval(), info


def export_official(run: str | Path, out: str | Path, ema: bool = True) -> tuple[Path, dict]:
    """Write the run's (EMA) weights as a reference-layout `.pth`; returns (path, info)."""
    from strnet.models.official import save_official

    policy, info = load_trained_policy(run, ema=ema)
    return save_official(policy, out), info
