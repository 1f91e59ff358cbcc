"""Navigation policies behind one API (docs/design.md, "Public API").

`NavPolicy` joins a vision encoder, the 1-D UNet noise predictor and the distance head; its
attribute names (`vision_encoder`, `noise_pred_net`, `dist_pred_net`) give the official key layout.
`VintPolicy` is ViNT with the same query methods. `build_policy(name, **config)` looks the name up
in the `POLICIES` registry. Each architecture registers, beside its builder, the `OfficialLayout` of
its reference checkpoints (`strnet.models.official`): marker keys, the config its weights settle, prefixes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import torch
from torch import nn

from strnet.config import (
    Capabilities,
    NomadConfig,
    PolicyConfig,
    StrnetConfig,
    VintConfig,
    make_policy_config,
    policy_config_from_yaml,
)
from strnet.models import diffusion
from strnet.models.heads import DistanceHead
from strnet.models.nomad import NoMaDEncoder
from strnet.models.official import OFFICIAL_LAYOUTS, CheckpointError, OfficialLayout, State, count_indices
from strnet.models.strnet import STRNetEncoder
from strnet.models.unet1d import ConditionalUnet1D
from strnet.models.vint import OUTPUT_LAYERS, ViNT
from strnet.registry import Registry

POLICIES: Registry[Callable[[PolicyConfig], nn.Module]] = Registry("policy")


class DeclaredPolicy:
    """What every policy declares through its config: its architecture name and `Capabilities`
    (sampler, goal masking, objective, ONNX graphs); and its image trunks and the sizes of its encoder's
    outputs (`token_size` D, the tokens `fuse` takes; `condition_size` D', the condition it returns)."""

    config: PolicyConfig
    token_size: int

    @property
    def arch(self) -> str:
        return self.config.arch

    @property
    def capabilities(self) -> Capabilities:
        return self.config.capabilities

    @property
    def condition_size(self) -> int:
        return self.config.encoding_size

    def trunks(self) -> tuple[nn.Module, nn.Module]:
        """The (observation, goal) image trunks."""
        return self.vision_encoder.obs_encoder, self.vision_encoder.goal_encoder

    @property
    def sampling_reads_frames(self) -> bool:
        """Whether `sample_from_cond` needs the context frames (`obs_img`) besides the condition: a prior that
        samples from them (NaviBridger's cVAE). Deployment passes them only then."""
        return False


class SamplingMixin:
    """`sample_actions` for any policy with `encode` and `sample_from_cond`."""

    @torch.no_grad()
    def sample_actions(
        self,
        obs_img: torch.Tensor,
        goal_img: torch.Tensor,
        num_samples: int = 8,
        goal_mask: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """-> waypoints (B, num_samples, L, 2): cumulative sums of unnormalised deltas."""
        return self.sample_from_cond(self.encode(obs_img, goal_img, goal_mask), num_samples, generator)


class NavPolicy(DeclaredPolicy, SamplingMixin, nn.Module):
    """Diffusion navigation policy: condition = encoder(frames, goal); waypoints by DDPM; distance head."""

    def __init__(self, config: PolicyConfig, vision_encoder: nn.Module) -> None:
        super().__init__()
        self.config = config
        self.vision_encoder = vision_encoder
        self.noise_pred_net = ConditionalUnet1D(
            input_dim=2, global_cond_dim=config.encoding_size, down_dims=tuple(config.down_dims)
        )
        self.dist_pred_net = DistanceHead(config.encoding_size)
        # Action ranges travel with the config (config.yaml next to every checkpoint), not the weights,
        # so the official key layout stays exact.
        stats = config.action_stats
        self.register_buffer("action_min", torch.tensor(stats["min"], dtype=torch.float32), persistent=False)
        self.register_buffer("action_max", torch.tensor(stats["max"], dtype=torch.float32), persistent=False)
        self.noise_scheduler = diffusion.make_scheduler(config.num_diffusion_iters)

    @property
    def token_size(self) -> int:
        return self.vision_encoder.token_size

    # The encoder factorisation (deployment caches the first two).
    def encode_observations(self, frames: torch.Tensor) -> torch.Tensor:
        """frames (N, 3, H, W) -> (N, D)."""
        return self.vision_encoder.encode_observations(frames)

    def encode_goals(self, recent: torch.Tensor, goal_img: torch.Tensor) -> torch.Tensor:
        """recent (B, 3*goal_frames, H, W), the newest frames oldest first; goal_img (B, 3, H, W) -> (B, D)."""
        return self.vision_encoder.encode_goals(recent, goal_img)

    def fuse(self, obs_tokens: torch.Tensor, goal_tokens: torch.Tensor, goal_mask: torch.Tensor | None = None) -> torch.Tensor:
        """obs_tokens (B, c+1, D), goal_tokens (B, D), goal_mask (B,) -> (B, D)."""
        return self.vision_encoder.fuse(obs_tokens, goal_tokens, goal_mask)

    def encode(self, obs_img: torch.Tensor, goal_img: torch.Tensor, goal_mask: torch.Tensor | None = None) -> torch.Tensor:
        """obs_img (B, 3*(c+1), H, W) oldest first, goal_img (B, 3, H, W), ImageNet-normalised -> (B, D)."""
        return self.vision_encoder(obs_img, goal_img, goal_mask)

    def predict_noise(self, sample: torch.Tensor, timestep: torch.Tensor | int, cond: torch.Tensor) -> torch.Tensor:
        """sample (B, L, 2), timestep (B,) or scalar, cond (B, D) -> predicted noise (B, L, 2)."""
        return self.noise_pred_net(sample, timestep, cond)

    def predict_distance(self, cond: torch.Tensor) -> torch.Tensor:
        """cond (B, D) -> temporal distance (B, 1)."""
        return self.dist_pred_net(cond)

    def distance_output_layer(self) -> nn.Linear:
        """The last layer of the distance head (its bias is the prediction's offset)."""
        return self.dist_pred_net.network[-1]

    def waypoints_from_normalized(self, normalized_deltas: torch.Tensor) -> torch.Tensor:
        """(..., L, 2) normalised deltas -> waypoints in units of metric_waypoint_spacing."""
        deltas = diffusion.unnormalize_deltas(normalized_deltas, self.action_min, self.action_max)
        return diffusion.deltas_to_waypoints(deltas)

    @torch.no_grad()
    def sample_from_cond(
        self,
        cond: torch.Tensor,
        num_samples: int = 8,
        generator: torch.Generator | None = None,
        noise_fn: diffusion.NoiseFn | None = None,
    ) -> torch.Tensor:
        """cond (B, D) -> waypoints (B, num_samples, L, 2) by DDPM sampling.

        `noise_fn(x, t, cond)` replaces `predict_noise` (the deployment sampler passes one that computes
        the same noise faster).
        """
        b = cond.shape[0]
        cond = cond.repeat_interleave(num_samples, dim=0)
        shape = (b * num_samples, self.config.len_traj_pred, 2)
        gen_device = generator.device if generator is not None else cond.device
        x = torch.randn(shape, generator=generator, device=gen_device, dtype=cond.dtype).to(cond.device)
        normalized = diffusion.ddpm_sample(noise_fn or self.predict_noise, cond, x, self.noise_scheduler, generator)
        return self.waypoints_from_normalized(normalized).reshape(b, num_samples, *shape[1:])


class VintPolicy(DeclaredPolicy, SamplingMixin, ViNT):
    """ViNT with the NavPolicy query methods; official keys sit at the top level."""

    def __init__(self, config: VintConfig) -> None:
        super().__init__(
            context_size=config.context_size,
            len_traj_pred=config.len_traj_pred,
            learn_angle=config.learn_angle,
            obs_encoding_size=config.obs_encoding_size,
            late_fusion=config.late_fusion,
            mha_num_attention_heads=config.mha_num_attention_heads,
            mha_num_attention_layers=config.mha_num_attention_layers,
            mha_ff_dim_factor=config.mha_ff_dim_factor,
            obs_encoder=config.obs_encoder,
            trunk_norm=config.trunk_norm or "batch",
            goal_frames=config.goal_frames,
        )
        self.config = config  # token_size is ViNT's (obs_encoding_size)

    @property
    def condition_size(self) -> int:
        return OUTPUT_LAYERS[-1]  # the decoder MLP's last width

    def trunks(self) -> tuple[nn.Module, nn.Module]:
        return self.obs_encoder, self.goal_encoder

    def distance_output_layer(self) -> nn.Linear:
        """The last layer of the distance head (its bias is the prediction's offset)."""
        return self.dist_predictor[0]

    @torch.no_grad()
    def sample_from_cond(self, cond: torch.Tensor, num_samples: int = 8, generator: torch.Generator | None = None) -> torch.Tensor:
        """ViNT regresses one trajectory; it is repeated num_samples times: (B, num_samples, L, 2)."""
        positions = self.predict_actions(cond)[..., :2]
        return positions[:, None].expand(-1, num_samples, -1, -1).clone()



# ---------------------------------------------------------------------------------------------
# The architectures: builder and official layout


VISION_TRUNKS = ("vision_encoder.obs_encoder.", "vision_encoder.goal_encoder.")
NOMAD_TEMPLATE = ("vision_encoder.sa_layer.", "vision_encoder.sa_encoder.")


def infer_unet(state: State) -> dict[str, Any]:
    """The noise predictor's `down_dims` from a NavPolicy file."""
    levels = count_indices(state, r"noise_pred_net\.down_modules\.(\d+)\.0\.blocks\.0\.block\.0\.weight")
    return {"down_dims": [int(state[f"noise_pred_net.down_modules.{i}.0.blocks.0.block.0.weight"].shape[0]) for i in range(levels)]}


def _infer_strnet(state: State) -> dict[str, Any]:
    config = infer_unet(state)
    proj = state["vision_encoder.final_proj.1.weight"]
    config["encoding_size"] = d = int(proj.shape[0])
    config["context_size"] = int(proj.shape[1]) // d - 2
    layers = count_indices(state, r"vision_encoder\.st_gnn\.(\d+)\.")
    has_spatial = any(".spatial_grapher." in k for k in state)
    has_temporal = any(".mr_conv." in k for k in state)
    if layers:
        config["gnn_layers"] = layers
        config["spatial_aggregation"] = has_spatial
        config["temporal_fusion"] = has_temporal
        if has_temporal:
            config["K_list"] = [int(state[f"vision_encoder.st_gnn.{i}.mr_conv.scale_weights"].shape[0]) for i in range(layers)]
    else:
        config["spatial_aggregation"] = config["temporal_fusion"] = False
    return config


@POLICIES.register("strnet")
def _build_strnet(config: StrnetConfig) -> NavPolicy:
    encoder = STRNetEncoder(
        context_size=config.context_size,
        encoding_size=config.encoding_size,
        gnn_layers=config.gnn_layers,
        K_list=tuple(config.K_list),
        spatial_aggregation=config.spatial_aggregation,
        temporal_fusion=config.temporal_fusion,
        obs_encoder=config.obs_encoder,
        trunk_norm=config.trunk_norm or "group",
        goal_frames=config.goal_frames,
    )
    return NavPolicy(config, encoder)


def build_nomad_encoder(config: NomadConfig) -> NoMaDEncoder:
    """NoMaD's encoder from a config with its keys (NoMaD's own, and NaviBridger's, which reuses it)."""
    return NoMaDEncoder(
        context_size=config.context_size,
        encoding_size=config.encoding_size,
        mha_num_attention_heads=config.mha_num_attention_heads,
        mha_num_attention_layers=config.mha_num_attention_layers,
        mha_ff_dim_factor=config.mha_ff_dim_factor,
        obs_encoder=config.obs_encoder,
        trunk_norm=config.trunk_norm or "group",
        goal_frames=config.goal_frames,
    )


OFFICIAL_LAYOUTS.register("strnet")(OfficialLayout(
    title="STRNet", markers=("vision_encoder.final_proj.1.weight",), infer=_infer_strnet, trunk_prefixes=VISION_TRUNKS,
))


def infer_nomad_encoder(state: State) -> dict[str, Any]:
    """NoMaD's encoder keys from a file with its encoder (NoMaD's own, and NaviBridger's)."""
    config: dict[str, Any] = {}
    config["encoding_size"] = d = int(state["vision_encoder.compress_obs_enc.weight"].shape[0])
    config["context_size"] = int(state["vision_encoder.positional_encoding.pos_enc"].shape[1]) - 2
    config["mha_num_attention_layers"] = count_indices(state, r"vision_encoder\.sa_encoder\.layers\.(\d+)\.")
    config["mha_ff_dim_factor"] = int(state["vision_encoder.sa_encoder.layers.0.linear1.weight"].shape[0]) // d
    return config


@POLICIES.register("nomad")
def _build_nomad(config: NomadConfig) -> NavPolicy:
    return NavPolicy(config, build_nomad_encoder(config))


OFFICIAL_LAYOUTS.register("nomad")(OfficialLayout(
    title="NoMaD", markers=("vision_encoder.compress_obs_enc.weight",), infer=lambda state: {**infer_unet(state), **infer_nomad_encoder(state)},
    trunk_prefixes=VISION_TRUNKS, template_prefixes=NOMAD_TEMPLATE,
))


def _infer_vint(state: State) -> dict[str, Any]:
    config: dict[str, Any] = {}
    config["obs_encoding_size"] = d = int(state["compress_obs_enc.weight"].shape[0])
    config["context_size"] = int(state["decoder.positional_encoding.pos_enc"].shape[1]) - 2
    config["mha_num_attention_layers"] = count_indices(state, r"decoder\.sa_decoder\.layers\.(\d+)\.")
    config["mha_ff_dim_factor"] = int(state["decoder.sa_decoder.layers.0.linear1.weight"].shape[0]) // d
    config["late_fusion"] = int(state["goal_encoder._conv_stem.weight"].shape[1]) == 3
    return config


def _resolve_vint_actions(state: State, config: dict[str, Any], where: str) -> None:
    """The action head has len_traj_pred * (4 if learn_angle else 2) outputs; pick the split."""
    outputs = int(state["action_predictor.0.weight"].shape[0])
    if "learn_angle" in config:
        params = 4 if config["learn_angle"] else 2
    elif "len_traj_pred" in config:
        params = outputs // int(config["len_traj_pred"])
    else:
        params = 4 if outputs % 4 == 0 else 2
    if params not in (2, 4) or outputs % params:
        raise CheckpointError(f"action_predictor has {outputs} outputs, which do not split into waypoints of 2 or 4 values")
    implied = {"learn_angle": params == 4, "len_traj_pred": outputs // params}
    for key, value in implied.items():
        if key in config and config[key] != value:
            raise CheckpointError(f"the file's action_predictor ({outputs} outputs) implies {key}={value}, but {key}={config[key]!r} was given")
        config[key] = value


@POLICIES.register("vint")
def _build_vint(config: VintConfig) -> VintPolicy:
    return VintPolicy(config)


OFFICIAL_LAYOUTS.register("vint")(OfficialLayout(
    title="ViNT", markers=("decoder.output_layers.0.weight",), infer=_infer_vint, trunk_prefixes=("obs_encoder.", "goal_encoder."),
    template_prefixes=("decoder.sa_layer.", "decoder.sa_decoder."), resolve=_resolve_vint_actions,
))


# NaviBridger lives in its own module and registers itself there (it imports NavPolicy from here).
from strnet.models import navibridger as _navibridger  # noqa: E402,F401


def list_policies() -> list[str]:
    """The navigation policies (not the networks trained on their own for another model, NaviBridger's cVAE prior)."""
    from strnet.config import CONFIGS

    return [name for name in POLICIES.names() if CONFIGS[name].navigation]


def build_policy_from_config(config: PolicyConfig) -> nn.Module:
    return POLICIES.build(config.arch, config)


def build_policy(arch: str, **config: Any) -> nn.Module:
    """A freshly initialised policy; `config` keys are the reference YAML keys."""
    return build_policy_from_config(make_policy_config(arch, **config))


def build_policy_from_yaml(path: str | Path) -> nn.Module:
    """A policy from a reference training YAML (strnetnew.yaml, nomad.yaml, vint.yaml) or ours."""
    return build_policy_from_config(policy_config_from_yaml(path))
