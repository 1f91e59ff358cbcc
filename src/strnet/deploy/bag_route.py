"""A ROS 1 / ROS 2 bag sampled at the control rate into a route: frames, poses, timestamps.

Shared by the replay (`strnet navigate --replay BAG`) and `Topomap.from_bag`; it imports neither, so
the two do not import each other. Reading goes through the `strnet.data.rosbag` converter's reader
(the `data` extra).
"""

from __future__ import annotations

import importlib.util
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class BagRoute:
    """A bag sampled at `rate` Hz: frames (H, W, 3) uint8, poses (N, 3) x, y, yaw or None (no odometry),
    timestamps (N,) seconds of each sample since the first, and the topics and yaw offset used."""

    frames: list[np.ndarray]
    poses: np.ndarray | None
    timestamps: np.ndarray
    image_topic: str
    odom_topic: str | None
    ang_offset: float
    rate: float


def read_bag_route(
    bag: str | os.PathLike,
    image_topic: str | None = None,
    odom_topic: str | None = None,
    rate: float = 4.0,
    preset: str | None = None,
) -> BagRoute:
    """Sample a bag at `rate` Hz into a route.

    Topics: the explicit ones, else the first candidate of `preset` (or of any preset) present in the
    bag. The yaw offset is the named preset's, else that of the preset whose topics were found. A bag
    without any odometry is sampled from its image timestamps (poses None), unless `odom_topic` is given.

    Raises:
        RuntimeError when the `data` extra (rosbags) is missing; ValueError naming the bag and the topics
        it holds when it cannot be read (missing topic, no messages).
    """
    from strnet.data.conversion import SourceSkipped
    from strnet.data.image import decode_image
    from strnet.data.rosbag import read_bag, topic_candidates

    if importlib.util.find_spec("rosbags") is None:
        raise RuntimeError(f"{bag}: reading ROS bags needs the rosbags library; install it with pip install 'strnet[data]'")
    image_topics, odom_topics, ang_offset = topic_candidates(preset, image_topic, odom_topic)
    with tempfile.TemporaryDirectory(prefix="strnet-bag-") as staging:
        try:
            samples = read_bag(
                Path(bag), image_topics, odom_topics, Path(staging), rate=rate, ang_offset=ang_offset, require_odom=odom_topic is not None
            )
        except SourceSkipped as skip:
            # The converter skips such a bag and goes on; here the bag is the whole input, so it is an error.
            raise ValueError(str(skip)) from skip
        frames = [np.asarray(decode_image(Path(staging) / f"{k}.jpg"), dtype=np.uint8) for k in range(samples.count)]
    poses = None if samples.position is None else np.concatenate([samples.position, samples.yaw[:, None]], axis=1)
    timestamps = (samples.time_ns - samples.time_ns[0]) / 1e9
    return BagRoute(frames, poses, timestamps, samples.image_topic, samples.odom_topic, samples.ang_offset, float(rate))
