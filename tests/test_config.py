"""Policy configs: reference YAML files load unchanged; bad values fail before any compute."""

from __future__ import annotations

import dataclasses

import pytest
from conftest import TEST_DATA

import strnet
from strnet.config import StrnetConfig, make_policy_config, policy_config_from_yaml, read_yaml

CONFIGS = TEST_DATA / "reference_configs"


@pytest.mark.parametrize(
    "name, arch, expected",
    [
        ("strnetnew.yaml", "strnet", {"context_size": 3, "gnn_layers": 2, "K_list": [8, 4, 2, 1], "encoding_size": 256}),
        ("nomad.yaml", "nomad", {"context_size": 3, "mha_num_attention_layers": 4, "encoding_size": 256}),
        ("vint.yaml", "vint", {"context_size": 5, "obs_encoding_size": 512, "len_traj_pred": 5, "learn_angle": True}),
    ],
)
def test_reference_yaml_files_load_unchanged(name, arch, expected):
    config = policy_config_from_yaml(CONFIGS / name)
    assert config.arch == arch
    for key, value in expected.items():
        assert getattr(config, key) == value
    policy = strnet.build_policy_from_yaml(CONFIGS / name)
    assert policy.arch == arch


@pytest.mark.parametrize(
    "arch, overrides, message",
    [
        ("strnet", {"encoding_size": 200}, "encoding_size=200"),
        ("strnet", {"gnn_layers": 3, "K_list": [8, 4]}, "K_list"),
        ("strnet", {"context_size": -1}, "context_size=-1"),
        ("strnet", {"len_traj_pred": 6}, "len_traj_pred=6"),
        ("strnet", {"temporal_method": "lstm"}, "temporal_method='lstm'"),
        ("nomad", {"mha_num_attention_heads": 3}, "mha_num_attention_heads=3"),
        ("nomad", {"learn_angle": True}, "learn_angle=True"),
        ("nomad", {"gnn_layers": 2}, "has no key"),
        ("vint", {"image_size": [16, 16]}, "image_size"),
        ("strnet", {"action_stats": {"min": [1, 1], "max": [0, 2]}}, "action_stats"),
    ],
)
def test_bad_values_are_rejected_with_the_key(arch, overrides, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[")):
        make_policy_config(arch, **overrides)


def test_unknown_model_type(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("model_type: gnm\ncontext_size: 3\n")
    with pytest.raises(ValueError, match="model_type='gnm'"):
        policy_config_from_yaml(path)
    with pytest.raises(FileNotFoundError, match="missing.yaml"):
        policy_config_from_yaml(tmp_path / "missing.yaml")


def _block_ks(policy):
    return [block.mr_conv.scale_weights.numel() for block in policy.vision_encoder.st_gnn]


def test_a_longer_k_list_than_layers_is_accepted_everywhere():
    """strnetnew.yaml lists K_list [8, 4, 2, 1] with gnn_layers 2; the reference builds block i with K_list[i]."""
    from strnet.models.official import CheckpointError, official_state_dict
    from strnet.training.config import load_run_config

    path = CONFIGS / "strnetnew.yaml"
    assert make_policy_config("strnet", gnn_layers=2, K_list=[8, 4, 2, 1]).K_list == [8, 4, 2, 1]
    assert _block_ks(strnet.build_policy("strnet", gnn_layers=2, K_list=[8, 4, 2, 1])) == [8, 4]
    assert _block_ks(strnet.build_policy_from_yaml(path)) == [8, 4]
    assert load_run_config(path).policy.K_list == [8, 4, 2, 1]

    # load_official with the YAML's model keys, unchanged: the file's two blocks have K 8 and 4.
    yaml_config = {k: v for k, v in read_yaml(path).items() if k in {f.name for f in dataclasses.fields(StrnetConfig)}}
    assert yaml_config["K_list"] == [8, 4, 2, 1] and yaml_config["gnn_layers"] == 2
    state = official_state_dict(strnet.build_policy("strnet", gnn_layers=2, K_list=[8, 4]))
    policy = strnet.load_official(state, arch="strnet", **yaml_config)
    assert policy.config.K_list == [8, 4, 2, 1] and _block_ks(policy) == [8, 4]

    # A list that disagrees with the file's K values, or is shorter than its layers, is still an error.
    with pytest.raises(CheckpointError, match=r"K_list=\[4, 8, 2, 1\] was given, but the file has K_list=\[8, 4\]"):
        strnet.load_official(state, K_list=[4, 8, 2, 1])
    with pytest.raises(CheckpointError, match=r"K_list=\[8\] was given"):
        strnet.load_official(state, K_list=[8])
    with pytest.raises(ValueError, match=r"K_list=\[8\] is invalid; expected at least gnn_layers=2"):
        strnet.build_policy("strnet", gnn_layers=2, K_list=[8])
