"""Hand-worked cases for strnet.geometry (robot-frame conventions used by the data labels)."""

import math

import numpy as np
import pytest
import torch

from strnet import geometry


def test_to_local_frame_hand_cases():
    # Robot at (1, 1) facing +y (yaw pi/2): a point 2 m further along +y is 2 m ahead (x),
    # a point at (0, 1) (world -x of the robot) is 1 m to its left (+y).
    local = geometry.to_local_frame([[1.0, 3.0], [0.0, 1.0], [2.0, 1.0]], [1.0, 1.0], math.pi / 2)
    np.testing.assert_allclose(local, [[2.0, 0.0], [0.0, 1.0], [0.0, -1.0]], atol=1e-12)


def test_to_local_frame_matches_reference_row_vector_form():
    rng = np.random.default_rng(0)
    points, origin, yaw = rng.normal(size=(7, 2)), rng.normal(size=2), 0.7
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    np.testing.assert_allclose(geometry.to_local_frame(points, origin, yaw), (points - origin).dot(rot))
    back = geometry.to_global_frame(geometry.to_local_frame(points, origin, yaw), origin, yaw)
    np.testing.assert_allclose(back, points, atol=1e-12)


def test_to_local_frame_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        geometry.to_local_frame(np.zeros((3, 3)), [0, 0], 0.0)


def test_angles():
    np.testing.assert_allclose(geometry.wrap_angle([math.pi + 0.1, -math.pi - 0.1, 0.5]), [-math.pi + 0.1, math.pi - 0.1, 0.5])
    # Relative yaw is not wrapped unless asked: the labels only use it through cos/sin.
    assert geometry.relative_yaw(3.3, -3.0)[()] == pytest.approx(6.3)
    assert geometry.relative_yaw(3.3, -3.0, wrap=True)[()] == pytest.approx(6.3 - 2 * math.pi)
    np.testing.assert_allclose(geometry.yaw_to_cos_sin([0.0, math.pi / 2]), [[1, 0], [0, 1]], atol=1e-12)


def test_quaternion_to_yaw():
    for yaw in (-3.0, -1.0, 0.0, 0.4, 2.9):
        assert geometry.quaternion_to_yaw(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)) == pytest.approx(yaw)
    # A pitched-up quaternion keeps its yaw.
    yaw, pitch = 0.8, 0.3
    cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    assert geometry.quaternion_to_yaw(-sy * sp, cy * sp, sy * cp, cy * cp) == pytest.approx(yaw)


def test_forward_progress():
    position = np.array([[0, 0], [1, 0], [1, 1], [0.5, 1]], dtype=float)
    yaw = np.array([0.0, math.pi / 2, 0.0, 0.0])
    # Each step is measured along the heading at its start: forward, forward (after turning left), reversing.
    np.testing.assert_allclose(geometry.forward_progress(position, yaw), [1.0, 1.0, -0.5], atol=1e-12)


@pytest.mark.parametrize("kind", ["numpy", "torch"])
def test_deltas_round_trip(kind):
    waypoints = np.array([[[1.0, 0.0], [2.0, 1.0], [4.0, 1.0]]])
    expected = np.array([[[1.0, 0.0], [1.0, 1.0], [2.0, 0.0]]])
    data = torch.tensor(waypoints) if kind == "torch" else waypoints
    deltas = geometry.positions_to_deltas(data)
    assert type(deltas) is type(data)
    np.testing.assert_allclose(np.asarray(deltas), expected)
    np.testing.assert_allclose(np.asarray(geometry.deltas_to_positions(deltas)), waypoints)
