"""`strnet sim dagger`: the expert takes over from the states a policy drives into, as GNM trajectories."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import yaml
from PIL import Image

from helpers.deploy import save_checkpoint, tiny_policy

from strnet.cli import main
from strnet.sim.dagger import DaggerConfig, policy_drive, takeover_steps
from strnet.sim.expert import NoiseConfig


def test_takeovers_count_back_from_the_last_state_and_keep_their_history():
    assert takeover_steps(20, 8, 3) == [4, 12, 20]
    assert takeover_steps(20, 8, 0) == [4, 12, 20]
    assert takeover_steps(19, 8, 3) == [3, 11, 19]
    assert takeover_steps(3, 8, 3) == [3]
    assert takeover_steps(2, 8, 3) == []


def test_config_refuses_excursions_and_evaluation_scenes(tmp_path):
    with pytest.raises(ValueError, match="excursion_prob 0"):
        DaggerConfig(policy="p", out=str(tmp_path), scenes=1, noise=NoiseConfig(excursion_prob=0.1))
    with pytest.raises(ValueError, match="reserved for evaluation"):
        DaggerConfig(policy="p", out=str(tmp_path), scenes=2, seed_start=999_999)
    with pytest.raises(ValueError, match="families"):
        DaggerConfig(policy="p", out=str(tmp_path), scenes=1, families=("indoor_adapt",))


def test_config_refuses_bad_navigation_options(tmp_path):
    with pytest.raises(ValueError, match="radius"):
        DaggerConfig(policy="p", out=str(tmp_path), scenes=1, radius=-1)
    with pytest.raises(ValueError, match="close_threshold"):
        DaggerConfig(policy="p", out=str(tmp_path), scenes=1, close_threshold=-1.0)


def test_the_drives_use_the_navigation_options_of_the_bench(tmp_path):
    """--radius and --close-threshold reach the policy agent, so that a collection drives as `strnet bench`
    with the same flags does."""
    from strnet.sim.dagger import _agent

    checkpoint = save_checkpoint(tiny_policy("nomad"), tmp_path / "policy")
    config = DaggerConfig(policy=str(checkpoint), out=str(tmp_path), scenes=1, num_samples=2, radius=2, close_threshold=float("inf"))
    navigation = _agent(config).navigation
    assert (navigation.radius, navigation.close_threshold, navigation.num_samples) == (2, float("inf"), 2)
    assert _agent(DaggerConfig(policy=str(checkpoint), out=str(tmp_path), scenes=1)).navigation.close_threshold == 3.0


@pytest.mark.slow
def test_dagger_trajectories_are_the_policy_history_then_the_expert(tmp_path, capsys):
    """Each trajectory's first `context` + 1 poses are the policy's drive around the take-over step, and
    from there on the noise-free expert's drive from that pose (`expert_waypoints`, planned afresh)."""
    from strnet.evaluation.bench_command import build_agent
    from strnet.evaluation.policy_agent import NavigationConfig
    from strnet.evaluation.tasks import build_task, episode_in_scene
    from strnet.sim.env import NavSim, SimConfig
    from strnet.sim.expert import expert_waypoints
    from strnet.sim.geometry import to_robot_frame

    checkpoint = save_checkpoint(tiny_policy("nomad"), tmp_path / "policy")
    out = tmp_path / "data"
    assert main(["sim", "dagger", "--policy", str(checkpoint), "--out", str(out), "--scenes", "2", "--image-size", "32", "32",
                 "--num-samples", "2", "--max-policy-steps", "20", "--takeover-every", "8", "--v-noise", "0", "--w-noise", "0",
                 "--no-progress"]) == 0
    assert "from 2 policy drives" in capsys.readouterr().out
    manifest = yaml.safe_load((out / "strnet_dagger" / "sim_dataset.yaml").read_text())
    assert manifest["policy_drives"] == 2 and manifest["kind"] == "dagger"
    names = (out / "splits" / "strnet_dagger" / "train" / "traj_names.txt").read_text().split()
    assert len(names) == manifest["trajectories"] >= 2
    assert "strnet_dagger" in yaml.safe_load((out / "data_config.yaml").read_text())

    sim = NavSim(SimConfig(image_size=(32, 32)), render=True)
    agent = build_agent(str(checkpoint), None, "cpu", NavigationConfig(num_samples=2))[0]
    context, checked = 3, 0
    for i, env in enumerate(("indoor", "outdoor")):
        seed = 500_000 + i
        episode = episode_in_scene(build_task("basic", env), i, seed, sim.config)
        drive = policy_drive(sim, agent, episode, 20)
        frames, poses = drive.frames, drive.poses
        expected = takeover_steps(len(frames) - 1, 8, context)
        prefix = f"{env}_{seed:06d}_t"
        found = sorted(int(n[len(prefix):]) for n in names if n.startswith(prefix))
        assert found == expected
        for t in found:
            folder = out / "strnet_dagger" / f"{prefix}{t:03d}"
            with open(folder / "traj_data.pkl", "rb") as f:
                data = pickle.load(f)
            position = data["position"]
            np.testing.assert_allclose(position[: context + 1], poses[t - context : t + 1, :2], atol=1e-9)
            np.testing.assert_allclose(data["yaw"][: context + 1], poses[t - context : t + 1, 2], atol=1e-9)
            stored = np.asarray(Image.open(folder / f"{context}.jpg"), dtype=float)
            assert np.abs(stored - frames[t].astype(float)).mean() < 4  # the policy's frame (JPEG-compressed)
            n = min(8, len(position) - context - 1)
            label = expert_waypoints(episode.field, sim.config.robot, poses[t], n)
            pose = np.array([*position[context], data["yaw"][context]])
            np.testing.assert_allclose(to_robot_frame(position[context + 1 : context + 1 + n], pose), label, atol=1e-6)
            checked += 1
    assert checked == manifest["trajectories"]


@pytest.mark.slow
def test_node_pairs_are_the_drive_against_its_map(tmp_path, capsys):
    """--node-pairs writes each policy drive and its map as trajectories of NAME_pairs, with the pairs of
    `node_pairs_of_drive` on the drive's poses, and a data_config entry in the take-overs' frame spacing."""
    from strnet.data.node_pairs import NODE_PAIRS_FILE
    from strnet.evaluation.bench_command import build_agent
    from strnet.evaluation.policy_agent import NavigationConfig
    from strnet.evaluation.tasks import build_task, episode_in_scene
    from strnet.sim.dagger import node_pairs_of_drive
    from strnet.sim.env import NavSim, SimConfig

    checkpoint = save_checkpoint(tiny_policy("nomad"), tmp_path / "policy")
    out = tmp_path / "data"
    assert main(["sim", "dagger", "--policy", str(checkpoint), "--out", str(out), "--scenes", "1", "--image-size", "32", "32",
                 "--num-samples", "2", "--max-policy-steps", "12", "--takeover-every", "100", "--radius", "2",
                 "--node-pairs", "--turn-speed", "0.1", "--no-progress"]) == 0
    assert "node pairs (2 drive and map trajectories)" in capsys.readouterr().out
    manifest = yaml.safe_load((out / "strnet_dagger" / "sim_dataset.yaml").read_text())
    assert manifest["pursuit"]["turn_speed"] == 0.1  # the expert taking over keeps moving while it turns
    data_config = yaml.safe_load((out / "data_config.yaml").read_text())
    assert data_config["strnet_dagger_pairs"] == data_config["strnet_dagger"]
    names = (out / "splits" / "strnet_dagger_pairs" / "train" / "traj_names.txt").read_text().split()
    assert names == ["indoor_500000_drive", "indoor_500000_map"]

    sim = NavSim(SimConfig(image_size=(32, 32)), render=True)
    agent = build_agent(str(checkpoint), None, "cpu", NavigationConfig(num_samples=2, radius=2))[0]
    episode = episode_in_scene(build_task("basic", "indoor"), 0, 500_000, sim.config)
    drive = policy_drive(sim, agent, episode, 12)
    poses = drive.poses
    root = out / "strnet_dagger_pairs"
    with open(root / "indoor_500000_drive" / "traj_data.pkl", "rb") as f:
        np.testing.assert_allclose(pickle.load(f)["position"], poses[:, :2], atol=1e-9)
    with open(root / "indoor_500000_map" / "traj_data.pkl", "rb") as f:
        np.testing.assert_allclose(pickle.load(f)["position"], episode.nodes[:, :2], atol=1e-9)
    node_image = np.asarray(Image.open(root / "indoor_500000_map" / "1.jpg"), dtype=float)
    assert np.abs(node_image - sim.observe(episode.nodes[1]).astype(float)).mean() < 4
    assert len(drive.node_images) == len(episode.nodes)  # the images the agent navigated by, not rendered again
    np.testing.assert_array_equal(drive.node_images[1], sim.observe(episode.nodes[1]))
    with open(root / "indoor_500000_drive" / NODE_PAIRS_FILE, "rb") as f:
        pairs = pickle.load(f)
    expected = node_pairs_of_drive(poses, episode.nodes, radius=2, first=3)
    assert pairs["map"] == "indoor_500000_map"
    for key, value in zip(("frame", "node", "metres"), expected):
        np.testing.assert_allclose(pairs[key], value, atol=1e-9)
    assert manifest["node_pairs"] == {"name": "strnet_dagger_pairs", "trajectories": 2, "pairs": len(expected[0])}
