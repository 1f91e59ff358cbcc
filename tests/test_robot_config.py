"""One robot configuration for the simulator and deployment (strnet.robot.RobotConfig)."""

from __future__ import annotations

import dataclasses

import pytest

from strnet.deploy.robot_config import RobotConfig as DeployRobotConfig
from strnet.robot import RobotConfig
from strnet.sim.env import SimConfig
from strnet.sim.robot import SIMULATED_ROBOT
from strnet.sim.robot import RobotConfig as SimRobotConfig


def test_one_class_with_the_reference_defaults():
    assert SimRobotConfig is RobotConfig and DeployRobotConfig is RobotConfig
    robot = RobotConfig()
    # The reference robot.yaml (max_v, max_w, frame_rate) and its controller (9 Hz PD loop, 1 s timeout).
    assert (robot.max_v, robot.max_w, robot.frame_rate, robot.pd_rate, robot.waypoint_timeout) == (0.2, 0.4, 4.0, 9.0, 1.0)
    assert robot.metres_per_unit == pytest.approx(0.05) and robot.dt == 0.25


def test_the_simulated_base_is_a_named_robot():
    assert SimConfig().robot is SIMULATED_ROBOT
    assert dataclasses.replace(RobotConfig(), max_v=0.5, max_w=1.0) == SIMULATED_ROBOT
    assert (SIMULATED_ROBOT.radius, SIMULATED_ROBOT.camera_height, SIMULATED_ROBOT.fov_deg, SIMULATED_ROBOT.substeps) == (0.2, 0.5, 75.0, 5)
    hash(SimConfig())  # frozen configs stay hashable (extra is left out of the hash)


def test_robot_yaml_round_trip_keeps_unknown_keys():
    robot = RobotConfig.from_mapping({"max_v": 0.3, "frame_rate": 5, "vel_navi_topic": "/cmd"})
    assert robot.extra == {"vel_navi_topic": "/cmd"} and robot.frame_rate == 5.0
    assert RobotConfig.from_mapping(robot.to_dict()) == robot
    with pytest.raises(ValueError, match="robot.yaml: RobotConfig: substeps=0 is invalid; expected an integer >= 1"):
        RobotConfig.from_mapping({"substeps": 0}, source="robot.yaml")
