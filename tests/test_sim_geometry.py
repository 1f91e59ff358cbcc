"""Pure simulator geometry, collision footprints, contact onsets and stuck detection (hand-worked cases)."""

import math

import numpy as np
import pytest

from strnet.sim.collision import CollisionWorld, ContactCounter, StuckDetector, count_contact_onsets
from strnet.sim.geometry import (point_box_distance, point_segment_distance, polyline_length, resample_polyline,
                                 to_robot_frame, wrap_angle)
from strnet.sim.layout import Room, SceneLayout, box_obstacle
from strnet.sim.robot import RobotConfig, integrate_unicycle, move_robot


def test_wrap_angle_and_robot_frame():
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-math.pi) == pytest.approx(-math.pi)
    np.testing.assert_allclose(wrap_angle(np.array([2 * math.pi, 0.5])), [0.0, 0.5], atol=1e-12)
    # A point 1 m ahead-left of a robot at (1, 1) facing +y lies at x=1 (ahead), y=0 in its frame.
    np.testing.assert_allclose(to_robot_frame(np.array([[1.0, 2.0]]), np.array([1.0, 1.0, math.pi / 2])), [[1.0, 0.0]], atol=1e-12)


def test_distances_hand_worked():
    seg = np.array([[[0.0, 0.0], [2.0, 0.0]]])
    np.testing.assert_allclose(point_segment_distance(np.array([[1.0, 1.0], [3.0, 0.0], [-1.0, -1.0]]), seg)[:, 0],
                               [1.0, 1.0, math.sqrt(2)])
    # Box 2 x 1 rotated by 90 degrees: it spans x in [-0.5, 0.5], y in [-1, 1].
    d = point_box_distance(np.array([[1.5, 0.0], [0.0, 2.0], [0.2, 0.9]]), np.zeros((1, 2)), np.array([[1.0, 0.5]]), np.array([math.pi / 2]))
    np.testing.assert_allclose(d[:, 0], [1.0, 1.0, 0.0], atol=1e-12)
    assert polyline_length(np.array([[0, 0], [3, 4], [3, 5]])) == pytest.approx(6.0)
    pts = resample_polyline(np.array([[0.0, 0.0], [2.5, 0.0]]), 1.0)
    np.testing.assert_allclose(pts[:, 0], [0.0, 1.0, 2.0, 2.5])


def test_unicycle_arc():
    pose = integrate_unicycle(np.zeros(3), v=1.0, w=math.pi / 2, dt=1.0)  # quarter circle of radius 2/pi
    r = 2 / math.pi
    np.testing.assert_allclose(pose, [r, r, math.pi / 2], atol=1e-12)


def _box_scene():
    # A 10 x 4 m room with a long thin box (4 m x 0.2 m) lying across x = 5.
    layout = SceneLayout("test", 0, [Room(0.0, 0.0, 10.0, 4.0, "wood", "drywall")],
                         obstacles=[box_obstacle(5.0, 1.0, 0.0, (4.0, 0.2, 1.0), "red")])
    return CollisionWorld.from_layout(layout)


def test_box_footprint_is_the_true_rectangle():
    world = _box_scene()
    # MiniWorld's circle for this box would have radius ~2.0 and block (5, 2.5); the footprint does not.
    assert not world.collides(np.array([5.0, 1.5]), 0.3)
    assert world.collides(np.array([5.0, 1.25]), 0.3)
    assert world.collides(np.array([6.9, 1.0]), 0.2)
    assert not world.collides(np.array([7.25, 1.0]), 0.2)


def test_robot_stops_at_box_face_and_counts_one_collision():
    world = _box_scene()
    robot = RobotConfig(radius=0.2, max_v=0.5, frame_rate=4.0)
    pose = np.array([5.0, 2.0, -math.pi / 2])  # facing the box's long side from 0.9 m away
    counter = ContactCounter()
    events = []
    for _ in range(12):
        pose, blocked = move_robot(pose, 0.5, 0.0, robot, world)
        events.append(counter.update(blocked))
    # The box face is at y = 1.1, so the robot centre stops at 1.3 (within the bisection tolerance).
    assert pose[1] == pytest.approx(1.3, abs=0.01)
    assert counter.count == 1 and sum(events) == 1
    # Backing off ends the contact; driving in again is a second collision.
    for v in (-0.25, -0.25, 0.5, 0.5, 0.5):
        pose, blocked = move_robot(pose, v, 0.0, robot, world)
        counter.update(blocked)
    assert counter.count == 2


def test_contact_onsets_and_stuck():
    assert count_contact_onsets([False, True, True, False, True, False, False]) == 2
    assert count_contact_onsets([True, True]) == 1
    assert count_contact_onsets([]) == 0
    stuck = StuckDetector(window=4, min_progress=0.2)
    stuck.reset(np.zeros(2))
    flags = [stuck.update(np.array([0.01 * i, 0.0])) for i in range(1, 6)]
    assert flags == [False, False, False, True, True]
    stuck.reset(np.zeros(2))
    assert not any(stuck.update(np.array([0.1 * i, 0.0])) for i in range(1, 10))
    with pytest.raises(ValueError, match="stuck window"):
        StuckDetector(window=0, min_progress=0.1)


def test_configs_reject_bad_values():
    with pytest.raises(ValueError, match="radius"):
        RobotConfig(radius=0.0)
    with pytest.raises(ValueError, match="fov_deg"):
        RobotConfig(fov_deg=200.0)
    with pytest.raises(ValueError, match="room extents"):
        Room(1.0, 0.0, 0.0, 1.0, "wood", "drywall")
