"""Writers of real ROS 1 / ROS 2 bags for the tests (rosbags' writers): a recording that drives
forward for 2 s, reverses for 1 s and drives forward for 3 s at a fixed heading, odometry and images
at 20 Hz, each image identifying its message by colour."""

import io
import math

import numpy as np
from PIL import Image
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

HEADING = 0.3
PERIOD_NS = 50_000_000  # 20 Hz
START_NS = 1_700_000_000_000_000_000


def arc_length(t):
    """Forward 0.5 m/s for 2 s, back 0.5 m/s for 1 s, forward 0.5 m/s for 3 s."""
    if t < 2.0:
        return 0.5 * t
    if t < 3.0:
        return 1.0 - 0.5 * (t - 2.0)
    return 0.5 + 0.5 * (t - 3.0)


def recording(n=120, period_ns=PERIOD_NS):
    """Per message k: time (ns), position (2,), the RGB image (24, 32, 3) identifying k."""
    out = []
    for k in range(n):
        t = k * period_ns / 1e9
        s = arc_length(t)
        # A slow sideways drift (perpendicular to the heading, so not forward or backward motion)
        # makes every pose unique although the robot drives back over its own path.
        drift = 0.01 * t * np.array([-math.sin(HEADING), math.cos(HEADING)])
        image = np.zeros((24, 32, 3), dtype=np.uint8)
        image[..., 0] = 200  # red-dominant, to catch swapped channels
        image[..., 1] = (k % 16) * 16 + 8  # green and blue encode k in steps JPEG cannot blur together
        image[..., 2] = (k // 16) * 16 + 8
        out.append((START_NS + k * period_ns, np.array([s * math.cos(HEADING), s * math.sin(HEADING)]) + drift, image))
    return out


def _messages(typestore, k, t_ns, position, image, image_kind, yaw):
    types = typestore.types
    stamp = types["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
    header_type = types["std_msgs/msg/Header"]
    if "seq" in header_type.__dataclass_fields__:
        header = header_type(seq=k, stamp=stamp, frame_id="base")
    else:
        header = header_type(stamp=stamp, frame_id="base")
    if image_kind == "compressed":
        buffer = io.BytesIO()
        Image.fromarray(image).save(buffer, format="JPEG", quality=95)
        image_msg = types["sensor_msgs/msg/CompressedImage"](header=header, format="jpeg", data=np.frombuffer(buffer.getvalue(), np.uint8))
    else:
        pixels = image[..., ::-1] if image_kind == "bgr8" else image
        image_msg = types["sensor_msgs/msg/Image"](
            header=header, height=24, width=32, encoding=image_kind, is_bigendian=0, step=32 * 3,
            data=np.ascontiguousarray(pixels).reshape(-1),
        )
    vector = types["geometry_msgs/msg/Vector3"]
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(position[0]), y=float(position[1]), z=0.0),
        orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
    )
    odom = types["nav_msgs/msg/Odometry"](
        header=header,
        child_frame_id="base_link",
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](
            twist=types["geometry_msgs/msg/Twist"](linear=vector(x=0.0, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36),
        ),
    )
    image_type = "sensor_msgs/msg/CompressedImage" if image_kind == "compressed" else "sensor_msgs/msg/Image"
    return image_msg, image_type, odom


def write_bag(path, fmt, image_topic, odom_topic, image_kind="compressed", n=120, yaw=HEADING, period_ns=PERIOD_NS):
    """Write the recording (odometry at t, its image 1 ms later; no odometry when odom_topic is None).

    fmt is 'ros1', 'sqlite3' or 'mcap'. Returns the recording.
    """
    rec = recording(n, period_ns)
    if fmt == "ros1":
        typestore = get_typestore(Stores.ROS1_NOETIC)
        writer, serialize = Writer1(path), typestore.serialize_ros1
    else:
        typestore = get_typestore(Stores.ROS2_HUMBLE)
        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        writer, serialize = Writer2(path, version=9, storage_plugin=plugin), typestore.serialize_cdr
    with writer:
        image_type = "sensor_msgs/msg/CompressedImage" if image_kind == "compressed" else "sensor_msgs/msg/Image"
        image_conn = writer.add_connection(image_topic, image_type, typestore=typestore)
        odom_conn = writer.add_connection(odom_topic, "nav_msgs/msg/Odometry", typestore=typestore) if odom_topic else None
        for k, (t_ns, position, image) in enumerate(rec):
            image_msg, image_type, odom = _messages(typestore, k, t_ns, position, image, image_kind, yaw)
            if odom_conn is not None:
                writer.write(odom_conn, t_ns, serialize(odom, "nav_msgs/msg/Odometry"))
            writer.write(image_conn, t_ns + 1_000_000, serialize(image_msg, image_type))
    return rec


def message_of_frame(rgb, rec):
    """The recording index whose image the decoded output frame shows (green and blue encode it)."""
    colour = np.asarray(rgb, dtype=float).reshape(-1, 3).mean(axis=0)
    return int(np.argmin([np.abs(colour - image[0, 0]).sum() for _, _, image in rec]))
