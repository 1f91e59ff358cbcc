"""`goal_frames`: the goal trunk sees the newest frames stacked before the goal image, on every path
that builds a goal token (the policy's encode, the navigator's cached tokens, offline localisation)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import strnet
from strnet.deploy.backend import TorchBackend
from strnet.deploy.navigator import Navigator, NavigatorConfig
from strnet.deploy.topomap import Topomap
from helpers.deploy import TINY, frames

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: torch on one thread in this module

ARCHS = ["strnet", "nomad", "vint", "navibridger"]


def _policy(arch: str, goal_frames: int):
    torch.manual_seed(0)
    config = TINY.get(arch, TINY["nomad"])
    return strnet.build_policy(arch, obs_encoder="convnet-small", goal_frames=goal_frames, **config).eval()


def _first_conv(module: torch.nn.Module) -> torch.nn.Conv2d:
    return next(m for m in module.modules() if isinstance(m, torch.nn.Conv2d))


@pytest.mark.parametrize("arch", ARCHS)
def test_the_goal_trunk_reads_the_newest_frames(arch):
    policy = _policy(arch, goal_frames=2)
    _, goal_trunk = policy.trunks()
    assert _first_conv(goal_trunk).in_channels == 9  # two frames and the goal
    assert _first_conv(_policy(arch, goal_frames=1).trunks()[1]).in_channels == 6  # the reference's
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(2, 9, 32, 32, generator=g)  # context_size 2: three frames, oldest first
    goal = torch.randn(2, 3, 32, 32, generator=g)
    other_previous = obs.clone()
    other_previous[:, 3:6] = torch.randn(2, 3, 32, 32, generator=g)
    with torch.no_grad():
        tokens = policy.encode_goals(obs[:, 3:], goal)
        assert tokens.shape == (2, policy.token_size)
        # The previous frame changes the goal token; the oldest frame, outside the two, does not.
        assert not torch.allclose(tokens, policy.encode_goals(other_previous[:, 3:], goal))
        other_oldest = obs.clone()
        other_oldest[:, :3] = 0
        torch.testing.assert_close(policy.encode_goals(other_oldest[:, 3:], goal), tokens)
        # encode composes the factorised steps with the same frames.
        b = obs.shape[0]
        obs_tokens = policy.encode_observations(obs.reshape(b * 3, 3, 32, 32)).reshape(b, 3, -1)
        torch.testing.assert_close(policy.encode(obs, goal), policy.fuse(obs_tokens, tokens), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
def test_navigator_cached_tokens_equal_the_reference_encode(arch):
    policy = _policy(arch, goal_frames=3)
    topomap = Topomap.from_frames(frames(5, seed=2))
    runs = {}
    for mode in ("cached", "reference"):
        navigator = Navigator(TorchBackend(policy), NavigatorConfig(radius=1, mode=mode), seed=7)
        navigator.reset(topomap, start_node=1)
        runs[mode] = [navigator.step(frame) for frame in frames(4, seed=1)]
    for a, r in zip(runs["cached"], runs["reference"]):
        if a.ready:
            np.testing.assert_allclose(a.distances, r.distances, atol=1e-4)
            np.testing.assert_allclose(a.trajectories, r.trajectories, atol=1e-4)
    assert sum(d.ready for d in runs["cached"]) == 2


@pytest.mark.parametrize("overrides, message", [
    ({"goal_frames": 0}, "goal_frames=0"),
    ({"goal_frames": 4, "context_size": 2}, "at most context_size \\+ 1 = 3"),
    ({"goal_frames": 1.5}, "goal_frames=1.5"),
])
def test_bad_goal_frames_are_refused(overrides, message):
    with pytest.raises(ValueError, match=message):
        strnet.build_policy("strnet", **overrides)


def test_vint_late_fusion_takes_one_frame():
    with pytest.raises(ValueError, match="goal_frames=2.*late_fusion"):
        strnet.build_policy("vint", late_fusion=True, goal_frames=2)


@pytest.mark.slow  # ~50 s: five graphs through the ONNX exporter
def test_onnx_export_carries_the_stacked_goal_trunk(tmp_path):
    from strnet.deploy.onnx_backend import OnnxBackend
    from strnet.deploy.onnx_export import export_onnx

    policy = _policy("vint", goal_frames=2)  # the lightest export: no diffusion graphs
    export_onnx(policy, tmp_path / "graphs", optimize=False)
    onnx, torch_backend = OnnxBackend(tmp_path / "graphs"), TorchBackend(policy)
    assert onnx.goal_frames == torch_backend.goal_frames == 2
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((3, 9, 32, 32)).astype(np.float32)
    goal = rng.standard_normal((3, 3, 32, 32)).astype(np.float32)
    np.testing.assert_allclose(onnx.encode(obs, goal, None), torch_backend.encode(obs, goal, None), atol=1e-4)
