"""Seeded, procedurally generated scene families.

`SCENE_FAMILIES` maps a family name to a builder `seed -> SceneLayout`:

- ``indoor``: a corridor with rooms on both sides, doorways (corridor-room and room-room), desks,
  chairs and boxes, several wall/floor textures.
- ``outdoor``: a street between two sidewalks lined with building fronts (one texture per block),
  trees at the kerb, parked cars and traffic cones.
- ``indoor_adapt`` / ``outdoor_adapt``: the same geometry generator with textures, lighting and
  obstacle kinds/density never used by the training families (docs/design.md, "Closed-loop benchmark").

The same seed gives the same layout; the adaptation family with seed s has the room/street geometry of
the training family with seed s (its own random stream then draws appearance and obstacles).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from strnet.registry import Registry
from strnet.sim.geometry import point_box_distance, point_circle_distance, point_segment_distance
from strnet.sim.layout import Doorway, Lighting, Obstacle, Room, SceneLayout, box_obstacle, mesh_obstacle

SCENE_FAMILIES: Registry = Registry("scene family")

BOX_COLORS = ("red", "green", "blue", "purple", "yellow", "grey")


@dataclass(frozen=True)
class SceneStyle:
    """Appearance and clutter of a family: texture pools, light ranges, obstacle kinds and density."""

    wall_textures: tuple[str, ...]
    floor_textures: tuple[str, ...]
    ceiling_textures: tuple[str, ...]
    light_color: tuple[float, float]
    light_ambient: tuple[float, float]
    light_tint: float
    sky_colors: tuple[tuple[float, float, float], ...]
    furniture: tuple[str, ...]
    clutter: tuple[str, ...]
    density: float

    def __post_init__(self) -> None:
        for name in ("wall_textures", "floor_textures", "ceiling_textures", "sky_colors"):
            if not getattr(self, name):
                raise ValueError(f"scene style needs at least one entry in {name}")
        if self.density < 0:
            raise ValueError(f"scene style density must be >= 0, got {self.density}")


INDOOR_STYLE = SceneStyle(
    wall_textures=("drywall", "concrete", "brick_wall", "stucco", "wood_planks"),
    floor_textures=("floor_tiles_bw", "wood", "concrete_tiles", "marble"),
    ceiling_textures=("ceiling_tiles", "ceiling_tile_noborder"),
    light_color=(0.6, 0.8),
    light_ambient=(0.4, 0.5),
    light_tint=0.0,
    sky_colors=((0.25, 0.82, 1.0),),
    furniture=("office_desk", "office_chair", "box"),
    clutter=("box",),
    density=1.0,
)
INDOOR_ADAPT_STYLE = SceneStyle(
    wall_textures=("cinder_blocks", "metal_grill", "rock", "airduct_grate"),
    floor_textures=("metal_grill", "cardboard", "slime", "wood_planks"),
    ceiling_textures=("concrete", "white"),
    light_color=(0.35, 0.95),
    light_ambient=(0.25, 0.6),
    light_tint=0.25,
    sky_colors=((0.25, 0.82, 1.0),),
    furniture=("barrel", "box", "office_chair"),
    clutter=("barrel", "box"),
    density=1.6,
)
OUTDOOR_STYLE = SceneStyle(
    wall_textures=("brick_wall", "stucco", "concrete", "drywall"),
    floor_textures=("concrete_tiles",),
    ceiling_textures=("asphalt",),
    light_color=(0.65, 0.85),
    light_ambient=(0.45, 0.55),
    light_tint=0.0,
    sky_colors=((0.25, 0.82, 1.0), (0.45, 0.7, 0.95), (0.6, 0.75, 0.9)),
    furniture=("tree", "car", "cone"),
    clutter=("cone",),
    density=1.0,
)
OUTDOOR_ADAPT_STYLE = SceneStyle(
    wall_textures=("cinder_blocks", "wood_planks", "marble", "rock"),
    floor_textures=("floor_tiles_bw", "grass", "rock"),
    ceiling_textures=("concrete",),
    light_color=(0.35, 1.0),
    light_ambient=(0.25, 0.65),
    light_tint=0.3,
    sky_colors=((0.9, 0.55, 0.35), (0.35, 0.35, 0.45), (0.75, 0.75, 0.75)),
    furniture=("tree_pine", "barrier", "car", "barrel"),
    clutter=("barrel", "cone"),
    density=1.5,
)


def _lighting(rng: np.random.Generator, style: SceneStyle, height: float) -> Lighting:
    level = rng.uniform(*style.light_color)
    tint = rng.uniform(-style.light_tint, style.light_tint, size=3)
    color = tuple(float(np.clip(level + t, 0.0, 1.0)) for t in tint)
    ambient = tuple(float(rng.uniform(*style.light_ambient)) for _ in range(1)) * 3
    sky = style.sky_colors[int(rng.integers(len(style.sky_colors)))]
    return Lighting(color=color, ambient=ambient, sky=tuple(float(v) for v in sky), height=height)


class _Placer:
    """Rejection sampling of obstacle footprints that keep clear of walls, doorways and each other."""

    def __init__(self, walls: np.ndarray, keep_clear: list[tuple[float, float, float]]):
        self.walls = walls
        self.keep_clear = keep_clear  # (x, y, radius) discs no obstacle may touch
        self.obstacles: list[Obstacle] = []

    def _distance(self, points: np.ndarray, obstacles: list[Obstacle]) -> np.ndarray:
        dist = np.full(len(points), np.inf)
        boxes = [o for o in obstacles if o.shape == "box"]
        circles = [o for o in obstacles if o.shape == "circle"]
        if boxes:
            d = point_box_distance(points, [(o.x, o.y) for o in boxes], [o.half_size for o in boxes], [o.yaw for o in boxes])
            dist = np.minimum(dist, d.min(axis=1))
        if circles:
            d = point_circle_distance(points, [(o.x, o.y) for o in circles], [o.radius for o in circles])
            dist = np.minimum(dist, d.min(axis=1))
        return dist

    def fits(self, obstacle: Obstacle, wall_gap: float, gap: float) -> bool:
        # Sample the footprint outline and centre; distances to walls/others from these points bound
        # the footprint's own clearance well enough for placement.
        if obstacle.shape == "box":
            hx, hy = obstacle.half_size
            u = np.linspace(-1, 1, 7)
            local = np.concatenate([np.stack([u * hx, np.full(7, hy)], 1), np.stack([u * hx, np.full(7, -hy)], 1),
                                    np.stack([np.full(7, hx), u * hy], 1), np.stack([np.full(7, -hx), u * hy], 1)])
        else:
            a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
            local = obstacle.radius * np.stack([np.cos(a), np.sin(a)], 1)
        c, s = math.cos(obstacle.yaw), math.sin(obstacle.yaw)
        pts = local @ np.array([[c, s], [-s, c]]) + np.array([obstacle.x, obstacle.y])
        pts = np.concatenate([pts, [[obstacle.x, obstacle.y]]])
        if len(self.walls) and point_segment_distance(pts, self.walls).min() < wall_gap:
            return False
        for kx, ky, kr in self.keep_clear:
            if np.min(np.hypot(pts[:, 0] - kx, pts[:, 1] - ky)) < kr:
                return False
        if self.obstacles and self._distance(pts, self.obstacles).min() < gap:
            return False
        return True

    def add(self, obstacle: Obstacle, wall_gap: float = 0.05, gap: float = 0.9) -> bool:
        if self.fits(obstacle, wall_gap, gap):
            self.obstacles.append(obstacle)
            return True
        return False


def _make_item(kind: str, rng: np.random.Generator, x: float, y: float, yaw: float) -> Obstacle:
    if kind == "box":
        size = (rng.uniform(0.4, 1.0), rng.uniform(0.4, 1.0), rng.uniform(0.4, 1.1))
        return box_obstacle(x, y, yaw, size, BOX_COLORS[int(rng.integers(len(BOX_COLORS)))])
    if kind == "car":
        size = (rng.uniform(3.8, 4.6), rng.uniform(1.7, 2.0), rng.uniform(1.3, 1.6))
        return box_obstacle(x, y, yaw, size, BOX_COLORS[int(rng.integers(len(BOX_COLORS)))])
    heights = {"office_desk": (0.75, 0.85), "office_chair": (0.9, 1.1), "barrel": (0.8, 1.0), "cone": (0.5, 0.8),
               "barrier": (0.8, 1.0), "tree": (3.0, 4.5), "tree_pine": (3.0, 4.5)}
    if kind not in heights:
        raise KeyError(f"unknown obstacle kind {kind!r}; known: box, car, {', '.join(sorted(heights))}")
    return mesh_obstacle(kind, x, y, yaw, rng.uniform(*heights[kind]))


def _indoor_geometry(rng: np.random.Generator) -> tuple[list[tuple[float, float, float, float]], list[tuple[int, int, str, float, float, float]]]:
    """Room rectangles and doorways of a corridor-with-rooms floor plan (no textures yet)."""
    length = rng.uniform(16.0, 28.0)
    width = rng.uniform(1.8, 2.6)
    rects = [(0.0, 0.0, length, width)]
    doors: list[tuple[int, int, str, float, float, float]] = []
    for side in (-1, 1):
        depth = rng.uniform(4.0, 6.0)
        x = 0.0
        previous = None
        while length - x > 3.0:
            room_w = min(rng.uniform(4.0, 7.0), length - x)
            if length - x - room_w < 3.0:
                room_w = length - x
            if rng.uniform() < 0.85:
                y0, y1 = (width, width + depth) if side > 0 else (-depth, 0.0)
                rects.append((x, y0, x + room_w, y1))
                index = len(rects) - 1
                door_w = rng.uniform(1.1, 1.5)
                cx = rng.uniform(x + 0.4 + door_w / 2, x + room_w - 0.4 - door_w / 2)
                doors.append((0, index, "x", width if side > 0 else 0.0, cx - door_w / 2, cx + door_w / 2))
                if previous is not None and rng.uniform() < 0.4:
                    door_w = rng.uniform(1.1, 1.5)
                    lo, hi = (y0, y1)
                    cy = rng.uniform(lo + 0.6 + door_w / 2, hi - 0.6 - door_w / 2)
                    doors.append((previous, index, "y", x, cy - door_w / 2, cy + door_w / 2))
                previous = index
            else:
                previous = None
            x += room_w
    return rects, doors


def build_indoor(seed: int, style: SceneStyle = INDOOR_STYLE, family: str = "indoor") -> SceneLayout:
    """Corridor with rooms on both sides; furniture in rooms, boxes along the corridor walls."""
    geometry_rng = np.random.default_rng([seed, 0])
    rng = np.random.default_rng([seed, 1 if family == "indoor" else 2])
    rects, doors = _indoor_geometry(geometry_rng)
    rooms = [
        Room(x0, y0, x1, y1, floor_tex=str(rng.choice(style.floor_textures)), wall_tex=str(rng.choice(style.wall_textures)),
             ceil_tex=str(rng.choice(style.ceiling_textures)))
        for x0, y0, x1, y1 in rects
    ]
    doorways = [Doorway(a, b, axis, at, lo, hi) for a, b, axis, at, lo, hi in doors]
    layout = SceneLayout(family=family, seed=seed, rooms=rooms, doorways=doorways, outdoor=False)
    walls = layout.walls()
    keep_clear = []
    for d in doorways:
        mid = (d.lo + d.hi) / 2
        keep_clear.append((mid, d.at, 1.3) if d.axis == "x" else (d.at, mid, 1.3))
    placer = _Placer(walls, keep_clear)
    for index, (x0, y0, x1, y1) in enumerate(rects):
        if index == 0:
            # Corridor: boxes against the walls, leaving a lane of at least 1.2 m.
            count = rng.poisson(1.5 * style.density)
            width = y1 - y0
            for _ in range(count):
                for _attempt in range(20):
                    kind = str(rng.choice(style.clutter))
                    x = rng.uniform(x0 + 0.6, x1 - 0.6)
                    item = _make_item(kind, rng, x, 0.0, rng.uniform(-0.2, 0.2))
                    reach = item.half_size[1] if item.shape == "box" else item.radius
                    if width - 2 * reach - 0.05 < 1.2:
                        continue
                    y = y0 + reach + 0.06 if rng.uniform() < 0.5 else y1 - reach - 0.06
                    item = Obstacle(**{**item.__dict__, "y": y})
                    if placer.add(item, wall_gap=0.03, gap=1.2):
                        break
            continue
        count = rng.poisson(2.5 * style.density)
        for _ in range(count):
            for _attempt in range(20):
                kind = str(rng.choice(style.furniture))
                x = rng.uniform(x0 + 0.5, x1 - 0.5)
                y = rng.uniform(y0 + 0.5, y1 - 0.5)
                item = _make_item(kind, rng, x, y, rng.uniform(-math.pi, math.pi))
                if placer.add(item, wall_gap=0.1, gap=1.0):
                    break
    layout.obstacles = placer.obstacles
    layout.lighting = _lighting(rng, style, height=2.5)
    return layout


def _outdoor_geometry(rng: np.random.Generator) -> dict:
    length = rng.uniform(30.0, 55.0)
    street = rng.uniform(5.0, 8.0)
    walks = (rng.uniform(2.5, 4.0), rng.uniform(2.5, 4.0))
    blocks = []
    for side in (0, 1):
        cuts = [0.0]
        while True:
            nxt = cuts[-1] + rng.uniform(7.0, 14.0)
            if length - nxt < 4.0:
                break
            cuts.append(nxt)
        cuts.append(length)
        blocks.append(cuts)
    return {"length": length, "street": street, "walks": walks, "blocks": blocks,
            "heights": [[rng.uniform(6.0, 12.0) for _ in range(len(b) - 1)] for b in blocks]}


def build_outdoor(seed: int, style: SceneStyle = OUTDOOR_STYLE, family: str = "outdoor") -> SceneLayout:
    """A street between sidewalks; building fronts per block, kerbside trees, parked cars and cones."""
    geometry_rng = np.random.default_rng([seed, 0])
    rng = np.random.default_rng([seed, 1 if family == "outdoor" else 2])
    g = _outdoor_geometry(geometry_rng)
    length, street, (walk_r, walk_l) = g["length"], g["street"], g["walks"]
    street_floor = "asphalt" if family == "outdoor" else str(rng.choice(("concrete", "concrete_tiles")))
    rooms = [Room(0.0, 0.0, length, street, floor_tex=street_floor, wall_tex=str(rng.choice(style.wall_textures)),
                  wall_height=8.0, ceiling=False)]
    doorways = []
    spans = {0: (-walk_r, 0.0), 1: (street, street + walk_l)}
    for side, cuts in enumerate(g["blocks"]):
        y0, y1 = spans[side]
        floor = str(rng.choice(style.floor_textures))
        previous = None
        for k in range(len(cuts) - 1):
            rooms.append(Room(cuts[k], y0, cuts[k + 1], y1, floor_tex=floor, wall_tex=str(rng.choice(style.wall_textures)),
                              wall_height=g["heights"][side][k], ceiling=False))
            index = len(rooms) - 1
            doorways.append(Doorway(0, index, "x", 0.0 if side == 0 else street, cuts[k], cuts[k + 1]))
            if previous is not None:
                doorways.append(Doorway(previous, index, "y", cuts[k], y0, y1))
            previous = index
    layout = SceneLayout(family=family, seed=seed, rooms=rooms, doorways=doorways, outdoor=True)
    placer = _Placer(layout.walls(), [])
    # Kerbside: trees (and barriers in the adaptation style) spaced along both sidewalks.
    kerb_kinds = [k for k in style.furniture if k not in ("car", "cone", "barrel")]
    for side, y in ((0, -0.7), (1, street + 0.7)):
        x = rng.uniform(2.0, 6.0)
        while x < length - 2.0:
            if rng.uniform() < 0.7:
                kind = str(rng.choice(kerb_kinds))
                yaw = rng.uniform(-math.pi, math.pi) if kind.startswith("tree") else 0.0
                placer.add(_make_item(kind, rng, x, y, yaw), gap=0.8)
            x += rng.uniform(5.0, 10.0) / style.density
    # Parked cars along both kerbs, leaving at least one lane.
    for side in (0, 1):
        x = rng.uniform(1.0, 8.0)
        while x < length - 5.0:
            if rng.uniform() < 0.45 * style.density:
                car = _make_item("car", rng, x + 2.2, 0.0, rng.uniform(-0.08, 0.08))
                y = car.half_size[1] + 0.25 if side == 0 else street - car.half_size[1] - 0.25
                placer.add(Obstacle(**{**car.__dict__, "y": y}), wall_gap=0.1, gap=1.0)
            x += rng.uniform(5.0, 12.0)
    # Cones and other clutter scattered on the street and the sidewalks.
    for _ in range(rng.poisson(4 * style.density)):
        for _attempt in range(20):
            kind = str(rng.choice(style.clutter + ("cone",)))
            x = rng.uniform(1.0, length - 1.0)
            y = rng.uniform(-walk_r + 0.4, street + walk_l - 0.4)
            if placer.add(_make_item(kind, rng, x, y, rng.uniform(-math.pi, math.pi)), wall_gap=0.3, gap=1.2):
                break
    layout.obstacles = placer.obstacles
    layout.lighting = _lighting(rng, style, height=30.0)
    return layout


@SCENE_FAMILIES.register("indoor")
def indoor(seed: int) -> SceneLayout:
    return build_indoor(seed, INDOOR_STYLE, "indoor")


@SCENE_FAMILIES.register("indoor_adapt")
def indoor_adapt(seed: int) -> SceneLayout:
    return build_indoor(seed, INDOOR_ADAPT_STYLE, "indoor_adapt")


@SCENE_FAMILIES.register("outdoor")
def outdoor(seed: int) -> SceneLayout:
    return build_outdoor(seed, OUTDOOR_STYLE, "outdoor")


@SCENE_FAMILIES.register("outdoor_adapt")
def outdoor_adapt(seed: int) -> SceneLayout:
    return build_outdoor(seed, OUTDOOR_ADAPT_STYLE, "outdoor_adapt")


def build_scene(family: str, seed: int) -> SceneLayout:
    """The layout of scene `seed` of `family` (see `SCENE_FAMILIES.names()`)."""
    if seed < 0:
        raise ValueError(f"scene seed must be >= 0, got {seed}")
    return SCENE_FAMILIES.build(family, int(seed))
