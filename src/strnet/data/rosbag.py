"""ROS bags -> GNM trajectory folders without a ROS install (`strnet data convert-bag`).

Reads ROS 1 `.bag` files and ROS 2 bags (a folder with metadata.yaml, sqlite3 or mcap storage, or a
bare `.mcap` / `.db3` file) with the `rosbags` library. Per bag:

1. pick the image topic (`sensor_msgs/CompressedImage` or `sensor_msgs/Image`) and the odometry
   topic (`nav_msgs/Odometry`): the first of the preset's candidates present in the bag, or the ones
   given explicitly;
2. pair the latest image with the latest odometry at `rate` Hz (default 4, `segments.RateSampler`);
3. odometry -> position (x, y) and yaw (from the quaternion, plus the preset's `ang_offset`);
4. cut backward / stationary motion (`segments.forward_segments`); each forward run of at least
   `min_frames` frames becomes trajectory `<bag name>_<k>`.

`read_bag` is shared with the deployment replay (`strnet.deploy.replay.read_bag_route`), which also
reads bags without odometry (images alone at the rate); the converter needs positions, so it does not.

JPEG CompressedImages are written byte for byte; other encodings and raw Images (rgb8, bgr8, rgba8,
bgra8, mono8, mono16, 8UC3 as BGR) are JPEG-encoded, optionally after the 4:3 crop and resize. A bag
whose topics are missing or that has no messages is skipped with a message that lists what the bag
does contain.

Presets (topics as in the reference process_bags_config.yaml where it has the dataset):
scand, sacson, tartan_drive, locobot; go_stanford, which the reference ships already converted, uses
`/odom` with the fisheye camera topic of its robot (pass `--image-topic` if yours differs).
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from strnet.data.conversion import ConversionReport, Ledger, SourceSkipped
from strnet.data.image import decode_image, preprocess_image
from strnet.data.segments import RateSampler, forward_segments
from strnet.data.trajectory import _TEMP_PREFIX, encode_jpeg, remove_stale_temporaries, write_trajectory
from strnet.geometry import quaternion_to_yaw
from strnet.registry import Registry

IMAGE_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
ODOM_TYPES = ("nav_msgs/msg/Odometry",)


@dataclass(frozen=True)
class BagPreset:
    """Topic candidates (first present wins) and the yaw offset of one robot's recordings."""

    image_topics: tuple[str, ...]
    odom_topics: tuple[str, ...]
    ang_offset: float = 0.0


BAG_PRESETS: Registry[BagPreset] = Registry("bag preset")
BAG_PRESETS.register("scand")(
    BagPreset(("/image_raw/compressed", "/camera/rgb/image_raw/compressed"), ("/odom", "/jackal_velocity_controller/odom"))
)
BAG_PRESETS.register("sacson")(BagPreset(("/fisheye_image/compressed",), ("/odometry",)))
BAG_PRESETS.register("go_stanford")(
    BagPreset(("/fisheye_image/compressed", "/usb_cam/image_raw/compressed", "/usb_cam/image_raw"), ("/odom",))
)
BAG_PRESETS.register("tartan_drive")(
    BagPreset(("/multisense/left/image_rect_color",), ("/odometry/filtered_odom",), ang_offset=math.pi / 2)
)
BAG_PRESETS.register("locobot")(BagPreset(("/usb_cam/image_raw", "/usb_cam/image_raw/compressed"), ("/odom",)))


def bag_name(path: Path) -> str:
    """Trajectory name stem of a bag: the file stem, or the folder name of a ROS 2 bag."""
    return path.name if path.is_dir() else path.stem


def _raw_image_to_rgb(msg, source: str) -> np.ndarray:
    """sensor_msgs/Image -> (H, W, 3) uint8 RGB."""
    height, width, step, encoding = int(msg.height), int(msg.width), int(msg.step), str(msg.encoding).lower()
    channels = {"rgb8": 3, "bgr8": 3, "8uc3": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "mono16": 2, "16uc1": 2}
    if encoding not in channels:
        raise SourceSkipped(f"{source}: unsupported sensor_msgs/Image encoding {msg.encoding!r}; supported: {', '.join(channels)}")
    data = np.asarray(msg.data, dtype=np.uint8)
    row_bytes = width * channels[encoding]
    if height == 0 or width == 0 or step < row_bytes or data.size < height * step:
        raise SourceSkipped(f"{source}: image of {height}x{width} step {step} holds {data.size} bytes; expected {height * step}")
    rows = data[: height * step].reshape(height, step)[:, :row_bytes]
    if encoding in ("mono16", "16uc1"):
        order = ">u2" if msg.is_bigendian else "<u2"
        gray = (np.ascontiguousarray(rows).view(order).reshape(height, width) >> 8).astype(np.uint8)
        return np.repeat(gray[:, :, None], 3, axis=2)
    pixels = rows.reshape(height, width, channels[encoding])
    if channels[encoding] == 1:
        return np.repeat(pixels, 3, axis=2)
    if encoding in ("bgr8", "8uc3", "bgra8"):
        pixels = pixels[:, :, 2::-1]
    return np.ascontiguousarray(pixels[:, :, :3])


def image_message_to_jpeg(msg, msgtype: str, source: str, resize: Sequence[int] | None = None) -> bytes:
    """An image message -> JPEG bytes (CompressedImage JPEG bytes unchanged unless resizing).

    Raises:
        SourceSkipped naming the message when it cannot be decoded.
    """
    if msgtype == "sensor_msgs/msg/CompressedImage":
        data = bytes(np.asarray(msg.data, dtype=np.uint8).tobytes())
        try:
            image = decode_image(data, source=source)
        except ValueError as error:
            raise SourceSkipped(str(error)) from error
        if resize is None and data[:2] == b"\xff\xd8":
            return data
        rgb = preprocess_image(image, resize) if resize is not None else np.asarray(image)
        return encode_jpeg(rgb)
    rgb = _raw_image_to_rgb(msg, source)
    return encode_jpeg(preprocess_image(rgb, resize) if resize is not None else rgb)


def _choose_topic(reader, candidates: Sequence[str], types: Sequence[str], what: str, path: Path) -> str:
    topics = reader.topics
    for topic in candidates:
        if topic in topics:
            info = topics[topic]
            if info.msgtype not in types:
                raise SourceSkipped(f"{path}: {what} topic {topic!r} has type {info.msgtype}; expected {' or '.join(types)}")
            if info.msgcount == 0:
                raise SourceSkipped(f"{path}: {what} topic {topic!r} has no messages")
            return topic
    present = ", ".join(f"{name} ({info.msgtype}, {info.msgcount} msgs)" for name, info in sorted(topics.items())) or "none"
    raise SourceSkipped(f"{path}: no {what} topic among {list(candidates)}; topics in the bag: {present}")


def topic_candidates(
    preset: str | None, image_topic: str | None = None, odom_topic: str | None = None
) -> tuple[tuple[str, ...], tuple[str, ...], float | None]:
    """(image topic candidates, odometry topic candidates, yaw offset); explicit topics override the preset's.

    Without a preset the candidates are those of every preset and the offset is None: `read_bag` then
    takes the offset of the preset whose topics it finds (`preset_ang_offset`).
    """
    presets = [BAG_PRESETS.get(preset)] if preset is not None else [BAG_PRESETS.get(name) for name in BAG_PRESETS.names()]
    image_topics = (image_topic,) if image_topic else tuple(dict.fromkeys(t for p in presets for t in p.image_topics))
    odom_topics = (odom_topic,) if odom_topic else tuple(dict.fromkeys(t for p in presets for t in p.odom_topics))
    return image_topics, odom_topics, presets[0].ang_offset if preset is not None else None


def preset_ang_offset(image_topic: str, odom_topic: str, source: str | os.PathLike = "bag") -> float:
    """Yaw offset of the preset(s) listing both topics; 0 when no preset lists both.

    Raises:
        SourceSkipped when presets with different offsets list both (the preset must then be named).
    """
    presets = {name: BAG_PRESETS.get(name) for name in BAG_PRESETS.names()}
    matches = {name: p.ang_offset for name, p in presets.items() if image_topic in p.image_topics and odom_topic in p.odom_topics}
    if len(set(matches.values())) > 1:
        raise SourceSkipped(
            f"{source}: topics {image_topic} and {odom_topic} belong to presets with different yaw offsets {matches}; name the preset"
        )
    return next(iter(matches.values()), 0.0)


@dataclass(frozen=True)
class BagSamples:
    """A bag sampled at a fixed rate; frame k's JPEG is `staging/k.jpg`.

    time_ns (N,) bag time of each sample; position (N, 2) and yaw (N,) (with `ang_offset` added) from
    odometry, None when the bag was read without odometry (`odom_topic` None).
    """

    time_ns: np.ndarray
    position: np.ndarray | None
    yaw: np.ndarray | None
    image_topic: str
    odom_topic: str | None
    ang_offset: float

    @property
    def count(self) -> int:
        return len(self.time_ns)


def read_bag(
    path: Path,
    image_topics: Sequence[str],
    odom_topics: Sequence[str],
    staging: Path,
    rate: float = 4.0,
    ang_offset: float | None = 0.0,
    resize: Sequence[int] | None = None,
    progress: bool = False,
    require_odom: bool = True,
) -> BagSamples:
    """Sample a bag at `rate`, writing frame k's JPEG to `staging/k.jpg`.

    `ang_offset` None: the offset of the preset whose topics are found (`preset_ang_offset`). With
    `require_odom=False` a bag holding no nav_msgs/Odometry message at all is sampled from its images
    alone (positions unknown); one that holds odometry still needs an odometry topic among the candidates.

    Raises:
        SourceSkipped with the reason when the bag cannot be read.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import Stores, get_typestore
    from tqdm import tqdm

    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except (AnyReaderError, Reader1Error, Reader2Error, FileNotFoundError, SerdeError) as error:
        raise SourceSkipped(f"{path}: cannot open bag ({error})") from error
    try:
        if reader.message_count == 0:
            raise SourceSkipped(f"{path}: the bag holds no messages")
        image_topic = _choose_topic(reader, image_topics, IMAGE_TYPES, "image", path)
        has_odometry = any(info.msgtype in ODOM_TYPES and info.msgcount > 0 for info in reader.topics.values())
        odom_topic = _choose_topic(reader, odom_topics, ODOM_TYPES, "odometry", path) if require_odom or has_odometry else None
        if ang_offset is not None:
            offset = float(ang_offset)
        else:
            offset = preset_ang_offset(image_topic, odom_topic, path) if odom_topic is not None else 0.0
        topics = [t for t in (image_topic, odom_topic) if t is not None]
        connections = [c for c in reader.connections if c.topic in topics]
        total = sum(reader.topics[t].msgcount for t in topics)
        sampler = RateSampler(rate, reader.start_time, needs_odom=odom_topic is not None)
        times, positions, yaws = [], [], []
        staging.mkdir(parents=True, exist_ok=True)
        messages = reader.messages(connections=connections)
        for connection, timestamp, raw in tqdm(messages, total=total, desc=bag_name(path), unit="msg", disable=not progress):
            if connection.topic == image_topic:
                due = sampler.image(timestamp, (raw, connection.msgtype))
            else:
                due = sampler.odom(timestamp, raw)
            if due is None:
                continue
            t_ns, (image_raw, image_type), odom_raw = due
            frame = len(times)
            source = f"{path}:{image_topic}@{t_ns}"
            try:
                image_msg = reader.deserialize(image_raw, image_type)
                odom = None if odom_topic is None else reader.deserialize(odom_raw, "nav_msgs/msg/Odometry")
            except SerdeError as error:
                raise SourceSkipped(f"{source}: cannot deserialise message ({error})") from error
            (staging / f"{frame}.jpg").write_bytes(image_message_to_jpeg(image_msg, image_type, source, resize))
            times.append(t_ns)
            if odom is not None:
                pose = odom.pose.pose
                q = pose.orientation
                positions.append((pose.position.x, pose.position.y))
                yaws.append(float(quaternion_to_yaw(q.x, q.y, q.z, q.w)) + offset)
    finally:
        reader.close()
    if not times:
        paired = f"both an image on {image_topic} and odometry on {odom_topic}" if odom_topic else f"an image on {image_topic}"
        raise SourceSkipped(f"{path}: no sample had {paired} (the first sample comes {1 / rate:g} s after the bag starts)")
    time_ns = np.asarray(times, dtype=np.int64)
    if odom_topic is None:
        return BagSamples(time_ns, None, None, image_topic, None, offset)
    position, yaw = np.asarray(positions, dtype=np.float64), np.asarray(yaws, dtype=np.float64)
    bad = ~(np.isfinite(position).all(axis=1) & np.isfinite(yaw))
    if bad.any():
        raise SourceSkipped(f"{path}: non-finite odometry at sample {int(np.argmax(bad))} on {odom_topic}")
    return BagSamples(time_ns, position, yaw, image_topic, odom_topic, offset)


def find_bags(paths: Sequence[str | os.PathLike]) -> list[Path]:
    """Bag sources from the command line: files (.bag, .mcap, .db3), ROS 2 bag folders, or folders of them."""
    bags: list[Path] = []
    for given in map(Path, paths):
        if not given.exists():
            raise FileNotFoundError(f"{given}: no such bag file or folder")
        if given.is_file():
            if given.suffix not in (".bag", ".mcap", ".db3"):
                raise ValueError(f"{given}: not a bag (expected .bag, .mcap, .db3 or a ROS 2 bag folder)")
            bags.append(given)
        elif (given / "metadata.yaml").is_file():
            bags.append(given)
        else:
            found = sorted(p for p in given.rglob("*.bag")) + sorted(p.parent for p in given.rglob("metadata.yaml"))
            if not found:
                raise FileNotFoundError(f"{given}: folder holds no .bag files and no ROS 2 bags (metadata.yaml)")
            bags.extend(found)
    return bags


def convert_bags(
    bags: Sequence[str | os.PathLike],
    out_dir: str | os.PathLike,
    preset: str | None = None,
    image_topic: str | None = None,
    odom_topic: str | None = None,
    rate: float = 4.0,
    min_frames: int = 10,
    ang_offset: float | None = None,
    resize: Sequence[int] | None = None,
    progress: bool = True,
) -> ConversionReport:
    """Convert bags into `out_dir`; explicit topics override the preset's. Resumable (see conversion.py)."""
    from tqdm import tqdm

    if preset is None and (image_topic is None or odom_topic is None):
        raise ValueError("convert-bag needs --preset NAME, or both --image-topic and --odom-topic")
    image_topics, odom_topics, preset_offset = topic_candidates(preset, image_topic, odom_topic)
    # Explicit topics without a preset: no offset unless one is given (the ledger records the value).
    offset = float(ang_offset) if ang_offset is not None else (preset_offset if preset_offset is not None else 0.0)
    if not rate > 0:
        raise ValueError(f"--rate must be positive, got {rate}")
    if min_frames < 1:
        raise ValueError(f"--min-frames must be >= 1, got {min_frames}")
    sources = find_bags(bags)
    names: dict[str, Path] = {}
    for source in sources:
        if bag_name(source) in names:
            raise ValueError(f"two bags would both name trajectories {bag_name(source)!r}_k: {names[bag_name(source)]} and {source}")
        names[bag_name(source)] = source
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out_dir)
    settings = {
        "converter": "bag",
        "version": 1,
        "image_topics": list(image_topics),
        "odom_topics": list(odom_topics),
        "rate": float(rate),
        "min_frames": int(min_frames),
        "ang_offset": offset,
        "resize": list(resize) if resize is not None else None,
    }
    ledger, report = Ledger(out_dir), ConversionReport()
    for source in tqdm(sources, desc="convert-bag", unit="bag", disable=not progress or len(sources) < 2):
        entry = ledger.lookup(source, settings)
        if entry is not None:
            if entry["skipped"]:
                report.skipped.append((str(source), entry["skipped"]))
            else:
                report.already_done.append(str(source))
            continue
        previous = ledger.previous_settings(source)
        if previous is not None and previous != settings:
            report.skipped.append(
                (str(source), f"converted into {out_dir} before with other settings {previous}; use another OUT_DIR")
            )
            continue
        staging = out_dir / f"{_TEMP_PREFIX}bag-{bag_name(source)}"
        try:
            samples = read_bag(source, image_topics, odom_topics, staging, rate, offset, resize, progress)
            position, yaw = samples.position, samples.yaw
            segments = forward_segments(position, yaw, min_frames=min_frames)
            if not segments:
                raise SourceSkipped(
                    f"{source}: no forward-moving run of at least {min_frames} frames in {samples.count} samples at {rate} Hz"
                )
        except SourceSkipped as skip:
            if staging.exists():
                shutil.rmtree(staging)
            report.skipped.append((str(source), str(skip)))
            ledger.record(source, settings, [], skipped=str(skip))
            continue
        written = []
        for k, (start, stop) in enumerate(segments):
            name = f"{bag_name(source)}_{k}"
            written.append(name)
            if (out_dir / name).is_dir():
                continue  # renamed into place by an interrupted earlier run with the same settings
            frames = ((staging / f"{i}.jpg").read_bytes() for i in range(start, stop))
            write_trajectory(out_dir, name, frames, position[start:stop], yaw[start:stop])
            report.written.append(name)
        shutil.rmtree(staging)
        ledger.record(source, settings, written)
    return report
