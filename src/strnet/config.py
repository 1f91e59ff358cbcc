"""Policy configurations (dataclasses validated in `__post_init__`).

Field names are the reference YAML keys (`strnetnew.yaml`, `nomad.yaml`, `vint.yaml`), so those files
load unchanged: `policy_config_from_yaml` keeps the keys a model uses and leaves the training and
data keys to the training configuration. The keys that also say how samples are cut (`context_size`,
`len_traj_pred`, `learn_angle`, `image_size`) are defined here only: the data pipeline reads them
from the policy's config (`strnet.data.config.POLICY_KEYS`). Values are checked with `strnet.validation`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import yaml

from strnet import validation

DEFAULT_ACTION_STATS = {"min": [-2.5, -4.0], "max": [5.0, 4.0]}

# The ONNX graphs of every policy (deploy.onnx_export): the encoder factorisation and the distance head.
ENCODER_GRAPHS = ("obs_trunk", "goal_trunk", "fusion", "distance_head")


@dataclass(frozen=True)
class Capabilities:
    """What an architecture can do, declared once by its config class and read by training, deployment
    and evaluation instead of the architecture's name (`policy.capabilities` is its config's).

    sampler: how trajectories are drawn. "ddpm": a noise predictor sampled by DDPM (deployment's cached
        sampler and the ONNX noise graphs apply); "bridge": a diffusion bridge from a prior sample
        (NaviBridger); "regression": one trajectory predicted directly, repeated per sample (ViNT).
    goal_masking: the policy was trained to explore with its goal masked.
    objective: the training objective's name in `strnet.training.objectives.OBJECTIVES`.
    export_graphs: the ONNX graphs `strnet export onnx` writes (empty: not exportable).
    """

    sampler: str
    goal_masking: bool
    objective: str
    export_graphs: tuple[str, ...] = ()

    SAMPLERS: ClassVar[tuple[str, ...]] = ("ddpm", "bridge", "regression")

    def __post_init__(self) -> None:
        validation.choice("Capabilities", "sampler", self.sampler, self.SAMPLERS)

    @property
    def diffusion(self) -> bool:
        """A diffusion policy: it draws different trajectories per sample (DDPM or a bridge)."""
        return self.sampler in ("ddpm", "bridge")


DDPM_CAPABILITIES = Capabilities(
    sampler="ddpm", goal_masking=True, objective="diffusion",
    export_graphs=(*ENCODER_GRAPHS, "noise_predictor", "film_biases", "noise_predictor_biased"),
)


def _fail(config: object, key: str, value: Any, expected: str) -> None:
    validation.fail(type(config).__name__, key, value, expected)


@dataclass
class PolicyConfig:
    """Keys shared by every policy."""

    arch: ClassVar[str] = ""
    # Other `model_type` values of the reference YAMLs that name this architecture.
    model_types: ClassVar[tuple[str, ...]] = ()
    capabilities: ClassVar[Capabilities]
    # A navigation policy (frames + goal -> waypoints and distance). False for a network that is trained
    # on its own for another model's use (NaviBridger's cVAE prior): `strnet train` trains it, the
    # policy listings and navigation commands leave it out.
    navigation: ClassVar[bool] = True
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
    # How many of the newest observation frames the goal trunk sees, stacked as channels before the
    # goal image (oldest first). 1, the current frame alone, is every reference architecture's. The
    # observation trunk pools each frame to a vector before the frames meet, so the motion between
    # frames reaches the condition only through the goal trunk when this is above 1. A policy with
    # another value has no official layout.
    goal_frames: int = 1

    def __post_init__(self) -> None:
        try:
            if isinstance(self.image_size, (str, bytes)):
                raise TypeError("a string")
            self.image_size = tuple(int(v) for v in self.image_size)  # type: ignore[assignment]
        except (TypeError, ValueError):
            _fail(self, "image_size", self.image_size, "[width, height], two integers of at least 32 pixels")
        validation.integer(type(self).__name__, "context_size", self.context_size, 0)
        validation.integer(type(self).__name__, "len_traj_pred", self.len_traj_pred, 1)
        validation.integer(type(self).__name__, "goal_frames", self.goal_frames, 1)
        if self.goal_frames > self.context_size + 1:
            _fail(self, "goal_frames", self.goal_frames, f"at most context_size + 1 = {self.context_size + 1} (the frames a sample has)")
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

    def train_overrides(self) -> dict[str, Any]:
        """Training keys this model's config sets over the run's top-level ones (a policy: none)."""
        return {}


@dataclass
class DiffusionPolicyConfig(PolicyConfig):
    """Keys of the diffusion policies (encoder + 1-D UNet + distance head)."""

    capabilities: ClassVar[Capabilities] = DDPM_CAPABILITIES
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
    model_types: ClassVar[tuple[str, ...]] = ("strnetnew",)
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
    # ViNT regresses one trajectory and was never trained to explore (no goal masking).
    capabilities: ClassVar[Capabilities] = Capabilities(
        sampler="regression", goal_masking=False, objective="regression", export_graphs=(*ENCODER_GRAPHS, "action_head"),
    )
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
        if self.late_fusion and self.goal_frames != 1:
            _fail(self, "goal_frames", self.goal_frames, "1 with late_fusion (the goal trunk then sees the goal image alone)")
        if self.obs_encoding_size % self.mha_num_attention_heads:
            _fail(self, "mha_num_attention_heads", self.mha_num_attention_heads, f"a divisor of obs_encoding_size={self.obs_encoding_size}")


@dataclass
class NaviBridgerConfig(NomadConfig):
    """NaviBridger (CVPR 2025): NoMaD's encoder and UNet driven as a VE diffusion bridge from a prior.

    Keys are those of the reference `navibridge.yaml` (docs/design.md, "NaviBridger"). `diffuse_params`
    (the reference's nested cVAE keys) is merged into `latent_dim`, `layer`, `net_type` and
    `prior_checkpoint` (its `ckpt_path`). `sampler` is accepted for the reference YAML ("euler" there)
    but never read, as in the reference: the sampler is always Heun with churn.
    """

    arch: ClassVar[str] = "navibridger"
    model_types: ClassVar[tuple[str, ...]] = ("navibridge",)
    # The bridge graphs of deploy/onnx_export.py; a policy keeps only its prior's (states head, cVAE decoder).
    capabilities: ClassVar[Capabilities] = Capabilities(
        sampler="bridge", goal_masking=True, objective="bridge",
        export_graphs=(*ENCODER_GRAPHS, "bridge_denoiser", "bridge_film_biases", "bridge_denoiser_biased", "states_head",
                       "cvae_frames", "cvae_decoder"),
    )
    action_dim: int = 2
    class_num: int = 5
    sigma_data: float = 0.5
    sigma_min: float = 0.002
    sigma_max: float = 10.0
    rho: float = 7.0
    pred_mode: str = "ve"
    weight_schedule: str = "karras"
    beta_d: float = 2.0
    beta_min: float = 0.1
    cov_xy: float = 0.0
    guidance: float = 1.0
    clip_denoised: bool = True
    churn_step_ratio: float = 0.33
    sampler: str = "heun"
    sampler_name: str = "uniform"
    prior_policy: str = "gaussian"
    angle_ranges: list[list[float]] = field(
        default_factory=lambda: [[0, 67.5], [67.5, 112.5], [112.5, 180], [180, 270], [270, 360]]
    )
    min_std_angle: float = 5.0
    max_std_angle: float = 20.0
    min_std_length: float = 1.0
    max_std_length: float = 5.0
    latent_dim: int = 64
    layer: int = 3
    net_type: str = "vae_mlp"
    prior_checkpoint: str | None = None
    diffuse_params: dict[str, Any] | None = None

    PRIORS: ClassVar[tuple[str, ...]] = ("gaussian", "handcraft", "cvae")
    SIGMA_SAMPLERS: ClassVar[tuple[str, ...]] = ("uniform", "real-uniform", "lognormal")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.diffuse_params:
            extra = dict(self.diffuse_params)
            for key in ("latent_dim", "layer", "net_type"):
                if key in extra:
                    setattr(self, key, extra[key])
            # The reference reads ckpt_path only when the prior is the cVAE (and then forces pretrain).
            if self.prior_checkpoint is None and extra.get("ckpt_path") and self.prior_policy == "cvae":
                self.prior_checkpoint = str(extra["ckpt_path"])
        for key in ("sigma_data", "sigma_min", "sigma_max", "rho", "beta_d", "beta_min", "cov_xy", "guidance", "churn_step_ratio",
                    "min_std_angle", "max_std_angle", "min_std_length", "max_std_length"):
            value = getattr(self, key)
            if isinstance(value, str):  # PyYAML reads 1e-4 without a dot as a string
                value = float(value)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                _fail(self, key, value, "a finite number")
            setattr(self, key, float(value))
        if self.pred_mode != "ve":
            _fail(self, "pred_mode", self.pred_mode, "'ve' (the reference's bridge; its VP branch is never configured)")
        if self.weight_schedule != "karras":
            _fail(self, "weight_schedule", self.weight_schedule, "'karras' (1/sigma^2 + 1/sigma_data^2, the reference's)")
        if self.cov_xy != 0.0:
            _fail(self, "cov_xy", self.cov_xy, "0 (the reference value)")
        if not 0 < self.sigma_min < self.sigma_max - 1e-4:
            _fail(self, "sigma_min", self.sigma_min, f"0 < sigma_min < sigma_max - 1e-4 = {self.sigma_max - 1e-4}")
        if self.sigma_data <= 0 or self.rho <= 0:
            _fail(self, "sigma_data", (self.sigma_data, self.rho), "sigma_data > 0 and rho > 0")
        if not 0 <= self.churn_step_ratio < 1:
            _fail(self, "churn_step_ratio", self.churn_step_ratio, "a number in [0, 1)")
        if self.sampler not in ("heun", "euler"):
            _fail(self, "sampler", self.sampler, "'heun' (the reference YAML's 'euler' is accepted and, as there, unused)")
        if self.sampler_name not in self.SIGMA_SAMPLERS:
            _fail(self, "sampler_name", self.sampler_name, f"one of {list(self.SIGMA_SAMPLERS)}")
        if self.prior_policy not in self.PRIORS:
            _fail(self, "prior_policy", self.prior_policy, f"one of {list(self.PRIORS)}")
        if self.action_dim != 2:
            _fail(self, "action_dim", self.action_dim, "2 (normalised (x, y) deltas)")
        self.angle_ranges = [[float(a), float(b)] for a, b in self.angle_ranges]
        if len(self.angle_ranges) != self.class_num or any(a >= b for a, b in self.angle_ranges):
            _fail(self, "angle_ranges", self.angle_ranges, f"class_num={self.class_num} [low, high] pairs in degrees with low < high")
        if self.min_std_angle > self.max_std_angle or self.min_std_length > self.max_std_length:
            _fail(self, "min_std_angle", (self.min_std_angle, self.max_std_angle), "min_std_* <= max_std_*")
        if self.net_type != "vae_mlp" or self.latent_dim < 1 or self.layer < 1:
            _fail(self, "net_type", (self.net_type, self.latent_dim, self.layer), "net_type 'vae_mlp', latent_dim >= 1, layer >= 1")


@dataclass
class CVAEPriorConfig(NaviBridgerConfig):
    """NaviBridger's cVAE prior trained on its own: the reference's `model_type: cvae` (`cvae.yaml`, the keys of
    navibridge.yaml). As in the reference, `train_params` sets the batch size, the learning rate (0.5e-5) and
    a step decay (x `lr_gamma` every `lr_step` steps) over the top-level keys, and the EMA decay is capped at
    0.99. The reference steps that decay once per epoch, twice (docs/design.md, section 11); strnet per step.
    """

    arch: ClassVar[str] = "navibridger_cvae"
    model_types: ClassVar[tuple[str, ...]] = ("cvae",)
    capabilities: ClassVar[Capabilities] = dataclasses.replace(NaviBridgerConfig.capabilities, objective="cvae_prior", export_graphs=())
    navigation: ClassVar[bool] = False
    train_params: dict[str, Any] | None = None

    TRAIN_PARAMS: ClassVar[dict[str, str]] = {"batch_size": "batch_size", "lr": "lr", "lr_gamma": "lr_gamma", "lr_step": "lr_step"}
    EMA_DECAY: ClassVar[float] = 0.99  # torch_ema's decay in the reference's VAEModel

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.train_params is not None and not isinstance(self.train_params, dict):
            _fail(self, "train_params", self.train_params, "a mapping (batch_size, lr, lr_gamma, lr_step, ...)")

    def train_overrides(self) -> dict[str, Any]:
        params = dict(self.train_params or {})
        overrides: dict[str, Any] = {"scheduler": "step", "warmup": False, "ema_max_decay": self.EMA_DECAY}
        overrides.update({ours: params[theirs] for theirs, ours in self.TRAIN_PARAMS.items() if theirs in params})
        return overrides


CONFIGS: dict[str, type[PolicyConfig]] = {c.arch: c for c in (StrnetConfig, NomadConfig, VintConfig, NaviBridgerConfig, CVAEPriorConfig)}
# The reference `model_type` values and our architecture names -> architecture.
MODEL_TYPES: dict[str, str] = {name: c.arch for c in CONFIGS.values() for name in (c.arch, *c.model_types)}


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


def yaml_error_summary(error: Exception) -> str:
    """One line for a PyYAML error: the problem and where (line and column, 1-based)."""
    problem = getattr(error, "problem", None) or str(error).splitlines()[0]
    mark = getattr(error, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    context = getattr(error, "context", None)
    return f"{problem}{where}" + (f" ({context})" if context else "")


def read_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    with path.open() as f:
        try:
            data = yaml.safe_load(f) or {}
        except yaml.YAMLError as error:
            raise ValueError(f"{path}: invalid YAML: {yaml_error_summary(error)}") from None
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
