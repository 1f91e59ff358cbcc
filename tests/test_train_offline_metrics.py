"""Offline metrics of `strnet eval`: the end-point R^2 (1 for a policy that predicts each label, 0 for one that
predicts the mean) and the condition probe."""

import math

import pytest
import torch

from strnet.training.offline_metrics import _ConditionProbe, _endpoint_r2, _Sums, _trajectory_metrics


def _r2(pred: torch.Tensor, labels: torch.Tensor) -> float:
    sums = _Sums()
    half = labels.shape[0] // 2  # two batches, as the split is accumulated
    for part in (slice(0, half), slice(half, None)):
        _trajectory_metrics(sums, "gc", pred[part], labels[part], torch.ones(labels[part].shape[0]))
    metrics = _endpoint_r2(sums.means())
    assert not any(k.startswith("_") for k in metrics)
    return metrics["gc_endpoint_r2"]


def test_endpoint_r2_separates_a_conditional_policy_from_a_constant_one():
    labels = torch.cumsum(torch.randn(64, 8, 2, generator=torch.Generator().manual_seed(0)), dim=1)
    exact = labels[:, None].repeat(1, 4, 1, 1)
    mean = labels.mean(dim=0, keepdim=True)[:, None].expand(64, 4, 8, 2)
    assert _r2(exact, labels) == pytest.approx(1.0, abs=1e-6)
    assert _r2(mean, labels) == pytest.approx(0.0, abs=1e-6)
    assert _r2(exact * 0.5 + mean * 0.5, labels) == pytest.approx(0.75, abs=1e-6)


def test_turn_direction_counts_the_samples_on_the_turning_labels_side():
    """Labels turning left (bearing 45 deg), right (-45) and straight (2 deg, not counted); of each turning
    label's 4 samples 3 (left) and 1 (right) put waypoint 2 on its side."""
    steps = torch.arange(1, 9, dtype=torch.float32)[:, None]
    left, right = steps * torch.tensor([1.0, 1.0]), steps * torch.tensor([1.0, -1.0])
    straight = steps * torch.tensor([1.0, 0.03])
    labels = torch.stack([left, right, straight])
    pred = labels[:, None].repeat(1, 4, 1, 1)
    pred[0, 3, :, 1] *= -1  # one of the left turn's samples turns right
    pred[1, :3, :, 1] *= -1  # three of the right turn's samples turn left
    pred[2, :, :, 1] = -1.0  # the straight label's samples all veer right: not counted
    sums = _Sums()
    _trajectory_metrics(sums, "gc", pred, labels, torch.ones(3))
    assert _endpoint_r2(sums.means())["gc_turn_direction"] == pytest.approx((0.75 + 0.25) / 2)
    sums = _Sums()
    _trajectory_metrics(sums, "gc", pred[2:], labels[2:], torch.ones(1))
    assert math.isnan(sums.means()["gc_turn_direction"])  # no label turns


def test_endpoint_r2_is_nan_without_label_variance():
    labels = torch.ones(4, 8, 2)
    assert math.isnan(_r2(labels[:, None].repeat(1, 2, 1, 1), labels))


def _probe_r2(features: torch.Tensor, labels: torch.Tensor, names: list[str]) -> float:
    probe = _ConditionProbe()
    half = labels.shape[0] // 2
    for part in (slice(0, half), slice(half, None)):  # accumulated batch by batch
        probe.add(features[part], labels[part], torch.ones(labels[part].shape[0]), names[part])
    return probe.r2()


def test_condition_probe_finds_a_linear_code_of_the_end_point_and_nothing_in_noise():
    g = torch.Generator().manual_seed(0)
    labels = torch.cumsum(torch.randn(400, 8, 2, generator=g), dim=1)
    names = [f"traj_{i % 20}" for i in range(400)]
    mixing = torch.randn(2, 32, generator=g)
    code = labels[:, -1] @ mixing + 0.01 * torch.randn(400, 32, generator=g)  # the end point, linearly mixed
    assert _probe_r2(code, labels, names) > 0.99
    assert _probe_r2(torch.randn(400, 32, generator=g), labels, names) < 0.05  # no information: about 0 or below
    labels = torch.cumsum(torch.randn(4000, 8, 2, generator=g), dim=1)
    half = torch.cat([labels[:, -1, :1], torch.randn(4000, 4, generator=g)], dim=1)  # x coded, y not
    share_x = labels[:, -1, 0].var() / labels[:, -1].var(dim=0).sum()
    assert _probe_r2(half, labels, [f"traj_{i % 20}" for i in range(4000)]) == pytest.approx(float(share_x), abs=0.02)


def test_condition_probe_skips_masked_samples_and_needs_four_trajectories():
    probe = _ConditionProbe()
    names = ["a", "b", "c", "d", "e", "f"]
    probe.add(torch.randn(6, 3), torch.randn(6, 8, 2), torch.tensor([1.0, 0.0, 1.0, 0.0, 1.0, 1.0]), names)
    assert probe.groups == ["a", "c", "e", "f"] and probe.features[0].shape == (4, 3)
    assert not math.isnan(probe.r2())
    few = _ConditionProbe()
    few.add(torch.randn(4, 3), torch.randn(4, 8, 2), torch.tensor([1.0, 0.0, 1.0, 1.0]), ["a", "b", "c", "c"])
    assert math.isnan(few.r2())  # two trajectories left: too few to hold half out and choose the penalty
