"""NaviBridger in the deployment path: the cached bridge sampler (FiLM biases once per control step, matrix-product
convolutions, traced UNet) computes the policy's own sampler's trajectories with the same draws, for every prior;
the torch backend hands the context frames to the cVAE prior; a cVAE-prior NaviBridger drives a closed-loop
episode of `strnet bench`'s runner, seeded, through the Navigator (frame features cached as for every policy)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import strnet
from strnet.deploy.backend import TorchBackend
from strnet.deploy.cached_sampler import CachedBridgeSampler
from strnet.deploy.navigator import Navigator, NavigatorConfig

SMALL = dict(image_size=[32, 32], context_size=2, obs_encoder="convnet-small", down_dims=[16, 32], encoding_size=64,
             mha_num_attention_heads=2, mha_num_attention_layers=1)


def small_policy(prior: str):
    torch.manual_seed(0)
    return strnet.build_policy("navibridger", prior_policy=prior, **SMALL).eval()


@pytest.mark.parametrize("prior", ["gaussian", "handcraft", "cvae"])
def test_cached_bridge_sampler_equals_the_policy_sampler(prior):
    policy = small_policy(prior)
    sampler = CachedBridgeSampler(policy)
    g = torch.Generator().manual_seed(4)
    cond = torch.randn(1, 64, generator=g)
    frames = torch.randn(1, 9, 32, 32, generator=g)
    assert len(policy.sampler_sigmas()) == 2 * policy.config.num_diffusion_iters  # sigma_i, sigma_hat_i; Heun ends repeat sigma_i
    for num_samples in (4, 3, 4):
        ours = sampler.sample(cond, num_samples, torch.Generator().manual_seed(5), obs_img=frames)
        reference = policy.sample_from_cond(cond, num_samples, torch.Generator().manual_seed(5), obs_img=frames)[0]
        assert ours.shape == (num_samples, 8, 2)
        torch.testing.assert_close(ours, reference, atol=1e-5, rtol=1e-5)
    assert len(sampler._graphs) == 2


def test_backend_passes_the_context_frames_to_the_cvae_prior():
    policy = small_policy("cvae")
    backend = TorchBackend(policy)
    assert backend.sampling_reads_frames and not TorchBackend(small_policy("gaussian")).sampling_reads_frames
    cond = np.random.default_rng(0).standard_normal((1, 64)).astype(np.float32)
    frames = np.random.default_rng(1).standard_normal((1, 9, 32, 32)).astype(np.float32)
    with pytest.raises(ValueError, match="samples from the context frames"):
        backend.sample(cond, 2, backend.make_generator(0))
    fast = backend.sample(cond, 3, backend.make_generator(0), obs_img=frames)
    reference = backend.sample_reference(cond, 3, backend.make_generator(0), obs_img=frames)
    np.testing.assert_allclose(fast, reference, atol=1e-5)
    other = backend.sample(cond, 3, backend.make_generator(0), obs_img=frames + 1.0)
    assert not np.allclose(fast, other)  # the prior reads the frames


def test_navigator_modes_agree_with_the_cvae_prior():
    """Cached features + cached sampler, re-encoded frames, and the reference computation give the same decisions."""
    policy = small_policy("cvae")
    rng = np.random.default_rng(3)
    camera = [rng.integers(0, 255, (40, 40, 3), dtype=np.uint8) for _ in range(5)]
    goal = rng.integers(0, 255, (40, 40, 3), dtype=np.uint8)
    waypoints = {}
    for mode in ("cached", "uncached", "reference"):
        navigator = Navigator(TorchBackend(policy), NavigatorConfig(num_samples=3, mode=mode), seed=7)
        navigator.reset(goal)
        decisions = [navigator.step(frame) for frame in camera]
        waypoints[mode] = np.stack([d.trajectories for d in decisions if d.ready])
    assert waypoints["cached"].shape == (3, 3, 8, 2)
    np.testing.assert_allclose(waypoints["cached"], waypoints["uncached"], atol=1e-5)
    np.testing.assert_allclose(waypoints["cached"], waypoints["reference"], atol=1e-4)


def test_cvae_prior_drives_a_benchmark_episode():
    from strnet.evaluation.policy_agent import NavigationConfig, PolicyAgent
    from strnet.evaluation.runner import run_episode
    from strnet.evaluation.tasks import build_task, make_episode
    from strnet.sim.env import NavSim, SimConfig

    sim = NavSim(SimConfig(image_size=(32, 32)), render=True)
    policy = small_policy("cvae")
    episode = dataclasses.replace(make_episode(build_task("basic", "indoor"), 0, sim.config), max_steps=6)
    record = run_episode(sim, PolicyAgent(policy, NavigationConfig(num_samples=2)), episode)
    again = run_episode(sim, PolicyAgent(policy, NavigationConfig(num_samples=2)), episode)
    assert record["steps"] >= 1 and (again["steps"], again["path_length"]) == (record["steps"], record["path_length"])


def test_cvae_decoder_reads_the_frames_once_for_all_samples():
    prior = small_policy("cvae").prior.module
    g = torch.Generator().manual_seed(2)
    frames, latent = torch.randn(1, 9, 32, 32, generator=g), torch.randn(5, 64, generator=g)
    with torch.no_grad():
        torch.testing.assert_close(prior.decode_shared(frames, latent), prior.decode(frames.expand(5, -1, -1, -1), latent),
                                   atol=1e-5, rtol=1e-5)
