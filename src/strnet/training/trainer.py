"""The trainer: one loop for every registered policy, from a laptop CPU to many GPUs.

Read `train` top to bottom: process group and seeds, data, policy, EMA, optimiser and schedule (held
with the draw generator by one `TrainState`, which saves and restores itself: `strnet.training.state`),
resume, then the loop (`training_step`: draw -> forward -> backward -> step -> EMA; then log / visualise /
checkpoint / validate, the two with the EMA weights in `EvalCopy`). What differs between architectures
lives in `strnet.training.objectives`, chosen by the objective the policy declares; the validation
metrics are `strnet.training.offline_metrics`.

Reproducibility (what makes `--resume` exact, bit for bit on CPU, between processes started the same
way; CPU float results also depend on the thread setup, e.g. denormal flushing is per thread):
* every per-sample random draw of the objective comes from `draw_generator` (CPU, identical on all
  ranks, drawn for the global batch), goals from the dataset's (seed, epoch, index) generator, the
  sample order from the sampler's (seed, epoch) generator, and dropout from the per-rank global RNG;
  all of them are in the checkpoint, and the sampler restarts mid-epoch at the saved step;
* the DataLoader gets its own generator, so creating an iterator does not consume the global RNG;
* validation and visualisation run a separate copy of the policy with the EMA weights and their own
  generators, so they change nothing the training steps see.
Autocast (bf16, or fp16 with a GradScaler) is used on CUDA only; CPU runs are float32 with denormals
flushed to zero.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import signal
import sys
import threading
import time
from collections import defaultdict
from contextlib import nullcontext
from pathlib import Path
from typing import Callable

import torch
from torch import nn
from torch.utils.data import DataLoader, Subset

from strnet.models.policy import build_policy_from_config
from strnet.outputs import atomic_write_bytes, staged_dir
from strnet.training import checkpoint as ckpt
from strnet.training import distributed
from strnet.training.config import RunConfig
from strnet.training.ema import EMA
from strnet.training.fast_step import apply_fast_step, eval_copy, resolve
from strnet.training.loggers import RunLogger
from strnet.training.objectives import TrainingStep, build_objective
from strnet.training.offline_metrics import batch_to_device, evaluate
from strnet.training.optim import RunClock, build_optimizer, build_scheduler
from strnet.training.rng import seed_everything
from strnet.training.state import TrainState
from strnet.training.epoch_sampler import DistributedEpochSampler
from strnet.training.visualize import plot_samples


def default_run_dir(config: RunConfig) -> Path:
    return Path("runs") / f"{config.train.run_name}-{time.strftime('%Y%m%d-%H%M%S')}"


def autocast_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype for a `precision` setting on `device`; None means float32."""
    if device.type != "cuda" or precision == "fp32":
        return None
    if precision == "auto":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    return {"bf16": torch.bfloat16, "fp16": torch.float16}[precision]


def disable_dropout(model: nn.Module) -> None:
    """Zero every dropout probability (nn.Dropout, attention dropout, EfficientNet drop-connect)."""
    for module in model.modules():
        if isinstance(module, nn.Dropout):
            module.p = 0.0
        if isinstance(module, nn.MultiheadAttention):
            module.dropout = 0.0
        params = getattr(module, "_global_params", None)
        if params is not None and hasattr(params, "drop_connect_rate"):
            module._global_params = params._replace(drop_connect_rate=0.0)


class TrainingProgress:
    """The progress bar: steps of the run, or, for a time-bounded run (`max_minutes`), seconds of
    its budget with the step count beside them (the planned step total is meaningless there)."""

    def __init__(self, tqdm, total_steps: int, step: int, max_minutes: float | None, disable: bool, desc: str,
                 spent_s: float = 0.0) -> None:
        self.budget_s = None if max_minutes is None else 60.0 * max_minutes
        self.start = time.monotonic() - spent_s  # spent_s: the budget a resumed run scheduled over minutes has used
        if self.budget_s is None:
            self.bar = tqdm(total=total_steps, initial=step, disable=disable, dynamic_ncols=True, desc=desc)
        else:
            self.bar = tqdm(total=round(self.budget_s), disable=disable, dynamic_ncols=True, desc=desc, unit="s",
                            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total} s of the time budget{postfix}")
        self.step = step

    def advance(self, step: int) -> None:
        self.step = step
        if self.budget_s is None:
            self.bar.update(1)
        else:
            self.bar.n = min(self.budget_s, time.monotonic() - self.start)
            self.bar.refresh()

    def set_postfix(self, **values) -> None:
        if self.budget_s is not None:
            values = {"step": self.step, **values}
        self.bar.set_postfix(**values)

    def close(self) -> None:
        self.bar.close()


def initial_distance_bias(config: RunConfig) -> float | None:
    """The distance head's starting output for a fresh run, or None to keep the default init.

    The labels lie in [1, max_dist_cat] (mean ~11 for 0..20, negatives at the top) while a freshly built head
    outputs ~0. Left there, the quickest way for the optimiser to raise the output is to inflate a
    constant part of the condition vector, which washes out its dependence on the images: the
    condition's per-sample spread fell from 0.42 to 0.01 within 100 steps and the head ended at the
    mean label (64 fixed samples, NoMaD, lr 1e-4). Starting the bias in the middle of the label
    range removes that pull (the same run: MSE 39 -> 7, spread 0.87).
    """
    value = config.train.distance_bias_init
    if value == "none":
        return None
    if value != "auto":
        return float(value)
    from strnet.data.labels import largest_distance_category, smallest_positive_category

    low = smallest_positive_category(config.sampling.min_dist_cat)
    high = min(largest_distance_category(config.sampling.min_dist_cat, config.sampling.max_dist_cat, d.waypoint_spacing)
               for d in config.datasets) if config.datasets else config.sampling.max_dist_cat
    return (low + high) / 2


def load_matching_policy(config: RunConfig, source: str | Path, key: str) -> nn.Module:
    """The trained policy at `source` (config key `key`), in eval mode.

    It must be the run's architecture with the same model settings (every key of the policy config, so
    that every tensor has its shape and means the same); a difference is an error naming the keys and
    both values.
    """
    from strnet.loading import is_training_output, load_policy

    path = Path(source)
    if not path.exists():
        raise FileNotFoundError(f"{key}={source}: not found (expected a strnet train run folder, checkpoint folder or weights file)")
    if not is_training_output(path):
        raise ValueError(f"{key}={source}: not written by strnet train (expected a run folder, checkpoint folder or "
                         "weights file holding a policy_config)")
    trained = load_policy(path)
    if trained.arch != config.arch:
        raise ValueError(f"{key}={source} holds a {trained.arch} policy; this run trains {config.arch}")
    theirs, ours = dataclasses.asdict(trained.config), dataclasses.asdict(config.policy)
    differing = sorted(k for k in ours if theirs.get(k) != ours[k])
    if differing:
        listed = "; ".join(f"{k}: {theirs.get(k)!r} there, {ours[k]!r} here" for k in differing)
        raise ValueError(f"{key}={source}: its policy differs from this run's in {listed}")
    return trained


def describe_source(trained: nn.Module) -> str:
    info = trained.checkpoint_info
    return f"{info['source']} (step {info['step']}, {info['weights']} weights)"


def load_initial_weights(policy: nn.Module, config: RunConfig, source: str | Path) -> str:
    """Copy the weights of the trained policy at `source` (`init_weights`) into the fresh `policy`; -> what was read."""
    trained = load_matching_policy(config, source, "init_weights")
    policy.load_state_dict(trained.state_dict(), strict=True)
    return describe_source(trained)


def say_on_main(ctx: distributed.DistContext, message: str) -> None:
    """A note for the user from rank 0, printed above the progress bar."""
    if ctx.is_main:
        from tqdm import tqdm

        tqdm.write(message, file=sys.stderr)


def _weighted_order(train_set, count: int, generator: torch.Generator) -> torch.Tensor:
    """The sample order of mixed datasets with different weights (their sampler's draw)."""
    return torch.tensor(list(train_set.sampler(count, generator)), dtype=torch.int64)


# The validation metrics printed with the step (all are logged).
_PRINTED_METRICS = ("noise_loss_goal", "bridge_loss_goal", "dist_mse", "gc_action_mse", "action_loss", "cvae_rec_loss")


class EvalCopy:
    """Validation and sample plots of a run. Both use a separate copy of the policy holding the EMA weights
    (or the trained ones without an EMA) and their own generators, so they change nothing a training step sees."""

    def __init__(self, config: RunConfig, ctx: distributed.DistContext, state: TrainState, eval_policy: nn.Module | None,
                 val_sets: dict, batch_size: int, dtype: torch.dtype | None, logger: RunLogger, run_dir: Path,
                 say: Callable[[str], None]) -> None:
        self.config, self.ctx, self.state, self.eval_policy = config, ctx, state, eval_policy
        self.val_sets, self.batch_size, self.dtype, self.logger, self.run_dir, self.say = val_sets, batch_size, dtype, logger, run_dir, say

    def weights(self) -> nn.Module:
        """The eval copy with the current EMA (or trained) weights, in eval mode."""
        ema, policy = self.state.ema, self.state.policy
        self.eval_policy.load_state_dict(ema.state_dict() if ema is not None else policy.state_dict())
        return self.eval_policy.eval()

    def validate(self, step: int) -> None:
        """The offline metrics of every validation subset at `step` (rank 0; the other ranks wait)."""
        ctx, tc, device, dtype = self.ctx, self.config.train, self.ctx.device, self.dtype
        if ctx.is_main and self.val_sets:
            net = self.weights()
            for name, subset in self.val_sets.items():
                batches = DataLoader(subset, batch_size=self.batch_size, num_workers=tc.num_workers)
                with torch.autocast(device.type, dtype=dtype) if dtype is not None else nullcontext():
                    metrics = evaluate(net, batches, num_samples=1, seed=tc.seed, goal_mask_prob=self.config.goal_mask_prob or 0.5)
                self.logger.scalars(step, step // self.state.steps_per_epoch, f"val/{name}", metrics)
                self.say(f"step {step} val/{name}: " + ", ".join(f"{k} {v:.4g}" for k, v in metrics.items() if k in _PRINTED_METRICS))
        ctx.barrier()

    def visualise(self, step: int, batch: dict) -> None:
        """A plot of sampled and true trajectories and distances for the first images of `batch`."""
        tc = self.config.train
        count = min(tc.num_images_log, batch["obs_image"].shape[0])
        net = self.weights()
        obs, goal = batch["obs_image"][:count], batch["goal_image"][:count]
        with torch.no_grad():
            cond = net.encode(obs, goal)
            generator = torch.Generator().manual_seed(tc.seed)
            # A prior that samples from the frames themselves (NaviBridger's cVAE) gets them.
            frames = {"obs_img": obs} if net.sampling_reads_frames else {}
            pred = net.sample_from_cond(cond, 8 if net.capabilities.diffusion else 1, generator, **frames)
            dist_pred = net.predict_distance(cond).squeeze(-1)
        path = plot_samples(
            self.run_dir / "images" / f"train_{ckpt.checkpoint_name(step)}.png", obs, goal, batch["actions"][:count], pred,
            batch["distance"][:count], dist_pred, batch["goal_pos"][:count], title=f"{self.config.arch} step {step}",
        )
        self.logger.image(step, "train/samples", path)


def _eval_subset(dataset, fraction: float, seed: int):
    """A fixed, seeded subset of a test split (the reference's eval_fraction)."""
    count = max(1, math.ceil(fraction * len(dataset)))
    order = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(seed))
    return Subset(dataset, sorted(order[:count].tolist()))


def _stop_on_sigterm() -> Callable[[], None]:
    """Make SIGTERM (`kill`, `timeout`, a scheduler's pre-emption) stop training as Ctrl-C does: the
    loop saves a checkpoint of the current step and the command exits with status 130. Returns the
    function that puts the previous handler back. Signals can only be handled in the main thread;
    elsewhere nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, interrupt)
    return lambda: signal.signal(signal.SIGTERM, previous)


def train(
    config: RunConfig,
    run_dir: str | Path | None = None,
    resume: bool = False,
    device: str | None = None,
    stop_after: int | None = None,
    overwrite: bool = False,
) -> Path:
    """Train (or, with `resume`, continue) a run; returns the run folder.

    `stop_after=N` ends this invocation after N steps with a checkpoint, leaving the run (and its
    schedule) as planned, e.g. to fit a time-limited job; continue it with `resume=True`.
    A fresh run refuses a `run_dir` that is not empty unless `overwrite` (which discards it); its
    folder is set up as a temporary sibling and renamed into place. `resume=True` on a run that has
    no checkpoint yet starts it again from step 0 and drops what it had logged.
    """
    if stop_after is not None and (not isinstance(stop_after, int) or stop_after < 1):
        raise ValueError(f"stop_after={stop_after!r} is invalid; expected a number of steps >= 1")
    ctx = distributed.setup(device)
    threads = torch.get_num_threads()  # the fast step may change them (cpu_threads)
    try:
        return _train(config, run_dir, resume, ctx, stop_after, overwrite)
    finally:
        torch.set_num_threads(threads)
        distributed.teardown(ctx)


def training_step(model: nn.Module, objective, state: TrainState, batch: dict, ctx: distributed.DistContext, tc,
                  dtype: torch.dtype | None) -> dict[str, torch.Tensor]:
    """One optimisation step on one rank's batch: draw -> forward -> backward -> step -> schedule -> EMA.

    The objective's per-sample draws are made for the global batch (the same generator on every rank)
    and this rank keeps its rows; loss weights are averaged over the global batch. -> the step's
    outputs (the loss and its logged terms).
    """
    device = ctx.device
    draws = {k: v[ctx.rank :: ctx.world_size].to(device) for k, v in objective.draw(state.draw_generator, tc.batch_size).items()}
    weights = objective.weights(batch, draws)
    local_sums = torch.stack([w.sum() for w in weights.values()]) if weights else torch.zeros(0, device=device)
    weight_means = dict(zip(weights, ctx.all_reduce_sum(local_sums) / tc.batch_size))
    with torch.autocast(device.type, dtype=dtype) if dtype is not None else nullcontext():
        out = model(batch, draws, weight_means)
    state.optimizer.zero_grad(set_to_none=True)
    state.scaler.scale(out["loss"]).backward()
    if tc.clipping:
        state.scaler.unscale_(state.optimizer)
        torch.nn.utils.clip_grad_norm_(state.policy.parameters(), tc.max_norm)
    state.scaler.step(state.optimizer)
    state.scaler.update()
    state.scheduler.step()
    if state.ema is not None:
        state.ema.update(state.policy)
    return out


def _prepare_run_dir(run_dir: Path, config: RunConfig, resume: bool, overwrite: bool, ctx: distributed.DistContext) -> bool:
    """Set up the run folder (rank 0 decides, every rank gets its answer); -> whether to load a checkpoint."""
    problem, has_checkpoint = None, False
    if ctx.is_main:
        try:
            has_checkpoint = bool(ckpt.list_checkpoints(run_dir))
            if resume:
                if not (run_dir / ckpt.CONFIG_FILE).is_file():
                    raise FileNotFoundError(f"{run_dir}: no {ckpt.CONFIG_FILE}; --resume needs a run folder written by strnet train")
            else:
                hint = f"continue it with --resume {run_dir}, pass --overwrite to discard it"
                with staged_dir(run_dir, overwrite=overwrite, hint=hint) as temp:
                    atomic_write_bytes(temp / ckpt.CONFIG_FILE, config.to_yaml().encode())
                has_checkpoint = False
        except Exception as error:  # noqa: BLE001 - re-raised below on rank 0, reported on the others
            if not ctx.enabled:
                raise
            problem = f"{type(error).__name__}: {error}"
            ctx.broadcast_object((problem, False))
            raise
    if ctx.enabled:
        problem, has_checkpoint = ctx.broadcast_object((problem, has_checkpoint))
        if problem is not None:
            raise RuntimeError(f"rank 0 could not set up {run_dir}: {problem}")
    return has_checkpoint


def _train(config: RunConfig, run_dir: str | Path | None, resume: bool, ctx: distributed.DistContext, stop_after: int | None,
           overwrite: bool = False) -> Path:
    from tqdm import tqdm

    from strnet.data.dataset import build_datasets

    tc, device = config.train, ctx.device
    if device.type == "cpu":
        # The EfficientNet trunks produce denormal floats; x86 kernels run ~10x slower on them (measured
        # in benchmarks/train_throughput.py). Flushing them to zero changes nothing a loss can see.
        torch.set_flush_denormal(True)
    say = functools.partial(say_on_main, ctx)

    # ---- run folder (rank 0 decides, everyone agrees)
    run_dir = Path(ctx.broadcast_object(str(run_dir if run_dir is not None else default_run_dir(config))))
    has_checkpoint = _prepare_run_dir(run_dir, config, resume, overwrite, ctx)
    restart = resume and not has_checkpoint
    if restart:
        say(f"note: {run_dir} has no checkpoint yet; starting it again from step 0 (its earlier metrics are dropped)")
        resume = False
    for key, reason in config.ignored_keys().items():
        say(f"note: config key {key!r} is not used ({reason})")
    dtype = autocast_dtype(tc.precision, device)
    if tc.precision in ("bf16", "fp16") and dtype is None:
        say(f"note: precision={tc.precision} applies on CUDA only; this {device.type} run uses float32")

    # ---- data: rank 0 builds the caches first
    with ctx.main_first():
        train_set = build_datasets(config.datasets, config.sampling, "train", progress=ctx.is_main)
        has_test = any(d.test is not None for d in config.datasets)
        test_sets = build_datasets(config.datasets, config.sampling, "test").datasets if has_test else []
    weights = [d.dataset.weight for d in train_set.datasets]
    order_fn = functools.partial(_weighted_order, train_set) if len(set(weights)) > 1 else None
    sampler = DistributedEpochSampler(len(train_set), tc.batch_size, ctx.rank, ctx.world_size, tc.seed, order_fn=order_fn)
    loader = DataLoader(
        train_set, batch_size=sampler.local_batch_size, sampler=sampler, num_workers=tc.num_workers,
        pin_memory=device.type == "cuda", generator=torch.Generator().manual_seed(tc.seed),
    )
    steps_per_epoch = sampler.steps_per_epoch
    total_steps = tc.max_steps if tc.max_steps is not None else tc.epochs * steps_per_epoch
    val_sets = {d.dataset.name: _eval_subset(d, tc.eval_fraction, tc.seed) for d in test_sets} if tc.eval_fraction > 0 else {}

    # ---- policy, EMA, optimiser, schedule
    seed_everything(tc.seed, ctx.rank)
    policy = build_policy_from_config(config.policy)
    if not tc.dropout:
        disable_dropout(policy)
    if tc.init_weights is not None:  # a resumed run loads its own weights below
        source = load_initial_weights(policy, config, tc.init_weights)
        say(f"initial weights: {source}")
    else:
        bias = initial_distance_bias(config)
        head = policy.distance_output_layer() if bias is not None else None  # None: a model without a distance head
        if head is not None:  # a resumed run loads its trained bias below
            nn.init.constant_(head.bias, bias)
    policy.to(device)
    if tc.sync_batchnorm and ctx.enabled and device.type == "cuda":
        policy = nn.SyncBatchNorm.convert_sync_batchnorm(policy)
    fast = resolve(tc, device)
    apply_fast_step(policy, fast)
    say(f"training step: {fast.describe()}")
    objective = build_objective(config)
    if tc.distill_guidance != 1:
        key, source = ("distill_teacher", tc.distill_teacher) if tc.distill_teacher is not None else ("init_weights", tc.init_weights)
        teacher = load_matching_policy(config, source, key).to(device)
        objective.set_teacher(teacher)
        say(f"guidance distillation: the teacher {describe_source(teacher)}, guidance {tc.distill_guidance:g}")
    step_module = TrainingStep(policy, objective)
    if step_module.aux is not None:
        step_module.aux.to(device)
    if ctx.enabled:
        # Wrapping broadcasts rank 0's initial weights, so the EMA below starts from them on every rank.
        model = nn.parallel.DistributedDataParallel(step_module, device_ids=[ctx.local_rank] if device.type == "cuda" else None)
    else:
        model = step_module
    ema = EMA(policy, tc.ema_power, tc.ema_max_decay) if tc.ema else None
    eval_policy = eval_copy(policy) if ctx.is_main else None
    optimizer = build_optimizer(step_module, tc)  # the policy's parameters, then the objective's own (if any)
    clock = RunClock(60.0 * tc.max_minutes) if tc.schedule_over == "minutes" else None
    scheduler = build_scheduler(optimizer, tc, steps_per_epoch, total_steps, clock)
    scaler = torch.amp.GradScaler("cuda", enabled=dtype == torch.float16)
    state = TrainState(policy, ema, optimizer, scheduler, scaler, torch.Generator().manual_seed(tc.seed),
                       dataset_size=len(train_set), batch_size=tc.batch_size, steps_per_epoch=steps_per_epoch, seed=tc.seed,
                       aux=step_module.aux, clock=clock)

    # ---- resume
    step = state.restore(run_dir, ctx, say) if resume else 0

    stop_step = total_steps if stop_after is None else min(total_steps, step + stop_after)
    logger = RunLogger(
        # A restarted run drops every row it had logged (-1), step 0's validation included.
        run_dir, ctx.is_main, resume_step=step if resume else -1 if restart else None, tensorboard=tc.use_tensorboard,
        wandb_config={"project_name": tc.project_name, "run_name": tc.run_name, "config": config.raw, "run_id": run_dir.name}
        if tc.use_wandb else None,
    )

    evaluation = EvalCopy(config, ctx, state, eval_policy, val_sets, sampler.local_batch_size, dtype, logger, run_dir, say)

    # ---- the loop
    spent_s = clock.elapsed_s if clock is not None else 0.0
    bar = TrainingProgress(tqdm, total_steps, step, tc.max_minutes, disable=not (ctx.is_main and tc.progress_bar), desc=config.arch,
                           spent_s=spent_s)
    window: dict[str, torch.Tensor] = defaultdict(functools.partial(torch.zeros, (), device=device))
    window_steps, window_time, data_time = 0, time.perf_counter(), 0.0
    invocation_start = time.monotonic()
    deadline = invocation_start + 60.0 * tc.max_minutes - spent_s if tc.max_minutes is not None else None
    if clock is not None and clock.spent():
        stop_step = step  # the run's budget was spent before this invocation
    if tc.eval_at_start and step == 0:
        evaluation.validate(step)
        window_time = time.perf_counter()
    interrupted = False
    restore_sigterm = _stop_on_sigterm()
    try:
        while step < stop_step:
            epoch, start = divmod(step, steps_per_epoch)
            train_set.set_epoch(epoch)
            sampler.set_epoch(epoch, start)
            model.train()
            wait_start = time.perf_counter()
            for batch in loader:
                data_time += time.perf_counter() - wait_start
                out = training_step(model, objective, state, batch_to_device(batch, device), ctx, tc, dtype)
                step += 1
                bar.advance(step)
                for key, value in out.items():
                    window[key] = window[key] + value.detach().float()
                window_steps += 1

                # max_minutes: every rank stops at the same step when any one of them is out of time. A run
                # scheduled over minutes also advances its clock by the ranks' mean time, the same everywhere.
                if deadline is not None:
                    now = time.monotonic()
                    over, summed_s = ctx.all_reduce_sum(torch.tensor([float(now > deadline), spent_s + now - invocation_start])).tolist()
                    if clock is not None:
                        clock.elapsed_s = summed_s / ctx.world_size
                    if over > 0:
                        stop_step = step
                last = step >= stop_step
                if tc.print_log_freq and (step % tc.print_log_freq == 0 or last):
                    # Each rank's loss is its share of the global loss: the global value is their mean.
                    names = sorted(window)
                    totals = ctx.all_reduce_sum(torch.stack([window[k] for k in names])) / (ctx.world_size * window_steps)
                    elapsed = time.perf_counter() - window_time
                    row = {k: float(v) for k, v in zip(names, totals)}
                    row.update(lr=scheduler.get_last_lr()[-1], samples_per_s=window_steps * tc.batch_size / elapsed,
                               data_wait_frac=data_time / elapsed)
                    logger.scalars(step, step // steps_per_epoch, "train", row)
                    bar.set_postfix(loss=f"{row['loss']:.4g}", lr=f"{row['lr']:.3g}", samples_s=f"{row['samples_per_s']:.1f}")
                    window.clear()
                    window_steps, window_time, data_time = 0, time.perf_counter(), 0.0
                side_start = time.perf_counter()  # visualising, validating and saving do not count as training time
                # Sample plots show a navigation policy's trajectories (not a prior network trained on its own).
                if tc.image_log_freq and step % tc.image_log_freq == 0 and ctx.is_main and policy.config.navigation:
                    evaluation.visualise(step, batch)
                end_of_epoch = step % steps_per_epoch == 0
                if tc.eval_freq and ((end_of_epoch and (step // steps_per_epoch) % tc.eval_freq == 0) or last):
                    evaluation.validate(step)
                if (tc.checkpoint_every and step % tc.checkpoint_every == 0) or end_of_epoch or last:
                    state.save(run_dir, step, ctx, config, tc.keep_checkpoints)
                window_time += time.perf_counter() - side_start
                if last:
                    break
                wait_start = time.perf_counter()
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        restore_sigterm()  # a second SIGTERM during the save below ends the process; the save is atomic
        bar.close()
        if interrupted and not ctx.enabled and step > 0 and not (run_dir / ckpt.CHECKPOINTS_DIR / ckpt.checkpoint_name(step)).exists():
            state.save(run_dir, step, ctx, config, tc.keep_checkpoints)
            say(f"interrupted: saved step {step}; continue with --resume {run_dir}")
        logger.close()
    return run_dir
