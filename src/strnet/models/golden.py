"""Compact golden fixtures: proof that the policies compute what the reference code computes.

A compact fixture (`golden_fixtures/*.safetensors`, rule `compact-v1`, docs/design.md "Golden
fixtures") stores no weights and no images. It stores the reference config, the reference state
dict's `(key, shape, dtype)` list, the seeds, a few small inputs, checksums and the outputs that the
reference implementation computed (float32, eval mode, CPU, one thread). This module regenerates the
weights and inputs from the seeds, checks the regeneration against the stored checksums, loads the
weights with `load_official` and compares our outputs with the stored ones at atol = rtol = 1e-4.

Regeneration (`regenerate_state_dict`): one generator per key, seeded with
crc32(f"{seed}:{key}"), so a key's value does not depend on the others; the draw depends on the
key's last name component (`leaf`); every drawn value is rounded to float16 and back. Integer keys
are zeros and the transformers' positional tables keep their sinusoid (`positional_table`).
Inputs (`regenerate_inputs`): one generator seeded with `input_seed`, drawing the observation
frames, the goal image and (diffusion policies) the noisy sample in that order.

Sampling traces are checked teacher-forced (`trace_comparisons`): each step's noise prediction starts
from the stored state of the step before, and the scheduler step is applied to the stored noise, so a
1e-6 difference in one step is not amplified by the later ones (at t = 9 the x0 estimate divides the
noise by sqrt(alphas_cumprod[9]) ~ 1/300).

`selftest()` (CLI: `strnet models --selftest`) runs every fixture of every registered policy; a
registered policy without a fixture is a failure, so a new architecture brings its fixture.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import zlib
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import torch

RULE = "compact-v1"
FIXTURE_DIR = Path(__file__).resolve().parent / "golden_fixtures"
TOLERANCE = {"atol": 1e-4, "rtol": 1e-4}
# The fixtures' fixed inputs (not drawn): two diffusion timesteps, goal mask 0 for sample 0, 1 for sample 1.
TIMESTEP = (3, 7)
GOAL_MASK = (0, 1)
# EfficientNet's own BatchNorms (`_bn0`, `_blocks.N._bn1`, ...; only ViNT keeps BatchNorm in its trunks).
EFFICIENTNET_RUNNING_VAR = re.compile(r"\._bn\d+\.running_var$")


class GoldenMismatch(ValueError):
    """A fixture that cannot be read or whose regenerated weights/inputs disagree with its checksums."""


@dataclass(frozen=True)
class GoldenFile:
    """One compact fixture: its metadata (strings) and tensors."""

    path: Path
    metadata: Mapping[str, str]
    tensors: Mapping[str, torch.Tensor]

    @property
    def name(self) -> str:
        return self.path.stem

    @property
    def model(self) -> str:
        return self.metadata["model"]

    @property
    def kind(self) -> str:
        return self.metadata["kind"]

    @property
    def config(self) -> dict[str, Any]:
        """The reference constructor arguments plus `image_size` [W, H]."""
        return json.loads(self.metadata["config"])

    @property
    def keys(self) -> list[tuple[str, list[int], str]]:
        """The reference state dict as `(key, shape, dtype)`, in the order the reference trainer saves it."""
        return [(k, list(shape), dtype) for k, shape, dtype in json.loads(self.metadata["keys"])]

    def seed(self, name: str) -> int:
        return int(self.metadata[f"{name}_seed"])


def fixture_names() -> list[str]:
    """The shipped fixtures, e.g. ['nomad_default', 'nomad_trace', ...]."""
    return sorted(p.stem for p in FIXTURE_DIR.glob("*.safetensors"))


def read_golden(name_or_path: str | Path) -> GoldenFile:
    """A shipped fixture by name (`strnet_default`) or any compact fixture file by path."""
    from safetensors import safe_open

    path = Path(name_or_path)
    if path.suffix != ".safetensors":
        path = FIXTURE_DIR / f"{name_or_path}.safetensors"
    if not path.is_file():
        raise FileNotFoundError(
            f"golden fixture {path} not found; the shipped ones are {fixture_names()} in {FIXTURE_DIR} "
            "(an installation without them is incomplete: reinstall strnet)"
        )
    with safe_open(str(path), framework="pt") as handle:
        metadata = dict(handle.metadata() or {})
        tensors = {k: handle.get_tensor(k) for k in handle.keys()}
    if not metadata.get("rule", "").startswith(RULE):
        raise GoldenMismatch(f"{path}: rule {metadata.get('rule')!r} is not {RULE!r}; this module regenerates {RULE} only")
    missing = [k for k in ("model", "kind", "config", "keys", "weight_seed", "input_seed") if k not in metadata]
    if missing:
        raise GoldenMismatch(f"{path}: metadata lacks {missing}")
    return GoldenFile(path, metadata, tensors)


# ---------------------------------------------------------------------------------------------
# Regeneration


def positional_table(length: int, dim: int) -> torch.Tensor:
    """The reference sinusoid (1, length, dim) in float32: sin on even, cos on odd dims, base 10000."""
    position = torch.arange(0, length, dtype=torch.float).unsqueeze(1)
    frequency = torch.exp(torch.arange(0, dim, 2).float() * (-math.log(10000.0) / dim))
    table = torch.zeros(length, dim)
    table[:, 0::2] = torch.sin(position * frequency)
    table[:, 1::2] = torch.cos(position * frequency)
    return table.unsqueeze(0)


def regenerate_weight(key: str, shape: list[int], dtype: str, seed: int) -> torch.Tensor:
    """The value of one reference key under rule compact-v1."""
    if "int" in dtype:
        return torch.zeros(shape, dtype=torch.int64)  # num_batches_tracked
    leaf = key.rsplit(".", 1)[-1]
    if leaf == "pos_enc":
        if len(shape) != 3 or shape[0] != 1:
            raise GoldenMismatch(f"{key}: a positional table has shape [1, L, D], the fixture says {shape}")
        return positional_table(shape[1], shape[2])  # not drawn and not rounded
    g = torch.Generator().manual_seed(zlib.crc32(f"{seed}:{key}".encode("utf-8")))
    if leaf == "running_var":
        # U[0.25, 0.75) keeps a deep eval-mode BatchNorm trunk input-dependent; elsewhere U[0.5, 1.5).
        low, width = (0.25, 0.5) if EFFICIENTNET_RUNNING_VAR.search(key) else (0.5, 1.0)
        value = low + width * torch.rand(shape, generator=g)
    elif leaf == "scale_weights":
        value = 0.5 + torch.rand(shape, generator=g)
    elif leaf == "running_mean":
        value = 0.1 * torch.randn(shape, generator=g)
    elif leaf.endswith("bias"):
        value = 0.05 * torch.randn(shape, generator=g)
    elif leaf == "weight" and len(shape) == 1:
        value = 1 + 0.05 * torch.randn(shape, generator=g)  # norm scales
    elif leaf.endswith("weight") and len(shape) >= 2:
        fan_in = math.prod(shape) // shape[0]
        value = torch.randn(shape, generator=g) * max(0.05, 1 / math.sqrt(fan_in))
    else:
        raise GoldenMismatch(f"{key} (shape {shape}): rule {RULE} has no case for a key named {leaf!r}")
    return value.to(torch.float16).to(torch.float32)


def regenerate_state_dict(keys: list[tuple[str, list[int], str]], seed: int) -> "OrderedDict[str, torch.Tensor]":
    """The whole reference state dict (unused `_fc` / `sa_layer` keys included), in key order."""
    return OrderedDict((key, regenerate_weight(key, shape, dtype, seed)) for key, shape, dtype in keys)


def regenerate_inputs(golden: GoldenFile) -> dict[str, torch.Tensor]:
    """obs_img (2, 3*(c+1), H, W), goal_img (2, 3, H, W), and for the diffusion policies sample (2, 8, 2),
    timestep (2,); NoMaD also input_goal_mask (2,). Which optional inputs exist follows the file."""
    if golden.model == "navibridger":
        return regenerate_bridge_inputs(golden)
    config = golden.config
    width, height = config["image_size"]
    g = torch.Generator().manual_seed(golden.seed("input"))
    inputs = {
        "obs_img": torch.randn(2, 3 * (config["context_size"] + 1), height, width, generator=g),
        "goal_img": torch.randn(2, 3, height, width, generator=g),
    }
    if "input.sample" in golden.tensors:
        inputs["sample"] = torch.randn(tuple(golden.tensors["input.sample"].shape), generator=g)
        inputs["timestep"] = torch.tensor(TIMESTEP)
    if "input.input_goal_mask" in golden.tensors:
        inputs["input_goal_mask"] = torch.tensor(GOAL_MASK)
    return inputs


# NaviBridger's fixed inputs (not drawn): the UNet's non-integer times, the denoiser's and the loss's sigmas.
BRIDGE_FIXED = {
    "timestep": torch.tensor([-248.5, 358.75]),
    "sigma": torch.tensor([0.37, 4.2]),
    "loss.sigma": torch.tensor([0.0, 7.0]),
}
CVAE_LATENT_SEED, CVAE_EPS_SEED = 4, 6


def regenerate_bridge_inputs(golden: GoldenFile) -> dict[str, torch.Tensor]:
    """The NaviBridger inputs, drawn from one generator (input_seed) in the fixture's order: images, UNet
    sample, denoiser x and x_T, loss x_0 / x_T / noise, then the handcraft states or the cVAE action; the
    cVAE latent and reparameterisation noise come from generators of their own. B and L follow the file."""
    config = golden.config
    width, height = config["image_size"]
    b, length, _ = golden.tensors["input.sample"].shape
    g = torch.Generator().manual_seed(golden.seed("input"))
    inputs = {
        "obs_img": torch.randn(b, 3 * (config["context_size"] + 1), height, width, generator=g),
        "goal_img": torch.randn(b, 3, height, width, generator=g),
    }
    for name in ("sample", "x_t", "x_T"):
        inputs[name] = torch.randn(b, length, 2, generator=g)
    inputs["loss.x_start"] = torch.rand(b, length, 2, generator=g) * 2 - 1
    inputs["loss.x_T"] = torch.randn(b, length, 2, generator=g)
    inputs["loss.noise"] = torch.randn(b, length, 2, generator=g)
    if "input.handcraft.class_probs" in golden.tensors:
        rows = golden.tensors["input.handcraft.class_probs"].shape[0]
        inputs["handcraft.class_probs"] = torch.softmax(0.5 * torch.randn(rows, config["class_num"], generator=g), dim=-1)
        inputs["handcraft.coords"] = 1.5 * torch.randn(rows, length, 2, generator=g)
    if "input.cvae.naction" in golden.tensors:
        inputs["cvae.naction"] = torch.rand(b, length, 2, generator=g) * 2 - 1
        latent = config["latent_dim"]
        inputs["cvae.latent"] = torch.randn(b, latent, generator=torch.Generator().manual_seed(CVAE_LATENT_SEED))
        inputs["cvae.eps"] = torch.randn(b, latent, generator=torch.Generator().manual_seed(CVAE_EPS_SEED))
    inputs.update({k: v.clone() for k, v in BRIDGE_FIXED.items()})
    inputs["input_goal_mask"] = torch.tensor(GOAL_MASK)
    inputs["trace.samples_per_input"] = golden.tensors["input.trace.samples_per_input"].clone()
    return inputs


def check_regeneration(golden: GoldenFile, state: Mapping[str, torch.Tensor], inputs: Mapping[str, torch.Tensor]) -> None:
    """Raise GoldenMismatch naming every key whose sum, and every input whose values, disagree with the file."""
    problems = []
    sums = golden.tensors["check.weight_sums"]
    if len(sums) != len(state):
        problems.append(f"{len(state)} keys regenerated, the file has {len(sums)} weight sums")
    for (key, value), expected in zip(state.items(), sums.tolist()):
        found = float(value.sum(dtype=torch.float64))
        if not math.isclose(found, expected, rel_tol=1e-9, abs_tol=1e-6):
            problems.append(f"weight sum of {key}: expected {expected!r}, regenerated {found!r}")
    for name, check in (("obs_img", "check.obs_img_head"), ("goal_img", "check.goal_img_head")):
        head = inputs[name].flatten()[: golden.tensors[check].numel()]
        if not torch.equal(head, golden.tensors[check]):
            problems.append(f"{name}: its first values differ from {check}")
    for name, value in inputs.items():
        stored = golden.tensors.get(f"input.{name}")
        if stored is not None and not torch.equal(stored, value):
            problems.append(f"input.{name}: regenerated {value.tolist()} but the file stores {stored.tolist()}")
    if problems:
        shown = "\n  ".join(problems[:10])
        raise GoldenMismatch(f"{golden.path}: regeneration under {RULE} disagrees ({len(problems)} problem(s)):\n  {shown}")


def load_golden_policy(golden: GoldenFile) -> tuple[torch.nn.Module, dict[str, torch.Tensor]]:
    """(eval-mode policy with the fixture's regenerated weights, regenerated inputs), both checked."""
    from strnet.models.official import load_official

    state = regenerate_state_dict(golden.keys, golden.seed("weight"))
    inputs = regenerate_inputs(golden)
    check_regeneration(golden, state, inputs)
    if golden.model != "navibridger":
        return load_official(state, arch=golden.model, **golden.config), inputs
    from strnet.config import CONFIGS

    names = {f.name for f in dataclasses.fields(CONFIGS["navibridger"])}
    config = {k: v for k, v in golden.config.items() if k in names}  # drops model_type, vision_encoder
    prior_state = None
    if "prior_keys" in golden.metadata:
        prior_keys = [(k, list(shape), dtype) for k, shape, dtype in json.loads(golden.metadata["prior_keys"])]
        prior_state = regenerate_state_dict(prior_keys, golden.seed("weight"))
        check_weight_sums(golden, prior_state, "check.prior_weight_sums")
    return load_official(state, arch="navibridger", prior_checkpoint=prior_state, **config), inputs


def check_weight_sums(golden: GoldenFile, state: Mapping[str, torch.Tensor], name: str) -> None:
    sums = golden.tensors[name]
    problems = [] if len(sums) == len(state) else [f"{len(state)} keys regenerated, the file has {len(sums)} sums in {name}"]
    for (key, value), expected in zip(state.items(), sums.tolist()):
        found = float(value.sum(dtype=torch.float64))
        if not math.isclose(found, expected, rel_tol=1e-9, abs_tol=1e-6):
            problems.append(f"weight sum of {key}: expected {expected!r}, regenerated {found!r}")
    if problems:
        raise GoldenMismatch(f"{golden.path}: regeneration under {RULE} disagrees:\n  " + "\n  ".join(problems[:10]))


# ---------------------------------------------------------------------------------------------
# Comparison


@dataclass(frozen=True)
class Comparison:
    """One output against its stored reference value.

    `share` is max |ours - reference| / (atol + rtol * |reference|): the part of the tolerance used
    (ok when <= 1).
    """

    name: str
    max_abs: float
    share: float

    @property
    def ok(self) -> bool:
        return self.share <= 1.0


def compare(name: str, actual: torch.Tensor, expected: torch.Tensor) -> Comparison:
    if tuple(actual.shape) != tuple(expected.shape):
        raise GoldenMismatch(f"{name}: shape {tuple(actual.shape)}, the reference has {tuple(expected.shape)}")
    diff = (actual.detach().double() - expected.double()).abs()
    bound = TOLERANCE["atol"] + TOLERANCE["rtol"] * expected.double().abs()
    return Comparison(name, float(diff.max()), float((diff / bound).max()))


def _encoder(mask: Callable[[Mapping[str, torch.Tensor]], Any]):
    def output(policy, inputs, stored):
        return policy.encode(inputs["obs_img"], inputs["goal_img"], mask(inputs))

    return output


# How each stored forward output is computed. The heads take the reference's own condition
# (output.vision_encoder) so that a difference points at the module that causes it.
FORWARD_OUTPUTS: dict[str, Callable[[Any, Mapping[str, torch.Tensor], Mapping[str, torch.Tensor]], torch.Tensor]] = {
    "output.vision_encoder": _encoder(lambda inputs: inputs.get("input_goal_mask")),
    "output.vision_encoder_mask00": _encoder(lambda inputs: torch.zeros(2, dtype=torch.int64)),
    "output.vision_encoder_mask11": _encoder(lambda inputs: torch.ones(2, dtype=torch.int64)),
    "output.noise_pred_net": lambda policy, inputs, stored: policy.predict_noise(
        inputs["sample"], inputs["timestep"], stored["output.vision_encoder"]
    ),
    "output.dist_pred_net": lambda policy, inputs, stored: policy.predict_distance(stored["output.vision_encoder"]),
    "output.dist_pred": lambda policy, inputs, stored: policy(inputs["obs_img"], inputs["goal_img"])[0],
    "output.action_pred": lambda policy, inputs, stored: policy(inputs["obs_img"], inputs["goal_img"])[1],
}


@torch.no_grad()
def forward_comparisons(policy, golden: GoldenFile, inputs: Mapping[str, torch.Tensor]) -> list[Comparison]:
    """Every `output.*` of a forward fixture."""
    results = []
    for name in sorted(k for k in golden.tensors if k.startswith("output.")):
        if name not in FORWARD_OUTPUTS:
            raise GoldenMismatch(f"{golden.path}: no rule for computing {name}")
        results.append(compare(name, FORWARD_OUTPUTS[name](policy, inputs, golden.tensors), golden.tensors[name]))
    return results


def trace_steps(golden: GoldenFile) -> int:
    return sum(1 for k in golden.tensors if re.fullmatch(r"trace\.step\d+\.eps", k))


def initial_sample(golden: GoldenFile) -> tuple[torch.Tensor, torch.Generator]:
    """(x_init, the generator after drawing it): the trace's start, drawn from its seed as the reference did."""
    generator = torch.Generator().manual_seed(golden.seed("trace"))
    x = torch.randn(tuple(golden.tensors["trace.step0.eps"].shape), generator=generator)
    return x, generator


@torch.no_grad()
def trace_comparisons(policy, golden: GoldenFile, inputs: Mapping[str, torch.Tensor]) -> list[Comparison]:
    """A DDPM sampling trace, teacher-forced (see the module docstring).

    - `trace.cond`: our condition of sample 0 (goal mask 0 where the model takes one);
    - per step i: eps predicted from the stored previous state (step 0: x_init from the trace seed)
      against `trace.step{i}.eps`, and the scheduler applied to the stored eps against `.x_prev`
      (the step noise comes from the same generator, which diffusers uses only for t > 0);
    - the waypoints of the stored final state against `trace.waypoints`.
    """
    t = golden.tensors
    mask = inputs.get("input_goal_mask")
    cond = policy.encode(inputs["obs_img"][:1], inputs["goal_img"][:1], None if mask is None else mask[:1])
    results = [compare("trace.cond", cond.expand_as(t["trace.cond"]), t["trace.cond"])]
    scheduler = policy.noise_scheduler
    x, generator = initial_sample(golden)
    for i in range(trace_steps(golden)):
        step = int(t[f"trace.step{i}.t"])
        if step != int(scheduler.timesteps[i]):
            raise GoldenMismatch(f"{golden.path}: step {i} is at t={step}, our scheduler is at t={int(scheduler.timesteps[i])}")
        eps = policy.predict_noise(x, torch.tensor(step), t["trace.cond"])
        results.append(compare(f"trace.step{i}.eps", eps, t[f"trace.step{i}.eps"]))
        out = scheduler.step(t[f"trace.step{i}.eps"], torch.tensor(step), x, generator=generator)
        results.append(compare(f"trace.step{i}.x_prev", out.prev_sample, t[f"trace.step{i}.x_prev"]))
        x = t[f"trace.step{i}.x_prev"]
    results.append(compare("trace.waypoints", policy.waypoints_from_normalized(x), t["trace.waypoints"]))
    return results


# ---------------------------------------------------------------------------------------------
# NaviBridger (kind "forward+trace"): heads, denoiser internals, drift, loss, priors, bridge trace


def _navibridger():
    from strnet.models import navibridger

    return navibridger


def _bridge_denoise(policy, inputs, stored):
    return policy.denoise(stored["input.x_t"], inputs["sigma"], stored["output.vision_encoder"])


def _bridge_scalings(index: int):
    def output(policy, inputs, stored):
        return _navibridger().bridge_scalings(inputs["sigma"], policy.config.sigma_max, policy.config.sigma_data)[index]

    return output


def _bridge_drift(policy, inputs, stored):
    """(ode, sde, g^2) at (x_t, sigma) with the stored denoised output, clamped as the sampler clamps it."""
    from strnet.models.navibridger import ode_drift, sde_drift

    x, sigma = inputs["x_t"], inputs["sigma"]
    denoised = stored["output.denoise.denoised"].clamp(-1, 1)
    sde, g2 = sde_drift(x, sigma, denoised)
    return ode_drift(x, sigma, denoised, inputs["x_T"], policy.config.sigma_max, policy.config.guidance), sde, g2


def _bridge_loss(name: str):
    def output(policy, inputs, stored):
        terms = policy.bridge_losses(inputs["loss.x_start"], inputs["loss.sigma"], inputs["loss.x_T"], inputs["loss.noise"],
                                     stored["output.vision_encoder"])
        return terms[name]

    return output


def _bridge_prior(policy, inputs, stored):
    """The stand-alone prior sample: handcraft from the stored states with torch seed prior_seed and numpy
    seed prior_numpy_seed; cvae from the stored latent."""
    return _handcraft_prior(policy, inputs)[0] if policy.prior.name == "handcraft" else policy.prior.module.decode(
        inputs["obs_img"], inputs["cvae.latent"])


def _handcraft_prior(policy, inputs, golden_seeds: tuple[int, int] = (4, 5)):
    import numpy as np

    record: dict = {}
    prior = policy.prior.from_states(inputs["handcraft.class_probs"], inputs["handcraft.coords"],
                                     torch.Generator().manual_seed(golden_seeds[0]), np.random.RandomState(golden_seeds[1]), record)
    return prior, record


def _handcraft_draw(name: str):
    def output(policy, inputs, stored):
        value = torch.as_tensor(_handcraft_prior(policy, inputs)[1][name])
        return value[:, None] if name == "positions" else value

    return output


def _cvae_loss(name: str):
    def output(policy, inputs, stored):
        terms = policy.prior.module.losses(inputs["obs_img"], inputs["cvae.naction"], inputs["cvae.eps"], CVAE_ANNEAL)
        return terms[name]

    return output


CVAE_ANNEAL = 0.05  # the fixture's anneal factor before its cVAE loss call

FORWARD_OUTPUTS.update({
    "output.states_pred_net.class_probs": lambda policy, inputs, stored: policy.predict_states(stored["output.vision_encoder"])[0],
    "output.states_pred_net.coords": lambda policy, inputs, stored: policy.predict_states(stored["output.vision_encoder"])[1],
    "output.denoise.c_skip": _bridge_scalings(0),
    "output.denoise.c_out": _bridge_scalings(1),
    "output.denoise.c_in": _bridge_scalings(2),
    "output.denoise.timestep": lambda policy, inputs, stored: _navibridger().network_time(inputs["sigma"]),
    "output.denoise.model_output": lambda policy, inputs, stored: _bridge_denoise(policy, inputs, stored)[0],
    "output.denoise.denoised": lambda policy, inputs, stored: _bridge_denoise(policy, inputs, stored)[1],
    "output.drift.ode": lambda policy, inputs, stored: _bridge_drift(policy, inputs, stored)[0],
    "output.drift.sde": lambda policy, inputs, stored: _bridge_drift(policy, inputs, stored)[1],
    "output.drift.sde_gt2": lambda policy, inputs, stored: _bridge_drift(policy, inputs, stored)[2],
    **{f"output.loss.{k}": _bridge_loss(k) for k in ("x_t", "denoised", "weights", "mse", "xs_mse")},
    "output.prior": _bridge_prior,
    **{f"output.handcraft.{k}": _handcraft_draw(k) for k in ("category", "angle", "length", "h", "positions")},
    **{f"output.cvae.{k}": _cvae_loss(k) for k in ("loss", "rec_loss", "kl_loss", "post_mean", "post_std")},
    "output.cvae.anneal_factor_after": lambda policy, inputs, stored: torch.tensor(
        _navibridger().next_anneal_factor(CVAE_ANNEAL), dtype=torch.float64),
})


def bridge_trace_setup(policy, golden: GoldenFile, inputs: Mapping[str, torch.Tensor]):
    """(cond (BS, D), observation stacks (BS, ...) or None, trace generator, numpy generator or None) as the
    trace drew them: cond = the reference encoder output repeated per sample (repeat_interleave)."""
    import numpy as np

    s = int(inputs["trace.samples_per_input"])
    cond = golden.tensors["output.vision_encoder"].repeat_interleave(s, 0)
    obs = inputs["obs_img"].repeat_interleave(s, 0) if policy.prior.needs_observations else None
    rng = np.random.RandomState(golden.seed("trace_numpy")) if "trace_numpy_seed" in golden.metadata else None
    return cond, obs, torch.Generator().manual_seed(golden.seed("trace")), rng


@torch.no_grad()
def bridge_trace_comparisons(policy, golden: GoldenFile, inputs: Mapping[str, torch.Tensor]) -> list[Comparison]:
    """The Heun bridge trace, teacher-forced: every denoiser call starts from the stored state before it and
    every state update from the stored denoised values, so no error carries from one step to the next.
    The prior sample (x_T) and the step noise are drawn from the trace seed as the reference drew them."""
    from strnet.models.navibridger import ode_drift, sde_drift

    t = golden.tensors
    cfg = policy.config
    results = [compare("trace.sigmas", policy.sigmas.cpu(), t["trace.sigmas"]),
               compare("trace.nfe", torch.tensor(policy.nfe), t["trace.nfe"])]
    cond, obs, generator, rng = bridge_trace_setup(policy, golden, inputs)
    if policy.prior.name == "handcraft":
        record: dict = {}
        probs, coords = policy.predict_states(cond)
        x_T = policy.prior.from_states(probs, coords, generator, rng, record)
        record["positions"] = record["positions"][:, None]
        results += [compare(f"trace.prior.{k}", torch.as_tensor(record[k]), t[f"trace.prior.{k}"])
                    for k in ("category", "angle", "length", "h", "positions")]
    else:
        if policy.prior.name == "cvae":
            latent_head = t["check.trace_latent_head"]
            state = generator.get_state()
            latent = torch.randn(cond.shape[0], cfg.latent_dim, generator=generator).flatten()[: latent_head.numel()]
            results.append(compare("check.trace_latent_head", latent, latent_head))
            generator.set_state(state)
        x_T = policy.sample_prior(cond, obs, generator, rng)
    results.append(compare("trace.x_T", x_T, t["trace.x_T"]))
    x_T = t["trace.x_T"]
    sigmas, x = t["trace.sigmas"], x_T
    n = x.shape[0]
    noise_heads = []

    def call(prefix: str, x_in: torch.Tensor, sigma: torch.Tensor) -> None:
        model_output, denoised = policy.denoise(x_in, sigma.expand(n), cond)
        results.append(compare(f"{prefix}.model_output", model_output, t[f"{prefix}.model_output"]))
        results.append(compare(f"{prefix}.denoised", denoised.clamp(-1, 1), t[f"{prefix}.denoised"]))

    for i in range(len(sigmas) - 1):
        sigma, sigma_next = sigmas[i], sigmas[i + 1]
        step = f"trace.step{i}"
        sigma_hat = (sigma_next - sigma) * cfg.churn_step_ratio + sigma
        call(f"{step}.churn", x, sigma)
        d_1, g2 = sde_drift(x, sigma, t[f"{step}.churn.denoised"])
        dt = sigma_hat - sigma
        noise = torch.randn(x.shape, generator=generator)
        noise_heads.append(noise.flatten()[:16])
        x_churn = x + d_1 * dt + noise * (dt.abs() ** 0.5) * g2.sqrt()
        results.append(compare(f"{step}.x_churn", x_churn, t[f"{step}.x_churn"]))
        x_churn = t[f"{step}.x_churn"]
        call(f"{step}.heun1", x_churn, sigma_hat)
        d = ode_drift(x_churn, sigma_hat, t[f"{step}.heun1.denoised"], x_T, cfg.sigma_max, cfg.guidance)
        dt = sigma_next - sigma_hat
        if sigma_next == 0:
            x_next = x_churn + d * dt
        else:
            x_2 = x_churn + d * dt
            call(f"{step}.heun2", x_2, sigma_next)
            d_2 = ode_drift(x_2, sigma_next, t[f"{step}.heun2.denoised"], x_T, cfg.sigma_max, cfg.guidance)
            x_next = x_churn + (d + d_2) / 2 * dt
        results.append(compare(f"{step}.x_next", x_next, t[f"{step}.x_next"]))
        x = t[f"{step}.x_next"]
    results.append(compare("check.trace_noise_head", torch.stack(noise_heads), t["check.trace_noise_head"]))
    results.append(compare("trace.x0", x.clamp(-1, 1), t["trace.x0"]))
    results.append(compare("trace.waypoints", policy.waypoints_from_normalized(t["trace.x0"]), t["trace.waypoints"]))
    return results


@torch.no_grad()
def bridge_free_running(policy, golden: GoldenFile, inputs: Mapping[str, torch.Tensor]) -> list[Comparison]:
    """The same trace run free from the seeds: prior, then the sampler, each state against the stored one."""
    t = golden.tensors
    cond, obs, generator, rng = bridge_trace_setup(policy, golden, inputs)
    x_T = policy.sample_prior(cond, obs, generator, rng)
    states: dict[str, torch.Tensor] = {}
    x0 = policy.sample_normalized(cond, x_T, generator, on_step=lambda i, r: states.update(
        {f"trace.step{i}.{k}": v for k, v in r.items()}))
    results = [compare("free.trace.x_T", x_T, t["trace.x_T"])]
    results += [compare(f"free.{k}", v, t[k]) for k, v in states.items()]
    results.append(compare("free.trace.x0", x0, t["trace.x0"]))
    results.append(compare("free.trace.waypoints", policy.waypoints_from_normalized(x0), t["trace.waypoints"]))
    return results


def bridge_comparisons(policy, golden: GoldenFile, inputs: Mapping[str, torch.Tensor]) -> list[Comparison]:
    return [*forward_comparisons(policy, golden, inputs), *bridge_trace_comparisons(policy, golden, inputs),
            *bridge_free_running(policy, golden, inputs)]


CHECKS = {"forward": forward_comparisons, "trace": trace_comparisons, "forward+trace": bridge_comparisons}


Loader = Callable[[str], tuple[Any, Mapping[str, torch.Tensor], GoldenFile]]


def check_fixture(name_or_path: str | Path, load: Loader | None = None) -> list[Comparison]:
    """Regenerate, load and compare one fixture; raises GoldenMismatch when regeneration fails.

    `load(name) -> (policy, inputs, fixture)` replaces the loading (a test suite passes its cache)."""
    if load is not None:
        policy, inputs, golden = load(str(name_or_path))
    else:
        golden = read_golden(name_or_path)
        policy, inputs = load_golden_policy(golden)
    if golden.kind not in CHECKS:
        raise GoldenMismatch(f"{golden.path}: unknown kind {golden.kind!r}; known: {sorted(CHECKS)}")
    return CHECKS[golden.kind](policy, golden, inputs)


def selftest(archs: list[str] | None = None, load: Loader | None = None) -> dict[str, list[Comparison]]:
    """Every shipped fixture of every registered policy (or of `archs`).

    Raises:
        GoldenMismatch when a registered policy has no fixture.
    """
    from strnet.models.policy import list_policies

    archs = list_policies() if archs is None else archs
    by_model: dict[str, list[str]] = {}
    for name in fixture_names():
        by_model.setdefault(read_golden(name).model, []).append(name)
    missing = [a for a in archs if a not in by_model]
    if missing:
        raise GoldenMismatch(f"no golden fixture for the registered policies {missing} in {FIXTURE_DIR}")
    return {name: check_fixture(name, load) for arch in archs for name in by_model[arch]}
