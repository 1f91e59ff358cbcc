"""The batched benchmark runner: several episodes at once in worker processes with batched policy
calls gives the sequential runner's per-episode records (metrics, outcome, trajectory) for the same seeds."""

import dataclasses

import numpy as np

import pytest
import torch

import strnet
from strnet.evaluation.agents import AGENTS
from strnet.evaluation.batched_runner import build_agents, run_tasks_batched
from strnet.evaluation.policy_agent import NavigationConfig, PolicyAgent
from strnet.evaluation.runner import run_episode, run_tasks
from strnet.evaluation.tasks import build_task, make_episode
from strnet.sim.env import NavSim, SimConfig

TIMINGS = ("agent_time_s", "sim_time_s")
FLOATS = ("path_length", "spl", "final_distance", "closest_approach", "trajectory", "learned_top1", "label_bearing_error_deg", "label_bearing_deg")
POSES = ("trajectory",)
CONFIG = SimConfig(image_size=(32, 32))
MAX_STEPS = 12  # keeps untrained policies' episodes brief


def short(name, env, episodes):
    return build_task(name, env, episodes=episodes)


def sequential_capped(agent, tasks):
    """The sequential runner's records with every episode capped at MAX_STEPS control steps."""
    sim = NavSim(CONFIG, render=True)
    return [run_episode(sim, agent, dataclasses.replace(make_episode(t, i, CONFIG), max_steps=MAX_STEPS))
            for t in tasks for i in range(t.episodes)]


def same_records(sequential, batched):
    """Outcomes, steps and collisions equal; lengths and poses equal to float rounding: batched kernels
    round differently from unbatched ones (~1e-6 in the encoder's outputs), which moves a pose by ~1e-8 m
    (and may flip the third decimal of a pose rounded for the record)."""
    assert len(sequential) == len(batched)
    for a, b in zip(sequential, batched):
        where = (a["task"], a["env"], a["episode"])
        for key in a:
            if key in TIMINGS:
                continue
            if key in FLOATS:
                assert np.allclose(a[key], b[key], rtol=0, atol=2e-3 if key in POSES else 1e-5), (where, key, a[key], b[key])
            else:
                assert a[key] == b[key], (where, key, a[key], b[key])


def test_batched_expert_equals_sequential():
    tasks = [short("basic", "indoor", 2), build_task("basic", "outdoor", episodes=1, first_episode=3)]
    # The expert's whole episodes through the sequential runner itself.
    sequential = run_tasks(NavSim(CONFIG, render=True), AGENTS.build("expert"), tasks, progress=False)
    agents, _, batcher = build_agents("expert", 2)
    assert batcher is None
    seen = []
    batched = run_tasks_batched(agents, tasks, CONFIG, on_record=seen.append, progress=False)
    same_records(sequential, batched)
    assert [(r["task"], r["episode"]) for r in seen] == [(r["task"], r["episode"]) for r in sequential]
    assert [(r["env"], r["episode"]) for r in batched] == [("indoor", 0), ("indoor", 1), ("outdoor", 3)]


def untrained_policy(arch, extra):
    """A fresh policy whose BatchNorm statistics are set from a few random batches.

    With the initial statistics (mean 0, variance 1) a fresh policy's condition barely depends on its
    input: its distance predictions for different goals differ by 1e-7 to 1e-6, so the navigator's
    arg-min over topological-map nodes is decided by float rounding. With calibrated statistics they
    differ by ~0.05 and the policy's decisions depend on its images, as a trained policy's do."""
    torch.manual_seed(0)
    policy = strnet.build_policy(arch, image_size=[32, 32], context_size=2, obs_encoder="convnet-small",
                                 trunk_norm="batch", **extra)
    for module in policy.modules():
        if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
            module.momentum = None  # a plain average over the calibration batches
    policy.train()
    with torch.no_grad():
        for _ in range(4):
            policy.encode(torch.randn(16, 9, 32, 32), torch.randn(16, 3, 32, 32))
    return policy.eval()


@pytest.mark.slow  # ~40 s per architecture in the fast selection (2 workers, load ~3)
@pytest.mark.parametrize("arch,extra", [("strnet", dict(gnn_layers=1, K_list=[8])), ("nomad", {})])
def test_batched_policy_equals_sequential(arch, extra):
    """With one live episode the batched runner (worker processes, the per-slot proxies of the shared
    backend, per-episode generators, the batched DDPM sampler) gives the sequential runner's records.

    With several live episodes a call's rows are computed in a larger batch, whose kernels round
    differently (~1e-7); in a closed loop that moves a pose by ~1e-8 m, flips a texel of a later frame
    and then a decision of a policy that reads its images (docs/experiments.md), so there the episodes
    are checked for what does not depend on rounding, and the batched calls themselves on fixed inputs
    (test_call_batcher_answers_as_the_backend_alone)."""
    policy = untrained_policy(arch, extra)
    tasks = [short("basic", "indoor", 2), short("noisy_subgoal", "outdoor", 1)]
    sequential = sequential_capped(PolicyAgent(policy, NavigationConfig(num_samples=2)), tasks)
    agents, _, batcher = build_agents("tiny", 1, navigation=NavigationConfig(num_samples=2), policy=policy)
    same_records(sequential, run_tasks_batched(agents, tasks, CONFIG, batcher=batcher, progress=False, max_steps=MAX_STEPS))

    agents, _, batcher = build_agents("tiny", 2, navigation=NavigationConfig(num_samples=2), policy=policy)
    batched = run_tasks_batched(agents, tasks, CONFIG, batcher=batcher, progress=False, max_steps=MAX_STEPS)
    assert batcher.queries > batcher.calls  # queries of several episodes were answered together
    assert len(batched) == len(sequential)
    fixed = ("task", "env", "episode", "seed", "start", "goal", "route")
    for a, b in zip(sequential, batched):
        assert [a[k] for k in fixed] == [b[k] for k in fixed]
        assert np.allclose(a["trajectory"][:2], b["trajectory"][:2], rtol=0, atol=2e-3)  # the first decision
        assert 1 <= b["steps"] <= MAX_STEPS


def test_call_batcher_answers_as_the_backend_alone():
    """Queries of three agents answered in batches equal each agent's queries answered alone; DDPM
    samples drawn with each agent's own generator are identical."""
    from strnet.deploy.backend import TorchBackend
    from strnet.evaluation.batched_runner import CallBatcher

    torch.manual_seed(0)
    policy = strnet.build_policy("nomad", image_size=[32, 32], context_size=1, obs_encoder="convnet-small",
                                 trunk_norm="batch").eval()
    backend = TorchBackend(policy)
    batcher = CallBatcher(backend)
    rng = np.random.default_rng(0)
    inputs = {slot: (rng.standard_normal((k, 3, 32, 32)).astype(np.float32), rng.standard_normal((k, 3, 32, 32)).astype(np.float32))
              for slot, k in enumerate((1, 3, 5))}

    def step(b, slot):
        current, goals = inputs[slot]
        tokens = np.repeat(b.encode_observations(current[:2] if len(current) > 1 else np.repeat(current, 2, 0))[None], len(goals), 0)
        cond = b.fuse(tokens, b.encode_goals(current, goals), np.zeros(len(goals), dtype=np.int64))
        distances = b.predict_distance(cond)
        return cond, distances, b.sample(cond[:1], 3, b.make_generator(slot))

    alone = {slot: step(backend, slot) for slot in inputs}
    together = batcher.run({slot: (lambda s=slot: step(batcher.proxy(s), s)) for slot in inputs})
    assert batcher.calls < batcher.queries
    for slot in inputs:
        for a, b in zip(alone[slot][:2], together[slot][:2]):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-5)
        np.testing.assert_allclose(alone[slot][2], together[slot][2], rtol=0, atol=1e-5)


def test_bench_episodes_benchmark_times_both_runners_on_the_same_episodes():
    """benchmarks/bench_episodes.py runs the sequential and the batched runner on the same episode and
    compares their records: with one live episode and one thread each they are the same."""
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_episodes.py"
    result = subprocess.run([sys.executable, str(script), "--episodes", "1", "--env", "indoor", "--batch-episodes", "1",
                             "--num-samples", "2", "--batched-threads", "1"], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    out = result.stdout
    assert "speed-up: " in out and "sequential (threads 1): " in out
    assert "episodes whose per-episode metrics differ (outcome, steps, collisions; lengths beyond 1e-5): 0 of 1" in out
    assert "episodes whose records differ in any way (float rounding included): 0 of 1" in out
