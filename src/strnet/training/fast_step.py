"""The fast training step: the eager step's mathematics with cheaper kernels.

On a small CPU a training step at 32x32 is bound by fixed per-operator costs, not by FLOPs; at 96x96
by oneDNN's slow 5x5 depthwise weight gradient and memory traffic. `apply_fast_step` sets up, on the
policy that trains (not on the copy that validates):

* `fast_kernels` - the EfficientNet trunks' fast training kernels (tap-matrix depthwise convolutions
  on small maps, 1x1 convolutions on 1x1 maps as linear layers, native padding, `F.silu`; see
  `strnet.models.efficientnet`). Training mode only: eval mode computes what it always did.
* `channels_last` - the trunks' weights (and so their activations) in channels-last layout, which
  oneDNN's depthwise and pointwise kernels prefer on larger maps.
* `compile` - `torch.compile` of each trunk (forward and backward), not of the whole step. Off on
  the CPU by default: on the shared 2-core machine compiling the whole step with AdamW did not finish
  in 8 minutes; compiling the two library-kernel trunks took 9.4 minutes (load ~6) for a step that
  was no faster, and with the fast kernels the first step had not finished after 25 minutes.
* `cpu_threads` - intra-op threads of a CPU run. With passive OpenMP waiting (the CLI's default) one
  thread was faster than two on the 2-core machine, for the eager and the fast step alike.

All of them change float rounding only (summation order, layout); tests/test_train_fast_step.py
shows the loss and gradients equal the eager step's to float tolerance. `precision` (autocast) stays
the trainer's: bf16 on CUDA; on the CPU bf16 autocast gave no speed (AMX or not) and is not used.

`auto` resolves per device: fast kernels, channels-last and the thread policy on CPU; compile,
channels-last and the library's kernels on CUDA (the fast kernels route around oneDNN's costs; on a
GPU neither they nor this CUDA default have been measured yet).
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass

import torch
from torch import nn

from strnet.models.efficientnet import EfficientNetTrunk


@dataclass(frozen=True)
class FastStep:
    """The resolved settings of a run's training step (no `auto` left)."""

    fast_kernels: bool
    channels_last: bool
    compile: bool
    cpu_threads: int | None  # None: torch's default

    def describe(self) -> str:
        threads = "default" if self.cpu_threads is None else str(self.cpu_threads)
        return (f"fast_kernels={self.fast_kernels} channels_last={self.channels_last} compile={self.compile} "
                f"cpu_threads={threads}")


def _auto(value: bool | str, default: bool) -> bool:
    return default if value == "auto" else bool(value)


def resolve(config, device: torch.device) -> FastStep:
    """The settings of `config` (a TrainConfig) for `device`."""
    cpu = device.type == "cpu"
    threads = config.cpu_threads
    if threads == "auto":
        # Measured on 2 cores only; elsewhere torch's default (one thread per core) is kept.
        threads = 1 if cpu and (os.cpu_count() or 1) <= 2 else None
    return FastStep(
        fast_kernels=_auto(config.fast_kernels, cpu),
        channels_last=_auto(config.channels_last, True),
        compile=_auto(config.compile, device.type == "cuda"),
        cpu_threads=threads if cpu else None,
    )


def efficientnet_trunks(policy: nn.Module) -> list[EfficientNetTrunk]:
    return [m for m in policy.modules() if isinstance(m, EfficientNetTrunk)]


def apply_fast_step(policy: nn.Module, settings: FastStep) -> None:
    """Set the policy that trains up for `settings` (in place; parameters stay the same objects)."""
    for trunk in efficientnet_trunks(policy):
        trunk.set_fast_kernels(settings.fast_kernels)
        if settings.channels_last:
            trunk.to(memory_format=torch.channels_last)
        if settings.compile:
            trunk.compile()
    if settings.cpu_threads is not None:
        torch.set_num_threads(settings.cpu_threads)


def eval_copy(policy: nn.Module) -> nn.Module:
    """A copy of a policy set up by `apply_fast_step` that computes in eval mode exactly what a
    freshly built policy computes (plain kernels, contiguous weights, not compiled)."""
    trunks = efficientnet_trunks(policy)
    compiled = [trunk._compiled_call_impl for trunk in trunks]  # set by nn.Module.compile()
    for trunk in trunks:
        trunk._compiled_call_impl = None
    try:
        twin = copy.deepcopy(policy)
    finally:
        for trunk, impl in zip(trunks, compiled):
            trunk._compiled_call_impl = impl
    for trunk in efficientnet_trunks(twin):
        trunk.set_fast_kernels(False)
        trunk.to(memory_format=torch.contiguous_format)
    return twin.eval()
