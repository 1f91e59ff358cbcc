"""The navigation simulator: a scene, a unicycle robot, collisions, stuck detection and camera frames.

`NavSim.step(v, w)` advances one control period (1 / frame_rate seconds, 4 Hz by default), moves the
robot with true-footprint collision, counts collision events at contact onset and returns the new
camera frame. Rendering is optional (`render=False`) for privileged agents and planning-only runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from strnet.sim.collision import CollisionWorld, ContactCounter, StuckDetector
from strnet.sim.layout import SceneLayout
from strnet.sim.planner import OccupancyGrid, PlannerConfig
from strnet.sim.robot import SIMULATED_ROBOT, RobotConfig, clip_command, move_robot


@dataclass(frozen=True)
class SimConfig:
    """Robot, observation size (width, height), planner grid and stuck rule (seconds, metres)."""

    robot: RobotConfig = SIMULATED_ROBOT
    image_size: tuple[int, int] = (96, 96)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    stuck_seconds: float = 10.0
    stuck_progress: float = 0.2

    def __post_init__(self) -> None:
        if len(self.image_size) != 2 or min(self.image_size) < 8 or max(self.image_size) > 2048:
            raise ValueError(f"sim image_size must be (width, height) in [8, 2048], got {self.image_size}")
        if self.stuck_seconds <= 0 or self.stuck_progress < 0:
            raise ValueError(f"stuck_seconds must be > 0 and stuck_progress >= 0, got {self.stuck_seconds}, {self.stuck_progress}")

    @property
    def stuck_window(self) -> int:
        return max(int(round(self.stuck_seconds * self.robot.frame_rate)), 1)


@dataclass
class StepInfo:
    """What happened in one control period."""

    pose: np.ndarray
    command: tuple[float, float]
    in_contact: bool
    collision: bool
    stuck: bool


class NavSim:
    """One scene at a time; `load` a layout, `reset` to a pose, then `step` with (v, w)."""

    def __init__(self, config: SimConfig = SimConfig(), render: bool = True):
        self.config = config
        self.render_enabled = render
        self.layout: SceneLayout | None = None
        self.world: CollisionWorld | None = None
        self.grid: OccupancyGrid | None = None
        self.pose = np.zeros(3)
        self.contacts = ContactCounter()
        self.stuck = StuckDetector(config.stuck_window, config.stuck_progress)
        self.steps = 0
        self._renderer = None

    def load(self, layout: SceneLayout, grid: OccupancyGrid | None = None) -> None:
        """Make `layout` the current scene; `grid` reuses an occupancy grid already built for it."""
        self.layout = layout
        if grid is not None:
            self.world, self.grid = grid.world, grid
        else:
            self.world = CollisionWorld.from_layout(layout)
            self.grid = OccupancyGrid(layout, self.world, self.config.robot.radius, self.config.planner)
        if self.render_enabled:
            if self._renderer is None:
                from strnet.sim.render import get_renderer

                self._renderer = get_renderer()
            self._renderer.camera_height = self.config.robot.camera_height
            self._renderer.fov_deg = self.config.robot.fov_deg
            self._renderer.load(layout)

    def _require_scene(self) -> None:
        if self.layout is None:
            raise RuntimeError("NavSim has no scene: call load(layout) first")

    def reset(self, pose: np.ndarray) -> np.ndarray | None:
        """Place the robot; returns the first frame (None when rendering is off)."""
        self._require_scene()
        pose = np.asarray(pose, dtype=float).reshape(3)
        if self.world.collides(pose[:2], self.config.robot.radius):
            raise ValueError(f"start pose {tuple(np.round(pose, 2))} overlaps an obstacle in scene {self.layout.family}/{self.layout.seed}")
        self.pose = pose.copy()
        self.contacts.reset()
        self.stuck.reset(self.pose[:2])
        self.steps = 0
        return self.observe()

    def observe(self, pose: np.ndarray | None = None) -> np.ndarray | None:
        """Camera frame (H, W, 3) uint8 at the robot's pose (or at `pose`)."""
        self._require_scene()
        if not self.render_enabled:
            return None
        width, height = self.config.image_size
        return self._renderer.render(self.pose if pose is None else pose, width, height)

    def step(self, v: float, w: float) -> tuple[np.ndarray | None, StepInfo]:
        self._require_scene()
        v, w = clip_command(v, w, self.config.robot)
        self.pose, blocked = move_robot(self.pose, v, w, self.config.robot, self.world)
        self.steps += 1
        onset = self.contacts.update(blocked)
        stuck = self.stuck.update(self.pose[:2])
        return self.observe(), StepInfo(self.pose.copy(), (v, w), blocked, onset, stuck)

    @property
    def collisions(self) -> int:
        return self.contacts.count
