"""Training configs, schedule, EMA, sampler and objective reductions (fast unit tests)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from strnet.config import make_policy_config
from strnet.data.config import POLICY_KEYS, SamplingConfig
from strnet.robot import RobotConfig
from strnet.training.config import RunConfig, TrainConfig, apply_overrides, load_run_config
from strnet.training.ema import EMA
from strnet.training.optim import lr_factor
from strnet.training.epoch_sampler import DistributedEpochSampler

REFERENCE = Path(__file__).resolve().parent / "data" / "reference_configs"


@pytest.mark.parametrize(("name", "arch", "lr", "alpha", "goal_mask_prob"), [
    ("strnetnew.yaml", "strnet", 1e-4, 1e-4, 0.5),
    ("nomad.yaml", "nomad", 1e-4, 1e-4, 0.5),
    ("vint.yaml", "vint", 5e-4, 0.5, 0.0),
])
def test_reference_yamls_load_unchanged(name, arch, lr, alpha, goal_mask_prob):
    config = load_run_config(REFERENCE / name)
    assert config.arch == arch
    # PyYAML reads `lr: 1e-4` as the string "1e-4"; it must become a float.
    assert config.train.lr == lr and config.train.alpha == alpha
    assert config.goal_mask_prob == goal_mask_prob
    assert config.train.use_wandb is True and config.train.scheduler == "cosine" and config.train.warmup_epochs == 4
    assert config.sampling.context_size == config.policy.context_size
    assert [d.name for d in config.datasets][0] == "recon"
    assert "gpu_ids" in config.ignored_keys()


def test_overrides_and_errors_name_the_key(tmp_path):
    raw = load_run_config(REFERENCE / "nomad.yaml").raw
    config = RunConfig.from_mapping(apply_overrides(raw, ["lr=3e-4", "batch_size=8", "datasets.recon.end_slack=5", "use_wandb=false"]))
    assert config.train.lr == 3e-4 and config.train.batch_size == 8 and config.datasets[0].end_slack == 5
    with pytest.raises(ValueError, match="learning_rate"):
        RunConfig.from_mapping({**raw, "learning_rate": 1e-3})
    with pytest.raises(ValueError, match="scheduler"):
        RunConfig.from_mapping({**raw, "scheduler": "plateau"})
    with pytest.raises(ValueError, match="batch_size"):
        RunConfig.from_mapping({**raw, "batch_size": 0})
    with pytest.raises(ValueError, match="goal_mask_prob"):
        RunConfig.from_mapping({**load_run_config(REFERENCE / "vint.yaml").raw, "goal_mask_prob": 0.5})
    with pytest.raises(ValueError, match="key=value"):
        apply_overrides(raw, ["lr"])
    with pytest.raises(ValueError, match="lr"):
        TrainConfig(lr="fast")


def test_schedule_warms_up_linearly_then_follows_a_cosine():
    total, warmup = 100, 10
    factors = [lr_factor(s, total, warmup, "cosine", 0.1) for s in range(total)]
    assert factors[:warmup] == pytest.approx([(s + 1) / warmup for s in range(warmup)])
    assert factors[warmup] == pytest.approx(1.0)
    assert factors[55] == pytest.approx(0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 45 / 90)))
    assert all(a >= b for a, b in zip(factors[warmup:], factors[warmup + 1:]))
    assert lr_factor(total, total, warmup, "cosine", 0.1) == pytest.approx(0.1)
    assert lr_factor(50, total, warmup, "constant", 0.0) == 1.0
    # A run scheduled over its time budget: the cosine follows the share of the budget spent, not the step.
    assert lr_factor(55, total, warmup, "cosine", 0.1, progress=0.5) == pytest.approx(0.1 + 0.9 * 0.5)
    assert lr_factor(5, total, warmup, "cosine", 0.1, progress=0.9) == pytest.approx(0.6)  # warm-up is counted in steps
    assert lr_factor(99, total, warmup, "cosine", 0.1, progress=0.0) == pytest.approx(1.0)


def test_ema_matches_diffusers_ema_model():
    from diffusers.training_utils import EMAModel

    torch.manual_seed(0)
    model = torch.nn.Linear(4, 3)
    ours = EMA(model, power=0.75)
    theirs = EMAModel(model.parameters(), use_ema_warmup=True, power=0.75, decay=0.9999)
    for _ in range(20):
        with torch.no_grad():
            for p in model.parameters():
                p.add_(torch.randn_like(p))
        ours.update(model)
        theirs.step(model.parameters())
    for (name, _), shadow in zip(model.named_parameters(), theirs.shadow_params):
        assert torch.allclose(ours.shadow[name], shadow, atol=1e-6), name


def test_sampler_ranks_split_each_global_batch_and_resume_mid_epoch():
    single = DistributedEpochSampler(23, 6, seed=3)
    assert single.steps_per_epoch == 3
    single.set_epoch(2)
    order = list(single)
    ranks = [DistributedEpochSampler(23, 6, rank=r, world_size=2, seed=3) for r in range(2)]
    for sampler in ranks:
        sampler.set_epoch(2)
    per_rank = [list(s) for s in ranks]
    for step in range(3):
        batch = order[6 * step: 6 * step + 6]
        assert per_rank[0][3 * step: 3 * step + 3] == batch[0::2]
        assert per_rank[1][3 * step: 3 * step + 3] == batch[1::2]
    single.set_epoch(2, start_step=2)
    assert list(single) == order[12:] and len(single) == 6
    single.set_epoch(3)
    assert list(single) != order
    with pytest.raises(ValueError, match="divisible"):
        DistributedEpochSampler(23, 5, world_size=2)


def test_goal_masked_samples_do_not_train_the_distance_head():
    from strnet import build_policy
    from strnet.training.objectives import DiffusionObjective

    torch.manual_seed(0)
    policy = build_policy("nomad", context_size=1, image_size=[32, 32]).eval()
    objective = DiffusionObjective(alpha=1.0, goal_mask_prob=0.5, num_train_timesteps=10, len_traj_pred=8)
    batch = {
        "obs_image": torch.randn(2, 6, 32, 32), "goal_image": torch.randn(2, 3, 32, 32),
        "actions": torch.cumsum(torch.ones(2, 8, 2), dim=1), "distance": torch.tensor([3, 50]),
        "action_mask": torch.tensor([1.0, 1.0]),
    }
    draws = objective.draw(torch.Generator().manual_seed(0), 2)
    draws["goal_mask"] = torch.tensor([0.0, 1.0])
    means = {k: v.mean() for k, v in objective.weights(batch, draws).items()}
    loss = objective(policy, batch, draws, means)
    # Only sample 0 (goal kept) enters the distance term: mean(err * w) / (mean(w) + 1e-2).
    with torch.no_grad():
        error = (policy.predict_distance(policy.encode(batch["obs_image"][:1], batch["goal_image"][:1], torch.zeros(1))) - 3) ** 2
    assert loss["dist_loss"].item() == pytest.approx(float(error) * 0.5 / (0.5 + 1e-2), rel=1e-5)


def test_the_policy_is_the_one_source_of_the_sampling_keys():
    """context_size, len_traj_pred, learn_angle and image_size are read from the policy's config, so a
    run that leaves them out samples with the architecture's values (ViNT: 5, 5, True, 85x64)."""
    raw = load_run_config(REFERENCE / "vint.yaml").raw
    for key in POLICY_KEYS:
        raw.pop(key, None)
    config = RunConfig.from_mapping(raw)
    expected = (5, 5, True, (85, 64))
    assert tuple(getattr(config.policy, k) for k in POLICY_KEYS) == expected
    assert tuple(getattr(config.sampling, k) for k in POLICY_KEYS) == expected
    # Without a policy object, the mapping's model_type names it.
    assert tuple(getattr(SamplingConfig.from_training_config(raw), k) for k in POLICY_KEYS) == expected


@pytest.mark.parametrize(("make", "message"), [
    (lambda: TrainConfig(batch_size=0), "TrainConfig: batch_size=0 is invalid; expected an integer >= 1"),
    (lambda: TrainConfig(alpha=2), r"TrainConfig: alpha=2 is invalid; expected a number in \[0.0, 1.0\]"),
    (lambda: SamplingConfig(flip_prob=2),
     r"SamplingConfig: flip_prob=2 is invalid; expected a number in \[0, 1\]"),
    (lambda: make_policy_config("nomad", context_size=-1),
     "NomadConfig: context_size=-1 is invalid; expected an integer >= 0"),
    (lambda: RobotConfig(max_w=0), "RobotConfig: max_w=0 is invalid; expected a positive number"),
])
def test_every_config_validates_in_one_style(make, message):
    with pytest.raises(ValueError, match=message):
        make()
