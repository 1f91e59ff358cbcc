"""The privileged expert: cost-to-go planning, path smoothing and a pure-pursuit follower.

`PurePursuit` (Coulter 1992) steers towards the point one look-ahead distance further along the path:
curvature = 2 sin(alpha) / L, with alpha the bearing of that point in the robot frame; large bearings
turn in place first. `ExpertDriver` adds the data-generation behaviour: Gaussian command noise and
occasional deliberate excursions after which the expert replans from wherever it ended up, so datasets
contain recoveries (docs/design.md, "Data and labels").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from strnet.sim.geometry import to_robot_frame, wrap_angle
from strnet.sim.planner import CostToGo
from strnet.sim.robot import RobotConfig, integrate_unicycle


@dataclass(frozen=True)
class PursuitConfig:
    """Look-ahead (m), bearing beyond which to turn in place (rad), slow-down radius near the goal (m), and
    the forward speed (m/s, at most the robot's max_v) kept during such a turn: 0 turns on the spot, so
    the positions do not move and position-only waypoint labels do not show which way the robot turns;
    a small speed makes the turn a tight arc whose waypoints do (docs/design.md, "Data and labels")."""

    lookahead: float = 0.6
    turn_in_place: float = 1.0
    goal_slowdown: float = 0.8
    turn_speed: float = 0.0

    def __post_init__(self) -> None:
        if self.lookahead <= 0 or not 0 < self.turn_in_place <= np.pi or self.goal_slowdown < 0:
            raise ValueError(f"invalid pure-pursuit config {self}")
        if not self.turn_speed >= 0:
            raise ValueError(f"PursuitConfig: turn_speed={self.turn_speed!r} must be a speed >= 0 (m/s; 0 turns on the spot)")


def lookahead_point(path: np.ndarray, position: np.ndarray, lookahead: float, start_index: int = 0) -> tuple[np.ndarray, int]:
    """Point `lookahead` metres past the projection of `position` on `path`, and the segment index used.

    Projection searches segments from `start_index` on, so the follower never jumps backwards.
    """
    path = np.asarray(path, dtype=float)
    if len(path) == 1:
        return path[0], 0
    a, b = path[start_index:-1], path[start_index + 1 :]
    ab = b - a
    t = np.clip(((position - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
    proj = a + t[:, None] * ab
    k = int(np.argmin(np.linalg.norm(proj - position, axis=1)))
    seg = start_index + k
    remaining = lookahead
    point = proj[k]
    while seg < len(path) - 1:
        step = np.linalg.norm(path[seg + 1] - point)
        if step >= remaining:
            return point + (path[seg + 1] - point) * (remaining / max(step, 1e-12)), start_index + k
        remaining -= step
        point = path[seg + 1]
        seg += 1
    return path[-1], start_index + k


def pursuit_command(pose: np.ndarray, target: np.ndarray, goal_distance: float, robot: RobotConfig, config: PursuitConfig) -> tuple[float, float]:
    """(v, w) steering `pose` towards `target` (world point) by pure pursuit."""
    local = to_robot_frame(np.asarray(target)[None], pose)[0]
    dist = float(np.hypot(*local))
    if dist < 1e-6:
        return 0.0, 0.0
    alpha = float(np.arctan2(local[1], local[0]))
    if abs(alpha) > config.turn_in_place:
        return min(config.turn_speed, robot.max_v), float(np.sign(alpha) * robot.max_w)
    v = robot.max_v * (1.0 - 0.5 * abs(alpha) / config.turn_in_place)
    if config.goal_slowdown > 0:
        v *= float(np.clip(goal_distance / config.goal_slowdown, 0.3, 1.0))
    curvature = 2.0 * np.sin(alpha) / max(dist, 1e-6)
    w = v * curvature
    if abs(w) > robot.max_w:
        v *= robot.max_w / abs(w)
        w = float(np.sign(w) * robot.max_w)
    return float(v), float(w)


class PurePursuit:
    """Follows a fixed path; `command(pose)` returns (v, w)."""

    def __init__(self, path: np.ndarray, robot: RobotConfig, config: PursuitConfig = PursuitConfig()):
        self.path = np.asarray(path, dtype=float)
        self.robot = robot
        self.config = config
        self.index = 0

    def command(self, pose: np.ndarray) -> tuple[float, float]:
        target, self.index = lookahead_point(self.path, pose[:2], self.config.lookahead, self.index)
        goal_distance = float(np.linalg.norm(self.path[-1] - pose[:2]))
        return pursuit_command(pose, target, goal_distance, self.robot, self.config)


@dataclass(frozen=True)
class NoiseConfig:
    """Expert perturbations for data generation: command noise std (m/s, rad/s), excursion rate (per step),
    excursion length (steps) and turn rate (fraction of max_w)."""

    v_std: float = 0.0
    w_std: float = 0.0
    excursion_prob: float = 0.0
    excursion_steps: tuple[int, int] = (4, 10)
    excursion_turn: float = 0.7

    def __post_init__(self) -> None:
        if self.v_std < 0 or self.w_std < 0 or not 0 <= self.excursion_prob <= 1:
            raise ValueError(f"invalid expert noise config {self}")
        if not 1 <= self.excursion_steps[0] <= self.excursion_steps[1]:
            raise ValueError(f"excursion_steps must be (min, max) with 1 <= min <= max, got {self.excursion_steps}")


class ExpertDriver:
    """Drives to the goal of a cost-to-go field, replanning after excursions; optional noise."""

    def __init__(self, field: CostToGo, robot: RobotConfig, noise: NoiseConfig = NoiseConfig(),
                 pursuit: PursuitConfig = PursuitConfig(), rng: np.random.Generator | None = None):
        self.field = field
        self.robot = robot
        self.noise = noise
        self.pursuit = pursuit
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.follower: PurePursuit | None = None
        self.excursion_left = 0
        self.excursion_w = 0.0
        self.excursions = 0
        self.last_was_excursion = False  # whether the latest command was a deliberate excursion's

    def command(self, pose: np.ndarray) -> tuple[float, float]:
        v, w, self.last_was_excursion = self._command(pose)
        return v, w

    def plan(self, pose: np.ndarray) -> np.ndarray:
        self.follower = PurePursuit(self.field.path(pose[:2]), self.robot, self.pursuit)
        return self.follower.path

    def _excursion_safe(self, pose: np.ndarray) -> bool:
        ahead = integrate_unicycle(pose, 0.6 * self.robot.max_v, self.excursion_w, 3 * self.robot.dt)
        grid = self.field.grid
        return bool(grid.world.clearance(ahead[None, :2])[0] >= grid.inflation)

    def _command(self, pose: np.ndarray) -> tuple[float, float, bool]:
        if self.excursion_left > 0:
            self.excursion_left -= 1
            if self.excursion_left > 0 and self._excursion_safe(pose):
                return 0.6 * self.robot.max_v, self.excursion_w, True
            # Recovery: a fresh plan from wherever the excursion ended (or was cut short near an obstacle).
            self.excursion_left = 0
            self.plan(pose)
        if self.noise.excursion_prob > 0 and self.rng.uniform() < self.noise.excursion_prob:
            lo, hi = self.noise.excursion_steps
            self.excursion_left = int(self.rng.integers(lo, hi + 1))
            self.excursion_w = float(self.rng.choice([-1.0, 1.0]) * self.noise.excursion_turn * self.robot.max_w)
            self.excursions += 1
            return 0.6 * self.robot.max_v, self.excursion_w, True
        if self.follower is None:
            self.plan(pose)
        v, w = self.follower.command(pose)
        if self.noise.v_std or self.noise.w_std:
            v += self.noise.v_std * self.rng.standard_normal()
            w += self.noise.w_std * self.rng.standard_normal()
        return float(v), float(w), False


def path_heading(path: np.ndarray, at_end: bool) -> float:
    """Heading of a path's first (or last) segment."""
    path = np.asarray(path, dtype=float)
    if len(path) < 2:
        return 0.0
    d = path[-1] - path[-2] if at_end else path[1] - path[0]
    return float(wrap_angle(np.arctan2(d[1], d[0])))


def noise_free_rollout(field: CostToGo, robot: RobotConfig, start: np.ndarray, max_steps: int,
                       stop=None) -> np.ndarray:
    """(N, 3) poses of the noise-free expert from `start` (first row) through up to `max_steps`
    commands, kinematics only (collisions ignored, as the planner's inflated grid keeps the drive
    clear); `stop(pose)` true ends it before the next command."""
    pose = np.asarray(start, dtype=float).copy()
    driver = ExpertDriver(field, robot)
    poses = [pose]
    for _ in range(max_steps):
        if stop is not None and stop(pose):
            break
        v, w = driver.command(pose)
        pose = integrate_unicycle(pose, v, w, robot.dt)
        poses.append(pose)
    return np.stack(poses)


def expert_drive(field: CostToGo, robot: RobotConfig, start: np.ndarray, goal_xy: np.ndarray, max_steps: int,
                 reach: float = 0.3) -> np.ndarray:
    """(N, 3) poses of the noise-free expert driving from `start` until it is within `reach` metres of
    `goal_xy` or `max_steps` commands have run. The drive a topological map is recorded on."""
    goal_xy = np.asarray(goal_xy, dtype=float)[:2]
    return noise_free_rollout(field, robot, start, max_steps, stop=lambda pose: np.linalg.norm(pose[:2] - goal_xy) < reach)


def expert_waypoints(field: CostToGo, robot: RobotConfig, pose: np.ndarray, count: int) -> np.ndarray:
    """(count, 2) metres in the robot frame: where the noise-free expert, planning afresh from `pose`,
    would be after 1 .. count control steps (collisions ignored). This is the action label a
    demonstration through `pose` would carry (before division by the data's waypoint spacing)."""
    pose = np.asarray(pose, dtype=float)
    return to_robot_frame(noise_free_rollout(field, robot, pose, count)[1:, :2], pose)
