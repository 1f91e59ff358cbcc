"""Closed-loop runner: expert success, seeded determinism, the bench CLI and the policy adapter."""

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from strnet.cli import main
from strnet.evaluation.agents import AGENTS, ExpertAgent, LabelAgent, RandomAgent, SubgoalNoise
import strnet
from strnet.evaluation.policy_agent import NavigationConfig, PolicyAgent
from strnet.evaluation.runner import run_episode
from strnet.evaluation.tasks import TASKS, build_task, make_episode
from strnet.sim.env import NavSim, SimConfig
from strnet.sim.expert import expert_waypoints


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


@pytest.mark.parametrize("env", ["indoor", "outdoor"])
def test_label_agent_reaches_goals_through_the_deployment_loop(env):
    """Perfect trajectory labels through waypoint 2 and the PD rule reach every goal: the control loop
    itself does not cap a learned policy's success."""
    sim = NavSim(SimConfig(image_size=(32, 32)), render=False)
    spec = build_task("basic", env)
    agent = AGENTS.build("labels")
    assert isinstance(agent, LabelAgent) and agent.privileged and not agent.needs_images
    for index in range(3):
        record = run_episode(sim, agent, make_episode(spec, index, sim.config))
        assert record["success"], record["failure"]


def test_expert_waypoints_follow_the_plan(sim):
    episode = make_episode(build_task("basic", "indoor"), 0, sim.config)
    robot = sim.config.robot
    waypoints = expert_waypoints(episode.field, robot, episode.start, 8)
    assert waypoints.shape == (8, 2)
    steps = np.linalg.norm(np.diff(np.vstack([[0.0, 0.0], waypoints]), axis=0), axis=1)
    assert np.all(steps <= robot.max_v * robot.dt + 1e-9)  # one control step each, at most max_v
    assert np.linalg.norm(waypoints[-1]) > 0.5 * robot.max_v * robot.dt * 8  # it moves along the route
    # In the world frame the points stay near the planned path (within the pure-pursuit corner cut).
    yaw = episode.start[2]
    world = episode.start[:2] + waypoints @ np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
    path = episode.field.path(episode.start[:2])
    path = np.concatenate([np.linspace(a, b, 20, endpoint=False) for a, b in zip(path[:-1], path[1:])])  # dense
    gaps = np.linalg.norm(world[:, None] - path[None], axis=2).min(axis=1)
    assert gaps.max() < 0.15, gaps
    with pytest.raises(ValueError, match="waypoint_index=8"):
        LabelAgent(waypoint_index=8)


@pytest.mark.slow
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


def test_first_episode_selects_later_episodes_and_is_validated():
    spec = build_task("basic", "indoor", episodes=3, first_episode=50)
    assert list(spec.episode_indices()) == [50, 51, 52] and list(spec.episode_indices(1)) == [50]
    assert list(build_task("basic", "indoor").episode_indices()) == list(range(50))
    for bad in (-1, 4_998, 1.5, True):
        with pytest.raises(ValueError, match="first_episode"):
            build_task("basic", "indoor", episodes=3, first_episode=bad)


def test_bench_cli_first_episode_runs_the_same_episodes_as_a_longer_run(sim, tmp_path):
    """`--first-episode 1 --episodes 1` is episode 1 of the default run, seed, route and outcome alike."""
    rc = main(["bench", "--policy", "expert", "--task", "basic", "--env", "outdoor", "--episodes", "1", "--first-episode", "1",
               "--out", str(tmp_path / "b"), "--image-size", "32", "32", "--plots", "0", "--no-progress"])
    assert rc == 0
    (record,) = [json.loads(line) for line in (tmp_path / "b" / "episodes.jsonl").read_text().splitlines()]
    expected = run_episode(sim, ExpertAgent(), make_episode(build_task("basic", "outdoor"), 1, sim.config))
    keys = ("episode", "seed", "route", "success", "steps", "trajectory")
    assert {k: record[k] for k in keys} == {k: expected[k] for k in keys} and record["episode"] == 1
    assert "episodes 1-1" in json.loads((tmp_path / "b" / "summary.json").read_text())["title"]
    # The closest approach to the goal over the trajectory, and the radius it is judged against.
    trajectory, goal = np.asarray(record["trajectory"])[:, :2], np.asarray(record["goal"])[:2]
    assert record["closest_approach"] == pytest.approx(np.linalg.norm(trajectory - goal, axis=1).min(), abs=2e-3)
    assert record["closest_approach"] <= min(record["final_distance"], record["success_radius"]) and record["success_radius"] == 0.5
    assert "Near misses" in (tmp_path / "b" / "summary.md").read_text()


def test_subgoal_noise():
    noise = SubgoalNoise(1.0, 2, np.random.default_rng(0))
    picks = {noise(5, 10) for _ in range(200)}
    assert picks == {3, 4, 6, 7}
    assert SubgoalNoise(0.0, 2, np.random.default_rng(0))(5, 10) == 5
    assert SubgoalNoise(1.0, 2, np.random.default_rng(0))(9, 10) in {7, 8, 9}


def test_policy_agent_runs_the_navigation_loop(sim):
    """A real (untrained, small) STRNet through the deployment Navigator in the closed loop."""
    torch.manual_seed(0)
    policy = strnet.build_policy("strnet", image_size=[32, 32], context_size=2)
    spec = build_task("noisy_subgoal", "indoor")
    # An untrained policy rarely arrives; a short time limit keeps the test fast.
    episode = dataclasses.replace(make_episode(spec, 0, sim.config), max_steps=15)
    agent = PolicyAgent(policy, NavigationConfig(num_samples=2))
    record = run_episode(sim, agent, episode)
    assert record["steps"] >= 1
    assert agent.last_waypoints.shape == (policy.config.len_traj_pred, 2)
    assert record["failure"] in (None, "timeout", "stuck", "missed_goal", "collision")
    # The same seed gives the same episode (the Navigator's sampler is seeded by the episode seed).
    again = run_episode(sim, PolicyAgent(policy, NavigationConfig(num_samples=2)), episode)
    assert again["steps"] == record["steps"] and again["path_length"] == record["path_length"]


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
