"""The action head learns what it is shown: on 64 fixed samples of a small simulator dataset, the CPU
recipe's STRNet (its `action_stats` range included) trained with the full objective predicts the
labels' end points far better than the same model with the reference's action range.

Why (docs/design.md, "What still fails"): the reference normalises action deltas from
[-2.5, -4]..[5, 4] (in units of the waypoint spacing) into [-1, 1]. The simulator's deltas lie in
[-0.1, 1.1] x [-1.1, 1.1], so they filled a few percent of that range and the denoiser, which sees them
beside unit-variance noise, learned the mean trajectory and ignored its condition.
"""

from __future__ import annotations

import pytest
import torch

from strnet.cli import main
from strnet.config import DEFAULT_ACTION_STATS
from strnet.models.policy import build_policy_from_config
from strnet.quickstart import DATASET, QuickstartBudget, training_config
from strnet.training.config import RunConfig
from strnet.training.objectives import TrainingStep, build_objective
from strnet.training.optim import build_optimizer
from strnet.training.trainer import initial_distance_bias

# Measured at 200 steps, one thread: end-point R^2 0.52 with the recipe's range against -0.10 with the
# reference's (gap 0.62; with the models' seed 1 and 2: 0.39 and 0.52). At 100 steps the gap depends on
# the CPU: 0.93 on one machine, none on another (-0.43 / -0.42), both runs still near their start.
STEPS = 200


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("actions") / "data"
    rc = main(["sim", "generate", "--out", str(out), "--scenes", "4", "--name", DATASET, "--image-size", "32", "32",
               "--excursion-prob", "0", "--test-fraction", "0.25", "--no-progress"])
    assert rc == 0
    return out


def _fixed_batch(config: RunConfig, count: int) -> dict[str, torch.Tensor]:
    from strnet.data.dataset import build_datasets

    dataset = build_datasets(config.datasets, config.sampling, "train")
    order = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(0)).tolist()
    samples = [s for s in (dataset[i] for i in order[: 4 * count]) if s["action_mask"] > 0][:count]
    keys = ("obs_image", "goal_image", "actions", "distance", "action_mask")
    return {k: torch.stack([s[k] for s in samples]) for k in keys}


def _endpoint_r2_after_training(config: RunConfig, data: dict[str, torch.Tensor]) -> float:
    torch.manual_seed(0)
    policy = build_policy_from_config(config.policy).train()
    torch.nn.init.constant_(policy.distance_output_layer().bias, initial_distance_bias(config))
    objective = build_objective(config)
    step = TrainingStep(policy, objective)
    optimizer = build_optimizer(policy, config.train)
    generator = torch.Generator().manual_seed(1)
    count = len(data["distance"])
    for _ in range(STEPS):
        rows = torch.randint(0, count, (16,), generator=generator)
        batch = {k: v[rows] for k, v in data.items()}
        draws = objective.draw(generator, 16)
        means = {k: v.mean() for k, v in objective.weights(batch, draws).items()}
        loss = step(batch, draws, means)["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    policy.eval()
    with torch.no_grad():
        cond = policy.encode(data["obs_image"], data["goal_image"], torch.zeros(count, dtype=torch.long))
        ends = policy.sample_from_cond(cond, 4, torch.Generator().manual_seed(2)).mean(dim=1)[:, -1]
    labels = data["actions"][:, -1, :2]
    return float(1 - (ends - labels).square().sum(1).mean() / (labels - labels.mean(0)).square().sum(1).mean())


@pytest.mark.slow
def test_recipe_action_range_lets_the_action_head_fit_its_labels(generated):
    raw = training_config("strnet", generated, QuickstartBudget())
    # The objective this gap was measured with (one noise draw, alpha 0.1, no mirroring, no action probe);
    # the test is about the action range alone.
    raw.update(alpha=0.1, noise_draws=1, flip_prob=0.0, aux_action_weight=0.0)
    recipe = RunConfig.from_mapping(raw)
    reference = RunConfig.from_mapping({**raw, "action_stats": {k: list(v) for k, v in DEFAULT_ACTION_STATS.items()}})
    data = _fixed_batch(recipe, 64)
    assert torch.allclose(data["actions"], _fixed_batch(reference, 64)["actions"])  # labels do not depend on the range
    r2_recipe = _endpoint_r2_after_training(recipe, data)
    r2_reference = _endpoint_r2_after_training(reference, data)
    print(f"end-point R^2 after {STEPS} steps: recipe range {r2_recipe:.3f}, reference range {r2_reference:.3f}")
    assert r2_recipe > r2_reference + 0.3
