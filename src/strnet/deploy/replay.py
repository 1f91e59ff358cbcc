"""Offline replay of recorded frames through the Navigator (`strnet navigate --replay`).

Sources: a GNM trajectory folder or any folder of numbered images (`0.jpg`, `1.png`, ...), or a ROS 1
/ ROS 2 bag read with the `strnet.data.rosbag` converter's reader (the `data` extra) at the control
rate, each image paired with odometry, or from image timestamps alone when the bag has no odometry
(the route's poses are then unknown). For every frame the replay writes an overlay PNG (overlay.py)
and a line of `decisions.jsonl` (one Decision per line), and at the end the overlays as a video: an
H.264 MP4 (yuv420p, which ordinary players open; encoded with PyAV from the `deploy` extra) and / or
an animated GIF.
"""

from __future__ import annotations

import importlib.util
import itertools
import json
import os
import re
from fractions import Fraction
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from strnet.outputs import atomic_file

_FRAME_NAME = re.compile(r"^(\d+)\.(png|jpg|jpeg)$", re.IGNORECASE)
BAG_SUFFIXES = (".bag", ".mcap", ".db3")
# `--video` choice -> the containers written.
VIDEO_OUTPUTS = {"mp4": ("mp4",), "gif": ("gif",), "both": ("mp4", "gif"), "none": ()}


def _is_bag(path: Path) -> bool:
    return path.suffix in BAG_SUFFIXES or (path.is_dir() and (path / "metadata.yaml").is_file())


def iter_frames(
    source: str | os.PathLike,
    image_topic: str | None = None,
    rate: float = 4.0,
    odom_topic: str | None = None,
    preset: str | None = None,
) -> Iterator[np.ndarray]:
    """Frames (H, W, 3) uint8 of a folder of numbered images or of a bag (sampled at `rate` Hz), in order."""
    from strnet.data.image import decode_image
    from strnet.deploy.bag_route import read_bag_route

    path = Path(source)
    if not path.exists():
        raise FileNotFoundError(f"replay source not found: {path}")
    if _is_bag(path):
        yield from read_bag_route(path, image_topic, odom_topic, rate, preset).frames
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


def write_mp4(images: Sequence[np.ndarray], path: Path, fps: float, crf: int = 23) -> Path:
    """Frames (H, W, 3) uint8 RGB, all one size -> H.264 MP4 in yuv420p, written atomically.

    yuv420p halves the chroma resolution, so H.264 needs an even width and height: an odd frame gets
    its last row / column repeated. Needs PyAV (the `deploy` extra).
    """
    import av

    if not images:
        raise ValueError(f"{path}: no frames to encode")
    height, width = images[0].shape[:2]
    pad = ((0, height % 2), (0, width % 2), (0, 0))
    with atomic_file(path) as tmp, av.open(str(tmp), mode="w", format="mp4") as container:
        stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001), options={"crf": str(crf)})
        stream.width, stream.height, stream.pix_fmt = width + width % 2, height + height % 2, "yuv420p"
        for i, image in enumerate(images):
            if image.shape != (height, width, 3) or image.dtype != np.uint8:
                raise ValueError(f"{path}: frame {i} is {image.dtype} {image.shape}; the video is uint8 {(height, width, 3)}")
            frame = av.VideoFrame.from_ndarray(np.pad(image, pad, mode="edge"), format="rgb24")
            container.mux(stream.encode(frame))
        container.mux(stream.encode())  # flush the encoder's delayed frames
    return path


def video_outputs(video: str | None = None) -> tuple[str, ...]:
    """`--video` choice -> containers to write; None: mp4 when PyAV is installed, else gif.

    Raises:
        ValueError for an unknown choice; RuntimeError naming the extra when mp4 is asked for without PyAV.
    """
    has_pyav = importlib.util.find_spec("av") is not None
    if video is None:
        return ("mp4",) if has_pyav else ("gif",)
    if video not in VIDEO_OUTPUTS:
        raise ValueError(f"video={video!r}: expected one of {', '.join(VIDEO_OUTPUTS)}")
    if "mp4" in VIDEO_OUTPUTS[video] and not has_pyav:
        raise RuntimeError(f"--video {video}: MP4 output needs PyAV (the av package); install it with pip install 'strnet[deploy]'")
    return VIDEO_OUTPUTS[video]


def run_replay(
    navigator,
    source: str | os.PathLike,
    out_dir: str | os.PathLike,
    camera=None,
    goal: Any = None,
    image_topic: str | None = None,
    max_frames: int | None = None,
    video: str | None = None,
    odom_topic: str | None = None,
    preset: str | None = None,
) -> dict[str, Any]:
    """Replay `source` through `navigator` (reset with `goal`) and write overlays, JSON lines and videos.

    `video` is a `VIDEO_OUTPUTS` choice (None: mp4 when PyAV is installed, else gif); the summary's
    "videos" maps each written container to its path.
    """
    from PIL import Image

    from strnet.deploy.overlay import draw_overlay
    from strnet.deploy.topomap import Topomap

    containers = video_outputs(video)  # before any compute: a missing encoder fails now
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
        for frame in itertools.islice(iter_frames(source, image_topic, navigator.config.robot.frame_rate, odom_topic, preset), max_frames):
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
    writers = {"mp4": write_mp4, "gif": write_gif}
    fps = navigator.config.robot.frame_rate
    summary["videos"] = {c: str(writers[c](overlays, out_dir / f"replay.{c}", fps)) for c in containers} if overlays else {}
    return summary
