"""`strnet quickstart`: the whole pipeline on a laptop CPU in under 20 minutes.

1. generate a small MiniWorld dataset with the privileged expert (`strnet sim generate`);
2. train STRNet and NoMaD on it for a few minutes each with the shipped CPU recipe
   (`cpu_strnet.yaml`, `cpu_nomad.yaml`: light trunk, `strnet train`);
3. measure their topological-map localisation on the test split (`strnet eval`);
4. run the basic closed-loop tasks, indoor and outdoor, for both policies and the reference agents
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
    scenes: int = 64
    image_size: tuple[int, int] = (32, 32)
    train_minutes: float = 4.5
    batch_size: int = 16
    episodes: int = 5
    num_samples: int = 4
    seed: int = 0

    def __post_init__(self) -> None:
        if self.scenes < 4 or self.episodes < 1 or self.train_minutes <= 0 or self.batch_size < 2:
            raise ValueError(f"quickstart budget needs scenes >= 4 (two test trajectories for negatives), episodes >= 1, train_minutes > 0, batch_size >= 2; got {self}")


def training_config(arch: str, data_dir: Path, budget: QuickstartBudget) -> dict:
    """The shipped CPU recipe (`cpu_<arch>.yaml`) on the generated dataset, cut to the budget."""
    from strnet.training.config import PRESETS_DIR

    config = yaml.safe_load((PRESETS_DIR / f"cpu_{arch}.yaml").read_text())
    data_config = yaml.safe_load((data_dir / "data_config.yaml").read_text())
    dataset = dict(next(iter(config["datasets"].values())))
    dataset.update(
        data_folder=str(data_dir / DATASET), train=str(data_dir / "splits" / DATASET / "train"),
        test=str(data_dir / "splits" / DATASET / "test"),
        metric_waypoint_spacing=float(data_config[DATASET]["metric_waypoint_spacing"]),
    )
    config.update(
        project_name="strnet-quickstart", run_name=f"quickstart-{arch}", seed=budget.seed, batch_size=budget.batch_size,
        max_minutes=budget.train_minutes, image_size=list(budget.image_size), datasets={DATASET: dataset},
    )
    return config


def localisation_top1(run_dir: Path, log: Path) -> tuple[float, float]:
    """(localisation top-1 of a run's EMA weights on the test split (`strnet eval`), seconds taken)."""
    out = run_dir / "eval-localisation.json"
    seconds = _run(f"localisation {run_dir.name}", ["eval", str(run_dir), "--localisation-trajectories", "8",
                                                    "--max-batches", "4", "--out", str(out)], log)
    results = json.loads(out.read_text())["results"]
    return float(next(iter(results.values()))["loc_top1"]), seconds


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
    top1 = {}
    for arch, run_dir in runs.items():
        top1[arch], timings[f"localisation {arch}"] = localisation_top1(run_dir, log)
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
    top1_text = "Localisation top-1 on the test split's topological maps (a node every 1 m; chance ~0.15): " + ", ".join(
        f"{arch} {value:.2f}" for arch, value in top1.items()) + "."
    total = sum(timings.values())
    budget_text = (
        f"Budget (not the paper's setting): {budget.scenes} generated scenes at {width}x{height}, "
        f"{budget.train_minutes:g} min of CPU training per policy with the cpu_<arch>.yaml recipe (light convnet-small "
        f"trunks; STRNet with one graph block; batch {budget.batch_size}, seed {budget.seed}), "
        f"{budget.episodes} episodes per task and environment, {budget.num_samples} action samples per step. "
        f"Wall time {total / 60:.1f} min."
    )
    report = "\n".join(["# strnet quickstart", "", table, "", top1_text, "", budget_text, "", "| stage | seconds |", "|---|---|"]
                       + [f"| {k} | {v:.0f} |" for k, v in timings.items()])
    (out / "comparison.md").write_text(report + "\n")
    (out / "comparison.json").write_text(json.dumps({"tables": tables, "localisation_top1": top1, "timings_s": timings, "budget": asdict(budget)}, indent=2))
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
