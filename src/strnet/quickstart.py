"""`strnet quickstart`: the whole pipeline on a laptop CPU in under 20 minutes.

1. generate a small MiniWorld dataset with the privileged expert (`strnet sim generate`);
2. train STRNet and NoMaD on it for a few minutes each, side by side with one thread each, with the
   shipped CPU recipe (`cpu_strnet.yaml`, `cpu_nomad.yaml`: light trunk, `strnet train`);
3. measure their topological-map localisation on the test split (`strnet eval`);
4. run the basic closed-loop tasks, indoor and outdoor, for both policies and the reference agents
   (`strnet bench`), and print and save the comparison table and trajectory plots.

Every stage runs the real command line in its own process (MiniWorld allows one renderer per
process), `workers` of them at a time; each writes its output to OUT/logs/<stage>.log. The budget
is tiny on purpose and printed with the results: these figures say the pipeline works end to end,
not how the paper's models compare (docs/design.md, "Closed-loop benchmark", lists those).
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
    scenes: int = 200
    image_size: tuple[int, int] = (32, 32)
    train_minutes: float = 12.0
    batch_size: int = 16
    episodes: int = 5
    num_samples: int = 4
    seed: int = 0
    test_fraction: float = 0.1
    workers: int = 2  # processes side by side: generation workers, trainings, benches

    def __post_init__(self) -> None:
        if self.scenes < 4 or self.episodes < 1 or self.train_minutes <= 0 or self.batch_size < 2 or self.workers < 1:
            raise ValueError("quickstart budget needs scenes >= 4 (two test trajectories for negatives), episodes >= 1, "
                             f"train_minutes > 0, batch_size >= 2, workers >= 1; got {self}")
        if not 0 < self.test_fraction < 1 or round(self.scenes * self.test_fraction) < 2:
            raise ValueError(f"quickstart budget needs a test split of at least 2 scenes (scenes x test_fraction); got {self}")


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
        cpu_threads=1 if budget.workers > 1 else "auto",  # the two trainings run side by side
    )
    return config


def localisation_job(run_dir: Path) -> list[str]:
    """`strnet eval` arguments for a run's topological-map localisation on the test split."""
    return ["eval", str(run_dir), "--localisation-trajectories", "8", "--max-batches", "4",
            "--out", str(run_dir / "eval-localisation.json")]


def localisation_top1(run_dir: Path) -> float:
    """The localisation top-1 that `localisation_job(run_dir)` wrote."""
    results = json.loads((run_dir / "eval-localisation.json").read_text())["results"]
    return float(next(iter(results.values()))["loc_top1"])


def _last_fragment(path: Path) -> str:
    """The last non-empty line or progress-bar refresh of a log file."""
    tail = path.read_bytes()[-4000:].decode(errors="replace")
    parts = [p.strip() for p in tail.replace("\r", "\n").split("\n") if p.strip()]
    return parts[-1] if parts else ""


def run_jobs(jobs: list[tuple[str, list[str]]], log_dir: Path, log: Path, lanes: int, status_every_s: float = 30.0) -> dict[str, float]:
    """Run `strnet ARGS` for each (step, ARGS) in a child process, at most `lanes` at a time in the given
    order, each writing to LOG_DIR/<step>.log (appended to `log` when it ends); every `status_every_s`
    seconds the last line of each running step's log is printed. -> {step: seconds}. A failing step
    stops the others and raises, naming its log."""
    log_dir.mkdir(parents=True, exist_ok=True)
    pending, running, timings = list(jobs), {}, {}
    last_status = time.perf_counter()
    try:
        while pending or running:
            while pending and len(running) < lanes:
                step, args = pending.pop(0)
                path = log_dir / f"{step.replace(' ', '_')}.log"
                print(f"\n== {step}: strnet {' '.join(args)}  (output: {path})", flush=True)
                handle = path.open("w")
                process = subprocess.Popen([sys.executable, "-m", "strnet.cli", *args], stdout=handle, stderr=subprocess.STDOUT)
                running[step] = (process, handle, path, args, time.perf_counter())
            time.sleep(0.5)
            for step, (process, handle, path, args, started) in list(running.items()):
                code = process.poll()
                if code is None:
                    continue
                handle.close()
                del running[step]
                timings[step] = time.perf_counter() - started
                with log.open("a") as f:
                    f.write(f"$ strnet {' '.join(args)}\n{path.read_text(errors='replace')}\n")
                if code != 0:
                    raise RuntimeError(f"quickstart step '{step}' failed (exit {code}); see {path}")
                print(f"== {step}: done in {timings[step]:.0f} s; {_last_fragment(path)}", flush=True)
            if running and time.perf_counter() - last_status >= status_every_s:
                last_status = time.perf_counter()
                for step, (_, _, path, _, started) in running.items():
                    print(f"   {step} ({time.perf_counter() - started:.0f} s): {_last_fragment(path)[:160]}", flush=True)
    finally:
        for process, handle, *_ in running.values():
            process.kill()
            process.wait()
            handle.close()
    return timings


def run_quickstart(out: Path, budget: QuickstartBudget) -> Path:
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    log, log_dir = out / "quickstart.log", out / "logs"
    log.write_text("")
    width, height = budget.image_size
    data_dir = out / "data"
    lanes = budget.workers
    timings = run_jobs([("generate", [
        "sim", "generate", "--out", str(data_dir), "--scenes", str(budget.scenes), "--name", DATASET,
        "--image-size", str(width), str(height), "--min-length", "3", "--max-length", "12", "--split-excursions",
        "--test-fraction", str(budget.test_fraction), "--workers", str(lanes), "--no-progress"])], log_dir, log, lanes=1)
    runs, train_jobs, trunks = {}, [], set()
    for arch in ("strnet", "nomad"):
        config_path = out / f"train_{arch}.yaml"
        config = training_config(arch, data_dir, budget)
        trunks.add(config["obs_encoder"])
        config_path.write_text(yaml.safe_dump(config, sort_keys=False))
        runs[arch] = out / "runs" / arch
        train_jobs.append((f"train {arch}", ["train", "-c", str(config_path), "--run-dir", str(runs[arch]), "--device", "cpu"]))
    timings.update(run_jobs(train_jobs, log_dir, log, lanes))  # side by side, one thread each
    timings.update(run_jobs([(f"localisation {arch}", localisation_job(path)) for arch, path in runs.items()], log_dir, log, lanes))
    top1 = {arch: localisation_top1(path) for arch, path in runs.items()}
    agents = {"expert": "expert", "random": "random", **{arch: str(path) for arch, path in runs.items()}}
    timings.update(run_jobs([(f"bench {label}", [
        "bench", "--policy", spec, "--task", "basic", "--env", "indoor", "outdoor", "--episodes", str(budget.episodes),
        "--image-size", str(width), str(height), "--num-samples", str(budget.num_samples), "--plots", "3",
        "--out", str(out / "bench" / label), "--no-progress"]) for label, spec in agents.items()], log_dir, log, lanes))
    tables = {label: json.loads((out / "bench" / label / "summary.json").read_text())["rows"] for label in agents}
    from strnet.evaluation.report import comparison_markdown
    from strnet.evaluation.tasks import NODE_SPACING_M

    table = comparison_markdown(tables)
    top1_text = f"Localisation top-1 on the test split's topological maps (a node every {NODE_SPACING_M:g} m): " + ", ".join(
        f"{arch} {value:.2f}" for arch, value in top1.items()) + "."
    total = time.perf_counter() - start
    budget_text = (
        f"Budget (not the paper's setting): {budget.scenes} generated scenes at {width}x{height}, "
        f"{budget.train_minutes:g} min of CPU training per policy, "
        f"{'the two side by side with one thread each' if budget.workers > 1 else 'one after the other'}, with the "
        f"cpu_<arch>.yaml recipe (light {', '.join(sorted(trunks))} trunks; STRNet with one graph block; batch {budget.batch_size}, "
        f"seed {budget.seed}), {budget.episodes} episodes per task and environment, {budget.num_samples} action samples "
        f"per step. Wall time {total / 60:.1f} min."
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
        test_fraction=args.test_fraction, workers=args.workers,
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
    parser.add_argument("--test-fraction", type=float, default=defaults.test_fraction, help="share of scenes in the test split")
    parser.add_argument("--workers", type=int, default=defaults.workers,
                        help="stages run side by side (the two trainings, the benches) and generation processes")
    parser.set_defaults(func=run)
