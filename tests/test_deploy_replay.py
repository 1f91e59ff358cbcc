"""`strnet navigate --replay` end to end: a recorded route, its topomap, overlays, GIF and JSON lines."""

from __future__ import annotations

import json

import numpy as np

from strnet.cli import main
from strnet.deploy.topomap import Topomap
from test_deploy_support import frames, one_thread, save_checkpoint, tiny_policy  # noqa: F401 (autouse fixture)


def test_navigate_replay_writes_overlays(tmp_path):
    from PIL import Image

    from strnet.data.trajectory import encode_jpeg, write_trajectory

    # A recorded run: a smooth colour ramp so consecutive frames look alike, like a real route.
    route = [np.clip(f // 4 + i * 25, 0, 255).astype(np.uint8) for i, f in enumerate(frames(8, seed=6))]
    run = write_trajectory(tmp_path, "run", [encode_jpeg(f) for f in route], np.stack([np.arange(8) * 0.2, np.zeros(8)], 1), np.zeros(8))
    assert main(["topomap", "create", str(tmp_path / "map"), "--trajectory", str(run), "--every-n", "2"]) == 0
    checkpoint = save_checkpoint(tiny_policy("strnet"), tmp_path / "ckpt")
    out = tmp_path / "out"
    assert main(["navigate", "--checkpoint", str(checkpoint), "--replay", str(run), "--topomap", str(tmp_path / "map"),
                 "--out", str(out), "--radius", "1", "--num-samples", "4"]) == 0
    lines = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]
    assert len(lines) == 8 and [d["ready"] for d in lines[:3]] == [False, False, True]
    ready = [d for d in lines if d["ready"]]
    assert all(0 <= d["closest_node"] < len(Topomap.load(tmp_path / "map")) for d in ready)
    assert all(np.asarray(d["trajectories"]).shape == (4, 8, 2) for d in ready)
    pngs = sorted((out / "overlays").glob("*.png"))
    assert len(pngs) == 8
    overlay = np.asarray(Image.open(pngs[-1]))
    assert overlay.shape[0] >= 320 and overlay.std() > 10
    gif = Image.open(out / "replay.gif")
    assert gif.n_frames == 8
