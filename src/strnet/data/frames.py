"""Where a dataset's preprocessed frames come from: decoded per access, or a decoded-once cache.

`MemmapFrames` decodes every frame of a split once (4:3 crop, resize to image_size) into one uint8
array `(F, H, W, 3)` stored as a `.npy` file and memory-mapped by each DataLoader worker, so training
never decodes a JPEG. `benchmarks/data_loader.py` compares it with an LMDB store (the reference's
choice) and with decoding per access; the memory map measured fastest (see the benchmark's figures),
which is why it is the cache. It costs `H * W * 3` bytes per frame on disk (27.6 kB at 96x96).

`DiskFrames` decodes per access; it is what runs when `cache_frames` is off.

The cache file name carries a key over the image size, the crop version and every trajectory's file
fingerprint, so a changed dataset or image size never reuses a stale cache.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from strnet.data.image import load_frame
from strnet.data.index import TrajectoryTable, cache_key, trajectory_fingerprints
from strnet.data.trajectory import frame_path
from strnet.outputs import atomic_file

# Bump when preprocessing changes (crop rule, resize filter) so old caches are not reused.
FRAME_FORMAT_VERSION = 1


class DiskFrames:
    """Frames decoded from the trajectory folders on every access."""

    def __init__(self, data_folder: str | os.PathLike, table: TrajectoryTable, image_size: Sequence[int]) -> None:
        self.data_folder = Path(data_folder)
        self.names = table.names
        self.image_size = tuple(image_size)

    def get(self, traj: int, indices: Sequence[int]) -> np.ndarray:
        """Frames `indices` of trajectory `traj`: (K, H, W, 3) uint8."""
        folder = self.data_folder / self.names[traj]
        return np.stack([load_frame(frame_path(folder, i), self.image_size) for i in indices])


class MemmapFrames:
    """All frames of a split, preprocessed once into a memory-mapped uint8 array (F, H, W, 3)."""

    def __init__(self, path: Path, table: TrajectoryTable) -> None:
        self.path = Path(path)
        self.offsets = table.offsets
        self._array: np.ndarray | None = None  # opened lazily, once per process (workers fork first)

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_array"] = None  # never pickle the mapped data into workers
        return state

    @property
    def array(self) -> np.ndarray:
        if self._array is None:
            self._array = np.load(self.path, mmap_mode="r")
        return self._array

    def get(self, traj: int, indices: Sequence[int]) -> np.ndarray:
        """Frames `indices` of trajectory `traj`: (K, H, W, 3) uint8 (a copy, safe to modify)."""
        return self.array[self.offsets[traj] + np.asarray(indices, dtype=np.int64)]

    @classmethod
    def open_or_build(
        cls,
        data_folder: str | os.PathLike,
        table: TrajectoryTable,
        image_size: Sequence[int],
        cache_dir: str | os.PathLike,
        progress: bool = False,
        log: Callable[[str], None] | None = None,
    ) -> "MemmapFrames":
        """Open the cache for this split and image size, building it first if absent.

        Raises:
            FileNotFoundError / ValueError naming the first frame that is missing or cannot be decoded;
            the partial cache is removed and nothing is cached.
        """
        from tqdm import tqdm

        data_folder = Path(data_folder)
        width, height = (int(v) for v in image_size)
        key = cache_key(
            version=FRAME_FORMAT_VERSION,
            data_folder=str(data_folder.resolve()),
            trajectories=trajectory_fingerprints(data_folder, table.names),
            lengths=[table.length(i) for i in range(len(table))],
            image_size=[width, height],
        )
        path = Path(cache_dir) / f"frames-{width}x{height}-{key}.npy"
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            # A half-written cache must never be found under the final name.
            with atomic_file(path) as temp:
                array = np.lib.format.open_memmap(temp, mode="w+", dtype=np.uint8, shape=(table.num_frames, height, width, 3))
                bar = tqdm(total=table.num_frames, desc=f"caching frames of {data_folder.name}", unit="frame", disable=not progress)
                with bar:
                    for traj, name in enumerate(table.names):
                        start = int(table.offsets[traj])
                        for i in range(table.length(traj)):
                            array[start + i] = load_frame(frame_path(data_folder / name, i), (width, height))
                        bar.update(table.length(traj))
                array.flush()
                del array  # close the map before the rename
            if log is not None:
                log(f"wrote frame cache {path}")
        return cls(path, table)
