"""NaviBridger: a denoising diffusion bridge from a prior action to the action (Ren et al., CVPR 2025,
"Prior Does Matter"; docs/design.md, "NaviBridger").

The policy is NoMaD's encoder, 1-D UNet and distance head unchanged, plus a states head, driven as a
DDBM bridge (Zhou et al. 2024) in its VE form instead of DDPM. With T = sigma_max, the bridge
marginal between the clean actions x_0 and the prior sample x_T is

    x_sigma = (sigma^2/T^2) x_T + (1 - sigma^2/T^2) x_0 + sigma sqrt(1 - sigma^2/T^2) eps,

the denoiser is D(x, sigma) = c_skip x + c_out F(c_in x, 250 ln sigma, cond) (the network F never
sees x_T), training minimises (1/sigma^2 + 1/sigma_data^2) |D - x_0|^2, and sampling integrates the
probability-flow ODE from x_T with Heun steps on the Karras schedule, each preceded by a stochastic
"churn" sub-step. The prior x_T is Gaussian noise, a rule-based parabola from the states head
(`handcraft`) or the decoder of a conditional VAE on the raw frames (`cvae`, its own network and
checkpoint, not part of the policy's state dict).

Everything below reproduces the reference's float32 arithmetic, expression by expression where the
rounding matters (near sigma = T the factor 1 - sigma^2/T^2 is about 2e-5).
"""

from __future__ import annotations

import dataclasses
import io
import math
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from strnet.config import Capabilities, CVAEPriorConfig, NaviBridgerConfig
from strnet.models import diffusion
from strnet.models.handcraft_prior import HandcraftRule
from strnet.models.official import OFFICIAL_LAYOUTS, CheckpointError, OfficialLayout, State
from strnet.models.policy import NOMAD_TEMPLATE, POLICIES, VISION_TRUNKS, NavPolicy, build_nomad_encoder, infer_nomad_encoder, infer_unet
from strnet.registry import Registry

# The reference's training sigma sampler draws integer indices 0 .. num_timesteps - 1 and uses them as
# sigma; num_timesteps is the KarrasDenoiser's constructor default, never set from the config.
TRAIN_SIGMA_COUNT = 10
SCHEDULE_OFFSET = 1e-4  # the schedule starts at sigma_max - 1e-4, the drift uses sigma_max itself
LOG_OFFSET = 1e-44  # c_noise = 250 ln(sigma + 1e-44); float32 turns it into the denormal 9.8e-45
# c_noise at sigma = 0 as the reference computes it in float32, 250 ln(9.809e-45). With denormals flushed
# to zero (the trainer's CPU setting) the sum would be 0 and its log -inf, and 0 * F(-inf) is NaN.
ZERO_SIGMA_TIME = -25333.256

PRIORS: Registry[Callable[[NaviBridgerConfig], "Prior"]] = Registry("NaviBridger prior (prior_policy)")


# ---------------------------------------------------------------------------------------------
# The VE bridge (cov_xy = 0, c = 1, sigma_data_end = sigma_data)


def _per_sample(value: torch.Tensor, ndim: int) -> torch.Tensor:
    """(B,) or () -> broadcastable against a (B, ...) tensor of `ndim` dims."""
    return value.reshape(value.shape + (1,) * (ndim - value.ndim))


def karras_sigmas(steps: int, sigma_min: float, sigma_max: float, rho: float) -> torch.Tensor:
    """The sampling schedule (steps + 1,): Karras et al.'s rho-spaced sigmas from sigma_max - 1e-4 down to
    sigma_min, computed in float32 from a linspace as the reference does, then a final 0."""
    ramp = torch.linspace(0, 1, steps)
    low, high = sigma_min ** (1 / rho), (sigma_max - SCHEDULE_OFFSET) ** (1 / rho)
    sigmas = (high + ramp * (low - high)) ** rho
    return torch.cat([sigmas, sigmas.new_zeros(1)])


def bridge_scalings(sigma: torch.Tensor, sigma_max: float, sigma_data: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(c_skip, c_out, c_in) of the VE bridge preconditioning, each shaped like sigma.

    A = (sigma/T)^4 s^2 + (1 - sigma^2/T^2)^2 s^2 + sigma^2 (1 - sigma^2/T^2), c_in = A^-1/2,
    c_skip = (1 - sigma^2/T^2) s^2 / A, c_out = ((sigma/T)^4 s^4 + s^2 sigma^2 (1 - sigma^2/T^2))^1/2 c_in.
    """
    s2 = sigma_data**2
    keep = 1 - sigma**2 / sigma_max**2
    a = sigma**4 / sigma_max**4 * s2 + keep**2 * s2 + sigma**2 * keep
    c_in = 1 / a**0.5
    c_skip = keep * s2 / a
    c_out = ((sigma / sigma_max) ** 4 * (s2 * s2) + s2 * sigma**2 * keep) ** 0.5 * c_in
    return c_skip, c_out, c_in


def network_time(sigma: torch.Tensor) -> torch.Tensor:
    """The UNet's time input c_noise(sigma) = 250 ln(sigma + 1e-44): not an integer, negative below 1."""
    time = 250.0 * torch.log(sigma + LOG_OFFSET)
    return torch.where(sigma > 0, time, torch.full_like(time, ZERO_SIGMA_TIME))


def bridge_sample(x0: torch.Tensor, x_T: torch.Tensor, sigma: torch.Tensor, noise: torch.Tensor, sigma_max: float) -> torch.Tensor:
    """x0, x_T, noise (B, L, 2), sigma (B,) -> x_sigma (B, L, 2), with sigma clipped to at most T."""
    t = _per_sample(torch.clamp(sigma, max=sigma_max), x0.ndim)
    std = t * torch.sqrt(1 - t**2 / sigma_max**2)
    mean = t**2 / sigma_max**2 * x_T + (1 - t**2 / sigma_max**2) * x0
    return mean + std * noise


def loss_weights(sigma: torch.Tensor, sigma_data: float) -> torch.Tensor:
    """The reference's "karras" weight 1/sigma^2 + 1/sigma_data^2 (B,); non-finite (sigma = 0) -> 0."""
    weights = sigma**-2 + 1.0 / sigma_data**2
    return torch.where(torch.isfinite(weights), weights, torch.zeros_like(weights))


def ode_drift(x: torch.Tensor, sigma: torch.Tensor, denoised: torch.Tensor, x_T: torch.Tensor, sigma_max: float, guidance: float = 1.0) -> torch.Tensor:
    """dx/dsigma of the bridge's probability-flow ODE: -sigma [(D - x)/sigma^2 - w (x_T - x)/(T^2 - sigma^2)].

    sigma is a scalar or per sample (B,); x, denoised, x_T are (B, L, 2)."""
    s2 = _per_sample(sigma**2, x.ndim)
    toward_data = (denoised - x) / s2
    toward_end = (x_T - x) / (_per_sample(torch.ones_like(sigma) * sigma_max**2, x.ndim) - s2)
    return -0.5 * _per_sample(2 * sigma, x.ndim) * (toward_data - guidance * toward_end)


def sde_drift(x: torch.Tensor, sigma: torch.Tensor, denoised: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The churn sub-step's drift -2 sigma (D - x)/sigma^2 and its squared diffusion g^2 = 2 sigma."""
    g2 = 2 * sigma
    return -_per_sample(g2, x.ndim) * ((denoised - x) / _per_sample(sigma**2, x.ndim)), g2


Denoiser = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
NetworkFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]  # (c_in x, sigma (B,), cond) -> F


def heun_bridge_sample(
    denoiser: Denoiser,
    x_T: torch.Tensor,
    sigmas: torch.Tensor,
    sigma_max: float,
    churn_step_ratio: float,
    guidance: float = 1.0,
    generator: torch.Generator | None = None,
    on_step: Callable[[int, dict[str, torch.Tensor]], None] | None = None,
) -> torch.Tensor:
    """Integrate the bridge from x_T (N, L, 2) over `sigmas` (schedule with its final 0); -> x_0 clamped to [-1, 1].

    `denoiser(x, sigma (N,))` is the clamped denoiser. Step i: a churn sub-step from sigma_i to
    sigma_hat = sigma_i + r (sigma_{i+1} - sigma_i) along the SDE drift with fresh noise (one draw of
    `generator` per step, the sampler's only draw), then a Heun step to sigma_{i+1} (Euler into 0).
    `on_step(i, {"x_churn", "x_next"})` sees every step.
    """
    x = x_T
    n = x.shape[0]
    sigmas = sigmas.to(x.device)
    for i in range(len(sigmas) - 1):
        sigma, sigma_next = sigmas[i], sigmas[i + 1]
        record: dict[str, torch.Tensor] = {}
        if churn_step_ratio > 0:
            sigma_hat = (sigma_next - sigma) * churn_step_ratio + sigma
            d_1, g2 = sde_drift(x, sigma, denoiser(x, sigma.expand(n)))
            dt = sigma_hat - sigma
            gen_device = generator.device if generator is not None else x.device
            noise = torch.randn(x.shape, generator=generator, device=gen_device, dtype=x.dtype).to(x.device)
            x = x + d_1 * dt + noise * (dt.abs() ** 0.5) * g2.sqrt()
            record["x_churn"] = x
        else:
            sigma_hat = sigma
        d = ode_drift(x, sigma_hat, denoiser(x, sigma_hat.expand(n)), x_T, sigma_max, guidance)
        dt = sigma_next - sigma_hat
        if sigma_next == 0:
            x = x + d * dt
        else:
            x_2 = x + d * dt
            d_2 = ode_drift(x_2, sigma_next, denoiser(x_2, sigma_next.expand(n)), x_T, sigma_max, guidance)
            x = x + (d + d_2) / 2 * dt
        if on_step is not None:
            on_step(i, {**record, "x_next": x})
    return x.clamp(-1, 1)


# ---------------------------------------------------------------------------------------------
# Heads and the cVAE network


class StatesHead(nn.Module):
    """Condition (B, D) -> (class probabilities (B, class_num), end-point coordinates (B, L, 2)).

    Trained with the handcraft prior only: the classes are the direction bins of the last waypoint,
    the coordinates regress the normalised deltas."""

    def __init__(self, encoding_size: int, class_num: int, len_traj_pred: int) -> None:
        super().__init__()
        self.class_num, self.len_traj_pred = class_num, len_traj_pred
        self.network = nn.Sequential(
            nn.Linear(encoding_size, encoding_size // 4),
            nn.ReLU(),
            nn.Linear(encoding_size // 4, encoding_size // 16),
            nn.ReLU(),
            nn.Linear(encoding_size // 16, class_num + 2 * len_traj_pred),
        )

    def forward(self, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.network(cond)
        probs = torch.softmax(out[:, : self.class_num], dim=-1)
        return probs, out[:, self.class_num:].reshape(-1, self.len_traj_pred, 2)


class _ELUMLP(nn.Module):
    """Linear -> ELU, `layers` times, then Linear; the reference names the Sequential `model`."""

    def __init__(self, inputs: int, hidden: int, outputs: int, layers: int) -> None:
        super().__init__()
        modules: list[nn.Module] = [nn.Linear(inputs, hidden), nn.ELU()]
        for _ in range(layers - 1):
            modules += [nn.Linear(hidden, hidden), nn.ELU()]
        self.model = nn.Sequential(*modules, nn.Linear(hidden, outputs))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)


class ConditionalVAE(nn.Module):
    """The cVAE prior on the raw (ImageNet-normalised) observation stack, flattened, and no goal.

    encoder([obs, naction]) -> Normal(mean, clamp(softplus(.), 0.01, 10)) over `latent_dim`;
    decoder([obs, z]) -> naction (B, L, 2). Keys: encoder.model.*, decoder.model.* (the reference file's `net`).
    """

    HIDDEN = 512  # hard-coded in the reference
    STD_RANGE = (0.01, 10.0)

    def __init__(self, cond_dim: int, len_traj_pred: int = 8, latent_dim: int = 64, layer: int = 3, action_dim: int = 2) -> None:
        super().__init__()
        self.cond_dim, self.len_traj_pred, self.latent_dim, self.action_dim = cond_dim, len_traj_pred, latent_dim, action_dim
        actions = action_dim * len_traj_pred
        self.encoder = _ELUMLP(cond_dim + actions, self.HIDDEN, 2 * latent_dim, layer)
        self.decoder = _ELUMLP(cond_dim + latent_dim, self.HIDDEN, actions, layer)

    def posterior(self, obs_img: torch.Tensor, naction: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs_img (B, 3(c+1), H, W), naction (B, L, 2) -> posterior mean and std (B, latent_dim)."""
        out = self.encoder(torch.cat([obs_img.flatten(1), naction.flatten(1)], dim=-1))
        std = torch.clamp(F.softplus(out[..., self.latent_dim:]), *self.STD_RANGE)
        return out[..., : self.latent_dim], std

    def decode(self, obs_img: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        """obs_img (B, 3(c+1), H, W), latent (B, latent_dim) -> naction (B, L, 2)."""
        out = self.decoder(torch.cat([obs_img.flatten(1), latent], dim=-1))
        return out.reshape(-1, self.len_traj_pred, self.action_dim)

    def decode_shared(self, obs_img: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        """One observation stack (1, 3(c+1), H, W) and N latents (N, latent_dim) -> naction (N, L, 2): `decode` of the
        stack repeated N times, with the first layer's frame part (110,592 x 512 at the default, nearly all of the
        decoder's work) computed once instead of per sample. Equal to `decode` to float rounding."""
        return self.decode_features(self.frame_features(obs_img), latent)

    def frame_features(self, obs_img: torch.Tensor) -> torch.Tensor:
        """obs_img (B, 3(c+1), H, W) -> (B, 512): the decoder's first layer on the frames alone, bias included (the
        part that all latents of one stack share; the ONNX graph `cvae_frames`)."""
        first = self.decoder.model[0]
        return F.linear(obs_img.flatten(1), first.weight[:, : self.cond_dim], first.bias)

    def decode_features(self, frame_features: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        """frame_features (B or 1, 512), latent (B, latent_dim) -> naction (B, L, 2): the rest of the decoder (the ONNX
        graph `cvae_decoder`)."""
        hidden = frame_features + F.linear(latent, self.decoder.model[0].weight[:, self.cond_dim :])
        out = self.decoder.model[1:](hidden)
        return out.reshape(-1, self.len_traj_pred, self.action_dim)

    def losses(self, obs_img: torch.Tensor, naction: torch.Tensor, eps: torch.Tensor, anneal_factor: float) -> dict[str, torch.Tensor]:
        """The reference loss 10 MSE(reconstruction) + anneal_factor KL(q || N(0, I)); eps (B, latent_dim) is the
        reparameterisation noise. KL is summed over latent dims and averaged over the batch."""
        obs_img, naction = obs_img.float(), naction.float()
        mean, std = self.posterior(obs_img, naction)
        z = mean + eps * std
        rec_loss = F.mse_loss(self.decode(obs_img, z).flatten(1), naction.flatten(1)) * 10.0
        one, zero = torch.ones_like(std), torch.zeros_like(mean)
        kl = ((one + 1e-9).log() - (std + 1e-9).log() + (std.pow(2) + (zero - mean).pow(2)) / (2 * one.pow(2) + 1e-9) - 0.5)
        kl_loss = anneal_factor * kl.sum(-1).mean()
        return {"loss": rec_loss + kl_loss, "rec_loss": rec_loss, "kl_loss": kl_loss, "post_mean": mean, "post_std": std}


ANNEAL_STEP, ANNEAL_MAX = 1e-4, 0.1


def next_anneal_factor(factor: float) -> float:
    """The KL weight after one cVAE loss: +1e-4 per call, capped at 0.1 (starts at 0)."""
    factor += ANNEAL_STEP
    return ANNEAL_MAX if factor > ANNEAL_MAX else factor


def anneal_factor(calls: int) -> float:
    """The KL weight of the cVAE loss after `calls` earlier losses, summed in float64 as the reference does."""
    factor = 0.0
    for _ in range(min(calls, int(1.5 * ANNEAL_MAX / ANNEAL_STEP))):  # capped long before the loop ends
        factor = next_anneal_factor(factor)
    return factor


def cvae_input_size(config: NaviBridgerConfig) -> int:
    """The cVAE's condition: 3 (c+1) W H pixel values (110,592 at the default)."""
    width, height = config.image_size
    return 3 * (config.context_size + 1) * width * height


def read_cvae_checkpoint(source: str | Path | Mapping[str, Any]) -> dict[str, torch.Tensor]:
    """The cVAE's weights from the reference file `{"net": ..., "ema": ...}` (raw weights, which the reference
    samples with), a bare state dict, a .safetensors file, or what `strnet train -c cvae.yaml` wrote (its run
    folder, a checkpoint folder or its model.safetensors: the raw weights too); a `module.` prefix is removed."""
    if isinstance(source, Mapping):
        obj: Any = source
        where = "the given cVAE state dict"
    else:
        path = Path(source)
        where = str(path)
        if path.is_dir():
            from strnet.training import checkpoint as ckpt

            path = ckpt.resolve_checkpoint(path) / ckpt.MODEL_FILE
            where = str(path)
        if not path.is_file():
            raise FileNotFoundError(
                f"cVAE prior checkpoint not found: {path} (set prior_checkpoint, or diffuse_params.ckpt_path, to the file "
                "that `strnet train -c cvae.yaml` or the reference cVAE trainer wrote)"
            )
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            obj = load_file(str(path))
        else:
            obj = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(obj, Mapping) and "net" in obj and isinstance(obj["net"], Mapping):
        obj = obj["net"]
    if not isinstance(obj, Mapping) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ValueError(f"{where}: expected a cVAE checkpoint {{'net': state_dict, 'ema': ...}} or a state dict of tensors")
    state = dict(obj)
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module."):]: v for k, v in state.items()}
    if "loss_calls" in state and all(k.startswith("net.") for k in state if k != "loss_calls"):  # a CVAEPriorModel's
        state = {k[len("net."):]: v for k, v in state.items() if k != "loss_calls"}
    return state


def load_cvae_weights(net: ConditionalVAE, source: str | Path | Mapping[str, Any]) -> ConditionalVAE:
    """Load strictly, naming every missing, unexpected or mis-shaped key."""
    state = read_cvae_checkpoint(source)
    expected = net.state_dict()
    problems = [f"missing {k} (expected shape {tuple(v.shape)})" for k, v in expected.items() if k not in state]
    problems += [f"unexpected {k}" for k in state if k not in expected]
    problems += [
        f"shape of {k}: expected {tuple(v.shape)}, found {tuple(state[k].shape)}"
        for k, v in expected.items() if k in state and state[k].shape != v.shape
    ]
    if problems:
        raise ValueError(
            f"cVAE checkpoint {source if not isinstance(source, Mapping) else '(state dict)'} does not match a cVAE with "
            f"condition size {net.cond_dim} (3 (context_size+1) W H), latent_dim {net.latent_dim}, "
            f"len_traj_pred {net.len_traj_pred}:\n  " + "\n  ".join(problems[:8])
        )
    net.load_state_dict(state)
    return net


def save_cvae_checkpoint(net: ConditionalVAE, path: str | Path, ema_shadow: list[torch.Tensor] | None = None,
                         ema_decay: float = 0.99, ema_updates: int = 0) -> Path:
    """Write the reference layout `{"net": state_dict, "ema": {decay, num_updates, shadow_params, collected_params}}`
    atomically; without an EMA the shadow parameters are the raw ones."""
    from strnet.outputs import atomic_write_bytes

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    params = [p.detach().cpu().clone() for p in net.parameters()] if ema_shadow is None else [t.detach().cpu() for t in ema_shadow]
    payload = {
        "net": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "ema": {"decay": ema_decay, "num_updates": ema_updates, "shadow_params": params, "collected_params": None},
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    atomic_write_bytes(path, buffer.getvalue())
    return path


class CVAEPriorModel(nn.Module):
    """NaviBridger's cVAE prior as a model of its own, what `strnet train -c cvae.yaml` trains (the reference's
    `model_type: cvae`): the ConditionalVAE under `net` (its keys are the reference file's `net` with a `net.`
    prefix) and `loss_calls`, how many training losses it has computed. That count sets the KL weight (the
    reference's anneal factor, +1e-4 per loss up to 0.1) and travels with the checkpoint, so a resumed run
    continues the annealing exactly. `export_reference` writes the reference `{"net", "ema"}` file.
    """

    def __init__(self, config: CVAEPriorConfig) -> None:
        super().__init__()
        self.config = config
        self.net = ConditionalVAE(cvae_input_size(config), config.len_traj_pred, config.latent_dim, config.layer, config.action_dim)
        self.register_buffer("loss_calls", torch.zeros((), dtype=torch.int64))
        stats = config.action_stats
        self.register_buffer("action_min", torch.tensor(stats["min"], dtype=torch.float32), persistent=False)
        self.register_buffer("action_max", torch.tensor(stats["max"], dtype=torch.float32), persistent=False)

    @property
    def arch(self) -> str:
        return self.config.arch

    @property
    def capabilities(self):
        return self.config.capabilities

    def distance_output_layer(self) -> None:
        """No distance head (the trainer's distance-bias initialisation skips it)."""
        return None

    def training_losses(self, obs_img: torch.Tensor, naction: torch.Tensor, eps: torch.Tensor) -> dict[str, torch.Tensor]:
        """The reference cVAE loss on obs_img (B, 3(c+1), H, W), naction (B, L, 2), eps (B, latent_dim); in
        training mode it counts the call (the next loss's KL weight)."""
        out = self.net.losses(obs_img, naction, eps, anneal_factor(int(self.loss_calls)))
        if self.training:
            with torch.no_grad():
                self.loss_calls += 1
        return out

    @torch.no_grad()
    def evaluation_terms(self, obs_img: torch.Tensor, naction: torch.Tensor, generator: torch.Generator | None,
                         num_samples: int = 1) -> dict[str, torch.Tensor]:
        """Per-sample terms for offline evaluation: `cvae_rec_loss` (B,) (10 MSE of the reconstruction through
        the posterior, one reparameterisation draw), `cvae_kl` (B,) (KL to N(0, I), summed over latents), and
        `prior_waypoints` (B, num_samples, L, 2), the prior the policy would start its bridge from (z ~ N(0, I))."""
        obs_img, naction = obs_img.float(), naction.float()
        mean, std = self.net.posterior(obs_img, naction)
        z = mean + _randn(tuple(mean.shape), generator, mean) * std
        rec = 10.0 * ((self.net.decode(obs_img, z) - naction) ** 2).mean(dim=(1, 2))
        kl = (-(std + 1e-9).log() + (std**2 + mean**2) / (2 + 1e-9) - 0.5 + math.log(1 + 1e-9)).sum(-1)
        frames = obs_img.repeat_interleave(num_samples, dim=0)
        prior = self.net.decode(frames, _randn((frames.shape[0], self.net.latent_dim), generator, frames))
        deltas = diffusion.unnormalize_deltas(prior, self.action_min, self.action_max)
        waypoints = diffusion.deltas_to_waypoints(deltas).reshape(obs_img.shape[0], num_samples, self.net.len_traj_pred, -1)
        return {"cvae_rec_loss": rec, "cvae_kl": kl, "prior_waypoints": waypoints}

    def export_reference(self, path: str | Path, ema_weights: Mapping[str, torch.Tensor] | None = None, ema_updates: int = 0) -> Path:
        """Write the reference's cVAE file {"net": raw weights, "ema": torch_ema state with the EMA weights}."""
        shadow = None
        if ema_weights is not None:
            shadow = [ema_weights[f"net.{name}"] for name, _ in self.net.named_parameters()]
        return save_cvae_checkpoint(self.net, path, shadow, ema_decay=self.config.EMA_DECAY, ema_updates=ema_updates)


@POLICIES.register("navibridger_cvae")
def _build_cvae_prior(config: CVAEPriorConfig) -> CVAEPriorModel:
    return CVAEPriorModel(config)


# ---------------------------------------------------------------------------------------------
# Priors


class Prior:
    """x_T (N, L, 2) in normalised-delta units for N conditions. Each prior reads what it needs: the
    condition (handcraft, through the states head) or the raw observation stack (cvae)."""

    name = ""
    needs_observations = False
    export_graphs: tuple[str, ...] = ()  # the ONNX graphs (deploy/onnx_export.py) that sampling from this prior needs
    module: nn.Module | None = None  # a network of its own, moved with the policy, never trained with it

    def sample(self, policy: "NaviBridgerPolicy", cond: torch.Tensor, obs_img: torch.Tensor | None,
               generator: torch.Generator | None, rng: np.random.RandomState | None) -> torch.Tensor:
        raise NotImplementedError

    def sample_repeated(self, policy: "NaviBridgerPolicy", cond: torch.Tensor, obs_img: torch.Tensor | None, num_samples: int,
                        generator: torch.Generator | None, rng: np.random.RandomState | None) -> torch.Tensor:
        """x_T (num_samples, L, 2) for one condition (1, D) [and its stack (1, ...)], the same draws as `sample` of the
        condition repeated; a prior may share work between the samples (the cVAE's frame features)."""
        frames = None if obs_img is None else obs_img.repeat_interleave(num_samples, dim=0)
        return self.sample(policy, cond.repeat_interleave(num_samples, dim=0), frames, generator, rng)


def _randn(shape: tuple[int, ...], generator: torch.Generator | None, like: torch.Tensor) -> torch.Tensor:
    gen_device = generator.device if generator is not None else like.device
    return torch.randn(shape, generator=generator, device=gen_device, dtype=like.dtype).to(like.device)


@PRIORS.register("gaussian")
class GaussianPrior(Prior):
    name = "gaussian"

    def __init__(self, config: NaviBridgerConfig) -> None:
        self.shape = (config.len_traj_pred, 2)

    def sample(self, policy, cond, obs_img, generator, rng):
        return _randn((cond.shape[0], *self.shape), generator, cond)


@PRIORS.register("handcraft")
class HandcraftPrior(Prior):
    """The rule-based prior (handcraft_prior.py, shared with the onnxruntime backend): a direction class drawn
    from the states head's probabilities, an angle in that class's bin and a path length around the states
    head's end point (both with a spread that grows as the class probability falls), and a parabola through
    the origin and that end point.

    Kept as the reference computes it, defects included (docs/design.md lists them); the class comes from
    `torch.multinomial` on the torch generator, the other draws from numpy's legacy generator (`rng`).
    """

    name = "handcraft"
    export_graphs = ("states_head",)

    def __init__(self, config: NaviBridgerConfig) -> None:
        self.rule = HandcraftRule.from_config(config)

    def sample(self, policy, cond, obs_img, generator, rng):
        probs, coords = policy.predict_states(cond)
        return self.from_states(probs, coords, generator, rng).to(cond.device)

    def from_states(self, probs: torch.Tensor, coords: torch.Tensor, generator: torch.Generator | None,
                    rng: np.random.RandomState | None, record: dict[str, Any] | None = None) -> torch.Tensor:
        """probs (N, class_num), coords (N, L, 2) -> x_T (N, L, 2) float32 on the CPU.

        Per row: one `torch.multinomial` on `generator`, then normal (angle), normal (length) and uniform
        (vertex) on `rng`. Without `rng` one is seeded from a draw of `generator` first."""
        if rng is None:
            rng = np.random.RandomState(int(torch.randint(0, 2**31 - 1, (1,), generator=generator, device=_device(generator))))

        def category(p: np.ndarray) -> int:
            return int(torch.multinomial(torch.from_numpy(p).to(_device(generator)), 1, generator=generator).item())

        probs, coords = probs.detach().float().cpu().numpy(), coords.detach().float().cpu().numpy()
        return torch.from_numpy(self.rule.sample(probs, coords, category, rng, record))


def _device(generator: torch.Generator | None) -> torch.device:
    return generator.device if generator is not None else torch.device("cpu")


@PRIORS.register("cvae")
class CVAEPrior(Prior):
    """x_T = decoder([observation stack, z]) with z ~ N(0, I) (B, latent_dim); the raw (not EMA) weights."""

    name = "cvae"
    needs_observations = True
    export_graphs = ("cvae_frames", "cvae_decoder")

    def __init__(self, config: NaviBridgerConfig) -> None:
        self.module = ConditionalVAE(cvae_input_size(config), config.len_traj_pred, config.latent_dim, config.layer, config.action_dim)
        self.module.requires_grad_(False).eval()
        if config.prior_checkpoint:
            load_cvae_weights(self.module, config.prior_checkpoint)

    def sample(self, policy, cond, obs_img, generator, rng):
        if obs_img is None:
            raise ValueError("the cvae prior samples from the observation stack: pass obs_img (N, 3*(context_size+1), H, W)")
        if obs_img.shape[0] != cond.shape[0]:
            raise ValueError(f"cvae prior: {obs_img.shape[0]} observation stacks for {cond.shape[0]} conditions")
        latent = _randn((obs_img.shape[0], self.module.latent_dim), generator, obs_img)
        return self.module.decode(obs_img, latent)

    def sample_repeated(self, policy, cond, obs_img, num_samples, generator, rng):
        if obs_img is None:
            raise ValueError("the cvae prior samples from the observation stack: pass obs_img (1, 3*(context_size+1), H, W)")
        latent = _randn((num_samples, self.module.latent_dim), generator, obs_img)
        return self.module.decode_shared(obs_img, latent)


# ---------------------------------------------------------------------------------------------
# The policy


class NaviBridgerPolicy(NavPolicy):
    """NoMaD's modules (same keys) + `states_pred_net`; actions by the bridge sampler from `prior`.

    `prior` is a plain attribute, not a sub-module, so the state dict is the reference's 651 keys for
    every prior; a prior network (the cVAE) still follows `.to()`, and stays in eval mode and frozen.
    """

    def __init__(self, config: NaviBridgerConfig, vision_encoder: nn.Module) -> None:
        super().__init__(config, vision_encoder)
        self.noise_scheduler = None  # no DDPM here: the bridge below replaces it
        self.states_pred_net = StatesHead(config.encoding_size, config.class_num, config.len_traj_pred)
        self.prior: Prior = PRIORS.build(config.prior_policy, config)
        self.register_buffer("sigmas", karras_sigmas(config.num_diffusion_iters, config.sigma_min, config.sigma_max, config.rho), persistent=False)

    def _apply(self, fn, *args, **kwargs):
        super()._apply(fn, *args, **kwargs)
        if getattr(self, "prior", None) is not None and self.prior.module is not None:
            self.prior.module._apply(fn, *args, **kwargs)
        return self

    def train(self, mode: bool = True):
        super().train(mode)
        if getattr(self, "prior", None) is not None and self.prior.module is not None:
            self.prior.module.eval()
        return self

    @property
    def sampling_reads_frames(self) -> bool:
        return self.prior.needs_observations

    @property
    def capabilities(self) -> Capabilities:
        """The architecture's, with the ONNX graphs of this policy's prior only: the states head for handcraft, the cVAE
        decoder for cvae, neither for gaussian (`Prior.export_graphs`)."""
        declared = self.config.capabilities
        unused = {g for name in PRIORS.names() for g in PRIORS.get(name).export_graphs} - set(self.prior.export_graphs)
        return dataclasses.replace(declared, export_graphs=tuple(g for g in declared.export_graphs if g not in unused))

    @property
    def nfe(self) -> int:
        """Network evaluations per sample: 3N - 1 with churn, 2N - 1 without."""
        n = self.config.num_diffusion_iters
        return (3 if self.config.churn_step_ratio > 0 else 2) * n - 1

    def predict_states(self, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """cond (B, D) -> class probabilities (B, class_num), coordinates (B, L, 2)."""
        return self.states_pred_net(cond)

    def denoise(self, x: torch.Tensor, sigma: torch.Tensor, cond: torch.Tensor,
                network_fn: NetworkFn | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """x (B, L, 2), sigma (B,), cond (B, D) -> (network output F, denoised c_skip x + c_out F), unclamped.

        `network_fn(c_in x, sigma, cond)` replaces the UNet call F(c_in x, c_noise(sigma), cond) (the deployment
        sampler passes one that computes the same output faster)."""
        c_skip, c_out, c_in = (_per_sample(c, x.ndim) for c in bridge_scalings(sigma, self.config.sigma_max, self.config.sigma_data))
        if network_fn is None:
            model_output = self.noise_pred_net(c_in * x, network_time(sigma), cond)
        else:
            model_output = network_fn(c_in * x, sigma, cond)
        return model_output, c_out * model_output + c_skip * x

    def sampler_sigmas(self) -> torch.Tensor:
        """Every sigma at which the sampler evaluates the network, each once (sigma_i, the churn's sigma_hat_i and
        the Heun end points), computed as `heun_bridge_sample` computes them, so the values match exactly."""
        sigmas, ratio = self.sigmas, self.config.churn_step_ratio
        values = [sigmas[:-1]]
        if ratio > 0:
            values.append((sigmas[1:] - sigmas[:-1]) * ratio + sigmas[:-1])
        values.append(sigmas[1:-1])
        return torch.unique(torch.cat(values))

    def bridge_losses(self, x0: torch.Tensor, sigma: torch.Tensor, x_T: torch.Tensor, noise: torch.Tensor,
                      cond: torch.Tensor) -> dict[str, torch.Tensor]:
        """The reference training terms per sample: x_t, denoised, weights (B,), mse = mean over (L, 2) of
        weights (D - x0)^2 and xs_mse without the weights."""
        cfg = self.config
        x_t = bridge_sample(x0, x_T, sigma, noise, cfg.sigma_max)
        sigma = torch.clamp(sigma, max=cfg.sigma_max)
        _, denoised = self.denoise(x_t, sigma, cond)
        weights = _per_sample(loss_weights(sigma, cfg.sigma_data), x0.ndim)
        error = (denoised - x0) ** 2
        return {"x_t": x_t, "denoised": denoised, "weights": weights.reshape(-1),
                "mse": (weights * error).mean(dim=(1, 2)), "xs_mse": error.mean(dim=(1, 2))}

    def sample_prior(self, cond: torch.Tensor, obs_img: torch.Tensor | None = None, generator: torch.Generator | None = None,
                     rng: np.random.RandomState | None = None) -> torch.Tensor:
        """cond (N, D) [, obs_img (N, 3(c+1), H, W) for cvae] -> x_T (N, L, 2)."""
        return self.prior.sample(self, cond, obs_img, generator, rng)

    def clamped_denoiser(self, cond: torch.Tensor, network_fn: NetworkFn | None = None) -> Denoiser:
        clip = self.config.clip_denoised

        def denoiser(x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
            denoised = self.denoise(x, sigma, cond, network_fn)[1]
            return denoised.clamp(-1, 1) if clip else denoised

        return denoiser

    @torch.no_grad()
    def sample_normalized(self, cond: torch.Tensor, x_T: torch.Tensor, generator: torch.Generator | None = None,
                          on_step: Callable[[int, dict], None] | None = None, network_fn: NetworkFn | None = None) -> torch.Tensor:
        """cond (N, D), x_T (N, L, 2) -> x_0 (N, L, 2) in [-1, 1] by the Heun bridge sampler."""
        cfg = self.config
        return heun_bridge_sample(self.clamped_denoiser(cond, network_fn), x_T, self.sigmas, cfg.sigma_max, cfg.churn_step_ratio,
                                  cfg.guidance, generator, on_step)

    @torch.no_grad()
    def sample_from_cond(
        self,
        cond: torch.Tensor,
        num_samples: int = 8,
        generator: torch.Generator | None = None,
        obs_img: torch.Tensor | None = None,
        rng: np.random.RandomState | None = None,
        network_fn: NetworkFn | None = None,
        x_T: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """cond (B, D) [, obs_img (B, 3(c+1), H, W) for the cvae prior] -> waypoints (B, num_samples, L, 2).

        Draws, in order, from `generator`: the prior's, then one noise tensor per sampler step. `network_fn`: see
        `denoise`; `x_T` (B num_samples, L, 2): the prior sample, already drawn (the deployment sampler's). A prior
        that does not read the frames ignores `obs_img`."""
        b = cond.shape[0]
        cond = cond.repeat_interleave(num_samples, dim=0)
        if obs_img is not None and self.prior.needs_observations:
            obs_img = obs_img.repeat_interleave(num_samples, dim=0)
        else:
            obs_img = None
        if x_T is None:
            x_T = self.sample_prior(cond, obs_img, generator, rng)
        normalized = self.sample_normalized(cond, x_T, generator, network_fn=network_fn)
        return self.waypoints_from_normalized(normalized).reshape(b, num_samples, self.config.len_traj_pred, 2)

    @torch.no_grad()
    def sample_actions(self, obs_img, goal_img, num_samples=8, goal_mask=None, generator=None):
        """-> waypoints (B, num_samples, L, 2); the cvae prior reads obs_img."""
        cond = self.encode(obs_img, goal_img, goal_mask)
        return self.sample_from_cond(cond, num_samples, generator, obs_img=obs_img if self.prior.needs_observations else None)


@POLICIES.register("navibridger")
def _build_navibridger(config: NaviBridgerConfig) -> NaviBridgerPolicy:
    return NaviBridgerPolicy(config, build_nomad_encoder(config))


def _resolve_states_head(state: State, config: dict[str, Any], where: str) -> None:
    """The states head ends in class_num + 2 len_traj_pred outputs (5 + 16 at the default); the split needs one of the two."""
    outputs = int(state["states_pred_net.network.4.weight"].shape[0])
    length = int(config.get("len_traj_pred", 8))
    classes = int(config.get("class_num", outputs - 2 * length))
    if classes + 2 * length != outputs or classes < 1:
        raise CheckpointError(
            f"{where}: states_pred_net has {outputs} outputs, which is not class_num={classes} + 2 * len_traj_pred={length}"
        )
    config["class_num"] = classes


# A NaviBridger file is a NoMaD file (encoder and UNet) with the states head.
OFFICIAL_LAYOUTS.register("navibridger")(OfficialLayout(
    title="NaviBridger", markers=("vision_encoder.compress_obs_enc.weight", "states_pred_net.network.0.weight"),
    infer=lambda state: {**infer_unet(state), **infer_nomad_encoder(state)}, trunk_prefixes=VISION_TRUNKS,
    template_prefixes=NOMAD_TEMPLATE, resolve=_resolve_states_head,
))

