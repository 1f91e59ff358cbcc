"""`strnet navigate --replay` end to end: a recorded route or ROS bag, its topomap, overlays, MP4 / GIF and JSON lines."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from strnet.cli import main
from strnet.deploy.topomap import Topomap
from helpers.deploy import frames, save_checkpoint, tiny_policy

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: torch on one thread in this module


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
                 "--out", str(out), "--radius", "1", "--num-samples", "4", "--video", "both"]) == 0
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
    if importlib.util.find_spec("av") is not None:
        video = decode_mp4(out / "replay.mp4")
        assert video.shape == (8, *overlay.shape)  # 336 x 768 overlays are even already: no padding
        assert np.abs(video[-1].astype(float) - overlay).mean() < 8  # the last overlay, up to H.264 loss


def decode_mp4(path):
    """All frames of an MP4 as (T, H, W, 3) uint8 RGB, decoded with PyAV; checks H.264 in yuv420p."""
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        assert (stream.codec_context.name, stream.codec_context.pix_fmt) == ("h264", "yuv420p")
        return np.stack([frame.to_ndarray(format="rgb24") for frame in container.decode(stream)])


def test_write_mp4_pads_odd_sizes_and_decodes_back(tmp_path):
    pytest.importorskip("av")
    from strnet.deploy.replay import write_mp4

    # Smooth ramps moving frame to frame (H.264 keeps them; random noise would not survive 4:2:0).
    rows, cols = np.mgrid[0:21, 0:33]
    images = [np.stack([rows * 10 + 4 * k, cols * 6, np.full_like(rows, 200 - 30 * k)], -1).astype(np.uint8) for k in range(5)]
    path = write_mp4(images, tmp_path / "odd.mp4", fps=4.0)
    video = decode_mp4(path)
    assert video.shape == (5, 22, 34, 3)  # odd 21 x 33 padded to even by repeating the last row / column
    assert video.std() > 30  # not blank
    for image, decoded in zip(images, video):
        assert np.abs(decoded[:21, :33].astype(float) - image).mean() < 6
        assert np.abs(decoded[21, :33].astype(float) - image[20]).mean() < 10
    assert list(tmp_path.iterdir()) == [path]  # the temporary file is gone
    with pytest.raises(ValueError, match="frame 1 is uint8 \\(20, 33, 3\\)"):
        write_mp4([images[0], images[1][:20]], tmp_path / "bad.mp4", fps=4.0)
    assert not (tmp_path / "bad.mp4").exists() and not (tmp_path / ".bad.mp4.tmp").exists()


def test_video_choice_and_missing_pyav(tmp_path, monkeypatch, capsys):
    from strnet.deploy import replay

    assert replay.video_outputs("both") == ("mp4", "gif") and replay.video_outputs("none") == ()
    with pytest.raises(ValueError, match="expected one of mp4, gif, both, none"):
        replay.video_outputs("avi")
    real_find_spec = importlib.util.find_spec
    assert replay.video_outputs(None) == (("mp4",) if real_find_spec("av") else ("gif",))
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *rest: None if name == "av" else real_find_spec(name, *rest))
    assert replay.video_outputs(None) == ("gif",)  # the default falls back to GIF without PyAV ...
    with pytest.raises(RuntimeError, match=r"pip install 'strnet\[deploy\]'"):
        replay.video_outputs("both")  # ... an explicit request does not
    # The CLI fails before it loads the checkpoint (there is none here).
    assert main(["navigate", "--checkpoint", str(tmp_path / "none.pth"), "--replay", str(tmp_path), "--out", str(tmp_path / "out"),
                 "--video", "mp4"]) == 2
    assert "MP4 output needs PyAV" in capsys.readouterr().err


@pytest.mark.parametrize(
    "fmt,image_topic,odom_topic",
    [
        ("ros1", "/image_raw/compressed", "/odom"),  # preset topics: found without flags
        ("mcap", "/cam/compressed", "/wheel_odom"),  # topics of no preset: --image-topic / --odom-topic
    ],
)
def test_topomap_and_replay_from_a_bag(tmp_path, capsys, fmt, image_topic, odom_topic):
    pytest.importorskip("rosbags")
    import yaml
    from PIL import Image

    from helpers.rosbag import HEADING, message_of_frame, recording, write_bag

    # 2 s of driving straight at 0.5 m/s, odometry and images at 20 Hz (messages k = 0..39). Sampled
    # at 4 Hz the route is messages 5, 10, ..., 35: 7 frames 0.125 m apart.
    bag = tmp_path / ("run.bag" if fmt == "ros1" else "run")
    rec = write_bag(bag, fmt, image_topic, odom_topic, n=40)
    assert len(rec) == 40
    topics = [] if fmt == "ros1" else ["--image-topic", image_topic, "--odom-topic", odom_topic]
    assert main(["topomap", "create", str(tmp_path / "map"), "--bag", str(bag), "--every-m", "0.25", *topics]) == 0
    meta = yaml.safe_load((tmp_path / "map" / "topomap.yaml").read_text())
    assert meta["nodes"] == 4 and meta["spacing"] == {"every_m": 0.25, "frames": [0, 2, 4, 6]}
    messages = [5, 15, 25, 35]  # frames 0, 2, 4, 6
    np.testing.assert_allclose(np.asarray(meta["poses"])[:, :2], [rec[k][1] for k in messages], atol=1e-6)
    np.testing.assert_allclose(np.asarray(meta["poses"])[:, 2], HEADING, atol=1e-6)
    assert meta["timestamps"] == [0.0, 0.5, 1.0, 1.5] and meta["image_size"] == [32, 24]
    for node, k in enumerate(messages):
        # Each node shows the image recorded with its odometry (written 1 ms after it, so k - 1 or k).
        assert message_of_frame(np.asarray(Image.open(tmp_path / "map" / f"{node}.png")), recording(40)) in (k - 1, k)

    checkpoint = save_checkpoint(tiny_policy("strnet"), tmp_path / "ckpt")
    navigate = ["navigate", "--checkpoint", str(checkpoint), "--replay", str(bag), "--topomap", str(tmp_path / "map"),
                "--radius", "1", "--num-samples", "2", *topics]
    out = tmp_path / "out"
    video = ["--video", "mp4"] if importlib.util.find_spec("av") else ["--video", "gif"]
    assert main([*navigate, "--out", str(out), *video]) == 0
    lines = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]
    assert len(lines) == 7 and [d["step"] for d in lines] == list(range(7))  # the robot's default 4 Hz
    assert all(d["ready"] and 0 <= d["closest_node"] < 4 for d in lines[2:])
    assert len(list((out / "overlays").glob("*.png"))) == 7
    if video[1] == "mp4":
        assert decode_mp4(out / "replay.mp4").shape[0] == 7
    # The control rate decides the sampling: at 2 Hz, messages 10, 20, 30.
    (tmp_path / "robot.yaml").write_text("frame_rate: 2\n")
    capsys.readouterr()
    assert main([*navigate, "--out", str(tmp_path / "out2"), "--robot-config", str(tmp_path / "robot.yaml"), "--video", "none"]) == 0
    assert len((tmp_path / "out2" / "decisions.jsonl").read_text().splitlines()) == 3
    assert not list((tmp_path / "out2").glob("replay.*"))
    assert json.loads(capsys.readouterr().out)["videos"] == {}

    # A missing topic is a clear CLI error that lists the bag's topics, not a traceback.
    assert main(["topomap", "create", str(tmp_path / "bad"), "--bag", str(bag), "--image-topic", "/nope"]) == 2
    err = capsys.readouterr().err
    assert "no image topic among ['/nope']" in err and image_topic in err and "Traceback" not in err


def test_topomap_and_replay_from_a_bag_without_odometry(tmp_path):
    pytest.importorskip("rosbags")
    import yaml

    from helpers.rosbag import write_bag

    # Images alone at 20 Hz (messages k = 0..39): sampled at the robot's 4 Hz from their timestamps,
    # messages 5, 10, ..., 35, as with odometry; the topomap has no poses.
    bag = tmp_path / "cam.bag"
    write_bag(bag, "ros1", "/image_raw/compressed", None, n=40)
    assert main(["topomap", "create", str(tmp_path / "map"), "--bag", str(bag), "--preset", "scand", "--every-s", "0.5"]) == 0
    meta = yaml.safe_load((tmp_path / "map" / "topomap.yaml").read_text())
    assert meta["poses"] is None and meta["provenance"]["odom_topic"] is None
    assert meta["timestamps"] == [0.0, 0.5, 1.0, 1.5]
    checkpoint = save_checkpoint(tiny_policy("strnet"), tmp_path / "ckpt")
    out = tmp_path / "out"
    assert main(["navigate", "--checkpoint", str(checkpoint), "--replay", str(bag), "--topomap", str(tmp_path / "map"),
                 "--preset", "scand", "--radius", "1", "--num-samples", "2", "--out", str(out), "--video", "none"]) == 0
    lines = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]
    assert [d["step"] for d in lines] == list(range(7)) and all(0 <= d["closest_node"] < 4 for d in lines[2:])
