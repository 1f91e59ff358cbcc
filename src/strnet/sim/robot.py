"""The robot: a unicycle disc with a forward camera, driven by (v, w) at the control rate.

`integrate_unicycle` is the exact arc solution of x' = v cos(yaw), y' = v sin(yaw), yaw' = w.
`move_robot` advances one control period in sub-steps and stops the robot at first contact (the
largest collision-free fraction of the sub-step, found by bisection), as a bumper-stopped base would.
The robot's limits, body and control rate are `strnet.robot.RobotConfig` (one class for the simulator
and deployment); `SIMULATED_ROBOT` is the simulated base.
"""

from __future__ import annotations

import numpy as np

from strnet.robot import RobotConfig
from strnet.sim.collision import CollisionWorld
from strnet.sim.geometry import wrap_angle

__all__ = ["RobotConfig", "SIMULATED_ROBOT", "integrate_unicycle", "clip_command", "move_robot"]


# The simulated base: a small indoor/outdoor robot (LoCoBot/Jackal-like) at 4 Hz control, faster than the
# reference robot.yaml's limits that are RobotConfig's defaults (datasets and benchmarks are made with it).
SIMULATED_ROBOT = RobotConfig(max_v=0.5, max_w=1.0)


def integrate_unicycle(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    """Pose (x, y, yaw) after driving (v, w) for dt seconds."""
    x, y, yaw = (float(p) for p in pose)
    if abs(w) < 1e-9:
        return np.array([x + v * dt * np.cos(yaw), y + v * dt * np.sin(yaw), yaw])
    new_yaw = yaw + w * dt
    r = v / w
    return np.array([x + r * (np.sin(new_yaw) - np.sin(yaw)), y - r * (np.cos(new_yaw) - np.cos(yaw)), wrap_angle(new_yaw)])


def clip_command(v: float, w: float, robot: RobotConfig) -> tuple[float, float]:
    """Clip (v, w) to the robot's limits (reverse allowed at half speed)."""
    if not (np.isfinite(v) and np.isfinite(w)):
        raise ValueError(f"velocity command must be finite, got v={v}, w={w}")
    return float(np.clip(v, -0.5 * robot.max_v, robot.max_v)), float(np.clip(w, -robot.max_w, robot.max_w))


def move_robot(pose: np.ndarray, v: float, w: float, robot: RobotConfig, world: CollisionWorld) -> tuple[np.ndarray, bool]:
    """One control period of (v, w) with collision; returns (new pose, blocked by contact).

    Each sub-step that would overlap an obstacle moves only its largest free fraction (8 bisection
    steps) and still applies its rotation: a disc can always turn in place.
    """
    pose = np.asarray(pose, dtype=float)
    h = robot.dt / robot.substeps
    blocked = False
    for _ in range(robot.substeps):
        candidate = integrate_unicycle(pose, v, w, h)
        if not world.collides(candidate[:2], robot.radius):
            pose = candidate
            continue
        blocked = True
        lo, hi = 0.0, 1.0
        for _ in range(8):
            mid = 0.5 * (lo + hi)
            if world.collides(integrate_unicycle(pose, v, w, h * mid)[:2], robot.radius):
                hi = mid
            else:
                lo = mid
        moved = integrate_unicycle(pose, v, w, h * lo)
        pose = np.array([moved[0], moved[1], wrap_angle(pose[2] + w * h)])
    return pose, blocked
