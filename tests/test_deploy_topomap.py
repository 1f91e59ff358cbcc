"""Topomap: node spacing, building from frames / GNM trajectories, save -> load, the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from strnet.deploy.topomap import Topomap, select_nodes
from helpers.deploy import frames


def test_select_nodes_by_frames_time_and_distance():
    assert select_nodes(7, every_n=3) == [0, 3, 6]
    assert select_nodes(8, every_n=3) == [0, 3, 6, 7]  # the last frame (the goal) is always a node
    assert select_nodes(9, timestamps=np.arange(9) * 0.25, every_s=1.0) == [0, 4, 8]
    positions = np.array([[0, 0], [0.4, 0], [0.8, 0], [1.2, 0], [1.2, 0.5], [1.2, 1.0]])
    assert select_nodes(6, positions=positions, every_m=1.0) == [0, 3, 5]
    with pytest.raises(ValueError, match="exactly one"):
        select_nodes(5, every_n=1, every_s=1.0)
    with pytest.raises(ValueError, match="needs positions"):
        select_nodes(5, every_m=1.0)


def test_from_frames_save_load_round_trip(tmp_path):
    route = frames(6, seed=3)
    poses = np.stack([np.arange(6) * 0.5, np.zeros(6), np.linspace(0, 1, 6)], axis=1)
    topomap = Topomap.from_frames(route, poses=poses, every_m=1.0, source="sim:test")
    assert topomap.spacing["frames"] == [0, 2, 4, 5] and len(topomap) == 4
    topomap.save(tmp_path / "map")
    loaded = Topomap.load(tmp_path / "map")
    assert len(loaded) == 4 and loaded.source == "sim:test"
    for a, b in zip(topomap.images, loaded.images):
        np.testing.assert_array_equal(a, b)  # PNG is lossless
    np.testing.assert_allclose(loaded.poses, poses[[0, 2, 4, 5]], atol=1e-6)
    with pytest.raises(FileExistsError):
        topomap.save(tmp_path / "map")


def test_reference_folder_without_metadata(tmp_path):
    from PIL import Image

    for i, image in enumerate(frames(3)):
        Image.fromarray(image).save(tmp_path / f"{i}.png")
    loaded = Topomap.load(tmp_path)
    assert len(loaded) == 3 and loaded.poses is None
    (tmp_path / "1.png").unlink()
    with pytest.raises(ValueError, match="missing"):
        Topomap.load(tmp_path)


def test_from_gnm_trajectory_and_cli(tmp_path):
    from strnet.cli import main
    from strnet.data.trajectory import encode_jpeg, write_trajectory

    route = frames(8, seed=4)
    position = np.stack([np.arange(8) * 0.3, np.zeros(8)], axis=1)
    folder = write_trajectory(tmp_path, "run0", [encode_jpeg(f) for f in route], position, np.zeros(8))
    topomap = Topomap.from_trajectory(folder, every_s=0.5, frame_rate=4.0)
    assert topomap.spacing["frames"] == [0, 2, 4, 6, 7]
    np.testing.assert_allclose(topomap.poses[:, 0], [0.0, 0.6, 1.2, 1.8, 2.1])
    assert main(["topomap", "create", str(tmp_path / "cli_map"), "--trajectory", str(folder), "--every-m", "0.9"]) == 0
    assert len(Topomap.load(tmp_path / "cli_map")) == 4  # frames 0, 3, 6, 7
    assert main(["topomap", "create", str(tmp_path / "bad"), "--trajectory", str(tmp_path / "nope")]) == 2


def test_from_ros2_bag_default_spacing(tmp_path):
    pytest.importorskip("rosbags")
    from helpers.rosbag import HEADING, write_bag

    bag = tmp_path / "run"
    rec = write_bag(bag, "sqlite3", "/usb_cam/image_raw", "/odom", image_kind="rgb8", n=40)
    # Sampled at 4 Hz: messages 5, 10, ..., 35 (7 frames, 0.25 s apart); by default one node a second.
    topomap = Topomap.from_bag(bag)
    assert topomap.spacing == {"every_s": 1.0, "frames": [0, 4, 6]} and topomap.source == f"bag:{bag}"
    np.testing.assert_allclose(topomap.timestamps, [0.0, 1.0, 1.5])
    np.testing.assert_allclose(topomap.poses[:, :2], [rec[k][1] for k in (5, 25, 35)], atol=1e-12)
    np.testing.assert_allclose(topomap.poses[:, 2], HEADING, atol=1e-12)
    assert topomap.images[0].shape == (24, 32, 3)
    assert Topomap.from_bag(bag, every_n=3).spacing["frames"] == [0, 3, 6]
    with pytest.raises(ValueError, match="no odometry topic among \\['/wheel_odom'\\]; topics in the bag: /odom"):
        Topomap.from_bag(bag, odom_topic="/wheel_odom")


def test_from_bag_uses_the_real_sample_times(tmp_path):
    pytest.importorskip("rosbags")
    from helpers.rosbag import write_bag

    # Odometry at 7 Hz sampled at 4 Hz: a sample is due 0.25 s after the last one, so every second
    # message (0.2857 s apart) is taken: messages 2, 4, ..., 38. Timestamps 0.25 s apart would put the
    # 1.1 s nodes at frames 0, 5, 10, 15; the real times put them at 0, 4, 8, 12, 16.
    period_ns = 10**9 // 7
    bag = tmp_path / "run.bag"
    rec = write_bag(bag, "ros1", "/image_raw/compressed", "/odom", n=40, period_ns=period_ns)
    topomap = Topomap.from_bag(bag, every_s=1.1)
    messages = [2, 10, 18, 26, 34, 38]  # frames 0, 4, 8, 12, 16 and the last, 18
    assert topomap.spacing == {"every_s": 1.1, "frames": [0, 4, 8, 12, 16, 18]}
    np.testing.assert_allclose(topomap.timestamps, [(k - 2) * period_ns / 1e9 for k in messages], atol=1e-9)
    np.testing.assert_allclose(topomap.poses[:, :2], [rec[k][1] for k in messages], atol=1e-12)


def test_from_bag_without_odometry(tmp_path, capsys):
    pytest.importorskip("rosbags")
    import yaml

    from strnet.cli import main
    from helpers.rosbag import message_of_frame, write_bag

    # Images alone at 20 Hz (1 ms after the odometry times of the other tests): sampled at 4 Hz from
    # their own timestamps, messages 5, 10, ..., 35; one node a second by default.
    bag = tmp_path / "cam"
    rec = write_bag(bag, "mcap", "/fisheye_image/compressed", None, n=40)
    topomap = Topomap.from_bag(bag)
    assert topomap.poses is None and topomap.spacing == {"every_s": 1.0, "frames": [0, 4, 6]}
    np.testing.assert_allclose(topomap.timestamps, [0.0, 1.0, 1.5])
    assert [message_of_frame(image, rec) for image in topomap.images] == [5, 25, 35]
    assert topomap.provenance == {
        "image_topic": "/fisheye_image/compressed", "odom_topic": None, "ang_offset": 0.0, "rate": 4.0,
        "poses": "unknown: the bag has no odometry",
    }
    topomap.save(tmp_path / "map")
    meta = yaml.safe_load((tmp_path / "map" / "topomap.yaml").read_text())
    assert meta["poses"] is None and meta["provenance"]["poses"] == "unknown: the bag has no odometry"
    assert Topomap.load(tmp_path / "map").provenance == topomap.provenance
    # Distance spacing needs positions: a clear error naming the missing odometry, also on the CLI.
    with pytest.raises(ValueError, match="every_m \\(--every-m\\) spacing needs positions, but the bag has no odometry"):
        Topomap.from_bag(bag, every_m=0.5)
    assert main(["topomap", "create", str(tmp_path / "m2"), "--bag", str(bag), "--every-m", "0.5"]) == 2
    err = capsys.readouterr().err
    assert "the bag has no odometry (no nav_msgs/Odometry messages" in err and "Traceback" not in err
    assert main(["topomap", "create", str(tmp_path / "m3"), "--bag", str(bag), "--every-n", "3"]) == 0
    assert yaml.safe_load((tmp_path / "m3" / "topomap.yaml").read_text())["spacing"]["frames"] == [0, 3, 6]
    # An odometry topic asked for by name must be there.
    with pytest.raises(ValueError, match="no odometry topic among \\['/odom'\\]; topics in the bag: /fisheye_image/compressed"):
        Topomap.from_bag(bag, odom_topic="/odom")


def test_from_bag_applies_the_preset_yaw_offset(tmp_path):
    pytest.importorskip("rosbags")
    import math

    import yaml

    from strnet.cli import main
    from helpers.rosbag import HEADING, write_bag

    # TartanDrive's odometry yaw is a quarter turn behind the heading; its preset adds pi/2, found from
    # its topics, from explicit topics that are its topics, or from --preset.
    bag = tmp_path / "tartan.bag"
    topics = ("/multisense/left/image_rect_color", "/odometry/filtered_odom")
    write_bag(bag, "ros1", *topics, image_kind="bgr8", n=40, yaw=HEADING - math.pi / 2)
    for topomap in (Topomap.from_bag(bag), Topomap.from_bag(bag, *topics), Topomap.from_bag(bag, preset="tartan_drive")):
        np.testing.assert_allclose(topomap.poses[:, 2], HEADING, atol=1e-12)
        assert topomap.provenance["ang_offset"] == pytest.approx(math.pi / 2)
    assert main(["topomap", "create", str(tmp_path / "map"), "--bag", str(bag), "--preset", "tartan_drive", "--every-n", "2"]) == 0
    np.testing.assert_allclose(np.asarray(yaml.safe_load((tmp_path / "map" / "topomap.yaml").read_text())["poses"])[:, 2], HEADING, atol=1e-6)
    with pytest.raises(ValueError, match="no image topic among \\['/image_raw/compressed', '/camera/rgb/image_raw/compressed'\\]"):
        Topomap.from_bag(bag, preset="scand")


def test_simulator_topomap_loads_in_navigate_and_serve(tmp_path):
    """`strnet sim topomap` writes the one topomap format: it loads as a Topomap, drives a Navigator and
    is served by `strnet serve`; maps of the older sim layout (nodes as a list of poses) load too."""
    import json

    import yaml

    from strnet.deploy.backend import TorchBackend
    from strnet.deploy.navigator import Navigator, NavigatorConfig
    from strnet.deploy.navdp_server import PolicyServer
    from strnet.sim.topomap import read_topomap, write_topomap
    from helpers.deploy import tiny_policy

    route = frames(3, seed=7)
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.3], [2.0, 1.0, np.float32(0.6)]])
    meta = {"task": "basic", "env": "outdoor", "episode": 0, "seed": np.int64(1_000_123), "goal": [2.0, 1.0, 0.6]}
    folder = write_topomap(tmp_path / "basic_outdoor_000", route, poses, meta)
    topomap = Topomap.load(folder)
    assert len(topomap) == 3 and topomap.provenance["seed"] == 1_000_123
    np.testing.assert_allclose(topomap.poses, poses, atol=1e-6)
    for a, b in zip(route, topomap.images):
        np.testing.assert_array_equal(a, b)
    images, read_poses, read_meta = read_topomap(folder)
    assert len(images) == 3 and read_meta["goal"] == [2.0, 1.0, 0.6]
    np.testing.assert_allclose(read_poses[-1], read_meta["goal"], atol=1e-6)

    backend = TorchBackend(tiny_policy("nomad"))
    navigator = Navigator(backend, NavigatorConfig(num_samples=2, pad_context=True))
    navigator.reset(topomap)
    decision = navigator.step(frames(1, seed=8)[0])
    assert decision.task == "topomap" and decision.window == (0, 2)
    server = PolicyServer(backend, topomaps={folder.name: Topomap.load(folder)})
    server.handle("POST", "/navigator_reset", {}, b'{"batch_size": 1}')
    status, reply = server.handle("POST", "/topomap_reset", {}, json.dumps({"env_id": 0, "topomap": folder.name}).encode())
    assert status == 200 and reply["nodes"] == 3

    legacy = tmp_path / "legacy"
    legacy.mkdir()
    for i, image in enumerate(route):
        from PIL import Image

        Image.fromarray(image).save(legacy / f"{i}.jpg", quality=95)
    nodes = [{"index": i, "x": float(p[0]), "y": float(p[1]), "yaw": float(p[2])} for i, p in enumerate(poses)]
    (legacy / "topomap.yaml").write_text(yaml.safe_dump({"task": "basic", "goal": [2.0, 1.0, 0.6], "nodes": nodes}))
    old = Topomap.load(legacy)
    assert len(old) == 3 and old.provenance["task"] == "basic"
    np.testing.assert_allclose(old.poses, poses, atol=1e-6)
    (legacy / "topomap.yaml").write_text("nodes: [{x: 1}]\n")
    with pytest.raises(ValueError, match="'nodes' must be a node count"):
        Topomap.load(legacy)
