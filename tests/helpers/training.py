"""Helpers of the training tests: a tiny real GNM dataset on disk and tiny run configs.

The dataset is written with `strnet.data.synthetic` (random-texture JPEGs, straight
and turning trajectories, real traj_data.pkl files) and split with `strnet.data.splits`.
Model size is the full reference size (the EfficientNet-B0 trunks dominate a CPU step); speed comes
from the smallest image size the trunks accept (32x32), context_size 1 and batch size 4.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[2]


def write_tiny_dataset(root: Path, num_trajectories: int = 6, length: int = 40, train_frac: float = 0.67) -> dict[str, str]:
    """A GNM dataset folder and its split; returns data_folder, train and test split folders."""
    from strnet.data.splits import write_split
    from strnet.data.synthetic import write_synthetic_dataset

    data = root / "data" / "syn"
    write_synthetic_dataset(data, num_trajectories=num_trajectories, length=length, size=(40, 30))
    folders = write_split(data, root / "splits", train_frac, 0, "recon")
    return {"data_folder": str(data), "train": str(folders["train"]), "test": str(folders["test"])}


def tiny_config(arch: str, data: dict[str, str], **overrides: Any) -> dict[str, Any]:
    """A reference-style training mapping for `arch` on the tiny dataset."""
    config: dict[str, Any] = {
        "model_type": {"strnet": "strnetnew"}.get(arch, arch),
        "batch_size": 4,
        "epochs": 1,
        "lr": "1e-3",  # a string, as PyYAML reads the reference files' `lr: 1e-4`
        "seed": 0,
        "num_workers": 0,
        "context_size": 1,
        "len_traj_pred": 5 if arch == "vint" else 8,
        "learn_angle": arch == "vint",
        "image_size": [32, 32],
        "alpha": 0.5 if arch == "vint" else "1e-4",
        "distance": {"min_dist_cat": 0, "max_dist_cat": 10},
        "action": {"min_dist_cat": 0, "max_dist_cat": 10},
        "datasets": {"recon": {**data, "end_slack": 0, "goals_per_obs": 1, "negative_mining": True}},
        "warmup_epochs": 0.2,
        "print_log_freq": 1,
        "image_log_freq": 0,
        "eval_freq": 0,
        "use_wandb": False,
        "use_tensorboard": False,
        "progress_bar": False,
    }
    config.update(overrides)
    return config


def write_yaml(path: Path, mapping: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(mapping, sort_keys=False))
    return path


def source_env() -> dict[str, str]:
    """The environment of a child Python process that imports strnet from this checkout's src/."""
    return {**os.environ, "PYTHONPATH": str(REPO / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}


def run_cli(args: list[str], cwd: Path | None = None, launcher: list[str] | None = None, timeout: float = 240) -> subprocess.CompletedProcess:
    """Run `python -m strnet.cli ARGS` (or under `launcher`, e.g. torchrun); fail with its output."""
    command = (launcher or [sys.executable]) + ["-m", "strnet.cli", *args]
    env = source_env()
    result = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    if result.returncode != 0:
        raise AssertionError(f"{' '.join(command)} exited {result.returncode}\nstdout:\n{result.stdout[-4000:]}\nstderr:\n{result.stderr[-4000:]}")
    return result


def train_rows(run_dir: Path, metric: str = "loss") -> dict[int, float]:
    """{step: value} of a train metric in a run's metrics.csv."""
    from strnet.training.loggers import read_metrics

    return {r["step"]: r["value"] for r in read_metrics(run_dir) if r["split"] == "train" and r["metric"] == metric}


def val_rows(run_dir: Path, metric: str, dataset: str = "recon") -> dict[int, float]:
    from strnet.training.loggers import read_metrics

    return {r["step"]: r["value"] for r in read_metrics(run_dir) if r["split"] == f"val/{dataset}" and r["metric"] == metric}


def assert_resumed_equals_straight(straight: Path, resumed: Path, steps: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """The final checkpoints of a straight and a resumed run hold identical weights (model and EMA) and
    draw generator, at step `steps`, and their logged losses agree step by step; returns both checkpoints."""
    import torch

    from strnet.training import checkpoint as ckpt

    a, b = ckpt.load_checkpoint(straight), ckpt.load_checkpoint(resumed)
    assert a["folder"].name == b["folder"].name == ckpt.checkpoint_name(steps)
    for part in ("model", "ema"):
        assert a[part].keys() == b[part].keys()
        for key in a[part]:
            assert torch.equal(a[part][key], b[part][key]), f"{part} {key} differs after resume"
    assert torch.equal(a["state"]["draw_generator"], b["state"]["draw_generator"])
    assert train_rows(straight) == train_rows(resumed)
    assert sorted(train_rows(resumed)) == list(range(1, steps + 1))
    return a, b
