"""Headless MiniWorld rendering of our layouts, and the simulator loop around it."""

import numpy as np

from strnet.sim.env import NavSim, SimConfig
from strnet.sim.scenes import build_scene
from strnet.sim.topdown import topdown_map


def test_headless_render_and_step():
    sim = NavSim(SimConfig(image_size=(64, 48)), render=True)
    layout = build_scene("indoor", 3)
    sim.load(layout)
    free = np.argwhere(sim.grid.clearance > 0.6)
    start = sim.grid.to_point(tuple(free[len(free) // 2]))
    frame = sim.reset(np.array([*start, 0.3]))
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # a textured scene, not a blank buffer
    frame2, info = sim.step(0.3, 0.5)
    assert frame2.shape == frame.shape and not np.array_equal(frame, frame2)
    assert info.pose[2] != 0.3
    # Rendering is a pure function of the pose.
    np.testing.assert_array_equal(sim.observe(np.array([*start, 0.3])), frame)


def test_outdoor_render_has_sky():
    sim = NavSim(SimConfig(image_size=(32, 32)), render=True)
    layout = build_scene("outdoor", 4)
    sim.load(layout)
    frame = sim.observe(np.array([layout.bounds[2] / 2, 1.0, 0.0]))
    sky = np.round(np.array(layout.lighting.sky) * 255)
    assert np.abs(frame[0].astype(float) - sky).sum(axis=1).min() < 30


def test_topdown_map():
    layout = build_scene("indoor", 3)
    image, extent = topdown_map(layout, resolution=0.1, inflation=0.35)
    assert image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8
    assert (image == (150, 100, 60)).all(-1).any()  # obstacle footprints drawn
    assert extent[1] - extent[0] > layout.bounds[2] - layout.bounds[0]
