"""load_policy: reference-layout files with config.yaml, and training checkpoint folders."""

from __future__ import annotations

import copy

import pytest
import torch
import yaml

from strnet.loading import load_policy
from helpers.deploy import save_checkpoint, tiny_policy

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: torch on one thread in this module


def test_training_run_folder_keeps_every_weight(tmp_path):
    from strnet.training.checkpoint import save_checkpoint as save_training_checkpoint

    policy = copy.deepcopy(tiny_policy("strnet"))
    with torch.no_grad():
        policy.vision_encoder.goal_null_token.add_(1.0)  # our extension key must survive loading
    weights = {k: v.contiguous() for k, v in policy.state_dict().items()}
    ema = {k: v + 1 if v.is_floating_point() else v for k, v in weights.items()}
    save_training_checkpoint(tmp_path, 3, weights, ema, {"step": 3}, "model_type: strnet\n", policy.config.to_dict())
    for spec in (tmp_path, tmp_path / "checkpoints" / "step_000000003", tmp_path / "checkpoints" / "step_000000003" / "ema.safetensors"):
        loaded = load_policy(spec)
        assert loaded.config.image_size == (32, 32)
        for key, value in ema.items():
            assert torch.equal(loaded.state_dict()[key], value), key  # the EMA weights, as deployed
    with pytest.raises(ValueError, match="cannot be overridden"):
        load_policy(tmp_path, context_size=1)


def test_run_trained_without_ema_deploys_its_live_weights(tmp_path):
    from strnet.training.checkpoint import save_checkpoint as save_training_checkpoint

    policy = tiny_policy("nomad")
    weights = {k: v.contiguous() for k, v in policy.state_dict().items()}
    save_training_checkpoint(tmp_path, 2, weights, None, {"step": 2}, "model_type: nomad\nema: false\n", policy.config.to_dict())
    loaded = load_policy(tmp_path)
    assert all(torch.equal(loaded.state_dict()[k], v) for k, v in weights.items())


def test_reference_file_with_config_and_mismatch(tmp_path):
    checkpoint = save_checkpoint(tiny_policy("nomad"), tmp_path / "ckpt")
    assert load_policy(checkpoint).arch == "nomad"
    (tmp_path / "ckpt" / "config.yaml").write_text(yaml.safe_dump({"model_type": "vint"}))
    with pytest.raises(ValueError, match="declares model 'vint'"):
        load_policy(checkpoint)
