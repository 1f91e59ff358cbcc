"""The robot's deployment parameters, read from the reference `robot.yaml` keys (docs/design.md, "Deployment").

The reference keeps speed limits and the control rate in `deployment/config/robot.yaml`
(`max_v`, `max_w`, `frame_rate`, topic names) and hard-codes the PD loop rate (9 Hz) and the
waypoint timeout (1 s) in its controller; here those two are keys too, with the reference values as
defaults. Reference files load unchanged: keys the class does not use are kept in `extra`.

The class is `strnet.robot.RobotConfig`, the one robot description that the simulator uses too; this
module is where deployment code imports it from.
"""

from __future__ import annotations

from strnet.robot import RobotConfig

__all__ = ["RobotConfig"]
