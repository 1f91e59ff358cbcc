"""strnet.sim.textures gives MiniWorld the texels pyglet's own (slow) RGBA conversion gives."""

from pathlib import Path

import numpy as np
import pytest

pyglet = pytest.importorskip("pyglet")
pyglet.options["headless"] = True
pytest.importorskip("miniworld")

from pyglet.image import ImageData  # noqa: E402

from strnet.sim.textures import rgba_bytes  # noqa: E402


@pytest.mark.parametrize("fmt", ["RGB", "RGBA", "BGRA", "L", "LA"])
@pytest.mark.parametrize("top_to_bottom", [False, True])
def test_rgba_bytes_equal_pyglet_conversion_for_every_layout(fmt, top_to_bottom):
    width, height = 7, 5
    data = np.random.default_rng(0).integers(0, 256, width * height * len(fmt), dtype=np.uint8).tobytes()
    pitch = -width * len(fmt) if top_to_bottom else width * len(fmt)
    ours = rgba_bytes(ImageData(width, height, fmt, data, pitch))
    assert ours == ImageData(width, height, fmt, data, pitch).get_data("RGBA", width * 4)


def test_rgba_bytes_equal_pyglet_conversion_for_miniworld_files():
    import miniworld

    folder = Path(miniworld.__file__).parent / "textures"
    for name in ("airduct_grate_1.png", "water_3.png"):  # an RGBA and an RGB file, both stored top to bottom
        image = pyglet.image.load(str(folder / name)).get_image_data()
        assert rgba_bytes(image) == image.get_data("RGBA", image.width * 4), name
