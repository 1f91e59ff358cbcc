"""Topological maps on disk: node images `0.jpg ... K-1.jpg` and `topomap.yaml` with node poses.

`topomap.yaml` holds `nodes: [{index, x, y, yaw}, ...]` (metres, radians, world frame of the scene),
plus the scene family/seed, the route's start and goal poses and its length, so a map can be matched to
its evaluation episode.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def write_topomap(folder: Path, images: list[np.ndarray], poses: np.ndarray, meta: dict[str, Any]) -> Path:
    import yaml
    from PIL import Image

    if len(images) != len(poses):
        raise ValueError(f"topomap needs one pose per image, got {len(images)} images and {len(poses)} poses")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for i, image in enumerate(images):
        Image.fromarray(np.asarray(image, dtype=np.uint8)).save(folder / f"{i}.jpg", quality=95)
    nodes = [{"index": i, "x": float(p[0]), "y": float(p[1]), "yaw": float(p[2])} for i, p in enumerate(poses)]
    (folder / "topomap.yaml").write_text(yaml.safe_dump({**meta, "nodes": nodes}, sort_keys=False))
    return folder


def read_topomap(folder: Path) -> tuple[list[np.ndarray], np.ndarray, dict[str, Any]]:
    """(images, poses (K, 3), metadata) of a topological map folder."""
    import yaml
    from PIL import Image

    folder = Path(folder)
    meta_path = folder / "topomap.yaml"
    if not meta_path.exists():
        raise FileNotFoundError(f"{folder} is not a topological map: missing topomap.yaml")
    meta = yaml.safe_load(meta_path.read_text())
    poses = np.array([[n["x"], n["y"], n["yaw"]] for n in meta["nodes"]], dtype=float).reshape(-1, 3)
    images = []
    for i in range(len(poses)):
        path = folder / f"{i}.jpg"
        if not path.exists():
            raise FileNotFoundError(f"topological map {folder}: node image {path.name} missing")
        images.append(np.asarray(Image.open(path).convert("RGB")))
    return images, poses, meta
