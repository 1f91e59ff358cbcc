"""Scene families: registry, seeded determinism, assets that exist, footprints that match the meshes,
planning on free space, seed ranges."""

from pathlib import Path

import numpy as np
import pytest

from strnet.sim.collision import CollisionWorld
from strnet.sim.layout import MESH_FOOTPRINTS
from strnet.sim.planner import OccupancyGrid
from strnet.sim.expert import expert_drive
from strnet.sim.robot import SIMULATED_ROBOT
from strnet.sim.routes import drive_nodes, sample_route, topomap_nodes
from strnet.sim.scenes import INDOOR_ADAPT_STYLE, INDOOR_STYLE, OUTDOOR_ADAPT_STYLE, OUTDOOR_STYLE, SCENE_FAMILIES, build_scene
from strnet.sim.seeds import DATA_SEEDS, EVAL_SEEDS, check_data_seed, eval_scene_seed

FAMILIES = ["indoor", "outdoor", "indoor_adapt", "outdoor_adapt"]


def _miniworld_dir() -> Path:
    import importlib.util

    return Path(importlib.util.find_spec("miniworld").origin).parent


def test_families_registered():
    assert set(FAMILIES) <= set(SCENE_FAMILIES.names())
    with pytest.raises(KeyError, match="unknown scene family"):
        build_scene("moon", 0)


@pytest.mark.parametrize("family", FAMILIES)
def test_same_seed_same_layout(family):
    a, b, c = build_scene(family, 11), build_scene(family, 11), build_scene(family, 12)
    assert a.rooms == b.rooms and a.obstacles == b.obstacles and a.lighting == b.lighting
    assert a.rooms != c.rooms
    assert len(a.obstacles) > 0 and len(a.walls()) > 0


def test_adaptation_keeps_geometry_changes_appearance():
    base, adapt = build_scene("indoor", 5), build_scene("indoor_adapt", 5)
    assert [(r.x0, r.y0, r.x1, r.y1) for r in base.rooms] == [(r.x0, r.y0, r.x1, r.y1) for r in adapt.rooms]
    assert {r.wall_tex for r in base.rooms}.isdisjoint({r.wall_tex for r in adapt.rooms})
    assert {o.visual for o in base.obstacles} != {o.visual for o in adapt.obstacles}


@pytest.mark.parametrize("style", [INDOOR_STYLE, INDOOR_ADAPT_STYLE, OUTDOOR_STYLE, OUTDOOR_ADAPT_STYLE])
def test_style_textures_exist(style):
    textures = _miniworld_dir() / "textures"
    for name in style.wall_textures + style.floor_textures + style.ceiling_textures + ("asphalt", "concrete"):
        assert (textures / f"{name}_1.png").exists(), name


@pytest.mark.parametrize("mesh", sorted(MESH_FOOTPRINTS))
def test_mesh_footprints_match_meshes(mesh):
    from strnet.sim.render import get_renderer

    get_renderer()  # loading a mesh needs the (headless) GL context
    from miniworld.objmesh import ObjMesh

    m = ObjMesh.get(mesh)
    height = m.max_coords[1]
    expected = (m.min_coords[0] / height, m.max_coords[0] / height, -m.max_coords[2] / height, -m.min_coords[2] / height)
    np.testing.assert_allclose(MESH_FOOTPRINTS[mesh], expected, atol=2e-3)


@pytest.mark.parametrize("family,lengths", [("indoor", (3.0, 10.0)), ("outdoor", (18.0, 40.0))])
def test_routes_keep_clear_of_obstacles(family, lengths):
    layout = build_scene(family, 21)
    world = CollisionWorld.from_layout(layout)
    grid = OccupancyGrid(layout, world, robot_radius=0.2)
    route = sample_route(grid, np.random.default_rng(0), *lengths)
    assert route is not None and lengths[0] <= route.length <= lengths[1]
    dense = np.concatenate([np.linspace(a, b, 20) for a, b in zip(route.path[:-1], route.path[1:])])
    assert world.clearance(dense[1:-1]).min() >= 0.2  # never through a wall or footprint
    nodes = topomap_nodes(route.path, 1.0, goal_yaw=float(route.goal[2]))
    np.testing.assert_allclose(nodes[-1], route.goal)
    assert len(nodes) >= int(route.length)


def test_drive_nodes_are_poses_of_the_experts_drive():
    layout = build_scene("indoor", 21)
    grid = OccupancyGrid(layout, CollisionWorld.from_layout(layout), robot_radius=0.2)
    route = sample_route(grid, np.random.default_rng(0), 3.0, 10.0)
    robot = SIMULATED_ROBOT
    poses = expert_drive(route.field, robot, route.start, route.goal, max_steps=400)
    np.testing.assert_allclose(poses[0], route.start)
    assert np.linalg.norm(poses[-1, :2] - route.goal[:2]) < 0.3  # the drive reaches the goal
    steps = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
    assert steps.max() <= robot.max_v / robot.frame_rate + 1e-9
    nodes = drive_nodes(poses, 0.4, route.goal)
    np.testing.assert_allclose(nodes[-1], route.goal)
    inner = nodes[:-1]
    assert all(np.any(np.all(np.isclose(poses, node), axis=1)) for node in inner)  # each one a pose of the drive
    driven = np.concatenate([[0.0], np.cumsum(steps)])
    at = [int(np.flatnonzero(np.all(np.isclose(poses, node), axis=1))[0]) for node in inner]
    gaps = np.diff(driven[at])
    assert gaps.min() >= 0.4 - robot.max_v / robot.frame_rate and gaps.max() < 0.4 + robot.max_v / robot.frame_rate
    assert np.linalg.norm(inner[-1, :2] - route.goal[:2]) >= 0.2  # none within half a spacing of the goal
    assert abs(len(nodes) - driven[-1] / 0.4) <= 2
    with pytest.raises(ValueError, match="node spacing must be positive"):
        drive_nodes(poses, 0.0, route.goal)


def test_seed_ranges_disjoint():
    assert DATA_SEEDS.stop <= EVAL_SEEDS.start
    seeds = {eval_scene_seed(b, e, i, a) for b in (0, 1) for e in ("indoor", "outdoor") for i in range(50) for a in range(10)}
    assert len(seeds) == 2 * 2 * 50 * 10 and all(s in EVAL_SEEDS for s in seeds)
    with pytest.raises(ValueError, match="reserved for evaluation"):
        check_data_seed(EVAL_SEEDS.start)
