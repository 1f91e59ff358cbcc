"""GNM-format training data from noisy expert runs (docs/design.md, "Data and labels").

For each scene seed (in `strnet.sim.seeds.DATA_SEEDS`, never an evaluation scene) the expert drives
`trajs_per_scene` routes with command noise and occasional excursions followed by replanned
recoveries, recording one frame per control step. With `branches` > 1, that many consecutive routes
share one start pose and go to different goals, so that the same first observations come with
different actions and only the goal tells them apart. Output layout:

    OUT/<name>/<traj>/0.jpg ... N-1.jpg, traj_data.pkl   {"position": (N, 2) m, "yaw": (N,) rad}
    OUT/splits/<name>/{train,test}/traj_names.txt   whole scenes held out for test (`split_by_scene`)
    OUT/data_config.yaml      <name>: {metric_waypoint_spacing: mean distance between consecutive frames}
    OUT/<name>/sim_dataset.yaml   how the data was made (families, seeds, robot, image size, counts)

A trajectory ends at the goal, at its first collision (frames before it are kept) or when stuck.

With `split_excursions`, no label contains a deliberate excursion: a drive is cut where each excursion
begins (that frame ends the trajectory before it) and a new trajectory starts `recovery_context` frames
before the expert takes over again, so those frames serve only as the recovery's history (a sample's
current frame needs context_size * waypoint_spacing frames before it) and every action and distance
label follows the expert. Without it, the frames before an excursion are labelled with the excursion's
random turn (about a quarter of all samples at the default excursion rate). Recovery trajectories are
named `<traj>_<s>` for the s-th excursion of drive `<traj>`. Each
trajectory is written into a hidden temporary folder (`.<traj>.partial`) and renamed into place when
complete, so an interrupted run never leaves a partial trajectory under its final name.
"""

from __future__ import annotations

import pickle
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from strnet.outputs import replace_dir
from strnet.sim.expert import NoiseConfig, PursuitConfig
from strnet.sim.seeds import check_data_seed


@dataclass(frozen=True)
class GenerateConfig:
    """What to generate; validated before any rendering."""

    out: str
    scenes: int
    name: str = "strnet_sim"
    families: tuple[str, ...] = ("indoor", "outdoor")
    seed_start: int = 0
    trajs_per_scene: int = 2
    branches: int = 1
    min_length: float = 4.0
    max_length: float = 20.0
    image_size: tuple[int, int] = (96, 96)
    test_fraction: float = 0.1
    noise: NoiseConfig = field(default_factory=lambda: NoiseConfig(v_std=0.05, w_std=0.15, excursion_prob=0.02))
    min_frames: int = 12
    workers: int = 1
    split_excursions: bool = False
    recovery_context: int = 3
    pursuit: PursuitConfig = field(default_factory=PursuitConfig)

    def __post_init__(self) -> None:
        from strnet.sim.scenes import SCENE_FAMILIES

        if self.scenes < 1 or self.trajs_per_scene < 1:
            raise ValueError(f"generate needs scenes >= 1 and trajs_per_scene >= 1, got {self.scenes}, {self.trajs_per_scene}")
        if not 1 <= self.branches <= self.trajs_per_scene:
            raise ValueError(f"generate needs 1 <= branches <= trajs_per_scene, got branches={self.branches}, "
                             f"trajs_per_scene={self.trajs_per_scene}")
        for family in self.families:
            SCENE_FAMILIES.get(family)
        check_data_seed(self.seed_start)
        check_data_seed(self.seed_start + self.scenes - 1)
        if not 0 <= self.test_fraction < 1:
            raise ValueError(f"test_fraction must be in [0, 1), got {self.test_fraction}")
        if not 0 < self.min_length < self.max_length:
            raise ValueError(f"route lengths must satisfy 0 < min < max, got {self.min_length}, {self.max_length}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.recovery_context < 0:
            raise ValueError(f"recovery_context must be >= 0, got {self.recovery_context}")
        if not self.name or "/" in self.name:
            raise ValueError(f"dataset name must be a plain folder name, got {self.name!r}")


def excursion_free_segments(excursion: np.ndarray, history: int) -> list[tuple[int, int]]:
    """Frame ranges [start, end) of a drive whose labels contain no excursion step.

    `excursion[j]` tells whether the command issued at frame j (which led to frame j + 1) was an
    excursion's; the drive has len(excursion) + 1 frames. A run of excursion commands a .. b-1 ends the
    segment before it at frame a (included) and starts the next at max(b - history, 0), so that the
    `history` frames before the expert takes over at frame b are kept as context.
    """
    excursion = np.asarray(excursion, dtype=bool)
    n_frames = len(excursion) + 1
    segments, start, j = [], 0, 0
    while j < len(excursion):
        if not excursion[j]:
            j += 1
            continue
        a = j
        while j < len(excursion) and excursion[j]:
            j += 1
        segments.append((start, a + 1))
        start = max(j - history, 0)
    segments.append((start, n_frames))
    return segments


def _run_scenes(config: GenerateConfig, scene_indices: list[int]) -> list[dict]:
    """Generate the trajectories of some scenes in this process; returns one summary per trajectory."""
    from strnet.sim.env import NavSim, SimConfig
    from strnet.sim.expert import ExpertDriver
    from strnet.sim.routes import sample_route, sample_route_from
    from strnet.sim.scenes import build_scene

    sim = NavSim(SimConfig(image_size=tuple(config.image_size)), render=True)
    robot = sim.config.robot
    root = Path(config.out) / config.name
    results = []
    for i in scene_indices:
        seed = check_data_seed(config.seed_start + i)
        family = config.families[i % len(config.families)]
        layout = build_scene(family, seed)
        sim.load(layout)
        rng = np.random.default_rng([seed, 3])
        start = None
        for k in range(config.trajs_per_scene):
            if k % config.branches == 0 or start is None:
                route = sample_route(sim.grid, rng, config.min_length, config.max_length, yaw_jitter=1.0)
                start = None if route is None else route.start
            else:
                route = sample_route_from(sim.grid, rng, start, config.min_length, config.max_length)
            if route is None:
                continue
            driver = ExpertDriver(route.field, robot, config.noise, pursuit=config.pursuit, rng=rng)
            max_steps = int(4 * route.length / robot.max_v * robot.frame_rate) + 40
            frames, poses, excursion, outcome = drive_expert(sim, driver, route.goal, max_steps, sim.reset(route.start))
            segments = (excursion_free_segments(np.array(excursion), config.recovery_context)
                        if config.split_excursions else [(0, len(frames))])
            base = f"{family}_{seed:06d}_{k}"
            excursions = driver.excursions  # counted once, on the first trajectory kept
            for s, (first, end) in enumerate(segments):
                if end - first < config.min_frames:
                    continue
                traj = base if s == 0 else f"{base}_{s}"
                write_sim_trajectory(root, traj, frames[first:end], poses[first:end])
                steps = np.linalg.norm(np.diff(poses[first:end, :2], axis=0), axis=1)
                results.append({"traj": traj, "scene": f"{family}_{seed:06d}", "frames": end - first,
                                "distance_sum": float(steps.sum()), "intervals": len(steps),
                                "outcome": outcome if s == len(segments) - 1 else "excursion",
                                "excursions": excursions})
                excursions = 0
    return results


def drive_expert(sim, driver, goal: np.ndarray, max_steps: int, first_frame: np.ndarray
                 ) -> tuple[list[np.ndarray], np.ndarray, list[bool], str]:
    """Let `driver` (an `ExpertDriver`) drive the simulator from its current pose, whose frame is
    `first_frame`, until the goal (within 0.3 m), the first collision (that frame is dropped), stuck or
    `max_steps`. -> (frames, (N, 3) poses, per command whether it was an excursion's, outcome)."""
    frames, poses = [first_frame], [sim.pose.copy()]
    excursion: list[bool] = []
    outcome = "timeout"
    for _ in range(max_steps):
        v, w = driver.command(sim.pose)
        frame, step = sim.step(v, w)
        if step.in_contact:
            outcome = "collision"
            break
        frames.append(frame)
        poses.append(step.pose.copy())
        excursion.append(driver.last_was_excursion)
        if np.linalg.norm(step.pose[:2] - goal[:2]) < 0.3:
            outcome = "goal"
            break
        if step.stuck:
            outcome = "stuck"
            break
    return frames, np.stack(poses), excursion, outcome


def write_sim_trajectory(root: Path, traj: str, frames: list[np.ndarray], poses: np.ndarray) -> None:
    """Frames as JPEGs and poses as traj_data.pkl, written in a hidden folder and renamed into place."""
    from PIL import Image

    partial = root / f".{traj}.partial"
    if partial.exists():
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    for j, frame in enumerate(frames):
        Image.fromarray(frame).save(partial / f"{j}.jpg", quality=95)
    with open(partial / "traj_data.pkl", "wb") as f:
        pickle.dump({"position": poses[:, :2].astype(np.float64), "yaw": poses[:, 2].astype(np.float64)}, f)
    replace_dir(partial, root / traj)  # an earlier dataset's trajectory is replaced as a whole


def _worker(payload: tuple[GenerateConfig, list[int]]) -> list[dict]:
    config, indices = payload
    return _run_scenes(config, indices)


def split_by_scene(results: list[dict], test_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """Train and test trajectory names, holding out whole scenes: shuffled scenes go to the test split
    until it has `test_fraction` of the trajectories (at least one scene when the fraction is above 0 and
    there are two scenes or more), so that no test route shares a scene with a training route."""
    scenes: dict[str, list[str]] = {}
    for r in results:
        scenes.setdefault(r["scene"], []).append(r["traj"])
    names = sorted(scenes)
    order = [names[i] for i in np.random.default_rng([seed, 5]).permutation(len(names))]
    wanted = test_fraction * len(results)
    test: list[str] = []
    if test_fraction > 0 and len(order) >= 2:
        for scene in order[:-1]:  # at least one scene stays in training
            if test and len(test) + len(scenes[scene]) / 2 > wanted:
                break
            test.extend(scenes[scene])
    held = set(test)
    return sorted(r["traj"] for r in results if r["traj"] not in held), sorted(test)


def waypoint_spacing(results: list[dict]) -> float:
    """Mean distance (m) between consecutive frames over trajectory summaries (their distance_sum, intervals)."""
    return sum(r["distance_sum"] for r in results) / max(sum(r["intervals"] for r in results), 1)


def write_dataset_index(out: Path, name: str, results: list[dict], test_fraction: float, seed: int,
                        spacing: float | None = None) -> tuple[list[str], list[str]]:
    """Write the split files OUT/splits/NAME/{train,test}/traj_names.txt (`split_by_scene`) and NAME's
    metric_waypoint_spacing (`spacing`, else the results' `waypoint_spacing`) into OUT/data_config.yaml
    (other datasets' entries kept). -> (train, test)."""
    import yaml

    train, test = split_by_scene(results, test_fraction, seed=seed)
    for split, items in (("train", train), ("test", test)):
        folder = out / "splits" / name / split
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "traj_names.txt").write_text("".join(f"{t}\n" for t in items))
    config_path = out / "data_config.yaml"
    data_config = (yaml.safe_load(config_path.read_text()) if config_path.exists() else {}) or {}
    spacing = waypoint_spacing(results) if spacing is None else spacing
    data_config[name] = {"metric_waypoint_spacing": float(round(spacing, 6))}
    config_path.write_text(yaml.safe_dump(data_config, sort_keys=True))
    return train, test


def write_manifest(out: Path, config, summary: dict) -> dict:
    """Add what every simulator dataset records (scene families and seeds, image size, robot, expert
    noise and pursuit settings; from a `GenerateConfig` or `DaggerConfig`) to `summary`, write it as OUT/NAME/sim_dataset.yaml
    and return it."""
    import yaml

    from strnet.sim.env import SimConfig

    summary = {**summary, "families": list(config.families),
               "scene_seeds": [config.seed_start, config.seed_start + config.scenes - 1],
               "image_size": list(config.image_size), "robot": asdict(SimConfig().robot), "noise": asdict(config.noise),
               "pursuit": asdict(config.pursuit)}
    (out / config.name / "sim_dataset.yaml").write_text(yaml.safe_dump(summary, sort_keys=False))
    return summary


def generate_dataset(config: GenerateConfig, progress: bool = True) -> dict:
    """Write the dataset; returns its summary (trajectories, frames, metric_waypoint_spacing, outcomes)."""
    from tqdm import tqdm

    out = Path(config.out)
    (out / config.name).mkdir(parents=True, exist_ok=True)
    indices = list(range(config.scenes))
    results: list[dict] = []
    if config.workers == 1:
        for i in tqdm(indices, disable=not progress, unit="scene", desc="generate"):
            results.extend(_run_scenes(config, [i]))
    else:
        import multiprocessing as mp

        # One MiniWorld environment per process: spawn fresh workers rather than forking a GL context.
        ctx = mp.get_context("spawn")
        chunks = [(config, [i]) for i in indices]
        with ctx.Pool(config.workers) as pool:
            for part in tqdm(pool.imap(_worker, chunks), total=len(chunks), disable=not progress, unit="scene", desc="generate"):
                results.extend(part)
    if not results:
        raise RuntimeError(f"generate produced no trajectories in {config.scenes} scenes; lower --min-length")
    results.sort(key=lambda r: r["traj"])
    train, test = write_dataset_index(out, config.name, results, config.test_fraction, seed=config.seed_start)
    spacing = waypoint_spacing(results)

    kinds = ("goal", "collision", "stuck", "timeout") + (("excursion",) if config.split_excursions else ())
    outcomes = {k: sum(1 for r in results if r["outcome"] == k) for k in kinds}
    summary = {
        "name": config.name,
        "trajectories": len(results),
        "frames": sum(r["frames"] for r in results),
        "metric_waypoint_spacing": spacing,
        "train": len(train),
        "test": len(test),
        "outcomes": outcomes,
        "excursions": sum(r["excursions"] for r in results),
        "branches": config.branches,
        "split_excursions": config.split_excursions,
        "recovery_context": config.recovery_context,
    }
    return write_manifest(out, config, summary)
