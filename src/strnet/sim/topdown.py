"""Top-down map of a scene: a raster image (numpy only) and a matplotlib drawing helper.

The raster shows free floor (light grey), walls and outside space (dark), obstacle footprints (brown)
and, for the planner, the inflated no-go band (mid grey). Row 0 is the top of the image (largest y).
"""

from __future__ import annotations

import numpy as np

from strnet.sim.collision import CollisionWorld
from strnet.sim.geometry import box_corners
from strnet.sim.layout import SceneLayout


def topdown_map(layout: SceneLayout, resolution: float = 0.05, inflation: float = 0.0) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """RGB map (H, W, 3) uint8 and its extent (min_x, max_x, min_y, max_y) in metres."""
    if resolution <= 0:
        raise ValueError(f"top-down resolution must be positive, got {resolution}")
    x0, y0, x1, y1 = layout.bounds
    pad = 0.5
    x0, y0, x1, y1 = x0 - pad, y0 - pad, x1 + pad, y1 + pad
    w, h = int(np.ceil((x1 - x0) / resolution)), int(np.ceil((y1 - y0) / resolution))
    cols, rows = np.meshgrid(np.arange(w), np.arange(h))
    pts = np.stack([x0 + (cols.ravel() + 0.5) * resolution, y1 - (rows.ravel() + 0.5) * resolution], axis=1)
    world = CollisionWorld.from_layout(layout)
    clear = world.clearance(pts)
    inside = layout.inside(pts)
    image = np.full((len(pts), 3), 40, dtype=np.uint8)
    image[inside] = (225, 225, 225)
    if inflation > 0:
        image[inside & (clear < inflation)] = (170, 170, 170)
    wall_clear = np.full(len(pts), np.inf)
    if len(world.walls):
        from strnet.sim.geometry import point_segment_distance

        wall_clear = np.concatenate([point_segment_distance(pts[i : i + 8192], world.walls).min(1) for i in range(0, len(pts), 8192)])
    image[wall_clear < max(resolution, 0.05)] = (20, 20, 20)
    obstacle = inside & (clear <= 1e-9) & (wall_clear > resolution)
    image[obstacle] = (150, 100, 60)
    return image.reshape(h, w, 3), (x0, x1, y0, y1)


def draw_layout(ax, layout: SceneLayout) -> None:
    """Draw rooms, walls and obstacle footprints of `layout` on a matplotlib axis (equal aspect)."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    for room in layout.rooms:
        ax.add_patch(Rectangle((room.x0, room.y0), room.x1 - room.x0, room.y1 - room.y0,
                               facecolor="#eeeeee" if room.ceiling else "#e3eadf", edgecolor="none", zorder=0))
    for seg in layout.walls():
        ax.plot(seg[:, 0], seg[:, 1], color="black", linewidth=1.2, zorder=1)
    for ob in layout.obstacles:
        if ob.shape == "box":
            ax.add_patch(Polygon(box_corners((ob.x, ob.y), ob.half_size, ob.yaw), closed=True, facecolor="#a0704a", edgecolor="none", zorder=1))
        else:
            ax.add_patch(Circle((ob.x, ob.y), ob.radius, facecolor="#4a8a4a" if ob.visual.startswith("tree") else "#e08020",
                                edgecolor="none", zorder=1))
    x0, y0, x1, y1 = layout.bounds
    ax.set_xlim(x0 - 0.5, x1 + 0.5)
    ax.set_ylim(y0 - 0.5, y1 + 0.5)
    ax.set_aspect("equal")
