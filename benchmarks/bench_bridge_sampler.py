"""NaviBridger's deployment sampler against the uncached bridge sampling, per prior, in one run.

For each prior (gaussian, handcraft, cvae) of a NaviBridger at the reference config (96 x 96, NoMaD's UNet; randomly
initialised weights: the timing does not depend on them), the time to sample `--num-samples` trajectories from one
condition:
  uncached  `policy.sample_from_cond`: the condition repeated per trajectory, the UNet called eagerly 29 times
            (3N - 1 with churn), the FiLM biases recomputed in every call, the cVAE decoder run on the frames
            repeated per sample (the reference's computation)
  cached    `CachedBridgeSampler.sample`: the FiLM biases of the 20 evaluated sigmas once, convolutions as matrix
            products, the traced UNet, the cVAE decoder's frame part once for all samples
  onnx      (with --onnx) the onnxruntime backend's NumPy Heun sampler over the exported FiLM graphs
The modes take turns in rounds (a load change on a shared CPU spreads over all of them); the speed-up is the
uncached median over each mode's median. Both torch modes start from the same seed, and the largest difference
between their trajectories is printed (they compute the same samples to float rounding).

    .venv/bin/python benchmarks/bench_bridge_sampler.py [--priors gaussian handcraft cvae] [--num-samples 8]
        [--calls 10] [--rounds 3] [--threads 1] [--onnx]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--priors", nargs="+", default=["gaussian", "handcraft", "cvae"])
    parser.add_argument("--num-samples", type=int, default=8, help="trajectories per control step (strnet's default 8)")
    parser.add_argument("--calls", type=int, default=10, help="timed sampling calls per mode and round")
    parser.add_argument("--rounds", type=int, default=3, help="rounds over all modes (medians over all calls)")
    parser.add_argument("--threads", type=int, default=1, help="PyTorch and onnxruntime intra-op threads")
    parser.add_argument("--onnx", action="store_true", help="also time the onnxruntime backend (exports each policy first)")
    args = parser.parse_args()

    import numpy as np
    import torch

    import strnet
    from strnet.deploy.cached_sampler import CachedBridgeSampler

    torch.set_num_threads(args.threads)
    rows = []
    for prior in args.priors:
        torch.manual_seed(0)
        policy = strnet.build_policy("navibridger", prior_policy=prior).eval()
        w, h = policy.config.image_size
        g = torch.Generator().manual_seed(1)
        cond = torch.randn(1, policy.condition_size, generator=g)
        frames = torch.randn(1, 3 * (policy.config.context_size + 1), h, w, generator=g)
        sampler = CachedBridgeSampler(policy)
        n = args.num_samples
        modes = {
            "uncached": lambda seed: policy.sample_from_cond(cond, n, torch.Generator().manual_seed(seed), obs_img=frames)[0],
            "cached": lambda seed: sampler.sample(cond, n, torch.Generator().manual_seed(seed), obs_img=frames),
        }
        if args.onnx:
            from strnet.deploy.onnx_backend import OnnxBackend
            from strnet.deploy.onnx_export import export_onnx

            folder = tempfile.mkdtemp(prefix=f"strnet-onnx-navibridger-{prior}-")
            start = time.perf_counter()
            export_onnx(policy, folder)
            print(f"{prior}: exported ONNX in {time.perf_counter() - start:.0f} s", flush=True)
            backend = OnnxBackend(folder, threads=args.threads)
            cond_np, frames_np = cond.numpy(), frames.numpy()
            modes["onnx"] = lambda seed: backend.sample(cond_np, n, np.random.default_rng(seed), obs_img=frames_np)
        with torch.no_grad():
            difference = float((modes["uncached"](0) - modes["cached"](0)).abs().max())  # also warms up and traces
            for sample in modes.values():
                sample(0)
            times: dict[str, list[float]] = {name: [] for name in modes}
            for _ in range(args.rounds):
                for name, sample in modes.items():
                    for call in range(args.calls):
                        start = time.perf_counter()
                        sample(call)
                        times[name].append(time.perf_counter() - start)
        medians = {name: statistics.median(values) * 1000 for name, values in times.items()}
        for name, ms in medians.items():
            rows.append((prior, name, ms, medians["uncached"] / ms))
            print(f"{prior:10s} {name:9s} {ms:9.1f} ms  {medians['uncached'] / ms:6.2f}x", flush=True)
        print(f"{prior:10s} largest |cached - uncached| over the trajectories: {difference:.2e}", flush=True)

    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    print()
    print(f"NaviBridger, reference config (96 x 96, down_dims [64, 128, 256], 10 Heun steps with churn, NFE 29), "
          f"{args.num_samples} samples from one condition; median of {args.rounds} x {args.calls} calls per mode; "
          f"{args.threads} thread(s); {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}, torch {torch.__version__}"
          + (f"; load average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 min)" if load else ""))
    print(f"{'prior':11s}{'mode':10s}{'ms':>9s}{'speed-up':>10s}")
    for prior, name, ms, ratio in rows:
        print(f"{prior:11s}{name:10s}{ms:9.1f}{ratio:9.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
