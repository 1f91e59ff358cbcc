"""Navigator: reference semantics, the frame-feature cache equals the uncached computation exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from strnet.deploy.backend import TorchBackend
from strnet.deploy.navigator import Navigator, NavigatorConfig
from strnet.deploy.robot_config import RobotConfig
from strnet.deploy.topomap import Topomap
from helpers.deploy import frames, tiny_policy

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: torch on one thread in this module


def _run(arch: str, mode: str, goal, steps: int = 4, seed: int = 7):
    navigator = Navigator(TorchBackend(tiny_policy(arch)), NavigatorConfig(radius=1, mode=mode), seed=seed)
    navigator.reset(goal, start_node=1 if isinstance(goal, Topomap) else 0)
    return navigator, [navigator.step(frame) for frame in frames(steps, seed=1)]


@pytest.mark.parametrize("arch", ["strnet", "nomad", "vint"])
def test_cached_decisions_equal_uncached_exactly(arch):
    topomap = Topomap.from_frames(frames(5, seed=2))
    cached_nav, cached = _run(arch, "cached", topomap)
    _, uncached = _run(arch, "uncached", topomap)
    _, reference = _run(arch, "reference", topomap)
    assert [d.ready for d in cached] == [False, False, True, True]  # context_size 2: the reference waits
    for a, b, r in zip(cached, uncached, reference):
        assert (a.closest_node, a.subgoal, a.window, a.reached) == (b.closest_node, b.subgoal, b.window, b.reached)
        if not a.ready:
            continue
        np.testing.assert_array_equal(a.distances, b.distances)
        np.testing.assert_array_equal(a.trajectories, b.trajectories)
        np.testing.assert_array_equal(a.waypoint, b.waypoint)
        # The reference's single batched encode rounds differently (batched convolutions), not more.
        assert (a.closest_node, a.subgoal) == (r.closest_node, r.subgoal)
        np.testing.assert_allclose(a.distances, r.distances, atol=1e-4)
        np.testing.assert_allclose(a.trajectories, r.trajectories, atol=1e-4)
    # Each camera frame went through the observation trunk exactly once.
    assert cached_nav.cache.frames_encoded == 4


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
def test_exploration_cached_equals_uncached(arch):
    _, cached = _run(arch, "cached", None)
    _, uncached = _run(arch, "uncached", None)
    last_a, last_b = cached[-1], uncached[-1]
    assert last_a.task == "explore" and last_a.distances is None and last_a.closest_node is None
    np.testing.assert_array_equal(last_a.trajectories, last_b.trajectories)


def test_vint_cannot_explore():
    navigator = Navigator(TorchBackend(tiny_policy("vint")))
    with pytest.raises(ValueError, match="cannot explore"):
        navigator.step(frames(1)[0])


def test_decision_shapes_and_scaling():
    robot = RobotConfig(max_v=0.4, frame_rate=2.0)
    navigator = Navigator(TorchBackend(tiny_policy("strnet")), NavigatorConfig(num_samples=3, pad_context=True, robot=robot), seed=0)
    navigator.reset(frames(1, seed=5)[0])
    decision = navigator.step(frames(1)[0])
    assert decision.ready and decision.task == "image_goal"  # pad_context: a decision from the first frame
    assert decision.trajectories.shape == (3, 8, 2) and decision.distances.shape == (1,)
    np.testing.assert_array_equal(decision.waypoint, decision.trajectories[0, 2])
    # Same generator state -> the raw samples times max_v / frame_rate = 0.2.
    again = Navigator(TorchBackend(tiny_policy("strnet")), NavigatorConfig(num_samples=3, pad_context=True), seed=0)
    again.reset(frames(1, seed=5)[0])
    np.testing.assert_allclose(decision.trajectories, again.step(frames(1)[0]).trajectories * 0.2 / 0.05, rtol=1e-6)
    assert set(decision.to_dict()) >= {"waypoint", "trajectories", "distances", "closest_node", "subgoal", "reached"}


class LineBackend:
    """A fake backend: frames are constant images whose value v encodes a position; distance = |goal - now|."""

    arch, context_size, goal_frames, image_size, len_traj_pred, can_mask_goal, name = "fake", 0, 1, (32, 32), 8, True, "fake"

    def make_generator(self, seed):
        return None

    def encode_observations(self, f):
        return f.reshape(f.shape[0], -1)[:, :1]

    def encode_goals(self, current, goals):
        return goals.reshape(goals.shape[0], -1)[:, :1]

    def fuse(self, obs_tokens, goal_tokens, goal_mask):
        return np.concatenate([obs_tokens[:, -1], goal_tokens], axis=1)

    def predict_distance(self, cond):
        return np.abs(cond[:, 1] - cond[:, 0]) * 10.0

    def sample(self, cond, num_samples, generator):
        return np.ones((num_samples, 8, 2), dtype=np.float32)


def _level(value: int) -> np.ndarray:
    return np.full((32, 32, 3), value * 20, dtype=np.uint8)


def test_reference_localisation_semantics():
    """Window closest +- radius, arg-min distance, next node below close_threshold, reached at the last node."""
    from strnet.deploy.observation import prepare_frame

    topomap = Topomap.from_frames([_level(i) for i in range(10)])
    step_per_node = 10 * float(prepare_frame(_level(1), (32, 32))[0, 0, 0] - prepare_frame(_level(0), (32, 32))[0, 0, 0])
    navigator = Navigator(LineBackend(), NavigatorConfig(radius=2, close_threshold=0.5 * step_per_node))
    navigator.reset(topomap)
    decision = navigator.step(_level(1))
    assert decision.window == (0, 2) and decision.closest_node == 1 and decision.subgoal == 2  # distance 0 < threshold
    decision = navigator.step(_level(6))  # outside the window: the best node inside it is node 3
    assert decision.window == (0, 3) and decision.closest_node == 3 and not decision.reached
    for level in (6, 8, 9):
        decision = navigator.step(_level(level))
    assert decision.closest_node == 9 and decision.subgoal == 9 and decision.reached
    assert decision.window == (5, 9)  # centred on the previous closest node (7)


def test_arrival_threshold_needs_the_last_node_close():
    """The reference arrives as soon as the arg-min is the last node; `arrival_threshold` also needs
    the last node's predicted distance below it."""
    from strnet.deploy.observation import prepare_frame

    topomap = Topomap.from_frames([_level(i) for i in range(4)])
    step_per_node = 10 * float(prepare_frame(_level(1), (32, 32))[0, 0, 0] - prepare_frame(_level(0), (32, 32))[0, 0, 0])
    near_last = np.full((32, 32, 3), 52, dtype=np.uint8)  # level 2.6: 0.4 nodes from node 3, 0.6 from node 2
    at_last = np.full((32, 32, 3), 58, dtype=np.uint8)  # level 2.9
    reference = Navigator(LineBackend(), NavigatorConfig(radius=3, close_threshold=0.0))
    reference.reset(topomap)
    decision = reference.step(near_last)
    assert decision.closest_node == 3 and decision.reached
    patient = Navigator(LineBackend(), NavigatorConfig(radius=3, close_threshold=0.0, arrival_threshold=0.3 * step_per_node))
    patient.reset(topomap)
    decision = patient.step(near_last)
    assert decision.closest_node == 3 and decision.distances[3] == pytest.approx(0.4 * step_per_node, rel=1e-5)
    assert not decision.reached
    assert patient.step(at_last).reached
    with pytest.raises(ValueError, match="arrival_threshold=-1"):
        NavigatorConfig(arrival_threshold=-1)


def test_arrival_confirmations_need_the_rule_at_consecutive_decisions():
    """With arrival_confirmations=2 one decision at the last node is not arrival: a frame that puts the
    arg-min on the last node, then one that does not, resets the count; two in a row arrive."""
    topomap = Topomap.from_frames([_level(i) for i in range(6)])
    reference = Navigator(LineBackend(), NavigatorConfig(radius=5, close_threshold=0.0))
    reference.reset(topomap)
    assert reference.step(_level(5)).reached  # the reference stops at the first decision at the last node
    patient = Navigator(LineBackend(), NavigatorConfig(radius=5, close_threshold=0.0, arrival_confirmations=2))
    patient.reset(topomap)
    readings = [patient.step(_level(level)) for level in (5, 3, 5, 5)]
    assert [d.closest_node for d in readings] == [5, 3, 5, 5]
    assert [d.reached for d in readings] == [False, False, False, True]
    assert readings[0].subgoal == 5  # unconfirmed, the robot follows the last node
    patient.reset(topomap)  # a new goal starts the count again
    assert not patient.step(_level(5)).reached
    image_goal = Navigator(LineBackend(), NavigatorConfig(close_threshold=1.0, arrival_confirmations=3))
    image_goal.reset(_level(2))
    assert [image_goal.step(_level(2)).reached for _ in range(3)] == [False, False, True]
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="arrival_confirmations"):
            NavigatorConfig(arrival_confirmations=bad)


def test_subgoal_hook_perturbs_the_subgoal():
    topomap = Topomap.from_frames([_level(i) for i in range(10)])
    seen = []

    def last_node(node, num_nodes):
        seen.append((node, num_nodes))
        return num_nodes - 1

    navigator = Navigator(LineBackend(), NavigatorConfig(radius=2, close_threshold=0.0), subgoal_hook=last_node)
    navigator.reset(topomap, start_node=4)
    decision = navigator.step(_level(4))
    # The hook sees the chosen node (4) and the map size; its node 9 is clipped to the window 2..6.
    assert seen == [(4, 10)]
    assert decision.closest_node == 4 and decision.subgoal == 6
    navigator.subgoal_hook = lambda node, num_nodes: node - 1
    assert navigator.step(_level(4)).subgoal == 3


def test_a_known_closest_node_replaces_the_learned_localisation():
    """step(frame, closest_node=k): window centred on k, closest k, subgoal k + 1, distances still reported."""
    topomap = Topomap.from_frames([_level(i) for i in range(10)])
    navigator = Navigator(LineBackend(), NavigatorConfig(radius=2, close_threshold=0.0))
    navigator.reset(topomap)
    decision = navigator.step(_level(1), closest_node=6)  # the image says node 1; the given node wins
    assert decision.window == (4, 8) and decision.closest_node == 6 and decision.subgoal == 7
    assert len(decision.distances) == 5 and int(np.argmin(decision.distances)) == 0
    decision = navigator.step(_level(9), closest_node=9)
    assert decision.window == (7, 9) and decision.subgoal == 9 and decision.reached
    assert navigator.step(_level(9)).closest_node == 9  # without it, the learned arg-min again
    with pytest.raises(ValueError, match="closest_node=10"):
        navigator.step(_level(9), closest_node=10)
    navigator.reset(_level(3))  # an image goal has no nodes
    with pytest.raises(ValueError, match="topomap"):
        navigator.step(_level(3), closest_node=0)


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
def test_localise_is_step_without_the_action(arch):
    """localise(frame) localises exactly as step(frame) does and samples nothing: a second navigator
    that only localises keeps the same closest nodes, windows and distances, and its sampler's
    generator stays as seeded."""
    topomap = Topomap.from_frames(frames(6, seed=3))
    stepping, watching = (Navigator(TorchBackend(tiny_policy(arch)), NavigatorConfig(radius=1), seed=5) for _ in range(2))
    watching.backend = stepping.backend  # one policy, so the distances are comparable
    for navigator in (stepping, watching):
        navigator.reset(topomap, start_node=1)
    for frame in frames(5, seed=1):
        acted, seen = stepping.step(frame), watching.localise(frame)
        assert seen.ready == acted.ready and seen.waypoint is None and seen.trajectories is None
        assert (seen.closest_node, seen.window, seen.subgoal, seen.reached) == (acted.closest_node, acted.window, acted.subgoal, acted.reached)
        if acted.ready:
            np.testing.assert_array_equal(seen.distances, acted.distances)
    fresh = Navigator(stepping.backend, NavigatorConfig(radius=1), seed=5)
    assert torch.equal(watching.generator.get_state(), fresh.generator.get_state())
    assert not torch.equal(stepping.generator.get_state(), fresh.generator.get_state())


def test_lookahead_moves_the_subgoal_further_within_the_window():
    """lookahead k: the subgoal k nodes beyond the reference's choice, learned or given closest node,
    clipped to the window's last node; the closest node and arrival do not change."""
    topomap = Topomap.from_frames([_level(i) for i in range(10)])
    reference = Navigator(LineBackend(), NavigatorConfig(radius=2, close_threshold=0.0))
    further = Navigator(LineBackend(), NavigatorConfig(radius=2, close_threshold=0.0, lookahead=1))
    for navigator in (reference, further):
        navigator.reset(topomap, start_node=4)
    a, b = reference.step(_level(4)), further.step(_level(4))
    assert (a.closest_node, a.subgoal) == (4, 4) and (b.closest_node, b.subgoal) == (4, 5)
    a, b = reference.step(_level(4), closest_node=4), further.step(_level(4), closest_node=4)
    assert (a.subgoal, b.subgoal) == (5, 6)
    far = Navigator(LineBackend(), NavigatorConfig(radius=2, close_threshold=0.0, lookahead=5))
    far.reset(topomap, start_node=4)
    decision = far.step(_level(4))
    assert decision.window == (2, 6) and decision.subgoal == 6 and decision.closest_node == 4 and not decision.reached
    with pytest.raises(ValueError, match="lookahead=-1"):
        NavigatorConfig(lookahead=-1)


def test_backtrack_holds_the_window_behind_the_furthest_closest_node():
    """backtrack b: once the closest node has reached node k, the learned window starts no earlier than
    k - b, so a frame that looks like an earlier node moves the closest node back b nodes at most; the
    reference's window (None) follows it radius nodes back. A given closest node is never held back."""
    topomap = Topomap.from_frames([_level(i) for i in range(10)])
    reference = Navigator(LineBackend(), NavigatorConfig(radius=4, close_threshold=0.0))
    held = Navigator(LineBackend(), NavigatorConfig(radius=4, close_threshold=0.0, backtrack=1))
    for navigator in (reference, held):
        navigator.reset(topomap, start_node=2)
    for level in (4, 6):  # both walk ahead to node 6
        a, b = reference.step(_level(level)), held.step(_level(level))
        assert a.closest_node == b.closest_node == level
    a, b = reference.step(_level(2)), held.step(_level(2))  # a frame that looks like node 2
    assert (a.window, a.closest_node) == ((2, 9), 2)
    assert (b.window, b.closest_node, b.subgoal) == ((5, 9), 5, 5)
    b = held.step(_level(2))  # the window stays held behind node 6, the furthest reached
    assert (b.window, b.closest_node) == ((5, 9), 5) and held.furthest_node == 6
    b = held.step(_level(2), closest_node=1)  # the oracle's node is taken as given, window and all
    assert (b.window, b.closest_node, b.subgoal) == ((0, 5), 1, 2) and held.furthest_node == 1
    held.reset(topomap, start_node=0)
    assert held.furthest_node == 0 and held.step(_level(0)).window == (0, 4)
    with pytest.raises(ValueError, match="backtrack=-1"):
        NavigatorConfig(backtrack=-1)


def test_sample_choice_follows_sample_zero_or_the_samples_mean():
    topomap = Topomap.from_frames(frames(5, seed=2))
    runs = {}
    for choice in ("first", "mean"):
        navigator = Navigator(TorchBackend(tiny_policy("strnet")), NavigatorConfig(radius=1, sample_choice=choice), seed=7)
        navigator.reset(topomap, start_node=1)
        runs[choice] = [navigator.step(frame) for frame in frames(4, seed=1)][-1]
    first, mean = runs["first"], runs["mean"]
    np.testing.assert_array_equal(first.trajectories, mean.trajectories)  # the same draws, another choice
    np.testing.assert_array_equal(first.waypoint, first.trajectories[0, 2])
    np.testing.assert_allclose(mean.waypoint, first.trajectories[:, 2].mean(axis=0), rtol=1e-6)
    assert not np.allclose(mean.waypoint, first.waypoint)  # eight distinct samples
    with pytest.raises(ValueError, match="sample_choice='median' is not one of"):
        NavigatorConfig(sample_choice="median")


def test_robot_commands_take_the_arrival_threshold_and_backtrack(tmp_path):
    """The ROS nodes and `strnet navigate` / `strnet serve` share the Navigator's options: --arrival-threshold
    and --backtrack reach NavigatorConfig, and their defaults are the reference's."""
    import argparse

    from strnet.deploy.commands import register
    from strnet.deploy.ros_common import add_node_arguments, build_navigator
    from helpers.deploy import save_checkpoint

    parser = argparse.ArgumentParser()
    add_node_arguments(parser)
    checkpoint = save_checkpoint(tiny_policy("strnet"), tmp_path / "strnet")
    config = build_navigator(parser.parse_args([str(checkpoint), "--arrival-threshold", "3", "--backtrack", "1",
                                                "--arrival-confirmations", "2"]))[0].config
    assert (config.arrival_threshold, config.backtrack, config.arrival_confirmations) == (3.0, 1, 2)
    config = build_navigator(parser.parse_args([str(checkpoint)]))[0].config
    assert (config.arrival_threshold, config.backtrack, config.arrival_confirmations) == (None, None, 1)
    cli = argparse.ArgumentParser()
    register(cli.add_subparsers(dest="command"))
    navigate = ["navigate", "--checkpoint", str(checkpoint), "--replay", "frames", "--out", "out"]
    for words in (navigate, ["serve", str(checkpoint)]):
        args = cli.parse_args([*words, "--arrival-threshold", "2.5", "--backtrack", "0"])
        assert (args.arrival_threshold, args.backtrack) == (2.5, 0)
