"""RECON HDF5 files -> GNM trajectory folders (`strnet data convert-recon`).

Each RECON file is one trajectory, named after the file stem. Read with h5py:

* `jackal/position` (N, 3 or 2) metres -> position (N, 2) (x, y);
* `jackal/yaw` (N,) or (N, 1) radians;
* `images/rgb_left` (N,) JPEG bytes per frame (fixed-length bytes, variable-length bytes or
  variable-length uint8 arrays), or decoded (N, H, W, 3) uint8 frames, which are JPEG-encoded.

Encoded frames are written byte for byte (no re-encoding loss) after a full decode proves they are
readable. A file with a non-finite pose, an undecodable frame, missing keys or mismatched lengths is
skipped and reported, as the reference skips files with NaN poses.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from strnet.data.conversion import ConversionReport, Ledger, SourceSkipped
from strnet.data.image import decode_image
from strnet.data.trajectory import encode_jpeg, remove_stale_temporaries, write_trajectory

RECON_SUFFIXES = (".hdf5", ".h5")
POSITION_KEY = "jackal/position"
YAW_KEY = "jackal/yaw"
IMAGE_KEY = "images/rgb_left"


def _frame_bytes(item: object, source: str) -> bytes:
    if isinstance(item, (bytes, np.bytes_)):
        return bytes(item)
    if isinstance(item, np.void):
        return item.tobytes()
    if isinstance(item, np.ndarray) and item.dtype == np.uint8 and item.ndim == 1:
        return item.tobytes()
    raise SourceSkipped(f"{source}: unsupported frame element {type(item).__name__}; expected JPEG bytes")


def read_recon_file(path: str | os.PathLike) -> tuple[list[bytes], np.ndarray, np.ndarray]:
    """Read one RECON file: (N JPEG byte strings, position (N, 2), yaw (N,)).

    Raises:
        SourceSkipped with the file, key and problem when the file cannot become a trajectory.
    """
    import h5py

    path = Path(path)
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise SourceSkipped(f"{path}: not a readable HDF5 file ({error})") from error
    with handle:
        for key in (POSITION_KEY, YAW_KEY, IMAGE_KEY):
            if key not in handle:
                raise SourceSkipped(f"{path}: missing key {key!r}")
        position = np.asarray(handle[POSITION_KEY][()], dtype=np.float64)
        yaw = np.asarray(handle[YAW_KEY][()], dtype=np.float64)
        if yaw.ndim == 2 and yaw.shape[1] == 1:
            yaw = yaw[:, 0]
        if position.ndim != 2 or position.shape[1] < 2 or yaw.ndim != 1:
            raise SourceSkipped(f"{path}: {POSITION_KEY} must be (N, 2+) and {YAW_KEY} (N,), found {position.shape} and {yaw.shape}")
        position = position[:, :2]
        images = handle[IMAGE_KEY]
        if not (len(images) == len(position) == len(yaw)):
            raise SourceSkipped(
                f"{path}: lengths differ: {IMAGE_KEY} {len(images)}, {POSITION_KEY} {len(position)}, {YAW_KEY} {len(yaw)}"
            )
        if len(position) == 0:
            raise SourceSkipped(f"{path}: holds no frames")
        bad = ~(np.isfinite(position).all(axis=1) & np.isfinite(yaw))
        if bad.any():
            raise SourceSkipped(f"{path}: non-finite pose at row {int(np.argmax(bad))} ({int(bad.sum())} rows)")
        frames = []
        if images.ndim == 4:
            if images.dtype != np.uint8 or images.shape[-1] != 3:
                raise SourceSkipped(f"{path}: decoded {IMAGE_KEY} must be (N, H, W, 3) uint8, found {images.shape} {images.dtype}")
            for i in range(len(images)):
                frames.append(encode_jpeg(images[i]))
        else:
            for i in range(len(images)):
                label = f"{path}:{IMAGE_KEY}[{i}]"
                data = _frame_bytes(images[i], label)
                try:
                    decode_image(data, source=label)
                except ValueError as error:
                    raise SourceSkipped(str(error)) from error
                frames.append(data)
    return frames, position, yaw


def find_recon_files(in_dir: str | os.PathLike) -> list[Path]:
    """RECON files (*.hdf5, *.h5) under `in_dir`, recursively, sorted."""
    in_dir = Path(in_dir)
    if not in_dir.is_dir():
        raise FileNotFoundError(f"{in_dir}: not a directory (expected a folder of RECON .hdf5 files)")
    return sorted(p for p in in_dir.rglob("*") if p.suffix in RECON_SUFFIXES and p.is_file())


def convert_recon(in_dir: str | os.PathLike, out_dir: str | os.PathLike, progress: bool = True) -> ConversionReport:
    """Convert every RECON file under `in_dir` into `out_dir/<file stem>/`; resumable (see conversion.py)."""
    from tqdm import tqdm

    files = find_recon_files(in_dir)
    if not files:
        raise FileNotFoundError(f"{in_dir}: contains no RECON files ({', '.join(RECON_SUFFIXES)})")
    stems: dict[str, Path] = {}
    for path in files:
        if path.stem in stems:
            raise ValueError(f"two RECON files would both become trajectory {path.stem!r}: {stems[path.stem]} and {path}")
        stems[path.stem] = path
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out_dir)
    ledger, report, settings = Ledger(out_dir), ConversionReport(), {"converter": "recon", "version": 1}
    for path in tqdm(files, desc="convert-recon", unit="file", disable=not progress):
        name = path.stem
        entry = ledger.lookup(path, settings)
        if entry is not None:
            if entry["skipped"]:
                report.skipped.append((str(path), entry["skipped"]))
            else:
                report.already_done.append(str(path))
            continue
        if (out_dir / name).is_dir():
            # Finished by an interrupted run after its atomic rename, before its ledger entry.
            ledger.record(path, settings, [name])
            report.already_done.append(str(path))
            continue
        try:
            frames, position, yaw = read_recon_file(path)
        except SourceSkipped as skip:
            report.skipped.append((str(path), str(skip)))
            ledger.record(path, settings, [], skipped=str(skip))
            continue
        write_trajectory(out_dir, name, frames, position, yaw)
        ledger.record(path, settings, [name])
        report.written.append(name)
    return report
