"""load_policy: reference-layout files with config.yaml, and training checkpoint folders."""

from __future__ import annotations

import copy

import pytest
import torch
import yaml

from strnet.deploy.backend import load_policy
from test_deploy_support import one_thread, save_checkpoint, tiny_policy  # noqa: F401 (autouse fixture)


def test_training_folder_keeps_every_weight(tmp_path):
    from safetensors.torch import save_file

    policy = copy.deepcopy(tiny_policy("strnet"))
    with torch.no_grad():
        policy.vision_encoder.goal_null_token.add_(1.0)  # our extension key must survive the official loader
    save_file({k: v.contiguous() for k, v in policy.state_dict().items()}, str(tmp_path / "model.safetensors"))
    config = {k: v for k, v in policy.config.to_dict().items() if k != "arch"}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump({"model_type": "strnet", **config, "lr": 1e-4}))
    loaded = load_policy(tmp_path)
    assert loaded.config.image_size == (32, 32)
    for key, value in policy.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key


def test_reference_file_with_config_and_mismatch(tmp_path):
    checkpoint = save_checkpoint(tiny_policy("nomad"), tmp_path / "ckpt")
    assert load_policy(checkpoint).arch == "nomad"
    (tmp_path / "ckpt" / "config.yaml").write_text(yaml.safe_dump({"model_type": "vint"}))
    with pytest.raises(ValueError, match="declares model 'vint'"):
        load_policy(checkpoint)
