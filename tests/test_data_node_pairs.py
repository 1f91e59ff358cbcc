"""Node-pair datasets: a policy drive's frames against its map's nodes, labelled by distance."""

import pickle

import numpy as np
import pytest

from strnet.data import DatasetConfig, SamplingConfig, build_datasets
from strnet.data.image import frames_to_tensor, load_frame
from strnet.data.node_pairs import NODE_PAIRS_FILE, NodePairDataset, write_node_pairs
from strnet.data.splits import write_split
from strnet.data.trajectory import frame_path
from strnet.sim.dagger import node_pairs_of_drive
from strnet.sim.datagen import write_sim_trajectory

SPACING = 0.1


def _write(root, metres=None, map_name="s_map"):
    """A drive of 12 frames along x (0.1 m apart), a map of 4 nodes 0.4 m apart, and their pairs."""
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (24, 32, 3), dtype=np.uint8) for _ in range(12)]
    poses = np.array([[0.1 * i, 0.05, 0.0] for i in range(12)])
    nodes = np.array([[0.4 * k, 0.0, 0.0] for k in range(4)])
    data = root / "pairs"
    write_sim_trajectory(data, "s_drive", frames, poses)
    write_sim_trajectory(data, "s_map", [rng.integers(0, 255, (24, 32, 3), dtype=np.uint8) for _ in range(4)], nodes)
    frame, node, dist = node_pairs_of_drive(poses, nodes, radius=1, first=0)
    write_node_pairs(data / "s_drive", map_name, frame, node, dist if metres is None else metres(dist))
    split = write_split(data, root / "splits", train_frac=1.0, seed=0)["train"]
    return data, split, poses, nodes


def _dataset(data, split, tmp_path, **sampling):
    config = DatasetConfig("syn_pairs", str(data), train=str(split), metric_waypoint_spacing=SPACING, node_pairs=True)
    sampling = SamplingConfig(**{"context_size": 2, "len_traj_pred": 4, "image_size": (32, 24), "max_dist_cat": 6,
                                 "cache_dir": str(tmp_path / "cache"), **sampling})
    return build_datasets([config], sampling).datasets[0]


def test_pairs_are_every_node_near_the_nearest_one():
    poses = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.9, 0.1, 0.0]])
    nodes = np.array([[0.0, 0.0], [0.4, 0.0], [0.8, 0.0], [1.2, 0.0]])
    frame, node, metres = node_pairs_of_drive(poses, nodes, radius=1, first=1)
    # frame 1 is nearest node 1 (window 0..2), frame 2 nearest node 2 (window 1..3); frame 0 has no full context
    assert frame.tolist() == [1, 1, 1, 2, 2, 2] and node.tolist() == [0, 1, 2, 1, 2, 3]
    np.testing.assert_allclose(metres[:3], [0.3, 0.1, 0.5])
    np.testing.assert_allclose(metres[3:], np.hypot([0.5, 0.1, 0.3], 0.1))


def test_every_sample_is_its_drive_context_against_its_node(tmp_path):
    data, split, poses, nodes = _write(tmp_path)
    dataset = _dataset(data, split, tmp_path)
    assert isinstance(dataset, NodePairDataset)
    with open(data / "s_drive" / NODE_PAIRS_FILE, "rb") as f:
        pairs = pickle.load(f)
    keep = pairs["frame"] >= 2  # context_size 2: the first two frames have no full context
    assert len(dataset) == keep.sum() > 0
    for i in range(len(dataset)):
        sample = dataset[i]
        t, node = int(sample["current_index"]), int(sample["goal_index"])
        assert sample["trajectory"] == "s_drive" and sample["goal_trajectory"] == "s_map"
        metres = float(np.linalg.norm(poses[t, :2] - nodes[node, :2]))
        assert int(sample["distance"]) == min(round(metres / SPACING), 6)
        assert float(sample["action_mask"]) == 0.0 and not bool(sample["goal_is_negative"])
        context = np.stack([load_frame(frame_path(data / "s_drive", j), (32, 24)) for j in (t - 2, t - 1, t)])
        assert torch_equal(sample["obs_image"], frames_to_tensor(context))
        assert torch_equal(sample["goal_image"], frames_to_tensor(load_frame(frame_path(data / "s_map", node), (32, 24))[None]))


def test_far_nodes_take_the_largest_category(tmp_path):
    data, split, _, _ = _write(tmp_path, metres=lambda d: d + 5.0)
    dataset = _dataset(data, split, tmp_path)
    assert {int(dataset[i]["distance"]) for i in range(len(dataset))} == {6}


def test_bad_pairs_are_named(tmp_path):
    data, split, _, _ = _write(tmp_path / "a", map_name="elsewhere_map")
    with pytest.raises(ValueError, match="elsewhere_map.*not in split"):
        _dataset(data, split, tmp_path)
    data, split, _, _ = _write(tmp_path / "b")
    (data / "s_drive" / NODE_PAIRS_FILE).write_bytes(b"not a pickle")
    with pytest.raises(ValueError, match=f"{NODE_PAIRS_FILE}: cannot read node pairs"):
        _dataset(data, split, tmp_path)
    data, split, _, _ = _write(tmp_path / "c")
    write_node_pairs(data / "s_drive", "s_map", [3], [9], [0.1])
    with pytest.raises(ValueError, match="pair 0 names a frame or node outside"):
        _dataset(data, split, tmp_path)
    with pytest.raises(ValueError, match="node_pairs"):
        DatasetConfig("x", str(data), metric_waypoint_spacing=0.1, node_pairs="yes")


def torch_equal(a, b) -> bool:
    return bool((a == b).all())
