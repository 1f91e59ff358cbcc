"""The closed-loop runner: episodes of a task, an agent, the simulator and the measures.

Each episode loads its scene, renders the goal image and the topological-map node images, resets the
agent, then loops act -> step until the robot is within the success radius (success), the agent
declares arrival elsewhere (missed goal), the stuck detector fires, or the time limit passes.
Records are plain dicts (one JSON line each); `run_tasks` adds a tqdm bar with the running success rate.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from strnet.evaluation.agents import Agent, EpisodeInfo
from strnet.evaluation.metrics import StepRecord, build_measures, episode_outcome
from strnet.evaluation.tasks import Episode, TaskSpec, make_episode


class EpisodeLoop:
    """One episode of the closed loop, stepped from outside: the simulator side of `run_episode`.

    `start()` loads the scene and returns the agent's `EpisodeInfo` and first observation;
    `advance(v, w, agent_done)` applies one command and returns the next observation, or None when the
    episode has ended (success, the agent's arrival, stuck, or the time limit); `record(...)` is the
    episode's record. `run_episode` drives it with one agent; the batched runner
    (`strnet.evaluation.batched_runner`) drives one per worker process, so both run the same loop.
    """

    def __init__(self, sim, episode: Episode, privileged: bool) -> None:
        self.sim, self.episode, self.privileged = sim, episode, privileged
        self.goal_xy = np.asarray(episode.goal[:2])
        self.measures = build_measures()
        self.trajectory: list[np.ndarray] = []
        self.stuck = self.success = self.agent_done = self.finished = False
        self.steps = 0
        self.sim_time = 0.0
        self.obs = None

    def start(self) -> tuple[EpisodeInfo, dict[str, Any]]:
        sim, episode = self.sim, self.episode
        sim.load(episode.layout, grid=episode.grid)
        self.obs = sim.reset(episode.start)
        node_images = [sim.observe(pose) for pose in episode.nodes] if sim.render_enabled else []
        goal_image = sim.observe(episode.goal) if sim.render_enabled else None
        info = EpisodeInfo(goal_image=goal_image, node_images=node_images, node_poses=episode.nodes, task=episode.task,
                           seed=episode.seed, robot=sim.config.robot, episode=episode if self.privileged else None)
        for m in self.measures.values():
            m.reset(episode, episode.start)
        self.trajectory = [sim.pose.copy()]
        self.finished = episode.max_steps <= 0
        return info, self.observation()

    def observation(self) -> dict[str, Any]:
        observation: dict[str, Any] = {"rgb": self.obs, "step": self.steps}
        if self.privileged:
            observation["pose"] = self.sim.pose.copy()
        return observation

    def advance(self, v: float, w: float, agent_done: bool) -> dict[str, Any] | None:
        """Apply (v, w); `agent_done` is the agent's `done` after choosing it. -> next observation or None."""
        if self.finished:
            raise RuntimeError(f"episode {self.episode.task.label}/{self.episode.index} has already ended")
        t1 = time.perf_counter()
        self.obs, step = self.sim.step(v, w)
        self.sim_time += time.perf_counter() - t1
        self.steps += 1
        distance = float(np.linalg.norm(step.pose[:2] - self.goal_xy))
        record = StepRecord(position=step.pose, in_contact=step.in_contact, distance_to_goal=distance)
        for m in self.measures.values():
            m.update(record)
        self.trajectory.append(step.pose.copy())
        self.agent_done = bool(agent_done)
        if self.measures["success"].value():
            self.success = True
        elif agent_done:
            pass
        elif step.stuck:
            self.stuck = True
        else:
            self.finished = self.steps >= self.episode.max_steps
            return None if self.finished else self.observation()
        self.finished = True
        return None

    def record(self, agent_time: float = 0.0, localisation: str | None = None, extras: dict | None = None) -> dict[str, Any]:
        """The episode's record (metrics, outcome, timing and the trajectory); agent figures given."""
        episode, measures = self.episode, self.measures
        extras = dict(extras or {})
        poses = np.stack(self.trajectory)
        if "closest_nodes" in extras:  # a learned localisation's trace against the true node of each pose
            from strnet.evaluation.localisation import closed_loop_trace

            trace = closed_loop_trace(poses, episode.nodes, extras["closest_nodes"], extras["localisation_radius"])
            extras.update(trace)
        distance = measures["distance_to_goal"].value()
        success, failure = episode_outcome(distance, episode.success_radius, self.steps, episode.max_steps, self.stuck,
                                           self.agent_done and not self.success)
        return {
            "task": episode.task.name,
            "env": episode.task.env,
            "family": episode.task.family,
            "episode": episode.index,
            "seed": episode.seed,
            "success": bool(success),
            "failure": failure,
            "steps": self.steps,
            "max_steps": episode.max_steps,
            "collisions": int(measures["collisions"].value()),
            "path_length": measures["path_length"].value(),
            "shortest_path": episode.shortest_path,
            "nodes": len(episode.nodes),
            "spl": measures["spl"].value() if success else 0.0,
            "final_distance": distance,
            "closest_approach": measures["closest_approach"].value(),
            "success_radius": episode.success_radius,
            "agent_time_s": agent_time,
            "sim_time_s": self.sim_time,
            "start": [float(v) for v in episode.start],
            "goal": [float(v) for v in episode.goal],
            "route": np.round(episode.route, 3).tolist(),
            "trajectory": np.round(poses, 3).tolist(),
            "localisation": localisation,
            **extras,
        }


def run_episode(sim, agent: Agent, episode: Episode) -> dict[str, Any]:
    """Run one episode; returns its record (metrics, outcome, timing and the trajectory)."""
    loop = EpisodeLoop(sim, episode, agent.privileged)
    info, observation = loop.start()
    agent.reset(info)
    agent_time = 0.0
    while observation is not None and not loop.finished:
        t0 = time.perf_counter()
        v, w = agent.act(observation)
        agent_time += time.perf_counter() - t0
        observation = loop.advance(v, w, agent.done)
    return loop.record(agent_time, agent.localisation, agent.episode_extras())


def run_tasks(sim, agent: Agent, tasks: Iterable[TaskSpec], episodes: int | None = None,
              on_record: Callable[[dict], None] | None = None, progress: bool = True) -> list[dict[str, Any]]:
    """Run every task's episodes (its own count, or `episodes`) with one progress bar."""
    from tqdm import tqdm

    tasks = list(tasks)
    indices = [t.episode_indices(episodes) for t in tasks]
    records: list[dict[str, Any]] = []
    with tqdm(total=sum(map(len, indices)), disable=not progress, unit="ep", desc="bench") as bar:
        for task, task_indices in zip(tasks, indices):
            for index in task_indices:
                episode = make_episode(task, index, sim.config)
                record = run_episode(sim, agent, episode)
                records.append(record)
                if on_record is not None:
                    on_record(record)
                rate = np.mean([r["success"] for r in records])
                bar.set_postfix_str(f"{task.label} SR {rate:.0%}")
                bar.update(1)
    return records


def write_jsonl(path: Path, records: Iterable[dict]) -> None:
    with open(path, "w") as f:
        for r in records:
            f.write(json.dumps(r) + "\n")
