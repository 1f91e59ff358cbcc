"""The end-point R^2 of `strnet eval`: 1 for a policy that predicts each label, 0 for one that predicts the mean."""

import math

import pytest
import torch

from strnet.training.offline_metrics import _endpoint_r2, _Sums, _trajectory_metrics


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


def test_endpoint_r2_is_nan_without_label_variance():
    labels = torch.ones(4, 8, 2)
    assert math.isnan(_r2(labels[:, None].repeat(1, 2, 1, 1), labels))
