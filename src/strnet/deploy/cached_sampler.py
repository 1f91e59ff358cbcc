"""The deployment sampler: the policy's DDPM sampling (models/diffusion.py), computed for a robot's CPU.

It computes what `NavPolicy.sample_from_cond` computes, with the same generator draws, three ways faster:
- FiLM cache: a residual block's condition bias depends only on the diffusion step and the condition,
  and all trajectories of a control step share the condition. The biases of every step are computed
  once per control step (one batched call per block), not once per trajectory per step as the
  reference does.
- Convolutions as matrix products: the UNet's 1-D convolutions run on sequences of 8, 4 and 2
  positions, where oneDNN's per-call convolution setup costs more than the arithmetic; unfolding the
  input and doing one matrix product skips it.
- TorchScript: the biased UNet is traced once per batch size, which removes Python dispatch from the
  ~300 small operations of each of the 10 noise predictions. (`torch.jit.trace` is deprecated in
  torch 2.13 in favour of torch.compile / torch.export; on CPU, torch.compile takes tens of seconds
  to build and did not run faster than the trace, and an exported module runs eagerly.)
`benchmarks/control_step.py` times it ("sample") against the reference sampler.
The trajectories equal the reference sampler's to float rounding (tests/test_deploy_cached_sampler.py).
The traced graph shares the policy's parameters, so it always uses the current weights.
"""

from __future__ import annotations

import copy
import warnings

import torch
from torch import nn
from torch.nn import functional as F

from strnet.models import diffusion


class MatmulConv1d(nn.Module):
    """An `nn.Conv1d` (zero padding, no dilation or groups) computed as unfold + one matrix product.

    Shares the convolution's parameters: (B, C_in, L) -> (B, C_out, L_out), equal to the convolution.
    """

    def __init__(self, conv: nn.Conv1d) -> None:
        super().__init__()
        if conv.groups != 1 or conv.dilation != (1,) or conv.padding_mode != "zeros" or isinstance(conv.padding, str):
            raise ValueError(f"MatmulConv1d: unsupported convolution {conv}")
        self.conv = conv
        self.kernel_size, self.stride, self.padding = conv.kernel_size[0], conv.stride[0], conv.padding[0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        columns = F.pad(x, (self.padding, self.padding)).unfold(2, self.kernel_size, self.stride)  # (B, C, L', k)
        columns = columns.permute(0, 2, 1, 3).flatten(2)  # (B, L', C k), channel-major like the weight
        weight = self.conv.weight.flatten(1)  # (C_out, C k)
        return F.linear(columns, weight, self.conv.bias).transpose(1, 2)


class BiasedUnet(nn.Module):
    """`forward_biased` of a UNet (the FiLM biases given) as a module's forward, for tracing and ONNX export."""

    def __init__(self, unet: nn.Module) -> None:
        super().__init__()
        self.unet = unet

    def forward(self, sample: torch.Tensor, biases: list[torch.Tensor]) -> torch.Tensor:
        return self.unet.forward_biased(sample, biases)


class BiasedBridgeDenoiser(nn.Module):
    """NaviBridger's preconditioned denoiser D(x, sigma) = c_skip x + c_out F(c_in x) with the UNet's FiLM biases given
    (they carry the network time of sigma and the condition), as a module's forward for ONNX export
    (`bridge_denoiser_biased`): sample (B, L, 2), sigma (B,), biases [(1, C_i)] -> denoised (B, L, 2), unclamped.
    The same expression as `NaviBridgerPolicy.denoise`."""

    def __init__(self, unet: nn.Module, sigma_max: float, sigma_data: float) -> None:
        super().__init__()
        self.unet, self.sigma_max, self.sigma_data = unet, sigma_max, sigma_data

    def forward(self, sample: torch.Tensor, sigma: torch.Tensor, biases: list[torch.Tensor]) -> torch.Tensor:
        from strnet.models.navibridger import bridge_scalings

        c_skip, c_out, c_in = (c.reshape(-1, 1, 1) for c in bridge_scalings(sigma, self.sigma_max, self.sigma_data))
        return c_out * self.unet.forward_biased(c_in * sample, biases) + c_skip * sample


def matmul_unet(unet: nn.Module) -> nn.Module:
    """A copy of the UNet's module tree whose Conv1d layers are MatmulConv1d; parameters are shared."""
    shared = {id(tensor): tensor for tensor in [*unet.parameters(), *unet.buffers()]}
    clone = copy.deepcopy(unet, memo=shared)
    for parent in list(clone.modules()):
        for name, child in parent.named_children():
            if type(child) is nn.Conv1d:
                setattr(parent, name, MatmulConv1d(child))
    return clone.eval()


class CachedSampler:
    """DDPM sampling of a NavPolicy's trajectories from one condition, for deployment."""

    def __init__(self, policy: nn.Module) -> None:
        self.policy = policy
        self.unet = matmul_unet(policy.noise_pred_net)
        self._graphs: dict[tuple[int, torch.device], torch.jit.ScriptModule] = {}

    def _graph(self, sample: torch.Tensor, biases: list[torch.Tensor]):
        """The traced biased UNet for this batch size and device (traced on first use)."""
        key = (sample.shape[0], sample.device)
        if key not in self._graphs:
            with warnings.catch_warnings():
                # GroupNorm's batch-size check becomes a constant: right, as each batch size gets its own trace.
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                self._graphs[key] = torch.jit.trace(BiasedUnet(self.unet), (sample, biases), check_trace=False)
        return self._graphs[key]

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, num_samples: int, generator: torch.Generator | None = None,
               masked: torch.Tensor | None = None, guidance: float = 1.0) -> torch.Tensor:
        """cond (1, D) -> waypoints (num_samples, L, 2), as `policy.sample_from_cond(cond, num_samples)[0]`.

        With `guidance` other than 1, each noise prediction is guided (`diffusion.guided_noise`) by the
        prediction from `masked` (1, D), the goal-masked condition of the same context; the generator
        draws are the same either way."""
        if cond.shape[0] != 1:
            raise ValueError(f"CachedSampler.sample: cond must be (1, D), got {tuple(cond.shape)}")
        guided = guidance != 1
        if guided and (masked is None or masked.shape != cond.shape):
            raise ValueError(f"CachedSampler.sample: guidance={guidance} needs the goal-masked condition of shape "
                             f"{tuple(cond.shape)}, got {None if masked is None else tuple(masked.shape)}")
        scheduler = self.policy.noise_scheduler
        timesteps = scheduler.timesteps.to(cond.device)
        biases = self.unet.film_biases(timesteps, cond.expand(len(timesteps), -1))  # [(T, C)]
        masked_biases = self.unet.film_biases(timesteps, masked.expand(len(timesteps), -1)) if guided else None
        row = {int(t): i for i, t in enumerate(scheduler.timesteps)}

        def noise_fn(sample: torch.Tensor, t: torch.Tensor, _cond: torch.Tensor) -> torch.Tensor:
            i = row[int(t)]
            step_biases = [b[i : i + 1] for b in biases]
            graph = self._graph(sample, step_biases)
            eps = graph(sample, step_biases)
            if not guided:
                return eps
            step_masked = [b[i : i + 1] for b in masked_biases]
            return diffusion.guided_noise(eps, graph(sample, step_masked), guidance)

        return self.policy.sample_from_cond(cond, num_samples, generator, noise_fn=noise_fn)[0]


class CachedBridgeSampler(CachedSampler):
    """The bridge sampling of a NaviBridger policy's trajectories from one condition, for deployment.

    The DDPM sampler's three savings and one of the prior's: the FiLM biases of every sigma the Heun sampler
    evaluates (sigma_i and the churn's sigma_hat_i, 2N values; the Heun end points are the next sigma_i) are
    computed once per control step, not 3N - 1 times per trajectory; the UNet's convolutions are matrix
    products; the biased UNet is traced; the cVAE prior's decoder reads the frames once for all samples
    (`ConditionalVAE.decode_shared`). It computes what `policy.sample_from_cond(cond, num_samples, generator,
    obs_img)[0]` computes, with the same generator draws (the prior's, then one per step), to float rounding
    (tests/test_deploy_navibridger.py).
    """

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, num_samples: int, generator: torch.Generator | None = None,
               obs_img: torch.Tensor | None = None) -> torch.Tensor:
        """cond (1, D) [, obs_img (1, 3(c+1), H, W), the frames a cvae prior reads] -> waypoints (num_samples, L, 2)."""
        from strnet.models.navibridger import network_time

        if cond.shape[0] != 1:
            raise ValueError(f"CachedBridgeSampler.sample: cond must be (1, D), got {tuple(cond.shape)}")
        sigmas = self.policy.sampler_sigmas().to(cond.device)
        biases = self.unet.film_biases(network_time(sigmas), cond.expand(len(sigmas), -1))  # [(S, C)]
        row = {float(s): i for i, s in enumerate(sigmas)}

        def network_fn(sample: torch.Tensor, sigma: torch.Tensor, _cond: torch.Tensor) -> torch.Tensor:
            i = row[float(sigma[0])]
            step_biases = [b[i : i + 1] for b in biases]
            return self._graph(sample, step_biases)(sample, step_biases)

        # The prior for the one condition, sharing what its samples share (the cVAE decoder's frame features).
        frames = obs_img if self.policy.sampling_reads_frames else None
        x_T = self.policy.prior.sample_repeated(self.policy, cond, frames, num_samples, generator, None)
        return self.policy.sample_from_cond(cond, num_samples, generator, network_fn=network_fn, x_T=x_T)[0]
