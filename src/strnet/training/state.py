"""Everything a training run needs to continue exactly, as one object that saves and loads itself.

`TrainState` holds the policy, its EMA, the optimiser, the schedule, the gradient scaler and the
per-sample draw generator; `save` writes them with the step, the sampler position and every rank's
global RNG state (a checkpoint, `strnet.training.checkpoint`), and `restore` reads the same fields back
in the same place, so what is packed and what is unpacked can be compared line by line. The sampler
position is saved as (epoch, start step) for the reader of a checkpoint; the trainer restarts the
sampler from the step alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import torch
from torch import nn

from strnet.training import checkpoint as ckpt
from strnet.training.ema import EMA
from strnet.training.optim import RunClock
from strnet.training.rng import capture_rng_state, restore_rng_state


@dataclass
class TrainState:
    """The trained and training state of one run (the same on every rank but for the global RNG)."""

    policy: nn.Module
    ema: EMA | None
    optimizer: torch.optim.Optimizer
    scheduler: Any
    scaler: torch.amp.GradScaler
    draw_generator: torch.Generator
    dataset_size: int  # training samples; a resume needs the same data
    batch_size: int  # global batch size
    steps_per_epoch: int
    seed: int
    aux: nn.Module | None = None  # the objective's training-only heads (its probes), saved with the run state
    clock: RunClock | None = None  # the training time spent, for a run scheduled over minutes

    def save(self, run_dir: Path, step: int, ctx, config, keep: int) -> None:
        """Write checkpoint `step` (a collective: every rank calls it; rank 0 writes)."""
        rng_states = ctx.gather_objects(capture_rng_state())
        if ctx.is_main:
            epoch, start = divmod(step, self.steps_per_epoch)
            state = {
                "step": step, "epoch": epoch, "world_size": ctx.world_size,
                "sampler": {"epoch": epoch, "start_step": start, "seed": self.seed,
                            "dataset_size": self.dataset_size, "batch_size": self.batch_size},
                "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(), "scaler": self.scaler.state_dict(),
                "ema_updates": self.ema.num_updates if self.ema is not None else 0,
                "draw_generator": self.draw_generator.get_state(), "rng": rng_states,
            }
            if self.aux is not None:
                state["aux"] = self.aux.state_dict()
            if self.clock is not None:
                state["elapsed_s"] = self.clock.elapsed_s
            ckpt.save_checkpoint(
                run_dir, step, self.policy.state_dict(), self.ema.state_dict() if self.ema is not None else None, state,
                config.to_yaml(), self.policy.config.to_dict(), keep=keep,
            )
        ctx.barrier()

    def restore(self, run_dir: Path, ctx, say: Callable[[str], None]) -> int:
        """Load the run's latest checkpoint into every part; -> its step."""
        saved = ckpt.load_checkpoint(run_dir)
        state = saved["state"]
        sampler = state["sampler"]
        if (sampler["dataset_size"], sampler["batch_size"]) != (self.dataset_size, self.batch_size):
            raise ValueError(
                f"{saved['folder']}: written for {sampler['dataset_size']} training samples and batch_size="
                f"{sampler['batch_size']}, but the data now has {self.dataset_size} and batch_size={self.batch_size}; "
                "an exact resume needs the same data and batch size"
            )
        self.policy.load_state_dict(saved["model"])
        if self.aux is not None:
            if "aux" not in state:
                raise ValueError(f"{saved['folder']}: written without the probes of aux_action_weight / aux_goal_weight, which this run sets; "
                                 "an exact resume needs the same objective")
            self.aux.load_state_dict(state["aux"])
        if self.ema is not None:
            self.ema.load_state_dict(saved["ema"] if saved["ema"] is not None else saved["model"], state["ema_updates"])
        if self.clock is not None:
            if "elapsed_s" not in state:
                raise ValueError(f"{saved['folder']}: written by a run scheduled over steps, but this run sets "
                                 "schedule_over: minutes; an exact resume needs the same schedule")
            self.clock.elapsed_s = float(state["elapsed_s"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.scaler.load_state_dict(state["scaler"])
        self.draw_generator.set_state(state["draw_generator"])
        if len(state["rng"]) == ctx.world_size:
            restore_rng_state(state["rng"][ctx.rank])
        else:
            say(f"note: the checkpoint was written by {len(state['rng'])} processes, this run has {ctx.world_size}; dropout draws will differ")
            restore_rng_state(state["rng"][ctx.rank % len(state["rng"])])
        step = int(state["step"])
        say(f"resumed {run_dir} at step {step} (epoch {step // self.steps_per_epoch}) from {saved['folder'].name}")
        return step
