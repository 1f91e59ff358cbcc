"""The robot's configuration: one description of the base for the simulator and for deployment.

Three groups of keys, each read by the part that needs it:

* limits and control rate (`max_v` m/s, `max_w` rad/s, `frame_rate` Hz): both. The simulator clips
  commands to the limits and steps at the control rate; deployment scales normalised waypoints by
  `max_v / frame_rate` metres per unit (the reference's MAX_V / RATE) and clips the PD controller.
* the body (`radius` m, `camera_height` m, `fov_deg`) and the motion integration (`substeps` per
  control period): the simulator (`strnet.sim.robot`, `strnet.sim.env`).
* the controller (`pd_rate` Hz, `waypoint_timeout` s): deployment (`strnet.deploy.pd_controller`).

The defaults are those of the reference `deployment/config/robot.yaml` (max_v 0.2, max_w 0.4,
frame_rate 4) and of its controller (9 Hz PD loop, 1 s waypoint timeout), so a partial robot.yaml is
completed the way the reference completes it. The simulated base is a named instance,
`strnet.sim.robot.SIMULATED_ROBOT`, which drives faster (max_v 0.5 m/s, max_w 1 rad/s); an
evaluated policy is deployed with the robot it is simulated on (`evaluation.policy_agent`).
Reference files load unchanged (`from_yaml`): keys this class does not use are kept in `extra`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from strnet import validation


@dataclass(frozen=True)
class RobotConfig:
    """Speed limits (m/s, rad/s), control rate (Hz), body (m, degrees) and controller (Hz, s) of a base."""

    # limits and control rate: simulator and deployment
    max_v: float = 0.2
    max_w: float = 0.4
    frame_rate: float = 4.0
    # body and motion integration: simulator
    radius: float = 0.2
    camera_height: float = 0.5
    fov_deg: float = 75.0
    substeps: int = 5
    # controller: deployment
    pd_rate: float = 9.0
    waypoint_timeout: float = 1.0
    # robot.yaml keys of the reference this class does not use (topic names, ...)
    extra: dict[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        owner = "RobotConfig"
        for key in ("max_v", "max_w", "frame_rate", "radius", "camera_height", "pd_rate", "waypoint_timeout"):
            object.__setattr__(self, key, validation.number(owner, key, getattr(self, key), positive=True))
        fov = validation.number(owner, "fov_deg", self.fov_deg)
        if not 10.0 <= fov <= 150.0:
            validation.fail(owner, "fov_deg", self.fov_deg, "a field of view in [10, 150] degrees")
        object.__setattr__(self, "fov_deg", fov)
        validation.integer(owner, "substeps", self.substeps, 1)

    @property
    def dt(self) -> float:
        """Seconds between control decisions (the reference's DT = 1 / frame_rate)."""
        return 1.0 / self.frame_rate

    @property
    def metres_per_unit(self) -> float:
        """Waypoints in normalised units times this are metres (the reference's MAX_V / RATE)."""
        return self.max_v / self.frame_rate

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "robot config") -> "RobotConfig":
        if not isinstance(data, Mapping):
            raise ValueError(f"{source}: expected a mapping of robot.yaml keys, found {type(data).__name__}")
        names = {f.name for f in dataclasses.fields(cls)} - {"extra"}
        known = {k: v for k, v in data.items() if k in names}
        extra = {k: v for k, v in data.items() if k not in names}
        try:
            return cls(**known, extra=extra)
        except ValueError as error:
            raise ValueError(f"{source}: {error}") from None

    @classmethod
    def from_yaml(cls, path: str | Path) -> "RobotConfig":
        from strnet.config import read_yaml

        return cls.from_mapping(read_yaml(path), source=str(path))

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        return {**data.pop("extra"), **data}
