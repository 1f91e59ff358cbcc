"""The robot's deployment parameters, read from the reference `robot.yaml` keys (docs/design.md, "Deployment").

The reference keeps speed limits and the control rate in `deployment/config/robot.yaml`
(`max_v`, `max_w`, `frame_rate`, topic names) and hard-codes the PD loop rate (9 Hz) and the
waypoint timeout (1 s) in its controller; here those two are keys too, with the reference values as
defaults. Reference files load unchanged: keys this class does not use are kept in `extra`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping


@dataclass
class RobotConfig:
    """Speed limits (m/s, rad/s), control rates (Hz) and the waypoint timeout (s)."""

    max_v: float = 0.2
    max_w: float = 0.4
    frame_rate: float = 4.0
    pd_rate: float = 9.0
    waypoint_timeout: float = 1.0
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key in ("max_v", "max_w", "frame_rate", "pd_rate", "waypoint_timeout"):
            value = getattr(self, key)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"RobotConfig: {key}={value!r} is invalid; expected a positive number")
            setattr(self, key, float(value))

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
