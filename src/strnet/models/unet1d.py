"""Conditional 1-D UNet noise predictor (Chi et al., Diffusion Policy; docs/design.md, "Conditional 1-D UNet").

A sample (B, L, 2) of normalised action deltas is handled as (B, 2, L). The diffusion step's
sinusoidal embedding is concatenated with the condition and modulates every residual block with a
per-channel bias (FiLM, bias only). Down 2 -> down_dims with stride-2 downsampling after all but the
last level, two mid blocks, an up path that concatenates skips, and a final conv block.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class SinusoidalStepEmbedding(nn.Module):
    """Timesteps (B,) -> (B, dim): [sin(t w_i), cos(t w_i)] with w_i = 10000^(-i / (dim/2 - 1))."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        scale = math.log(10000) / (half - 1)
        frequency = torch.exp(torch.arange(half, device=t.device) * -scale)
        angle = t[:, None].float() * frequency[None]
        return torch.cat([angle.sin(), angle.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish: (B, C_in, L) -> (B, C_out, L)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, groups: int = 8) -> None:
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(groups, out_channels),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with a condition bias between them and a residual: (B, C_in, L) -> (B, C_out, L)."""

    def __init__(self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int = 3, groups: int = 8) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            [Conv1dBlock(in_channels, out_channels, kernel_size, groups), Conv1dBlock(out_channels, out_channels, kernel_size, groups)]
        )
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, out_channels))
        self.residual_conv = nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.forward_biased(x, self.cond_encoder(cond))

    def forward_biased(self, x: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        """The block with its FiLM bias (B or 1, C_out) = cond_encoder(cond) given."""
        out = self.blocks[0](x) + bias[..., None]
        return self.blocks[1](out) + self.residual_conv(x)


class Downsample1d(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(channels, channels, 3, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class Upsample1d(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.ConvTranspose1d(channels, channels, 4, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class ConditionalUnet1D(nn.Module):
    """(sample (B, L, input_dim), timestep (B,) or scalar, cond (B, global_cond_dim)) -> noise (B, L, input_dim)."""

    def __init__(
        self,
        input_dim: int = 2,
        global_cond_dim: int = 256,
        down_dims: tuple[int, ...] = (64, 128, 256),
        step_embed_dim: int = 256,
        kernel_size: int = 3,
        groups: int = 8,
    ) -> None:
        super().__init__()
        dims = [input_dim, *down_dims]
        levels = list(zip(dims[:-1], dims[1:]))
        cond_dim = step_embed_dim + global_cond_dim
        # Attributes are assigned in the reference order so that state-dict keys come out in the
        # official order.
        block = lambda c_in, c_out: ConditionalResidualBlock1D(c_in, c_out, cond_dim, kernel_size, groups)  # noqa: E731
        self.mid_modules = nn.ModuleList([block(dims[-1], dims[-1]), block(dims[-1], dims[-1])])
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, step_embed_dim * 4),
            nn.Mish(),
            nn.Linear(step_embed_dim * 4, step_embed_dim),
        )
        # Every up level upsamples (the reference's `is_last` test never fires on the reversed list).
        self.up_modules = nn.ModuleList(
            nn.ModuleList([block(c_out * 2, c_in), block(c_in, c_in), Upsample1d(c_in)])
            for c_in, c_out in reversed(levels[1:])
        )
        self.down_modules = nn.ModuleList(
            nn.ModuleList(
                [block(c_in, c_out), block(c_out, c_out), Downsample1d(c_out) if i < len(levels) - 1 else nn.Identity()]
            )
            for i, (c_in, c_out) in enumerate(levels)
        )
        self.final_conv = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], kernel_size, groups), nn.Conv1d(down_dims[0], input_dim, 1))

    def residual_blocks(self) -> list[ConditionalResidualBlock1D]:
        """The conditional residual blocks in the order `forward` runs them."""
        down = [block for first, second, _ in self.down_modules for block in (first, second)]
        up = [block for first, second, _ in self.up_modules for block in (first, second)]
        return [*down, *self.mid_modules, *up]

    def film_biases(self, timestep: torch.Tensor, global_cond: torch.Tensor) -> list[torch.Tensor]:
        """The FiLM bias of every residual block: timestep (B,), global_cond (B, D) -> [(B, C_block)].

        The bias depends only on the diffusion step and the condition, not on the sample, so a
        sampler can compute it once per (step, condition) instead of once per trajectory.
        """
        cond = torch.cat([self.diffusion_step_encoder(timestep), global_cond], dim=-1)
        return [block.cond_encoder(cond) for block in self.residual_blocks()]

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor | int, global_cond: torch.Tensor) -> torch.Tensor:
        timestep = torch.as_tensor(timestep, device=sample.device)
        timestep = timestep.reshape(-1).expand(sample.shape[0])
        return self.forward_biased(sample, self.film_biases(timestep, global_cond))

    def forward_biased(self, sample: torch.Tensor, biases: list[torch.Tensor]) -> torch.Tensor:
        """The noise prediction with the blocks' FiLM biases given: sample (B, L, input_dim),
        biases [(B or 1, C_block)] in `residual_blocks` order."""
        x = sample.transpose(1, 2)
        bias = iter(biases)
        skips = []
        for first, second, downsample in self.down_modules:
            x = second.forward_biased(first.forward_biased(x, next(bias)), next(bias))
            skips.append(x)
            x = downsample(x)
        for mid in self.mid_modules:
            x = mid.forward_biased(x, next(bias))
        for first, second, upsample in self.up_modules:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(second.forward_biased(first.forward_biased(x, next(bias)), next(bias)))
        return self.final_conv(x).transpose(1, 2)
