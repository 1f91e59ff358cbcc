"""The GNM trajectory folder: read, validate and write it (docs/design.md, "Data and labels").

A trajectory is one folder holding `0.jpg ... N-1.jpg` and `traj_data.pkl`, a pickled dict
`{"position": (N, 2) float metres, "yaw": (N,) float radians}`.

The pickles are not unpickled: `strnet.data.array_pickle` interprets their opcodes in Python and
builds only plain containers and NumPy arrays of plain dtypes, so loading a downloaded (or corrupted)
dataset can neither run code nor crash the process, and no trust flag is needed. Older GNM releases store object-dtype arrays or `(N, 1)` yaws; both are accepted and
converted to float64.

Writing is atomic: a trajectory is written into a hidden temporary folder next to its destination
and renamed into place once complete, so an interrupted conversion never leaves a half trajectory
under its final name.
"""

from __future__ import annotations

import io
import os
import pickle
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from strnet.data.array_pickle import load_array_pickle
from strnet.outputs import replace_dir

TRAJ_DATA_FILE = "traj_data.pkl"
_TEMP_PREFIX = ".tmp-"

@dataclass(frozen=True)
class TrajectoryPoses:
    """The poses of one trajectory: `position` (N, 2) float64 metres, `yaw` (N,) float64 radians."""

    position: np.ndarray
    yaw: np.ndarray

    def __len__(self) -> int:
        return int(self.position.shape[0])


def frame_path(folder: str | os.PathLike, index: int) -> Path:
    """Path of frame `index` of a trajectory folder."""
    return Path(folder) / f"{int(index)}.jpg"


def is_trajectory_name(name: str) -> bool:
    """Whether a directory entry name can be a trajectory (not hidden, not a converter temp folder)."""
    return bool(name) and not name.startswith(".")


def list_trajectories(data_dir: str | os.PathLike) -> list[str]:
    """Sorted names of the trajectory folders (sub-folders holding a traj_data.pkl) in `data_dir`."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise FileNotFoundError(f"{data_dir}: not a directory (expected a folder of GNM trajectory folders)")
    return sorted(
        entry.name
        for entry in data_dir.iterdir()
        if is_trajectory_name(entry.name) and entry.is_dir() and (entry / TRAJ_DATA_FILE).is_file()
    )


def parse_poses(raw: object, source: str) -> TrajectoryPoses:
    """Validate an unpickled traj_data object and convert it to float64 arrays.

    Raises:
        ValueError naming `source`, the key and the expected and found shape or dtype.
    """
    if not isinstance(raw, dict):
        raise ValueError(f"{source}: expected a dict with keys 'position' and 'yaw', found {type(raw).__name__}")
    missing = [key for key in ("position", "yaw") if key not in raw]
    if missing:
        found = sorted(repr(key)[:40] for key in raw if isinstance(key, (str, bytes, int)))
        raise ValueError(f"{source}: missing key(s) {missing}; found keys {found}")
    try:
        position = np.asarray(raw["position"], dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as error:
        raise ValueError(f"{source}: key 'position' is not a numeric (N, 2) array: {error}") from error
    try:
        yaw = np.asarray(raw["yaw"], dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as error:
        raise ValueError(f"{source}: key 'yaw' is not a numeric (N,) array: {error}") from error
    if position.ndim != 2 or position.shape[1] < 2:
        raise ValueError(f"{source}: key 'position' must have shape (N, 2), found {position.shape}")
    if yaw.ndim == 2 and yaw.shape[1] == 1:
        yaw = yaw[:, 0]
    if yaw.ndim != 1:
        raise ValueError(f"{source}: key 'yaw' must have shape (N,), found {yaw.shape}")
    # Some converters store (N, 3) positions with z; only x, y are used.
    position = np.ascontiguousarray(position[:, :2])
    if position.shape[0] != yaw.shape[0]:
        raise ValueError(
            f"{source}: 'position' has {position.shape[0]} rows but 'yaw' has {yaw.shape[0]}; they must match"
        )
    return TrajectoryPoses(position=position, yaw=np.ascontiguousarray(yaw))


def read_poses(folder: str | os.PathLike) -> TrajectoryPoses:
    """Read and validate `folder/traj_data.pkl`.

    Raises:
        FileNotFoundError if the pickle is missing; ValueError if it is unreadable or has the wrong schema.
    """
    path = Path(folder) / TRAJ_DATA_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing (a GNM trajectory folder needs {TRAJ_DATA_FILE})")
    raw = load_array_pickle(path.read_bytes(), str(path))
    return parse_poses(raw, str(path))


def write_poses(folder: str | os.PathLike, position: np.ndarray, yaw: np.ndarray) -> None:
    """Write `traj_data.pkl` with float64 `position` (N, 2) and `yaw` (N,)."""
    poses = parse_poses({"position": position, "yaw": yaw}, str(Path(folder) / TRAJ_DATA_FILE))
    with open(Path(folder) / TRAJ_DATA_FILE, "wb") as handle:
        pickle.dump({"position": poses.position, "yaw": poses.yaw}, handle, protocol=4)


def encode_jpeg(image: np.ndarray, quality: int = 95) -> bytes:
    """(H, W, 3) uint8 RGB -> JPEG bytes."""
    from PIL import Image

    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"encode_jpeg expects an (H, W, 3) uint8 RGB array, got {image.shape} {image.dtype}")
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="JPEG", quality=quality)
    return buffer.getvalue()


def write_trajectory(
    out_dir: str | os.PathLike,
    name: str,
    jpeg_frames: Iterable[bytes],
    position: np.ndarray,
    yaw: np.ndarray,
) -> Path:
    """Write one GNM trajectory atomically and return its folder.

    Args:
        out_dir: dataset folder; the trajectory becomes `out_dir/name`.
        name: trajectory name (no path separators, not hidden).
        jpeg_frames: N encoded JPEG images, frame 0 first.
        position: (N, 2) metres.
        yaw: (N,) radians.

    Raises:
        FileExistsError if `out_dir/name` exists; ValueError if the frame and pose counts differ.
    """
    if not is_trajectory_name(name) or "/" in name or os.sep in name:
        raise ValueError(f"invalid trajectory name {name!r}: it must be a plain, non-hidden folder name")
    out_dir = Path(out_dir)
    final = out_dir / name
    if final.exists():
        raise FileExistsError(f"{final}: exists already; a finished trajectory is never overwritten")
    out_dir.mkdir(parents=True, exist_ok=True)
    temp = out_dir / f"{_TEMP_PREFIX}{name}"
    if temp.exists():
        # Left by an interrupted run of a converter; it never became a trajectory.
        shutil.rmtree(temp)
    temp.mkdir()
    count = 0
    for count, data in enumerate(jpeg_frames, start=1):
        with open(temp / f"{count - 1}.jpg", "wb") as handle:
            handle.write(data)
    position = np.asarray(position, dtype=np.float64)
    if count != position.shape[0]:
        shutil.rmtree(temp)
        raise ValueError(f"trajectory {name}: {count} frames but {position.shape[0]} poses; they must match")
    write_poses(temp, position, yaw)
    replace_dir(temp, final)
    return final


def remove_stale_temporaries(out_dir: str | os.PathLike) -> list[Path]:
    """Delete temporary trajectory folders left by interrupted conversions; return what was removed."""
    out_dir = Path(out_dir)
    removed = []
    if out_dir.is_dir():
        for entry in out_dir.iterdir():
            if entry.name.startswith(_TEMP_PREFIX) and entry.is_dir():
                shutil.rmtree(entry)
                removed.append(entry)
    return removed
