"""Overlay images of navigation decisions, for offline replays and debugging (no robot needed).

Each overlay shows the camera frame with the sampled trajectories projected onto it (projection.py;
the followed sample thick, its chosen waypoint as a dot), a bird's-eye panel of the same trajectories
in metres (x forward is up, y left is left), the subgoal node image and a text line with the step,
closest node, subgoal, window distances and the reached flag. Pillow only.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from strnet.deploy.projection import CameraModel, project_ground_points

PANEL = 320  # pixel size of the bird's-eye panel
SAMPLE_COLOURS = [(255, 196, 0), (0, 200, 255), (255, 90, 200), (120, 255, 120), (255, 140, 60), (170, 130, 255), (255, 255, 120), (90, 220, 200)]
FOLLOWED = (255, 40, 40)


def _line(draw, points: np.ndarray, colour, width: int) -> None:
    if len(points) >= 2:
        draw.line([tuple(map(float, p)) for p in points], fill=colour, width=width, joint="curve")


def draw_overlay(
    frame: np.ndarray,
    decision: Any,
    camera: CameraModel | None = None,
    subgoal_image: np.ndarray | None = None,
    metres_across: float | None = None,
) -> np.ndarray:
    """frame (H, W, 3) uint8 and a Decision -> overlay (H', W', 3) uint8."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    scale = max(1, int(np.ceil(PANEL / image.height)))
    image = image.resize((image.width * scale, image.height * scale), Image.Resampling.NEAREST)
    width, height = image.size
    camera = camera or CameraModel.default_for(frame.shape[1], frame.shape[0])
    draw = ImageDraw.Draw(image)
    trajectories = decision.trajectories
    if trajectories is not None:
        with_origin = np.concatenate([np.zeros((trajectories.shape[0], 1, 2)), trajectories], axis=1)
        for i in range(with_origin.shape[0] - 1, -1, -1):
            pixels, visible = project_ground_points(with_origin[i], camera, (frame.shape[1], frame.shape[0]))
            pixels = pixels[visible] * scale
            colour = FOLLOWED if i == 0 else SAMPLE_COLOURS[i % len(SAMPLE_COLOURS)]
            _line(draw, pixels, colour, 5 if i == 0 else 2)
        pixel, visible = project_ground_points(decision.waypoint[None], camera, (frame.shape[1], frame.shape[0]))
        if visible[0]:
            u, v = pixel[0] * scale
            draw.ellipse([u - 6, v - 6, u + 6, v + 6], outline=(255, 255, 255), width=3)

    panel = Image.new("RGB", (PANEL, height), (24, 24, 28))
    pdraw = ImageDraw.Draw(panel)
    centre = (PANEL / 2, height * 0.85)
    if trajectories is not None:
        extent = metres_across or max(0.5, float(np.abs(trajectories).max()) * 2.4)
        px_per_m = PANEL / extent
        for grid in np.arange(0, extent, 0.25 if extent < 2 else 1.0):
            y_px = centre[1] - grid * px_per_m
            pdraw.line([(0, y_px), (PANEL, y_px)], fill=(50, 50, 58))
        # The camera's horizontal field of view: trajectory parts outside it are not on the left image.
        reach = extent * px_per_m
        for side in (-1, 1):
            half = np.arctan2(camera.cx if side < 0 else (camera.image_size or (2 * camera.cx,))[0] - camera.cx, camera.fx)
            end = (centre[0] + side * reach * np.sin(half), centre[1] - reach * np.cos(half))
            pdraw.line([centre, end], fill=(90, 90, 110), width=1)
        for i in range(trajectories.shape[0] - 1, -1, -1):
            pts = np.concatenate([[[0.0, 0.0]], trajectories[i]])
            xy = np.stack([centre[0] - pts[:, 1] * px_per_m, centre[1] - pts[:, 0] * px_per_m], axis=1)
            _line(pdraw, xy, FOLLOWED if i == 0 else SAMPLE_COLOURS[i % len(SAMPLE_COLOURS)], 4 if i == 0 else 2)
        wx, wy = centre[0] - decision.waypoint[1] * px_per_m, centre[1] - decision.waypoint[0] * px_per_m
        pdraw.ellipse([wx - 5, wy - 5, wx + 5, wy + 5], outline=(255, 255, 255), width=2)
        pdraw.text((4, height - 14), f"grid {0.25 if extent < 2 else 1.0:g} m", fill=(150, 150, 150))
    pdraw.polygon([(centre[0], centre[1] - 9), (centre[0] - 6, centre[1] + 6), (centre[0] + 6, centre[1] + 6)], fill=(230, 230, 230))
    if subgoal_image is not None:
        thumb = Image.fromarray(subgoal_image)
        thumb.thumbnail((PANEL // 3, PANEL // 3))
        panel.paste(thumb, (PANEL - thumb.width - 4, 4))
        pdraw.rectangle([PANEL - thumb.width - 5, 3, PANEL - 4, thumb.height + 4], outline=(255, 255, 255))
        pdraw.text((PANEL - thumb.width - 4, thumb.height + 6), f"subgoal {decision.subgoal}", fill=(255, 255, 255))

    lines = [f"step {decision.step}  task {decision.task}"]
    if not decision.ready:
        lines.append("filling context...")
    if decision.closest_node is not None:
        lines.append(f"closest {decision.closest_node}  subgoal {decision.subgoal}")
    if decision.distances is not None:
        lines.append("dist " + " ".join(f"{d:.1f}" for d in decision.distances[:9]))
    if decision.waypoint is not None:
        lines.append(f"waypoint ({decision.waypoint[0]:+.2f}, {decision.waypoint[1]:+.2f}) m")
    if decision.reached:
        lines.append("GOAL REACHED")
    for i, text in enumerate(lines):
        pdraw.text((4, 4 + 13 * i), text, fill=(255, 80, 80) if text == "GOAL REACHED" else (235, 235, 235))

    out = Image.new("RGB", (width + PANEL, height))
    out.paste(image, (0, 0))
    out.paste(panel, (width, 0))
    return np.asarray(out, dtype=np.uint8)
