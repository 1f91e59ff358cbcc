"""A learned strnet policy as a benchmark agent, driven by the deployment `Navigator`.

The closed loop is exactly what a robot runs (docs/design.md, "Deployment"; `strnet.deploy.navigator`): the
frame-feature cache, localisation over topological-map nodes closest-r..closest+r with the distance
head, the subgoal (closest node, or the next one when it is within `close_threshold`), sampled
trajectories, waypoint `waypoint_index` of sample 0 scaled by max_v / frame_rate, and the reference PD
rule. The only benchmark-specific piece is the noisy_subgoal task's perturbation of the chosen node,
passed to the Navigator as its `subgoal_hook`. The goal counts as reached when the closest node is the
last one.

Localisation (`NavigationConfig.localisation`, `strnet bench --localisation`):
- "learned" (default): the distance head localises, as on a robot;
- "oracle": the agent is privileged and the simulator's pose localises instead: the closest node is
  the node nearest to the robot within the Navigator's window (`localisation.nearest_node`, as the
  expert localises), the subgoal is the next node, and the agent never declares arrival (the
  runner's success radius ends the episode), so only the actions towards each subgoal are learned.
  Each episode record also gets `learned_top1`: the fraction of steps at which the distance head's
  arg-min over the window picked that true node, and two measures of the actions against their labels
  (the expert's next positions from the same pose, `strnet.sim.expert.expert_waypoints`, as the
  `labels` agent follows them): `label_bearing_error_deg`, the mean absolute difference between the
  bearings of the followed waypoint and of the label's, and `label_bearing_deg`, the label's mean
  absolute bearing, which is the error of a policy that always drives straight ahead.

With learned localisation each record gets the closest node of every decision (`closest_nodes`) and
the Navigator's search radius (`localisation_radius`); the episode loop sets beside it the true node of each driven pose (`true_nodes`, found as the oracle finds
it, after the episode and in the same radius, so the agent never sees a pose) and the fractions of decisions at the true node
and ahead of it (`closest_at_true`, `closest_ahead`; `strnet.evaluation.localisation.closed_loop_trace`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from strnet.deploy.navigator import NavigatorConfig
from strnet.evaluation.agents import Agent, EpisodeInfo, SubgoalNoise
from strnet.evaluation.localisation import nearest_node
from strnet.geometry import wrap_angle

LOCALISATION_MODES = ("learned", "oracle")


@dataclass
class NavigationConfig(NavigatorConfig):
    """The deployment Navigator's configuration (reference defaults; its robot comes from the episode's
    simulated robot) plus where localisation comes from ("learned" or "oracle", see the module
    docstring). The first frame repeats until the context fills (`pad_context`), so the robot moves at once."""

    pad_context: bool = True
    localisation: str = "learned"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.localisation not in LOCALISATION_MODES:
            raise ValueError(f"NavigationConfig: localisation={self.localisation!r} is not one of {LOCALISATION_MODES}")


def refuse_policy_options(spec: str, navigation: NavigationConfig) -> None:
    """Raise for options that only a learned policy has, asked of the reference agent `spec` (the
    followed waypoint also applies to the `labels` agent, which follows the expert's labels as a policy's
    samples are followed)."""
    if spec != "labels" and navigation.waypoint_index != NavigationConfig.waypoint_index:
        raise ValueError(f"--waypoint-index applies to a learned policy or the 'labels' agent; the {spec!r} agent "
                         "follows no predicted waypoints")
    localisation, sample_choice = navigation.localisation, navigation.sample_choice
    if localisation != "learned":
        raise ValueError(f"--localisation {localisation} applies to a learned policy; the {spec!r} agent does not use "
                         "the distance head (the expert localises with the true pose, the random agent not at all)")
    if sample_choice != "first":
        raise ValueError(f"--sample-choice {sample_choice} applies to a learned policy; the {spec!r} agent samples nothing")
    if navigation.guidance != NavigationConfig.guidance:
        raise ValueError(f"--guidance {navigation.guidance:g} applies to a learned policy; the {spec!r} agent samples nothing")
    for key in ("radius", "close_threshold", "arrival_threshold", "arrival_confirmations", "lookahead", "backtrack"):
        if getattr(navigation, key) != getattr(NavigationConfig, key):  # the dataclass field's default
            flag = "--" + key.replace("_", "-")
            raise ValueError(f"{flag} applies to a learned policy's topological-map navigation; the {spec!r} agent does not use it")


def agent_label(spec: str, navigation: NavigationConfig) -> str:
    """The report's name of a policy agent: the checkpoint, its localisation and the options that are not the reference's."""
    label = f"{Path(str(spec)).name}, {navigation.localisation} localisation"
    if navigation.sample_choice != "first":
        label += ", the samples' mean followed"
    if navigation.guidance != NavigationConfig.guidance:
        label += f", guidance {navigation.guidance:g}"
    if navigation.radius != NavigationConfig.radius:
        label += f", radius {navigation.radius}"
    if navigation.close_threshold != NavigationConfig.close_threshold:
        label += f", close threshold {navigation.close_threshold:g}"
    if navigation.arrival_threshold is not None:
        label += f", arrival below distance {navigation.arrival_threshold:g}"
    if navigation.arrival_confirmations != NavigationConfig.arrival_confirmations:
        label += f", arrival at {navigation.arrival_confirmations} decisions in a row"
    if navigation.backtrack is not None:
        label += f", at most {navigation.backtrack} node(s) back"
    if navigation.lookahead:
        label += f", subgoal {navigation.lookahead} node(s) further"
    return label + _waypoint_label(navigation)


def _waypoint_label(navigation: NavigationConfig) -> str:
    """The report's note of a followed waypoint that is not the reference's ("" for the reference's)."""
    if navigation.waypoint_index == NavigationConfig.waypoint_index:
        return ""
    return f", waypoint {navigation.waypoint_index} followed"


def build_reference_agent(spec: str, navigation: NavigationConfig):
    """The registered agent `spec` ("expert", "random", "labels") after refusing the options it does not use;
    the `labels` agent follows `navigation.waypoint_index`."""
    from strnet.evaluation.agents import AGENTS

    refuse_policy_options(spec, navigation)
    if spec == "labels":
        return AGENTS.build(spec, waypoint_index=navigation.waypoint_index)
    return AGENTS.build(spec)


def reference_agent_label(spec: str, navigation: NavigationConfig) -> str:
    """The report's name of a registered agent: its name, and the followed waypoint where not the reference's."""
    return spec + _waypoint_label(navigation)


class PolicyAgent(Agent):
    """Drives a strnet policy through the episode's topological map with `strnet.deploy.Navigator`."""

    def __init__(self, policy, navigation: NavigationConfig | None = None, device: str = "cpu"):
        super().__init__()
        navigation = navigation or NavigationConfig()
        from strnet.deploy.backend import TorchBackend

        self.backend = TorchBackend(policy, device=device)
        self.navigation = navigation
        self.localisation = navigation.localisation
        self.privileged = navigation.localisation == "oracle"  # the runner then passes the true pose
        self.last_waypoints: np.ndarray | None = None

    def reset(self, info: EpisodeInfo) -> None:
        from strnet.deploy.navigator import Navigator
        from strnet.deploy.topomap import Topomap

        super().reset(info)
        if not info.node_images:
            raise ValueError("PolicyAgent needs topological-map node images in EpisodeInfo.node_images")
        # The policy is deployed with the simulated robot's limits and control rate (one RobotConfig).
        config = dataclasses.replace(self.navigation, robot=info.robot)
        self.noise = SubgoalNoise(info.task.subgoal_noise_prob, info.task.subgoal_noise_max, np.random.default_rng([info.seed, 17]))
        self.navigator = Navigator(self.backend, config, seed=int(info.seed), subgoal_hook=self.noise)
        self.navigator.reset(Topomap(images=[np.asarray(img) for img in info.node_images]))
        self.robot_config = config.robot
        self.last_waypoints = None
        self.node_positions = np.asarray(info.node_poses, dtype=float)[:, :2]
        self.true_node = 0
        self.learned_hits = self.localised_steps = 0
        self.field = info.episode.field if self.privileged else None
        self.bearing_error = self.label_bearing = 0.0
        self.label_steps = 0
        self.closest_nodes: list[int] = []

    def act(self, observation: dict[str, Any]) -> tuple[float, float]:
        from strnet.deploy.pd_controller import pd_command

        oracle = self.privileged
        if oracle:
            self.true_node = nearest_node(observation["pose"], self.node_positions, self.true_node, self.navigation.radius)
        decision = self.navigator.step(np.asarray(observation["rgb"]), closest_node=self.true_node if oracle else None)
        self.last_waypoints = decision.trajectories[0]
        if oracle:
            self.localised_steps += 1
            self.learned_hits += int(decision.window[0] + int(np.argmin(decision.distances)) == self.true_node)
            self._compare_with_label(observation["pose"], decision.waypoint)
        else:
            self.closest_nodes.append(-1 if decision.closest_node is None else int(decision.closest_node))  # -1: not ready
            self.done = decision.reached
        robot = self.robot_config
        return pd_command(decision.waypoint, robot.max_v, robot.max_w, robot.dt)

    def _compare_with_label(self, pose, waypoint: np.ndarray) -> None:
        from strnet.sim.expert import expert_waypoints

        if not self.field.reachable(np.asarray(pose)[:2]):
            return  # pushed into a pocket of the planner's grid with no path to the goal: no label exists there
        self.label_steps += 1
        label = expert_waypoints(self.field, self.robot_config, pose, self.backend.len_traj_pred)[self.navigation.waypoint_index]
        followed, wanted = np.arctan2(waypoint[1], waypoint[0]), np.arctan2(label[1], label[0])
        self.bearing_error += float(np.degrees(abs(wrap_angle(followed - wanted))))
        self.label_bearing += float(np.degrees(abs(wanted)))

    def episode_extras(self) -> dict[str, Any]:
        if not self.privileged:
            return {"closest_nodes": list(self.closest_nodes), "localisation_radius": self.navigation.radius}
        steps, labelled = self.localised_steps, self.label_steps
        nan = float("nan")
        return {"learned_top1": self.learned_hits / steps if steps else nan,
                "label_bearing_error_deg": self.bearing_error / labelled if labelled else nan,
                "label_bearing_deg": self.label_bearing / labelled if labelled else nan}
