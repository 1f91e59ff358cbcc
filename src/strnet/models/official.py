"""Read and write checkpoints in the reference key layouts (docs/design.md, "Checkpoint layouts").

STRNet and NoMaD: flat state dicts whose keys start with `vision_encoder.`, `noise_pred_net.` or
`dist_pred_net.` (also wrapped under `model`, `module.`-prefixed from DataParallel, `ema_*.pth`).
ViNT: keys at the top level, usually inside a pickled `{"model": <module object>, ...}`; that file
needs full unpickling, which runs code from the file, so it only happens with `trust_pickle=True`.

Loading is strict: every missing, unexpected or mis-shaped key is an error that names the keys with
their expected and found shapes and says what the file looks like. Keys the reference carries but
never uses (EfficientNet `_fc`, the transformer template `sa_layer`) are accepted, kept aside (not
as parameters) and written back by `save_official`. Config values readable off the weights are
inferred; an explicit value that contradicts the file is an error. A `K_list` longer than the file's
number of graph layers agrees when it starts with the file's K values (the reference YAMLs list more
K values than layers), so the keys of a reference YAML can be passed unchanged.

What a reference file of an architecture looks like (its marker keys, the config values its weights
settle, its trunk and unused-template prefixes) is an `OfficialLayout` that the architecture registers
in `OFFICIAL_LAYOUTS` beside its builder (`models/policy.py`, `models/navibridger.py`); this module
holds no table of architectures.
"""

from __future__ import annotations

import io
import pickle
import re
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import torch
from torch import nn

from strnet.outputs import atomic_write_bytes
from strnet.registry import Registry

UNUSED_KEY = re.compile(r"(^|\.)(_fc\.(weight|bias)|sa_layer\..+)$")
# Our additions to the reference modules (not in the official layout).
EXTENSION_KEYS = ("vision_encoder.goal_null_token",)

State = Mapping[str, torch.Tensor]


@dataclass(frozen=True)
class OfficialLayout:
    """How the reference checkpoints of one architecture look.

    title: the architecture's name in messages ("STRNet").
    markers: keys every file of the architecture carries. A file is of the registered layout whose
        markers it all carries, the one with the most markers when several match (a NaviBridger file
        also carries NoMaD's marker).
    infer: state -> the config values its weights settle (context size, encoding size, layers, ...).
    trunk_prefixes: the (observation, goal) EfficientNet trunks' key prefixes; each gets the reference's
        unused `_fc` keys back on saving.
    template_prefixes: (unused template layer, transformer) prefixes: the reference carries an unused
        copy of the transformer's first layer under the first prefix (`sa_layer`), written back on saving.
    resolve: (state, config, where) -> None, settles in `config` the keys that the weights determine only
        together with the given values (ViNT's action head: len_traj_pred x 2 or 4).
    """

    title: str
    markers: tuple[str, ...]
    infer: Callable[[State], dict[str, Any]]
    trunk_prefixes: tuple[str, str]
    template_prefixes: tuple[str, str] | None = None
    resolve: Callable[[State, dict[str, Any], str], None] | None = None


OFFICIAL_LAYOUTS: Registry[OfficialLayout] = Registry("official layout")


class CheckpointError(ValueError):
    """A checkpoint that does not match the requested architecture/config."""


# ---------------------------------------------------------------------------------------------
# Reading files


class _StandInModule(nn.Module):
    """Takes the place of a class the pickle names but this environment cannot import.

    nn.Module's __setstate__ restores parameters, buffers and sub-modules, so `state_dict()` works;
    nothing from the file is executed beyond what full unpickling already implies.
    """

    def forward(self, *args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("a module read from a foreign pickle only provides its weights")


class _TolerantUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        try:
            return super().find_class(module, name)
        except (ImportError, AttributeError):
            return type(name, (_StandInModule,), {"__module__": module})


class _TolerantPickleModule:
    Unpickler = _TolerantUnpickler
    load = pickle.load
    __name__ = "strnet_tolerant_pickle"


def read_safetensors(path: str | Path, metadata_only: bool = False) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """(tensors, metadata) of a `.safetensors` file; ({}, metadata) with `metadata_only`.

    Raises:
        FileNotFoundError if it is missing; CheckpointError naming the file if it is truncated or not
        a safetensors file at all.
    """
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: weights file not found")
    try:
        with safe_open(str(path), framework="pt") as handle:
            metadata = dict(handle.metadata() or {})
            tensors = {} if metadata_only else {key: handle.get_tensor(key) for key in handle.keys()}
    except OSError:
        raise
    except Exception as error:  # safetensors raises SafetensorError on a bad header or a short file
        raise CheckpointError(f"{path}: not a readable safetensors file (truncated or corrupt?): {error}") from None
    return tensors, metadata


def read_state_dict(source: str | Path | Mapping[str, Any], trust_pickle: bool = False) -> tuple[dict[str, torch.Tensor], str]:
    """A checkpoint file or object -> (flat state dict, description of where it came from)."""
    if isinstance(source, Mapping):
        return _unwrap(source, "the given state dict"), "the given state dict"
    path = Path(source)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    if path.suffix == ".safetensors":
        return read_safetensors(path)[0], str(path)
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        if "Weights only load failed" not in str(error):
            raise CheckpointError(f"{path} is not a readable PyTorch checkpoint ({error})") from None
        if not trust_pickle:
            raise CheckpointError(
                f"{path} holds pickled Python objects (e.g. a whole ViNT module saved by the reference "
                f"trainer). Unpickling runs code from the file, so strnet refuses it by default. If you "
                f"trust the file, pass trust_pickle=True (CLI: --trust-pickle); better, convert it once "
                f"with `strnet export-official` and share the weights-only file. ({error})"
            ) from None
        obj = torch.load(path, map_location="cpu", weights_only=False, pickle_module=_TolerantPickleModule)
    except Exception as error:  # torch raises many types on garbage; all mean the same to the user
        raise CheckpointError(f"{path} is not a readable PyTorch checkpoint ({type(error).__name__}: {error})") from None
    return _unwrap(obj, str(path)), str(path)


def _unwrap(obj: Any, where: str) -> dict[str, torch.Tensor]:
    if isinstance(obj, nn.Module):
        obj = obj.state_dict()
    if isinstance(obj, Mapping):
        for key in ("model", "state_dict", "ema"):
            if key in obj and not isinstance(obj[key], torch.Tensor):
                return _unwrap(obj[key], where)
    if not isinstance(obj, Mapping) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise CheckpointError(f"{where}: expected a state dict of tensors (or one wrapped under 'model'), found {type(obj).__name__}")
    state = dict(obj)
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module."):]: v for k, v in state.items()}
    return state


# ---------------------------------------------------------------------------------------------
# Inferring the architecture and config


def detect_arch(state: Mapping[str, torch.Tensor]) -> str | None:
    """The architecture whose registered layout the file matches (most markers wins), or None."""
    matches = [(len(layout.markers), arch) for arch, layout in OFFICIAL_LAYOUTS.items() if all(m in state for m in layout.markers)]
    # max keeps the first registered among equally specific layouts
    return max(matches, key=lambda match: match[0])[1] if matches else None


def known_layouts() -> str:
    """The registered architectures for messages: "STRNet, NoMaD, ViNT or NaviBridger"."""
    titles = [layout.title for _, layout in OFFICIAL_LAYOUTS.items()]
    return titles[0] if len(titles) == 1 else f"{', '.join(titles[:-1])} or {titles[-1]}"


def count_indices(state: Mapping[str, torch.Tensor], pattern: str) -> int:
    """How many distinct values the regex group of `pattern` takes over the keys (layers, levels)."""
    regex = re.compile(pattern)
    return len({m.group(1) for k in state if (m := regex.match(k))})


def infer_config(state: Mapping[str, torch.Tensor], arch: str) -> dict[str, Any]:
    """Config values that the weights determine (context size, encoding size, layers, K, ...)."""
    return OFFICIAL_LAYOUTS.get(arch).infer(state)


# ---------------------------------------------------------------------------------------------
# Loading and saving


def load_official(
    source: str | Path | Mapping[str, Any],
    arch: str | None = None,
    trust_pickle: bool = False,
    prior: str | None = None,
    prior_checkpoint: str | Path | Mapping[str, Any] | None = None,
    **config: Any,
) -> nn.Module:
    """A reference checkpoint (path or state dict) -> an eval-mode policy with its weights.

    NaviBridger: `prior` is the reference's `prior_policy` (gaussian, handcraft, cvae); the cVAE prior's
    weights are a second file, `prior_checkpoint` (the reference's `{"net", "ema"}` file, a state dict or
    a .safetensors file), loaded strictly.
    """
    import dataclasses

    from strnet.config import CONFIGS
    from strnet.models.policy import build_policy

    state, where = read_state_dict(source, trust_pickle=trust_pickle)
    detected = detect_arch(state)
    if detected is None:
        sample = ", ".join(list(state)[:5])
        raise CheckpointError(f"{where}: not a {known_layouts()} checkpoint (first keys: {sample})")
    if arch is not None and arch != detected:
        raise CheckpointError(f"{where}: asked for arch={arch!r}, but the file is a {detected} checkpoint")
    # prior / prior_checkpoint are the keys of a policy that samples from a prior (NaviBridger).
    if "prior_policy" not in {f.name for f in dataclasses.fields(CONFIGS[detected])} and (prior is not None or prior_checkpoint is not None):
        raise CheckpointError(f"{where}: prior and prior_checkpoint belong to NaviBridger, but the file is a {detected} checkpoint")
    if prior is not None:
        config["prior_policy"] = prior
    if isinstance(prior_checkpoint, (str, Path)):
        config["prior_checkpoint"] = str(prior_checkpoint)
    layout = OFFICIAL_LAYOUTS.get(detected)
    inferred = layout.infer(state)
    for key, value in config.items():
        if key in inferred and not _agrees(key, inferred[key], value):
            raise CheckpointError(f"{where}: {key}={value!r} was given, but the file has {key}={inferred[key]!r}")
    merged = {**inferred, **config}
    if layout.resolve is not None:
        layout.resolve(state, merged, where)
    policy = build_policy(detected, **merged)
    if isinstance(prior_checkpoint, Mapping):
        from strnet.models.navibridger import load_cvae_weights

        if policy.prior.module is None:
            raise CheckpointError(f"{where}: a prior_checkpoint was given for the {policy.prior.name} prior, which has no network")
        load_cvae_weights(policy.prior.module, prior_checkpoint)
    unused = {k: v for k, v in state.items() if UNUSED_KEY.search(k)}
    weights = {k: v for k, v in state.items() if k not in unused}
    _check_layout(policy, weights, where, merged)
    policy.load_state_dict(weights, strict=False)
    policy.official_unused = unused
    return policy.eval()


def _normalise(value: Any) -> Any:
    return list(value) if isinstance(value, (list, tuple)) else value


def _agrees(key: str, inferred: Any, given: Any) -> bool:
    """Whether an explicit config value agrees with the one read off the weights."""
    if key == "K_list" and isinstance(given, (list, tuple)):
        # The reference builds block i with K_list[i] for i < gnn_layers and ignores the rest, and its
        # YAML lists more (strnetnew.yaml: K_list [8, 4, 2, 1] with gnn_layers 2): only that prefix counts.
        return [int(k) for k in given[: len(inferred)]] == list(inferred)
    return _normalise(inferred) == _normalise(given)


def _check_layout(policy: nn.Module, weights: Mapping[str, torch.Tensor], where: str, config: Mapping[str, Any]) -> None:
    expected = {k: v for k, v in policy.state_dict().items() if k not in EXTENSION_KEYS}
    missing = [k for k in expected if k not in weights]
    unexpected = [k for k in weights if k not in expected]
    mismatched = [k for k in expected if k in weights and tuple(weights[k].shape) != tuple(expected[k].shape)]
    if not (missing or unexpected or mismatched):
        return
    lines = [f"{where} does not match a {policy.arch} policy with config {dict(config)}:"]
    for k in mismatched[:5]:
        lines.append(f"  shape of {k}: expected {tuple(expected[k].shape)}, found {tuple(weights[k].shape)}")
    for k in missing[:5]:
        lines.append(f"  missing {k} (expected shape {tuple(expected[k].shape)})")
    for k in unexpected[:5]:
        lines.append(f"  unexpected {k} (shape {tuple(weights[k].shape)})")
    counts = f"{len(mismatched)} mismatched, {len(missing)} missing, {len(unexpected)} unexpected"
    lines.append(f"  ({counts}; the file looks like {detect_arch(weights) or 'an unknown architecture'} with {infer_config_safe(weights)})")
    raise CheckpointError("\n".join(lines))


def infer_config_safe(state: Mapping[str, torch.Tensor]) -> dict[str, Any]:
    arch = detect_arch(state)
    try:
        return infer_config(state, arch) if arch else {}
    except KeyError as error:
        return {"incomplete": str(error)}


def official_state_dict(policy: nn.Module) -> "OrderedDict[str, torch.Tensor]":
    """The policy's weights in the reference layout, unused reference keys included, in reference order."""
    own = OrderedDict((k, v.detach().cpu()) for k, v in policy.state_dict().items() if k not in EXTENSION_KEYS)
    unused = dict(getattr(policy, "official_unused", {}) or {})
    layout = OFFICIAL_LAYOUTS.get(policy.arch)
    out: "OrderedDict[str, torch.Tensor]" = OrderedDict()
    trunks = list(layout.trunk_prefixes)
    template = layout.template_prefixes
    keys = list(own)
    for i, key in enumerate(keys):
        if template and key.startswith(template[1]) and not any(k.startswith(template[0]) for k in out):
            layer0 = template[1] + "layers.0."
            for name in [k for k in keys if k.startswith(layer0)]:
                unused_key = template[0] + name[len(layer0):]
                out[unused_key] = unused.get(unused_key, torch.zeros_like(own[name]))
        out[key] = own[key]
        for prefix in trunks:
            is_last_of_trunk = key.startswith(prefix) and (i + 1 == len(keys) or not keys[i + 1].startswith(prefix))
            if is_last_of_trunk:
                features = own[prefix + "_conv_head.weight"].shape[0]
                out[prefix + "_fc.weight"] = unused.get(prefix + "_fc.weight", torch.zeros(1000, features))
                out[prefix + "_fc.bias"] = unused.get(prefix + "_fc.bias", torch.zeros(1000))
    return out


def save_official(policy: nn.Module, path: str | Path) -> Path:
    """Write the policy as a flat reference-layout state dict (`torch.save`), atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    torch.save(official_state_dict(policy), buffer)
    atomic_write_bytes(path, buffer.getvalue())
    return path


# The architectures register their layouts beside their builders.
from strnet.models import policy as _policy  # noqa: E402,F401
