"""MiniWorld rendering of a `SceneLayout` from the robot's camera (headless EGL).

MiniWorld shares one OpenGL display list between all environments of a process, so this module keeps
exactly one MiniWorld environment per process (`get_renderer`) and swaps scenes into it. Only drawing
goes through MiniWorld: motion and collision are `strnet.sim.robot` / `strnet.sim.collision`.
miniworld and pyglet are imported inside the functions that need them (`import strnet` stays light).
"""

from __future__ import annotations

import contextlib
import io
import math
import os

import numpy as np

from strnet.sim.layout import SceneLayout

_RENDERER = None


def _headless_miniworld():
    import pyglet

    if not os.environ.get("DISPLAY") or os.environ.get("STRNET_HEADLESS", "1") == "1":
        pyglet.options["headless"] = True
    try:
        import miniworld.entity as entity
        import miniworld.miniworld as miniworld
    except Exception as error:  # noqa: BLE001 - re-raised with the fix
        raise RuntimeError(
            "cannot start MiniWorld headless rendering; install `pip install strnet[sim]` and the Debian "
            "packages libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libglu1-mesa "
            f"(scripts/setup.sh does both): {error}"
        ) from error
    from strnet.sim.textures import install

    install()  # MiniWorld's texture loader converts pixels in pure Python (strnet.sim.textures)
    return miniworld, entity


@contextlib.contextmanager
def _quiet_multisample_fallback():
    """MiniWorld asks the driver for 8x/16x multisampled frame buffers and prints "Falling back to
    num_samples=N" each time the driver offers fewer (Mesa's software renderer: 4). The fallback is
    harmless, so those lines are kept out of the console; anything else printed goes through."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):
            yield
    finally:
        for line in captured.getvalue().splitlines():
            if not line.startswith("Falling back to num_samples="):
                print(line)


def _world_xz(x: float, y: float) -> tuple[float, float]:
    """Our (x, y) with y to the left -> MiniWorld (x, z) with z = -y."""
    return x, -y


class MiniWorldRenderer:
    """Draws a layout from a camera pose; one instance per process (use `get_renderer`)."""

    def __init__(self) -> None:
        miniworld, entity = _headless_miniworld()
        self._mw = miniworld
        self._entity = entity
        self._layout: SceneLayout | None = None
        renderer = self

        class _LayoutEnv(miniworld.MiniWorldEnv):
            def _gen_world(self):  # noqa: N802 - MiniWorld's hook name
                renderer._build_world(self)

        self._buffers: dict[tuple[int, int], object] = {}
        with _quiet_multisample_fallback():
            self.env = _LayoutEnv(obs_width=32, obs_height=32, window_width=32, window_height=32, max_episode_steps=10**9)
        self.camera_height = 0.5
        self.fov_deg = 75.0

    # MiniWorld calls this from reset(); an empty room stands in before the first scene is loaded.
    def _build_world(self, env) -> None:
        layout = self._layout
        if layout is None:
            env.add_rect_room(min_x=0, max_x=1, min_z=0, max_z=1)
            env.place_agent(pos=np.array([0.5, 0.0, 0.5]), dir=0.0)
            return
        rooms = []
        for room in layout.rooms:
            x0, z1 = _world_xz(room.x0, room.y0)
            x1, z0 = _world_xz(room.x1, room.y1)
            rooms.append(env.add_rect_room(min_x=x0, max_x=x1, min_z=z0, max_z=z1, floor_tex=room.floor_tex,
                                           wall_tex=room.wall_tex, ceil_tex=room.ceil_tex,
                                           wall_height=room.wall_height, no_ceiling=not room.ceiling))
        for door in layout.doorways:
            a, b = rooms[door.room_a], rooms[door.room_b]
            if door.axis == "x":
                env.connect_rooms(a, b, min_x=door.lo, max_x=door.hi)
            else:
                env.connect_rooms(a, b, min_z=-door.hi, max_z=-door.lo)
        for ob in layout.obstacles:
            if ob.visual == "box":
                size = (2 * ob.half_size[0], ob.height, 2 * ob.half_size[1])
                ent = self._entity.Box(color=ob.color, size=size)
                pos = (ob.x, ob.y)
            else:
                ent = self._entity.MeshEnt(mesh_name=ob.visual, height=ob.height, static=True)
                c, s = math.cos(ob.yaw), math.sin(ob.yaw)
                ox, oy = ob.mesh_offset
                pos = (ob.x + c * ox - s * oy, ob.y + s * ox + c * oy)
            mx, mz = _world_xz(*pos)
            env.place_entity(ent, pos=np.array([mx, 0.0, mz]), dir=ob.yaw)
        cx = (layout.bounds[0] + layout.bounds[2]) / 2
        cy = (layout.bounds[1] + layout.bounds[3]) / 2
        env.place_agent(pos=np.array([cx, 0.0, -cy]), dir=0.0)

    def load(self, layout: SceneLayout) -> None:
        """Make `layout` the scene drawn by `render` (rebuilds MiniWorld's world and display list)."""
        self._layout = layout
        env = self.env
        env.reset(seed=int(layout.seed) % (2**31))
        light = layout.lighting
        cx = (layout.bounds[0] + layout.bounds[2]) / 2
        cy = (layout.bounds[1] + layout.bounds[3]) / 2
        env.sky_color = list(light.sky)
        env.light_pos = [cx, light.height, -cy]
        env.light_color = list(light.color)
        env.light_ambient = list(light.ambient)
        env._render_static()

    def _buffer(self, width: int, height: int):
        key = (int(width), int(height))
        if key not in self._buffers:
            from miniworld.opengl import FrameBuffer

            with _quiet_multisample_fallback():
                self._buffers[key] = FrameBuffer(key[0], key[1], 8)
        return self._buffers[key]

    def render(self, pose: np.ndarray, width: int = 96, height: int = 96) -> np.ndarray:
        """RGB image (height, width, 3) uint8 seen from `pose` = (x, y, yaw)."""
        if self._layout is None:
            raise RuntimeError("MiniWorldRenderer.render called before load(layout)")
        agent = self.env.agent
        mx, mz = _world_xz(float(pose[0]), float(pose[1]))
        agent.pos = np.array([mx, 0.0, mz])
        agent.dir = float(pose[2])
        agent.cam_height = self.camera_height
        agent.cam_fwd_disp = 0.0
        agent.cam_pitch = 0.0
        agent.cam_fov_y = self.fov_deg
        return np.ascontiguousarray(self.env.render_obs(self._buffer(width, height)))


def get_renderer() -> MiniWorldRenderer:
    """The process-wide renderer (created on first use; MiniWorld allows one environment per process)."""
    global _RENDERER
    if _RENDERER is None:
        _RENDERER = MiniWorldRenderer()
    return _RENDERER
