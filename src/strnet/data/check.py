"""Validation of a GNM dataset folder (`strnet data check DATA_DIR`).

Every problem is reported with its path, so a corrupt frame is found before training, not hours in:

errors (make the check fail)
    missing or unreadable traj_data.pkl, wrong pickle schema, non-finite poses, a pose jump larger
    than `max_step` metres between consecutive frames, missing frames, frames beyond the pose count,
    frames that cannot be decoded;
warnings
    trajectories too short to give a single sample for the given context, horizon, spacing and
    end slack; folders without traj_data.pkl and no frames (not trajectories at all).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from strnet.data.image import decode_image
from strnet.data.trajectory import TRAJ_DATA_FILE, frame_path, is_trajectory_name, read_poses

_FRAME_RE = re.compile(r"^(\d+)\.jpg$")


@dataclass(frozen=True)
class Problem:
    """One finding: severity 'error' or 'warning', the path it concerns and what is wrong."""

    severity: str
    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.severity.upper()} {self.path}: {self.message}"


def _ranges(indices: list[int], limit: int = 5) -> str:
    shown = ", ".join(str(i) for i in indices[:limit])
    return shown + (f", ... ({len(indices)} in all)" if len(indices) > limit else "")


def check_trajectory(
    folder: str | os.PathLike,
    context_size: int = 3,
    len_traj_pred: int = 8,
    waypoint_spacing: int = 1,
    end_slack: int = 0,
    max_step: float = 5.0,
    decode: bool = True,
) -> list[Problem]:
    """All problems of one trajectory folder."""
    folder = Path(folder)
    problems: list[Problem] = []
    frames = {}
    for entry in folder.iterdir():
        match = _FRAME_RE.match(entry.name)
        if match:
            frames[int(match.group(1))] = entry
    try:
        poses = read_poses(folder)
    except FileNotFoundError:
        if frames:
            return [Problem("error", str(folder / TRAJ_DATA_FILE), f"missing, but the folder holds {len(frames)} frames")]
        return [Problem("warning", str(folder), f"no {TRAJ_DATA_FILE} and no frames: not a trajectory")]
    except ValueError as error:
        return [Problem("error", str(folder / TRAJ_DATA_FILE), str(error).split(": ", 1)[-1])]
    pickle_path = str(folder / TRAJ_DATA_FILE)
    n = len(poses)
    finite = np.isfinite(poses.position).all(axis=1) & np.isfinite(poses.yaw)
    if not finite.all():
        rows = np.flatnonzero(~finite).tolist()
        problems.append(Problem("error", pickle_path, f"non-finite pose at rows {_ranges(rows)}"))
    else:
        steps = np.linalg.norm(np.diff(poses.position, axis=0), axis=1)
        jumps = np.flatnonzero(steps > max_step).tolist()
        if jumps:
            worst = float(steps.max())
            problems.append(
                Problem(
                    "error",
                    pickle_path,
                    f"pose jumps of more than {max_step} m between frames {_ranges(jumps)} and the next (largest {worst:.2f} m)",
                )
            )
    missing = [i for i in range(n) if i not in frames]
    if missing:
        problems.append(Problem("error", str(folder), f"{len(missing)} of {n} frames missing: {_ranges(missing)}.jpg"))
    extra = sorted(i for i in frames if i >= n)
    if extra:
        problems.append(
            Problem("error", str(folder), f"frame count does not match the poses: {n} poses but frames {_ranges(extra)}.jpg exist too")
        )
    if decode:
        for i in range(n):
            if i in frames:
                try:
                    decode_image(frame_path(folder, i))
                except ValueError as error:
                    problems.append(Problem("error", str(frame_path(folder, i)), str(error).split(": ", 1)[-1]))
    ws = waypoint_spacing
    need = context_size * ws + len_traj_pred * ws + end_slack + 1
    if n < need:
        problems.append(
            Problem(
                "warning",
                str(folder),
                f"too short: {n} frames, a sample needs {need} (context_size={context_size}, "
                f"len_traj_pred={len_traj_pred}, waypoint_spacing={ws}, end_slack={end_slack})",
            )
        )
    return problems


def check_dataset(data_dir: str | os.PathLike, progress: bool = False, **options) -> tuple[list[Problem], int]:
    """Check every trajectory folder of `data_dir`; returns (problems, number of folders checked).

    `options` are those of `check_trajectory`.
    """
    from tqdm import tqdm

    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise FileNotFoundError(f"{data_dir}: not a directory (expected a folder of GNM trajectory folders)")
    folders = sorted(p for p in data_dir.iterdir() if is_trajectory_name(p.name) and p.is_dir())
    problems: list[Problem] = []
    for folder in tqdm(folders, desc=f"checking {data_dir.name}", unit="traj", disable=not progress):
        problems.extend(check_trajectory(folder, **options))
    return problems, len(folders)
