"""The GNM trajectory dataset: samples of (context frames, goal image, labels) (docs/design.md, "Data and labels").

`GNMDataset(dataset_config, sampling_config, split)` serves one split of one dataset. Sample `i`:

* observation row `i // goals_per_obs` of the sample index gives trajectory `traj` and frame `t`;
* context = frames t - c*ws, ..., t (step ws), oldest first -> `obs_image` (3 * (c + 1), H, W);
* a goal is drawn from `np.random.default_rng((seed, epoch, i))`, so it is a pure function of the
  sample number and the epoch (identical in every DataLoader worker and on every rank). As in the
  reference, the offset is uniform over 0, 1, ..., max_cat(t) and 0 means "negative"
  (`strnet.data.labels.goal_choices`): a frame drawn uniformly from the *other* trajectories of the
  split, with the largest distance category as its label and action mask 0; any other offset d is the
  goal frame t + d*ws of the same trajectory. The largest category is the reference's: the last entry
  of range(min_dist_cat, max_dist_cat + 1, ws) (`largest_distance_category`), which also caps d;
* labels as in `strnet.data.labels`.

Reference defects fixed: `min_dist_cat` is enforced (positives start at max(1, min_dist_cat)); goals
cannot overrun the trajectory when ws > 1 (the cap is in categories); `goals_per_obs` repeats each
observation with independent goals; `negative_mining: false` turns negatives off; negatives never come
from the current trajectory (the reference may draw one from it and still label it "far"); a
negative's `goal_pos` is zeros (the reference mixes the other trajectory's frame number into the
current trajectory's poses); and goal draws no longer depend on NumPy's global state, which DataLoader
workers inherit identically.

Our option (`far_goal_prob`, default 0, training split only): with that chance a sample's goal is a
far frame of its own trajectory, at least `far_goal_behind` categories behind the current frame or
beyond the largest category ahead, labelled like a negative (largest category, action mask 0,
`goal_is_negative` true). The navigator ranks map nodes behind the robot and up to its radius ahead,
which the reference's labels never show the distance head (docs/design.md, "Far goals"). A sample
whose trajectory has no frame that far keeps its normal draw.
`passed_goal_prob` (default 0) likewise draws a goal 1 .. `passed_goal_range` categories behind the
current frame, a goal the robot has just passed (action mask 0), labelled 0 or, with
`passed_goal_label: behind`, by the categories it lies behind. One uniform draw picks a far goal, a
passed goal or the normal draw.

The sample dict: `obs_image`, `goal_image` float32 images (ImageNet-normalised unless
`normalize_images` is off); `actions` (L, 2) or (L, 4) float32; `distance` () int64; `action_mask`
() float32; `goal_pos` (2,) float32; `dataset_index` () int64; provenance: `trajectory` (str),
`current_index` () int64, `goal_trajectory` (str), `goal_index` () int64 (frame in
`goal_trajectory`), `goal_is_negative` () bool, `sample_index` () int64.

Caches (sample index and decoded frames) go to `<cache_dir>/<dataset>/<split>/` when
`SamplingConfig.cache_dir` is set, else into the split folder next to traj_names.txt (where the
reference keeps its LMDB); their file names carry a hash of every parameter and file fingerprint they
depend on, so stale caches are never reused.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch.utils.data import ConcatDataset, Dataset, Sampler

from strnet.data.config import DatasetConfig, SamplingConfig
from strnet.data.frames import DiskFrames, MemmapFrames
from strnet.data.image import frames_to_tensor
from strnet.data.index import SampleIndex, load_or_build_index
from strnet.data.labels import (
    action_labels,
    action_mask_label,
    distance_label,
    goal_choices,
    goal_position_label,
    largest_distance_category,
    smallest_positive_category,
)
from strnet.data.splits import read_split

log = logging.getLogger(__name__)


class GNMDataset(Dataset):
    """One split of one GNM dataset; see the module docstring for the sampling rule."""

    def __init__(
        self,
        dataset: DatasetConfig,
        sampling: SamplingConfig,
        split: str = "train",
        dataset_index: int = 0,
        progress: bool = False,
    ) -> None:
        self.dataset = dataset
        self.sampling = sampling
        self.split = split
        self.dataset_index = int(dataset_index)
        self.epoch = 0
        split_folder = dataset.split_folder(split)
        self.data_folder = Path(dataset.data_folder)
        if not self.data_folder.is_dir():
            raise FileNotFoundError(f"dataset {dataset.name!r}: data_folder {self.data_folder} is not a directory")
        names = read_split(split_folder)
        ws = dataset.waypoint_spacing
        # The reference's label of a negative and cap of the positives (e.g. ws 2, 0..15 -> 14).
        self.max_dist_cat = largest_distance_category(sampling.min_dist_cat, sampling.max_dist_cat, ws)
        cache_dir = Path(sampling.cache_dir) / dataset.name / split if sampling.cache_dir is not None else split_folder
        self.index: SampleIndex
        self.index, self.index_cache = load_or_build_index(
            self.data_folder,
            names,
            dict(
                context_size=sampling.context_size,
                waypoint_spacing=dataset.waypoint_spacing,
                len_traj_pred=sampling.len_traj_pred,
                end_slack=dataset.end_slack,
                min_goal_cat=smallest_positive_category(sampling.min_dist_cat),
                max_goal_cat=self.max_dist_cat,
            ),
            cache_dir,
            progress=progress,
            log=log.info,
        )
        if len(self.index) == 0:
            need = sampling.context_size * ws + sampling.len_traj_pred * ws + dataset.end_slack + 1
            raise ValueError(
                f"dataset {dataset.name!r} split {split!r} ({split_folder}): no samples; every trajectory is shorter "
                f"than the {need} frames needed for context_size={sampling.context_size}, len_traj_pred="
                f"{sampling.len_traj_pred}, waypoint_spacing={ws}, end_slack={dataset.end_slack} and a goal "
                f"{smallest_positive_category(sampling.min_dist_cat)} categories ahead (min_dist_cat={sampling.min_dist_cat})"
            )
        if dataset.negative_mining and len(self.index.table) < 2:
            raise ValueError(
                f"dataset {dataset.name!r} split {split!r}: negative_mining needs at least 2 trajectories to draw "
                f"negatives from, found {len(self.index.table)}; set negative_mining: false for this dataset"
            )
        table = self.index.table
        if sampling.cache_frames:
            self.frames: Any = MemmapFrames.open_or_build(
                self.data_folder, table, sampling.image_size, cache_dir, progress=progress, log=log.info
            )
        else:
            self.frames = DiskFrames(self.data_folder, table, sampling.image_size)
        self.scale = dataset.metric_waypoint_spacing * dataset.waypoint_spacing if sampling.normalize else 1.0

    def __len__(self) -> int:
        return len(self.index) * self.dataset.goals_per_obs

    def set_epoch(self, epoch: int) -> None:
        """Change the goal draws (call before each epoch; takes effect in workers created afterwards)."""
        self.epoch = int(epoch)

    def draw_goal(self, i: int) -> tuple[int, int, bool]:
        """The goal of sample i: (goal trajectory id, goal frame, is_negative); deterministic in (seed, epoch, i)."""
        traj, t, max_cat = (int(v) for v in self.index.rows[i // self.dataset.goals_per_obs])
        own = self.draw_own_goal(i, traj, t)
        if own is not None:
            return (traj, *own)
        rng = np.random.default_rng((self.sampling.seed, self.epoch, i))
        choices = goal_choices(max_cat, self.sampling.min_dist_cat, self.dataset.negative_mining)
        offset = choices[int(rng.integers(len(choices)))]
        if offset > 0:
            return traj, t + offset * self.dataset.waypoint_spacing, False
        table = self.index.table
        start, stop = int(table.offsets[traj]), int(table.offsets[traj + 1])
        other = int(rng.integers(table.num_frames - (stop - start)))
        if other >= start:
            other += stop - start  # skip the current trajectory's frames
        goal_traj, goal_frame = table.locate(other)
        return goal_traj, goal_frame, True

    def draw_own_goal(self, i: int, traj: int, t: int) -> tuple[int, bool] | None:
        """(frame, is_negative) of a far or a passed goal in trajectory `traj` for sample i (see the module
        docstring), or None: not drawn, not the training split, or the trajectory has no such frame."""
        sampling, ws = self.sampling, self.dataset.waypoint_spacing
        if self.split != "train" or sampling.far_goal_prob + sampling.passed_goal_prob <= 0:
            return None
        rng = np.random.default_rng((sampling.seed, self.epoch, i, 2))  # a stream of its own: other draws unchanged
        u = rng.uniform()
        if u >= sampling.far_goal_prob + sampling.passed_goal_prob:
            return None
        if u >= sampling.far_goal_prob:  # a passed goal, 1 .. passed_goal_range categories behind
            steps = min(sampling.passed_goal_range, t // ws)
            return (t - int(rng.integers(1, steps + 1)) * ws, False) if steps > 0 else None
        behind = max(0, t - sampling.far_goal_behind * ws + 1)  # frames 0 .. t - far_goal_behind * ws
        ahead_first = t + (self.max_dist_cat + 1) * ws
        ahead = max(0, self.index.table.length(traj) - ahead_first)
        if behind + ahead == 0:
            return None
        k = int(rng.integers(behind + ahead))
        return (k if k < behind else ahead_first + k - behind), True

    def passed_goal_distance(self, t: int, goal_frame: int) -> int:
        """The distance label of a goal behind frame t: 0, or its categories behind (`passed_goal_label`)."""
        if self.sampling.passed_goal_label == "zero":
            return 0
        return (t - goal_frame) // self.dataset.waypoint_spacing

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not 0 <= i < len(self):
            raise IndexError(f"sample {i} out of range for a dataset of {len(self)} samples")
        sampling, ws = self.sampling, self.dataset.waypoint_spacing
        traj, t, _ = (int(v) for v in self.index.rows[i // self.dataset.goals_per_obs])
        goal_traj, goal_frame, negative = self.draw_goal(i)
        poses = self.index.table.poses(traj)
        context = [t - k * ws for k in range(sampling.context_size, -1, -1)]
        obs = self.frames.get(traj, context)
        goal = self.frames.get(goal_traj, [goal_frame])
        passed = not negative and goal_frame < t  # a goal behind the current frame (passed_goal_prob)
        last = goal_frame if sampling.actions_end_at_goal and not negative and not passed else None
        actions = action_labels(
            poses.position, poses.yaw, t, ws, sampling.len_traj_pred, self.scale, sampling.learn_angle, last
        )
        if negative:
            goal_pos = np.zeros(2)
            distance = distance_label(t, None, ws, self.max_dist_cat)
        else:
            goal_pos = goal_position_label(poses.position, poses.yaw, t, goal_frame, self.scale)
            distance = self.passed_goal_distance(t, goal_frame) if passed else distance_label(t, goal_frame, ws, self.max_dist_cat)
        mask = not passed and action_mask_label(distance, negative, sampling.min_action_distance, sampling.max_action_distance)
        if self.split == "train" and sampling.flip_prob > 0:
            if np.random.default_rng((sampling.seed, self.epoch, i, 1)).uniform() < sampling.flip_prob:
                obs, goal = obs[:, :, ::-1], goal[:, :, ::-1]
                actions = actions.copy()
                actions[:, 1] = -actions[:, 1]
                if actions.shape[1] == 4:
                    actions[:, 3] = -actions[:, 3]
                goal_pos = goal_pos * np.array([1.0, -1.0])
        return self.sample_dict(i, traj, t, goal_traj, goal_frame, obs, goal, actions, distance, mask, goal_pos, negative)

    def sample_dict(self, i: int, traj: int, t: int, goal_traj: int, goal_frame: int, obs: np.ndarray, goal: np.ndarray,
                    actions: np.ndarray, distance: int, mask: bool, goal_pos: np.ndarray, negative: bool) -> dict[str, Any]:
        """Sample i as the collate function and the trainer read it (keys in the module docstring)."""
        names, normalize = self.index.table.names, self.sampling.normalize_images
        return {
            "obs_image": frames_to_tensor(np.ascontiguousarray(obs), normalize),
            "goal_image": frames_to_tensor(np.ascontiguousarray(goal), normalize),
            "actions": torch.as_tensor(actions, dtype=torch.float32),
            "distance": torch.tensor(distance, dtype=torch.int64),
            "action_mask": torch.tensor(float(mask), dtype=torch.float32),
            "goal_pos": torch.as_tensor(goal_pos, dtype=torch.float32),
            "dataset_index": torch.tensor(self.dataset_index, dtype=torch.int64),
            "trajectory": names[traj],
            "current_index": torch.tensor(t, dtype=torch.int64),
            "goal_trajectory": names[goal_traj],
            "goal_index": torch.tensor(goal_frame, dtype=torch.int64),
            "goal_is_negative": torch.tensor(negative),
            "sample_index": torch.tensor(i, dtype=torch.int64),
        }


class DatasetMixture(ConcatDataset):
    """Several GNMDatasets concatenated; `sampler()` draws them by their configured weights."""

    datasets: list[GNMDataset]

    def __init__(self, datasets: Sequence[GNMDataset]) -> None:
        if not datasets:
            raise ValueError("DatasetMixture needs at least one dataset")
        super().__init__(list(datasets))

    def set_epoch(self, epoch: int) -> None:
        for dataset in self.datasets:
            dataset.set_epoch(epoch)

    def sampler(self, num_samples: int | None = None, generator: torch.Generator | None = None) -> "WeightedDatasetSampler":
        """A sampler where a sample of dataset d is drawn with probability proportional to weight_d."""
        return WeightedDatasetSampler(
            [len(d) for d in self.datasets], [d.dataset.weight for d in self.datasets], num_samples, generator
        )


class WeightedDatasetSampler(Sampler[int]):
    """Draws concatenated-dataset indices with replacement; dataset d gets a share of
    weight_d * len_d / sum(weight * len) of the draws, uniform within it.

    Two-stage (dataset, then sample) so it scales past torch.multinomial's 2**24 category limit.
    """

    def __init__(
        self,
        lengths: Sequence[int],
        weights: Sequence[float],
        num_samples: int | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        if len(lengths) != len(weights) or not lengths:
            raise ValueError(f"lengths and weights must be non-empty and equally long, got {len(lengths)} and {len(weights)}")
        self.lengths = torch.as_tensor(list(lengths), dtype=torch.int64)
        mass = self.lengths.double() * torch.as_tensor(list(weights), dtype=torch.float64)
        if (mass < 0).any() or mass.sum() <= 0:
            raise ValueError(f"weights must be positive with a non-empty dataset, got weights {list(weights)}, lengths {list(lengths)}")
        self.probabilities = mass / mass.sum()
        self.offsets = torch.cat([torch.zeros(1, dtype=torch.int64), self.lengths.cumsum(0)[:-1]])
        self.num_samples = int(num_samples) if num_samples is not None else int(self.lengths.sum())
        self.generator = generator

    def __len__(self) -> int:
        return self.num_samples

    def __iter__(self):
        which = torch.multinomial(self.probabilities, self.num_samples, replacement=True, generator=self.generator)
        within = (torch.rand(self.num_samples, generator=self.generator, dtype=torch.float64) * self.lengths[which]).long()
        yield from (self.offsets[which] + within).tolist()


def build_datasets(
    datasets: Sequence[DatasetConfig],
    sampling: SamplingConfig,
    split: str = "train",
    progress: bool = False,
) -> DatasetMixture:
    """The `split` of every configured dataset that has one, concatenated (dataset_index = position in
    `datasets`); a `node_pairs` dataset draws its localisation pairs (`strnet.data.node_pairs`)."""
    from strnet.data.node_pairs import NodePairDataset

    parts = [
        (NodePairDataset if config.node_pairs else GNMDataset)(config, sampling, split, dataset_index=i, progress=progress)
        for i, config in enumerate(datasets)
        if getattr(config, split) is not None
    ]
    if not parts:
        raise ValueError(f"no dataset has a {split!r} split folder configured")
    return DatasetMixture(parts)
