"""A scene as plain data: rectangular rooms, doorways between them, obstacle footprints and lighting.

Scene families (`strnet.sim.scenes`) produce a `SceneLayout`; the renderer turns it into a MiniWorld
world, and the collision model and the planner read the same walls and footprints, so what the robot
sees, what it bumps into and what the expert plans around cannot disagree. Coordinates are the world
frame of `strnet.sim.geometry` (metres, y to the left).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Footprints of MiniWorld meshes per metre of mesh height: (min_x, max_x, min_y, max_y) of the mesh's
# ground-plane bounding box divided by its height (world y = -mesh z). Measured from the meshes shipped
# with miniworld 2.1.0 (tests/test_sim_scenes.py checks them). Trees block with their trunk only,
# which the table states separately as a radius per metre of height.
MESH_FOOTPRINTS = {
    "office_desk": (-0.5258, 0.5258, -0.2585, 0.2585),
    "office_chair": (-0.3028, 0.3074, -0.2902, 0.2902),
    "cone": (-0.3172, 0.3172, -0.3172, 0.3172),
    "barrel": (-0.3461, 0.3461, -0.3461, 0.3461),
    "barrier": (-1.7785, 1.7785, -0.3556, 0.3556),
}
TREE_TRUNK_RADIUS_PER_METRE = 0.06


@dataclass(frozen=True)
class Room:
    """An axis-aligned rectangular room; `ceiling=False` for outdoor areas (sky above)."""

    x0: float
    y0: float
    x1: float
    y1: float
    floor_tex: str
    wall_tex: str
    ceil_tex: str = "ceiling_tiles"
    wall_height: float = 2.74
    ceiling: bool = True

    def __post_init__(self) -> None:
        if not (self.x1 > self.x0 and self.y1 > self.y0):
            raise ValueError(f"room extents must be increasing, got x {self.x0}..{self.x1}, y {self.y0}..{self.y1}")
        if self.wall_height <= 0:
            raise ValueError(f"room wall_height must be positive, got {self.wall_height}")

    def contains(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        return (points[:, 0] > self.x0) & (points[:, 0] < self.x1) & (points[:, 1] > self.y0) & (points[:, 1] < self.y1)

    def edges(self) -> list[tuple[str, float, float, float]]:
        """(axis, fixed coordinate, lo, hi) of the four edges: 'x' edges run along x at fixed y."""
        return [
            ("x", self.y0, self.x0, self.x1),
            ("x", self.y1, self.x0, self.x1),
            ("y", self.x0, self.y0, self.y1),
            ("y", self.x1, self.y0, self.y1),
        ]


@dataclass(frozen=True)
class Doorway:
    """An opening in the edge two rooms share: along `axis` ('x' or 'y') from `lo` to `hi`."""

    room_a: int
    room_b: int
    axis: str
    at: float
    lo: float
    hi: float

    def __post_init__(self) -> None:
        if self.axis not in ("x", "y"):
            raise ValueError(f"doorway axis must be 'x' or 'y', got {self.axis!r}")
        if not self.hi > self.lo:
            raise ValueError(f"doorway extent must be increasing, got {self.lo}..{self.hi}")


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle with its true ground footprint.

    `shape` is "box" (oriented rectangle, `half_size` along the obstacle's own axes) or "circle"
    (`radius`). `visual` is "box" (a coloured MiniWorld box of the footprint's size) or a mesh name.
    """

    visual: str
    x: float
    y: float
    yaw: float
    height: float
    shape: str
    half_size: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.0
    color: str = "grey"
    # Mesh origin relative to the footprint centre, in the obstacle frame (meshes are not centred).
    mesh_offset: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.shape not in ("box", "circle"):
            raise ValueError(f"obstacle shape must be 'box' or 'circle', got {self.shape!r}")
        if self.shape == "box" and min(self.half_size) <= 0:
            raise ValueError(f"box obstacle needs positive half_size, got {self.half_size}")
        if self.shape == "circle" and self.radius <= 0:
            raise ValueError(f"circle obstacle needs a positive radius, got {self.radius}")
        if self.height <= 0:
            raise ValueError(f"obstacle height must be positive, got {self.height}")


def box_obstacle(x: float, y: float, yaw: float, size: tuple[float, float, float], color: str) -> Obstacle:
    """A coloured box of size (length x, width y, height)."""
    return Obstacle("box", x, y, yaw, size[2], "box", half_size=(size[0] / 2, size[1] / 2), color=color)


def mesh_obstacle(mesh: str, x: float, y: float, yaw: float, height: float) -> Obstacle:
    """A MiniWorld mesh standing at (x, y) with its measured footprint (a trunk disc for trees)."""
    if mesh in ("tree", "tree_pine"):
        return Obstacle(mesh, x, y, yaw, height, "circle", radius=TREE_TRUNK_RADIUS_PER_METRE * height)
    if mesh not in MESH_FOOTPRINTS:
        raise KeyError(f"no footprint known for mesh {mesh!r}; known: {', '.join(sorted(MESH_FOOTPRINTS))}")
    x0, x1, y0, y1 = (v * height for v in MESH_FOOTPRINTS[mesh])
    half = ((x1 - x0) / 2, (y1 - y0) / 2)
    offset = (-(x0 + x1) / 2, -(y0 + y1) / 2)
    if abs(half[0] - half[1]) < 1e-6 and abs(offset[0]) < 1e-9 and abs(offset[1]) < 1e-9:
        return Obstacle(mesh, x, y, yaw, height, "circle", radius=half[0])
    return Obstacle(mesh, x, y, yaw, height, "box", half_size=half, mesh_offset=offset)


@dataclass(frozen=True)
class Lighting:
    """MiniWorld light: diffuse colour, ambient level, sky colour (RGB in [0, 1]) and light height."""

    color: tuple[float, float, float] = (0.7, 0.7, 0.7)
    ambient: tuple[float, float, float] = (0.45, 0.45, 0.45)
    sky: tuple[float, float, float] = (0.25, 0.82, 1.0)
    height: float = 2.5

    def __post_init__(self) -> None:
        for name in ("color", "ambient", "sky"):
            value = getattr(self, name)
            if len(value) != 3 or min(value) < 0 or max(value) > 1:
                raise ValueError(f"lighting {name} must be 3 values in [0, 1], got {value}")


@dataclass
class SceneLayout:
    """Everything about a scene except its pixels."""

    family: str
    seed: int
    rooms: list[Room]
    doorways: list[Doorway] = field(default_factory=list)
    obstacles: list[Obstacle] = field(default_factory=list)
    lighting: Lighting = field(default_factory=Lighting)
    outdoor: bool = False

    def __post_init__(self) -> None:
        if not self.rooms:
            raise ValueError(f"scene {self.family}/{self.seed} has no rooms")
        for door in self.doorways:
            for index in (door.room_a, door.room_b):
                if not 0 <= index < len(self.rooms):
                    raise ValueError(f"doorway refers to room {index}, scene has {len(self.rooms)} rooms")

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(min_x, min_y, max_x, max_y) over all rooms."""
        return (
            min(r.x0 for r in self.rooms),
            min(r.y0 for r in self.rooms),
            max(r.x1 for r in self.rooms),
            max(r.y1 for r in self.rooms),
        )

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Whether each point (N, 2) lies inside some room."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        mask = np.zeros(len(points), dtype=bool)
        for room in self.rooms:
            mask |= room.contains(points)
        return mask

    def walls(self) -> np.ndarray:
        """Wall segments (M, 2, 2): every room edge minus the doorways cut into it."""
        segments = []
        for index, room in enumerate(self.rooms):
            for axis, at, lo, hi in room.edges():
                cuts = sorted(
                    (max(d.lo, lo), min(d.hi, hi))
                    for d in self.doorways
                    if index in (d.room_a, d.room_b) and d.axis == axis and abs(d.at - at) < 1e-6 and d.hi > lo and d.lo < hi
                )
                start = lo
                pieces = []
                for c0, c1 in cuts:
                    if c0 > start + 1e-6:
                        pieces.append((start, c0))
                    start = max(start, c1)
                if hi > start + 1e-6:
                    pieces.append((start, hi))
                for p0, p1 in pieces:
                    if axis == "x":
                        segments.append([[p0, at], [p1, at]])
                    else:
                        segments.append([[at, p0], [at, p1]])
        return np.asarray(segments, dtype=float).reshape(-1, 2, 2)
