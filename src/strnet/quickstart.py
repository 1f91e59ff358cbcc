"""`strnet quickstart`: the whole pipeline on a laptop CPU in under 20 minutes.

1. generate a small MiniWorld dataset with the privileged expert (`strnet sim generate`);
2. train a small STRNet and a small NoMaD on it for a few minutes each (`strnet train`);
3. run the basic closed-loop tasks, indoor and outdoor, for both policies and the reference agents
   (`strnet bench`), and print and save the comparison table and trajectory plots.

Every stage runs the real command line in its own process (MiniWorld allows one renderer per
process). The budget is tiny on purpose and printed with the results: these figures say the
pipeline works end to end, not how the paper's models compare (docs/design.md, "Closed-loop benchmark", lists those).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import yaml

DATASET = "quickstart_sim"


@dataclass(frozen=True)
class QuickstartBudget:
    scenes: int = 16
    # 32x32 rather than 64x64: ~1.5x the optimiser steps in the same minutes (~225 vs ~150 STRNet steps),
    # which lowered the validation action MSE more than the finer images helped.
    image_size: tuple[int, int] = (32, 32)
    train_minutes: float = 4.0
    batch_size: int = 16
    episodes: int = 5
    num_samples: int = 4
    seed: int = 0

    def __post_init__(self) -> None:
        if self.scenes < 4 or self.episodes < 1 or self.train_minutes <= 0 or self.batch_size < 2:
            raise ValueError(f"quickstart budget needs scenes >= 4 (two test trajectories for negatives), episodes >= 1, train_minutes > 0, batch_size >= 2; got {self}")


def training_config(arch: str, data_dir: Path, budget: QuickstartBudget) -> dict:
    """A small training run in the reference YAML layout, on the generated dataset."""
    data_config = yaml.safe_load((data_dir / "data_config.yaml").read_text())
    spacing = float(data_config[DATASET]["metric_waypoint_spacing"])
    return {
        "project_name": "strnet-quickstart",
        "run_name": f"quickstart-{arch}",
        "model_type": arch,
        "use_wandb": False,
        "seed": budget.seed,
        "batch_size": budget.batch_size,
        "epochs": 1000,  # the time budget ends the run
        "max_minutes": budget.train_minutes,
        # A few hundred steps, not the reference's days: a higher lr than its 1e-4, and a warm-up of a
        # tenth of an epoch (~15 steps). A one-epoch warm-up lasted the whole 4-minute run.
        "lr": 1e-3,
        "optimizer": "adamw",
        "scheduler": "cosine",
        "warmup": True,
        "warmup_epochs": 0.1,
        # The reference EMA (power 0.75) averages over the last ~50 of ~200 steps and lagged the live
        # weights in these short runs; power 0.5 averages over ~15.
        "ema_power": 0.5,
        "num_workers": 0,  # a worker process would compete with the two training threads on a laptop CPU
        "context_size": 3,
        "len_traj_pred": 8,
        "image_size": list(budget.image_size),
        "goal_mask_prob": 0.5,
        "alpha": 1e-4,  # 0.1 and 0.5 were tried: no better distance MSE, worse action MSE
        "distance": {"min_dist_cat": 0, "max_dist_cat": 20},
        "action": {"min_dist_cat": 3, "max_dist_cat": 20},
        "print_log_freq": 10,
        "image_log_freq": 0,
        "eval_freq": 1000,  # validate once, at the end of the time budget (an epoch-end pass costs training time)
        "datasets": {
            DATASET: {
                "data_folder": str(data_dir / DATASET),
                "train": str(data_dir / "splits" / DATASET / "train"),
                "test": str(data_dir / "splits" / DATASET / "test"),
                "end_slack": 0,
                "goals_per_obs": 1,
                "negative_mining": True,
                "metric_waypoint_spacing": spacing,
            }
        },
    }


def _run(step: str, args: list[str], log: Path) -> float:
    """Run `strnet ARGS` in a child process, echoing its output to the console and a log file."""
    command = [sys.executable, "-m", "strnet.cli", *args]
    print(f"\n== {step}: strnet {' '.join(args)}", flush=True)
    start = time.perf_counter()
    with log.open("a") as f:
        f.write(f"$ strnet {' '.join(args)}\n")
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert process.stdout is not None
        for line in process.stdout:
            sys.stdout.write(line)
            f.write(line)
        code = process.wait()
    if code != 0:
        raise RuntimeError(f"quickstart step '{step}' failed (exit {code}); see {log}")
    return time.perf_counter() - start


def run_quickstart(out: Path, budget: QuickstartBudget) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    log = out / "quickstart.log"
    log.write_text("")
    timings: dict[str, float] = {}
    width, height = budget.image_size
    data_dir = out / "data"
    timings["generate"] = _run(
        "generate",
        ["sim", "generate", "--out", str(data_dir), "--scenes", str(budget.scenes), "--name", DATASET,
         "--image-size", str(width), str(height), "--test-fraction", "0.25", "--no-progress"],
        log,
    )
    runs = {}
    for arch in ("strnet", "nomad"):
        config_path = out / f"train_{arch}.yaml"
        config_path.write_text(yaml.safe_dump(training_config(arch, data_dir, budget), sort_keys=False))
        run_dir = out / "runs" / arch
        timings[f"train {arch}"] = _run(f"train {arch}", ["train", "-c", str(config_path), "--run-dir", str(run_dir), "--device", "cpu"], log)
        runs[arch] = run_dir
    agents = {"expert": "expert", "random": "random", **{arch: str(path) for arch, path in runs.items()}}
    tables = {}
    for label, spec in agents.items():
        bench_dir = out / "bench" / label
        timings[f"bench {label}"] = _run(
            f"bench {label}",
            ["bench", "--policy", spec, "--task", "basic", "--env", "indoor", "outdoor", "--episodes", str(budget.episodes),
             "--image-size", str(width), str(height), "--num-samples", str(budget.num_samples), "--plots", "3",
             "--out", str(bench_dir), "--no-progress"],
            log,
        )
        tables[label] = json.loads((bench_dir / "summary.json").read_text())["rows"]
    from strnet.evaluation.report import comparison_markdown

    table = comparison_markdown(tables)
    total = sum(timings.values())
    budget_text = (
        f"Budget (not the paper's setting): {budget.scenes} generated scenes at {width}x{height}, "
        f"{budget.train_minutes:g} min of CPU training per policy (batch {budget.batch_size}, seed {budget.seed}), "
        f"{budget.episodes} episodes per task and environment, {budget.num_samples} action samples per step. "
        f"Wall time {total / 60:.1f} min."
    )
    report = "\n".join(["# strnet quickstart", "", table, "", budget_text, "", "| stage | seconds |", "|---|---|"]
                       + [f"| {k} | {v:.0f} |" for k, v in timings.items()])
    (out / "comparison.md").write_text(report + "\n")
    (out / "comparison.json").write_text(json.dumps({"tables": tables, "timings_s": timings, "budget": asdict(budget)}, indent=2))
    print("\n" + report)
    print(f"\nwrote {out / 'comparison.md'}, {out / 'comparison.json'} and plots under {out / 'bench'}")
    return out / "comparison.md"


def run(args: argparse.Namespace) -> int:
    budget = QuickstartBudget(
        scenes=args.scenes, image_size=tuple(args.image_size), train_minutes=args.train_minutes,
        batch_size=args.batch_size, episodes=args.episodes, num_samples=args.num_samples, seed=args.seed,
    )
    run_quickstart(Path(args.out), budget)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    defaults = QuickstartBudget()
    parser = subparsers.add_parser(
        "quickstart", help="generate sim data, train small STRNet and NoMaD, benchmark them closed loop (CPU, < 20 min)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--out", default="quickstart_out", help="output folder")
    parser.add_argument("--scenes", type=int, default=defaults.scenes)
    parser.add_argument("--image-size", nargs=2, type=int, default=list(defaults.image_size), metavar=("W", "H"))
    parser.add_argument("--train-minutes", type=float, default=defaults.train_minutes, help="training time per policy")
    parser.add_argument("--batch-size", type=int, default=defaults.batch_size)
    parser.add_argument("--episodes", type=int, default=defaults.episodes, help="episodes per task and environment")
    parser.add_argument("--num-samples", type=int, default=defaults.num_samples)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.set_defaults(func=run)
