"""Samples per second of a training step per architecture, next to the data loader's rate.

A training step is what `strnet train` runs per batch: the architecture's objective (encoder, noise
prediction and distance for STRNet/NoMaD with goal masking; distance and actions for ViNT), backward,
fused AdamW, EMA update. Models use the reference configs (STRNet/NoMaD: context 3, 96x96; ViNT:
context 5, 85x64) unless --image-size / --context-size say otherwise, with random weights and
random input tensors (the cost does not depend on them). The loader is `strnet.data.GNMDataset`
over a synthetic GNM dataset written to a temporary folder at the same image size and context
(frames cached in the memmap, as in training), read through a DataLoader with --workers workers.
"headroom" = loader rate / step rate (> 1: the model, not the data, bounds training).

    .venv/bin/python benchmarks/train_throughput.py [--archs strnet nomad vint] [--batch-size 8]
        [--steps 5] [--workers 0 2] [--device cpu|cuda] [--precision fp32|bf16] [--keep-denormals]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import torch

REFERENCE = {
    "strnet": {"model_type": "strnetnew", "context_size": 3, "len_traj_pred": 8, "image_size": [96, 96], "learn_angle": False},
    "nomad": {"model_type": "nomad", "context_size": 3, "len_traj_pred": 8, "image_size": [96, 96], "learn_angle": False},
    "vint": {"model_type": "vint", "context_size": 5, "len_traj_pred": 5, "image_size": [85, 64], "learn_angle": True},
}


def run_config(arch: str, data: dict, args: argparse.Namespace):
    from strnet.training.config import RunConfig

    keys = dict(REFERENCE[arch])
    if args.image_size:
        keys["image_size"] = list(args.image_size)
    if args.context_size is not None:
        keys["context_size"] = args.context_size
    return RunConfig.from_mapping({
        **keys, "batch_size": args.batch_size, "alpha": 0.5 if arch == "vint" else 1e-4,
        "datasets": {"recon": {**data, "end_slack": 0, "negative_mining": True}},
    })


def step_rate(config, args: argparse.Namespace) -> tuple[float, float]:
    """(samples/s median, seconds per step median) of the training step."""
    from strnet.models.policy import build_policy_from_config
    from strnet.training.ema import EMA
    from strnet.training.objectives import TrainingStep, build_objective
    from strnet.training.optim import build_optimizer

    device = torch.device(args.device)
    policy = build_policy_from_config(config.policy).to(device)
    objective = build_objective(config)
    module = TrainingStep(policy, objective).train()
    optimizer = build_optimizer(policy, config.train)
    ema = EMA(policy)
    cfg, b = config.policy, args.batch_size
    width, height = cfg.image_size
    batch = {
        "obs_image": torch.randn(b, 3 * (cfg.context_size + 1), height, width, device=device),
        "goal_image": torch.randn(b, 3, height, width, device=device),
        "actions": torch.cumsum(torch.rand(b, cfg.len_traj_pred, 4 if cfg.learn_angle else 2, device=device), dim=1),
        "distance": torch.randint(0, 20, (b,), device=device),
        "action_mask": torch.ones(b, device=device),
    }
    generator = torch.Generator().manual_seed(0)
    dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(args.precision)
    times = []
    for i in range(args.steps + 1):
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        draws = {k: v.to(device) for k, v in objective.draw(generator, b).items()}
        means = {k: v.mean() for k, v in objective.weights(batch, draws).items()}
        with torch.autocast(device.type, dtype=dtype, enabled=dtype is not None and device.type == "cuda"):
            loss = module(batch, draws, means)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        ema.update(policy)
        if device.type == "cuda":
            torch.cuda.synchronize()
        if i > 0:  # the first step builds kernels and allocates
            times.append(time.perf_counter() - start)
    seconds = statistics.median(times)
    return b / seconds, seconds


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--archs", nargs="+", default=["strnet", "nomad", "vint"], choices=sorted(REFERENCE))
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    parser.add_argument("--loader-batches", type=int, default=20)
    parser.add_argument("--image-size", type=int, nargs=2, default=None, metavar=("W", "H"))
    parser.add_argument("--context-size", type=int, default=None)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--precision", default="fp32", choices=("fp32", "bf16", "fp16"), help="autocast dtype (CUDA only)")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's choice)")
    parser.add_argument("--keep-denormals", action="store_true",
                        help="do not flush denormals to zero (the trainer flushes them on CPU); the slow baseline")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.device == "cpu" and not args.keep_denormals:
        torch.set_flush_denormal(True)

    from strnet.data.splits import write_split
    from strnet.data.synthetic import write_synthetic_dataset

    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} threads"
    if args.device == "cuda":
        machine += f", {torch.cuda.get_device_name()}"
    flush = args.device == "cpu" and not args.keep_denormals
    print(f"machine: {machine}; device {args.device}, precision {args.precision}, batch {args.batch_size}, denormals flushed: {flush}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        write_synthetic_dataset(root / "syn", num_trajectories=8, length=60, size=(160, 120))
        folders = write_split(root / "syn", root / "splits", 0.75, 0, "recon")
        data = {"data_folder": str(root / "syn"), "train": str(folders["train"]), "test": str(folders["test"])}
        for arch in args.archs:
            config = run_config(arch, data, args)
            rate, seconds = step_rate(config, args)
            loaders = {w: loader_rate(config, w, args.loader_batches, args.batch_size) for w in args.workers}
            rows.append((arch, config.policy, rate, seconds, loaders))
            print(f"{arch}: step {rate:.1f} samples/s ({seconds * 1000:.0f} ms/step); loader " +
                  ", ".join(f"{w} workers {r:.0f} samples/s" for w, r in loaders.items()), flush=True)
    print()
    print("| arch | context | image | train step samples/s | ms/step | " + " | ".join(f"loader ({w} workers) samples/s" for w in args.workers) + " | headroom |")
    print("|---|---|---|---|---|" + "---|" * len(args.workers) + "---|")
    for arch, cfg, rate, seconds, loaders in rows:
        headroom = max(loaders.values()) / rate
        print(f"| {arch} | {cfg.context_size} | {cfg.image_size[0]}x{cfg.image_size[1]} | {rate:.1f} | {seconds * 1000:.0f} | "
              + " | ".join(f"{loaders[w]:.0f}" for w in args.workers) + f" | {headroom:.0f}x |")


if __name__ == "__main__":
    main()
