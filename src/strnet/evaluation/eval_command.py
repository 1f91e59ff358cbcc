"""`strnet eval`: offline metrics of a trained policy on GNM test splits (JSON and a table).

    strnet eval RUN_DIR                                  the run's own test splits, EMA weights
    strnet eval RUN_DIR --data other.yaml                the test splits of another training YAML
    strnet eval CHECKPOINT --data DATA_DIR [--split-folder SPLIT] [--dataset-name recon]
    strnet eval official.pth --data nomad.yaml           a reference checkpoint (layout detected)

Beside the losses it reports topological-map localisation on the same split (`loc_*` keys, defined
in `strnet.evaluation.localisation`): maps of every --topomap-every-th frame of each trajectory (default:
the benchmark's 0.4 m node spacing), searched in a window of --localisation-radius nodes (default: the
Navigator's 4) around the true closest node; --no-localisation skips it.

The checkpoint may be a run folder (latest checkpoint), a checkpoint folder, a `.safetensors` file
written by `strnet train`, or a reference `.pth`. The sampling settings (context size, horizon, image
size) come from the model; the distance ranges from the run's config or the --data YAML.
Metrics are defined in `strnet.training.offline_metrics`.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

from strnet.evaluation.localisation import NAVIGATOR_RADIUS
from strnet.evaluation.tasks import NODE_SPACING_M


def _load_policy(args: argparse.Namespace):
    """-> (policy, info, raw run config mapping or {})."""
    from strnet.config import read_yaml
    from strnet.loading import load_policy
    from strnet.training import checkpoint as ckpt

    policy = load_policy(args.checkpoint, arch=args.arch, ema=not args.live, trust_pickle=args.trust_pickle)
    info = policy.checkpoint_info
    if info["weights"] == "official":
        return policy, info, {}
    config_file = Path(info["source"]).parent / ckpt.CONFIG_FILE
    return policy, info, (read_yaml(config_file) if config_file.is_file() else {})


def _data_mapping(args: argparse.Namespace, policy, run_raw: dict[str, Any], scratch: Path) -> dict[str, Any]:
    """A training-style mapping with the datasets to evaluate and their sampling keys (the policy's own
    keys, context size and the like, come from the policy: `SamplingConfig.from_training_config`)."""
    from strnet.config import read_yaml
    from strnet.data.splits import TRAJ_NAMES_FILE
    from strnet.data.trajectory import list_trajectories

    mapping: dict[str, Any] = {k: v for k, v in run_raw.items() if k in ("distance", "action", "normalize", "seed", "datasets")}
    if args.data is not None:
        data = Path(args.data)
        if data.is_file():
            given = read_yaml(data)
            mapping.update({k: v for k, v in given.items() if k in ("distance", "action", "normalize", "datasets")})
            for key in ("context_size", "len_traj_pred", "learn_angle", "image_size"):
                model_value = getattr(policy.config, key)
                if key in given and (list(given[key]) if key == "image_size" else given[key]) != (list(model_value) if key == "image_size" else model_value):
                    raise ValueError(f"{data}: {key}={given[key]!r} but the model was built with {key}={model_value!r}")
        elif data.is_dir():
            split = args.split_folder
            if split is None:
                split = scratch / "split"
                split.mkdir()
                (split / TRAJ_NAMES_FILE).write_text("".join(f"{n}\n" for n in list_trajectories(data)))
            entry: dict[str, Any] = {"data_folder": str(data), "test": str(split), "negative_mining": args.negative_mining}
            if args.metric_waypoint_spacing is not None:
                entry["metric_waypoint_spacing"] = args.metric_waypoint_spacing
            mapping["datasets"] = {args.dataset_name or data.resolve().name: entry}
        else:
            raise FileNotFoundError(f"--data {data}: neither a training YAML nor a dataset folder")
    if not mapping.get("datasets"):
        raise ValueError("no data to evaluate: pass --data CONFIG.yaml or --data DATA_DIR (the checkpoint has no run config)")
    return mapping


def _eval(args: argparse.Namespace) -> int:
    import torch
    from torch.utils.data import DataLoader

    from strnet.data.config import SamplingConfig, datasets_from_training_config
    from strnet.data.dataset import GNMDataset
    from strnet.evaluation.localisation import METRICS as LOCALISATION_METRICS
    from strnet.evaluation.localisation import evaluate_localisation
    from strnet.training.offline_metrics import TABLE_METRICS, evaluate, format_table

    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    policy, info, run_raw = _load_policy(args)
    policy.to(device)
    with tempfile.TemporaryDirectory() as scratch:
        mapping = _data_mapping(args, policy, run_raw, Path(scratch))
        sampling = SamplingConfig.from_training_config(mapping, policy=policy.config, cache_dir=args.cache_dir)
        results: dict[str, dict[str, float]] = {}
        for i, dataset in enumerate(datasets_from_training_config(mapping)):
            if getattr(dataset, args.split) is None:
                continue
            split = GNMDataset(dataset, sampling, args.split, dataset_index=i)
            batches = DataLoader(split, batch_size=args.batch_size, num_workers=args.num_workers)
            goal_mask_prob = float(run_raw.get("goal_mask_prob", 0.5) or 0.5)
            results[dataset.name] = evaluate(
                policy, batches, num_samples=args.num_samples, seed=args.seed, goal_mask_prob=goal_mask_prob, max_batches=args.max_batches,
            )
            if args.localisation:
                results[dataset.name].update(evaluate_localisation(
                    policy, split, every=args.topomap_every, radius=args.localisation_radius, batch_size=args.batch_size,
                    max_trajectories=args.localisation_trajectories,
                ))
    if not results:
        raise ValueError(f"no dataset has a {args.split!r} split to evaluate")
    report = {
        "checkpoint": info, "arch": policy.arch, "split": args.split, "num_samples": args.num_samples, "seed": args.seed,
        "results": results,
    }
    out = args.out
    if out is None:
        source = Path(info["source"])
        out = source.parent / f"eval-{args.split}.json" if info["weights"] != "official" else Path(f"eval-{source.stem}.json")
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    from strnet.outputs import atomic_write_text

    atomic_write_text(out, json.dumps(report, indent=2, allow_nan=True))  # a full disk leaves the old file, named
    print(format_table(results, TABLE_METRICS))
    if args.localisation:
        print("topological-map localisation (loc_radius -1: every node)")
        print(format_table(results, (*LOCALISATION_METRICS, "loc_every", "loc_radius")))
    print(f"wrote {out}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "eval", help="offline metrics (noise loss under goal masks, sampled-action MSE, cosine similarity, distance MSE, localisation)",
        description="Evaluate a run, checkpoint or reference .pth on GNM test splits; writes JSON and prints a table.",
    )
    p.add_argument("checkpoint", help="run folder, checkpoint folder, .safetensors or reference .pth")
    p.add_argument("--data", default=None, help="training YAML (its datasets) or a GNM dataset folder; default: the run's datasets")
    p.add_argument("--split", default="test", choices=("test", "train"), help="which split of each dataset")
    p.add_argument("--split-folder", type=Path, default=None, help="with a dataset folder: the folder holding traj_names.txt (default: every trajectory)")
    p.add_argument("--dataset-name", default=None, help="with a dataset folder: its name in data_config.yaml (default: the folder name)")
    p.add_argument("--metric-waypoint-spacing", type=float, default=None, help="with a dataset folder not in data_config.yaml")
    p.add_argument("--negative-mining", action=argparse.BooleanOptionalAction, default=True, help="with a dataset folder: draw negative goals")
    p.add_argument("--out", type=Path, default=None, help="JSON output (default: eval-<split>.json next to the checkpoint)")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--num-samples", type=int, default=1, help="sampled trajectories per observation (diffusion policies)")
    p.add_argument("--seed", type=int, default=0, help="seed of the goal masks and diffusion noise")
    p.add_argument("--max-batches", type=int, default=None, help="evaluate only this many batches per dataset")
    p.add_argument("--num-workers", type=int, default=0)
    p.add_argument("--cache-dir", default=None, help="where the dataset index/frame caches go (default: next to the split)")
    p.add_argument("--live", action="store_true", help="use the live weights instead of the EMA")
    p.add_argument("--arch", default=None, help="reference .pth only: expected architecture (detected otherwise)")
    p.add_argument("--trust-pickle", action="store_true", help="reference .pth only: allow a pickled ViNT checkpoint")
    p.add_argument("--device", default=None)
    p.add_argument("--localisation", action=argparse.BooleanOptionalAction, default=True,
                   help="report topological-map localisation (top-1, within one node, Spearman) on the split")
    p.add_argument("--topomap-every", type=_positive_int, default=None, metavar="K",
                   help=f"frames between map nodes (default: the benchmark's {NODE_SPACING_M:g} m node spacing / the dataset's "
                        "metric_waypoint_spacing)")
    p.add_argument("--localisation-radius", type=_radius, default=NAVIGATOR_RADIUS, metavar="R|all",
                   help="candidate nodes: true closest -R .. +R (the Navigator's window), or 'all' for every node of the map")
    p.add_argument("--localisation-trajectories", type=_positive_int, default=None, metavar="N",
                   help="localise on the first N trajectories of each split only (default: all)")
    p.set_defaults(func=_eval)


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text}")
    return value


def _radius(text: str) -> int | None:
    if text == "all":
        return None
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected 'all' or an integer >= 0, got {text}")
    return value
