"""Classifier-free guidance of the denoiser (NavigatorConfig.guidance, `strnet bench --guidance`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from strnet.deploy.backend import TorchBackend
from strnet.deploy.navigator import Navigator, NavigatorConfig
from strnet.deploy.topomap import Topomap
from strnet.evaluation.batched_runner import CallBatcher
from helpers.deploy import frames, tiny_policy

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: torch on one thread in this module


def _conditions(backend: TorchBackend, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A goal-conditioned and a goal-masked condition (1, D) of one random context."""
    rng = np.random.default_rng(seed)
    size = backend.image_size
    current = rng.standard_normal((1, 3, size[1], size[0])).astype(np.float32)
    goal = rng.standard_normal((1, 3, size[1], size[0])).astype(np.float32)
    tokens = np.repeat(backend.encode_observations(current)[None], backend.context_size + 1, axis=1)
    goal_tokens = backend.encode_goals(current, goal)
    cond = backend.fuse(tokens, goal_tokens, np.zeros(1, dtype=np.int64))
    masked = backend.fuse(tokens, goal_tokens, np.ones(1, dtype=np.int64))
    return cond, masked


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
def test_guided_sampling_equals_the_eager_computation(arch):
    """The cached sampler's guided noise predictions equal eps_masked + w (eps_goal - eps_masked) computed
    with the policy's eager UNet, with the same generator draws."""
    backend = TorchBackend(tiny_policy(arch))
    cond, masked = _conditions(backend)
    assert not np.allclose(cond, masked)
    fast = backend.sample(cond, 3, backend.make_generator(5), masked=masked, guidance=2.5)
    eager = backend.sample_reference(cond, 3, backend.make_generator(5), masked=masked, guidance=2.5)
    np.testing.assert_allclose(fast, eager, rtol=0, atol=1e-4)  # the guidance scales the rounding of both paths
    if arch == "nomad":  # a fresh STRNet's condition barely depends on its goal (docs/design.md, section 10)
        plain = backend.sample(cond, 3, backend.make_generator(5))
        assert np.abs(fast - plain).max() > 0.1  # the guidance moved the samples


def test_guidance_zero_samples_from_the_masked_condition_and_one_from_the_goal():
    backend = TorchBackend(tiny_policy("strnet"))
    cond, masked = _conditions(backend, seed=1)
    zero = backend.sample(cond, 4, backend.make_generator(3), masked=masked, guidance=0.0)
    np.testing.assert_allclose(zero, backend.sample(masked, 4, backend.make_generator(3)), rtol=0, atol=1e-6)
    one = backend.sample(cond, 4, backend.make_generator(3), masked=masked, guidance=1.0)
    np.testing.assert_array_equal(one, backend.sample(cond, 4, backend.make_generator(3)))


def test_guided_navigator_cached_and_reference_paths_agree():
    """Through the Navigator, the cached and the reference sampling paths give the same guided decisions;
    the guidance changes the trajectories but not the localisation."""
    topomap = Topomap.from_frames(frames(5, seed=2))
    runs = {}
    for mode, guidance in (("cached", 3.0), ("reference", 3.0), ("cached", 1.0)):
        navigator = Navigator(TorchBackend(tiny_policy("nomad")), NavigatorConfig(radius=1, mode=mode, guidance=guidance), seed=7)
        navigator.reset(topomap, start_node=1)
        runs[mode, guidance] = [navigator.step(frame) for frame in frames(4, seed=1)]
    for cached, reference, plain in zip(runs["cached", 3.0], runs["reference", 3.0], runs["cached", 1.0]):
        assert (cached.closest_node, cached.subgoal, cached.ready) == (plain.closest_node, plain.subgoal, plain.ready)
        if not cached.ready:
            continue
        np.testing.assert_array_equal(cached.distances, plain.distances)
        np.testing.assert_allclose(cached.trajectories, reference.trajectories, atol=1e-4)
        assert np.abs(cached.trajectories - plain.trajectories).max() > 0.01


def test_guidance_needs_a_ddpm_policy_that_masks_its_goal():
    with pytest.raises(ValueError, match="guidance=2.0 needs a DDPM policy that can mask its goal .* the vint policy"):
        Navigator(TorchBackend(tiny_policy("vint")), NavigatorConfig(guidance=2.0))
    backend = TorchBackend(tiny_policy("nomad"))
    cond, _ = _conditions(backend)
    with pytest.raises(ValueError, match="needs the goal-masked condition"):
        backend.sample(cond, 2, backend.make_generator(0), guidance=2.0)
    for bad in (-1.0, float("inf"), True, "2"):
        with pytest.raises(ValueError, match="guidance=.* must be a finite number >= 0"):
            NavigatorConfig(guidance=bad)


def test_call_batcher_guided_samples_equal_each_agent_alone():
    """Guided DDPM samples of three agents, batched into one UNet evaluation per step (conditioned and
    masked rows together), equal each agent's guided samples drawn alone with its own generator."""
    torch.manual_seed(0)
    backend = TorchBackend(tiny_policy("nomad"))
    conditions = {slot: _conditions(backend, seed=slot) for slot in range(3)}

    def step(b, slot):
        cond, masked = conditions[slot]
        return b.sample(cond, 3, b.make_generator(slot), None, masked, 2.0)

    alone = {slot: step(backend, slot) for slot in conditions}
    batcher = CallBatcher(backend)
    together = batcher.run({slot: (lambda s=slot: step(batcher.proxy(s), s)) for slot in conditions})
    assert batcher.calls == 1 and batcher.queries == 3
    for slot in conditions:
        np.testing.assert_allclose(alone[slot], together[slot], rtol=0, atol=1e-5)


def test_robot_commands_take_the_guidance(tmp_path):
    """`strnet navigate` / `strnet serve` and the ROS nodes pass --guidance to the Navigator; a policy that
    cannot guide is refused by name before any frame arrives."""
    import argparse

    from strnet.deploy.ros_common import add_node_arguments, build_navigator
    from helpers.deploy import save_checkpoint

    parser = argparse.ArgumentParser()
    add_node_arguments(parser)
    nomad = save_checkpoint(tiny_policy("nomad"), tmp_path / "nomad")
    navigator, goal = build_navigator(parser.parse_args([str(nomad), "--guidance", "2"]))
    assert navigator.config.guidance == 2.0 and goal is None
    assert build_navigator(parser.parse_args([str(nomad)]))[0].config.guidance == 1.0
    vint = save_checkpoint(tiny_policy("vint"), tmp_path / "vint")
    with pytest.raises(ValueError, match="guidance=2.0 needs a DDPM policy .* the vint policy"):
        build_navigator(parser.parse_args([str(vint), "--guidance", "2"]))
