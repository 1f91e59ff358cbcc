"""Topomap: node spacing, building from frames / GNM trajectories, save -> load, the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from strnet.deploy.topomap import Topomap, select_nodes
from test_deploy_support import frames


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
    from test_data_rosbag import HEADING, write_bag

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
