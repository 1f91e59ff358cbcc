"""Closed-loop benchmark throughput: episodes per minute, sequential runner vs batched runner.

The same episodes (same tasks, seeds and policy) run with `strnet.evaluation.runner.run_tasks` (one
episode at a time in this process, as `strnet bench` without --batch-episodes) and with
`strnet.evaluation.batched_runner.run_tasks_batched` (`--batch-episodes` live episodes, simulators in
worker processes, one batched policy call per query kind and control step). Wall time includes
building every episode's scene and, for the batched runner, starting its worker processes. The two
runs alternate for `--rounds` rounds, so a change in machine load hits both; the ratio is of the summed
times. Every episode's record is compared between the two runners: per-episode metrics (outcome,
steps, collisions; path length, SPL and final distance within 1e-5) and, separately, any difference at
all (batched kernels round differently, so poses may differ in their last digits).

The policy is a checkpoint (`--policy RUN`) or, by default, an untrained policy built from the CPU
preset of `--arch` (cpu_strnet.yaml / cpu_nomad.yaml, at `--image-size`): the time per control step
does not depend on the weights, but episode lengths do, so compare runs of the same policy.

    nice -n 19 .venv/bin/python benchmarks/bench_episodes.py [--policy RUN] [--arch strnet] \
        [--tasks basic] [--episodes 4] [--batch-episodes 8] [--rounds 1] [--threads 1] [--batched-threads 2]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

PRESETS = {"strnet": "cpu_strnet.yaml", "nomad": "cpu_nomad.yaml"}


def build_preset_policy(arch: str, image_size: int):
    """An untrained policy built from the CPU preset of `arch` (cpu_strnet.yaml / cpu_nomad.yaml)."""
    import torch

    from strnet.config import policy_config_from_dict, read_yaml
    from strnet.models.policy import build_policy_from_config
    from strnet.training.config import resolve_config_path

    if arch not in PRESETS:
        raise SystemExit(f"--arch {arch}: no CPU preset; known: {', '.join(PRESETS)}")
    path = resolve_config_path(PRESETS[arch])
    raw = {**read_yaml(path), "image_size": [image_size, image_size]}
    torch.manual_seed(0)
    return build_policy_from_config(policy_config_from_dict(raw, source=str(path))).eval()


def compare(sequential: list[dict], batched: list[dict]) -> tuple[list[str], list[str]]:
    """-> (episodes whose records differ at all, timings aside; episodes whose outcome, steps or
    collisions differ, or whose path length / SPL / final distance / closest approach differ by more
    than 1e-5)."""
    skip = {"agent_time_s", "sim_time_s"}
    floats = {"path_length", "spl", "final_distance", "closest_approach"}
    exact, metric = [], []
    for a, b in zip(sequential, batched):
        where = f"{a['task']}/{a['env']}/{a['episode']}"
        keys = [k for k in a if k not in skip and a[k] != b.get(k)]
        if keys:
            exact.append(f"{where}: {', '.join(keys)}")
        bad = [k for k in ("success", "failure", "steps", "collisions") if a[k] != b[k]]
        bad += [k for k in floats if abs(float(a[k]) - float(b[k])) > 1e-5]
        if bad:
            metric.append(f"{where}: {', '.join(bad)}")
    return exact, metric


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default=None, help="a checkpoint (run folder); default: an untrained CPU-preset policy")
    parser.add_argument("--arch", default="strnet", help="architecture of the default untrained policy")
    parser.add_argument("--tasks", nargs="+", default=["basic"])
    parser.add_argument("--env", nargs="+", default=["indoor", "outdoor"])
    parser.add_argument("--episodes", type=int, default=4, help="episodes per task and environment")
    parser.add_argument("--batch-episodes", type=int, default=8)
    parser.add_argument("--image-size", type=int, default=32)
    parser.add_argument("--num-samples", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the sequential runner (strnet bench's default)")
    parser.add_argument("--batched-threads", type=int, default=2, help="torch threads of the batched runner's policy process")
    args = parser.parse_args()

    import torch

    from strnet.evaluation.batched_runner import build_agents, run_tasks_batched
    from strnet.evaluation.policy_agent import NavigationConfig, PolicyAgent
    from strnet.evaluation.runner import run_tasks
    from strnet.evaluation.tasks import build_task
    from strnet.sim.env import NavSim, SimConfig

    if args.policy is None:
        policy, label = build_preset_policy(args.arch, args.image_size), f"untrained {args.arch} ({PRESETS[args.arch]})"
    else:
        from strnet.loading import load_policy

        policy, label = load_policy(args.policy), args.policy
    config = SimConfig(image_size=(args.image_size, args.image_size))
    tasks = [build_task(name, env, episodes=args.episodes) for name in args.tasks for env in args.env]
    count = sum(t.episodes for t in tasks)
    load_before = os.getloadavg()
    seq_time = bat_time = 0.0
    mismatches: list[str] = []
    metric_mismatches: list[str] = []
    steps = 0
    for round_index in range(args.rounds):
        torch.set_num_threads(args.threads)
        start = time.perf_counter()
        sim = NavSim(config, render=True)
        agent = PolicyAgent(policy, NavigationConfig(num_samples=args.num_samples))
        sequential = run_tasks(sim, agent, tasks, progress=False)
        elapsed = time.perf_counter() - start
        seq_time += elapsed
        print(f"round {round_index}: sequential {count} episodes in {elapsed:.1f} s", flush=True)

        torch.set_num_threads(args.batched_threads)
        start = time.perf_counter()
        agents, _, batcher = build_agents("policy", args.batch_episodes, policy=policy,
                                          navigation=NavigationConfig(num_samples=args.num_samples))
        batched = run_tasks_batched(agents, tasks, config, batcher=batcher, progress=False)
        elapsed = time.perf_counter() - start
        bat_time += elapsed
        print(f"round {round_index}: batched ({args.batch_episodes} live) {count} episodes in {elapsed:.1f} s "
              f"({batcher.queries} queries in {batcher.calls} backend calls)", flush=True)
        exact, metric = compare(sequential, batched)
        mismatches += exact
        metric_mismatches += metric
        steps += sum(r["steps"] for r in sequential)
    load_after = os.getloadavg()
    total = count * args.rounds
    seq_rate, bat_rate = 60 * total / seq_time, 60 * total / bat_time
    print()
    print(f"policy: {label}; tasks {' '.join(args.tasks)} x {' '.join(args.env)}, {args.episodes} episodes each, "
          f"{args.num_samples} samples per step, {args.image_size}x{args.image_size} images, {args.rounds} round(s), "
          f"{steps} control steps per runner")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}; "
          f"load average {load_before[0]:.2f} before, {load_after[0]:.2f} after")
    print(f"sequential (threads {args.threads}): {seq_rate:.2f} episodes/min")
    print(f"batched ({args.batch_episodes} live episodes, threads {args.batched_threads}): {bat_rate:.2f} episodes/min")
    print(f"speed-up: {bat_rate / seq_rate:.2f}x")
    print(f"episodes whose per-episode metrics differ (outcome, steps, collisions; lengths beyond 1e-5): "
          f"{len(metric_mismatches)} of {total}")
    for line in metric_mismatches:
        print(f"  {line}")
    print(f"episodes whose records differ in any way (float rounding included): {len(mismatches)} of {total}")
    for line in mismatches:
        print(f"  {line}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
