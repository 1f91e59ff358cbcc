"""convert-bag on real ROS 1 and ROS 2 (sqlite3, mcap) bags written with rosbags' writers.

The recording drives forward for 2 s, reverses for 1 s and drives forward for 3 s at a fixed heading;
odometry and images come at 20 Hz. The output must be two trajectories (the reverse cut out), sampled
at 4 Hz, whose poses are exactly odometry poses of the recording and whose frames are the images
recorded at the same time.
"""

import math

import numpy as np
import pytest
from PIL import Image
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from strnet.cli import main
from strnet.data.rosbag import convert_bags
from strnet.data.segments import RateSampler, forward_segments
from strnet.data.trajectory import frame_path, list_trajectories, read_poses

from helpers.rosbag import HEADING, arc_length, message_of_frame, write_bag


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
            assert message_of_frame(rgb, rec) in (k - 1, k)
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
