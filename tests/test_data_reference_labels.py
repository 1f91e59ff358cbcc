"""GNMDataset's goals and labels equal the reference ViNT_Dataset's.

The reference is re-derived here from its own formulas (`_build_index`, `_sample_goal` and
`__getitem__` of `vint_dataset.py`), not from strnet.data.labels. The only departures allowed are
strnet's documented fixes (docs/design.md, "Data and labels"): the positive cap is in categories, not
frames (with ws > 1 the reference's goals run past the trajectory), and `min_dist_cat` is enforced.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from strnet.data import DatasetConfig, GNMDataset, SamplingConfig
from strnet.data.labels import goal_choices, largest_distance_category
from strnet.data.splits import write_split
from strnet.data.synthetic import turn, write_synthetic_trajectory

LENGTHS = (23, 31, 44, 58)

# ws, min_dist_cat, max_dist_cat, context_size, len_traj_pred, end_slack, action min, action max
CASES = [
    (1, 0, 20, 3, 8, 0, 3, 20),  # the reference YAMLs' ranges
    (1, 0, 7, 2, 4, 1, 1, 5),
    (1, 1, 12, 1, 3, 2, 0, 12),
    (2, 0, 15, 2, 4, 0, 3, 20),  # (max - min) odd: the reference's largest category is 14
    (2, 1, 6, 2, 3, 1, 1, 5),  # categories 1, 3, 5: largest 5
    (2, 0, 8, 1, 3, 2, 0, 8),  # a multiple of ws: 8
    (2, 0, 20, 3, 8, 0, 3, 20),
]


def reference_samples(lengths, ws, min_cat, max_cat, context, horizon, slack, min_action, max_action):
    """{(trajectory, t): [equally likely (negative, distance, action mask, goal frame or None)]}."""
    categories = list(range(min_cat, max_cat + 1, ws))  # ViNT_Dataset.__init__
    largest = categories[-1]  # becomes self.max_dist_cat
    samples = {}
    for traj, n in enumerate(lengths):
        for t in range(context * ws, n - slack - horizon * ws):  # _build_index
            # The reference: max_goal_distance = min(largest * ws, n - t - 1), then goal = t + offset * ws.
            # That caps in frames but steps in categories; strnet caps in categories (same for ws = 1).
            cap = min(largest, (n - 1 - t) // ws)
            if ws == 1:
                assert cap == min(largest * ws, n - t - 1)
            outcomes = []
            for offset in range(cap + 1):  # np.random.randint(0, max_goal_distance + 1)
                if offset == 0:  # a negative: label self.max_dist_cat, no action loss
                    outcomes.append((True, largest, False, None))
                elif offset >= min_cat:  # strnet enforces min_dist_cat (no effect when it is 0 or 1)
                    distance = offset  # (goal_time - curr_time) // waypoint_spacing
                    outcomes.append((False, distance, min_action < distance < max_action, t + offset * ws))
            samples[(traj, t)] = outcomes
    return samples


@pytest.fixture(scope="module")
def trajectories(tmp_path_factory):
    root = tmp_path_factory.mktemp("reference_labels")
    data = root / "recon"
    for k, n in enumerate(LENGTHS):
        position, yaw = turn(n, radius=2.0 + k, step_angle=0.07)
        write_synthetic_trajectory(data, f"traj_{k:03d}", position, yaw, size=(16, 12))
    return data, write_split(data, root / "splits", train_frac=1.0), root / "cache"


@pytest.mark.parametrize("case", CASES, ids=[f"ws{c[0]}-dist{c[1]}..{c[2]}" for c in CASES])
def test_goals_and_labels_equal_the_reference(trajectories, case):
    ws, min_cat, max_cat, context, horizon, slack, min_action, max_action = case
    data, splits, cache = trajectories
    sampling = SamplingConfig(
        context_size=context, len_traj_pred=horizon, image_size=(16, 12), min_dist_cat=min_cat, max_dist_cat=max_cat,
        min_action_distance=min_action, max_action_distance=max_action, cache_dir=str(cache),
    )
    config = DatasetConfig("recon", str(data), train=str(splits["train"]), waypoint_spacing=ws, end_slack=slack)
    dataset = GNMDataset(config, sampling, "train")
    names = dataset.index.table.names
    lengths = [LENGTHS[int(name[-3:])] for name in names]
    reference = reference_samples(lengths, ws, min_cat, max_cat, context, horizon, slack, min_action, max_action)
    assert dataset.max_dist_cat == list(range(min_cat, max_cat + 1, ws))[-1] == largest_distance_category(min_cat, max_cat, ws)

    # The same observations, in the same order.
    rows = [(int(traj), int(t)) for traj, t, _ in dataset.index.rows]
    assert rows == list(reference)

    # The same equally likely goal offsets per observation, hence the same goal distribution.
    for (traj, t, max_cat_t), outcomes in zip(dataset.index.rows, reference.values()):
        expected = sorted(0 if goal is None else (goal - t) // ws for _, _, _, goal in outcomes)
        assert sorted(goal_choices(int(max_cat_t), min_cat)) == expected

    # Every outcome of every observation gets the reference's labels from __getitem__.
    for i, ((traj, t), outcomes) in enumerate(reference.items()):
        for negative, distance, mask, goal in outcomes:
            other = (traj + 1) % len(names)
            dataset.draw_goal = lambda _, goal=goal, other=other, traj=traj: (other, 0, True) if goal is None else (traj, goal, False)
            sample = dataset[i]
            assert bool(sample["goal_is_negative"]) == negative
            assert int(sample["distance"]) == distance, (traj, t, goal)
            assert float(sample["action_mask"]) == float(mask), (traj, t, goal)
            if not negative:
                assert int(sample["goal_index"]) == goal < lengths[traj]
    del dataset.draw_goal


@pytest.mark.parametrize("ws", [1, 2])
def test_drawn_goals_are_uniform_over_the_reference_offsets(trajectories, ws):
    data, splits, cache = trajectories
    sampling = SamplingConfig(context_size=2, len_traj_pred=4, image_size=(16, 12), max_dist_cat=15, cache_dir=str(cache))
    dataset = GNMDataset(DatasetConfig("recon", str(data), train=str(splits["train"]), waypoint_spacing=ws), sampling, "train")
    reference = list(reference_samples([LENGTHS[int(n[-3:])] for n in dataset.index.table.names], ws, 0, 15, 2, 4, 0, 3, 20).values())
    counts, expected_negatives, draws = Counter(), 0.0, 0
    for epoch in range(40):
        dataset.set_epoch(epoch)
        for i, outcomes in enumerate(reference):
            _, t, _ = dataset.index.rows[i]
            goal_traj, goal, negative = dataset.draw_goal(i)
            offsets = {(g - t) // ws for _, _, _, g in outcomes if g is not None}
            assert negative or (goal - t) // ws in offsets
            assert not negative or goal_traj != dataset.index.rows[i][0]
            counts["negative" if negative else "positive"] += 1
            expected_negatives += 1 / len(outcomes)
            draws += 1
    # P(negative) = 1 / (cap + 1) per observation, as in the reference (distance-0 positives would lower it).
    assert abs(counts["negative"] - expected_negatives) < 4 * np.sqrt(expected_negatives)
