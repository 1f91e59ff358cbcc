"""Topological maps: a chain of images recorded on an earlier traversal (docs/design.md, "Overview" and "Deployment").

A `Topomap` is an ordered list of node images with optional poses (x, y, yaw in metres / radians) and
timestamps. It is built from a GNM trajectory folder, from a ROS bag (through the `strnet.data`
bag converter, when that module is installed), or from frames and poses handed over by a simulator;
nodes are taken every `every_s` seconds, every `every_m` metres of path, or every `every_n` frames.

On disk a topomap is a folder of `0.png ... N-1.png` (the reference layout, which the reference
`navigate.py` reads too) plus `topomap.yaml`: `nodes` (the node count), `source`, `spacing` (the rule
and the frames kept), `image_size`, `poses` ((N, 3) x, y, yaw, or null), `timestamps` and
`provenance` (for a bag: the topics read, the yaw offset and the sampling rate, `odom_topic: null`
when the bag has no odometry and the poses are unknown; for a simulator episode: its task, scene and
start / goal). This is the only topomap format: `strnet topomap create`, `strnet sim topomap`
(`strnet.sim.topomap`), `strnet navigate` and `strnet serve` all go through this class. Reference
topomap folders without the YAML load as well, and so do maps of older `strnet sim topomap` versions.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from strnet.outputs import atomic_write_text

METADATA_FILE = "topomap.yaml"
_IMAGE_NAME = re.compile(r"^(\d+)\.(png|jpg|jpeg)$", re.IGNORECASE)


def select_nodes(
    count: int,
    timestamps: Sequence[float] | None = None,
    positions: Sequence[Sequence[float]] | None = None,
    every_s: float | None = None,
    every_m: float | None = None,
    every_n: int | None = None,
) -> list[int]:
    """Indices of the frames that become nodes; the first and the last frame are always kept.

    Exactly one rule: `every_s` seconds (needs timestamps), `every_m` metres of travelled path (needs
    positions (N, 2)), or `every_n` frames. A node is taken when the time / path length since the
    previous node reaches the spacing.
    """
    rules = [r for r in (every_s, every_m, every_n) if r is not None]
    if len(rules) != 1:
        raise ValueError("topomap spacing: give exactly one of every_s (seconds), every_m (metres), every_n (frames)")
    if count < 1:
        raise ValueError("topomap spacing: the route has no frames")
    if every_n is not None:
        if int(every_n) < 1:
            raise ValueError(f"topomap spacing: every_n={every_n} must be >= 1")
        indices = list(range(0, count, int(every_n)))
    else:
        spacing = float(every_s if every_s is not None else every_m)
        if spacing <= 0:
            raise ValueError(f"topomap spacing: {spacing} must be positive")
        if every_s is not None:
            if timestamps is None:
                raise ValueError("topomap spacing: every_s needs timestamps (or a frame rate)")
            progress = np.asarray(timestamps, dtype=np.float64)
        else:
            if positions is None:
                raise ValueError("topomap spacing: every_m needs positions (the route has no poses)")
            pos = np.asarray(positions, dtype=np.float64)[:, :2]
            progress = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
        if progress.shape[0] != count:
            raise ValueError(f"topomap spacing: {progress.shape[0]} timestamps/positions for {count} frames")
        indices = [0]
        for i in range(1, count):
            if progress[i] - progress[indices[-1]] >= spacing - 1e-9:
                indices.append(i)
    if indices[-1] != count - 1:
        indices.append(count - 1)
    return indices


@dataclass
class Topomap:
    """Node images (H, W, 3) uint8 RGB, oldest first; `poses` (N, 3) x, y, yaw or None."""

    images: list[np.ndarray]
    poses: np.ndarray | None = None
    timestamps: np.ndarray | None = None
    source: str = "frames"
    spacing: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.images:
            raise ValueError("a topomap needs at least one node image")
        for i, image in enumerate(self.images):
            if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
                raise ValueError(f"topomap node {i}: expected an (H, W, 3) uint8 RGB array")
        if self.poses is not None:
            self.poses = np.asarray(self.poses, dtype=np.float64)
            if self.poses.shape != (len(self.images), 3):
                raise ValueError(f"topomap poses: expected shape ({len(self.images)}, 3) (x, y, yaw), got {self.poses.shape}")
        if self.timestamps is not None:
            self.timestamps = np.asarray(self.timestamps, dtype=np.float64)
            if self.timestamps.shape != (len(self.images),):
                raise ValueError(f"topomap timestamps: expected {len(self.images)} values, got {self.timestamps.shape}")

    def __len__(self) -> int:
        return len(self.images)

    @property
    def last_node(self) -> int:
        return len(self.images) - 1

    # ---------------------------------------------------------------------------------------------
    # Building

    @classmethod
    def from_frames(
        cls,
        frames: Sequence[Any],
        poses: Sequence[Sequence[float]] | None = None,
        timestamps: Sequence[float] | None = None,
        every_s: float | None = None,
        every_m: float | None = None,
        every_n: int | None = None,
        source: str = "frames",
    ) -> "Topomap":
        """A route as frames (arrays, PIL images or encoded bytes) with optional poses (N, 2 or 3)."""
        from strnet.deploy.observation import to_rgb_array

        if every_s is None and every_m is None and every_n is None:
            every_n = 1
        pose_array = None
        if poses is not None:
            pose_array = np.asarray(poses, dtype=np.float64)
            if pose_array.ndim != 2 or pose_array.shape[0] != len(frames) or pose_array.shape[1] not in (2, 3):
                raise ValueError(f"{source}: poses must be ({len(frames)}, 2 or 3), got {pose_array.shape}")
            if pose_array.shape[1] == 2:
                pose_array = np.concatenate([pose_array, np.zeros((len(frames), 1))], axis=1)
        keep = select_nodes(len(frames), timestamps, None if pose_array is None else pose_array[:, :2], every_s, every_m, every_n)
        spacing = {k: v for k, v in (("every_s", every_s), ("every_m", every_m), ("every_n", every_n)) if v is not None}
        return cls(
            images=[to_rgb_array(frames[i], f"{source} frame {i}") for i in keep],
            poses=None if pose_array is None else pose_array[keep],
            timestamps=None if timestamps is None else np.asarray(timestamps, dtype=np.float64)[keep],
            source=source,
            spacing={**spacing, "frames": [int(i) for i in keep]},
        )

    @classmethod
    def from_trajectory(
        cls,
        folder: str | os.PathLike,
        every_s: float | None = None,
        every_m: float | None = None,
        every_n: int | None = None,
        frame_rate: float = 4.0,
    ) -> "Topomap":
        """A GNM trajectory folder (0.jpg ... and traj_data.pkl); time spacing uses `frame_rate` (Hz)."""
        from strnet.data.image import decode_image
        from strnet.data.trajectory import frame_path, read_poses

        folder = Path(folder)
        poses = read_poses(folder)
        count = len(poses)
        pose_array = np.concatenate([poses.position, poses.yaw[:, None]], axis=1)
        timestamps = np.arange(count, dtype=np.float64) / float(frame_rate)
        keep = select_nodes(count, timestamps, poses.position, every_s, every_m, every_n if (every_s or every_m or every_n) else 1)
        images = [np.asarray(decode_image(frame_path(folder, i)), dtype=np.uint8) for i in keep]
        spacing = {k: v for k, v in (("every_s", every_s), ("every_m", every_m), ("every_n", every_n)) if v is not None}
        return cls(images, pose_array[keep], timestamps[keep], source=f"gnm:{folder}", spacing={**spacing, "frames": keep})

    @classmethod
    def from_bag(
        cls,
        bag: str | os.PathLike,
        image_topic: str | None = None,
        odom_topic: str | None = None,
        every_s: float | None = None,
        every_m: float | None = None,
        every_n: int | None = None,
        preset: str | None = None,
        rate: float = 4.0,
    ) -> "Topomap":
        """A ROS 1 / ROS 2 bag sampled at `rate` Hz (`bag_route.read_bag_route`; needs the `data` extra)."""
        from strnet.deploy.bag_route import read_bag_route

        route = read_bag_route(bag, image_topic, odom_topic, rate, preset)
        if every_m is not None and route.poses is None:
            raise ValueError(
                f"{bag}: every_m (--every-m) spacing needs positions, but the bag has no odometry (no nav_msgs/Odometry "
                f"messages; images from {route.image_topic}); use every_s or every_n, or record odometry"
            )
        if every_s is None and every_m is None and every_n is None:
            every_s = 1.0
        topomap = cls.from_frames(route.frames, route.poses, route.timestamps, every_s, every_m, every_n, source=f"bag:{bag}")
        topomap.provenance = {
            "image_topic": route.image_topic,
            "odom_topic": route.odom_topic,
            "ang_offset": route.ang_offset,
            "rate": route.rate,
            "poses": "from odometry" if route.poses is not None else "unknown: the bag has no odometry",
        }
        return topomap

    # ---------------------------------------------------------------------------------------------
    # Files

    def save(self, folder: str | os.PathLike) -> Path:
        """Write `0.png ... N-1.png` and topomap.yaml; an existing topomap there is an error."""
        import yaml
        from PIL import Image

        folder = Path(folder)
        if folder.exists() and any(folder.iterdir()):
            raise FileExistsError(f"{folder}: not empty; choose a new folder for the topomap")
        folder.mkdir(parents=True, exist_ok=True)
        for i, image in enumerate(self.images):
            Image.fromarray(image).save(folder / f"{i}.png")
        metadata = {
            "nodes": len(self.images),
            "source": self.source,
            "spacing": self.spacing,
            "image_size": [int(self.images[0].shape[1]), int(self.images[0].shape[0])],
            "poses": None if self.poses is None else self.poses.round(6).tolist(),
            "timestamps": None if self.timestamps is None else self.timestamps.round(6).tolist(),
            "provenance": self.provenance,
        }
        atomic_write_text(folder / METADATA_FILE, yaml.safe_dump(metadata, sort_keys=False))
        return folder

    @classmethod
    def load(cls, folder: str | os.PathLike) -> "Topomap":
        """Read a topomap folder (ours, or a reference one holding only numbered images)."""
        import yaml

        from strnet.data.image import decode_image

        folder = Path(folder)
        if not folder.is_dir():
            raise FileNotFoundError(f"topomap folder not found: {folder}")
        numbered = sorted(
            ((int(m.group(1)), entry) for entry in folder.iterdir() if (m := _IMAGE_NAME.match(entry.name))),
            key=lambda item: item[0],
        )
        if not numbered:
            raise FileNotFoundError(f"{folder}: no node images (expected 0.png, 1.png, ...)")
        indices = [i for i, _ in numbered]
        if indices != list(range(len(indices))):
            missing = sorted(set(range(max(indices) + 1)) - set(indices))
            raise ValueError(f"{folder}: node images are not numbered 0..N-1 (missing {missing[:5]})")
        images = [np.asarray(decode_image(path), dtype=np.uint8) for _, path in numbered]
        metadata: dict[str, Any] = {}
        meta_path = folder / METADATA_FILE
        if meta_path.is_file():
            try:
                metadata = yaml.safe_load(meta_path.read_text()) or {}
            except yaml.YAMLError as error:
                raise ValueError(f"{meta_path}: not valid YAML ({error})") from None
            if not isinstance(metadata, dict):
                raise ValueError(f"{meta_path}: expected a mapping of topomap keys, found {type(metadata).__name__}")
            metadata = _upgrade_metadata(metadata, meta_path)
            if metadata.get("nodes", len(images)) != len(images):
                raise ValueError(f"{meta_path}: says {metadata['nodes']} nodes but the folder holds {len(images)} images")
        return cls(
            images,
            poses=metadata.get("poses"),
            timestamps=metadata.get("timestamps"),
            source=metadata.get("source", f"folder:{folder}"),
            spacing=metadata.get("spacing", {}),
            provenance=metadata.get("provenance", {}),
        )


def _upgrade_metadata(metadata: dict[str, Any], path: Path) -> dict[str, Any]:
    """Maps written by `strnet sim topomap` before the formats were one: `nodes` was a list of
    {index, x, y, yaw} and the episode keys sat at the top level. Read them as the current format."""
    nodes = metadata.get("nodes")
    if not isinstance(nodes, list):
        return metadata
    try:
        poses = [[float(n["x"]), float(n["y"]), float(n["yaw"])] for n in nodes]
    except (TypeError, KeyError, ValueError) as error:
        raise ValueError(f"{path}: 'nodes' must be a node count (or the older list of {{x, y, yaw}} poses): {error!r}") from None
    episode = {k: v for k, v in metadata.items() if k != "nodes"}
    return {"nodes": len(nodes), "poses": poses, "source": f"sim:{episode.get('task', 'episode')}", "provenance": episode}
