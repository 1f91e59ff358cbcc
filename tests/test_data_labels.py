"""Hand-computed label cases (docs/design.md, "Data and labels"): straight line, turn, spacing 1 and 2,
end padding, masks, goal choices."""

import math

import numpy as np
import pytest

from strnet.data.index import TrajectoryTable, build_rows
from strnet.data.labels import (
    action_labels,
    action_mask_label,
    distance_label,
    future_pose_indices,
    goal_choices,
    goal_position_label,
    largest_distance_category,
)
from strnet.data.synthetic import straight_line, turn


def test_straight_line_spacing_1_and_2():
    position, yaw = straight_line(30, step=0.25)
    # ws 1: waypoints 0.25, 0.5, 0.75 m ahead, normalised by 0.25 * 1.
    np.testing.assert_allclose(action_labels(position, yaw, 5, 1, 3, scale=0.25), [[1, 0], [2, 0], [3, 0]], atol=1e-12)
    # ws 2: frames 7, 9, 11 -> 0.5, 1.0, 1.5 m, normalised by 0.25 * 2: again 1, 2, 3.
    np.testing.assert_allclose(action_labels(position, yaw, 5, 2, 3, scale=0.5), [[1, 0], [2, 0], [3, 0]], atol=1e-12)
    # Unnormalised metres.
    np.testing.assert_allclose(action_labels(position, yaw, 5, 2, 3), [[0.5, 0], [1.0, 0], [1.5, 0]], atol=1e-12)


def test_straight_line_rotated_heading_is_still_straight_ahead():
    position, yaw = straight_line(20, step=0.5, yaw=2.0, origin=(3.0, -1.0))
    labels = action_labels(position, yaw, 4, 1, 2, scale=0.5, learn_angle=True)
    np.testing.assert_allclose(labels, [[1, 0, 1, 0], [2, 0, 1, 0]], atol=1e-12)


def test_turning_trajectory():
    radius, step = 2.0, 0.1
    position, yaw = turn(40, radius, step)
    t, ws, horizon = 10, 2, 3
    labels = action_labels(position, yaw, t, ws, horizon, scale=1.0, learn_angle=True)
    for k in range(1, horizon + 1):
        dphi = k * ws * step  # angle travelled along the circle, also the relative yaw
        expected = [radius * math.sin(dphi), radius * (1 - math.cos(dphi)), math.cos(dphi), math.sin(dphi)]
        np.testing.assert_allclose(labels[k - 1], expected, atol=1e-12)
    # A left turn puts the waypoints on the left (+y).
    assert (labels[:, 1] > 0).all()


def test_relative_yaw_is_not_wrapped_but_cos_sin_are_right_across_pi():
    position = np.stack([np.arange(4.0), np.zeros(4)], axis=1)
    yaw = np.array([3.0, 3.1, -3.1, -3.0])  # crosses +-pi
    labels = action_labels(position, yaw, 0, 1, 3, learn_angle=True)
    np.testing.assert_allclose(labels[:, 2], np.cos(yaw[1:] - 3.0))
    np.testing.assert_allclose(labels[:, 3], np.sin(yaw[1:] - 3.0))


def test_padding_with_last_pose_past_the_end():
    position, yaw = straight_line(10, step=1.0)
    assert future_pose_indices(10, 7, 1, 4).tolist() == [7, 8, 9, 9, 9]
    np.testing.assert_allclose(action_labels(position, yaw, 7, 1, 4), [[1, 0], [2, 0], [2, 0], [2, 0]], atol=1e-12)
    assert future_pose_indices(10, 6, 2, 3).tolist() == [6, 8, 9, 9]
    with pytest.raises(ValueError, match="outside the trajectory"):
        future_pose_indices(10, 10, 1, 2)


def test_goal_position_label():
    position, yaw = turn(30, 2.0, 0.1)
    goal = goal_position_label(position, yaw, 0, 5, scale=0.5)
    np.testing.assert_allclose(goal, [2 * math.sin(0.5) / 0.5, 2 * (1 - math.cos(0.5)) / 0.5], atol=1e-12)


def test_distance_and_mask():
    assert distance_label(4, 10, 2, 20) == 3
    assert distance_label(4, None, 2, 20) == 20
    with pytest.raises(ValueError, match="whole number of waypoints"):
        distance_label(4, 9, 2, 20)
    # Strict on both ends.
    assert not action_mask_label(3, False, 3, 20)
    assert action_mask_label(4, False, 3, 20)
    assert action_mask_label(19, False, 3, 20)
    assert not action_mask_label(20, False, 3, 20)
    assert not action_mask_label(10, True, 3, 20)


def test_largest_distance_category_follows_the_reference_range():
    assert largest_distance_category(0, 20, 1) == 20
    assert largest_distance_category(0, 15, 2) == 14  # range(0, 16, 2) ends at 14
    assert largest_distance_category(1, 6, 2) == 5
    assert largest_distance_category(0, 20, 3) == 18
    assert largest_distance_category(2, 2, 4) == 2
    with pytest.raises(ValueError):
        largest_distance_category(5, 2, 1)


def test_goal_choices_offset_zero_is_the_negative():
    assert goal_choices(4, 0) == [0, 1, 2, 3, 4]  # the reference's randint(0, 5): no distance-0 positive
    assert goal_choices(4, 1) == [0, 1, 2, 3, 4]
    assert goal_choices(6, 3) == [0, 3, 4, 5, 6]  # min_dist_cat enforced
    assert goal_choices(4, 0, negative_mining=False) == [1, 2, 3, 4]


def _table(lengths):
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    return TrajectoryTable([f"t{i}" for i in range(len(lengths))], offsets, np.zeros((offsets[-1], 2)), np.zeros(offsets[-1]))


def test_index_rows_hand_case():
    # length 20, context 2, ws 2, horizon 3, end slack 1: t in [4, 20 - 1 - 6) = [4, 13).
    rows = build_rows(_table([20]), 2, 2, 3, 1, 0, 20)
    assert rows[:, 1].tolist() == list(range(4, 13))
    # Largest goal category: min(20, (19 - t) // 2), in categories, so the goal never overruns.
    assert rows[:, 2].tolist() == [(19 - t) // 2 for t in range(4, 13)]
    assert (rows[:, 1] + 2 * rows[:, 2] <= 19).all()


def test_index_rows_enforce_min_dist_cat_and_cap_max():
    rows = build_rows(_table([30, 5]), 1, 1, 2, 0, 5, 8)
    assert set(rows[:, 0].tolist()) == {0}  # the 5-frame trajectory has no t with a goal 5 ahead
    assert rows[:, 2].max() == 8
    assert ((rows[:, 2] >= 5) & (rows[:, 1] + rows[:, 2] <= 29)).all()
    # t < 30 - 2 = 28 for the horizon, and 29 - t >= 5 for a goal: the last t is 24.
    assert rows[-1, 1] == 24
