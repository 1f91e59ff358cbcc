"""The distance head learns: on 64 fixed samples of a small simulator dataset, an encoder + distance
head trained with the CPU recipe's trunk and start drives its training MSE below a tenth of the
mean-label MSE (the label variance) within 200 steps (measured: 0.022 x for NoMaD, 0.032 x for STRNet;
at 150 steps STRNet is still at 0.14 x).

Why it did not before (docs/design.md, "Why the distance heads learned nothing"): a head that starts
near 0 against labels of mean ~10 pulls the whole encoder towards a large constant output, and the
condition vector loses its dependence on the images. `distance_bias_init: auto` starts the head at
the middle of the label range; `trunk_norm: batch` keeps the trunks from normalising away how much
the current and goal images differ.
"""

from __future__ import annotations

import pytest
import torch
import yaml

from strnet.cli import main
from strnet.models.policy import build_policy_from_config
from strnet.quickstart import DATASET, QuickstartBudget, training_config
from strnet.training.config import RunConfig
from strnet.training.optim import build_optimizer
from strnet.training.trainer import initial_distance_bias

STEPS = 200


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("distance") / "data"
    rc = main(["sim", "generate", "--out", str(out), "--scenes", "4", "--name", DATASET, "--image-size", "32", "32",
               "--test-fraction", "0.25", "--no-progress"])
    assert rc == 0
    return out


def _samples(config: RunConfig, count: int):
    from strnet.data.dataset import build_datasets

    dataset = build_datasets(config.datasets, config.sampling, "train")
    order = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(0))[:count].tolist()
    samples = [dataset[i] for i in order]
    return (torch.stack([s["obs_image"] for s in samples]), torch.stack([s["goal_image"] for s in samples]),
            torch.stack([s["distance"] for s in samples]).float())


# STRNet with the reference's two graph blocks does not fit these 64 labels in 150 steps (training MSE
# 31.7 against a label variance of 32.4): the CPU recipe uses one block (docs/design.md).
RECIPE = {"strnet": {"gnn_layers": 1, "K_list": [8]}, "nomad": {}}


@pytest.mark.slow
@pytest.mark.parametrize("arch", sorted(RECIPE))
def test_distance_head_fits_labels_far_below_the_mean_label_mse(arch, generated):
    torch.manual_seed(0)
    raw = training_config(arch, generated, QuickstartBudget())
    raw.update(lr=1e-4, trunk_lr=None, obs_encoder="convnet-small", trunk_norm="batch", **RECIPE[arch])
    config = RunConfig.from_mapping(raw)
    obs, goal, distance = _samples(config, 64)
    label_variance = float(distance.var(unbiased=False))
    assert label_variance > 20  # labels spread over the range (1..20 and negatives)

    policy = build_policy_from_config(config.policy).train()
    torch.nn.init.constant_(policy.distance_output_layer().bias, initial_distance_bias(config))
    optimizer = build_optimizer(torch.nn.ModuleList([policy.vision_encoder, policy.dist_pred_net]), config.train)
    generator = torch.Generator().manual_seed(1)
    for _ in range(STEPS):
        rows = torch.randint(0, len(distance), (16,), generator=generator)
        prediction = policy.predict_distance(policy.encode(obs[rows], goal[rows])).squeeze(-1)
        loss = (prediction - distance[rows]).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    policy.eval()
    with torch.no_grad():
        mse = float((policy.predict_distance(policy.encode(obs, goal)).squeeze(-1) - distance).square().mean())
    print(f"{arch}: training distance MSE {mse:.3f}, mean-label MSE {label_variance:.3f}")
    assert mse < 0.1 * label_variance


def test_auto_bias_is_the_middle_of_the_label_range(generated):
    raw = training_config("strnet", generated, QuickstartBudget())
    assert initial_distance_bias(RunConfig.from_mapping(raw)) == pytest.approx(10.5)  # labels 1..20
    raw["distance_bias_init"] = "none"
    assert initial_distance_bias(RunConfig.from_mapping(raw)) is None
    raw["distance_bias_init"] = 4
    assert initial_distance_bias(RunConfig.from_mapping(raw)) == 4.0
    raw["distance_bias_init"] = "middle"
    with pytest.raises(ValueError, match="distance_bias_init='middle'"):
        RunConfig.from_mapping(raw)
    yaml.safe_dump(raw)  # the mapping stays YAML-writable (config.yaml next to every checkpoint)
