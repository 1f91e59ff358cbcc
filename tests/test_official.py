"""Official checkpoint layouts: load, infer, refuse clearly, save again exactly."""

from __future__ import annotations

import sys
import types

import pytest
import torch

import strnet
from strnet.models import golden
from strnet.models.official import CheckpointError, official_state_dict

# The reference key layouts, in the reference trainers' order, as the shipped golden fixtures record them.
DEFAULT_FIXTURE = {"strnet": "strnet_default", "nomad": "nomad_default", "vint": "vint_default"}


def _keys(arch):
    return golden.read_golden(DEFAULT_FIXTURE[arch]).keys


def _random_state(keys, seed=0):
    g = torch.Generator().manual_seed(seed)
    state = {}
    for key, shape, dtype in keys:
        if dtype == "int64":
            state[key] = torch.zeros(shape, dtype=torch.int64)
        elif key.endswith("running_var"):
            state[key] = torch.rand(shape, generator=g) + 0.5
        else:
            state[key] = torch.randn(shape, generator=g) * 0.05
    return state


@pytest.mark.parametrize("arch", ["strnet", "nomad", "vint"])
def test_fixture_key_layout_loads_and_saves_identically(tmp_path, arch):
    keys = _keys(arch)
    state = _random_state(keys)
    policy = strnet.load_official(state, arch=arch)
    assert not policy.training
    written = official_state_dict(policy)
    assert [k for k, _, _ in keys] == list(written), "saved keys must be the reference keys in the reference order"
    assert all(list(written[k].shape) == shape for k, shape, _ in keys)
    path = strnet.save_official(policy, tmp_path / f"{arch}.pth")
    reloaded = torch.load(path, weights_only=True)
    for key in state:
        assert torch.equal(reloaded[key], state[key]), key  # atol 0, unused keys included
    again = strnet.load_official(path)
    for (k1, v1), (k2, v2) in zip(policy.state_dict().items(), again.state_dict().items()):
        assert k1 == k2 and torch.equal(v1, v2)


def test_unused_reference_keys_are_not_parameters():
    policy = strnet.load_official(_random_state(_keys("nomad")))
    names = [n for n, _ in policy.named_parameters()]
    assert not any("_fc." in n or "sa_layer" in n for n in names)


def test_wrapped_prefixed_and_ema_files(tmp_path):
    fixture = golden.read_golden("strnet_default")
    state = golden.regenerate_state_dict(fixture.keys, fixture.seed("weight"))
    inputs = golden.regenerate_inputs(fixture)
    wrapped = {"model": {f"module.{k}": v for k, v in state.items()}, "epoch": 3}
    torch.save(wrapped, tmp_path / "ema_3.pth")
    policy = strnet.load_official(tmp_path / "ema_3.pth", arch="strnet")
    with torch.no_grad():
        cond = policy.encode(inputs["obs_img"], inputs["goal_img"])
    torch.testing.assert_close(cond, fixture.tensors["output.vision_encoder"], atol=1e-4, rtol=1e-4)


def test_inferred_config_from_other_reference_configs():
    source = strnet.build_policy("strnet", context_size=5, gnn_layers=3, K_list=[4, 2, 1], encoding_size=64, down_dims=[32, 64, 128])
    state = official_state_dict(source)
    policy = strnet.load_official(state, arch="strnet", image_size=[64, 48])
    cfg = policy.config
    assert (cfg.context_size, cfg.gnn_layers, cfg.K_list, cfg.encoding_size, cfg.down_dims) == (5, 3, [4, 2, 1], 64, [32, 64, 128])
    obs = torch.randn(1, 18, 48, 64)
    goal = torch.randn(1, 3, 48, 64)
    with torch.no_grad():
        torch.testing.assert_close(policy.encode(obs, goal), source.eval().encode(obs, goal), atol=0, rtol=0)
    nomad = strnet.load_official(official_state_dict(strnet.build_policy("nomad", context_size=0, mha_num_attention_layers=2)))
    assert nomad.config.context_size == 0 and nomad.config.mha_num_attention_layers == 2
    ablation = strnet.load_official(official_state_dict(strnet.build_policy("strnet", temporal_fusion=False)))
    assert ablation.config.temporal_fusion is False and ablation.config.spatial_aggregation is True


def test_contradicting_override_is_an_error():
    state = _random_state(_keys("strnet"))
    with pytest.raises(CheckpointError, match="context_size=5 was given, but the file has context_size=3"):
        strnet.load_official(state, arch="strnet", context_size=5)
    with pytest.raises(CheckpointError, match="asked for arch='nomad', but the file is a strnet checkpoint"):
        strnet.load_official(state, arch="nomad")


def test_missing_unexpected_and_mismatched_keys_are_named():
    state = _random_state(_keys("nomad"))
    broken = dict(state)
    del broken["noise_pred_net.final_conv.1.bias"]
    broken["vision_encoder.extra.weight"] = torch.zeros(3)
    broken["dist_pred_net.network.0.weight"] = torch.zeros(32, 256)
    with pytest.raises(CheckpointError) as info:
        strnet.load_official(broken)
    message = str(info.value)
    assert "missing noise_pred_net.final_conv.1.bias (expected shape (2,))" in message
    assert "unexpected vision_encoder.extra.weight (shape (3,))" in message
    assert "shape of dist_pred_net.network.0.weight: expected (64, 256), found (32, 256)" in message
    assert "looks like nomad" in message


def test_not_a_checkpoint(tmp_path):
    path = tmp_path / "notes.pth"
    path.write_text("hello")
    with pytest.raises(CheckpointError, match="notes.pth"):
        strnet.load_official(path)
    with pytest.raises(FileNotFoundError, match="absent.pth"):
        strnet.load_official(tmp_path / "absent.pth")
    with pytest.raises(CheckpointError, match="not a STRNet, NoMaD, ViNT or NaviBridger checkpoint"):
        strnet.load_official({"foo.weight": torch.zeros(1)})


def _pickled_vint_checkpoint(path, state):
    """A file like the reference ViNT trainer writes: a whole module object under "model"."""
    module_name = "vint_train_reference_models"
    fake = types.ModuleType(module_name)

    class ViNTReference(torch.nn.Module):
        pass

    ViNTReference.__module__ = module_name
    ViNTReference.__qualname__ = "ViNTReference"
    fake.ViNTReference = ViNTReference
    sys.modules[module_name] = fake
    try:
        model = ViNTReference()
        donor = strnet.load_official(state)
        for name, child in donor.named_children():
            model.add_module(name, child)
        torch.save({"epoch": 7, "model": model, "optimizer": None, "scheduler": None, "avg_total_test_loss": 1.0}, path)
    finally:
        del sys.modules[module_name]  # the reference code is not importable when we load


def test_vint_pickled_module_needs_trust(tmp_path):
    state = _random_state(_keys("vint"))
    path = tmp_path / "vint.pth"
    _pickled_vint_checkpoint(path, state)
    with pytest.raises(CheckpointError, match="trust_pickle=True"):
        strnet.load_official(path, arch="vint")
    policy = strnet.load_official(path, arch="vint", trust_pickle=True)
    for key, value in policy.state_dict().items():
        assert torch.equal(value, state[key]), key
    assert policy.config.len_traj_pred == 5 and policy.config.learn_angle


def test_every_navigation_policy_registers_its_official_layout():
    """Detection and inference come from each architecture's registration, not a table in official.py:
    a freshly built policy's official state dict is detected as its architecture and its inferred
    config matches the one it was built with."""
    from helpers.deploy import TINY, tiny_policy

    from strnet.models.official import OFFICIAL_LAYOUTS, detect_arch, infer_config
    from strnet.models.policy import list_policies

    assert [name for name, _ in OFFICIAL_LAYOUTS.items()] == ["strnet", "nomad", "vint", "navibridger"]
    for arch in list_policies():
        if arch not in TINY:
            continue
        policy = tiny_policy(arch)
        state = official_state_dict(policy)
        assert detect_arch(state) == arch
        for key, value in infer_config(state, arch).items():
            built = getattr(policy.config, key)
            # K_list: the weights hold the first gnn_layers values (the config may list more, as the reference's).
            assert (built[: len(value)] if key == "K_list" else built) == value, (arch, key)
