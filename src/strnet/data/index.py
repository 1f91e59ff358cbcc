"""The sample index of a GNM dataset split and its on-disk cache (docs/design.md, "Data and labels").

A `TrajectoryTable` holds the poses of every trajectory of a split, concatenated, so nothing reopens
pickles during training. A `SampleIndex` adds one row per observation: (trajectory id, current frame
t, largest feasible goal category).

Rows: t runs from `context_size * ws` up to `len - end_slack - len_traj_pred * ws` (exclusive), as in
the reference; the feasible positive goal categories are `min_goal_cat ..= min(max_goal_cat,
(len - 1 - t) // ws)` and a t with no feasible positive goal is left out. The dataset passes the
reference's range (`strnet.data.labels`): from 1 (or min_dist_cat) to the last entry of
range(min_dist_cat, max_dist_cat + 1, ws).

Reference defects fixed here: the reference caps the goal offset in *frames* (min(max_dist_cat * ws,
len - t - 1)) and then multiplies it by ws, so goals overrun the trajectory and labels exceed
max_dist_cat when ws > 1; the cap is in categories here. The reference cache file name omits ws and
the horizon, so changing them silently reuses a stale index; the cache key here hashes every parameter
and each trajectory's file fingerprint (see `cache_key`).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from strnet.data.trajectory import TRAJ_DATA_FILE, TrajectoryPoses, read_poses
from strnet.outputs import atomic_file

INDEX_FORMAT_VERSION = 2


def cache_key(**parts: Any) -> str:
    """A short stable hash of JSON-serialisable parts (every parameter that changes the cached thing)."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def trajectory_fingerprints(data_folder: str | os.PathLike, names: Sequence[str]) -> list[list[Any]]:
    """Per trajectory: [name, pickle size, pickle mtime_ns, folder mtime_ns].

    The folder mtime changes when frames are added, removed or renamed in; converters write whole
    trajectories by rename, so a re-converted trajectory always gets a new fingerprint.

    Raises:
        FileNotFoundError naming the trajectory folder or pickle that is missing.
    """
    data_folder = Path(data_folder)
    prints = []
    for name in names:
        folder = data_folder / name
        pickle_path = folder / TRAJ_DATA_FILE
        try:
            folder_stat = folder.stat()
            pickle_stat = pickle_path.stat()
        except FileNotFoundError:
            what = folder if not folder.is_dir() else pickle_path
            raise FileNotFoundError(f"{what}: missing (trajectory {name!r} is listed in the split)") from None
        prints.append([name, pickle_stat.st_size, pickle_stat.st_mtime_ns, folder_stat.st_mtime_ns])
    return prints


@dataclass
class TrajectoryTable:
    """Poses of a list of trajectories, concatenated.

    Attributes:
        names: T trajectory names.
        offsets: (T + 1,) int64; trajectory i owns global frames offsets[i] .. offsets[i+1]-1.
        position: (F, 2) float64; yaw: (F,) float64.
    """

    names: list[str]
    offsets: np.ndarray
    position: np.ndarray
    yaw: np.ndarray

    def __len__(self) -> int:
        return len(self.names)

    @property
    def num_frames(self) -> int:
        return int(self.offsets[-1])

    def length(self, traj: int) -> int:
        return int(self.offsets[traj + 1] - self.offsets[traj])

    def poses(self, traj: int) -> TrajectoryPoses:
        start, stop = int(self.offsets[traj]), int(self.offsets[traj + 1])
        return TrajectoryPoses(self.position[start:stop], self.yaw[start:stop])

    def locate(self, global_frame: int) -> tuple[int, int]:
        """Global frame number -> (trajectory id, frame within it)."""
        traj = int(np.searchsorted(self.offsets, global_frame, side="right") - 1)
        return traj, int(global_frame - self.offsets[traj])

    @classmethod
    def read(cls, data_folder: str | os.PathLike, names: Sequence[str], progress: bool = False) -> "TrajectoryTable":
        """Read every trajectory's traj_data.pkl; non-finite poses are an error naming the file and row."""
        from tqdm import tqdm

        data_folder = Path(data_folder)
        positions, yaws, lengths = [], [], []
        for name in tqdm(names, desc=f"reading poses of {data_folder.name}", disable=not progress):
            poses = read_poses(data_folder / name)
            bad = ~(np.isfinite(poses.position).all(axis=1) & np.isfinite(poses.yaw))
            if bad.any():
                raise ValueError(
                    f"{data_folder / name / TRAJ_DATA_FILE}: non-finite pose at row {int(np.argmax(bad))} "
                    f"({int(bad.sum())} rows in all); fix or remove the trajectory (see `strnet data check`)"
                )
            positions.append(poses.position)
            yaws.append(poses.yaw)
            lengths.append(len(poses))
        offsets = np.zeros(len(names) + 1, dtype=np.int64)
        offsets[1:] = np.cumsum(lengths)
        position = np.concatenate(positions) if positions else np.zeros((0, 2))
        yaw = np.concatenate(yaws) if yaws else np.zeros((0,))
        return cls(list(names), offsets, position, yaw)


@dataclass
class SampleIndex:
    """A trajectory table plus `rows` (M, 3) int64: (trajectory id, current frame t, max goal category)."""

    table: TrajectoryTable
    rows: np.ndarray

    def __len__(self) -> int:
        return int(self.rows.shape[0])


def build_rows(
    table: TrajectoryTable,
    context_size: int,
    waypoint_spacing: int,
    len_traj_pred: int,
    end_slack: int,
    min_goal_cat: int,
    max_goal_cat: int,
) -> np.ndarray:
    """The (M, 3) rows of a sample index (see the module docstring for the rule)."""
    ws = waypoint_spacing
    rows = []
    for traj in range(len(table)):
        length = table.length(traj)
        t = np.arange(context_size * ws, length - end_slack - len_traj_pred * ws, dtype=np.int64)
        max_cat = np.minimum(max_goal_cat, (length - 1 - t) // ws)
        keep = max_cat >= min_goal_cat
        rows.append(np.stack([np.full(int(keep.sum()), traj, dtype=np.int64), t[keep], max_cat[keep]], axis=1))
    return np.concatenate(rows) if rows else np.zeros((0, 3), dtype=np.int64)


def load_or_build_index(
    data_folder: str | os.PathLike,
    names: Sequence[str],
    params: dict[str, int],
    cache_dir: str | os.PathLike | None,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
) -> tuple[SampleIndex, Path | None]:
    """Return the sample index, from the cache when its key matches, else built and cached.

    Args:
        params: context_size, waypoint_spacing, len_traj_pred, end_slack, min_goal_cat, max_goal_cat.
        cache_dir: where `index-<key>.npz` lives; None disables caching.

    Returns:
        (index, cache file or None).
    """
    required = {"context_size", "waypoint_spacing", "len_traj_pred", "end_slack", "min_goal_cat", "max_goal_cat"}
    if set(params) != required:
        raise ValueError(f"index params must be exactly {sorted(required)}, got {sorted(params)}")
    data_folder = Path(data_folder)
    key = cache_key(
        version=INDEX_FORMAT_VERSION,
        data_folder=str(data_folder.resolve()),
        trajectories=trajectory_fingerprints(data_folder, names),
        **params,
    )
    path = Path(cache_dir) / f"index-{key}.npz" if cache_dir is not None else None
    if path is not None and path.is_file():
        with np.load(path, allow_pickle=False) as cached:
            table = TrajectoryTable(
                [str(n) for n in cached["names"]], cached["offsets"], cached["position"], cached["yaw"]
            )
            return SampleIndex(table, cached["rows"]), path
    table = TrajectoryTable.read(data_folder, names, progress=progress)
    rows = build_rows(table, **params)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_file(path) as temp, open(temp, "wb") as handle:
            np.savez(
                handle,
                names=np.array(table.names, dtype=str),
                offsets=table.offsets,
                position=table.position,
                yaw=table.yaw,
                rows=rows,
            )
        if log is not None:
            log(f"wrote sample index cache {path}")
    return SampleIndex(table, rows), path
