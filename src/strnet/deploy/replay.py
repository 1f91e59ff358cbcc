"""Offline replay of recorded frames through the Navigator (`strnet navigate --replay`).

Sources: a GNM trajectory folder or any folder of numbered images (`0.jpg`, `1.png`, ...), or a ROS 1
/ ROS 2 bag read with the `strnet.data.rosbag` converter (the `data` extra) at the control rate. For
every frame the replay writes an overlay PNG (overlay.py), and at the end an animated GIF of the
overlays and `decisions.jsonl`, one Decision per line.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

_FRAME_NAME = re.compile(r"^(\d+)\.(png|jpg|jpeg)$", re.IGNORECASE)
BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def _is_bag(path: Path) -> bool:
    return path.suffix in BAG_SUFFIXES or (path.is_dir() and (path / "metadata.yaml").is_file())


def read_bag_route(bag: str | os.PathLike, image_topic: str | None = None, odom_topic: str | None = None, rate: float = 4.0):
    """A bag -> (frames as (H, W, 3) uint8 list, poses (N, 3) x, y, yaw, timestamps (N,) seconds)."""
    from strnet.data.image import decode_image
    from strnet.data.rosbag import BAG_PRESETS, read_bag

    presets = [BAG_PRESETS.get(name) for name in BAG_PRESETS.names()]
    image_topics = [image_topic] if image_topic else list(dict.fromkeys(t for p in presets for t in p.image_topics))
    odom_topics = [odom_topic] if odom_topic else list(dict.fromkeys(t for p in presets for t in p.odom_topics))
    with tempfile.TemporaryDirectory(prefix="strnet-bag-") as staging:
        count, position, yaw = read_bag(Path(bag), image_topics, odom_topics, Path(staging), rate=rate)
        frames = [np.asarray(decode_image(Path(staging) / f"{k}.jpg"), dtype=np.uint8) for k in range(count)]
    poses = np.concatenate([position, yaw[:, None]], axis=1)
    return frames, poses, np.arange(count, dtype=np.float64) / rate


def iter_frames(source: str | os.PathLike, image_topic: str | None = None, rate: float = 4.0) -> Iterator[np.ndarray]:
    """Frames (H, W, 3) uint8 of a folder of numbered images or of a bag, in order."""
    from strnet.data.image import decode_image

    path = Path(source)
    if not path.exists():
        raise FileNotFoundError(f"replay source not found: {path}")
    if _is_bag(path):
        frames, _, _ = read_bag_route(path, image_topic, None, rate)
        yield from frames
        return
    numbered = sorted((int(m.group(1)), entry) for entry in path.iterdir() if (m := _FRAME_NAME.match(entry.name)))
    if not numbered:
        raise FileNotFoundError(f"{path}: no numbered frames (0.jpg, 1.jpg, ...) and not a ROS bag")
    for _, entry in numbered:
        yield np.asarray(decode_image(entry), dtype=np.uint8)


def write_gif(images: Sequence[np.ndarray], path: Path, fps: float) -> Path:
    from PIL import Image

    frames = [Image.fromarray(image) for image in images]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(round(1000 / fps)), loop=0, optimize=False)
    return path


def run_replay(
    navigator,
    source: str | os.PathLike,
    out_dir: str | os.PathLike,
    camera=None,
    goal: Any = None,
    image_topic: str | None = None,
    max_frames: int | None = None,
    video: bool = True,
) -> dict[str, Any]:
    """Replay `source` through `navigator` (reset with `goal`) and write overlays, GIF and JSON lines."""
    from PIL import Image

    from strnet.deploy.overlay import draw_overlay
    from strnet.deploy.topomap import Topomap

    out_dir = Path(out_dir)
    frames_dir = out_dir / "overlays"
    frames_dir.mkdir(parents=True, exist_ok=True)
    navigator.reset(goal)
    overlays: list[np.ndarray] = []
    decisions_path = out_dir / "decisions.jsonl"
    reached_at = None
    goal_image = None
    if goal is not None and not isinstance(goal, Topomap):
        from strnet.deploy.observation import to_rgb_array

        goal_image = to_rgb_array(goal, "goal image")
    with decisions_path.open("w") as log:
        for frame in itertools.islice(iter_frames(source, image_topic, navigator.config.robot.frame_rate), max_frames):
            decision = navigator.step(frame)
            log.write(json.dumps(decision.to_dict()) + "\n")
            subgoal = goal_image
            if isinstance(goal, Topomap) and decision.subgoal is not None:
                subgoal = goal.images[decision.subgoal]
            overlay = draw_overlay(frame, decision, camera, subgoal)
            Image.fromarray(overlay).save(frames_dir / f"{decision.step:05d}.png")
            overlays.append(overlay)
            if decision.reached and reached_at is None:
                reached_at = decision.step
    summary: dict[str, Any] = {"frames": len(overlays), "decisions": str(decisions_path), "overlays": str(frames_dir), "reached_at": reached_at}
    if video and overlays:
        summary["video"] = str(write_gif(overlays, out_dir / "replay.gif", navigator.config.robot.frame_rate))
    return summary
