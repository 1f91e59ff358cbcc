"""convert-bag on real ROS 1 and ROS 2 (sqlite3, mcap) bags written with rosbags' writers.

The recording drives forward for 2 s, reverses for 1 s and drives forward for 3 s at a fixed heading;
odometry and images come at 20 Hz. The output must be two trajectories (the reverse cut out), sampled
at 4 Hz, whose poses are exactly odometry poses of the recording and whose frames are the images
recorded at the same time.
"""

import io
import math

import numpy as np
import pytest
from PIL import Image
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from strnet.cli import main
from strnet.data.rosbag import convert_bags
from strnet.data.segments import RateSampler, forward_segments
from strnet.data.trajectory import frame_path, list_trajectories, read_poses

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


def _message_of_frame(rgb, rec):
    """The recording index whose image the decoded output frame shows (green and blue encode it)."""
    colour = np.asarray(rgb, dtype=float).reshape(-1, 3).mean(axis=0)
    return int(np.argmin([np.abs(colour - image[0, 0]).sum() for _, _, image in rec]))


def check_output(out, stem, rec, expected_yaw=HEADING):
    names = [n for n in list_trajectories(out) if n.startswith(stem + "_")]
    assert names == [f"{stem}_0", f"{stem}_1"], names
    positions = np.stack([p for _, p, _ in rec])
    all_k = []
    for name in names:
        poses = read_poses(out / name)
        # Every pose is exactly an odometry pose of the recording ...
        ks = [int(np.argmin(np.linalg.norm(positions - p, axis=1))) for p in poses.position]
        np.testing.assert_allclose(poses.position, positions[ks], atol=1e-12)
        np.testing.assert_allclose(poses.yaw, expected_yaw, atol=1e-12)
        # ... sampled at 4 Hz (0.25 s = 5 messages; the first sample comes at least 0.25 s in) ...
        assert all(b - a == 5 for a, b in zip(ks, ks[1:])), ks
        # ... moving forward only, and each frame is the image recorded with its pose.
        assert (np.diff([arc_length(k * 0.05) for k in ks]) > 0).all()
        for i, k in enumerate(ks):
            with Image.open(frame_path(out / name, i)) as image:
                rgb = np.asarray(image.convert("RGB"))
            assert _message_of_frame(rgb, rec) in (k - 1, k)
            assert rgb[..., 0].mean() > 150 > rgb[..., 2].mean(), "red must stay red (channel order)"
        all_k += ks
    # The reversing second (t in [2, 3) s, messages 40..59) is cut out.
    assert not any(41 <= k <= 59 for k in all_k)
    assert len(all_k) >= 18


@pytest.mark.parametrize(
    "fmt,preset,image_topic,odom_topic,image_kind",
    [
        ("ros1", "scand", "/image_raw/compressed", "/odom", "compressed"),
        ("sqlite3", "locobot", "/usb_cam/image_raw", "/odom", "rgb8"),
        ("mcap", "sacson", "/fisheye_image/compressed", "/odometry", "compressed"),
        ("sqlite3", "go_stanford", "/fisheye_image/compressed", "/odom", "compressed"),
    ],
)
def test_presets_and_formats(tmp_path, fmt, preset, image_topic, odom_topic, image_kind):
    bag = tmp_path / ("rec.bag" if fmt == "ros1" else "rec")
    rec = write_bag(bag, fmt, image_topic, odom_topic, image_kind)
    report = convert_bags([bag], tmp_path / "out", preset=preset, min_frames=3, progress=False)
    assert not report.skipped, report.summary()
    check_output(tmp_path / "out", "rec", rec)


def test_tartan_drive_preset_raw_bgr_images_and_angle_offset(tmp_path):
    # TartanDrive's odometry yaw is a quarter turn behind the vehicle's heading; its preset adds pi/2.
    bag = tmp_path / "tartan.bag"
    rec = write_bag(bag, "ros1", "/multisense/left/image_rect_color", "/odometry/filtered_odom", "bgr8", yaw=HEADING - math.pi / 2)
    report = convert_bags([bag], tmp_path / "out", preset="tartan_drive", min_frames=3, progress=False)
    assert not report.skipped, report.summary()
    check_output(tmp_path / "out", "tartan", rec, expected_yaw=HEADING)
    # Without the offset the motion looks sideways and the backward/forward cut goes wrong.
    convert_bags([bag], tmp_path / "out0", preset="tartan_drive", ang_offset=0.0, min_frames=3, progress=False)
    poses = [read_poses(tmp_path / "out0" / n) for n in list_trajectories(tmp_path / "out0")]
    assert all(np.allclose(p.yaw, HEADING - math.pi / 2) for p in poses)
    assert sum(len(p) for p in poses) != sum(len(read_poses(tmp_path / "out" / n)) for n in list_trajectories(tmp_path / "out"))


def test_explicit_topics_resize_and_ros2_bare_mcap_file(tmp_path):
    bag = tmp_path / "robot"
    rec = write_bag(bag, "mcap", "/cam/compressed", "/wheel_odom")
    mcap_file = next(bag.glob("*.mcap"))
    report = convert_bags([mcap_file], tmp_path / "out", image_topic="/cam/compressed", odom_topic="/wheel_odom", min_frames=3, resize=(16, 12), progress=False)
    assert not report.skipped, report.summary()
    check_output(tmp_path / "out", mcap_file.stem, rec)
    with Image.open(frame_path(tmp_path / "out" / f"{mcap_file.stem}_0", 0)) as image:
        assert image.size == (16, 12)


def test_rerun_is_idempotent_and_resumes(tmp_path, capsys):
    bag = tmp_path / "a.bag"
    write_bag(bag, "ros1", "/image_raw/compressed", "/odom")
    out = tmp_path / "out"
    args = ["data", "convert-bag", str(bag), str(out), "--preset", "scand", "--min-frames", "3", "--no-progress"]
    assert main(args) == 0
    files = sorted(p.relative_to(out) for p in out.rglob("*.jpg"))
    assert main(args) == 0
    assert "0 trajectories written, 1 sources already converted" in capsys.readouterr().out
    # Interrupted after the first trajectory: the ledger entry and the second trajectory are missing.
    import shutil

    shutil.rmtree(out / ".strnet_convert")
    shutil.rmtree(out / "a_1")
    assert main(args) == 0
    assert "1 trajectories written" in capsys.readouterr().out
    assert sorted(p.relative_to(out) for p in out.rglob("*.jpg")) == files
    # Different settings into the same folder are refused rather than mixed.
    assert main(args[:-3] + ["--rate", "2", "--no-progress"]) == 1
    assert "before with other settings" in capsys.readouterr().out


def test_wrong_topic_empty_bag_and_bad_arguments_are_clear(tmp_path, capsys):
    bag = tmp_path / "a.bag"
    write_bag(bag, "ros1", "/image_raw/compressed", "/odom", n=30)
    empty1 = tmp_path / "empty.bag"
    with Writer1(empty1):
        pass
    empty2 = tmp_path / "empty2"
    with Writer2(empty2, version=9) as writer:
        writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=get_typestore(Stores.ROS2_HUMBLE))
    out = tmp_path / "out"
    code = main(["data", "convert-bag", str(bag), str(empty1), str(empty2), str(out), "--image-topic", "/camera/nope",
                 "--odom-topic", "/odom", "--no-progress"])
    captured = capsys.readouterr()
    assert code == 1 and "Traceback" not in captured.err
    assert "no image topic among ['/camera/nope']; topics in the bag: /image_raw/compressed (sensor_msgs/msg/CompressedImage, 30 msgs)" in captured.out
    assert f"{empty1}: the bag holds no messages" in captured.out
    assert f"{empty2}: the bag holds no messages" in captured.out
    assert "0 trajectories written, 0 sources already converted, 3 sources skipped" in captured.out
    # Odometry given as the image topic: the type is named.
    main(["data", "convert-bag", str(bag), str(tmp_path / "o2"), "--image-topic", "/odom", "--odom-topic", "/odom", "--no-progress"])
    assert "has type nav_msgs/msg/Odometry; expected sensor_msgs/msg/CompressedImage or sensor_msgs/msg/Image" in capsys.readouterr().out
    assert main(["data", "convert-bag", str(bag), str(out), "--image-topic", "/x"]) == 2
    assert "needs --preset NAME, or both --image-topic and --odom-topic" in capsys.readouterr().err
    assert main(["data", "convert-bag", str(tmp_path / "nope.bag"), str(out), "--preset", "scand"]) == 2
    assert "no such bag file or folder" in capsys.readouterr().err


def test_bag_without_odometry_is_skipped_with_the_topics_it_holds(tmp_path, capsys):
    # The converter needs positions; only the deployment replay reads such a bag (images alone).
    bag = tmp_path / "cam.bag"
    write_bag(bag, "ros1", "/image_raw/compressed", None, n=30)
    assert main(["data", "convert-bag", str(bag), str(tmp_path / "out"), "--preset", "scand", "--no-progress"]) == 1
    out = capsys.readouterr().out
    assert (f"{bag}: no odometry topic among ['/odom', '/jackal_velocity_controller/odom']; topics in the bag: "
            "/image_raw/compressed (sensor_msgs/msg/CompressedImage, 30 msgs)") in out
    assert list_trajectories(tmp_path / "out") == []


def test_topic_candidates_and_preset_yaw_offset(monkeypatch):
    from strnet.data import rosbag
    from strnet.data.conversion import SourceSkipped
    from strnet.registry import Registry

    tartan = ("/multisense/left/image_rect_color", "/odometry/filtered_odom")
    assert rosbag.topic_candidates("tartan_drive") == ((tartan[0],), (tartan[1],), math.pi / 2)
    assert rosbag.topic_candidates("tartan_drive", odom_topic="/odom") == ((tartan[0],), ("/odom",), math.pi / 2)
    images, odoms, offset = rosbag.topic_candidates(None, image_topic="/cam")
    assert images == ("/cam",) and offset is None  # every preset's odometry topics, each once
    assert sorted(odoms) == ["/jackal_velocity_controller/odom", "/odom", "/odometry", "/odometry/filtered_odom"]
    assert rosbag.preset_ang_offset(*tartan) == math.pi / 2
    assert rosbag.preset_ang_offset("/image_raw/compressed", "/odom") == 0.0
    assert rosbag.preset_ang_offset(tartan[0], "/odom") == 0.0  # no preset lists both: no offset
    presets = Registry("bag preset")
    presets.register("a")(rosbag.BagPreset(("/cam",), ("/odom",), ang_offset=0.5))
    presets.register("b")(rosbag.BagPreset(("/cam",), ("/odom",)))
    monkeypatch.setattr(rosbag, "BAG_PRESETS", presets)
    with pytest.raises(SourceSkipped, match="belong to presets with different yaw offsets \\{'a': 0.5, 'b': 0.0\\}; name the preset"):
        rosbag.preset_ang_offset("/cam", "/odom", "x.bag")


def test_rate_sampler_and_forward_segments_hand_cases():
    sampler = RateSampler(4.0, start_ns=0)
    assert sampler.image(100_000_000, "i0") is None  # no odometry yet
    assert sampler.odom(200_000_000, "o0") is None  # < 0.25 s since the start
    assert sampler.odom(250_000_000, "o1") == (250_000_000, "i0", "o1")
    assert sampler.image(400_000_000, "i1") is None
    assert sampler.image(500_000_000, "i2") == (500_000_000, "i2", "o1")
    images_only = RateSampler(4.0, start_ns=0, needs_odom=False)
    assert images_only.image(200_000_000, "i0") is None  # < 0.25 s since the start
    assert images_only.image(300_000_000, "i1") == (300_000_000, "i1", None)
    assert images_only.image(500_000_000, "i2") is None  # 0.2 s after the last sample
    assert images_only.image(550_000_000, "i3") == (550_000_000, "i3", None)
    position = np.array([[0, 0], [1, 0], [2, 0], [1.5, 0], [1.0, 0], [2, 0], [3, 0], [3, 0], [4, 0]], dtype=float)
    yaw = np.zeros(len(position))
    # Steps: + + - - + + 0 +  -> runs [0,3) [3,4) [4,7) [7,9); standing still also cuts (reference rule).
    assert forward_segments(position, yaw, min_frames=1) == [(0, 3), (3, 4), (4, 7), (7, 9)]
    assert forward_segments(position, yaw, min_frames=3) == [(0, 3), (4, 7)]
