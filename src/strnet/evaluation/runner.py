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


def run_episode(sim, agent: Agent, episode: Episode) -> dict[str, Any]:
    """Run one episode; returns its record (metrics, outcome, timing and the trajectory)."""
    sim.load(episode.layout, grid=episode.grid)
    obs = sim.reset(episode.start)
    node_images = [sim.observe(pose) for pose in episode.nodes] if sim.render_enabled else []
    goal_image = sim.observe(episode.goal) if sim.render_enabled else None
    info = EpisodeInfo(goal_image=goal_image, node_images=node_images, node_poses=episode.nodes, task=episode.task,
                       seed=episode.seed, robot=sim.config.robot, episode=episode if agent.privileged else None)
    agent.reset(info)
    measures = build_measures()
    for m in measures.values():
        m.reset(episode, episode.start)
    trajectory = [sim.pose.copy()]
    contacts = []
    stuck = False
    success = False
    agent_time = sim_time = 0.0
    steps = 0
    goal_xy = np.asarray(episode.goal[:2])
    while steps < episode.max_steps:
        observation: dict[str, Any] = {"rgb": obs, "step": steps}
        if agent.privileged:
            observation["pose"] = sim.pose.copy()
        t0 = time.perf_counter()
        v, w = agent.act(observation)
        t1 = time.perf_counter()
        obs, step = sim.step(v, w)
        sim_time += time.perf_counter() - t1
        agent_time += t1 - t0
        steps += 1
        distance = float(np.linalg.norm(step.pose[:2] - goal_xy))
        record = StepRecord(position=step.pose, in_contact=step.in_contact, distance_to_goal=distance)
        for m in measures.values():
            m.update(record)
        trajectory.append(step.pose.copy())
        contacts.append(step.in_contact)
        if measures["success"].value():
            success = True
            break
        if agent.done:
            break
        if step.stuck:
            stuck = True
            break
    distance = measures["distance_to_goal"].value()
    success, failure = episode_outcome(distance, episode.success_radius, steps, episode.max_steps, stuck, agent.done and not success)
    return {
        "task": episode.task.name,
        "env": episode.task.env,
        "family": episode.task.family,
        "episode": episode.index,
        "seed": episode.seed,
        "success": bool(success),
        "failure": failure,
        "steps": steps,
        "max_steps": episode.max_steps,
        "collisions": int(measures["collisions"].value()),
        "path_length": measures["path_length"].value(),
        "shortest_path": episode.shortest_path,
        "spl": measures["spl"].value() if success else 0.0,
        "final_distance": distance,
        "agent_time_s": agent_time,
        "sim_time_s": sim_time,
        "start": [float(v) for v in episode.start],
        "goal": [float(v) for v in episode.goal],
        "route": np.round(episode.route, 3).tolist(),
        "trajectory": np.round(np.stack(trajectory), 3).tolist(),
        "localisation": agent.localisation,
        **agent.episode_extras(),
    }


def run_tasks(sim, agent: Agent, tasks: Iterable[TaskSpec], episodes: int | None = None,
              on_record: Callable[[dict], None] | None = None, progress: bool = True) -> list[dict[str, Any]]:
    """Run every task's episodes (its own count, or `episodes`) with one progress bar."""
    from tqdm import tqdm

    tasks = list(tasks)
    counts = [episodes if episodes is not None else t.episodes for t in tasks]
    records: list[dict[str, Any]] = []
    with tqdm(total=sum(counts), disable=not progress, unit="ep", desc="bench") as bar:
        for task, count in zip(tasks, counts):
            for index in range(count):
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
