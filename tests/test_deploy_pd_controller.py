"""The reference PD controller, worked by hand, and the robot.yaml keys."""

from __future__ import annotations

import math

import pytest

from strnet.deploy.pd_controller import PDController, pd_command
from strnet.deploy.robot_config import RobotConfig


def test_pd_law_hand_worked():
    dt = 0.25  # frame_rate 4
    v, w = pd_command([0.05, 0.0], max_v=0.4, max_w=0.8, dt=dt)
    assert v == pytest.approx(0.2) and w == 0.0
    v, w = pd_command([0.05, 0.05], max_v=0.4, max_w=10.0, dt=dt)  # atan(1) / dt = pi
    assert v == pytest.approx(0.2) and w == pytest.approx(math.pi)
    assert pd_command([1.0, 0.0], 0.3, 0.8, dt) == (0.3, 0.0)  # v clipped to max_v
    assert pd_command([-0.1, 0.0], 0.3, 0.8, dt) == (0.0, 0.0)  # no reversing
    assert pd_command([0.0, 0.2], 0.3, 0.8, dt) == (0.0, 0.8)  # pure turn, clipped to max_w
    assert pd_command([0.0, -0.2], 0.3, 0.8, dt) == (0.0, -0.8)
    v, w = pd_command([0.0, 0.0, 0.0, 1.0], 0.3, 10.0, dt)  # at the waypoint: turn to its heading
    assert v == 0.0 and w == pytest.approx(math.pi / 2 / dt)
    with pytest.raises(ValueError, match="2 .* or 4"):
        pd_command([1.0, 2.0, 3.0], 0.3, 0.8, dt)


def test_controller_timeout_and_reached():
    controller = PDController(RobotConfig(max_v=0.2, max_w=0.4, frame_rate=4, waypoint_timeout=1.0))
    assert controller.tick(0.0) == (0.0, 0.0)  # nothing yet
    controller.update([0.04, 0.0], stamp=10.0)
    assert controller.tick(10.5) == pytest.approx((0.16, 0.0))
    assert controller.tick(11.2) == (0.0, 0.0)  # stale after waypoint_timeout
    controller.update([0.04, 0.0], stamp=12.0, reached=True)
    assert controller.tick(12.1) == (0.0, 0.0)


def test_robot_yaml_reference_keys(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_text("max_v: 0.3\nmax_w: 0.6\nframe_rate: 5\nvel_navi_topic: /cmd_vel_mux/input/navi\n")
    robot = RobotConfig.from_yaml(path)
    assert (robot.max_v, robot.max_w, robot.frame_rate, robot.pd_rate) == (0.3, 0.6, 5.0, 9.0)
    assert robot.extra == {"vel_navi_topic": "/cmd_vel_mux/input/navi"}
    assert robot.metres_per_unit == pytest.approx(0.06)
    path.write_text("max_v: -1\n")
    with pytest.raises(ValueError, match="max_v"):
        RobotConfig.from_yaml(path)
