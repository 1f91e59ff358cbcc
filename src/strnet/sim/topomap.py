"""The topological maps of simulator episodes, in the one topomap format of `strnet.deploy.Topomap`.

`strnet sim topomap` renders an evaluation episode's route nodes and writes them with
`Topomap.save` (node images `0.png ... K-1.png`, `topomap.yaml` with `nodes: K`, `poses` (x, y, yaw
in the scene's world frame) and `provenance`). The episode's identity (task, env, episode index,
scene family and seed, start and goal poses, route length) goes into `provenance`, so that a map
can be matched to its evaluation episode; `strnet navigate` and `strnet serve` load the folder as
any other topomap.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from strnet.deploy.topomap import Topomap


def write_topomap(folder: Path, images: list[np.ndarray], poses: np.ndarray, meta: dict[str, Any]) -> Path:
    """Node images (H, W, 3) uint8 and poses (K, 3) of an episode -> a topomap folder."""
    if len(images) != len(poses):
        raise ValueError(f"topomap needs one pose per image, got {len(images)} images and {len(poses)} poses")
    source = f"sim:{meta.get('task', 'episode')}/{meta.get('env', '')}/{meta.get('episode', '')}"
    topomap = Topomap([np.asarray(image, dtype=np.uint8) for image in images], poses=np.asarray(poses, dtype=np.float64),
                      source=source, spacing={"nodes": "route planner nodes"}, provenance=_plain(meta))
    return topomap.save(folder)


def read_topomap(folder: Path) -> tuple[list[np.ndarray], np.ndarray, dict[str, Any]]:
    """(images, poses (K, 3), episode metadata) of a simulator topomap folder."""
    topomap = Topomap.load(folder)
    if topomap.poses is None:
        raise ValueError(f"{folder}: the topomap has no poses; a simulator topomap always has them")
    return topomap.images, topomap.poses, topomap.provenance


def _plain(value: Any) -> Any:
    """NumPy scalars and arrays in the episode metadata -> YAML-safe Python values."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
