"""Samples per second of `strnet train`'s training step: the eager baseline and the fast step, side by side.

A training step is what `strnet train` runs per batch: the architecture's objective (encoder, noise
prediction and distance for STRNet/NoMaD with goal masking; distance and actions for ViNT), backward,
fused AdamW, EMA update, on random weights and random input tensors (the cost does not depend on
them). Models use the reference configs (STRNet/NoMaD: context 3; ViNT: context 5) at each
--image-sizes entry. Modes (`strnet.training.fast_step`):

    eager        the step before the fast path: library kernels, contiguous weights, torch's threads
    fast         what `strnet train` runs by default now (fast_kernels/channels_last/compile/cpu_threads: auto)
    fast-2t      fast with torch's default threads (what cpu_threads: auto changes)
    fast-nchw    fast without channels-last weights
    eager-1t     eager with one thread
    fast-bf16    fast under bf16 autocast (CPU: not used by the trainer; measured here)
    fast-compile fast with each trunk compiled (torch.compile; the first step includes compiling)
    ddp2         the fast step data-parallel over 2 processes of one thread each (what
                 `torchrun --nproc_per_node 2 -m strnet.cli train ...` runs on the CPU, gloo), each
                 rank with --batch-size samples: a global batch twice the other rows'
    ddp2-half    the same with --batch-size / 2 per rank: the global batch of the other rows

The modes take turns: every round runs --steps steps of each mode in turn, the first round is a
warm-up, and each figure is the median over the other rounds, so a load that comes and goes (a shared
machine) reaches every mode alike. "x eager" is the ratio to the eager row of the same run. With
--workers, the data loader's rate (`strnet.data.GNMDataset` over a synthetic GNM dataset at the same
image size and context) is printed after the steps, with the headroom loader rate / fast step rate.
OMP_WAIT_POLICY defaults to PASSIVE, as under the `strnet` command.

    .venv/bin/python benchmarks/train_throughput.py [--archs strnet nomad] [--image-sizes 32 96]
        [--batch-size 16] [--rounds 6] [--steps 2] [--modes eager fast] [--workers 0 2] [--device cpu|cuda]
        [--recipe reference|cpu] [--set KEY=VALUE ...]

--recipe cpu builds the models and objective of the shipped CPU presets (cpu_strnet.yaml, cpu_nomad.yaml:
the light trunk, one graph block, 4 noise draws, the action probe) instead of the reference configs; the
probe's forward and backward are timed, its few weights are not stepped by the optimiser (the trainer's
are). This is what `strnet train -c cpu_strnet.yaml` and its torchrun form (the ddp2 rows) run.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the strnet CLI sets it, before torch loads

import argparse
import platform
import statistics
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path

import torch

REFERENCE = {
    "strnet": {"model_type": "strnetnew", "context_size": 3, "len_traj_pred": 8, "learn_angle": False},
    "nomad": {"model_type": "nomad", "context_size": 3, "len_traj_pred": 8, "learn_angle": False},
    "vint": {"model_type": "vint", "context_size": 5, "len_traj_pred": 5, "learn_angle": True},
}
EAGER = {"fast_kernels": False, "channels_last": False, "compile": False, "cpu_threads": None}
MODES = {  # TrainConfig keys per mode; cpu_threads None = torch's default
    "eager": EAGER,
    "fast": {},
    "fast-2t": {"cpu_threads": None},
    "fast-nchw": {"channels_last": False},
    "eager-1t": {**EAGER, "cpu_threads": 1},
    "fast-bf16": {"bf16": True},
    "fast-compile": {"compile": True},
    "ddp2": {"ranks": 2, "rank_batch": 1.0},
    "ddp2-half": {"ranks": 2, "rank_batch": 0.5},
}


def run_config(arch: str, size: int, data: dict, args: argparse.Namespace, batch_size: int | None = None):
    from strnet.training.config import RunConfig

    if args.recipe == "cpu":  # the shipped CPU preset of the architecture (cpu_strnet.yaml / cpu_nomad.yaml)
        from strnet.config import read_yaml
        from strnet.training.config import PRESETS_DIR

        keys = read_yaml(PRESETS_DIR / f"cpu_{arch}.yaml")
        keys.pop("datasets")
        keys["image_size"] = [size, size]
    else:
        keys = dict(REFERENCE[arch], image_size=[size, size], alpha=0.5 if arch == "vint" else 1e-4)
    if args.context_size is not None:
        keys["context_size"] = args.context_size
    if args.set:  # config keys every model overrides, as `strnet train KEY=VALUE`
        from strnet.training.config import apply_overrides

        keys = apply_overrides(keys, args.set)
    return RunConfig.from_mapping({
        **keys, "batch_size": batch_size or args.batch_size,
        "datasets": {"recon": {**data, "end_slack": 0, "negative_mining": True}},
    })


class Stepper:
    """One mode's policy, optimiser and EMA; `step()` runs and times one training step."""

    def __init__(self, config, mode: str, device: torch.device, threads: int, distributed: bool = False) -> None:
        from torch import nn

        from strnet.models.policy import build_policy_from_config
        from strnet.training.ema import EMA
        from strnet.training.fast_step import FastStep, apply_fast_step, resolve
        from strnet.training.objectives import TrainingStep, build_objective
        from strnet.training.optim import build_optimizer

        keys = {k: v for k, v in MODES[mode].items() if k not in ("ranks", "rank_batch")}
        self.bf16 = keys.pop("bf16", False)
        settings = resolve(config.train, device)
        settings = FastStep(**{**settings.__dict__, **keys})
        self.threads = settings.cpu_threads or threads
        self.settings = settings
        torch.manual_seed(0)
        self.policy = build_policy_from_config(config.policy).to(device)
        apply_fast_step(self.policy, settings)
        torch.set_num_threads(threads)  # restored; set per step below
        self.objective = build_objective(config)
        self.module = TrainingStep(self.policy, self.objective).train()
        if distributed:  # as the trainer wraps it under torchrun (gloo on the CPU)
            self.module = nn.parallel.DistributedDataParallel(self.module)
        self.optimizer = build_optimizer(self.policy, config.train)
        self.ema = EMA(self.policy)
        self.device = device
        cfg, b = config.policy, config.train.batch_size
        width, height = cfg.image_size
        g = torch.Generator().manual_seed(1)
        self.batch = {
            "obs_image": torch.randn(b, 3 * (cfg.context_size + 1), height, width, generator=g),
            "goal_image": torch.randn(b, 3, height, width, generator=g),
            "actions": torch.cumsum(torch.rand(b, cfg.len_traj_pred, 4 if cfg.learn_angle else 2, generator=g), dim=1),
            "distance": torch.randint(0, 20, (b,), generator=g),
            "action_mask": torch.ones(b),
        }
        self.batch = {k: v.to(device) for k, v in self.batch.items()}
        self.generator = torch.Generator().manual_seed(0)
        self.batch_size = b
        self.times: list[float] = []

    def step(self, record: bool) -> None:
        torch.set_num_threads(self.threads)
        if self.device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        draws = {k: v.to(self.device) for k, v in self.objective.draw(self.generator, self.batch_size).items()}
        means = {k: v.mean() for k, v in self.objective.weights(self.batch, draws).items()}
        autocast = torch.autocast(self.device.type, dtype=torch.bfloat16) if self.bf16 else nullcontext()
        with autocast:
            loss = self.module(self.batch, draws, means)["loss"]
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.ema.update(self.policy)
        if self.device.type == "cuda":
            torch.cuda.synchronize()
        elapsed = time.perf_counter() - start
        if record:
            self.times.append(elapsed)
        else:
            self.warmup_s = getattr(self, "warmup_s", 0.0) + elapsed


class DistributedStepper:
    """A data-parallel mode: `ranks` worker processes, each a one-thread fast Stepper wrapped in DDP.

    `step(record)` runs one step on every rank at once; the times are rank 0's (DDP's gradient
    all-reduce makes the ranks wait for each other), and `batch_size` counts the samples of all ranks.
    """

    def __init__(self, arch: str, size: int, data: dict, args: argparse.Namespace, mode: str) -> None:
        import multiprocessing as mp
        import socket

        ranks = MODES[mode]["ranks"]
        rank_batch = max(1, int(args.batch_size * MODES[mode]["rank_batch"]))
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        ctx = mp.get_context("spawn")
        self.pipes, self.workers = [], []
        for rank in range(ranks):
            parent, child = ctx.Pipe()
            worker = ctx.Process(target=_distributed_worker, args=(rank, ranks, port, arch, size, data, args, rank_batch, child))
            worker.start()
            self.pipes.append(parent)
            self.workers.append(worker)
        for pipe in self.pipes:
            self.settings_text = pipe.recv()
        self.settings_text += f" ddp={ranks}x{rank_batch}"
        self.batch_size = ranks * rank_batch
        self.bf16 = False
        self.times: list[float] = []
        self.warmup_s = 0.0

    def step(self, record: bool) -> None:
        for pipe in self.pipes:
            pipe.send("step")
        elapsed = [pipe.recv() for pipe in self.pipes][0]
        if record:
            self.times.append(elapsed)
        else:
            self.warmup_s += elapsed

    def close(self) -> None:
        for pipe in self.pipes:
            pipe.send(None)
        for worker in self.workers:
            worker.join()


def _distributed_worker(rank, ranks, port, arch, size, data, args, rank_batch, pipe) -> None:
    import torch.distributed as dist

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_flush_denormal(not args.keep_denormals)
    dist.init_process_group("gloo", rank=rank, world_size=ranks)
    stepper = Stepper(run_config(arch, size, data, args, rank_batch), "fast", torch.device("cpu"), 1, distributed=True)
    pipe.send(stepper.settings.describe())
    while pipe.recv() is not None:
        stepper.step(record=True)
        pipe.send(stepper.times[-1])
    dist.destroy_process_group()


def loader_rate(config, workers: int, batches: int, batch_size: int) -> float:
    from torch.utils.data import DataLoader

    from strnet.data.dataset import build_datasets

    dataset = build_datasets(config.datasets, config.sampling, "train")
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=True, num_workers=workers, generator=torch.Generator().manual_seed(0))
    iterator = iter(loader)
    next(iterator)  # start-up (worker processes, memmap open) is not the steady rate
    start, count = time.perf_counter(), 0
    for _ in range(batches):
        try:
            count += next(iterator)["obs_image"].shape[0]
        except StopIteration:
            iterator = iter(loader)
    return count / (time.perf_counter() - start)


def load_line() -> str:
    try:
        return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "load average unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--archs", nargs="+", default=["strnet", "nomad"], choices=sorted(REFERENCE))
    parser.add_argument("--recipe", default="reference", choices=["reference", "cpu"],
                        help="the models and objective: the reference configs, or the shipped CPU presets (strnet, nomad)")
    parser.add_argument("--image-sizes", type=int, nargs="+", default=[32, 96], help="square image sizes (ViNT too)")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--rounds", type=int, default=6, help="measured rounds after one warm-up round")
    parser.add_argument("--steps", type=int, default=2, help="steps per mode per round")
    parser.add_argument("--modes", nargs="+", default=["eager", "fast"], choices=list(MODES))
    parser.add_argument("--workers", type=int, nargs="*", default=[], help="also measure the data loader with these worker counts")
    parser.add_argument("--loader-batches", type=int, default=20)
    parser.add_argument("--context-size", type=int, default=None)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="config keys for every model, as strnet train's overrides (e.g. obs_encoder=convnet-tiny)")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--keep-denormals", action="store_true", help="do not flush denormals to zero (the trainer flushes them on CPU)")
    args = parser.parse_args()
    if args.recipe == "cpu" and set(args.archs) - {"strnet", "nomad"}:
        parser.error(f"--recipe cpu: the CPU presets exist for strnet and nomad, not {sorted(set(args.archs) - {'strnet', 'nomad'})}")
    if "eager" not in args.modes:
        args.modes = ["eager"] + args.modes  # the baseline of every ratio
    device = torch.device(args.device)
    if device.type == "cpu" and not args.keep_denormals:
        torch.set_flush_denormal(True)
    threads = torch.get_num_threads()

    from strnet.data.splits import write_split
    from strnet.data.synthetic import write_synthetic_dataset

    machine = (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
               f"{threads} threads by default, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}")
    if device.type == "cuda":
        machine += f", {torch.cuda.get_device_name()}"
    print(f"machine: {machine}; device {device}, batch {args.batch_size}, {args.rounds} rounds x {args.steps} steps per mode")
    print(f"recipe: {args.recipe}" + (f", overrides: {' '.join(args.set)}" if args.set else ""))
    rows, loaders = [], []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        data = {}
        if args.workers:
            write_synthetic_dataset(root / "syn", num_trajectories=8, length=60, size=(160, 120))
            folders = write_split(root / "syn", root / "splits", 0.75, 0, "recon")
            data = {"data_folder": str(root / "syn"), "train": str(folders["train"]), "test": str(folders["test"])}
        else:
            data = {"data_folder": str(root), "train": str(root)}
        for arch in args.archs:
            for size in args.image_sizes:
                config = run_config(arch, size, data, args)
                steppers = {
                    mode: DistributedStepper(arch, size, data, args, mode) if "ranks" in MODES[mode] else Stepper(config, mode, device, threads)
                    for mode in args.modes
                }
                print(f"{arch} {size}x{size}: start, {load_line()}", flush=True)
                for round_ in range(args.rounds + 1):
                    for stepper in steppers.values():
                        for _ in range(args.steps):
                            stepper.step(record=round_ > 0)
                torch.set_num_threads(threads)
                base = args.batch_size / statistics.median(steppers["eager"].times)
                for mode, stepper in steppers.items():
                    seconds = statistics.median(stepper.times)
                    rate = stepper.batch_size / seconds
                    if isinstance(stepper, DistributedStepper):
                        settings = stepper.settings_text
                        stepper.close()
                    else:
                        settings = stepper.settings.describe() + (" bf16-autocast" if stepper.bf16 else "")
                    rows.append((arch, size, mode, settings, rate, seconds, rate / base))
                    print(f"  {mode}: {rate:.1f} samples/s, {seconds * 1000:.0f} ms/step, x{rate / base:.2f} "
                          f"(first round {stepper.warmup_s:.1f} s)", flush=True)
                print(f"{arch} {size}x{size}: end, {load_line()}", flush=True)
                fast = min(s for a, z, m, _, _, s, _ in rows if a == arch and z == size)
                for w in args.workers:
                    rate = loader_rate(config, w, args.loader_batches, args.batch_size)
                    loaders.append((arch, size, w, rate, rate * fast / args.batch_size))
                del steppers
    print()
    print("| arch | image | mode | settings | samples/s | ms/step | x eager (samples/s) |")
    print("|---|---|---|---|---|---|---|")
    for arch, size, mode, settings, rate, seconds, ratio in rows:
        print(f"| {arch} | {size}x{size} | {mode} | {settings} | {rate:.1f} | {seconds * 1000:.0f} | {ratio:.2f} |")
    if loaders:
        print()
        print("| arch | image | loader workers | loader samples/s | headroom over the fastest step |")
        print("|---|---|---|---|---|")
        for arch, size, w, rate, headroom in loaders:
            print(f"| {arch} | {size}x{size} | {w} | {rate:.0f} | {headroom:.1f}x |")


if __name__ == "__main__":
    main()
