"""Closed-loop runner: expert success, seeded determinism, the bench CLI and the policy adapter."""

import json
import math

import numpy as np
import pytest
import torch

from strnet.cli import main
from strnet.evaluation.agents import ExpertAgent, RandomAgent, SubgoalNoise
from strnet.evaluation.policy_agent import PolicyAgent, pd_command, preprocess_frame
from strnet.evaluation.runner import run_episode
from strnet.evaluation.tasks import TASKS, build_task, make_episode
from strnet.sim.env import NavSim, SimConfig


@pytest.fixture(scope="module")
def sim():
    return NavSim(SimConfig(image_size=(32, 32)), render=True)


@pytest.mark.parametrize("task,env", [("basic", "indoor"), ("basic", "outdoor"), ("long_range", "indoor"), ("noisy_subgoal", "outdoor")])
def test_expert_succeeds(sim, task, env):
    spec = build_task(task, env)
    for index in range(2):
        record = run_episode(sim, ExpertAgent(), make_episode(spec, index, sim.config))
        assert record["success"], record["failure"]
        assert record["collisions"] == 0
        assert spec.min_length <= record["shortest_path"] <= spec.max_length
        assert 0.0 < record["spl"] <= 1.0


def test_same_seed_same_metrics(sim):
    spec = build_task("adaptation", "indoor")
    keys = ("success", "failure", "steps", "collisions", "path_length", "spl", "final_distance", "trajectory")
    a = run_episode(sim, RandomAgent(), make_episode(spec, 1, sim.config))
    b = run_episode(sim, RandomAgent(), make_episode(spec, 1, sim.config))
    assert {k: a[k] for k in keys} == {k: b[k] for k in keys}
    c = run_episode(sim, RandomAgent(), make_episode(spec, 2, sim.config))
    assert a["trajectory"] != c["trajectory"]


def test_tasks_registered_and_validated():
    assert TASKS.names() == ["adaptation", "basic", "long_range", "noisy_subgoal"]
    spec = build_task("noisy_subgoal", "indoor")
    assert (spec.subgoal_noise_prob, spec.subgoal_noise_max, spec.episodes) == (0.2, 2, 50)
    with pytest.raises(ValueError, match="environment"):
        build_task("basic", "mars")


def test_subgoal_noise():
    noise = SubgoalNoise(1.0, 2, np.random.default_rng(0))
    picks = {noise(5, 10) for _ in range(200)}
    assert picks == {3, 4, 6, 7}
    assert SubgoalNoise(0.0, 2, np.random.default_rng(0))(5, 10) == 5
    assert SubgoalNoise(1.0, 2, np.random.default_rng(0))(9, 10) in {7, 8, 9}


def test_pd_command_and_preprocess():
    v, w = pd_command(np.array([0.05, 0.05]), frame_rate=4.0, max_v=0.5, max_w=1.0)
    assert v == pytest.approx(0.2) and w == pytest.approx(1.0)  # atan(1) * 4 = pi clipped to max_w
    assert pd_command(np.array([0.0, 0.1]), 4.0, 0.5, 1.0) == (0.0, 1.0)
    assert pd_command(np.array([-0.1, 0.0]), 4.0, 0.5, 1.0) == (0.0, 0.0)
    x = preprocess_frame(np.full((96, 96, 3), 128, np.uint8), (96, 96))
    assert x.shape == (3, 96, 96) and x.dtype == np.float32
    assert x[0].mean() == pytest.approx((128 / 255 - 0.485) / 0.229, abs=1e-2)


class _DrivingDoublePolicy(torch.nn.Module):
    """A test double with the public policy API: goals are ranked by pixel difference, actions go straight."""

    class config:
        context_size = 2
        image_size = (32, 24)

    def encode(self, obs_img, goal_img, goal_mask=None):
        assert obs_img.shape[1] == 3 * (self.config.context_size + 1) and obs_img.shape[2:] == (24, 32)
        return (obs_img[:, -3:] - goal_img).abs().mean(dim=(1, 2, 3))[:, None]

    def predict_distance(self, cond):
        return cond * 10

    def sample_actions(self, obs_img, goal_img, num_samples=8, goal_mask=None, generator=None):
        steps = torch.arange(1, 9, dtype=torch.float32)
        return torch.stack([steps, torch.zeros(8)], -1).expand(obs_img.shape[0], num_samples, 8, 2)


def test_policy_agent_runs_the_navigation_loop(sim):
    spec = build_task("basic", "indoor")
    agent = PolicyAgent(_DrivingDoublePolicy())
    record = run_episode(sim, agent, make_episode(spec, 0, sim.config))
    assert record["steps"] >= 1 and record["path_length"] > 0
    assert agent.last_waypoints.shape == (8, 2)
    assert record["failure"] in (None, "timeout", "stuck", "missed_goal")


def test_bench_cli_writes_report(tmp_path):
    out = tmp_path / "bench"
    rc = main(["bench", "--policy", "random", "--task", "basic", "--env", "indoor", "--episodes", "2", "--out", str(out),
               "--image-size", "32", "32", "--plots", "2", "--no-progress"])
    assert rc == 0
    lines = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(lines) == 2 and {"success", "collisions", "spl", "path_length", "trajectory"} <= set(lines[0])
    summary = json.loads((out / "summary.json").read_text())
    row = summary["rows"][0]
    assert (row["task"], row["env"], row["episodes"]) == ("basic", "indoor", 2)
    assert row["success_rate"] == np.mean([r["success"] for r in lines])
    assert "| basic | indoor | 2 |" in (out / "summary.md").read_text()
    assert (out / "trajectories_basic_indoor.png").stat().st_size > 1000
    assert not math.isnan(row["control_steps_per_s"])
