"""A learned strnet policy as a benchmark agent, driven by the deployment `Navigator`.

The closed loop is exactly what a robot runs (DESIGN.md section 6; `strnet.deploy.navigator`): the
frame-feature cache, localisation over topological-map nodes closest-r..closest+r with the distance
head, the subgoal (closest node, or the next one when it is within `close_threshold`), sampled
trajectories, waypoint `waypoint_index` of sample 0 scaled by max_v / frame_rate, and the reference PD
rule. The only benchmark-specific piece is the noisy_subgoal task's perturbation of the chosen node,
passed to the Navigator as its `subgoal_hook`. The goal counts as reached when the closest node is the
last one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from strnet.evaluation.agents import Agent, EpisodeInfo, SubgoalNoise


@dataclass(frozen=True)
class NavigationConfig:
    """Deployment knobs (reference defaults): search radius r, close threshold (frames), samples, waypoint index."""

    radius: int = 4
    close_threshold: float = 3.0
    num_samples: int = 8
    waypoint_index: int = 2

    def __post_init__(self) -> None:
        if self.radius < 1 or self.close_threshold < 0 or self.num_samples < 1 or self.waypoint_index < 0:
            raise ValueError(f"invalid navigation config {self}")


def load_policy(spec: str, arch: str | None = None, device: str = "cpu"):
    """A policy from a reference checkpoint file or a strnet run / checkpoint folder (EMA weights first)."""
    from strnet.deploy.backend import load_policy as load_deployable

    policy = load_deployable(spec)
    if arch is not None and policy.arch != arch:
        raise ValueError(f"{spec} holds a {policy.arch} policy, but --arch {arch} was given")
    return policy.to(device).eval()


class PolicyAgent(Agent):
    """Drives a strnet policy through the episode's topological map with `strnet.deploy.Navigator`."""

    def __init__(self, policy, navigation: NavigationConfig = NavigationConfig(), device: str = "cpu"):
        super().__init__()
        from strnet.deploy.backend import TorchBackend

        self.backend = TorchBackend(policy, device=device)
        self.navigation = navigation
        self.last_waypoints: np.ndarray | None = None

    def reset(self, info: EpisodeInfo) -> None:
        from strnet.deploy.navigator import Navigator, NavigatorConfig
        from strnet.deploy.robot_config import RobotConfig
        from strnet.deploy.topomap import Topomap

        super().reset(info)
        if not info.node_images:
            raise ValueError("PolicyAgent needs topological-map node images in EpisodeInfo.node_images")
        robot = info.robot
        nav = self.navigation
        config = NavigatorConfig(
            radius=nav.radius,
            close_threshold=nav.close_threshold,
            num_samples=nav.num_samples,
            waypoint_index=nav.waypoint_index,
            pad_context=True,  # the first frame repeats until the context fills, so the robot moves at once
            robot=RobotConfig(max_v=robot.max_v, max_w=robot.max_w, frame_rate=robot.frame_rate),
        )
        self.noise = SubgoalNoise(info.task.subgoal_noise_prob, info.task.subgoal_noise_max, np.random.default_rng([info.seed, 17]))
        self.navigator = Navigator(self.backend, config, seed=int(info.seed), subgoal_hook=self.noise)
        self.navigator.reset(Topomap(images=[np.asarray(img) for img in info.node_images]))
        self.robot_config = config.robot
        self.last_waypoints = None

    def act(self, observation: dict[str, Any]) -> tuple[float, float]:
        from strnet.deploy.pd_controller import pd_command

        decision = self.navigator.step(np.asarray(observation["rgb"]))
        self.last_waypoints = decision.trajectories[0]
        if decision.reached:
            self.done = True
        robot = self.robot_config
        return pd_command(decision.waypoint, robot.max_v, robot.max_w, robot.dt)
