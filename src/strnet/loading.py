"""The one way to load a policy, from any source (docs/design.md, "Checkpoint layouts").

`load_policy(source)` is what every command uses (train's export, eval, bench, navigate, serve, the ROS
nodes, export onnx). The source may be

- a strnet run folder (its latest checkpoint), a checkpoint folder, or a `model.safetensors` /
  `ema.safetensors` written by `strnet train`: the policy config travels in the safetensors metadata,
  so no other file is needed. `ema` picks the weights: True the EMA weights (an error when the run
  trained with ema: false), False the live ones, None (the default) the EMA weights when the
  checkpoint has them, else the live ones (what deployment loads, as the reference deploys `ema_*.pth`);
- a reference-layout file (`.pth` / `.pt` / `.safetensors`, layout detected by `load_official`) or a
  folder holding exactly one: config values the weights do not determine (image size, len_traj_pred,
  ...) come from `config` (a reference training YAML or our config.yaml) or, when absent, a
  `config.yaml` next to the file; `overrides` win over both. strnet's extension keys (STRNet's learned
  null goal token) are loaded too, so exploration keeps the trained token.

The policy comes back in eval mode, with `policy.checkpoint_info = {"step", "weights", "source"}`
("weights": "ema", "model" or "official"; "step" None for a reference file).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

REFERENCE_SUFFIXES = (".pth", ".pt", ".safetensors")


def load_policy(
    source: str | os.PathLike,
    config: str | os.PathLike | None = None,
    *,
    arch: str | None = None,
    ema: bool | None = None,
    trust_pickle: bool = False,
    device: Any = None,
    **overrides: Any,
):
    """-> eval-mode policy (on `device` when given) with `checkpoint_info`; see the module docstring.

    `arch`, when given, is the architecture the caller expects: any other is an error naming both.
    """
    path = Path(source)
    if is_training_output(path):
        if config is not None or overrides:
            raise ValueError(f"{path} is a strnet training checkpoint; its config is stored with it and cannot be overridden")
        policy, info = _load_training_output(path, ema)
        if arch is not None and policy.arch != arch:
            raise ValueError(f"{path} holds a {policy.arch} policy, but arch={arch!r} was asked for")
    else:
        policy, info = _load_reference(path, config, arch, trust_pickle, overrides)
    policy.checkpoint_info = info
    if device is not None:
        policy.to(device)
    return policy.eval()


def is_training_output(path: Path) -> bool:
    """A run folder, a checkpoint folder or a weights file written by `strnet train`."""
    if path.is_dir():
        return (path / "checkpoints").is_dir() or (path / "model.safetensors").is_file()
    if path.suffix == ".safetensors" and path.is_file():
        from strnet.models.official import read_safetensors

        return "policy_config" in read_safetensors(path, metadata_only=True)[1]
    return False


def _load_training_output(path: Path, ema: bool | None):
    from strnet.config import make_policy_config
    from strnet.models.policy import build_policy_from_config
    from strnet.training import checkpoint as ckpt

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
    return policy, info


def _load_reference(path: Path, config: str | os.PathLike | None, arch: str | None, trust_pickle: bool, overrides: dict[str, Any]):
    from strnet.config import CONFIGS, MODEL_TYPES, read_yaml
    from strnet.models.official import EXTENSION_KEYS, CheckpointError, detect_arch, infer_config, known_layouts, load_official, read_state_dict

    if path.is_dir():
        candidates = sorted(p for p in path.iterdir() if p.suffix in REFERENCE_SUFFIXES)
        if len(candidates) != 1:
            raise FileNotFoundError(f"{path}: expected a strnet run/checkpoint folder or one .pth/.safetensors file, found {len(candidates)}")
        path = candidates[0]
    config_path = Path(config) if config is not None else path.parent / "config.yaml"
    values: dict[str, Any] = read_yaml(config_path) if config is not None or config_path.is_file() else {}
    state, where = read_state_dict(path, trust_pickle=trust_pickle)
    detected = detect_arch(state)
    if detected is None:
        raise ValueError(f"{where}: not a {known_layouts()} checkpoint")
    if arch is not None and arch != detected:
        raise CheckpointError(f"{where}: asked for arch={arch!r}, but the file is a {detected} checkpoint")
    declared = values.get("arch", values.get("model_type"))
    if declared is not None and MODEL_TYPES.get(declared) != detected:
        raise ValueError(f"{config_path}: declares model {declared!r} but {where} holds a {detected} checkpoint")
    names = {f.name for f in dataclasses.fields(CONFIGS[detected])}
    inferred = infer_config(state, detected)
    # Keys the weights settle are left to load_official; the rest come from the YAML.
    chosen = {k: v for k, v in values.items() if k in names and k not in inferred}
    chosen.update(overrides)
    # The extension keys are not in the official layout: load the rest the official way, then put them back.
    extensions = {k: state.pop(k) for k in EXTENSION_KEYS if k in state}
    policy = load_official(state, arch=detected, trust_pickle=trust_pickle, **chosen)
    if extensions:
        policy.load_state_dict(extensions, strict=False)
    return policy, {"step": None, "weights": "official", "source": where}
