"""The methods the paper compares (Tables 1-5), as policy builds: a name, the label the paper uses, the
registered architecture and its config overrides.

NoMaD-0 is NoMaD without history (`context_size: 0`: the current frame and the goal only), as in
`strnet models` ("nomad, no history"). The three STRNet ablations switch off the spatial aggregation
(graph), the temporal fusion, or both (the paper's long-range ablation table). NaviBridger uses its
Gaussian prior (the prior that needs no second network).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Method:
    name: str
    label: str
    arch: str
    overrides: dict[str, Any] = field(default_factory=dict)
    cpu: dict[str, Any] = field(default_factory=dict)  # the CPU presets' architecture settings for this method
    train: dict[str, Any] = field(default_factory=dict)  # training keys the method needs beyond the shared recipe


# cpu_strnet.yaml uses one spatio-temporal block (docs/design.md, "CPU training recipe").
_ONE_BLOCK = {"gnn_layers": 1, "K_list": [8]}
METHODS: tuple[Method, ...] = (
    # ViNT: the presets' data has no yaw labels, and it cannot mask its goal. The presets' action probe
    # (aux_action_weight) belongs to the diffusion objective: ViNT and NaviBridger train without it.
    Method("vint", "ViNT", "vint", {}, {"learn_angle": False}, {"goal_mask_prob": 0, "aux_action_weight": 0}),
    Method("nomad", "NoMaD", "nomad"),
    Method("nomad-0", "NoMaD-0", "nomad", {"context_size": 0}),
    Method("navibridger", "NaviBridger", "navibridger", {"prior_policy": "gaussian"}, {}, {"aux_action_weight": 0}),
    Method("strnet", "STRNet", "strnet", {}, _ONE_BLOCK),
    Method("strnet-no-sa", "STRNet w/o SA", "strnet", {"spatial_aggregation": False}, _ONE_BLOCK),
    Method("strnet-no-tf", "STRNet w/o TF", "strnet", {"temporal_fusion": False}, _ONE_BLOCK),
    Method("strnet-neither", "STRNet w/o SA, TF", "strnet", {"spatial_aggregation": False, "temporal_fusion": False}, _ONE_BLOCK),
)
BY_NAME = {m.name: m for m in METHODS}
BASELINES = ("vint", "nomad", "nomad-0", "navibridger")
ABLATIONS = ("strnet-no-sa", "strnet-no-tf", "strnet-neither")


def method(name: str) -> Method:
    if name not in BY_NAME:
        raise ValueError(f"unknown method {name!r}; known: {', '.join(BY_NAME)}")
    return BY_NAME[name]


def cpu_common() -> dict[str, Any]:
    """The CPU presets' image size and trunk, shared by every method, read from the shipped preset."""
    import yaml

    from strnet.training.config import PRESETS_DIR

    preset = yaml.safe_load((PRESETS_DIR / "cpu_nomad.yaml").read_text())
    return {key: preset[key] for key in ("image_size", "obs_encoder", "trunk_norm")}


def build_method_policy(name: str, cpu_preset: bool = False, **config: Any):
    """The method's policy (reference config, or the CPU presets' with `cpu_preset`; `config` wins), untrained."""
    from strnet.models.policy import build_policy

    m = method(name)
    preset = {**cpu_common(), **m.cpu} if cpu_preset else {}
    return build_policy(m.arch, **{**preset, **m.overrides, **config}).eval()
