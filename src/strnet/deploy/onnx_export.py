"""Export a policy as ONNX graphs, one per step of the encoder factorisation (docs/design.md, "Public API").

`export_onnx(policy, out_dir)` writes, each with a dynamic batch axis:
  obs_trunk.onnx       frames (N, 3, H, W)                         -> obs_tokens (N, D)
  goal_trunk.onnx      current (B, 3*goal_frames, H, W), goal (B, 3, H, W) -> goal_tokens (B, D)
  fusion.onnx          obs_tokens (B, c+1, D), goal_tokens (B, D) [, goal_mask (B,) int64] -> cond (B, D')
  noise_predictor.onnx sample (B, L, 2), timestep (B,) int64, cond (B, D) -> noise (B, L, 2)   (NoMaD, STRNet)
  film_biases.onnx     timestep (T,) int64, cond (T, D) -> bias_0 .. bias_{n-1} (T, C_i)      (NoMaD, STRNet)
  noise_predictor_biased.onnx  sample (B, L, 2), bias_0 .. bias_{n-1} (1, C_i) -> noise       (NoMaD, STRNet)
  action_head.onnx     cond (B, 32) -> waypoints (B, L, 2 or 4)                               (ViNT)
  distance_head.onnx   cond (B, D') -> distance (B, 1)
  bridge_denoiser.onnx sample (B, L, 2), sigma (B,) float32, cond (B, D) -> denoised (B, L, 2)   (NaviBridger)
  bridge_film_biases.onnx  sigma (S,), cond (S, D) -> bias_0 .. bias_{n-1} (S, C_i)           (NaviBridger)
  bridge_denoiser_biased.onnx  sample (B, L, 2), sigma (B,), bias_0 .. (1, C_i) -> denoised   (NaviBridger)
  states_head.onnx     cond (B, D) -> class_probs (B, class_num), coords (B, L, 2)   (NaviBridger, handcraft prior)
  cvae_frames.onnx     obs_img (B, 3(c+1), H, W) -> frame_features (B, 512)          (NaviBridger, cvae prior)
  cvae_decoder.onnx    frame_features (B, 512), latent (B, latent_dim) -> prior (B, L, 2)  (NaviBridger, cvae prior)
and `strnet_onnx.yaml` with the policy config, the action range, the DDPM schedule and `preprocessing`
(what a caller in any language must do: RGB order, the resize / crop rule, ImageNet mean / std, the
frame order, the goal-mask convention 1 = masked, how waypoints become metres), so that the
onnxruntime backend (onnx_backend.py) can sample without PyTorch. Each graph carries the same
`preprocessing` as JSON in its metadata (`strnet.preprocessing`), and its batch axis has a name
that says what it counts (`DYNAMIC_AXES`: frames, batch, samples, timesteps, sigmas). The EfficientNet trunks switch to
plain swish first (`export_friendly`, numerically identical). ViNT's fusion has no mask input.
`film_biases` and `noise_predictor_biased` split the noise predictor as strnet's deployment sampler does
(cached_sampler.py): the FiLM biases of the UNet's residual blocks once per control step, then the UNet
with its 1-D convolutions as matrix products; the onnxruntime backend samples with them and keeps
`noise_predictor` for `sample_reference`.

NaviBridger's graphs are one evaluation of the bridge's preconditioned denoiser
D(x, sigma) = c_skip x + c_out F(c_in x, 250 ln sigma, cond) (unclamped; the sampler clamps), the same split
into FiLM biases per sigma and a biased denoiser (CachedBridgeSampler's caching), and what the prior needs:
the states head (handcraft) or the cVAE decoder in two parts, the frames' share of its first layer
(`cvae_frames`, once per control step) and the rest (`cvae_decoder`, per sample). The metadata carries the
sampling schedule `sigmas` (float32 values, final 0) so that the backend's Heun sampler (onnx_backend.py)
evaluates the denoiser at exactly the sigmas PyTorch does.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any

METADATA_FILE = "strnet_onnx.yaml"
OPSET = 18
# The readable name of each graph's dynamic axis 0 (every input and output that has it).
DYNAMIC_AXES = {
    "obs_trunk": "frames", "goal_trunk": "batch", "fusion": "batch", "noise_predictor": "samples",
    "film_biases": "timesteps", "noise_predictor_biased": "samples", "action_head": "batch", "distance_head": "batch",
    "bridge_denoiser": "samples", "bridge_film_biases": "sigmas", "bridge_denoiser_biased": "samples", "states_head": "batch",
    "cvae_frames": "batch", "cvae_decoder": "samples",
}
# The output names of each graph (the FiLM-bias graphs: bias_0 .. bias_{n-1}, set at export).
GRAPH_OUTPUTS = {
    "obs_trunk": ["obs_tokens"], "goal_trunk": ["goal_tokens"], "fusion": ["cond"], "noise_predictor": ["noise"],
    "noise_predictor_biased": ["noise"], "action_head": ["waypoints"], "distance_head": ["distance"],
    "bridge_denoiser": ["denoised"], "bridge_denoiser_biased": ["denoised"], "states_head": ["class_probs", "coords"],
    "cvae_frames": ["frame_features"], "cvae_decoder": ["prior"],
}
FILM_GRAPHS = ("film_biases", "bridge_film_biases")  # one output per UNet residual block
BIASED_GRAPHS = ("noise_predictor_biased", "bridge_denoiser_biased")  # FiLM biases in, (1, C_i) each


def preprocessing_metadata(config) -> dict[str, Any]:
    """What a non-Python caller needs to turn camera frames into inputs and outputs into metres."""
    from strnet.data.image import IMAGENET_MEAN, IMAGENET_STD

    width, height = (int(v) for v in config.image_size)
    return {
        "image_layout": f"float32 (N, 3, {height}, {width}), channels R, G, B (true RGB order, not BGR)",
        "image_size": [width, height],
        "resize": "bicubic to image_size",
        "crop": "training: the largest centred 4:3 window before the resize (strnet's deployment default); "
                "the reference navigate.py and NavDP's servers resize the whole frame without a crop",
        "scale": "pixel / 255",
        "mean": list(IMAGENET_MEAN),
        "std": list(IMAGENET_STD),
        "normalise": "(pixel / 255 - mean[c]) / std[c]",
        "context": f"{int(config.context_size) + 1} frames, oldest first; obs_trunk encodes each frame, fusion takes them stacked",
        "goal_mask": "int64 (B,): 1 = goal masked (explore, the goal image is ignored), 0 = goal used",
        "waypoints": "noise_predictor output x in [-1, 1] -> deltas (x + 1) / 2 * (action_max - action_min) + action_min, "
                     "cumulative sum over the L waypoints; normalised units, (x forward, y left)",
        "metres": "waypoint * max_v / frame_rate of the robot (robot.yaml; reference max_v 0.2 m/s, frame_rate 4 Hz: 0.05 m per unit)",
        "distance": "distance_head output: temporal distance to the goal in waypoint spacings (categories)",
    }


def _annotate(path: Path, axis_name: str, preprocessing: dict[str, Any]) -> None:
    """Name the dynamic axis 0 and attach the preprocessing as graph metadata, in place."""
    import json

    import onnx

    model = onnx.load(str(path))
    graph = model.graph
    symbols = {
        value.type.tensor_type.shape.dim[0].dim_param
        for value in (*graph.input, *graph.output)
        if value.type.tensor_type.shape.dim and value.type.tensor_type.shape.dim[0].dim_param
    }
    for value in (*graph.input, *graph.output, *graph.value_info):
        for dim in value.type.tensor_type.shape.dim:
            if dim.dim_param in symbols:
                dim.dim_param = axis_name
    del model.metadata_props[:]
    for key, value in (("strnet.preprocessing", json.dumps(preprocessing)), ("strnet.dynamic_axis", axis_name)):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    model.doc_string = f"strnet {path.stem}; axis 0 '{axis_name}'; preprocessing in metadata 'strnet.preprocessing'"
    onnx.save(model, str(path))


class _ExportFunctional:
    """torch.nn.functional with adaptive 3-D average pooling expressed as fixed-kernel pooling.

    Neither ONNX exporter converts `adaptive_avg_pool3d`; when every output size divides its input
    size (STRNet's multi-resolution pooling of a 16x16 map to 16, 8 and 4) it equals `avg_pool3d`
    with kernel = stride = input // output, which exports. Other sizes are an error, not a silent
    approximation.
    """

    def __init__(self, functional) -> None:
        self._functional = functional

    def __getattr__(self, name: str):
        return getattr(self._functional, name)

    def adaptive_avg_pool3d(self, x, output_size):
        sizes = x.shape[-3:]
        if any(int(s) % int(o) for s, o in zip(sizes, output_size)):
            raise ValueError(f"ONNX export: adaptive pooling {tuple(sizes)} -> {tuple(output_size)} has no fixed-kernel equivalent")
        kernel = tuple(int(s) // int(o) for s, o in zip(sizes, output_size))
        return self._functional.avg_pool3d(x, kernel_size=kernel, stride=kernel)


@contextlib.contextmanager
def _exportable_strnet_pooling():
    import strnet.models.strnet as strnet_module

    original = strnet_module.F
    strnet_module.F = _ExportFunctional(original)
    try:
        yield
    finally:
        strnet_module.F = original


# Each graph is one query of the policy, by name (the graphs a policy has: `Capabilities.export_graphs`).
GRAPH_QUERIES = {
    "obs_trunk": lambda policy: policy.encode_observations,
    "goal_trunk": lambda policy: policy.encode_goals,
    "fusion": lambda policy: policy.fuse,
    "noise_predictor": lambda policy: policy.predict_noise,
    "film_biases": lambda policy: lambda timestep, cond: tuple(policy.noise_pred_net.film_biases(timestep, cond)),
    "action_head": lambda policy: policy.predict_actions,
    "distance_head": lambda policy: policy.predict_distance,
    "bridge_denoiser": lambda policy: lambda sample, sigma, cond: policy.denoise(sample, sigma, cond)[1],
    "bridge_film_biases": lambda policy: lambda sigma, cond: tuple(policy.noise_pred_net.film_biases(_network_time(sigma), cond)),
    "states_head": lambda policy: policy.predict_states,
    "cvae_frames": lambda policy: policy.prior.module.frame_features,
    "cvae_decoder": lambda policy: policy.prior.module.decode_features,
}


def _network_time(sigma):
    from strnet.models.navibridger import network_time

    return network_time(sigma)


def _biased_module(name: str, policy):
    """The UNet with its FiLM biases given and its convolutions as matrix products (cached_sampler.py)."""
    from strnet.deploy.cached_sampler import BiasedBridgeDenoiser, BiasedUnet, matmul_unet

    unet = matmul_unet(policy.noise_pred_net)
    if name == "noise_predictor_biased":
        return BiasedUnet(unet)
    return BiasedBridgeDenoiser(unet, policy.config.sigma_max, policy.config.sigma_data)


def _graph_modules(policy) -> dict[str, Any]:
    """{graph name: module whose forward is that query}, in the order of the policy's export graphs."""
    from torch import nn

    class Query(nn.Module):
        """One policy query as a module's forward (the policy's parameters are shared). Up to three
        inputs; the exporter passes as many as the graph has (fusion: two without a goal mask). A query
        bound to a module outside the policy's tree (the cVAE prior's) registers that module too, so its
        weights are the graph's parameters."""

        def __init__(self, query) -> None:
            super().__init__()
            self.policy = policy
            owner = getattr(query, "__self__", None)
            if isinstance(owner, nn.Module) and owner is not policy:
                self.owner = owner
            self.query = query

        def forward(self, a, b=None, c=None):
            return self.query(*(x for x in (a, b, c) if x is not None))

    graphs = _require_graphs(policy)
    return {name: _biased_module(name, policy) if name in BIASED_GRAPHS else Query(GRAPH_QUERIES[name](policy)) for name in graphs}


def _require_graphs(policy) -> tuple[str, ...]:
    graphs = policy.capabilities.export_graphs
    if not graphs:
        what = "" if getattr(policy.config, "navigation", True) else (
            " (it is not a navigation policy but a network trained for one: export the policy that uses it)")
        raise ValueError(f"the {policy.arch} model has no ONNX graphs (its Capabilities.export_graphs is empty){what}")
    return graphs


@contextlib.contextmanager
def _quiet():
    """The dynamo exporter prints progress lines and warnings; keep the CLI's output readable."""
    import io
    import logging
    import warnings

    loggers = [logging.getLogger(name) for name in ("torch.onnx", "torch._export", "torch.export", "onnxscript")]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.ERROR)
    try:
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        for logger, level in zip(loggers, levels):
            logger.setLevel(level)


def example_inputs(policy, batch: int = 2) -> dict[str, dict[str, Any]]:
    """Example input tensors of every graph, by graph name (also used by the parity test)."""
    import torch

    config = policy.config
    w, h = config.image_size
    c = config.context_size
    d, cond_dim = policy.token_size, policy.condition_size
    graphs = policy.capabilities.export_graphs
    g = torch.Generator().manual_seed(0)
    inputs: dict[str, dict[str, Any]] = {
        "obs_trunk": {"frames": torch.randn(batch * (c + 1), 3, h, w, generator=g)},
        "goal_trunk": {"current": torch.randn(batch, 3 * config.goal_frames, h, w, generator=g), "goal": torch.randn(batch, 3, h, w, generator=g)},
        "fusion": {"obs_tokens": torch.randn(batch, c + 1, d, generator=g), "goal_tokens": torch.randn(batch, d, generator=g)},
        "distance_head": {"cond": torch.randn(batch, cond_dim, generator=g)},
    }
    if "action_head" in graphs:
        inputs["action_head"] = {"cond": torch.randn(batch, cond_dim, generator=g)}
    if policy.capabilities.goal_masking:
        inputs["fusion"]["goal_mask"] = torch.tensor([0, 1] * (batch // 2) + [0] * (batch % 2), dtype=torch.int64)
    if "noise_predictor" in graphs:
        inputs["noise_predictor"] = {
            "sample": torch.randn(batch, config.len_traj_pred, 2, generator=g),
            "timestep": torch.arange(batch, dtype=torch.int64) % config.num_diffusion_iters,
            "cond": torch.randn(batch, cond_dim, generator=g),
        }
        inputs["film_biases"] = {k: inputs["noise_predictor"][k] for k in ("timestep", "cond")}
        with torch.no_grad():
            biases = policy.noise_pred_net.film_biases(torch.zeros(1, dtype=torch.int64), torch.randn(1, cond_dim, generator=g))
        inputs["noise_predictor_biased"] = {"sample": inputs["noise_predictor"]["sample"], **bias_inputs(biases)}
    if "bridge_denoiser" in graphs:
        # Sigmas the sampler evaluates, the first one (sigma_max - 1e-4, where c_in x cancels most) included.
        sigmas = policy.sampler_sigmas().flip(0)
        sigma = sigmas[torch.arange(batch) % len(sigmas)].contiguous()
        inputs["bridge_denoiser"] = {
            "sample": torch.randn(batch, config.len_traj_pred, 2, generator=g), "sigma": sigma,
            "cond": torch.randn(batch, cond_dim, generator=g),
        }
        inputs["bridge_film_biases"] = {k: inputs["bridge_denoiser"][k] for k in ("sigma", "cond")}
        with torch.no_grad():
            biases = policy.noise_pred_net.film_biases(_network_time(sigma[:1]), torch.randn(1, cond_dim, generator=g))
        inputs["bridge_denoiser_biased"] = {"sample": inputs["bridge_denoiser"]["sample"],
                                            "sigma": sigma[:1].expand(batch).contiguous(), **bias_inputs(biases)}
    if "states_head" in graphs:
        inputs["states_head"] = {"cond": torch.randn(batch, cond_dim, generator=g)}
    if "cvae_frames" in graphs:
        cvae = policy.prior.module
        inputs["cvae_frames"] = {"obs_img": torch.randn(batch, 3 * (c + 1), h, w, generator=g)}
        inputs["cvae_decoder"] = {"frame_features": torch.randn(batch, cvae.HIDDEN, generator=g),
                                  "latent": torch.randn(batch, cvae.latent_dim, generator=g)}
    return inputs


def bias_inputs(biases) -> dict[str, Any]:
    """The FiLM biases [(1, C_i)] as the named inputs bias_0 .. of `noise_predictor_biased` (and the
    named outputs of `film_biases`)."""
    return {f"bias_{i}": bias for i, bias in enumerate(biases)}


def export_onnx(policy, out_dir: str | os.PathLike, optimize: bool = True) -> dict[str, Path]:
    """Write the graphs and the metadata YAML; returns {graph name: path}.

    `optimize` runs the exporter's graph optimiser (constant folding, fusions): slower to export,
    faster to run.
    """
    import copy

    import torch
    import yaml

    _require_graphs(policy)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    policy = copy.deepcopy(policy).cpu().eval()
    for trunk in policy.trunks():
        trunk.export_friendly()
    modules = _graph_modules(policy)
    outputs = dict(GRAPH_OUTPUTS)
    inputs = example_inputs(policy)
    preprocessing = preprocessing_metadata(policy.config)
    paths: dict[str, Path] = {}
    for name, module in modules.items():
        args = inputs[name]
        path = out_dir / f"{name}.onnx"
        batch = torch.export.Dim("batch", min=1, max=4096)
        arguments, dynamic = tuple(args.values()), tuple({0: batch} for _ in args)
        if name in FILM_GRAPHS:
            outputs[name] = list(bias_inputs(policy.noise_pred_net.residual_blocks()))
        if name in BIASED_GRAPHS:
            # One sample batch (and its sigmas); the biases stay (1, C_i) and broadcast over it.
            leading = [k for k in ("sample", "sigma") if k in args]
            biases = [args[k] for k in args if k not in leading]
            arguments = (*(args[k] for k in leading), biases)
            dynamic = (*({0: batch} for _ in leading), [None] * len(biases))
        # The dynamo exporter: the TorchScript one cannot keep STRNet's pooling and roll sizes static
        # under a dynamic batch axis.
        with torch.no_grad(), _exportable_strnet_pooling(), _quiet():
            torch.onnx.export(
                module, arguments, str(path), input_names=list(args), output_names=outputs[name],
                dynamic_shapes=dynamic, opset_version=OPSET, dynamo=True, external_data=False, optimize=optimize,
            )
        _annotate(path, DYNAMIC_AXES[name], preprocessing)
        paths[name] = path
    config = policy.config.to_dict()
    metadata: dict[str, Any] = {
        "arch": policy.arch, "config": config, "graphs": {k: p.name for k, p in paths.items()}, "opset": OPSET,
        "dynamic_axes": {k: DYNAMIC_AXES[k] for k in paths}, "preprocessing": preprocessing,
    }
    metadata.update(SAMPLER_METADATA.get(policy.capabilities.sampler, lambda _: {})(policy))
    (out_dir / METADATA_FILE).write_text(yaml.safe_dump(metadata, sort_keys=False))
    return paths


def _action_range(policy) -> dict[str, Any]:
    return {"action_min": [float(v) for v in policy.action_min], "action_max": [float(v) for v in policy.action_max]}


def _ddpm_metadata(policy) -> dict[str, Any]:
    scheduler = policy.noise_scheduler
    return {**_action_range(policy), "alphas_cumprod": [float(v) for v in scheduler.alphas_cumprod],
            "timesteps": [int(t) for t in scheduler.timesteps]}


def _bridge_metadata(policy) -> dict[str, Any]:
    """The Heun bridge sampler's settings; `sigmas` are the float32 schedule values (written exactly as doubles)."""
    config = policy.config
    return {**_action_range(policy), "sigmas": [float(v) for v in policy.sigmas], "prior_policy": config.prior_policy,
            "sigma_max": float(config.sigma_max), "churn_step_ratio": float(config.churn_step_ratio),
            "guidance": float(config.guidance), "clip_denoised": bool(config.clip_denoised)}


# What the backend's sampler reads from strnet_onnx.yaml, by `Capabilities.sampler` (regression: nothing).
SAMPLER_METADATA = {"ddpm": _ddpm_metadata, "bridge": _bridge_metadata}
