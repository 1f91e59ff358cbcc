"""GNMDataset on real GNM folders: every sample recomputed from its provenance, caches, mixing, bad inputs."""

import math
import os
import pickle

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from strnet.data import DatasetConfig, GNMDataset, SamplingConfig, build_datasets
from strnet.data.config import datasets_from_training_config, load_data_config, metric_waypoint_spacing
from strnet.data.image import frames_to_tensor, load_frame
from strnet.data.splits import write_split
from strnet.data.synthetic import straight_line, turn, write_synthetic_dataset, write_synthetic_trajectory
from strnet.data.trajectory import frame_path, read_poses


@pytest.fixture(scope="module")
def dataset_dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("gnm")
    data = root / "recon"
    write_synthetic_dataset(data, num_trajectories=4, length=36)
    splits = write_split(data, root / "splits", train_frac=0.75, seed=0)
    return data, splits


def _config(data, splits, **kw):
    return DatasetConfig("recon", str(data), train=str(splits["train"]), test=str(splits["test"]), **kw)


def _expected_sample(data, sampling, config, sample):
    """Labels recomputed from the provenance alone, with explicit formulas (independent of strnet.data.labels)."""
    poses = read_poses(data / sample["trajectory"])
    n, t, ws = len(poses), int(sample["current_index"]), config.waypoint_spacing
    scale = config.metric_waypoint_spacing * ws
    c, s = math.cos(poses.yaw[t]), math.sin(poses.yaw[t])
    rotate = np.array([[c, -s], [s, c]])  # (p - p_t) @ R(yaw_t) == R(-yaw_t) (p - p_t)
    rows = []
    for k in range(1, sampling.len_traj_pred + 1):
        j = min(t + k * ws, n - 1)
        xy = (poses.position[j] - poses.position[t]) @ rotate / scale
        row = list(xy)
        if sampling.learn_angle:
            row += [math.cos(poses.yaw[j] - poses.yaw[t]), math.sin(poses.yaw[j] - poses.yaw[t])]
        rows.append(row)
    context = [t - k * ws for k in range(sampling.context_size, -1, -1)]
    obs = frames_to_tensor(np.stack([load_frame(frame_path(data / sample["trajectory"], i), sampling.image_size) for i in context]))
    goal_dir = data / sample["goal_trajectory"]
    goal_image = frames_to_tensor(load_frame(frame_path(goal_dir, int(sample["goal_index"])), sampling.image_size)[None])
    return np.array(rows), obs, goal_image, poses, rotate, scale


@pytest.mark.parametrize("ws,learn_angle,goals_per_obs", [(1, False, 1), (2, True, 2)])
def test_every_sample_matches_its_provenance(dataset_dirs, tmp_path, ws, learn_angle, goals_per_obs):
    data, splits = dataset_dirs
    sampling = SamplingConfig(
        context_size=2, len_traj_pred=4, learn_angle=learn_angle, image_size=(32, 24), min_dist_cat=1, max_dist_cat=6,
        min_action_distance=1, max_action_distance=5, cache_dir=str(tmp_path / "cache"),
    )
    config = _config(data, splits, waypoint_spacing=ws, goals_per_obs=goals_per_obs, end_slack=1)
    dataset = GNMDataset(config, sampling, "train")
    lengths = {name: len(read_poses(data / name)) for name in dataset.index.table.names}
    expected_obs = sum(len(range(2 * ws, n - 1 - 4 * ws)) for n in lengths.values())
    assert len(dataset) == expected_obs * goals_per_obs
    negatives = 0
    for i in range(len(dataset)):
        sample = dataset[i]
        assert sample["obs_image"].shape == (9, 24, 32) and sample["goal_image"].shape == (3, 24, 32)
        assert sample["actions"].shape == (4, 4 if learn_angle else 2)
        actions, obs, goal_image, poses, rotate, scale = _expected_sample(data, sampling, config, sample)
        np.testing.assert_allclose(sample["actions"].numpy(), actions, atol=1e-5)
        torch.testing.assert_close(sample["obs_image"], obs, rtol=0, atol=0)
        torch.testing.assert_close(sample["goal_image"], goal_image, rtol=0, atol=0)
        t, goal = int(sample["current_index"]), int(sample["goal_index"])
        if bool(sample["goal_is_negative"]):
            negatives += 1
            assert sample["goal_trajectory"] != sample["trajectory"]
            assert 0 <= goal < lengths[sample["goal_trajectory"]]
            # The reference's label: the last entry of range(min_dist_cat, max_dist_cat + 1, ws).
            assert int(sample["distance"]) == dataset.max_dist_cat == (6 if ws == 1 else 5)
            assert float(sample["action_mask"]) == 0.0
            assert sample["goal_pos"].tolist() == [0.0, 0.0]
        else:
            assert sample["goal_trajectory"] == sample["trajectory"]
            assert (goal - t) % ws == 0
            distance = (goal - t) // ws
            assert int(sample["distance"]) == distance
            # min_dist_cat is enforced and the goal never overruns the trajectory (reference defects).
            assert sampling.min_dist_cat <= distance <= dataset.max_dist_cat
            assert goal < lengths[sample["trajectory"]]
            assert float(sample["action_mask"]) == float(1 < distance < 5)
            goal_pos = (poses.position[goal] - poses.position[t]) @ rotate / scale
            np.testing.assert_allclose(sample["goal_pos"].numpy(), goal_pos, atol=1e-5)
    assert 0 < negatives < len(dataset)


def test_goals_are_deterministic_per_epoch_and_workers_agree(dataset_dirs, tmp_path):
    data, splits = dataset_dirs
    sampling = SamplingConfig(context_size=1, len_traj_pred=3, image_size=(16, 12), max_dist_cat=8, cache_dir=str(tmp_path))
    dataset = GNMDataset(_config(data, splits), sampling, "train")
    first = [dataset.draw_goal(i) for i in range(len(dataset))]
    assert first == [dataset.draw_goal(i) for i in range(len(dataset))]
    dataset.set_epoch(1)
    assert first != [dataset.draw_goal(i) for i in range(len(dataset))]
    dataset.set_epoch(0)
    single = [b["goal_index"] for b in DataLoader(dataset, batch_size=7, num_workers=0)]
    multi = [b["goal_index"] for b in DataLoader(dataset, batch_size=7, num_workers=2)]
    torch.testing.assert_close(torch.cat(single), torch.cat(multi))


def test_negative_mining_off_and_goals_per_obs(dataset_dirs, tmp_path):
    data, splits = dataset_dirs
    sampling = SamplingConfig(context_size=1, len_traj_pred=2, image_size=(16, 12), cache_dir=str(tmp_path))
    dataset = GNMDataset(_config(data, splits, negative_mining=False, goals_per_obs=3), sampling, "train")
    goals = [dataset.draw_goal(i) for i in range(len(dataset))]
    assert not any(negative for _, _, negative in goals)
    # Copies of one observation draw their goals independently.
    assert len({goals[3 * k + j][1] for k in range(10) for j in range(3)}) > 10


def test_memmap_and_disk_frames_agree_and_caches_are_keyed(dataset_dirs, tmp_path):
    data, splits = dataset_dirs
    cached = SamplingConfig(context_size=2, len_traj_pred=3, image_size=(20, 16), cache_dir=str(tmp_path))
    disk = SamplingConfig(context_size=2, len_traj_pred=3, image_size=(20, 16), cache_frames=False, cache_dir=str(tmp_path))
    a = GNMDataset(_config(data, splits), cached, "train")
    b = GNMDataset(_config(data, splits), disk, "train")
    for i in (0, len(a) // 2, len(a) - 1):
        torch.testing.assert_close(a[i]["obs_image"], b[i]["obs_image"], rtol=0, atol=0)
    cache_dir = tmp_path / "recon" / "train"
    frame_caches = sorted(cache_dir.glob("frames-20x16-*.npy"))
    assert len(frame_caches) == 1 and a.index_cache.is_file()
    stamp = os.stat(a.index_cache).st_mtime_ns
    again = GNMDataset(_config(data, splits), cached, "train")
    assert again.index_cache == a.index_cache and os.stat(a.index_cache).st_mtime_ns == stamp
    # Any parameter that changes the index changes the key (the reference omitted ws and the horizon).
    other_ws = GNMDataset(_config(data, splits, waypoint_spacing=2), cached, "train")
    other_horizon = GNMDataset(_config(data, splits), SamplingConfig(**{**cached.__dict__, "len_traj_pred": 4}), "train")
    assert len({a.index_cache, other_ws.index_cache, other_horizon.index_cache}) == 3
    assert len(other_ws) != len(a)
    # Another image size gets its own frame cache.
    GNMDataset(_config(data, splits), SamplingConfig(**{**cached.__dict__, "image_size": (24, 18)}), "train")
    assert len(list(cache_dir.glob("frames-24x18-*.npy"))) == 1


def test_changed_trajectory_invalidates_the_caches(tmp_path):
    data = tmp_path / "scand"
    write_synthetic_dataset(data, num_trajectories=2, length=20)
    splits = write_split(data, tmp_path / "splits", train_frac=1.0)
    sampling = SamplingConfig(context_size=1, len_traj_pred=2, image_size=(16, 12), cache_dir=str(tmp_path / "c"))
    config = DatasetConfig("scand", str(data), train=str(splits["train"]))
    before = GNMDataset(config, sampling, "train")
    name = before.index.table.names[0]
    (data / name / "traj_data.pkl").unlink()
    position, yaw = straight_line(20, step=1.0)
    with open(data / name / "traj_data.pkl", "wb") as handle:
        pickle.dump({"position": position, "yaw": yaw}, handle)
    after = GNMDataset(config, sampling, "train")
    assert after.index_cache != before.index_cache and after.frames.path != before.frames.path
    np.testing.assert_allclose(after.index.table.poses(0).position, position)


def test_mixture_weights(tmp_path):
    configs = []
    for name, weight in (("recon", 3.0), ("sacson", 1.0)):
        data = tmp_path / name
        write_synthetic_dataset(data, num_trajectories=2, length=20, seed=len(name))
        splits = write_split(data, tmp_path / "splits", train_frac=1.0)
        configs.append(DatasetConfig(name, str(data), train=str(splits["train"]), weight=weight))
    sampling = SamplingConfig(context_size=1, len_traj_pred=2, image_size=(16, 12), cache_dir=str(tmp_path / "c"))
    mixture = build_datasets(configs, sampling, "train")
    assert len(mixture) == sum(len(d) for d in mixture.datasets)
    sampler = mixture.sampler(num_samples=20000, generator=torch.Generator().manual_seed(0))
    indices = torch.tensor(list(sampler))
    share = (indices < len(mixture.datasets[0])).float().mean().item()
    lengths = [len(d) for d in mixture.datasets]
    expected = 3 * lengths[0] / (3 * lengths[0] + lengths[1])
    assert abs(share - expected) < 0.02
    assert mixture[len(mixture) - 1]["dataset_index"].item() == 1


def test_configs_from_reference_training_yaml(tmp_path):
    reference = {
        "context_size": 3, "len_traj_pred": 8, "learn_angle": False, "image_size": [96, 96], "normalize": True,
        "distance": {"min_dist_cat": 0, "max_dist_cat": 20}, "action": {"min_dist_cat": 3, "max_dist_cat": 20},
        "batch_size": 256, "lr": 1e-4,
        "datasets": {
            "recon": {"data_folder": "/d/recon", "train": "/s/recon/train/", "test": "/s/recon/test/",
                      "end_slack": 3, "goals_per_obs": 1, "negative_mining": True},
            "go_stanford": {"data_folder": "/d/gs", "train": "/s/gs/train/", "end_slack": 0, "goals_per_obs": 2,
                            "negative_mining": True, "waypoint_spacing": 1},
        },
    }
    sampling = SamplingConfig.from_training_config(reference)
    assert (sampling.context_size, sampling.image_size, sampling.min_action_distance, sampling.max_dist_cat) == (3, (96, 96), 3, 20)
    recon, go_stanford = datasets_from_training_config(reference)
    assert recon.metric_waypoint_spacing == 0.25 and recon.end_slack == 3
    assert go_stanford.metric_waypoint_spacing == 0.12 and go_stanford.goals_per_obs == 2 and go_stanford.test is None


def test_packaged_data_config_has_reference_values():
    config = load_data_config()
    expected = {"recon": 0.25, "scand": 0.38, "go_stanford": 0.12, "sacson": 0.255, "tartan_drive": 0.72, "cory_hall": 0.06, "seattle": 0.35}
    assert {name: metric_waypoint_spacing(name, config) for name in expected} == expected
    assert config["action_stats"] == {"min": [-2.5, -4], "max": [5, 4]}


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"end_slack": -1}, "end_slack=-1 is invalid; expected an integer >= 0"),
        ({"goals_per_obs": 0}, "goals_per_obs=0 is invalid; expected an integer >= 1"),
        ({"waypoint_spacing": 1.5}, "waypoint_spacing=1.5 is invalid; expected an integer >= 1"),
        ({"negative_mining": "yes"}, "negative_mining='yes' is invalid; expected true or false"),
        ({"weight": 0}, "weight=0 is invalid; expected a positive number"),
        ({"extra": {"goals_per_ob": 2}}, r"unknown key\(s\) \['goals_per_ob'\]"),
    ],
)
def test_dataset_config_errors_name_key_and_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DatasetConfig("recon", "/d", **kwargs)


def test_unknown_dataset_needs_metric_spacing():
    with pytest.raises(KeyError, match="'my_robot' has no metric_waypoint_spacing"):
        DatasetConfig("my_robot", "/d")
    assert DatasetConfig("my_robot", "/d", metric_waypoint_spacing=0.3).metric_waypoint_spacing == 0.3


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"image_size": [96]}, r"image_size=\[96\] is invalid; expected \[width, height\]"),
        ({"min_dist_cat": 5, "max_dist_cat": 2}, "distance.min_dist_cat=5 is invalid; expected at most distance.max_dist_cat=2"),
        ({"len_traj_pred": 0}, "len_traj_pred=0 is invalid; expected an integer >= 1"),
        ({"context_type": "randomized"}, "context_type='randomized' is invalid; expected 'temporal'"),
    ],
)
def test_sampling_config_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SamplingConfig(**kwargs)


def _one_split(tmp_path, names):
    split = tmp_path / "split"
    split.mkdir(exist_ok=True)
    (split / "traj_names.txt").write_text("".join(f"{n}\n" for n in names))
    return split


def test_truncated_jpeg_is_an_error_naming_the_frame(tmp_path):
    data = tmp_path / "recon"
    names = write_synthetic_dataset(data, num_trajectories=2, length=16)
    bad = frame_path(data / names[1], 7)
    bad.write_bytes(bad.read_bytes()[:200])
    config = DatasetConfig("recon", str(data), train=str(_one_split(tmp_path, names)))
    sampling = SamplingConfig(context_size=1, len_traj_pred=2, image_size=(16, 12), cache_dir=str(tmp_path / "c"))
    with pytest.raises(ValueError, match=f"{bad}: cannot decode image"):
        GNMDataset(config, sampling, "train")
    assert not list((tmp_path / "c").rglob("*.npy")), "a failed build must leave no frame cache"
    lazy = GNMDataset(config, SamplingConfig(**{**sampling.__dict__, "cache_frames": False}), "train")
    with pytest.raises(ValueError, match="cannot decode image"):
        for i in range(len(lazy)):
            lazy[i]


def test_missing_pickle_nan_pose_and_too_few_trajectories(tmp_path):
    data = tmp_path / "recon"
    names = write_synthetic_dataset(data, num_trajectories=3, length=16)
    sampling = SamplingConfig(context_size=1, len_traj_pred=2, image_size=(16, 12), cache_dir=str(tmp_path / "c"))
    (data / names[0] / "traj_data.pkl").unlink()
    with pytest.raises(FileNotFoundError, match=f"{data / names[0] / 'traj_data.pkl'}: missing"):
        GNMDataset(DatasetConfig("recon", str(data), train=str(_one_split(tmp_path, names))), sampling, "train")
    position, yaw = turn(16)
    position[5, 1] = np.nan
    write_synthetic_trajectory(data, "nan_traj", position, yaw)
    with pytest.raises(ValueError, match="nan_traj/traj_data.pkl: non-finite pose at row 5"):
        GNMDataset(DatasetConfig("recon", str(data), train=str(_one_split(tmp_path, ["nan_traj", names[1]]))), sampling, "train")
    with pytest.raises(ValueError, match="negative_mining needs at least 2 trajectories"):
        GNMDataset(DatasetConfig("recon", str(data), train=str(_one_split(tmp_path, [names[1]]))), sampling, "train")
    single = GNMDataset(DatasetConfig("recon", str(data), train=str(_one_split(tmp_path, [names[1]])), negative_mining=False), sampling, "train")
    assert len(single) > 0
    with pytest.raises(ValueError, match="no samples"):
        GNMDataset(
            DatasetConfig("recon", str(data), train=str(_one_split(tmp_path, [names[1]])), negative_mining=False),
            SamplingConfig(**{**sampling.__dict__, "len_traj_pred": 20}),
            "train",
        )


def test_malicious_pickle_is_refused(tmp_path):
    data = tmp_path / "recon"
    names = write_synthetic_dataset(data, num_trajectories=2, length=16)

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    with open(data / names[0] / "traj_data.pkl", "wb") as handle:
        pickle.dump({"position": Evil(), "yaw": np.zeros(16)}, handle)
    with pytest.raises(ValueError, match="refusing to load global"):
        read_poses(data / names[0])
