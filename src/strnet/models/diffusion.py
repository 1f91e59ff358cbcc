"""DDPM sampling and action normalisation (docs/design.md, "Diffusion").

The reference recipe: 10 steps, `squaredcos_cap_v2` betas, x0 clipped to [-1, 1], epsilon
prediction, fixed-small variance; diffusers' `DDPMScheduler` with those arguments matches it exactly.
Actions are deltas between consecutive waypoints, normalised per dimension to [-1, 1] with the
dataset's action_stats; sampling inverts that and cumulative-sums to waypoints.
"""

from __future__ import annotations

from typing import Callable

import torch

from strnet import geometry

NoiseFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def make_scheduler(num_diffusion_iters: int):
    """The reference DDPM scheduler (diffusers), with its timesteps set for sampling."""
    from diffusers import DDPMScheduler

    scheduler = DDPMScheduler(
        num_train_timesteps=num_diffusion_iters,
        beta_schedule="squaredcos_cap_v2",
        clip_sample=True,
        prediction_type="epsilon",
    )
    scheduler.set_timesteps(num_diffusion_iters)
    return scheduler


def normalize_deltas(deltas: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """(..., 2) deltas in [low, high] -> [-1, 1]."""
    return (deltas - low) / (high - low) * 2 - 1


def unnormalize_deltas(normalized: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """(..., 2) values in [-1, 1] -> deltas in [low, high]."""
    return (normalized + 1) / 2 * (high - low) + low


# Waypoints (..., L, 2) <-> deltas (..., L, 2), the first delta being the first waypoint: the one
# implementation in strnet.geometry, under the names the diffusion code uses.
waypoints_to_deltas = geometry.positions_to_deltas
deltas_to_waypoints = geometry.deltas_to_positions


def guided_noise(eps_goal: torch.Tensor, eps_masked: torch.Tensor, guidance: float) -> torch.Tensor:
    """Classifier-free guidance: eps_masked + guidance * (eps_goal - eps_masked). Guidance 1 is the
    goal-conditioned prediction itself, 0 the goal-masked one, above 1 moves the samples further in the
    direction the goal moves them."""
    return eps_masked + guidance * (eps_goal - eps_masked)


def ddpm_sample(
    noise_fn: NoiseFn,
    cond: torch.Tensor,
    x: torch.Tensor,
    scheduler,
    generator: torch.Generator | None = None,
    on_step: Callable[[int, dict], None] | None = None,
) -> torch.Tensor:
    """Run the reverse diffusion from x (N, L, 2) given cond (N, D); returns normalised deltas.

    The step noise is drawn from `generator` after each noise prediction (diffusers draws it only
    for t > 0), so a seeded generator that also drew x reproduces the reference sampler exactly.
    `on_step(t, record)` receives eps, x_prev and pred_x0 of every step.
    """
    for t in scheduler.timesteps:
        eps = noise_fn(x, t.to(x.device), cond)
        out = scheduler.step(eps, t, x, generator=generator)
        if on_step is not None:
            on_step(int(t), {"eps": eps, "x_prev": out.prev_sample, "pred_x0": out.pred_original_sample})
        x = out.prev_sample
    return x
