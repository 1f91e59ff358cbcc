"""One hour of training in all, with DAgger inside it: train, let the policy drive, fine-tune, repeat.

The STRNet (or NoMaD) CPU recipe on both cores, as the README's both-cores command, but the DAgger
take-overs come from the policy being trained, within the same training budget, instead of from earlier
policies: stage 0 trains from scratch on the expert data, then every round lets the latest checkpoint
drive new data scenes (`strnet sim dagger`, the expert taking over from its states) and fine-tunes it
(`init_weights`) on the expert data plus every round so far. The training minutes of all stages add up
to the budget; the collection drives are not training and are timed apart.

Each stage is a unit of work under OUT: a stage recorded in OUT/summary.json as finished is skipped, so
an interrupted chain resumes at the stage it stopped in (an interrupted training continues from its
latest checkpoint with `strnet train --resume`, for a new `max_minutes`; an interrupted collection
starts again). OUT/summary.json lists every stage with its
wall time; OUT/logs holds their output. The last run folder is the policy to bench:

    .venv/bin/python benchmarks/one_hour_dagger.py --data data --out runs/hour_dagger \
        [--config cpu_strnet.yaml] [--minutes 30 15 15] [--steps 5600 2800 2800] [--lr 4e-4 2e-4 2e-4] \
        [--scenes 200] [--seed-start 600000] [--workers 2] [--turn-speed 0] [--node-pairs] [--set KEY=VALUE ...] \
        [--tune-set KEY=VALUE ...] [--last-set KEY=VALUE ...]
    .venv/bin/strnet bench --policy runs/hour_dagger/train_2 --task basic --image-size 32 32 --out bench/hour_dagger

--data is the folder of `strnet sim generate` (the README's 3,000-scene command). --node-pairs adds each
round's node pairs (`strnet.data.node_pairs`) to the fine-tunes as datasets of their own. --minutes sets
each stage's `max_minutes` and --steps its `max_steps`, whichever comes first ends the stage; the presets'
lr decays over the stage's minutes (`schedule_over: minutes`). The chains of docs/cpu_recipe.md ran
before that, with the cosine over --steps (140-190 steps of 32 per minute were measured on both cores of
the 2-core machine): `--set schedule_over=steps` reproduces them. --last-set applies to the last stage only: with
`distill_guidance=2 distill_base=noise` it distils classifier-free guidance from the stage before (its
teacher is its `init_weights`) while it fine-tunes on the DAgger data. --tune-set applies to every
fine-tune (each stage after the first), before --last-set: with `distill_guidance=1.5 distill_base=noise`
every round distils from the round before, so the later rounds' drives come from a distilled policy.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from strnet.data.config import load_data_config, metric_waypoint_spacing


def dataset_overrides(name: str, folder: Path, spacing: float, with_test: bool) -> list[str]:
    """The `datasets.NAME.*` overrides of one GNM dataset written by `strnet sim generate` / `sim dagger`."""
    keys = [f"datasets.{name}.data_folder={folder / name}",
            f"datasets.{name}.train={folder / 'splits' / name / 'train'}",
            f"datasets.{name}.metric_waypoint_spacing={spacing}"]
    if with_test:
        keys.append(f"datasets.{name}.test={folder / 'splits' / name / 'test'}")
    return keys


def run_stage(name: str, command: list[str], out: Path, env: dict[str, str]) -> float:
    log_path = out / "logs" / f"{name}.log"
    print(f"[{time.strftime('%H:%M:%S')}] {name}: {' '.join(command)}  (log {log_path})", flush=True)
    start = time.monotonic()
    with open(log_path, "a") as log:
        result = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, env=env)
    seconds = time.monotonic() - start
    if result.returncode != 0:
        raise SystemExit(f"{name} failed (exit {result.returncode}) after {seconds:.0f} s; see {log_path}")
    print(f"[{time.strftime('%H:%M:%S')}] {name}: done in {seconds / 60:.1f} min", flush=True)
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True, help="folder of strnet sim generate")
    parser.add_argument("--data-name", default="strnet_sim", help="the dataset's name in it")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--config", default="cpu_strnet.yaml", help="training preset or config file")
    parser.add_argument("--minutes", type=float, nargs="+", default=[30, 15, 15],
                        help="max_minutes of stage 0 and of each round's fine-tune")
    parser.add_argument("--steps", type=int, nargs="+", default=[5600, 2800, 2800], help="max_steps of each stage")
    parser.add_argument("--lr", type=float, nargs="+", default=[4e-4, 2e-4, 2e-4], help="lr of each stage")
    parser.add_argument("--batch-size", type=int, default=32, help="global batch (split across the processes)")
    parser.add_argument("--procs", type=int, default=2, help="training processes of one thread each (torchrun)")
    parser.add_argument("--scenes", type=int, default=200, help="data scenes driven per DAgger round")
    parser.add_argument("--seed-start", type=int, default=600000, help="first scene seed of round 1")
    parser.add_argument("--image-size", type=int, nargs=2, default=[32, 32])
    parser.add_argument("--workers", type=int, default=2, help="collection processes")
    parser.add_argument("--close-threshold", default="inf", help="the collection drives' close threshold")
    parser.add_argument("--turn-speed", default="0", help="the take-overs' expert: forward speed (m/s) kept while it "
                        "turns beyond turn_in_place (sim dagger --turn-speed; 0: on the spot)")
    parser.add_argument("--node-pairs", action="store_true",
                        help="each round also collects its drives' node pairs (sim dagger --node-pairs) for the fine-tunes")
    parser.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="KEY=VALUE",
                        help="more training config overrides, for every stage")
    parser.add_argument("--tune-set", dest="tune_overrides", nargs="*", default=[], metavar="KEY=VALUE",
                        help="training config overrides for every stage after the first (after --set)")
    parser.add_argument("--last-set", dest="last_overrides", nargs="*", default=[], metavar="KEY=VALUE",
                        help="training config overrides for the last stage only (after --set), e.g. "
                             "distill_guidance=2 distill_base=noise: guidance distillation from the stage before")
    args = parser.parse_args()
    stages = len(args.minutes)
    if len(args.steps) != stages or len(args.lr) != stages:
        parser.error(f"--minutes, --steps and --lr need one value per stage; got {len(args.minutes)}, "
                     f"{len(args.steps)} and {len(args.lr)}")

    out = args.out
    (out / "logs").mkdir(parents=True, exist_ok=True)
    bin_dir = Path(sys.executable).parent
    env = dict(os.environ, OMP_NUM_THREADS="1")
    spacing = metric_waypoint_spacing(args.data_name, load_data_config(args.data / "data_config.yaml"))
    data = dataset_overrides(args.data_name, args.data.resolve(), spacing, with_test=True)
    summary_path = out / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {"stages": {}}
    summary["command"] = sys.argv

    def record(name: str, seconds: float, **extra) -> None:
        summary["stages"][name] = {"seconds": round(seconds, 1), **extra}
        summary_path.write_text(json.dumps(summary, indent=2))

    for stage in range(stages):
        if stage > 0:
            round_name = f"dagger_{stage}"
            folder = (out / round_name).resolve()
            if round_name not in summary["stages"]:
                seconds = run_stage(round_name, [
                    str(bin_dir / "strnet"), "sim", "dagger", "--policy", str(out / f"train_{stage - 1}"),
                    "--out", str(folder), "--name", f"strnet_dagger{stage}", "--scenes", str(args.scenes),
                    "--seed-start", str(args.seed_start + (stage - 1) * args.scenes),
                    "--image-size", *map(str, args.image_size), "--close-threshold", args.close_threshold,
                    "--workers", str(args.workers), "--turn-speed", args.turn_speed, "--no-progress", "--overwrite",
                    *(["--node-pairs"] if args.node_pairs else [])], out, env)
                record(round_name, seconds, kind="collection")
            data += dataset_overrides(f"strnet_dagger{stage}", folder, spacing, with_test=False)
            if args.node_pairs:
                name = f"strnet_dagger{stage}_pairs"
                data += [*dataset_overrides(name, folder, spacing, with_test=False),
                         f"datasets.{name}.node_pairs=true", f"datasets.{name}.negative_mining=false"]
        run_name = f"train_{stage}"
        run_dir = out / run_name
        if run_name in summary["stages"]:
            continue
        keys = [*data, "warmup_epochs=0.025", f"batch_size={args.batch_size}", f"lr={args.lr[stage]}",
                f"max_steps={args.steps[stage]}", f"max_minutes={args.minutes[stage]}", "progress_bar=false",
                *args.overrides]
        if stage > 0:
            keys += [f"init_weights={out / f'train_{stage - 1}'}", *args.tune_overrides]
        if stage == stages - 1:
            keys += args.last_overrides
        launcher = ([str(bin_dir / "torchrun"), "--nproc_per_node", str(args.procs), "-m", "strnet.cli"]
                    if args.procs > 1 else [str(bin_dir / "strnet")])
        if (run_dir / "config.yaml").exists():
            command = [*launcher, "train", "--resume", str(run_dir)]
        else:
            command = [*launcher, "train", "-c", args.config, "--run-dir", str(run_dir), *keys]
        seconds = run_stage(run_name, command, out, env)
        record(run_name, seconds, kind="training", minutes_budget=args.minutes[stage])

    training = sum(s["seconds"] for s in summary["stages"].values() if s.get("kind") == "training")
    collection = sum(s["seconds"] for s in summary["stages"].values() if s.get("kind") == "collection")
    summary.update(training_minutes=round(training / 60, 1), collection_minutes=round(collection / 60, 1),
                   policy=str(out / f"train_{stages - 1}"))
    summary_path.write_text(json.dumps(summary, indent=2))
    print(f"training {training / 60:.1f} min (wall time of the training stages, start-up and validation "
          f"included), collection {collection / 60:.1f} min; the policy: {out / f'train_{stages - 1}'}")


if __name__ == "__main__":
    main()
