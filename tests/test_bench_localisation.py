"""`strnet bench --localisation oracle`: the simulator's true closest node replaces the distance head."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from helpers.deploy import save_checkpoint, tiny_policy

from strnet.cli import main
from strnet.evaluation.localisation import closed_loop_trace, heading_offsets, nearest_node
from strnet.evaluation.policy_agent import NavigationConfig, PolicyAgent
from strnet.evaluation.report import comparison_markdown, summary_markdown, summary_table
from strnet.evaluation.runner import run_episode
from strnet.evaluation.tasks import NODE_SPACING_M, build_task, make_episode
from strnet.sim.env import NavSim, SimConfig
from strnet.sim.expert import expert_drive, expert_waypoints
from strnet.sim.routes import drive_nodes, topomap_nodes


@pytest.fixture(scope="module")
def sim():
    return NavSim(SimConfig(image_size=(32, 32)), render=True)


@pytest.mark.slow
def test_oracle_agent_follows_the_true_closest_node(sim):
    agent = PolicyAgent(tiny_policy("nomad"), NavigationConfig(num_samples=2, localisation="oracle"))
    assert agent.privileged and agent.localisation == "oracle"
    episode = dataclasses.replace(make_episode(build_task("basic", "indoor"), 0, sim.config), max_steps=25)
    given = []  # (closest_node passed to the Navigator, its decision's closest node, subgoal) per step
    original_reset = agent.reset

    def reset(info):
        original_reset(info)
        step = agent.navigator.step

        def spy(frame, closest_node=None):
            decision = step(frame, closest_node=closest_node)
            given.append((closest_node, decision.closest_node, decision.subgoal))
            followed.append(decision.waypoint)
            return decision

        agent.navigator.step = spy

    followed, poses = [], []
    original_act = agent.act

    def act(observation):
        poses.append(np.array(observation["pose"]))
        return original_act(observation)

    agent.reset, agent.act = reset, act
    record = run_episode(sim, agent, episode)
    # The pose before each act is trajectory[i]; the oracle's node is the nearest one in the window.
    node, expected = 0, []
    for pose in record["trajectory"][: len(given)]:
        node = nearest_node(np.array(pose), episode.nodes, node, agent.navigation.radius)
        expected.append(node)
    assert [g[0] for g in given] == expected
    assert all(closest == oracle and subgoal == min(oracle + 1, len(episode.nodes) - 1) for oracle, closest, subgoal in given)
    assert record["localisation"] == "oracle" and 0.0 <= record["learned_top1"] <= 1.0
    assert record["failure"] != "missed_goal"  # the oracle never declares arrival; the success radius does
    # The actions against their labels: the expert's next positions from each pose, at the followed index.
    labels = [expert_waypoints(episode.field, sim.config.robot, pose, 8)[2] for pose in poses]
    wanted = np.array([np.arctan2(label[1], label[0]) for label in labels])
    got = np.array([np.arctan2(w[1], w[0]) for w in followed])
    error = np.degrees(np.abs(np.angle(np.exp(1j * (got - wanted)))))
    assert record["label_bearing_error_deg"] == pytest.approx(error.mean(), abs=1e-9)
    assert record["label_bearing_deg"] == pytest.approx(np.degrees(np.abs(wanted)).mean(), abs=1e-9)


def test_learned_agent_records_its_mode_and_its_closest_nodes_against_the_true_ones(sim):
    agent = PolicyAgent(tiny_policy("nomad"), NavigationConfig(num_samples=2))
    assert not agent.privileged and agent.localisation == "learned"
    episode = dataclasses.replace(make_episode(build_task("basic", "outdoor"), 0, sim.config), max_steps=12)
    decided = []  # the Navigator's closest node of each decision
    original_reset = agent.reset

    def reset(info):
        original_reset(info)
        step = agent.navigator.step

        def spy(frame, closest_node=None):
            assert closest_node is None  # learned localisation: the agent never gets the true node
            decision = step(frame)
            decided.append(decision.closest_node)
            return decision

        agent.navigator.step = spy

    agent.reset = reset
    record = run_episode(sim, agent, episode)
    assert record["localisation"] == "learned" and "learned_top1" not in record
    assert record["closest_nodes"] == decided and len(decided) == record["steps"]
    node, expected = 0, []  # the true node of each decision's pose, as the oracle finds it
    for pose in record["trajectory"][: len(decided)]:
        node = nearest_node(np.array(pose), episode.nodes, node, agent.navigation.radius)
        expected.append(node)
    assert record["true_nodes"] == expected
    assert record["true_nodes_short"] == len(episode.nodes) - 1 - expected[-1]
    assert record["closest_at_true"] == pytest.approx(np.mean(np.array(decided) == np.array(expected)))
    assert record["closest_ahead"] == pytest.approx(np.mean(np.array(decided) > np.array(expected)))
    assert record["localisation_radius"] == agent.navigation.radius  # the window the true node was tracked in
    rows = summary_table([record, {**record, "episode": 1}])
    assert rows[0]["closest_at_true"] == pytest.approx(record["closest_at_true"])
    assert "Closest node at true / ahead (%)" in summary_markdown(rows)
    assert rows[0]["facing_away"] == pytest.approx(record["facing_away"])
    assert "Facing away / closest at true facing the map (%)" in summary_markdown(rows)


def test_closed_loop_trace_counts_the_steps_ahead_and_skips_the_unready_ones():
    nodes = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 3.0]])
    poses = np.array([[0.1, 0.0, 0.0], [0.9, 0.0, 0.0], [1.2, 0.0, 1.0], [2.1, 0.0, -0.5], [2.9, 0.0, 0.0]])
    trace = closed_loop_trace(poses, nodes, [-1, 1, 3, 1], radius=4)  # decisions at the first four poses
    assert trace["true_nodes"] == [0, 1, 1, 2]
    assert trace["true_nodes_short"] == 1  # the last decision's true node is the one before the last node
    assert trace["closest_at_true"] == pytest.approx(1 / 3) and trace["closest_ahead"] == pytest.approx(1 / 3)
    # the decision at pose 2 faces 57 deg from node 1's heading: away; the other two at the true node or not
    assert trace["facing_away"] == pytest.approx(1 / 3) and trace["closest_at_true_facing"] == pytest.approx(1 / 2)
    np.testing.assert_allclose(heading_offsets(poses, nodes, [0, 1, 1, 2, 3]), np.degrees([0.0, 0.0, 1.0, 0.5, 3.0]))
    np.testing.assert_allclose(heading_offsets([[0, 0, 3.0]], [[0, 0, -3.0]], [0]), np.degrees([2 * np.pi - 6.0]))


def test_navigation_config_rejects_an_unknown_mode():
    with pytest.raises(ValueError, match="localisation='gps'"):
        NavigationConfig(localisation="gps")


@pytest.mark.slow
def test_bench_cli_oracle_end_to_end(tmp_path):
    checkpoint = save_checkpoint(tiny_policy("strnet"), tmp_path / "policy")
    out = tmp_path / "bench"
    rc = main(["bench", "--policy", str(checkpoint), "--localisation", "oracle", "--task", "basic", "--env", "indoor",
               "--episodes", "1", "--out", str(out), "--image-size", "32", "32", "--num-samples", "2", "--plots", "0",
               "--sample-choice", "mean", "--guidance", "2", "--no-progress"])
    assert rc == 0
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(records) == 1 and records[0]["localisation"] == "oracle" and "learned_top1" in records[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["localisation"] == "oracle" and "oracle localisation" in summary["title"]
    assert "the samples' mean followed" in summary["title"] and "guidance 2" in summary["title"]
    row = summary["rows"][0]
    assert row["localisation"] == "oracle" and 0.0 <= row["learned_top1"] <= 1.0
    assert row["label_bearing_error_deg"] == pytest.approx(records[0]["label_bearing_error_deg"])  # one episode
    markdown = (out / "summary.md").read_text()
    assert "oracle localisation" in markdown and "Learned top-1 (%)" in markdown and "label bearing (deg)" in markdown
    assert "(oracle localisation)" in comparison_markdown({"strnet": summary["rows"]})


def test_bench_cli_refuses_oracle_for_reference_agents(tmp_path, capsys):
    rc = main(["bench", "--policy", "random", "--localisation", "oracle", "--episodes", "1", "--out", str(tmp_path / "b"),
               "--no-progress"])
    assert rc == 2 and "applies to a learned policy" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_bench_cli_refuses_sampling_options_for_reference_agents(tmp_path, capsys):
    rc = main(["bench", "--policy", "expert", "--sample-choice", "mean", "--episodes", "1", "--out", str(tmp_path / "b"),
               "--no-progress"])
    assert rc == 2 and "--sample-choice mean applies to a learned policy" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()
    rc = main(["bench", "--policy", "random", "--guidance", "2", "--episodes", "1", "--out", str(tmp_path / "b"),
               "--no-progress"])
    assert rc == 2 and "--guidance 2 applies to a learned policy" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_bench_cli_refuses_an_arrival_threshold_for_reference_agents(tmp_path, capsys):
    rc = main(["bench", "--policy", "expert", "--arrival-threshold", "3", "--episodes", "1", "--out", str(tmp_path / "b"),
               "--no-progress"])
    assert rc == 2 and "--arrival-threshold applies to a learned policy" in capsys.readouterr().err
    rc = main(["bench", "--policy", "expert", "--arrival-confirmations", "2", "--episodes", "1", "--out", str(tmp_path / "b"),
               "--no-progress"])
    assert rc == 2 and "--arrival-confirmations applies to a learned policy" in capsys.readouterr().err
    rc = main(["bench", "--policy", "random", "--close-threshold", "inf", "--episodes", "1", "--out", str(tmp_path / "b"),
               "--no-progress"])
    assert rc == 2 and "--close-threshold applies to a learned policy" in capsys.readouterr().err
    rc = main(["bench", "--policy", "expert", "--lookahead", "1", "--episodes", "1", "--out", str(tmp_path / "b"),
               "--no-progress"])
    assert rc == 2 and "--lookahead applies to a learned policy" in capsys.readouterr().err
    rc = main(["bench", "--policy", "expert", "--backtrack", "1", "--episodes", "1", "--out", str(tmp_path / "b"),
               "--no-progress"])
    assert rc == 2 and "--backtrack applies to a learned policy" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_bench_cli_refuses_a_waypoint_index_for_agents_that_follow_none(tmp_path, capsys):
    rc = main(["bench", "--policy", "expert", "--waypoint-index", "4", "--episodes", "1", "--out", str(tmp_path / "b"),
               "--no-progress"])
    assert rc == 2 and "--waypoint-index applies to a learned policy or the 'labels' agent" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_labels_agent_follows_the_waypoint_index():
    from strnet.evaluation.policy_agent import build_reference_agent, reference_agent_label

    navigation = NavigationConfig(waypoint_index=4)
    assert build_reference_agent("labels", navigation).waypoint_index == 4
    assert build_reference_agent("labels", NavigationConfig()).waypoint_index == 2
    assert reference_agent_label("labels", navigation) == "labels, waypoint 4 followed"
    assert reference_agent_label("labels", NavigationConfig()) == "labels"


def test_agent_label_names_the_options_that_are_not_the_reference():
    from strnet.evaluation.policy_agent import agent_label

    assert agent_label("runs/a", NavigationConfig()) == "a, learned localisation"
    label = agent_label("runs/a", NavigationConfig(close_threshold=float("inf"), arrival_threshold=3.0, radius=2, lookahead=1,
                                                   backtrack=1, waypoint_index=4, arrival_confirmations=2))
    assert label == ("a, learned localisation, radius 2, close threshold inf, arrival below distance 3, arrival at 2 decisions "
                     "in a row, at most 1 node(s) back, subgoal 1 node(s) further, waypoint 4 followed")


@pytest.mark.slow
def test_bench_cli_passes_the_navigation_options(tmp_path):
    checkpoint = save_checkpoint(tiny_policy("strnet"), tmp_path / "policy")
    out = tmp_path / "bench"
    rc = main(["bench", "--policy", str(checkpoint), "--task", "basic", "--env", "outdoor", "--episodes", "1", "--out", str(out),
               "--image-size", "32", "32", "--num-samples", "2", "--plots", "0", "--close-threshold", "inf",
               "--arrival-threshold", "2.5", "--arrival-confirmations", "3", "--backtrack", "1", "--lookahead", "1",
               "--waypoint-index", "5", "--no-progress"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["title"].endswith("learned localisation, close threshold inf, arrival below distance 2.5, arrival at 3 "
                                     "decisions in a row, at most 1 node(s) back, subgoal 1 node(s) further, waypoint 5 followed")
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 1


def _bench_expert_indoor(tmp_path, *flags: str) -> tuple[dict, str]:
    """One basic indoor episode of the expert with `flags`: (its record, the summary's title)."""
    out = tmp_path / "bench"
    rc = main(["bench", "--policy", "expert", "--task", "basic", "--env", "indoor", "--episodes", "1", "--out", str(out),
               "--image-size", "32", "32", "--plots", "0", *flags, "--no-progress"])
    assert rc == 0
    record = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    return record, json.loads((out / "summary.json").read_text())["title"]


@pytest.mark.slow
def test_bench_cli_node_spacing_sets_the_topological_maps(tmp_path):
    record, title = _bench_expert_indoor(tmp_path, "--node-spacing", "1")
    episode = make_episode(build_task("basic", "indoor", episodes=1), 0, SimConfig(image_size=(32, 32)))
    assert len(episode.nodes) == len(topomap_nodes(episode.route, NODE_SPACING_M))  # the tasks' 0.4 m
    assert record["seed"] == episode.seed  # the same route, with nodes 1 m apart instead of 0.4 m
    assert record["nodes"] == len(topomap_nodes(episode.route, 1.0)) < len(episode.nodes)
    assert title.endswith("nodes every 1 m")


@pytest.mark.slow
def test_bench_cli_map_source_drive_records_the_maps_on_the_experts_drive(tmp_path):
    record, title = _bench_expert_indoor(tmp_path, "--map-source", "drive")
    config = SimConfig(image_size=(32, 32))
    episode = make_episode(build_task("basic", "indoor", episodes=1, map_source="drive"), 0, config)
    drive = expert_drive(episode.field, config.robot, episode.start, episode.goal, episode.max_steps)
    np.testing.assert_allclose(episode.nodes, drive_nodes(drive, NODE_SPACING_M, episode.goal))
    assert record["seed"] == episode.seed and record["nodes"] == len(episode.nodes)
    assert record["nodes"] != len(topomap_nodes(episode.route, NODE_SPACING_M))  # the drive cuts the path's corners
    assert title.endswith("map nodes from the drive")
    with pytest.raises(ValueError, match="map_source 'teleop' is not one of"):
        build_task("basic", "indoor", map_source="teleop")


def test_expert_localisation_benchmark_localises_beside_the_expert(tmp_path):
    """benchmarks/expert_localisation.py: the expert drives the bench's episode to its goal, and a policy's
    Navigator localises at every decision with a full context, the same count in both of its figures."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "expert_localisation.py"
    spec = importlib.util.spec_from_file_location("expert_localisation", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    policy = tiny_policy("strnet")
    [record] = module.localise_beside_the_expert(policy, "indoor", 1, (32, 32), radius=2)
    assert record["success"]  # the expert's drive, as `strnet bench --policy expert` runs it
    from strnet.deploy.backend import TorchBackend

    assert record["decisions"] == record["steps"] - TorchBackend(policy).context_size  # observations 0 .. steps - 1, ready from the context's end
    for key in ("top1_at_true", "closest_at_true", "closest_ahead", "facing_away"):
        assert 0.0 <= record[key] <= 1.0
    assert record["closest_at_true"] + record["closest_ahead"] <= 1.0


def test_no_label_where_the_goal_cannot_be_reached():
    """A pose pushed into a pocket of the planner's grid has no path to the goal, so no label: the
    oracle's comparison with the label skips it (the means are over the labelled steps) and the labels
    agent stands instead of failing the whole run."""
    from types import SimpleNamespace

    from strnet.deploy.robot_config import RobotConfig
    from strnet.evaluation.agents import LabelAgent

    pocket = np.array([1.0, 2.0, 0.0])
    agent = SimpleNamespace(field=SimpleNamespace(reachable=lambda point: False), label_steps=0, bearing_error=0.0,
                            label_bearing=0.0, privileged=True, localised_steps=3, learned_hits=1)
    PolicyAgent._compare_with_label(agent, pocket, np.array([0.3, 0.0]))
    assert agent.label_steps == 0 and agent.bearing_error == agent.label_bearing == 0.0
    extras = PolicyAgent.episode_extras(agent)
    assert extras["learned_top1"] == pytest.approx(1 / 3) and np.isnan(extras["label_bearing_error_deg"])
    agent.label_steps, agent.bearing_error, agent.label_bearing = 2, 30.0, 10.0
    assert PolicyAgent.episode_extras(agent)["label_bearing_error_deg"] == 15.0
    labels = LabelAgent()
    labels.field, labels.robot = agent.field, RobotConfig()
    assert labels.act({"pose": pocket}) == (0.0, 0.0)


def test_summary_sorts_missed_goals_by_where_the_robot_really_stopped():
    def record(failure, short):
        return {"task": "basic", "env": "indoor", "success": failure is None, "failure": failure, "steps": 10,
                "collisions": 0, "path_length": 3.0, "spl": 0.0 if failure else 1.0, "agent_time_s": 1.0,
                "sim_time_s": 1.0, "closest_at_true": 0.5, "closest_ahead": 0.1, "facing_away": 0.0,
                "true_nodes_short": short}

    records = [record("missed_goal", 0), record("missed_goal", 1), record("missed_goal", 2), record("missed_goal", 9),
               record("missed_goal", 5), record("timeout", 7), record(None, 0)]
    rows = summary_table(records)
    assert rows[0]["missed_at_goal_nodes"] == 2 and rows[0]["missed_early"] == 3  # the timeout counts in neither
    assert rows[0]["failures"]["missed_goal"] == 5
    table = summary_markdown(rows)
    assert "Missed goals at the goal's nodes / early |" in table and "| 2 / 3 |" in table
    oracle = [{k: v for k, v in r.items() if k not in ("closest_at_true", "closest_ahead", "facing_away", "true_nodes_short")}
              for r in records]
    assert "missed_early" not in summary_table(oracle)[0]  # no trace, no column
    assert "Missed goals at" not in summary_markdown(summary_table(oracle))
