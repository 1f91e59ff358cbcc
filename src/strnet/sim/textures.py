"""Fast texture loading for MiniWorld: the same texels, converted with NumPy.

MiniWorld (2.1) loads each texture file once per process with `miniworld.opengl.Texture.load`, which
asks pyglet (1.5) for the image's pixels as RGBA. Our textures are RGB files, and pyglet converts
RGB to RGBA with a regular-expression substitution over every pixel in pure Python: ~2 s for one
texture, 10-30 s for the first scene of a process. Every simulator process pays it again (the batched
benchmark runner starts one per live episode), so it dominated the start-up of benchmark episodes.

`install()` replaces that loader with `load_texture`, which makes the same OpenGL calls with the same
bytes: `rgba_bytes` computes exactly what pyglet's conversion returns (tests/test_sim_textures.py
compares them), including its two quirks: a channel the source lacks is filled with the source's
first channel (so RGB -> RGBA repeats R as alpha; MiniWorld uploads into an RGB texture, so alpha is
dropped anyway), and rows are reversed when the source stores them top to bottom.
"""

from __future__ import annotations

import numpy as np

_INSTALLED = False


def rgba_bytes(image) -> bytes:
    """The bytes of `image.get_data("RGBA", image.width * 4)` (a pyglet ImageData), via NumPy."""
    fmt, pitch = image.format, image.pitch
    width, height = image.width, image.height
    raw = image.get_data(fmt, pitch)  # the stored bytes: no conversion
    channels = len(fmt)
    rows = np.frombuffer(bytes(raw), dtype=np.uint8).reshape(height, abs(pitch))
    pixels = rows[:, : width * channels].reshape(height, width, channels)
    order = [fmt.index(c) if c in fmt else 0 for c in "RGBA"]
    out = pixels[:, :, order]
    if pitch < 0:  # stored top to bottom; the requested positive pitch is bottom to top
        out = out[::-1]
    return np.ascontiguousarray(out).tobytes()


def load_texture(path: str):
    """What `miniworld.opengl.Texture.load(path)` does, with the RGBA bytes from `rgba_bytes`."""
    import pyglet
    from pyglet import gl

    image = pyglet.image.load(path)
    texture = image.get_texture()
    gl.glEnable(texture.target)
    gl.glBindTexture(texture.target, texture.id)
    data = rgba_bytes(image.get_image_data())
    gl.glTexImage2D(gl.GL_TEXTURE_2D, 0, gl.GL_RGB, image.width, image.height, 0, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE,
                    data)
    gl.glHint(gl.GL_GENERATE_MIPMAP_HINT, gl.GL_NICEST)
    gl.glGenerateMipmap(gl.GL_TEXTURE_2D)
    gl.glTexParameteri(gl.GL_TEXTURE_2D, gl.GL_TEXTURE_MAG_FILTER, gl.GL_LINEAR)
    gl.glTexParameteri(gl.GL_TEXTURE_2D, gl.GL_TEXTURE_MIN_FILTER, gl.GL_LINEAR_MIPMAP_LINEAR)
    gl.glBindTexture(gl.GL_TEXTURE_2D, 0)
    return texture


def install() -> None:
    """Make MiniWorld load its textures with `load_texture` (once per process)."""
    global _INSTALLED
    if _INSTALLED:
        return
    from miniworld.opengl import Texture

    Texture.load = classmethod(lambda cls, path: load_texture(path))
    _INSTALLED = True
