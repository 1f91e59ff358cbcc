"""The paper's Table 5 for every method: parameters, forward FLOPs per control step, latency / NoMaD.

Parameters and FLOPs come from `strnet.evaluation.complexity` (reference configs: 96 x 96, ViNT
85 x 64; `--cpu-preset` uses the CPU presets' 32 x 32 light-trunk builds instead). Latency is the
median time of one control step (encode context + goal, predict the distance, sample 8 trajectories;
`strnet models`' control step, batch 1), measured for every method in alternating rounds and reported
as a ratio to NoMaD's median of the same run. Randomly initialised weights (the time does not depend on
them).

    nice -n 19 .venv/bin/python benchmarks/table5.py [--rounds 3] [--repeats 5] [--threads 1] [--json out.json]

The paper's numbers (ViNT / NoMaD / STRNet): parameters 14.04M / 13.60M / 11.83M, FLOPs 26.89M / 1.70M /
3.56M, time 30.08 / 36.06 / 36.52 ms. The encoder FLOPs outside the image trunks, in multiply-adds
(the "rest of encoder (MACs)" column), come close to the paper's NoMaD and STRNet FLOPs: the paper's
figures fit a counter that skipped the EfficientNet trunks (as `thop`, which counts only modules of the
exact registered types, does with efficientnet-pytorch's Conv2dStaticSamePadding) and reported MACs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5, help="timed control steps per method and round")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cpu-preset", action="store_true", help="the CPU presets' builds (32x32, their light trunk)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    import torch

    from strnet.evaluation.complexity import complexity_row, table5_markdown
    from strnet.evaluation.methods import METHODS, build_method_policy
    from strnet.models.commands import time_control_step

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    policies = {m.name: build_method_policy(m.name, cpu_preset=args.cpu_preset) for m in METHODS}
    rows = []
    for m in METHODS:
        row = complexity_row(policies[m.name])
        row["method"] = m.label
        rows.append(row)
    load_before = os.getloadavg()
    times: dict[str, list[float]] = {m.name: [] for m in METHODS}
    ratios: dict[str, list[float]] = {m.name: [] for m in METHODS}
    for _ in range(args.rounds):
        medians = {m.name: time_control_step(policies[m.name], args.repeats) for m in METHODS}
        for name, t in medians.items():
            times[name].append(t)
            ratios[name].append(t / medians["nomad"])
    for m, row in zip(METHODS, rows):
        row["latency_ms"] = 1000 * statistics.median(times[m.name])
        row["latency_ratio"] = statistics.median(ratios[m.name])
    load_after = os.getloadavg()
    print(table5_markdown(rows))
    print(f"\nFLOPs: torch.utils.flop_counter, forward, batch 1 (a multiply-add = 2 FLOPs); control step = encode + "
          f"distance + {rows[0]['num_samples']} sampled trajectories. Latency: median of {args.repeats} control steps x "
          f"{args.rounds} rounds, ratio to NoMaD per round (median), {args.threads} thread(s), "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load average {load_before[0]:.2f} "
          f"before / {load_after[0]:.2f} after.")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
