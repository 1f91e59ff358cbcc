"""Is data loading the bottleneck? Loader samples/s with 0, 1 and 2 workers next to a training step.

Usage:
    .venv/bin/python benchmarks/data_loader.py [--trajectories 16 --length 120 --batch-size 32
        --batches 30 --train-batch-size 16 --train-steps 3]

Builds a synthetic GNM dataset in a temporary folder (160x120 JPEG frames, as the public datasets
store them after conversion), then measures, all in this one run on this machine:

1. frame stores, random access of one sample's 5 frames (context 3 + goal) at 96x96:
   decoding JPEGs per access (DiskFrames, the reference's on-disk path), an LMDB of JPEG bytes (the
   reference's cache layout, decoded per access), an LMDB of decoded uint8 frames, and the
   memory-mapped uint8 array strnet uses (MemmapFrames);
2. GNMDataset through a DataLoader with 0, 1 and 2 workers (memory-mapped cache), samples/s;
3. one STRNet training step (encode, distance + masked noise loss, backward, AdamW) on the same
   batches, samples/s; reported as "loader figures only" if strnet.models.policy is absent.

LMDB rows need the `lmdb` package (in the `data` extra); without it they are reported as skipped.
"""

from __future__ import annotations

import argparse
import os
import platform
import random
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from strnet.data import DatasetConfig, GNMDataset, SamplingConfig
from strnet.data.frames import DiskFrames, MemmapFrames
from strnet.data.image import load_frame
from strnet.data.index import TrajectoryTable
from strnet.data.splits import write_split
from strnet.data.synthetic import write_synthetic_dataset
from strnet.data.trajectory import frame_path


def _rate(count: int, seconds: float) -> float:
    return count / seconds if seconds > 0 else float("inf")


def bench_frame_stores(data: Path, names: list[str], cache_dir: Path, image_size, accesses: int) -> dict[str, float]:
    """Frames per second of random 5-frame accesses for each store."""
    table = TrajectoryTable.read(data, names)
    rng = random.Random(0)
    picks = []
    for _ in range(accesses):
        traj = rng.randrange(len(names))
        t = rng.randrange(3, table.length(traj))
        picks.append((traj, [t - 3, t - 2, t - 1, t], rng.randrange(len(names)), rng.randrange(table.length(0))))
    results: dict[str, float] = {}

    def run(name, get):
        start = time.perf_counter()
        for traj, context, goal_traj, goal in picks:
            get(traj, context)
            get(goal_traj, [min(goal, table.length(goal_traj) - 1)])
        results[name] = _rate(5 * len(picks), time.perf_counter() - start)

    disk = DiskFrames(data, table, image_size)
    run("decode JPEG per access", disk.get)
    memmap = MemmapFrames.open_or_build(data, table, image_size, cache_dir)
    memmap.get(0, [0])
    run("memory-mapped uint8 (strnet)", memmap.get)
    try:
        import lmdb
    except ImportError:
        print("lmdb not installed: LMDB rows skipped (pip install lmdb)")
        return results
    width, height = image_size
    for label, encode in (
        ("LMDB of JPEG bytes (reference)", lambda folder, i: frame_path(folder, i).read_bytes()),
        ("LMDB of decoded uint8", lambda folder, i: load_frame(frame_path(folder, i), image_size).tobytes()),
    ):
        env = lmdb.open(str(cache_dir / f"{len(results)}.lmdb"), map_size=1 << 32, readonly=False, lock=False)
        with env.begin(write=True) as txn:
            for traj, name in enumerate(names):
                for i in range(table.length(traj)):
                    txn.put(f"{traj}/{i}".encode(), encode(data / name, i))
        decoded = "decoded" in label

        def get(traj, indices, env=env, decoded=decoded):
            with env.begin() as txn:
                out = []
                for i in indices:
                    buffer = txn.get(f"{traj}/{i}".encode())
                    if decoded:
                        out.append(np.frombuffer(buffer, dtype=np.uint8).reshape(height, width, 3).copy())
                    else:
                        out.append(load_frame(buffer, image_size))
                return np.stack(out)

        run(label, get)
        env.close()
    return results


def bench_loader(dataset: GNMDataset, batch_size: int, batches: int, workers: int) -> tuple[float, list[dict]]:
    """Steady-state samples/s (the first batch, which includes worker start-up, is not timed)."""
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=True, num_workers=workers, drop_last=True,
                        generator=torch.Generator().manual_seed(0), persistent_workers=False)
    iterator = iter(loader)
    kept = [next(iterator)]
    start = time.perf_counter()
    for _ in range(batches):
        kept.append(next(iterator))
    return _rate(batches * batch_size, time.perf_counter() - start), kept[:3]


def bench_train_step(batch: dict, steps: int) -> float | None:
    """Samples/s of a STRNet training step on `batch`, or None when no policy module exists yet."""
    try:
        import strnet
        from strnet.geometry import positions_to_deltas

        policy = strnet.build_policy("strnet")
    except (ImportError, AttributeError) as error:
        print(f"no training step: strnet.models.policy is not available ({error}); loader figures only")
        return None
    policy.train()
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    scheduler = policy.noise_scheduler
    obs, goal = batch["obs_image"], batch["goal_image"]
    deltas = positions_to_deltas(batch["actions"][..., :2])
    low, high = policy.action_min, policy.action_max
    actions = ((deltas - low) / (high - low) * 2 - 1).clamp(-1, 1)
    mask = batch["action_mask"]

    def step():
        cond = policy.encode(obs, goal)
        distance_loss = torch.nn.functional.mse_loss(policy.predict_distance(cond).squeeze(-1), batch["distance"].float())
        noise = torch.randn_like(actions)
        timesteps = torch.randint(0, scheduler.config.num_train_timesteps, (len(actions),))
        noisy = scheduler.add_noise(actions, noise, timesteps)
        per_sample = (policy.predict_noise(noisy, timesteps, cond) - noise).pow(2).mean(dim=(1, 2))
        loss = 1e-4 * distance_loss + (1 - 1e-4) * (per_sample * mask).mean() / (mask.mean() + 1e-2)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    step()  # warm-up
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return _rate(steps * len(obs), time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trajectories", type=int, default=16)
    parser.add_argument("--length", type=int, default=120)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--batches", type=int, default=30)
    parser.add_argument("--accesses", type=int, default=400)
    parser.add_argument("--train-batch-size", type=int, default=16)
    parser.add_argument("--train-steps", type=int, default=3)
    args = parser.parse_args(argv)

    print(f"machine: {platform.platform()}, {os.cpu_count()} CPUs, torch {torch.__version__} "
          f"({torch.get_num_threads()} threads), python {sys.version.split()[0]}")
    print(f"command: {' '.join([Path(sys.argv[0]).name] + (argv if argv is not None else sys.argv[1:]))}")
    image_size = (96, 96)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        data = root / "recon"
        names = write_synthetic_dataset(data, args.trajectories, args.length, size=(160, 120))
        splits = write_split(data, root / "splits", train_frac=1.0)
        print(f"dataset: {args.trajectories} trajectories x {args.length} frames, 160x120 JPEG -> {image_size[0]}x{image_size[1]}")

        stores = bench_frame_stores(data, names, root / "stores", image_size, args.accesses)
        print("\nframe store (random access, frames/s):")
        baseline = stores["decode JPEG per access"]
        for label, rate in stores.items():
            print(f"  {label:34s} {rate:10.0f}   x{rate / baseline:6.1f} vs decode")

        sampling = SamplingConfig(context_size=3, len_traj_pred=8, image_size=image_size, cache_dir=str(root / "cache"))
        config = DatasetConfig("recon", str(data), train=str(splits["train"]))
        start = time.perf_counter()
        dataset = GNMDataset(config, sampling, "train")
        print(f"\nfirst construction (poses, index, frame cache): {time.perf_counter() - start:.2f} s; "
              f"{len(dataset)} samples")
        start = time.perf_counter()
        dataset = GNMDataset(config, sampling, "train")
        print(f"cached construction: {time.perf_counter() - start:.3f} s")

        print(f"\nDataLoader, batch {args.batch_size}, memory-mapped cache (samples/s):")
        loader_rates = {}
        for workers in (0, 1, 2):
            loader_rates[workers], _ = bench_loader(dataset, args.batch_size, args.batches, workers)
            print(f"  workers={workers}: {loader_rates[workers]:8.0f}")
        no_cache = GNMDataset(config, SamplingConfig(**{**sampling.__dict__, "cache_frames": False}), "train")
        rate, _ = bench_loader(no_cache, args.batch_size, max(3, args.batches // 5), 0)
        print(f"  workers=0, decoding JPEGs per sample (no cache): {rate:8.0f}")

        batch = next(iter(DataLoader(dataset, batch_size=args.train_batch_size, shuffle=True,
                                     generator=torch.Generator().manual_seed(0))))
        train_rate = bench_train_step(batch, args.train_steps)
        if train_rate is not None:
            print(f"\nSTRNet training step (batch {args.train_batch_size}, CPU): {train_rate:.1f} samples/s "
                  f"({args.train_batch_size / train_rate:.2f} s/step)")
            ratio = loader_rates[0] / train_rate
            print(f"the loader with 0 workers supplies {ratio:.0f}x the samples the training step consumes: "
                  f"{'not' if ratio > 1 else 'IS'} the bottleneck on this machine")
    return 0


if __name__ == "__main__":
    sys.exit(main())
