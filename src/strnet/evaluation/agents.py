"""Agents for the closed-loop benchmark: a small interface and the reference agents.

An agent gets `reset(info)` at the start of an episode and `act(observation) -> (v, w)` every control
step. `observation["rgb"]` is the camera frame (H, W, 3) uint8; privileged agents (`privileged = True`)
also get `observation["pose"]` (x, y, yaw) and the episode's scene through `info.episode`. An agent
that believes it has arrived sets `done = True` (a false arrival is a "missed goal" failure).
Agents register in `AGENTS` by name; the learned-policy adapter lives in `policy_agent.py`.

`labels` is a diagnostic: a policy that predicts its training labels exactly (the noise-free expert's
next positions from wherever the robot is, `strnet.sim.expert.expert_waypoints`), driven through the
deployment's own waypoint choice and PD rule. It shows what the control loop allows with perfect
predictions, so that a learned policy's failures can be put on its predictions or on the loop.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from strnet.registry import Registry

AGENTS: Registry = Registry("agent")


@dataclass
class EpisodeInfo:
    """What an agent learns at reset: goal image, topological map images and node poses, the task."""

    goal_image: np.ndarray | None
    node_images: list[np.ndarray]
    node_poses: np.ndarray
    task: Any
    seed: int
    robot: Any
    episode: Any = None  # the full Episode (scene, grid, cost-to-go): privileged agents only
    extras: dict = field(default_factory=dict)


class Agent(abc.ABC):
    """Base class: override `reset` and `act`."""

    privileged = False
    needs_images = True
    localisation: str | None = None  # "learned" / "oracle" for agents that localise on the topological map

    def __init__(self) -> None:
        self.done = False

    def reset(self, info: EpisodeInfo) -> None:
        self.done = False

    def episode_extras(self) -> dict[str, Any]:
        """Agent-specific figures of the episode just run, added to its record."""
        return {}

    @abc.abstractmethod
    def act(self, observation: dict[str, Any]) -> tuple[float, float]:
        """The (v, w) command for this control step."""


class SubgoalNoise:
    """Perturbs a selected subgoal index: with probability `prob` add a non-zero offset from [-size, size]."""

    def __init__(self, prob: float, size: int, rng: np.random.Generator):
        if not 0 <= prob <= 1 or size < 0:
            raise ValueError(f"subgoal noise needs prob in [0, 1] and size >= 0, got {prob}, {size}")
        self.prob, self.size, self.rng = prob, size, rng
        self.perturbations = 0

    def __call__(self, index: int, num_nodes: int) -> int:
        if self.size == 0 or self.prob == 0 or self.rng.uniform() >= self.prob:
            return index
        offsets = [k for k in range(-self.size, self.size + 1) if k != 0]
        self.perturbations += 1
        return int(np.clip(index + offsets[int(self.rng.integers(len(offsets)))], 0, num_nodes - 1))


@AGENTS.register("expert")
class ExpertAgent(Agent):
    """Privileged: plans on the true free space and follows by pure pursuit.

    Without subgoal noise it drives the cost-to-go path to the goal. With subgoal noise it navigates
    the topological map the way a policy would (closest node, next node as subgoal, perturbed index),
    planning to the chosen node; so `noisy_subgoal` measures what the perturbation alone costs.
    """

    privileged = True
    needs_images = False

    def reset(self, info: EpisodeInfo) -> None:
        from strnet.sim.expert import ExpertDriver, PurePursuit

        super().reset(info)
        self.info = info
        episode = info.episode
        if episode is None:
            raise ValueError("ExpertAgent is privileged: EpisodeInfo.episode must carry the scene")
        self.robot = info.robot
        self.noise = SubgoalNoise(info.task.subgoal_noise_prob, info.task.subgoal_noise_max, np.random.default_rng([info.seed, 11]))
        self.use_nodes = info.task.subgoal_noise_prob > 0
        self.driver = ExpertDriver(episode.field, self.robot)
        self.closest = 0
        self.fields: dict[int, Any] = {len(episode.nodes) - 1: episode.field}
        self.follower: PurePursuit | None = None
        self.subgoal = -1
        self._pursuit_cls = PurePursuit

    def _field(self, node: int):
        from strnet.sim.planner import CostToGo

        if node not in self.fields:
            self.fields[node] = CostToGo(self.info.episode.grid, self.info.episode.nodes[node, :2])
        return self.fields[node]

    def act(self, observation: dict[str, Any]) -> tuple[float, float]:
        pose = np.asarray(observation["pose"], dtype=float)
        if not self.use_nodes:
            return self.driver.command(pose)
        nodes = self.info.episode.nodes
        last = len(nodes) - 1
        lo, hi = max(self.closest - 3, 0), min(self.closest + 3, last)
        d = np.linalg.norm(nodes[lo : hi + 1, :2] - pose[:2], axis=1)
        self.closest = lo + int(np.argmin(d))
        subgoal = min(self.closest + 1, last)
        subgoal = self.noise(subgoal, len(nodes))
        if subgoal != self.subgoal or self.follower is None:
            self.subgoal = subgoal
            self.follower = self._pursuit_cls(self._field(subgoal).path(pose[:2]), self.robot)
        return self.follower.command(pose)


@AGENTS.register("labels")
class LabelAgent(Agent):
    """Privileged: follows waypoint `waypoint_index` of the expert's next `len_traj_pred` positions
    (the trajectory label of a demonstration through the current pose) with the reference PD rule, as
    the deployment Navigator follows a sampled trajectory. The waypoints stay in metres, i.e. the data's
    waypoint spacing is taken to be max_v / frame_rate, the length the Navigator scales by."""

    privileged = True
    needs_images = False

    def __init__(self, waypoint_index: int = 2, len_traj_pred: int = 8) -> None:
        super().__init__()
        if not 0 <= waypoint_index < len_traj_pred:
            raise ValueError(f"LabelAgent: waypoint_index={waypoint_index} must lie in [0, len_traj_pred={len_traj_pred})")
        self.waypoint_index, self.len_traj_pred = waypoint_index, len_traj_pred

    def reset(self, info: EpisodeInfo) -> None:
        super().reset(info)
        if info.episode is None:
            raise ValueError("LabelAgent is privileged: EpisodeInfo.episode must carry the scene")
        self.field, self.robot = info.episode.field, info.robot

    def act(self, observation: dict[str, Any]) -> tuple[float, float]:
        from strnet.deploy.pd_controller import pd_command
        from strnet.sim.expert import expert_waypoints

        if not self.field.reachable(np.asarray(observation["pose"])[:2]):
            return 0.0, 0.0  # no path to the goal from here, so no label: stand (the episode fails)
        waypoints = expert_waypoints(self.field, self.robot, observation["pose"], self.len_traj_pred)
        return pd_command(waypoints[self.waypoint_index], self.robot.max_v, self.robot.max_w, self.robot.dt)


@AGENTS.register("random")
class RandomAgent(Agent):
    """Uniform random forward speed and turn rate each step (seeded per episode)."""

    needs_images = False

    def reset(self, info: EpisodeInfo) -> None:
        super().reset(info)
        self.robot = info.robot
        self.rng = np.random.default_rng([info.seed, 13])

    def act(self, observation: dict[str, Any]) -> tuple[float, float]:
        return float(self.rng.uniform(0.0, self.robot.max_v)), float(self.rng.uniform(-self.robot.max_w, self.robot.max_w))
