"""The reference PD controller: a velocity command from the followed waypoint (docs/design.md, "Deployment").

As in visualnav-transformer `deployment/src/pd_controller.py`: with DT = 1 / frame_rate,
v = dx / DT and w = arctan(dy / dx) / DT; a waypoint with |dx| < 1e-8 gives a pure turn
(v = 0, w = sign(dy) * pi / (2 DT), so none when dy = 0); a (dx, dy, cos, sin) waypoint at the origin
turns to its heading, wrapped to [-pi, pi) (pi becomes -pi).
v is clipped to [0, max_v] and w to [-max_w, max_w]. The loop runs at `pd_rate` (9 Hz) and stops the
robot when no waypoint newer than `waypoint_timeout` seconds is held, or when the goal is reached
(the reference then stops publishing; we publish a zero command, which stops any velocity mux too).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from strnet.deploy.robot_config import RobotConfig
from strnet.geometry import wrap_angle_as_reference

EPS = 1e-8


def pd_command(waypoint: Sequence[float], max_v: float, max_w: float, dt: float) -> tuple[float, float]:
    """(dx, dy) or (dx, dy, cos, sin) in metres, robot frame -> clipped (v m/s, w rad/s).

    The reference operations in the reference order, with NumPy's arctan and sign, so that the
    command equals the reference controller's to the last bit: a pure turn when |dx| < EPS is
    sign(dy) * pi / (2 dt), which is a full turn for any dy != 0 (however tiny) and none for dy = 0.
    """
    values = [float(v) for v in np.asarray(waypoint, dtype=np.float64).reshape(-1)]
    if len(values) not in (2, 4):
        raise ValueError(f"pd_command: a waypoint has 2 (dx, dy) or 4 (dx, dy, cos, sin) values, got {len(values)}")
    dx, dy = values[0], values[1]
    if len(values) == 4 and np.abs(dx) < EPS and np.abs(dy) < EPS:
        v, w = 0.0, wrap_angle_as_reference(np.arctan2(values[3], values[2])) / dt
    elif np.abs(dx) < EPS:
        v, w = 0.0, np.sign(dy) * np.pi / (2 * dt)
    else:
        v, w = dx / dt, np.arctan(dy / dx) / dt
    return float(np.clip(v, 0, max_v)), float(np.clip(w, -max_w, max_w))


class PDController:
    """Holds the newest waypoint and turns it into (v, w) at the PD rate, with the waypoint timeout."""

    def __init__(self, robot: RobotConfig | None = None) -> None:
        self.robot = robot or RobotConfig()
        self._waypoint: np.ndarray | None = None
        self._stamp = -math.inf
        self.reached = False

    def command(self, waypoint: Sequence[float]) -> tuple[float, float]:
        """The stateless PD law with this robot's limits."""
        return pd_command(waypoint, self.robot.max_v, self.robot.max_w, self.robot.dt)

    def update(self, waypoint: Sequence[float] | None, stamp: float, reached: bool = False) -> None:
        """Store the waypoint of a new decision (time `stamp`, seconds)."""
        self._waypoint = None if waypoint is None else np.asarray(waypoint, dtype=np.float64)
        self._stamp = float(stamp)
        self.reached = bool(reached)

    def tick(self, now: float) -> tuple[float, float]:
        """(v, w) to publish at time `now`: zero when the goal is reached or the waypoint is stale."""
        if self.reached or self._waypoint is None or now - self._stamp > self.robot.waypoint_timeout:
            return 0.0, 0.0
        return self.command(self._waypoint)
