"""Front-view projection (pinhole + distortion) and the overlay image."""

from __future__ import annotations

import numpy as np
import pytest

from strnet.deploy.navigator import Decision
from strnet.deploy.overlay import draw_overlay
from strnet.deploy.projection import CameraModel, project_ground_points


def test_pinhole_projection_hand_worked():
    camera = CameraModel(fx=100, fy=100, cx=64, cy=48, camera_height=0.5, camera_x_offset=0.0)
    pixels, visible = project_ground_points(np.array([[1.0, 0.0], [2.0, 0.0], [1.0, 0.5], [-1.0, 0.0]]), camera)
    assert visible.tolist() == [True, True, True, False]  # behind the camera
    np.testing.assert_allclose(pixels[0], [64, 48 + 100 * 0.5 / 1.0])  # straight ahead, below the horizon
    np.testing.assert_allclose(pixels[1], [64, 48 + 100 * 0.5 / 2.0])  # farther: closer to the horizon
    np.testing.assert_allclose(pixels[2], [64 - 100 * 0.5, 98])  # to the left (y > 0) -> smaller u


def test_camera_yaml_reference_block_and_rescale(tmp_path):
    path = tmp_path / "camera.yaml"
    path.write_text(
        "camera_metrics:\n  camera_height: 0.95\n  camera_x_offset: 0.45\n"
        "  camera_matrix: {fx: 272.5, fy: 266.4, cx: 320.0, cy: 220.0}\n"
        "  dist_coeffs: {k1: -0.038, k2: -0.010, p1: 0.0039, p2: -0.001, k3: 0.0}\n"
        "  image_size: [640, 480]\n"
    )
    camera = CameraModel.from_yaml(path)
    assert camera.dist_coeffs[0] == pytest.approx(-0.038)
    full, _ = project_ground_points(np.array([2.0, 0.3]), camera)
    half, _ = project_ground_points(np.array([2.0, 0.3]), camera, image_size=(320, 240))
    np.testing.assert_allclose(half, full / 2)
    path.write_text("camera_height: 1.0\n")
    with pytest.raises(ValueError, match="camera_matrix"):
        CameraModel.from_yaml(path)


def test_overlay_draws_trajectories():
    frame = np.full((96, 128, 3), 90, dtype=np.uint8)
    trajectories = np.stack([np.stack([np.linspace(0.3, 2.4, 8), np.linspace(0, s, 8)], axis=1) for s in (0.0, 0.8, -0.8)])
    decision = Decision(step=3, ready=True, task="topomap", waypoint=trajectories[0, 2], trajectories=trajectories,
                        distances=np.array([4.0, 2.0, 5.0]), window=(0, 2), closest_node=1, subgoal=2)
    overlay = draw_overlay(frame, decision, subgoal_image=np.zeros((32, 32, 3), dtype=np.uint8))
    assert overlay.shape[0] >= 320 and overlay.shape[2] == 3
    camera_part = overlay[:, : overlay.shape[1] - 320]
    red = (camera_part[..., 0] > 200) & (camera_part[..., 1] < 80)
    assert red.sum() > 50  # the followed trajectory is drawn on the camera image
    bottom_half = red[red.shape[0] // 2 :].sum()
    assert bottom_half > red.sum() * 0.5  # ground points lie below the horizon
