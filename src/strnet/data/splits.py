"""Train/test splits in the reference layout: `<split_dir>/<dataset>/{train,test}/traj_names.txt`.

`traj_names.txt` lists one trajectory folder name per line. Splits are deterministic: names are
sorted, shuffled with a seeded generator, and the first `int(train_frac * n)` go to train (the
reference's rounding; the reference shuffles without a seed).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from strnet.data.trajectory import list_trajectories
from strnet.outputs import atomic_write_text

TRAJ_NAMES_FILE = "traj_names.txt"


def read_split(split_folder: str | os.PathLike) -> list[str]:
    """Trajectory names of a split folder, in file order.

    Raises:
        FileNotFoundError naming the missing traj_names.txt; ValueError if it lists nothing or repeats a name.
    """
    path = Path(split_folder) / TRAJ_NAMES_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing (write it with `strnet data split DATA_DIR SPLIT_DIR`)")
    names = [line.strip() for line in path.read_text().splitlines() if line.strip()]
    if not names:
        raise ValueError(f"{path}: lists no trajectories")
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise ValueError(f"{path}: trajectory {name!r} is listed twice")
        seen.add(name)
    return names


def split_names(names: list[str], train_frac: float, seed: int) -> tuple[list[str], list[str]]:
    """Deterministic shuffle-and-cut of trajectory names into (train, test)."""
    if not 0.0 <= train_frac <= 1.0:
        raise ValueError(f"train_frac must be in [0, 1], got {train_frac}")
    ordered = sorted(names)
    order = np.random.default_rng(seed).permutation(len(ordered))
    shuffled = [ordered[i] for i in order]
    cut = int(train_frac * len(shuffled))
    return shuffled[:cut], shuffled[cut:]


def write_split(
    data_dir: str | os.PathLike,
    split_dir: str | os.PathLike,
    train_frac: float = 0.8,
    seed: int = 0,
    dataset_name: str | None = None,
) -> dict[str, Path]:
    """Split the trajectories of `data_dir` and write both traj_names.txt files.

    Returns:
        {"train": folder, "test": folder} of the written split folders.
    """
    data_dir = Path(data_dir)
    names = list_trajectories(data_dir)
    if not names:
        raise ValueError(f"{data_dir}: contains no trajectory folders (sub-folders with traj_data.pkl)")
    dataset_name = dataset_name or data_dir.resolve().name
    train, test = split_names(names, train_frac, seed)
    folders = {}
    for split, members in (("train", train), ("test", test)):
        folder = Path(split_dir) / dataset_name / split
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(folder / TRAJ_NAMES_FILE, "".join(f"{name}\n" for name in members))
        folders[split] = folder
    return folders
