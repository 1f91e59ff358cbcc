"""Every registered policy and ablation: shapes, finiteness, gradients, config variety."""

from __future__ import annotations

import pytest
import torch

import strnet
from strnet.models.policy import list_policies

# Small images keep the suite fast; the trunks accept any size >= 32.
SMALL = {"image_size": [48, 40]}
VARIANTS = [(arch, {}) for arch in list_policies()] + [
    ("strnet", {"spatial_aggregation": False}),
    ("strnet", {"temporal_fusion": False}),
    ("strnet", {"spatial_aggregation": False, "temporal_fusion": False}),
    ("nomad", {"context_size": 0}),
] + [(arch, {"obs_encoder": trunk}) for arch in list_policies() for trunk in ("convnet-small", "convnet-tiny", "convnet-small-2x2")] + [
    (arch, {"obs_encoder": "convnet-small", "trunk_norm": norm}) for arch in list_policies() for norm in ("batch", "group")
] + [("nomad", {"trunk_norm": "batch"})] + [
    (arch, {"obs_encoder": "convnet-small", "goal_frames": 2}) for arch in list_policies()
]


def _inputs(policy, batch=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    width, height = policy.config.image_size
    obs = torch.randn(batch, 3 * (policy.config.context_size + 1), height, width, generator=g)
    goal = torch.randn(batch, 3, height, width, generator=g)
    return obs, goal


def test_registry_lists_the_four_architectures():
    assert list_policies() == ["navibridger", "nomad", "strnet", "vint"]
    with pytest.raises(KeyError, match="unknown policy 'nomda'"):
        strnet.build_policy("nomda")


@pytest.mark.parametrize("arch, overrides", VARIANTS, ids=lambda v: str(v))
def test_shapes_finite_and_every_parameter_gets_a_gradient(arch, overrides):
    torch.manual_seed(0)
    policy = strnet.build_policy(arch, **SMALL, **overrides).train()
    # Stochastic depth may drop a whole trunk block for the batch, which legitimately zeroes its
    # gradient; switch it off so that an all-zero gradient can only mean a disconnected parameter.
    for trunk in [m for m in policy.modules() if hasattr(m, "_global_params")]:
        trunk._global_params = trunk._global_params._replace(drop_connect_rate=0.0)
    obs, goal = _inputs(policy)
    cfg = policy.config
    if arch == "vint":
        distance, actions = policy(obs, goal)
        assert distance.shape == (3, 1) and actions.shape == (3, cfg.len_traj_pred, 4)
        loss = distance.square().mean() + actions.square().mean()
    else:
        mask = torch.tensor([0, 1, 0])
        cond = policy.encode(obs, goal, mask)
        assert cond.shape == (3, cfg.encoding_size)
        sample = torch.randn(3, cfg.len_traj_pred, 2)
        noise = policy.predict_noise(sample, torch.tensor([0, 4, 9]), cond)
        distance = policy.predict_distance(cond)
        assert noise.shape == sample.shape and distance.shape == (3, 1)
        loss = noise.square().mean() + distance.square().mean()
        if hasattr(policy, "predict_states"):  # NaviBridger's states head (trained with the handcraft prior)
            loss = loss + sum(t.square().mean() for t in policy.predict_states(cond))
    assert torch.isfinite(loss)
    loss.backward()
    no_grad = [n for n, p in policy.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert no_grad == []
    # A single-output-channel 1x1 conv followed by BatchNorm in training mode (STRNet's one-channel
    # maps): BN removes its scale and shift, so the conv's scalar weight and bias get a zero gradient
    # up to rounding by construction. Every other parameter must get a non-zero gradient.
    invariant = lambda n, p: p.numel() == 1 and n.endswith((".0.weight", ".0.bias"))  # noqa: E731
    zero = [n for n, p in policy.named_parameters() if p.grad.abs().sum() == 0 and not invariant(n, p)]
    assert zero == [], f"parameters with an all-zero gradient: {zero}"


@pytest.mark.parametrize("arch", list_policies())
def test_sample_actions_shape_and_seeded_determinism(arch):
    policy = strnet.build_policy(arch, **SMALL).eval()
    obs, goal = _inputs(policy, batch=2)
    a = policy.sample_actions(obs, goal, num_samples=4, generator=torch.Generator().manual_seed(3))
    b = policy.sample_actions(obs, goal, num_samples=4, generator=torch.Generator().manual_seed(3))
    assert a.shape == (2, 4, policy.config.len_traj_pred, 2)
    assert torch.isfinite(a).all()
    torch.testing.assert_close(a, b, atol=0, rtol=0)


@pytest.mark.parametrize(
    "overrides",
    [
        {"context_size": 5, "gnn_layers": 3, "K_list": [4, 2, 1], "image_size": [64, 48]},
        {"context_size": 1, "gnn_layers": 1, "K_list": [16], "encoding_size": 64, "down_dims": [32, 64]},
        {"context_size": 0, "gnn_layers": 4, "K_list": [8, 4, 2, 1], "len_traj_pred": 4, "encoding_size": 1024},
    ],
    ids=["ctx5-3layers", "ctx1-D64", "ctx0-4layers-D1024"],
)
def test_strnet_any_valid_config(overrides):
    policy = strnet.build_policy("strnet", **{"image_size": [40, 40], **overrides}).eval()
    obs, goal = _inputs(policy, batch=2)
    cond = policy.encode(obs, goal)
    assert cond.shape == (2, policy.config.encoding_size) and torch.isfinite(cond).all()
    waypoints = policy.sample_actions(obs, goal, num_samples=2, generator=torch.Generator().manual_seed(0))
    assert waypoints.shape == (2, 2, policy.config.len_traj_pred, 2)


def test_goal_image_of_another_size_is_resized_for_strnet():
    policy = strnet.build_policy("strnet", image_size=[48, 48]).eval()
    obs, _ = _inputs(policy, batch=1)
    goal = torch.randn(1, 3, 64, 64)
    assert policy.encode(obs, goal).shape == (1, 256)


def test_nomad_without_history_and_vint_options():
    nomad = strnet.build_policy("nomad", context_size=0, mha_num_attention_heads=8, image_size=[40, 40]).eval()
    obs, goal = _inputs(nomad, batch=2)
    assert nomad.encode(obs, goal, torch.tensor([1, 1])).shape == (2, 256)
    vint = strnet.build_policy("vint", late_fusion=True, learn_angle=False, context_size=2, image_size=[40, 40]).eval()
    obs, goal = _inputs(vint, batch=2)
    distance, actions = vint(obs, goal)
    assert actions.shape == (2, 5, 2) and distance.shape == (2, 1)
    with pytest.raises(ValueError, match="ViNT cannot mask the goal"):
        vint.encode(obs, goal, torch.tensor([1, 0]))


def test_vint_angles_are_unit_vectors_and_positions_cumulative():
    vint = strnet.build_policy("vint", image_size=[40, 40]).eval()
    obs, goal = _inputs(vint, batch=2)
    with torch.no_grad():
        cond = vint.encode(obs, goal)
        raw = vint.action_predictor(cond).reshape(2, 5, 4)
        _, actions = vint(obs, goal)
    torch.testing.assert_close(actions[..., 2:].norm(dim=-1), torch.ones(2, 5))
    torch.testing.assert_close(actions[..., :2], raw[..., :2].cumsum(dim=1))


def test_unknown_trunk_is_a_clear_error():
    with pytest.raises(ValueError, match="obs_encoder='resnet-9'.*convnet-small"):
        strnet.build_policy("nomad", obs_encoder="resnet-9")


@pytest.mark.parametrize("arch", list_policies())
def test_light_trunk_replaces_both_trunks(arch):
    from strnet.models.trunks import SmallConvTrunk, trunk_modules

    policy = strnet.build_policy(arch, obs_encoder="convnet-small", **SMALL)
    trunks = trunk_modules(policy)
    assert len(trunks) == 2 and all(isinstance(t, SmallConvTrunk) for t in trunks)
    assert sum(p.numel() for t in trunks for p in t.parameters()) < 3_000_000


def test_the_grid_trunk_keeps_the_quadrants_apart():
    from strnet.models.trunks import SmallConvTrunk, build_trunk

    grid = build_trunk("convnet-small-2x2", 3, group_norm=True, dropout=False).eval()
    assert grid.num_features == 4 * SmallConvTrunk(3).num_features == 1024
    with torch.no_grad():
        assert grid(torch.randn(2, 3, 64, 48)).shape == (2, 1024)
    too_small = r"2 x 2 grid needs a last map of at least that size \(images above 16 pixels a side\), got \(16, 16\) pixels, a \(1, 1\) map"
    with pytest.raises(ValueError, match=too_small):
        grid(torch.randn(1, 3, 16, 16))
    # the pooling alone, on hand-made maps: the open side on the left, or on the right
    grid.features, pooled = torch.nn.Identity(), SmallConvTrunk(1).eval()
    pooled.features = torch.nn.Identity()
    left = torch.zeros(1, 1, 4, 4)
    left[..., :2] = 1.0
    right = left.flip(-1)
    assert grid(left).tolist() == [[1.0, 0.0, 1.0, 0.0]] and grid(right).tolist() == [[0.0, 1.0, 0.0, 1.0]]
    assert pooled(left).tolist() == pooled(right).tolist() == [[0.5]]  # global pooling cannot tell them apart


@pytest.mark.parametrize("arch, reference", [("strnet", torch.nn.GroupNorm), ("nomad", torch.nn.GroupNorm), ("vint", torch.nn.BatchNorm2d)])
def test_trunk_norm_defaults_to_the_reference_and_can_be_swapped(arch, reference):
    def norms(policy):
        from strnet.models.trunks import trunk_modules

        return {type(m) for t in trunk_modules(policy) for m in t.modules() if isinstance(m, (torch.nn.GroupNorm, torch.nn.BatchNorm2d))}

    assert norms(strnet.build_policy(arch, **SMALL)) == {reference}
    other = torch.nn.BatchNorm2d if reference is torch.nn.GroupNorm else torch.nn.GroupNorm
    assert norms(strnet.build_policy(arch, trunk_norm="batch" if other is torch.nn.BatchNorm2d else "group", **SMALL)) == {other}
    with pytest.raises(ValueError, match="trunk_norm='layer'"):
        strnet.build_policy(arch, trunk_norm="layer")
