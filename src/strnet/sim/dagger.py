"""Training data from the states a learned policy visits (DAgger; Ross, Gordon and Bagnell 2011).

A policy trained on the expert's drives sees, in closed loop, states the expert never visited (it drifts
off the route, faces walls, misses turns), and nothing in its data says how to recover from them.
`strnet sim dagger` collects exactly that: in each scene (data seeds only, never an evaluation scene) the
policy drives a `basic`-task episode as `strnet bench` runs it (the deployment Navigator over the route's
topological map); then, from every `takeover_every`-th pose it visited (counted back from its last, so the
state where it failed is always one), the noise-free-planned expert of `strnet sim generate` (command
noise, no excursions) drives on to the goal. Each take-over becomes one GNM trajectory: the policy's last
`context` frames before the take-over (history only, as in `--split-excursions`), then the expert's
drive, so that every action and distance label is the expert's, from a state the policy reached.

The output is a dataset of its own (OUT/NAME, OUT/splits/NAME, NAME's entry in OUT/data_config.yaml and
OUT/NAME/sim_dataset.yaml); train on it beside the expert data by adding it to the training config's
`datasets:` (its `weight` sets how often it is drawn).

`node_pairs` (`--node-pairs`) also writes a second dataset, NAME_pairs, for the distance head: each
policy drive as a trajectory, its map's node images as another, and the drive's localisation pairs
(`strnet.data.node_pairs`): every frame with a full context against every node within `radius` of the
node nearest to its pose (tracked as the benchmark's oracle does), labelled by the straight-line
distance between the two poses. Its data_config entry carries NAME's frame spacing, the unit of the
labels; train on it with `node_pairs: true` in its `datasets:` entry.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from strnet.deploy.navigator import NavigatorConfig
from strnet.sim.expert import NoiseConfig, PursuitConfig
from strnet.sim.seeds import check_data_seed


@dataclass(frozen=True)
class DaggerConfig:
    """What to collect; validated before a policy loads or a scene renders."""

    policy: str
    out: str
    scenes: int
    name: str = "strnet_dagger"
    families: tuple[str, ...] = ("indoor", "outdoor")
    seed_start: int = 500_000
    image_size: tuple[int, int] = (96, 96)
    num_samples: int = 4
    localisation: str = "learned"
    radius: int = NavigatorConfig.radius
    close_threshold: float = NavigatorConfig.close_threshold
    takeover_every: int = 8
    context: int = 3
    max_policy_steps: int = 240
    test_fraction: float = 0.0
    noise: NoiseConfig = field(default_factory=lambda: NoiseConfig(v_std=0.05, w_std=0.15))
    min_frames: int = 12
    workers: int = 1
    node_pairs: bool = False
    pursuit: PursuitConfig = field(default_factory=PursuitConfig)

    def __post_init__(self) -> None:
        from strnet.evaluation.policy_agent import LOCALISATION_MODES
        from strnet.evaluation.tasks import ENVIRONMENTS

        for family in self.families:
            if family not in ENVIRONMENTS:
                raise ValueError(f"dagger families must be task environments {ENVIRONMENTS}, got {family!r}")
        if self.scenes < 1:
            raise ValueError(f"dagger needs scenes >= 1, got {self.scenes}")
        check_data_seed(self.seed_start)
        check_data_seed(self.seed_start + self.scenes - 1)
        if self.localisation not in LOCALISATION_MODES:
            raise ValueError(f"dagger localisation must be one of {LOCALISATION_MODES}, got {self.localisation!r}")
        for key in ("num_samples", "takeover_every", "max_policy_steps", "min_frames", "workers"):
            if getattr(self, key) < 1:
                raise ValueError(f"dagger {key} must be >= 1, got {getattr(self, key)}")
        NavigatorConfig(radius=self.radius, close_threshold=self.close_threshold)  # its errors name the key
        if self.context < 0:
            raise ValueError(f"dagger context must be >= 0, got {self.context}")
        if self.noise.excursion_prob > 0:
            raise ValueError("dagger labels follow the expert: its noise must have excursion_prob 0")
        if not 0 <= self.test_fraction < 1:
            raise ValueError(f"test_fraction must be in [0, 1), got {self.test_fraction}")
        if not self.name or "/" in self.name:
            raise ValueError(f"dataset name must be a plain folder name, got {self.name!r}")


def takeover_steps(policy_steps: int, every: int, context: int) -> list[int]:
    """Frame indices at which the expert takes over a policy drive of `policy_steps` commands (frames
    0 .. policy_steps): the last frame, then every `every`-th one before it, none before `context` (so
    each take-over has its history), in increasing order."""
    return sorted(range(policy_steps, context - 1, -every)) if policy_steps >= context else []


@dataclass
class PolicyDrive:
    """A policy's drive of an episode: its frames, (N, 3) poses, summary (steps, outcome, collisions) and
    the map's node images as the episode rendered them for the agent."""

    frames: list[np.ndarray]
    poses: np.ndarray
    summary: dict
    node_images: list[np.ndarray]


def policy_drive(sim, agent, episode, max_steps: int) -> PolicyDrive:
    """The policy's drive of `episode` (as `strnet bench` runs it, except that the agent's arrival does
    not end it)."""
    from strnet.evaluation.runner import EpisodeLoop

    loop = EpisodeLoop(sim, episode, agent.privileged)
    info, observation = loop.start()
    agent.reset(info)
    frames, poses = [observation["rgb"]], [sim.pose.copy()]
    while observation is not None and loop.steps < max_steps:
        v, w = agent.act(observation)
        observation = loop.advance(v, w, agent_done=False)
        frames.append(loop.obs)
        poses.append(sim.pose.copy())
    outcome = "success" if loop.success else "stuck" if loop.stuck else "timeout"
    summary = {"steps": loop.steps, "outcome": outcome, "collisions": int(loop.measures["collisions"].value())}
    return PolicyDrive(frames, np.stack(poses), summary, list(info.node_images))


_AGENT = None  # one policy per worker process, loaded on its first scene


def _agent(config: DaggerConfig, policy=None):
    """This process's policy agent for `config`; `policy`: already loaded from config.policy."""
    global _AGENT
    from strnet.evaluation.policy_agent import NavigationConfig

    navigation = NavigationConfig(num_samples=config.num_samples, localisation=config.localisation, radius=config.radius,
                                  close_threshold=config.close_threshold)
    key = (config.policy, navigation)
    if _AGENT is None or _AGENT[0] != key:
        import torch

        from strnet.evaluation.bench_command import build_agent

        torch.set_num_threads(1)  # one thread per worker, beside its renderer
        _AGENT = (key, build_agent(config.policy, None, "cpu", navigation, policy=policy)[0])
    return _AGENT[1]


def node_pairs_of_drive(poses: np.ndarray, node_positions: np.ndarray, radius: int, first: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The localisation pairs of a drive: for every frame from `first` on, each node within `radius` of
    the node nearest to its pose (`nearest_node`, tracked from node 0 over every frame, as the oracle's).
    -> (frame, node, metres) arrays, metres the straight-line distance between the two positions."""
    from strnet.evaluation.localisation import nearest_node, window

    node_positions = np.asarray(node_positions, dtype=np.float64)[:, :2]
    frames, nodes, metres, true = [], [], [], 0
    for t, pose in enumerate(np.asarray(poses, dtype=np.float64)):
        true = nearest_node(pose, node_positions, true, radius)
        if t < first:
            continue
        start, end = window(true, len(node_positions), radius)
        span = np.arange(start, end + 1)
        frames.append(np.full(len(span), t))
        nodes.append(span)
        metres.append(np.linalg.norm(node_positions[span] - pose[:2], axis=1))
    if not frames:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(frames), np.concatenate(nodes), np.concatenate(metres)


def _write_node_pairs(config: DaggerConfig, episode, scene: str, drive: PolicyDrive) -> list[dict]:
    """The drive, its map and their pairs into OUT/NAME_pairs; -> their trajectory summaries."""
    from strnet.data.node_pairs import write_node_pairs
    from strnet.sim.datagen import write_sim_trajectory

    root = Path(config.out) / f"{config.name}_pairs"
    name, node_map = f"{scene}_drive", f"{scene}_map"
    write_sim_trajectory(root, node_map, drive.node_images, np.asarray(episode.nodes, dtype=float))
    write_sim_trajectory(root, name, drive.frames, drive.poses)
    frame, node, metres = node_pairs_of_drive(drive.poses, episode.nodes, config.radius, config.context)
    write_node_pairs(root / name, node_map, frame, node, metres)
    return [{"traj": traj, "scene": scene, "frames": n, "pairs": p}
            for traj, n, p in ((name, len(drive.frames), len(frame)), (node_map, len(episode.nodes), 0))]


def _run_scenes(config: DaggerConfig, scene_indices: list[int]) -> tuple[list[dict], list[dict], list[dict]]:
    """Collect the take-over trajectories (and node pairs) of some scenes in this process.
    -> (one summary per trajectory, one summary per policy drive, one per node-pair trajectory)."""
    from strnet.evaluation.tasks import build_task, episode_in_scene
    from strnet.sim.datagen import drive_expert, write_sim_trajectory
    from strnet.sim.env import NavSim, SimConfig
    from strnet.sim.expert import ExpertDriver

    agent = _agent(config)
    sim = NavSim(SimConfig(image_size=tuple(config.image_size)), render=True)
    robot = sim.config.robot
    root = Path(config.out) / config.name
    results, drives, pair_trajectories = [], [], []
    for i in scene_indices:
        seed = check_data_seed(config.seed_start + i)
        env = config.families[i % len(config.families)]
        episode = episode_in_scene(build_task("basic", env), i, seed, sim.config)
        if episode is None:
            continue
        drive = policy_drive(sim, agent, episode, config.max_policy_steps)
        frames, poses = drive.frames, drive.poses
        drives.append({**drive.summary, "scene": f"{env}_{seed:06d}"})
        if config.node_pairs:
            pair_trajectories += _write_node_pairs(config, episode, f"{env}_{seed:06d}", drive)
        rng = np.random.default_rng([seed, 11])
        for t in takeover_steps(len(frames) - 1, config.takeover_every, config.context):
            remaining = episode.field.distance_from(poses[t, :2])
            if not np.isfinite(remaining):
                continue  # the policy pushed into a pocket with no path to the goal: the expert has no answer there
            driver = ExpertDriver(episode.field, robot, config.noise, pursuit=config.pursuit, rng=rng)
            max_steps = int(4 * max(remaining, 1.0) / robot.max_v * robot.frame_rate) + 40
            expert_frames, expert_poses, _, outcome = drive_expert(sim, driver, episode.goal, max_steps, sim.reset(poses[t]))
            traj_frames = frames[t - config.context : t] + expert_frames
            traj_poses = np.concatenate([poses[t - config.context : t], expert_poses])
            if len(traj_frames) < config.min_frames:
                continue
            traj = f"{env}_{seed:06d}_t{t:03d}"
            write_sim_trajectory(root, traj, traj_frames, traj_poses)
            steps = np.linalg.norm(np.diff(traj_poses[config.context :, :2], axis=0), axis=1)
            results.append({"traj": traj, "scene": f"{env}_{seed:06d}", "frames": len(traj_frames),
                            "distance_sum": float(steps.sum()), "intervals": len(steps), "outcome": outcome,
                            "takeover": t})
    return results, drives, pair_trajectories


def _worker(payload: tuple[DaggerConfig, list[int]]) -> tuple[list[dict], list[dict], list[dict]]:
    config, indices = payload
    return _run_scenes(config, indices)


def collect_dagger(config: DaggerConfig, progress: bool = True) -> dict:
    """Write the dataset; returns its summary (trajectories, frames, spacing, the policy drives' outcomes)."""
    from tqdm import tqdm

    from strnet.sim.datagen import waypoint_spacing, write_dataset_index, write_manifest

    from strnet.evaluation.bench_command import load_navigation_policy

    policy = load_navigation_policy(config.policy, None, "cpu")  # a clear error before any worker starts
    if config.workers == 1:
        _agent(config, policy)  # this process drives: no second load
    out = Path(config.out)
    (out / config.name).mkdir(parents=True, exist_ok=True)
    chunks = [(config, [i]) for i in range(config.scenes)]
    results: list[dict] = []
    drives: list[dict] = []
    pair_trajectories: list[dict] = []
    with contextlib.ExitStack() as stack:
        if config.workers == 1:
            parts = map(_worker, chunks)
        else:
            import multiprocessing as mp

            # One renderer and one policy per fresh process (no forked GL context).
            parts = stack.enter_context(mp.get_context("spawn").Pool(config.workers)).imap(_worker, chunks)
        for trajectories, scene_drives, scene_pairs in tqdm(parts, total=len(chunks), disable=not progress, unit="scene", desc="dagger"):
            results.extend(trajectories)
            drives.extend(scene_drives)
            pair_trajectories.extend(scene_pairs)
    if not results:
        raise RuntimeError(f"dagger produced no trajectories in {config.scenes} scenes")
    results.sort(key=lambda r: r["traj"])
    train, test = write_dataset_index(out, config.name, results, config.test_fraction, seed=config.seed_start)
    summary = {
        "name": config.name,
        "kind": "dagger",
        "policy": str(config.policy),
        "localisation": config.localisation,
        "num_samples": config.num_samples,
        "radius": config.radius,
        "close_threshold": config.close_threshold,
        "trajectories": len(results),
        "frames": sum(r["frames"] for r in results),
        "metric_waypoint_spacing": waypoint_spacing(results),
        "train": len(train),
        "test": len(test),
        "policy_drives": len(drives),
        "policy_outcomes": {k: sum(1 for d in drives if d["outcome"] == k) for k in ("success", "stuck", "timeout")},
        "policy_steps": sum(d["steps"] for d in drives),
        "policy_collisions": sum(d["collisions"] for d in drives),
        "expert_outcomes": {k: sum(1 for r in results if r["outcome"] == k) for k in ("goal", "collision", "stuck", "timeout")},
        "takeover_every": config.takeover_every,
        "context": config.context,
        "max_policy_steps": config.max_policy_steps,
    }
    if config.node_pairs:
        pairs_name = f"{config.name}_pairs"
        pair_trajectories.sort(key=lambda r: r["traj"])
        write_dataset_index(out, pairs_name, pair_trajectories, 0.0, seed=config.seed_start, spacing=summary["metric_waypoint_spacing"])
        summary["node_pairs"] = {"name": pairs_name, "trajectories": len(pair_trajectories),
                                 "pairs": sum(r["pairs"] for r in pair_trajectories)}
    return write_manifest(out, config, summary)
