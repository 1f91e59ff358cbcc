"""Optimiser and learning-rate schedule (docs/design.md, "Training recipe").

The schedule is stepped once per optimiser step (not per epoch as in the reference, whose warm-up
wrapper also stepped twice per epoch): a linear warm-up over `warmup_epochs * steps_per_epoch`
steps from lr / warmup_steps to lr, then a half cosine from lr to `min_lr` over the remaining steps
of the run. Per-step stepping makes the schedule independent of the epoch length and resumes
exactly (the scheduler's state is its step count).

A run bounded by time (`schedule_over: minutes`) decays over its `max_minutes` instead: after the
warm-up, the schedule's progress is the share of the budget spent, read from a `RunClock` that the
trainer advances after every step (the same value on every rank) and saves with the checkpoint.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from strnet.training.config import TrainConfig


def parameter_groups(model: nn.Module, config: TrainConfig) -> list[dict]:
    """One group at `lr`, or two when `trunk_lr` is set: the image trunks' parameters at
    `trunk_lr`, everything else (fusion, heads, noise UNet) at `lr`."""
    params = [p for p in model.parameters() if p.requires_grad]
    if config.trunk_lr is None:
        return [{"params": params, "lr": config.lr}]
    from strnet.models.trunks import trunk_modules

    trunk_ids = {id(p) for m in trunk_modules(model) for p in m.parameters()}
    trunk = [p for p in params if id(p) in trunk_ids]
    rest = [p for p in params if id(p) not in trunk_ids]
    return [group for group in ({"params": trunk, "lr": config.trunk_lr}, {"params": rest, "lr": config.lr}) if group["params"]]


def build_optimizer(model: nn.Module, config: TrainConfig) -> torch.optim.Optimizer:
    groups = parameter_groups(model, config)
    params = [p for group in groups for p in group["params"]]
    # The fused kernels (CPU and CUDA) are several times faster than the per-tensor loop and deterministic.
    fused = all(p.device.type in ("cpu", "cuda") and p.dtype in (torch.float32, torch.float16, torch.bfloat16) for p in params)
    cls = torch.optim.AdamW if config.optimizer == "adamw" else torch.optim.Adam
    # weight_decay None: torch's default of the optimiser (AdamW 0.01, Adam 0), which the reference uses.
    extra = {} if config.weight_decay is None else {"weight_decay": config.weight_decay}
    return cls(groups, lr=config.lr, fused=fused, **extra)


class RunClock:
    """The training time a run has spent of its budget, across resumed invocations."""

    def __init__(self, budget_s: float, elapsed_s: float = 0.0) -> None:
        self.budget_s = budget_s
        self.elapsed_s = elapsed_s

    def fraction(self) -> float:
        return min(1.0, self.elapsed_s / self.budget_s)

    def spent(self) -> bool:
        return self.elapsed_s >= self.budget_s


def lr_factor(step: int, total_steps: int, warmup_steps: int, scheduler: str, min_ratio: float,
              lr_step: int = 1000, lr_gamma: float = 1.0, progress: float | None = None) -> float:
    """Multiplier of the base lr for optimiser step `step` (0-based). "step" is torch's StepLR counted
    in optimiser steps: lr_gamma ** (steps after warm-up // lr_step). `progress` (0..1) replaces the
    cosine's share of the decay steps done (a run scheduled over its time budget)."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    if scheduler == "constant":
        return 1.0
    if scheduler == "step":
        return lr_gamma ** ((step - warmup_steps) // lr_step)
    if progress is None:
        progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_scheduler(
    optimizer: torch.optim.Optimizer, config: TrainConfig, steps_per_epoch: int, total_steps: int, clock: RunClock | None = None
) -> torch.optim.lr_scheduler.LambdaLR:
    """The run's schedule; `clock` is required when the config schedules over minutes."""
    if (config.schedule_over == "minutes") != (clock is not None):
        raise ValueError("a run scheduled over minutes needs its RunClock, and only such a run takes one")
    warmup_steps = int(round(config.warmup_epochs * steps_per_epoch)) if config.warmup else 0
    warmup_steps = min(warmup_steps, max(0, total_steps - 1))
    min_ratio = config.min_lr / config.lr  # every group decays to the same fraction of its lr

    def factor(step: int) -> float:
        progress = clock.fraction() if clock is not None else None
        return lr_factor(step, total_steps, warmup_steps, config.scheduler, min_ratio, config.lr_step, config.lr_gamma, progress)

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
