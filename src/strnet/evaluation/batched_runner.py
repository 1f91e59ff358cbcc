"""Several benchmark episodes at once: simulators in worker processes, one batched policy call per step.

The sequential runner (`runner.run_tasks`) runs one episode at a time and makes every policy query for
one episode. Here `batch_episodes` episodes are live at once:

- each episode's simulator lives in its own worker process (MiniWorld allows one environment per
  process); a worker builds the episode, renders it and steps it with the same `EpisodeLoop` as the
  sequential runner, so all live simulators advance in parallel;
- each live episode has its own agent (a fresh one per slot: agents carry no state across episodes, they
  are reset per episode as in the sequential runner). A control step runs every live agent's `act` in a
  thread of its own; an agent driving a policy does so through a per-slot proxy of one shared backend
  (`CallBatcher`), which holds each backend query until every live agent has either asked for one or
  finished its step, then answers each kind of query for all of them with one batched call. The
  Navigator's code is not changed or copied: it makes the same calls in the same order as it does alone.
- DDPM sampling is batched across episodes with each episode's own generator: every episode draws its
  initial noise and its per-step noise from its own generator in the order the sequential sampler
  draws them, and only the noise predictions (the UNet) run batched. A policy that does not declare a
  DDPM sampler (`policy.capabilities.sampler`: a bridge or a regression head) samples per episode.

Records come back in the sequential runner's order (task by task, episode by episode), and `on_record`
sees them in that order too. Batched kernels round differently from unbatched ones (oneDNN and the
matrix-multiply libraries pick other blocking for other batch sizes: ~1e-6 relative in the encoder),
and in a closed loop that is not harmless: `benchmarks/bench_episodes.py` found 3 of 8 full episodes of
an untrained STRNet with different metrics (and the run 1.85x as fast on a quiet machine;
docs/experiments.md). Known open problem; tests/test_bench_batched.py checks one live episode for exact
equality and several for what rounding cannot change.
"""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
from typing import Any, Callable, Iterable, Sequence

import numpy as np

# Backend queries whose inputs are row-stacked and whose outputs split back by rows.
_ROW_METHODS = {
    "encode_observations": 1,  # number of row-stacked positional arguments
    "encode_goals": 2,
    "encode": 2,
    "predict_distance": 1,
}


class _SlotBackend:
    """The backend one slot's agent sees: model queries go through the CallBatcher, the rest is the backend's."""

    def __init__(self, batcher: "CallBatcher", slot: int) -> None:
        self._batcher, self._slot = batcher, slot

    def __getattr__(self, name: str):
        return getattr(self._batcher.backend, name)

    def _call(self, method: str, *args):
        return self._batcher.request(self._slot, method, args)

    def encode_observations(self, frames):
        return self._call("encode_observations", frames)

    def encode_goals(self, current, goals):
        return self._call("encode_goals", current, goals)

    def fuse(self, obs_tokens, goal_tokens, goal_mask):
        return self._call("fuse", obs_tokens, goal_tokens, goal_mask)

    def encode(self, obs_img, goal_img, goal_mask):
        return self._call("encode", obs_img, goal_img, goal_mask)

    def predict_distance(self, cond):
        return self._call("predict_distance", cond)

    def sample(self, cond, num_samples, generator=None, obs_img=None, masked=None, guidance=1.0):
        return self._call("sample", cond, num_samples, generator, obs_img, masked, guidance)

    def sample_reference(self, cond, num_samples, generator=None, obs_img=None, masked=None, guidance=1.0):
        return self._call("sample_reference", cond, num_samples, generator, obs_img, masked, guidance)


class CallBatcher:
    """Collects the backend queries of several agents stepping in threads and answers them batched.

    `proxy(slot)` is the backend of slot `slot`'s agent. `run(jobs)` runs {slot: callable} (each an
    agent's control step) in threads; whenever every unfinished job waits on a query, the queries are
    grouped by kind and each group is answered with one call of the real backend.
    """

    def __init__(self, backend) -> None:
        self.backend = backend
        self._lock = threading.Condition()
        self._pending: dict[int, tuple[str, tuple]] = {}
        self._results: dict[int, tuple[bool, Any]] = {}
        self._graphs: dict[tuple, Any] = {}
        self.calls = 0  # batched backend calls made (for the benchmark)
        self.queries = 0  # queries answered

    def proxy(self, slot: int) -> _SlotBackend:
        return _SlotBackend(self, slot)

    # -- the agents' side --------------------------------------------------------------------------

    def request(self, slot: int, method: str, args: tuple):
        with self._lock:
            self._pending[slot] = (method, args)
            self._lock.notify_all()
            while slot not in self._results:
                self._lock.wait()
            ok, value = self._results.pop(slot)
        if not ok:
            raise value
        return value

    # -- the coordinator's side ----------------------------------------------------------------------

    def run(self, jobs: dict[int, Callable[[], Any]]) -> dict[int, Any]:
        """Run every job (slot -> callable) to completion; -> slot -> its return value (errors re-raised)."""
        outcomes: dict[int, tuple[bool, Any]] = {}

        def work(slot: int, job: Callable[[], Any]) -> None:
            try:
                value = (True, job())
            except BaseException as error:  # handed to the coordinator, re-raised there
                value = (False, error)
            with self._lock:
                outcomes[slot] = value
                self._lock.notify_all()

        threads = [threading.Thread(target=work, args=(slot, job), daemon=True) for slot, job in jobs.items()]
        for thread in threads:
            thread.start()
        while True:
            with self._lock:
                while len(outcomes) + len(self._pending) < len(jobs):
                    self._lock.wait()
                if len(outcomes) == len(jobs):
                    break
                pending, self._pending = self._pending, {}
            answers = self._answer(pending)
            with self._lock:
                self._results.update(answers)
                self._lock.notify_all()
        for thread in threads:
            thread.join()
        for slot in sorted(outcomes):
            ok, value = outcomes[slot]
            if not ok:
                raise value
        return {slot: value for slot, (_, value) in outcomes.items()}

    def _answer(self, pending: dict[int, tuple[str, tuple]]) -> dict[int, tuple[bool, Any]]:
        groups: dict[tuple, list[int]] = {}
        for slot, (method, args) in sorted(pending.items()):
            if method == "fuse":
                key = (method, args[2] is None)
            elif method == "sample":
                key = (method, int(args[1]), float(args[5]))  # the number of samples and the guidance
            else:
                key = (method,)
            groups.setdefault(key, []).append(slot)
        answers: dict[int, tuple[bool, Any]] = {}
        for key, slots in groups.items():
            calls = [pending[s][1] for s in slots]
            try:
                values = self._batched(key[0], calls)
                answers.update({s: (True, v) for s, v in zip(slots, values)})
            except Exception as error:  # every waiting agent gets the error
                answers.update({s: (False, error) for s in slots})
            self.queries += len(slots)
        return answers

    def _batched(self, method: str, calls: list[tuple]) -> list[Any]:
        backend = self.backend
        self.calls += 1
        if method in _ROW_METHODS:
            n = _ROW_METHODS[method]
            sizes = [len(c[0]) for c in calls]
            stacked = [np.concatenate([c[i] for c in calls]) for i in range(n)]
            rest = []
            if method == "encode":
                masks = [c[2] for c in calls]
                rest = [None if masks[0] is None else np.concatenate(masks)]
            return _split(getattr(backend, method)(*stacked, *rest), sizes)
        if method == "fuse":
            sizes = [len(c[0]) for c in calls]
            tokens = np.concatenate([c[0] for c in calls])
            goal_tokens = np.concatenate([c[1] for c in calls])
            mask = None if calls[0][2] is None else np.concatenate([c[2] for c in calls])
            return _split(backend.fuse(tokens, goal_tokens, mask), sizes)
        if method == "sample" and len(calls) > 1 and self._batched_ddpm():
            return self._sample_ddpm(calls)
        self.calls += len(calls) - 1
        return [getattr(backend, method)(*c) for c in calls]

    def _batched_ddpm(self) -> bool:
        """Whether sampling can be batched here: a DDPM policy behind the cached sampler, not reading frames."""
        backend = self.backend
        capabilities = getattr(backend.policy, "capabilities", None)
        return (getattr(capabilities, "sampler", None) == "ddpm" and getattr(backend, "sampler", None) is not None
                and not getattr(backend, "sampling_reads_frames", False))

    def _sample_ddpm(self, calls: list[tuple]) -> list[np.ndarray]:
        """DDPM sampling for several episodes' conditions (each (1, D)), each with its own generator.

        What `CachedSampler.sample` computes for each call alone: FiLM biases per condition, initial
        noise and step noise from the call's generator in the sequential order; the noise predictions of
        all calls are one batched UNet evaluation per diffusion step. Guided calls (all of a group share
        the guidance) add the rows of their goal-masked conditions to the same evaluation.
        """
        import torch

        from strnet.models.diffusion import guided_noise

        backend = self.backend
        policy, unet = backend.policy, backend.sampler.unet
        scheduler = policy.noise_scheduler
        device = backend.device
        num_samples, guidance = int(calls[0][1]), float(calls[0][5])
        shape = (num_samples, int(policy.config.len_traj_pred), 2)
        with torch.no_grad():
            conds = [torch.from_numpy(np.ascontiguousarray(c[0])).to(device) for c in calls]
            if any(c.shape[0] != 1 for c in conds):
                raise ValueError(f"batched sampling: every condition must be (1, D), got {[tuple(c.shape) for c in conds]}")
            if guidance != 1:
                for call in calls:
                    backend.check_guidance(call[4], guidance)
                conds = conds + [torch.from_numpy(np.ascontiguousarray(c[4])).to(device) for c in calls]
            timesteps = scheduler.timesteps.to(device)
            biases = [unet.film_biases(timesteps, c.expand(len(timesteps), -1)) for c in conds]  # per row block [(T, C)]
            xs = []
            for c, call in zip(conds[: len(calls)], calls):
                generator = call[2]  # (cond, num_samples, generator, obs_img, masked, guidance)
                gen_device = generator.device if generator is not None else c.device
                xs.append(torch.randn(shape, generator=generator, device=gen_device, dtype=c.dtype).to(device))
            for i, t in enumerate(scheduler.timesteps):
                x = torch.cat(xs if guidance == 1 else xs + xs)
                step_biases = [torch.cat([b[k][i : i + 1].expand(num_samples, -1) for b in biases]) for k in range(len(biases[0]))]
                eps = list(self._unet_graph(unet, x, step_biases)(x, step_biases).split(num_samples))
                if guidance != 1:
                    eps = [guided_noise(e, m, guidance) for e, m in zip(eps[: len(calls)], eps[len(calls) :])]
                xs = [scheduler.step(e, t, xe, generator=c[2]).prev_sample for e, xe, c in zip(eps, xs, calls)]
            return [policy.waypoints_from_normalized(x).reshape(1, *shape)[0].detach().cpu().numpy() for x in xs]

    def _unet_graph(self, unet, sample, biases):
        """The UNet's `forward_biased` traced for this number of rows (as the cached sampler traces it)."""
        import warnings

        import torch

        key = (id(unet), sample.shape[0], sample.device)
        if key not in self._graphs:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                self._graphs[key] = torch.jit.trace(_Biased(unet), (sample, biases), check_trace=False)
        return self._graphs[key]


def _split(array: np.ndarray, sizes: Sequence[int]) -> list[np.ndarray]:
    return np.split(array, np.cumsum(sizes)[:-1]) if len(sizes) > 1 else [array]


def _Biased(unet):
    """`unet.forward_biased` as a module's forward, for tracing."""
    from torch import nn

    class Biased(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.unet = unet

        def forward(self, sample, biases):
            return self.unet.forward_biased(sample, biases)

    return Biased()


# ---------------------------------------------------------------------------------------------------
# Worker processes: one simulator each


def _worker(conn, sim_config, render: bool) -> None:
    """Serve one simulator: ("start", (task, index, privileged)), ("step", (v, w, done)), ("record", args)."""
    import dataclasses
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from strnet.evaluation.runner import EpisodeLoop
    from strnet.evaluation.tasks import make_episode
    from strnet.sim.env import NavSim

    sim = NavSim(sim_config, render=render)
    loop = None
    while True:
        command, payload = conn.recv()
        try:
            if command == "start":
                task, index, privileged, max_steps = payload
                episode = make_episode(task, index, sim.config)
                if max_steps is not None and episode.max_steps > max_steps:
                    episode = dataclasses.replace(episode, max_steps=max_steps)
                loop = EpisodeLoop(sim, episode, privileged)
                conn.send((True, loop.start()))
            elif command == "step":
                conn.send((True, loop.advance(*payload)))
            elif command == "record":
                conn.send((True, loop.record(*payload)))
            elif command == "close":
                conn.send((True, None))
                return
            else:
                raise ValueError(f"unknown worker command {command!r}")
        except Exception as error:  # noqa: BLE001 - sent to the parent, which re-raises it
            conn.send((False, error))


class _Worker:
    def __init__(self, context, sim_config, render: bool) -> None:
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_worker, args=(child, sim_config, render), daemon=True)
        self.process.start()
        child.close()

    def send(self, command: str, payload: Any = None) -> None:
        self.conn.send((command, payload))

    def receive(self) -> Any:
        ok, value = self.conn.recv()
        if not ok:
            raise value
        return value

    def close(self) -> None:
        try:
            self.send("close")
            self.receive()
        except (OSError, EOFError):
            pass
        self.process.join(timeout=10)
        if self.process.is_alive():
            self.process.terminate()


def run_tasks_batched(agents: Sequence, tasks: Iterable, sim_config, episodes: int | None = None,
                      batcher: CallBatcher | None = None, on_record: Callable[[dict], None] | None = None,
                      progress: bool = True, render: bool = True, max_steps: int | None = None) -> list[dict[str, Any]]:
    """Every task's episodes with len(agents) episodes live at once; -> records in sequential order.

    `max_steps` caps every episode's control steps (short runs such as the experiment's smoke scale).
    `agents`: one agent per slot (policy agents built on `batcher.proxy(slot)`, see `build_agents`);
    `batcher`: the CallBatcher behind them (None for agents without a policy).
    """
    from tqdm import tqdm

    tasks = list(tasks)
    queue = [(task, index) for task in tasks for index in task.episode_indices(episodes)]
    order = {(t.name, t.env, i): n for n, (t, i) in enumerate(queue)}
    slots = len(agents)
    if slots < 1:
        raise ValueError("run_tasks_batched needs at least one agent (slot)")
    context = mp.get_context("spawn")  # a fresh interpreter per simulator: no inherited GL or OpenMP state
    workers = [_Worker(context, sim_config, render) for _ in range(min(slots, len(queue)))]
    done: dict[int, dict] = {}
    emitted = 0
    records_seen: list[dict] = []
    live: dict[int, dict[str, Any]] = {}  # slot -> {"task", "index", "observation", "agent_time"}
    next_episode = 0
    try:
        with tqdm(total=len(queue), disable=not progress, unit="ep", desc="bench") as bar:
            def start(slot: int) -> None:
                nonlocal next_episode
                task, index = queue[next_episode]
                next_episode += 1
                workers[slot].send("start", (task, index, agents[slot].privileged, max_steps))
                live[slot] = {"task": task, "index": index, "agent_time": 0.0, "starting": True}

            for slot in range(len(workers)):
                if next_episode < len(queue):
                    start(slot)
            while live:
                for slot, state in live.items():
                    if state.pop("starting", False):
                        info, observation = workers[slot].receive()
                        agents[slot].reset(info)
                        state["observation"] = observation
                jobs = {slot: (lambda a=agents[slot], o=state["observation"]: _timed_act(a, o)) for slot, state in live.items()}
                if batcher is not None:
                    actions = batcher.run(jobs)
                else:
                    actions = {slot: job() for slot, job in jobs.items()}
                for slot, ((v, w), seconds) in actions.items():
                    live[slot]["agent_time"] += seconds
                    workers[slot].send("step", (v, w, agents[slot].done))
                finished = []
                for slot in list(live):
                    observation = workers[slot].receive()
                    if observation is None:
                        finished.append(slot)
                    else:
                        live[slot]["observation"] = observation
                for slot in finished:
                    state, agent = live.pop(slot), agents[slot]
                    workers[slot].send("record", (state["agent_time"], agent.localisation, agent.episode_extras()))
                    record = workers[slot].receive()
                    done[order[(state["task"].name, state["task"].env, state["index"])]] = record
                    records_seen.append(record)
                    rate = np.mean([r["success"] for r in records_seen])
                    bar.set_postfix_str(f"{state['task'].label} SR {rate:.0%}")
                    bar.update(1)
                    if next_episode < len(queue):
                        start(slot)
                while emitted in done and on_record is not None:
                    on_record(done[emitted])
                    emitted += 1
    finally:
        for worker in workers:
            worker.close()
    return [done[n] for n in range(len(queue))]


def _timed_act(agent, observation) -> tuple[tuple[float, float], float]:
    t0 = time.perf_counter()
    action = agent.act(observation)
    return action, time.perf_counter() - t0


def build_agents(spec: str, count: int, arch: str | None = None, device: str = "cpu", navigation=None, policy=None):
    """`count` agents for the batched runner -> (agents, label, batcher or None); `navigation`: a policy's
    `NavigationConfig` (None: the defaults).

    A registered agent ("expert", "random") is built `count` times; otherwise the policy (loaded from
    `spec`, or `policy` when given) drives `count` PolicyAgents over one shared backend through a
    CallBatcher.
    """
    from strnet.evaluation.agents import AGENTS
    from strnet.evaluation.policy_agent import (
        NavigationConfig,
        PolicyAgent,
        agent_label,
        build_reference_agent,
        reference_agent_label,
    )

    navigation = navigation or NavigationConfig()
    if policy is None and spec in AGENTS:
        agents = [build_reference_agent(spec, navigation) for _ in range(count)]
        return agents, reference_agent_label(spec, navigation), None
    from strnet.deploy.backend import TorchBackend

    if policy is None:
        from strnet.loading import load_policy

        policy = load_policy(spec, arch=arch, device=device)
    batcher = CallBatcher(TorchBackend(policy.eval(), device=device))
    agents = []
    for slot in range(count):
        agent = PolicyAgent(policy, navigation, device=device)
        agent.backend = batcher.proxy(slot)  # the Navigator is built on it at every reset
        agents.append(agent)
    return agents, agent_label(spec, navigation), batcher
