"""`strnet sim generate` writes a valid GNM dataset; `strnet sim topomap` writes evaluation maps."""

import pickle

import numpy as np
import pytest
import yaml
from PIL import Image

from strnet.cli import main
from strnet.sim.datagen import GenerateConfig, excursion_free_segments, split_by_scene
from strnet.sim.expert import NoiseConfig
from strnet.sim.robot import SIMULATED_ROBOT
from strnet.sim.topomap import read_topomap


def test_generate_writes_gnm_dataset(tmp_path):
    out = tmp_path / "data"
    rc = main(["sim", "generate", "--out", str(out), "--scenes", "2", "--trajs-per-scene", "2", "--name", "simtest",
               "--min-length", "3", "--max-length", "6", "--image-size", "64", "48", "--excursion-prob", "0.05", "--no-progress"])
    assert rc == 0
    train = (out / "splits" / "simtest" / "train" / "traj_names.txt").read_text().split()
    test = (out / "splits" / "simtest" / "test" / "traj_names.txt").read_text().split()
    assert len(test) >= 1 and len(train) >= 1 and not set(train) & set(test)
    scene = lambda name: name.rsplit("_", 1)[0]  # noqa: E731  <family>_<seed>_<route>
    assert not {scene(n) for n in train} & {scene(n) for n in test}  # whole scenes are held out
    distances, intervals = 0.0, 0
    for name in train + test:
        folder = out / "simtest" / name
        data = pickle.loads((folder / "traj_data.pkl").read_bytes())
        n = len(data["position"])
        assert data["position"].shape == (n, 2) and data["yaw"].shape == (n,) and n >= 12
        assert np.all(np.abs(data["yaw"]) <= np.pi + 1e-9)
        assert sorted(int(p.stem) for p in folder.glob("*.jpg")) == list(range(n))
        assert Image.open(folder / "0.jpg").size == (64, 48)
        steps = np.linalg.norm(np.diff(data["position"], axis=0), axis=1)
        assert steps.max() <= 0.5 / 4 + 1e-6  # never faster than max_v / frame_rate
        distances += steps.sum()
        intervals += len(steps)
    config = yaml.safe_load((out / "data_config.yaml").read_text())
    assert config["simtest"]["metric_waypoint_spacing"] == pytest.approx(distances / intervals, rel=1e-4)
    manifest = yaml.safe_load((out / "simtest" / "sim_dataset.yaml").read_text())
    assert manifest["scene_seeds"] == [0, 1] and manifest["trajectories"] == len(train) + len(test)


def test_generate_rejects_evaluation_seeds(tmp_path):
    with pytest.raises(ValueError, match="reserved for evaluation"):
        GenerateConfig(out=str(tmp_path), scenes=2, seed_start=999_999)


def test_topomap_command(tmp_path):
    rc = main(["sim", "topomap", "--out", str(tmp_path), "--task", "basic", "--env", "outdoor", "--episodes", "1",
               "--image-size", "32", "32"])
    assert rc == 0
    images, poses, meta = read_topomap(tmp_path / "basic_outdoor_000")
    assert len(images) == len(poses) >= 3 and images[0].shape == (32, 32, 3)
    np.testing.assert_allclose(poses[-1], meta["goal"], atol=1e-6)


def test_generate_branches_share_start_and_differ_in_goal(tmp_path):
    out = tmp_path / "data"
    rc = main(["sim", "generate", "--out", str(out), "--scenes", "1", "--trajs-per-scene", "3", "--branches", "3",
               "--min-length", "3", "--max-length", "8", "--image-size", "32", "32", "--excursion-prob", "0", "--no-progress"])
    assert rc == 0
    folders = sorted((out / "strnet_sim").glob("indoor_*"))
    assert len(folders) >= 2
    runs = [pickle.loads((f / "traj_data.pkl").read_bytes()) for f in folders]
    for run in runs[1:]:
        np.testing.assert_array_equal(run["position"][0], runs[0]["position"][0])
        assert run["yaw"][0] == runs[0]["yaw"][0]
    ends = np.stack([run["position"][-1] for run in runs])
    assert np.linalg.norm(ends[1:] - ends[0], axis=1).min() > 0.5  # different goals
    assert not list((out / "strnet_sim").glob(".*.partial"))  # every trajectory renamed into place


def test_generate_rejects_more_branches_than_routes(tmp_path):
    with pytest.raises(ValueError, match="branches"):
        GenerateConfig(out=str(tmp_path), scenes=1, trajs_per_scene=2, branches=3)


def test_split_by_scene_holds_out_whole_scenes():
    results = [{"traj": f"indoor_{seed:06d}_{k}", "scene": f"indoor_{seed:06d}"} for seed in range(40) for k in range(1 + seed % 3)]
    train, test = split_by_scene(results, 0.25, seed=0)
    assert sorted(train + test) == sorted(r["traj"] for r in results)
    scenes = lambda names: {n.rsplit("_", 1)[0] for n in names}  # noqa: E731
    assert not scenes(train) & scenes(test)
    assert abs(len(test) - 0.25 * len(results)) <= 2  # within one scene of the fraction
    assert split_by_scene(results, 0.25, seed=0) == (train, test)  # seeded
    assert split_by_scene(results, 0.0, seed=0) == (sorted(r["traj"] for r in results), [])


def test_excursion_free_segments_cut_before_and_keep_history():
    flags = np.zeros(30, dtype=bool)
    flags[5:9] = True  # commands 5..8: frames 6..9 are reached by the excursion, frame 9 starts the recovery
    flags[20:22] = True
    assert excursion_free_segments(flags, history=3) == [(0, 6), (6, 21), (19, 31)]
    assert excursion_free_segments(flags, history=0) == [(0, 6), (9, 21), (22, 31)]
    assert excursion_free_segments(np.zeros(10, dtype=bool), history=3) == [(0, 11)]


def _excursion_steps(data: dict) -> np.ndarray:
    """Per step: does it match an excursion command (0.6 max_v, +-excursion_turn max_w, no noise) to 1e-6?"""
    robot = SIMULATED_ROBOT  # the robot that drove the data
    v, w = 0.6 * robot.max_v, NoiseConfig().excursion_turn * robot.max_w
    turn = np.abs((np.diff(data["yaw"]) + np.pi) % (2 * np.pi) - np.pi)
    length = np.linalg.norm(np.diff(data["position"], axis=0), axis=1)
    chord = 2 * v / w * np.sin(w * robot.dt / 2)  # arc of radius v / w over one control step
    return (np.abs(turn - w * robot.dt) < 1e-6) & (np.abs(length - chord) < 1e-6)


def test_split_excursions_keeps_every_label_on_the_expert(tmp_path):
    args = ["--scenes", "2", "--min-length", "4", "--max-length", "8", "--image-size", "32", "32",
            "--excursion-prob", "0.1", "--test-fraction", "0", "--no-progress"]
    assert main(["sim", "generate", "--out", str(tmp_path / "kept"), *args]) == 0
    assert main(["sim", "generate", "--out", str(tmp_path / "split"), "--split-excursions", *args]) == 0
    read = lambda root, name: pickle.loads((root / "strnet_sim" / name / "traj_data.pkl").read_bytes())  # noqa: E731
    kept_names = (tmp_path / "kept" / "splits" / "strnet_sim" / "train" / "traj_names.txt").read_text().split()
    split_names = (tmp_path / "split" / "splits" / "strnet_sim" / "train" / "traj_names.txt").read_text().split()
    kept = {n: read(tmp_path / "kept", n) for n in kept_names}
    assert sum(_excursion_steps(d).sum() for d in kept.values()) >= 4  # the unsplit drives contain excursions
    recoveries = [n for n in split_names if n.count("_") == 3]
    assert recoveries  # <family>_<seed>_<route>_<excursion>
    for name in split_names:
        data = read(tmp_path / "split", name)
        drive = kept[name if name.count("_") == 2 else name.rsplit("_", 1)[0]]
        # every trajectory is a contiguous slice of its drive (the same frames and poses) ...
        starts = np.flatnonzero(np.all(drive["position"] == data["position"][0], axis=1))
        assert len(starts) == 1
        s = int(starts[0])
        np.testing.assert_array_equal(drive["position"][s : s + len(data["position"])], data["position"])
        # ... whose steps after the recovery's history never follow an excursion command
        history = 3 if name in recoveries else 0
        assert not _excursion_steps(data)[history:].any(), name
    manifest = yaml.safe_load((tmp_path / "split" / "strnet_sim" / "sim_dataset.yaml").read_text())
    assert manifest["split_excursions"] is True and manifest["outcomes"]["excursion"] >= 1
    kept_manifest = yaml.safe_load((tmp_path / "kept" / "strnet_sim" / "sim_dataset.yaml").read_text())
    assert manifest["excursions"] == kept_manifest["excursions"]  # the same drives, each excursion counted once


def test_turn_speed_makes_a_turn_towards_a_point_beside_the_robot_an_arc_its_waypoints_show():
    """Beyond `turn_in_place` the expert turns on the spot by default (its positions, hence position-only
    labels, do not move); with `turn_speed` it keeps that forward speed (at most max_v) and the next
    positions lie on the turn's side."""
    from strnet.sim.expert import PursuitConfig, pursuit_command
    from strnet.sim.robot import integrate_unicycle

    robot, pose, left = SIMULATED_ROBOT, np.zeros(3), np.array([0.0, 1.0])  # the target 90 deg to the left
    assert pursuit_command(pose, left, 5.0, robot, PursuitConfig()) == (0.0, robot.max_w)
    v, w = pursuit_command(pose, left, 5.0, robot, PursuitConfig(turn_speed=0.1))
    assert (v, w) == (0.1, robot.max_w)
    assert pursuit_command(pose, -left, 5.0, robot, PursuitConfig(turn_speed=0.1)) == (0.1, -robot.max_w)
    assert pursuit_command(pose, left, 5.0, robot, PursuitConfig(turn_speed=9.0))[0] == robot.max_v
    for _ in range(3):  # waypoint 2 of a label: the position three frames on
        pose = integrate_unicycle(pose, v, w, robot.dt)
    assert pose[0] > 0.05 and pose[1] > 0.02  # ahead and to the left
    with pytest.raises(ValueError, match="turn_speed=-0.1 must be a speed >= 0"):
        PursuitConfig(turn_speed=-0.1)


def test_generate_records_the_experts_turn_speed(tmp_path):
    out = tmp_path / "data"
    assert main(["sim", "generate", "--out", str(out), "--scenes", "1", "--trajs-per-scene", "1", "--min-length", "3",
                 "--max-length", "5", "--image-size", "32", "32", "--turn-speed", "0.1", "--no-progress"]) == 0
    manifest = yaml.safe_load((out / "strnet_sim" / "sim_dataset.yaml").read_text())
    assert manifest["pursuit"]["turn_speed"] == 0.1 and manifest["pursuit"]["turn_in_place"] == 1.0
