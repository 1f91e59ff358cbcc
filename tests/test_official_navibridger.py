"""NaviBridger checkpoints in the reference layouts: the policy file (651 keys, `module.` prefixes, EMA
files) and the separate cVAE prior file `{"net", "ema"}`, both loaded strictly and written back exactly."""

from __future__ import annotations

import pytest
import torch

import strnet
from strnet.models import golden
from strnet.models.navibridger import ConditionalVAE, read_cvae_checkpoint, save_cvae_checkpoint
from strnet.models.official import CheckpointError, official_state_dict

SMALL = [48, 40]


def _state(seed=0):
    keys = golden.read_golden("navibridger_gaussian_default").keys
    g = torch.Generator().manual_seed(seed)
    return {key: torch.randn(shape, generator=g) * 0.05 for key, shape, _ in keys}, keys


def test_policy_file_round_trip(tmp_path):
    state, keys = _state()
    policy = strnet.load_official(state, arch="navibridger", prior="handcraft")
    assert policy.prior.name == "handcraft" and policy.config.class_num == 5
    written = official_state_dict(policy)
    assert list(written) == [k for k, _, _ in keys]  # reference keys, reference order, unused ones included
    path = strnet.save_official(policy, tmp_path / "navibridge.pth")
    reloaded = torch.load(path, weights_only=True)
    assert all(torch.equal(reloaded[k], state[k]) for k in state)  # atol 0
    again = strnet.load_official(path)  # the file is the same for every prior; gaussian is the default
    assert again.arch == "navibridger" and again.prior.name == "gaussian"
    assert all(torch.equal(a, b) for a, b in zip(policy.state_dict().values(), again.state_dict().values()))


def test_data_parallel_prefix_and_ema_file(tmp_path):
    state, _ = _state(1)
    torch.save({f"module.{k}": v for k, v in state.items()}, tmp_path / "ema_7.pth")
    policy = strnet.load_official(tmp_path / "ema_7.pth", arch="navibridger")
    assert torch.equal(policy.states_pred_net.network[4].bias, state["states_pred_net.network.4.bias"])
    with pytest.raises(CheckpointError, match="asked for arch='nomad', but the file is a navibridger checkpoint"):
        strnet.load_official(state, arch="nomad")


def test_missing_states_head_key_is_named():
    state, _ = _state()
    del state["states_pred_net.network.2.bias"]
    with pytest.raises(CheckpointError, match=r"missing states_pred_net\.network\.2\.bias"):
        strnet.load_official(state, arch="navibridger")


def test_cvae_prior_file_round_trip_and_strict_loading(tmp_path):
    state, _ = _state()
    source = strnet.build_policy("navibridger", prior_policy="cvae", image_size=SMALL)
    net = source.prior.module
    path = save_cvae_checkpoint(net, tmp_path / "cvae.pth", ema_updates=3)
    stored = torch.load(path, weights_only=True)
    assert set(stored) == {"net", "ema"} and stored["ema"]["num_updates"] == 3
    assert list(stored["net"]) == [f"{part}.model.{i}.{p}" for part in ("encoder", "decoder") for i in (0, 2, 4, 6) for p in ("weight", "bias")]
    policy = strnet.load_official(state, arch="navibridger", prior="cvae", prior_checkpoint=path, image_size=SMALL)
    assert policy.config.prior_checkpoint == str(path)
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), policy.prior.module.state_dict().values()))
    assert all(not p.requires_grad for p in policy.prior.module.parameters())
    assert not any(k.startswith("prior") for k in policy.state_dict())  # not part of the policy file
    # A cVAE made for other images (a different first layer) is refused with the shapes named.
    with pytest.raises(ValueError, match=r"shape of encoder\.model\.0\.weight"):
        strnet.load_official(state, arch="navibridger", prior="cvae", prior_checkpoint=path, image_size=[40, 40])
    with pytest.raises(CheckpointError, match="belong to NaviBridger"):
        strnet.load_official(_nomad_state(), prior="cvae")
    assert read_cvae_checkpoint({"module." + k: v for k, v in stored["net"].items()}).keys() == stored["net"].keys()


def _nomad_state():
    return official_state_dict(strnet.build_policy("nomad", image_size=SMALL))


def test_cvae_follows_the_policy_device_and_mode():
    policy = strnet.build_policy("navibridger", prior_policy="cvae", image_size=SMALL).double()
    assert policy.prior.module.decoder.model[0].weight.dtype == torch.float64
    policy.train()
    assert policy.training and not policy.prior.module.training
    assert isinstance(policy.prior.module, ConditionalVAE)
