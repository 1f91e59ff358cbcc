"""NaviBridger in the closed loop: an untrained, small NaviBridger drives the deployment Navigator
through a benchmark episode with the gaussian and the handcraft prior (the torch backend samples with
the bridge sampler), seeded like every policy."""

import dataclasses

import pytest
import torch

import strnet
from strnet.evaluation.policy_agent import NavigationConfig, PolicyAgent
from strnet.evaluation.runner import run_episode
from strnet.evaluation.tasks import build_task, make_episode
from strnet.sim.env import NavSim, SimConfig


@pytest.mark.parametrize("prior", ["gaussian", "handcraft"])
def test_navibridger_drives_a_benchmark_episode(prior):
    sim = NavSim(SimConfig(image_size=(32, 32)), render=True)
    torch.manual_seed(0)
    policy = strnet.build_policy("navibridger", image_size=[32, 32], context_size=2, prior_policy=prior, obs_encoder="convnet-small")
    episode = dataclasses.replace(make_episode(build_task("basic", "indoor"), 0, sim.config), max_steps=6)
    agent = PolicyAgent(policy, NavigationConfig(num_samples=2))
    record = run_episode(sim, agent, episode)
    assert record["steps"] >= 1 and agent.last_waypoints.shape == (8, 2)
    assert torch.isfinite(torch.as_tensor(agent.last_waypoints)).all()
    again = run_episode(sim, PolicyAgent(policy, NavigationConfig(num_samples=2)), episode)
    assert again["steps"] == record["steps"] and again["path_length"] == record["path_length"]
