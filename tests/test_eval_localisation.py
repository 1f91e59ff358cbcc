"""Topological-map localisation measures: hand-worked cases, a fake policy whose distance is known, and
real tiny STRNet / NoMaD / ViNT policies on a tiny dataset through `strnet eval`."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from torch import nn

from helpers.training import run_cli, tiny_config, write_tiny_dataset

import strnet
from strnet.evaluation.localisation import (
    MapLocalisation,
    default_every,
    localisation_metrics,
    nearest_node,
    node_frames,
    predict_map_distances,
    spearman,
    true_closest,
    window,
)

NAN = math.nan


def test_map_helpers():
    assert node_frames(11, 5).tolist() == [0, 5, 10]
    assert node_frames(10, 5).tolist() == [0, 5]
    assert true_closest(1, np.array([0, 2, 4])).tolist() == [0, 1]  # half-way: both
    assert true_closest(4, np.array([0, 2, 4])).tolist() == [2]
    assert window(1, 10, 4) == (0, 5) and window(8, 10, 4) == (4, 9) and window(3, 10, None) == (0, 9)
    # The benchmark's 0.4 m node spacing at the simulator's ~0.105 m per frame; RECON's 0.25 m; 1 m maps.
    assert default_every(0.1047) == 4 and default_every(0.25) == 2 and default_every(2.0) == 1
    assert default_every(0.1047, node_spacing=1.0) == 10


def test_spearman_hand_worked():
    assert spearman(np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0, 30.0])) == pytest.approx(1.0)
    assert spearman(np.array([3.0, 2.0, 1.0]), np.array([1.0, 5.0, 9.0])) == pytest.approx(-1.0)
    # Ties take their average rank: ranks (0.5, 2.5, 0.5, 2.5) against (1.5, 0, 3, 1.5).
    assert spearman(np.array([1.0, 2.0, 1.0, 2.0]), np.array([1.0, 0.0, 2.0, 1.0])) == pytest.approx(-1 / math.sqrt(2))
    assert math.isnan(spearman(np.array([4.0, 4.0, 4.0]), np.array([1.0, 2.0, 3.0])))
    assert math.isnan(spearman(np.array([1.0]), np.array([1.0])))


def test_localisation_metrics_hand_worked():
    # Nodes at frames 0, 2, 4; frames 1..4; NaN: not a candidate.
    # t=1: closest {0, 1} (half-way), pick 1: right.      t=2: closest {1}, pick 0: wrong, within 1.
    # t=3: closest {1, 2}, candidates {1, 2}, pick 2: right. t=4: closest {2}, pick 0: wrong, 2 nodes off.
    predicted = np.array([[5, 1, 3], [0, 2, 1], [NAN, 4, 2], [1, 3, 7]], dtype=float)
    m = MapLocalisation(predicted=predicted, frames=np.array([1, 2, 3, 4]), nodes=np.array([0, 2, 4]))
    metrics = localisation_metrics([m], waypoint_spacing=1, max_distance=2)
    assert metrics["loc_top1"] == 0.5
    assert metrics["loc_within1"] == 0.75
    assert metrics["loc_top1_chance"] == pytest.approx((2 / 3 + 1 / 3 + 1 + 1 / 3) / 4)
    # Pairs ahead within 0..2 categories (true, predicted): t=1 node 1 (1, 1); t=2 node 1 (0, 2) and
    # node 2 (2, 1); t=3 node 2 (1, 2); t=4 node 2 (0, 7). Nodes behind and node 2 from t=1 (3 > 2) are
    # left out. Average ranks: predicted (0.5, 2.5, 0.5, 2.5, 4), true (2.5, 0.5, 4, 2.5, 0.5), both of
    # mean 2 and squared deviations summing to 9; the centred products sum to -7.25.
    assert metrics["loc_pairs"] == 5 and metrics["loc_frames"] == 4
    assert metrics["loc_spearman"] == pytest.approx(-7.25 / 9)
    spreads = [np.std([5, 1, 3]), np.std([0, 2, 1]), np.std([4, 2]), np.std([1, 3, 7])]
    assert metrics["loc_distance_spread"] == pytest.approx(np.mean(spreads))
    # Distances are in categories of waypoint_spacing frames: with ws 2, node 2 from t=1 is 1.5 ahead.
    assert localisation_metrics([m], waypoint_spacing=2, max_distance=2)["loc_pairs"] == 6


def test_localisation_metrics_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        MapLocalisation(predicted=np.zeros((2, 2)), frames=np.array([1, 2]), nodes=np.array([0, 2, 4]))
    far = MapLocalisation(predicted=np.array([[NAN, NAN, 1.0]]), frames=np.array([0]), nodes=np.array([0, 2, 4]))
    with pytest.raises(ValueError, match="true closest"):
        localisation_metrics([far])


def test_nearest_node_searches_the_window():
    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.1, 0.2]])
    assert nearest_node(np.array([1.2, 0.1]), nodes, previous=0, radius=4) == 1
    # Node 4 lies next to node 0 but is outside the window around node 1 (a route passing near itself).
    assert nearest_node(np.array([0.1, 0.1]), nodes, previous=1, radius=2) == 0
    assert nearest_node(np.array([0.1, 0.1]), nodes, previous=2, radius=2) == 4


class _IndexPolicy(nn.Module):
    """Images hold their frame index in every pixel; the distance is |goal frame - current frame| + 0.5.

    `fuse` checks that the context tokens are frames t - c*ws .. t, oldest first, and that the
    current frame given to the goal trunk is t; `encode_observations` counts the frames it sees.
    """

    def __init__(self, context_size: int, waypoint_spacing: int):
        super().__init__()
        self.config = type("Config", (), {"context_size": context_size, "goal_frames": 1})()
        self.ws = waypoint_spacing
        self.anchor = nn.Parameter(torch.zeros(()))
        self.encoded = 0

    def encode_observations(self, frames):
        self.encoded += frames.shape[0]
        return frames[:, 0, 0, :1]  # (N, 1)

    def encode_goals(self, current_frame, goal_img):
        return torch.stack([current_frame[:, 0, 0, 0], goal_img[:, 0, 0, 0]], dim=1)  # (B, 2)

    def fuse(self, obs_tokens, goal_tokens, goal_mask=None):
        current = obs_tokens[:, -1, 0]
        expected = current[:, None] + self.ws * torch.arange(-self.config.context_size, 1.0)
        assert torch.equal(obs_tokens[..., 0], expected) and torch.equal(goal_tokens[:, 0], current)
        assert goal_mask is not None and not goal_mask.bool().any()
        return (goal_tokens[:, 1] - current)[:, None]

    def predict_distance(self, cond):
        return cond.abs() + 0.5


def _index_frames(indices):
    return torch.as_tensor(np.asarray(indices), dtype=torch.float32)[:, None, None, None].expand(-1, 3, 2, 2)


@pytest.mark.parametrize("radius,ws", [(None, 1), (1, 1), (2, 2)])
def test_a_known_distance_head_localises_perfectly(radius, ws):
    policy = _IndexPolicy(context_size=2, waypoint_spacing=ws)
    m = predict_map_distances(policy, _index_frames, num_frames=23, every=5, radius=radius, waypoint_spacing=ws, batch_size=7)
    assert policy.encoded == 23  # every frame through the observation trunk once
    assert m.frames.tolist() == list(range(2 * ws, 23)) and m.nodes.tolist() == [0, 5, 10, 15, 20]
    for row, t in zip(m.predicted, m.frames):
        for k, node in enumerate(m.nodes):
            lo, hi = window(int(true_closest(int(t), m.nodes)[0]), len(m.nodes), radius)
            assert (math.isnan(row[k]) and not lo <= k <= hi) or row[k] == abs(node - t) + 0.5
    metrics = localisation_metrics([m], waypoint_spacing=ws, max_distance=20)
    assert metrics["loc_top1"] == 1.0 and metrics["loc_within1"] == 1.0
    assert metrics["loc_spearman"] == pytest.approx(1.0)


def test_a_constant_distance_head_is_at_chance():
    policy = _IndexPolicy(context_size=1, waypoint_spacing=1)
    policy.predict_distance = lambda cond: torch.full_like(cond, 10.0)
    m = predict_map_distances(policy, _index_frames, num_frames=40, every=4, radius=4)
    metrics = localisation_metrics([m])
    assert metrics["loc_distance_spread"] == 0.0 and math.isnan(metrics["loc_spearman"])
    assert metrics["loc_top1"] < 0.3


@pytest.fixture(scope="module")
def tiny_split(tmp_path_factory):
    from strnet.data.config import DatasetConfig, SamplingConfig
    from strnet.data.dataset import GNMDataset

    root = tmp_path_factory.mktemp("loc")
    data = write_tiny_dataset(root, num_trajectories=4, length=14, train_frac=0.5)
    sampling = SamplingConfig(context_size=1, image_size=(32, 32), max_dist_cat=10, max_action_distance=10)
    dataset = DatasetConfig(name="recon", data_folder=data["data_folder"], test=data["test"])
    return root, data, GNMDataset(dataset, sampling, "test")


@pytest.mark.parametrize("arch, goal_frames", [("strnet", 1), ("nomad", 1), ("vint", 1), ("strnet", 2)])
def test_real_policies_match_their_unfactorised_distance(tiny_split, arch, goal_frames):
    """The factorised pairs give what the policy's own `encode` + distance head give (float tolerance),
    also when the goal trunk reads the previous frame too."""
    from strnet.data.image import frames_to_tensor
    from strnet.evaluation.localisation import evaluate_localisation

    _, _, split = tiny_split
    torch.manual_seed(0)
    policy = strnet.build_policy(arch, image_size=[32, 32], context_size=1, goal_frames=goal_frames).eval()

    def load(indices):
        return frames_to_tensor(split.frames.get(0, list(indices))).reshape(len(indices), 3, 32, 32)

    length = split.index.table.length(0)
    m = predict_map_distances(policy, load, length, every=4, radius=None, batch_size=5)
    t, k = 5, 2
    obs = load([t - 1, t]).reshape(1, 6, 32, 32)
    with torch.no_grad():
        direct = policy.predict_distance(policy.encode(obs, load([int(m.nodes[k])]))).item()
    assert m.predicted[list(m.frames).index(t), k] == pytest.approx(direct, rel=1e-4, abs=1e-4)
    metrics = evaluate_localisation(policy, split, every=4)
    assert 0.0 <= metrics["loc_top1"] <= metrics["loc_within1"] <= 1.0
    assert metrics["loc_frames"] == sum(split.index.table.length(i) - 1 for i in range(len(split.index.table)))
    assert (metrics["loc_every"], metrics["loc_radius"]) == (4.0, 4.0)
    assert not policy.training


@pytest.mark.slow
def test_eval_cli_reports_localisation(tiny_split):
    from strnet.training.config import RunConfig
    from strnet.training.trainer import train

    root, data, _ = tiny_split
    run = train(RunConfig.from_mapping(tiny_config("strnet", data, max_steps=1)), run_dir=root / "run")
    out = root / "eval.json"
    result = run_cli(["eval", str(run), "--out", str(out), "--max-batches", "1", "--topomap-every", "3",
                      "--localisation-radius", "all"])
    metrics = json.loads(out.read_text())["results"]["recon"]
    for key in ("loc_top1", "loc_within1", "loc_top1_chance", "loc_spearman", "loc_distance_spread", "loc_frames", "loc_pairs"):
        assert key in metrics, key
    assert (metrics["loc_every"], metrics["loc_radius"]) == (3.0, -1.0)
    assert "loc_top1" in result.stdout and "noise_loss_goal" in result.stdout
    skipped = root / "eval_no_loc.json"
    run_cli(["eval", str(run), "--out", str(skipped), "--max-batches", "1", "--no-localisation"])
    assert "loc_top1" not in json.loads(skipped.read_text())["results"]["recon"]
