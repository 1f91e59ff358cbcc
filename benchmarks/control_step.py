"""Time of one control step: localise over a 7-node window, then sample 8 trajectories.

For STRNet, NoMaD and ViNT (reference configs, randomly initialised weights: the timing does not
depend on them), in one run:
  reference  the reference computation: the stacked context re-encoded for every candidate node
             (one batched `encode` over 7 x (c+1) frames), then the reference's sampling (the
             condition repeated per trajectory, 10 eager UNet calls)
  cached     strnet's frame-feature cache: one new frame through the observation trunk, the goal
             trunk once per candidate, the fusion on shared tokens; then strnet's CachedSampler
             (FiLM biases once per control step, convolutions as matrix products, traced UNet)
each with PyTorch and with onnxruntime (graphs from `strnet export onnx`). Ratios are against the
PyTorch reference of the same architecture in the same run; the four combinations take turns in
rounds.

    .venv/bin/python benchmarks/control_step.py [--archs strnet nomad vint] [--steps 10] [--rounds 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time

import numpy as np


def time_steps(navigators: list, topomap, frames, steps: int, rounds: int) -> list[tuple[list[float], list[float], list[float]]]:
    """Per navigator: (step, localise, sample) seconds of `rounds` x `steps` control steps.

    Each round runs every navigator for `steps` consecutive steps (after one untimed warm-up step), as
    a robot runs one mode continuously with its weights warm in the CPU caches; the rounds spread a
    change in machine load (a shared CPU) over all modes instead of whichever ran during it.
    """
    context = navigators[0].backend.context_size
    timings = [([], [], []) for _ in navigators]
    for _ in range(rounds):
        for navigator, (times, localise, sample) in zip(navigators, timings):
            navigator.reset(topomap, start_node=3)  # window 0..6: seven candidate nodes (radius 3)
            for frame in frames[:context]:
                navigator.step(frame)  # fill the context (not timed)
            for i in range(steps + 1):
                frame = frames[(context + i) % len(frames)]
                start = time.perf_counter()
                decision = navigator.step(frame)
                elapsed = time.perf_counter() - start
                assert decision.ready and len(decision.distances) == 7
                navigator.closest_node = 3  # keep a full 7-node window on every step
                if i > 0:  # the first step warms up kernels and traces the sampler
                    times.append(elapsed)
                    localise.append(navigator.last_timings["localise"])
                    sample.append(navigator.last_timings["sample"])
    return timings


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--archs", nargs="+", default=["strnet", "nomad", "vint"])
    parser.add_argument("--steps", type=int, default=10, help="timed steps per mode and round")
    parser.add_argument("--rounds", type=int, default=3, help="rounds over all modes (medians over all of them)")
    parser.add_argument("--threads", type=int, default=1, help="PyTorch and onnxruntime intra-op threads")
    parser.add_argument("--no-onnx", action="store_true")
    args = parser.parse_args()

    import torch

    import strnet
    from strnet.deploy.backend import TorchBackend
    from strnet.deploy.navigator import Navigator, NavigatorConfig
    from strnet.deploy.topomap import Topomap

    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    rows = []
    for arch in args.archs:
        torch.manual_seed(0)
        policy = strnet.build_policy(arch).eval()
        w, h = policy.config.image_size
        frames = [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(16)]
        topomap = Topomap.from_frames([rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(10)])
        backends = [("torch", TorchBackend(policy))]
        if not args.no_onnx:
            from strnet.deploy.onnx_backend import OnnxBackend
            from strnet.deploy.onnx_export import export_onnx

            folder = tempfile.mkdtemp(prefix=f"strnet-onnx-{arch}-")
            start = time.perf_counter()
            export_onnx(policy, folder)
            print(f"{arch}: exported ONNX in {time.perf_counter() - start:.0f} s", flush=True)
            backends.append(("onnxruntime", OnnxBackend(folder, threads=args.threads)))
        runs = [(name, backend, mode) for name, backend in backends for mode in ("reference", "cached")]
        navigators = [Navigator(backend, NavigatorConfig(radius=3, num_samples=8, mode=mode), seed=0) for _, backend, mode in runs]
        baseline = None
        for (backend_name, _, mode), timings in zip(runs, time_steps(navigators, topomap, frames, args.steps, args.rounds)):
            medians = [statistics.median(values) * 1000 for values in timings]  # step, localise, sample
            baseline = medians if baseline is None else baseline
            rows.append((arch, backend_name, mode, [(m, b / m) for m, b in zip(medians, baseline)]))
            print(f"{arch:7s} {backend_name:12s} {mode:10s} {medians[0]:9.1f} ms (localise {medians[1]:.1f} ms, "
                  f"sample {medians[2]:.1f} ms)", flush=True)

    print()
    print(f"control step = localise over 7 nodes + sample 8 trajectories; median of {args.rounds} x {args.steps} steps; "
          f"{args.threads} thread(s); {platform.processor() or platform.machine()}, torch {torch.__version__}")
    print("step = the whole control step (frame preparation, the new frame's observation trunk in cached mode, "
          "localise, sample); localise = the encoders + distance head over the window; sample = 8 trajectories")
    print(f"{'arch':8s}{'backend':13s}{'mode':11s}" + "".join(f"{name + ' ms':>13s}{'speed-up':>10s}" for name in ("step", "localise", "sample")))
    for arch, backend_name, mode, cells in rows:
        print(f"{arch:8s}{backend_name:13s}{mode:11s}" + "".join(f"{ms:13.1f}{ratio:9.2f}x" for ms, ratio in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
