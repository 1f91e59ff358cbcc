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


def _reference_pd(waypoint, max_v, max_w, dt, eps=1e-8):
    """The reference pd_controller.py law, re-derived from its description: NumPy arithmetic, the
    angle wrapped by `theta % 2 pi`, minus 2 pi unless strictly inside (-pi, pi)."""
    import numpy as np

    def wrap(theta):
        theta %= 2 * np.pi
        return theta if -np.pi < theta < np.pi else theta - 2 * np.pi

    dx, dy = waypoint[0], waypoint[1]
    if len(waypoint) == 4 and np.abs(dx) < eps and np.abs(dy) < eps:
        v, w = 0, wrap(np.arctan2(waypoint[3], waypoint[2])) / dt
    elif np.abs(dx) < eps:
        v, w = 0, np.sign(dy) * np.pi / (2 * dt)
    else:
        v, w = dx / dt, np.arctan(dy / dx) / dt
    return float(np.clip(v, 0, max_v)), float(np.clip(w, -max_w, max_w))


def test_pd_law_equals_the_reference_on_random_and_edge_waypoints():
    """Property test: 20,000 random waypoints plus the edge cases (heading exactly +-pi, dx = 0 with
    dy = 0, tiny or negative dy, |dx| just below and above EPS) give bit-identical commands."""
    import numpy as np

    rng = np.random.default_rng(13)
    cases = [list(map(float, w)) for w in rng.normal(0, 0.3, (10_000, 2))]
    cases += [list(map(float, w)) for w in np.concatenate([np.zeros((10_000, 2)), rng.normal(size=(10_000, 2))], axis=1)]
    tiny = [0.0, 1e-12, -1e-12, 1e-9, -1e-9, 9.9e-9, 1e-8, -1e-8, 5e-3]
    cases += [[dx, dy] for dx in tiny for dy in tiny + [0.3, -0.3]]
    cases += [[0.0, 0.0, c, s] for c, s in ((-1.0, 0.0), (-1.0, -0.0), (1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (-1.0, 1e-17), (-1.0, -1e-17))]
    cases += [[1e-9, -1e-9, -1.0, 0.0], [0.0, 0.0, -0.5, 0.0]]
    for max_w in (0.4, 100.0):  # 100: wide enough that the heading turns are not clipped
        for waypoint in cases:
            assert pd_command(waypoint, 0.2, max_w, 0.25) == _reference_pd(waypoint, 0.2, max_w, 0.25), waypoint
    # Heading exactly pi wraps to -pi, as in the reference (a full left / right turn are the same).
    assert pd_command([0.0, 0.0, -1.0, 0.0], 0.2, 100.0, 0.25) == (0.0, -math.pi / 0.25)
    # dx = 0 and a tiny dy: the reference turns fully (sign(dy)), and not at all when dy is exactly 0.
    assert pd_command([0.0, 1e-12], 0.2, 0.4, 0.25) == (0.0, 0.4) and pd_command([0.0, 0.0], 0.2, 0.4, 0.25) == (0.0, 0.0)
