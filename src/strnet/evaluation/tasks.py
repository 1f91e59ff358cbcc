"""Benchmark tasks (docs/design.md, "Closed-loop benchmark"): basic, adaptation, long_range and noisy_subgoal, each indoor
and outdoor, and the seeded episodes they expand to.

- ``basic``: short routes (3-10 m) in the training scene families.
- ``adaptation``: the basic routes' scene geometry (same seeds) with the `*_adapt` families' unseen
  textures, lighting and obstacle layouts.
- ``long_range``: 18-40 m routes followed through a topological map.
- ``noisy_subgoal``: the long-range routes with the selected subgoal index perturbed: at each step,
  with probability 0.2, by a non-zero offset drawn uniformly from [-2, 2] (clamped to the map).
Evaluation scene seeds come from `strnet.sim.seeds.eval_scene_seed` (disjoint from data generation).

Every task's topological map has a node every `NODE_SPACING_M` (0.4 m) of its route: the reference
records its maps with an image every second of a drive (`create_topomap.py`, dt = 1 s), which at the
expert's mean 0.41 m/s (4 frames of the simulator's 0.104 m at 4 Hz) is 0.4 m, the density its
navigation constants fit (docs/design.md, "Map density"). The nodes are poses on the route's path,
facing along it (`map_source` "route", the default), or poses of the noise-free expert's drive along
the route ("drive": where a robot driving the route records its images, as the reference's maps are
made; measured against "route" in docs/design.md, "Maps recorded on a drive").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from strnet.registry import Registry
from strnet.sim.seeds import ENV_SLOTS, MAX_ATTEMPTS, MAX_EPISODES, eval_scene_seed

# Metres between the nodes of every task's topological map (a node per second of the expert's drive).
NODE_SPACING_M = 0.4
# Where the maps' node poses come from: the route's path, or the expert's drive along it.
MAP_SOURCES = ("route", "drive")

TASKS: Registry = Registry("task")
ENVIRONMENTS = tuple(ENV_SLOTS)


@dataclass(frozen=True)
class TaskSpec:
    """One task in one environment; `episodes` seeded repetitions (50 by default), indexed from
    `first_episode` (0 by default; e.g. 50 for a second set of 50 episodes, disjoint from the first,
    on which settings chosen on the first can be checked)."""

    name: str
    env: str
    family: str
    route_block: int
    min_length: float
    max_length: float
    episodes: int = 50
    first_episode: int = 0
    success_radius: float = 0.5
    time_factor: float = 3.0
    min_time_s: float = 30.0
    node_spacing: float = NODE_SPACING_M
    map_source: str = "route"
    subgoal_noise_prob: float = 0.0
    subgoal_noise_max: int = 0

    def __post_init__(self) -> None:
        if self.env not in ENVIRONMENTS:
            raise ValueError(f"task {self.name}: unknown environment {self.env!r}; known: {', '.join(ENVIRONMENTS)}")
        if not 0 < self.min_length < self.max_length:
            raise ValueError(f"task {self.name}: route lengths must satisfy 0 < min < max, got {self.min_length}, {self.max_length}")
        if self.episodes < 1:
            raise ValueError(f"task {self.name}: episodes must be >= 1, got {self.episodes}")
        first, last_first = self.first_episode, MAX_EPISODES - self.episodes
        if isinstance(first, bool) or not isinstance(first, int) or not 0 <= first <= last_first:
            raise ValueError(f"task {self.name}: first_episode={first!r} must be an integer in [0, {last_first}] "
                             f"(episode indices end below {MAX_EPISODES})")
        if self.success_radius <= 0 or self.time_factor <= 1 or self.node_spacing <= 0:
            raise ValueError(f"task {self.name}: success_radius, node_spacing must be > 0 and time_factor > 1")
        if self.map_source not in MAP_SOURCES:
            raise ValueError(f"task {self.name}: map_source {self.map_source!r} is not one of {MAP_SOURCES}")
        if not 0 <= self.subgoal_noise_prob <= 1 or self.subgoal_noise_max < 0:
            raise ValueError(f"task {self.name}: subgoal noise needs prob in [0, 1] and max >= 0")
        if self.subgoal_noise_prob > 0 and self.subgoal_noise_max == 0:
            raise ValueError(f"task {self.name}: subgoal_noise_prob > 0 needs subgoal_noise_max >= 1")

    @property
    def label(self) -> str:
        return f"{self.name}/{self.env}"

    def episode_indices(self, episodes: int | None = None) -> range:
        """The indices of its episodes: `episodes` (default: its own count) from `first_episode`."""
        return range(self.first_episode, self.first_episode + (self.episodes if episodes is None else episodes))


@TASKS.register("basic")
def basic(env: str, **overrides) -> TaskSpec:
    return replace(TaskSpec("basic", env, env, 0, 3.0, 10.0), **overrides)


@TASKS.register("adaptation")
def adaptation(env: str, **overrides) -> TaskSpec:
    return replace(TaskSpec("adaptation", env, f"{env}_adapt", 0, 3.0, 10.0), **overrides)


@TASKS.register("long_range")
def long_range(env: str, **overrides) -> TaskSpec:
    return replace(TaskSpec("long_range", env, env, 1, 18.0, 40.0), **overrides)


@TASKS.register("noisy_subgoal")
def noisy_subgoal(env: str, **overrides) -> TaskSpec:
    return replace(TaskSpec("noisy_subgoal", env, env, 1, 18.0, 40.0, subgoal_noise_prob=0.2, subgoal_noise_max=2), **overrides)


def build_task(name: str, env: str, **overrides) -> TaskSpec:
    return TASKS.build(name, env, **overrides)


@dataclass
class Episode:
    """A seeded episode: scene, start/goal poses, expert route, topological-map nodes and limits."""

    task: TaskSpec
    index: int
    seed: int
    layout: object
    start: np.ndarray
    goal: np.ndarray
    route: np.ndarray
    shortest_path: float
    nodes: np.ndarray
    max_steps: int
    grid: object = None  # strnet.sim.planner.OccupancyGrid of the scene (privileged information)
    field: object = None  # cost-to-go towards the goal (privileged information)

    @property
    def success_radius(self) -> float:
        return self.task.success_radius


def make_episode(task: TaskSpec, index: int, sim_config) -> Episode:
    """Build episode `index` of `task` for a `strnet.sim.env.SimConfig` (robot size, planner grid)."""
    for attempt in range(MAX_ATTEMPTS):
        episode = episode_in_scene(task, index, eval_scene_seed(task.route_block, task.env, index, attempt), sim_config)
        if episode is not None:
            return episode
    raise RuntimeError(f"{task.label} episode {index}: no route of {task.min_length}-{task.max_length} m in {MAX_ATTEMPTS} scenes")


def episode_in_scene(task: TaskSpec, index: int, seed: int, sim_config) -> Episode | None:
    """The episode of `task` in the scene of `seed` (its family's), or None when the scene has no route of
    the task's length. `make_episode` calls it with evaluation seeds; `strnet sim dagger` with data seeds."""
    from strnet.sim.collision import CollisionWorld
    from strnet.sim.planner import OccupancyGrid
    from strnet.sim.expert import expert_drive
    from strnet.sim.routes import drive_nodes, sample_route, topomap_nodes
    from strnet.sim.scenes import build_scene

    layout = build_scene(task.family, seed)
    grid = OccupancyGrid(layout, CollisionWorld.from_layout(layout), sim_config.robot.radius, sim_config.planner)
    route = sample_route(grid, np.random.default_rng([seed, 7]), task.min_length, task.max_length)
    if route is None:
        return None
    robot = sim_config.robot
    seconds = max(task.min_time_s, task.time_factor * route.length / robot.max_v)
    max_steps = int(math.ceil(seconds * robot.frame_rate))
    if task.map_source == "drive":
        nodes = drive_nodes(expert_drive(route.field, robot, route.start, route.goal, max_steps), task.node_spacing, route.goal)
    else:
        nodes = topomap_nodes(route.path, task.node_spacing, goal_yaw=float(route.goal[2]))
    return Episode(
        task=task, index=index, seed=seed, layout=layout, start=route.start, goal=route.goal,
        route=route.path, shortest_path=route.length, nodes=nodes, max_steps=max_steps, grid=grid, field=route.field,
    )
