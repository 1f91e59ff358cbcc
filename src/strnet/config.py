"""Policy configurations (dataclasses validated in `__post_init__`).

Field names are the reference YAML keys (`strnetnew.yaml`, `nomad.yaml`, `vint.yaml`), so those files
load unchanged: `policy_config_from_yaml` keeps the keys a model uses and leaves the training and
data keys to the training configuration.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import yaml

# The reference `model_type` values and our architecture names.
MODEL_TYPES = {"strnetnew": "strnet", "strnet": "strnet", "nomad": "nomad", "vint": "vint"}

DEFAULT_ACTION_STATS = {"min": [-2.5, -4.0], "max": [5.0, 4.0]}


def _fail(config: object, key: str, value: Any, expected: str) -> None:
    raise ValueError(f"{type(config).__name__}: {key}={value!r} is invalid; expected {expected}")


@dataclass
class PolicyConfig:
    """Keys shared by every policy."""

    arch: ClassVar[str] = ""
    context_size: int = 3
    len_traj_pred: int = 8
    learn_angle: bool = False
    image_size: tuple[int, int] = (96, 96)  # (width, height), as in the reference YAML
    obs_encoder: str = "efficientnet-b0"
    # The trunks' normalisation: None is the reference's (GroupNorm for STRNet and NoMaD, BatchNorm
    # for ViNT). GroupNorm normalises each image pair on its own and so removes how different the
    # current and goal images are, the cue the distance head needs first: with "group" a trunk + head
    # trained on 3,000 generated pairs kept a test rank correlation near 0 after 300 steps, with
    # "batch" it reached 0.42 in 200. A policy with a non-reference value has no official layout.
    trunk_norm: str | None = None

    def __post_init__(self) -> None:
        self.image_size = tuple(int(v) for v in self.image_size)  # type: ignore[assignment]
        if not isinstance(self.context_size, int) or self.context_size < 0:
            _fail(self, "context_size", self.context_size, "an integer >= 0")
        if not isinstance(self.len_traj_pred, int) or self.len_traj_pred < 1:
            _fail(self, "len_traj_pred", self.len_traj_pred, "an integer >= 1")
        if len(self.image_size) != 2 or min(self.image_size) < 32:
            _fail(self, "image_size", self.image_size, "[width, height], each at least 32 pixels")
        if self.trunk_norm not in (None, "group", "batch"):
            _fail(self, "trunk_norm", self.trunk_norm, "'group', 'batch' or null (the architecture's reference normalisation)")
        from strnet.models.trunks import TRUNKS, is_known_trunk

        if not isinstance(self.obs_encoder, str) or not is_known_trunk(self.obs_encoder):
            _fail(self, "obs_encoder", self.obs_encoder, f"an efficientnet-pytorch name such as 'efficientnet-b0', or one of {TRUNKS.names()}")

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["image_size"] = list(self.image_size)
        return {"arch": self.arch, **data}


@dataclass
class DiffusionPolicyConfig(PolicyConfig):
    """Keys of the diffusion policies (encoder + 1-D UNet + distance head)."""

    encoding_size: int = 256
    down_dims: list[int] = field(default_factory=lambda: [64, 128, 256])
    num_diffusion_iters: int = 10
    cond_predict_scale: bool = False
    attn_unet: bool = False
    action_stats: dict[str, list[float]] = field(default_factory=lambda: {k: list(v) for k, v in DEFAULT_ACTION_STATS.items()})

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.learn_angle:
            _fail(self, "learn_angle", self.learn_angle, "False (the diffusion policies predict (x, y) deltas)")
        if self.cond_predict_scale:
            _fail(self, "cond_predict_scale", self.cond_predict_scale, "False (the reference checkpoints use bias-only FiLM)")
        if self.attn_unet:
            _fail(self, "attn_unet", self.attn_unet, "False (the reference never built the attention UNet)")
        if not isinstance(self.encoding_size, int) or self.encoding_size < 16:
            _fail(self, "encoding_size", self.encoding_size, "an integer >= 16")
        self.down_dims = [int(v) for v in self.down_dims]
        if len(self.down_dims) < 2 or any(d % 8 for d in self.down_dims):
            _fail(self, "down_dims", self.down_dims, "at least two channel sizes, each a multiple of 8 (GroupNorm(8))")
        if self.len_traj_pred % (2 ** (len(self.down_dims) - 1)):
            _fail(self, "len_traj_pred", self.len_traj_pred, f"a multiple of {2 ** (len(self.down_dims) - 1)} for down_dims {self.down_dims}")
        if not isinstance(self.num_diffusion_iters, int) or self.num_diffusion_iters < 1:
            _fail(self, "num_diffusion_iters", self.num_diffusion_iters, "an integer >= 1")
        low, high = self.action_stats.get("min"), self.action_stats.get("max")
        if low is None or high is None or len(low) != 2 or len(high) != 2 or any(a >= b for a, b in zip(low, high)):
            _fail(self, "action_stats", self.action_stats, "{'min': [x, y], 'max': [x, y]} with min < max")


@dataclass
class StrnetConfig(DiffusionPolicyConfig):
    """STRNet: the paper's model; the ablations are `spatial_aggregation` / `temporal_fusion`."""

    arch: ClassVar[str] = "strnet"
    gnn_layers: int = 2
    K_list: list[int] = field(default_factory=lambda: [8, 4, 2, 1])
    spatial_aggregation: bool = True
    temporal_fusion: bool = True
    temporal_method: str = "stgcn"

    def __post_init__(self) -> None:
        super().__post_init__()
        if math.isqrt(self.encoding_size) ** 2 != self.encoding_size or self.encoding_size % 64:
            _fail(self, "encoding_size", self.encoding_size, "a perfect square divisible by 64 (GroupNorm(32) on D/2; e.g. 64, 256, 1024)")
        self.K_list = [int(k) for k in self.K_list]
        if not isinstance(self.gnn_layers, int) or self.gnn_layers < 0:
            _fail(self, "gnn_layers", self.gnn_layers, "an integer >= 0")
        if len(self.K_list) < self.gnn_layers or any(k < 1 for k in self.K_list):
            _fail(self, "K_list", self.K_list, f"at least gnn_layers={self.gnn_layers} positive integers")
        if self.temporal_method != "stgcn":
            _fail(self, "temporal_method", self.temporal_method, "'stgcn' (the only method of the reference)")


@dataclass
class NomadConfig(DiffusionPolicyConfig):
    """NoMaD; `context_size: 0` is NoMaD without history."""

    arch: ClassVar[str] = "nomad"
    mha_num_attention_heads: int = 4
    mha_num_attention_layers: int = 4
    mha_ff_dim_factor: int = 4

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.encoding_size % self.mha_num_attention_heads:
            _fail(self, "mha_num_attention_heads", self.mha_num_attention_heads, f"a divisor of encoding_size={self.encoding_size}")
        if self.mha_num_attention_layers < 1 or self.mha_ff_dim_factor < 1:
            _fail(self, "mha_num_attention_layers", self.mha_num_attention_layers, "layers >= 1 and mha_ff_dim_factor >= 1")


@dataclass
class VintConfig(PolicyConfig):
    """ViNT (regression baseline); `encoding_size` is accepted as a synonym of `obs_encoding_size`."""

    arch: ClassVar[str] = "vint"
    context_size: int = 5
    len_traj_pred: int = 5
    learn_angle: bool = True
    image_size: tuple[int, int] = (85, 64)
    obs_encoding_size: int = 512
    encoding_size: int | None = None
    late_fusion: bool = False
    mha_num_attention_heads: int = 4
    mha_num_attention_layers: int = 4
    mha_ff_dim_factor: int = 4

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.encoding_size is not None:
            if self.obs_encoding_size not in (512, self.encoding_size):
                _fail(self, "encoding_size", self.encoding_size, f"the same value as obs_encoding_size={self.obs_encoding_size}")
            self.obs_encoding_size = self.encoding_size
        self.encoding_size = self.obs_encoding_size
        if self.obs_encoding_size % self.mha_num_attention_heads:
            _fail(self, "mha_num_attention_heads", self.mha_num_attention_heads, f"a divisor of obs_encoding_size={self.obs_encoding_size}")


CONFIGS: dict[str, type[PolicyConfig]] = {c.arch: c for c in (StrnetConfig, NomadConfig, VintConfig)}


def make_policy_config(arch: str, **overrides: Any) -> PolicyConfig:
    """Build the config of `arch` from reference-named keys; unknown keys are an error."""
    if arch not in CONFIGS:
        raise KeyError(f"unknown policy {arch!r}; known: {', '.join(sorted(CONFIGS))}")
    cls = CONFIGS[arch]
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"{cls.__name__} has no key(s) {unknown}; valid keys: {sorted(names)}")
    return cls(**overrides)


def read_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    with path.open() as f:
        data = yaml.safe_load(f) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping at the top level, found {type(data).__name__}")
    return data


def policy_config_from_dict(data: dict[str, Any], source: str = "config") -> PolicyConfig:
    """A reference-style mapping (model_type + model keys + anything else) -> the policy config."""
    model_type = data.get("arch", data.get("model_type"))
    if model_type not in MODEL_TYPES:
        raise ValueError(f"{source}: model_type={model_type!r} is not one of {sorted(MODEL_TYPES)}")
    arch = MODEL_TYPES[model_type]
    names = {f.name for f in dataclasses.fields(CONFIGS[arch])}
    return make_policy_config(arch, **{k: v for k, v in data.items() if k in names})


def policy_config_from_yaml(path: str | Path) -> PolicyConfig:
    return policy_config_from_dict(read_yaml(path), source=str(path))
