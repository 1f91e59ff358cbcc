"""The policy server over real HTTP: NavDP semantics end to end, malformed and hostile requests, limits."""

from __future__ import annotations

import base64
import io
import json
import socket
import threading
import time
import urllib.error
import urllib.request
import uuid

import numpy as np
import pytest

from strnet.deploy.backend import TorchBackend
from strnet.deploy.navdp import NAVDP_ROBOT, spline_trajectory
from strnet.deploy.navigator import Navigator
from strnet.deploy.navdp_server import SWITCH_INTERVAL, PolicyServer, ServeOptions, ServerLimits, json_depth, navdp_config, parse_multipart
from strnet.deploy.topomap import Topomap
from helpers.deploy import frames, tiny_policy

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: torch on one thread in this module


def _encode(image: np.ndarray, fmt: str = "JPEG") -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format=fmt)
    return buffer.getvalue()


def _navdp_encode(rgb: np.ndarray, fmt: str = "JPEG") -> bytes:
    """What NavDP's client sends for an RGB array: cv2.imencode reads the array as BGR, so the file
    holds red and blue swapped. Encoding the channel-reversed array with PIL writes the same colours."""
    return _encode(np.ascontiguousarray(rgb[..., ::-1]), fmt)


def _multipart(fields: dict[str, bytes]) -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    body = b""
    for name, data in fields.items():
        body += (f"--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"{name}.jpg\"\r\n"
                 f"Content-Type: application/octet-stream\r\n\r\n").encode() + data + b"\r\n"
    return body + f"--{boundary}--\r\n".encode(), f"multipart/form-data; boundary={boundary}"


def _start(policy_server: PolicyServer):
    httpd = policy_server.make_http_server("127.0.0.1", 0)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd, f"http://127.0.0.1:{httpd.server_address[1]}"


@pytest.fixture(scope="module")
def server():
    backend = TorchBackend(tiny_policy("strnet"))
    topomaps = {"route": Topomap.from_frames(frames(4, seed=9))}
    policy_server = PolicyServer(backend, navdp_config(num_samples=4), topomaps=topomaps,
                                 limits=ServerLimits(max_bytes=200_000, max_image_pixels=200_000, read_timeout=2.0))
    httpd, url = _start(policy_server)
    yield policy_server, url
    httpd.shutdown()
    httpd.server_close()


def _post(url: str, body: bytes, content_type: str) -> tuple[int, dict]:
    request = urllib.request.Request(url, data=body, headers={"Content-Type": content_type}, method="POST")
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as error:
        return error.code, json.loads(error.read())


def _post_json(url: str, payload) -> tuple[int, dict]:
    return _post(url, json.dumps(payload).encode(), "application/json")


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=10) as response:
        return json.loads(response.read())


def test_spline_hand_worked():
    # A straight line at unit spacing stays a straight line sampled every 0.1 index.
    line = np.stack([np.arange(1, 9, dtype=float), np.zeros(8)], axis=1)
    spline = spline_trajectory(line)
    assert spline.shape == (81, 2)
    np.testing.assert_allclose(spline[:, 0], np.arange(81) * 0.1, atol=1e-12)
    np.testing.assert_allclose(spline[::10], np.concatenate([[[0, 0]], line]), atol=1e-12)  # knots are hit
    # One waypoint: Hermite on [0, 1] with both tangents equal to the secant is the straight segment.
    np.testing.assert_allclose(spline_trajectory(np.array([[2.0, 1.0]]))[5], [1.0, 0.5], atol=1e-12)
    # Mid-segment of 0 -> (1, 0) -> (1, 1): h00 = h01 = 1/2, h10 = 1/8, h11 = -1/8, tangents (1, 0) and (0.5, 0.5).
    np.testing.assert_allclose(spline_trajectory(np.array([[1.0, 0.0], [1.0, 1.0]]))[5], [0.5 + 1 / 8 - 0.5 / 8, -0.5 / 8], atol=1e-12)


def test_parsers_bound_their_input():
    assert json_depth(b'{"a": [[1, 2], {"b": "[[[["}]}') == 3  # brackets inside strings do not count
    assert json_depth(b"[" * 100_000) == 100_000
    body, ctype = _multipart({"image": b"\r\n--x\r\n", "depth": b""})
    assert parse_multipart(ctype, body) == {"image": b"\r\n--x\r\n", "depth": b""}


def test_navdp_client_end_to_end_equals_the_library(server):
    """RGB arrays sent the way NavDP's client sends them give the library's distances and trajectories
    (same seed per environment), as NavDP's spline in its scale, with the stop rule applied."""
    policy_server, url = server
    assert _post_json(url + "/navigator_reset", {"intrinsic": np.eye(3).tolist(), "stop_threshold": -3.0, "batch_size": 2}) == (200, {"algo": "strnet"})
    cams, goals = frames(2, seed=1), frames(2, seed=2)
    # PNG: lossless, so the server sees exactly these arrays (the client's own JPEG is lossy).
    body, ctype = _multipart({"image": _navdp_encode(np.concatenate(cams), "PNG"), "depth": _encode(np.zeros((96, 64), np.uint16), "PNG"),
                              "goal": _navdp_encode(np.concatenate(goals), "PNG")})
    replies = [_post(url + "/imagegoal_step", body, ctype) for _ in range(2)]
    library = [Navigator(TorchBackend(tiny_policy("strnet")), navdp_config(num_samples=4, pad_context=True), seed=env) for env in range(2)]
    for env, navigator in enumerate(library):
        navigator.reset(goals[env])
    for status, reply in replies:
        assert status == 200, reply
        expected = [navigator.step(cams[env]) for env, navigator in enumerate(library)]
        distances = np.array([d.distances[0] for d in expected])
        np.testing.assert_allclose(reply["distance"], distances, atol=1e-5)
        keep = (distances > 7.0).astype(float)[:, None, None, None]
        all_traj = spline_trajectory(np.stack([d.trajectories for d in expected])) * keep
        assert np.asarray(reply["all_trajectory"]).shape == (2, 4, 81, 2)
        np.testing.assert_allclose(reply["all_trajectory"], all_traj, atol=2e-6)
        np.testing.assert_allclose(reply["trajectory"], all_traj[:, 0], atol=2e-6)
        assert np.asarray(reply["all_values"]).tolist() == [[0.0] * 4] * 2
    # One frame queue per environment; reset_env empties only env 1.
    assert [len(n.cache) for n in policy_server.navigators] == [3, 3]  # context_size 2 -> 3 frames (padded)
    assert _post_json(url + "/navigator_reset_env", {"env_id": 1})[0] == 200
    assert [len(n.cache) for n in policy_server.navigators] == [3, 0]
    body, ctype = _multipart({"image": _navdp_encode(np.concatenate(cams)), "depth": b""})
    status, reply = _post(url + "/nogoal_step", body, ctype)
    assert status == 200 and reply["distance"] == [None, None] and np.asarray(reply["trajectory"]).shape == (2, 81, 2)
    assert np.abs(reply["all_trajectory"]).max() > 0  # exploring never stops


def test_colour_order_and_scale():
    """A red frame sent by NavDP's client reaches the model red; trajectories scale by max_v / frame_rate."""
    from strnet.deploy.navdp_server import decode_bounded, swap_channels

    red = np.zeros((8, 8, 3), np.uint8)
    red[..., 0] = 255
    decoded = swap_channels(decode_bounded(_navdp_encode(red), "image", 1000))
    assert decoded[..., 0].min() > 240 and decoded[..., 2].max() < 15
    assert NAVDP_ROBOT.metres_per_unit == pytest.approx(0.8 / 3)


def test_stop_rule_and_options():
    backend = TorchBackend(tiny_policy("nomad"))
    cams, goals = frames(1, seed=5), frames(1, seed=6)
    body, ctype = _multipart({"image": _navdp_encode(cams[0], "PNG"), "goal": _navdp_encode(goals[0], "PNG")})
    probe = PolicyServer(backend, navdp_config(num_samples=2))
    probe.handle("POST", "/navigator_reset", {}, b'{"batch_size": 1}')
    distance = probe.handle("POST", "/imagegoal_step", {"content-type": ctype}, body)[1]["distance"][0]
    for stop, moving in ((distance + 1.0, False), (distance - 1.0, True)):
        server = PolicyServer(backend, navdp_config(num_samples=2), options=ServeOptions(stop_distance=stop))
        server.handle("POST", "/navigator_reset", {}, b'{"batch_size": 1}')
        reply = server.handle("POST", "/imagegoal_step", {"content-type": ctype}, body)[1]
        assert bool(np.abs(reply["all_trajectory"]).max() > 0) is moving
    # "client": the distance is the stop_threshold of /navigator_reset; raw waypoints on request.
    server = PolicyServer(backend, navdp_config(num_samples=2), options=ServeOptions(stop_distance="client", trajectory="waypoints"))
    assert server.handle("POST", "/navigator_reset", {}, b'{"batch_size": 1}')[0] == 400  # no stop_threshold sent
    server.handle("POST", "/navigator_reset", {}, json.dumps({"batch_size": 1, "stop_threshold": distance + 1.0}).encode())
    reply = server.handle("POST", "/imagegoal_step", {"content-type": ctype}, body)[1]
    assert np.asarray(reply["all_trajectory"]).shape == (1, 2, 8, 2) and np.abs(reply["all_trajectory"]).max() == 0
    with pytest.raises(ValueError, match="channel_order"):
        ServeOptions(channel_order="yuv")


def test_malformed_and_hostile_requests_get_4xx(server):
    _, url = server
    _post_json(url + "/navigator_reset", {"batch_size": 2})
    odd, ctype = _multipart({"image": _encode(np.zeros((97, 64, 3), np.uint8)), "goal": _encode(np.zeros((96, 64, 3), np.uint8))})
    status, reply = _post(url + "/imagegoal_step", odd, ctype)
    assert status == 400 and "multiple of batch_size=2" in reply["error"]
    garbage, ctype = _multipart({"image": b"not a jpeg", "goal": b"x"})
    status, reply = _post(url + "/imagegoal_step", garbage, ctype)
    assert status == 400 and "cannot decode" in reply["error"]
    missing, ctype = _multipart({"image": _encode(np.zeros((96, 64, 3), np.uint8))})
    assert _post(url + "/imagegoal_step", missing, ctype)[0] == 400
    assert _post(url + "/imagegoal_step", b"{}", "application/json")[0] == 400
    assert _post_json(url + "/navigator_reset_env", {"env_id": 5})[0] == 404
    assert _post_json(url + "/navigator_reset_env", {"env_id": "x"})[0] == 400
    assert _post_json(url + "/navigator_reset", {"batch_size": 0})[0] == 400
    assert _post_json(url + "/navigator_reset", {"batch_size": 1, "intrinsic": "eye"})[0] == 400
    assert _post_json(url + "/navigator_reset", {"batch_size": 1, "stop_threshold": [1]})[0] == 400
    assert _post(url + "/navigator_reset", b"{not json", "application/json")[0] == 400
    assert _post_json(url + "/no_such_endpoint", {})[0] == 404
    status, reply = _post(url + "/imagegoal_step", b"x" * 300_000, ctype)
    assert status == 413 and "limit" in reply["error"]
    # JSON nested 100k deep: refused before parsing (json.loads would raise RecursionError).
    status, reply = _post(url + "/navigator_reset", b"[" * 100_000 + b"]" * 100_000, "application/json")
    assert status == 400 and "nested 100000 deep" in reply["error"]
    # Fields of the wrong type, including the topomap name given as a list or a dict.
    _post_json(url + "/navigator_reset", {"batch_size": 2})
    for bad in (["route"], {"name": "route"}, 3):
        status, reply = _post_json(url + "/topomap_reset", {"env_id": 0, "topomap": bad})
        assert status == 400 and "'topomap' must be a topomap name" in reply["error"]
    assert _post_json(url + "/topomap_reset", {"env_id": 0, "topomap": "route", "start_node": 9})[0] == 400
    assert _post_json(url + "/topomap_step", {"env_id": 0, "image": {"a": 1}})[0] == 400
    # The server still answers after all that.
    assert _get(url + "/health")["batch_size"] == 2


def test_image_dimensions_refused_from_the_header(server):
    """A 20000x20000 PNG (a few hundred kB, 1.2 GB decoded) is refused from its header, not decoded."""
    import struct
    import zlib

    _, url = server

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    def png_header(width: int, height: int) -> bytes:
        """The signature, the header and the start of the pixel data: what a client sends first."""
        ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
        return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00" * 60001))

    from strnet.deploy.navdp_server import RequestError, decode_bounded

    started = time.perf_counter()
    for width, height in ((20000, 20000), (8000, 8000)):  # above and below Pillow's own bound
        with pytest.raises(RequestError, match=f"{width}x{height}|{width * height} pixels") as refused:
            decode_bounded(png_header(width, height), "image", 1 << 25)
        assert refused.value.status == 413 and "--max-image-pixels" in refused.value.message
    assert time.perf_counter() - started < 0.5
    _post_json(url + "/navigator_reset", {"batch_size": 1})
    big, ctype = _multipart({"image": _encode(np.zeros((600, 400, 3), np.uint8)), "goal": _encode(np.zeros((8, 8, 3), np.uint8))})
    status, reply = _post(url + "/imagegoal_step", big, ctype)  # 240000 pixels > this server's 200000
    assert status == 413 and "--max-image-pixels" in reply["error"]
    image = base64.b64encode(_encode(np.zeros((600, 400, 3), np.uint8))).decode()
    _post_json(url + "/topomap_reset", {"env_id": 0, "topomap": "route"})
    assert _post_json(url + "/topomap_step", {"env_id": 0, "image": image})[0] == 413


def test_silent_connection_is_closed_after_the_read_timeout(server):
    _, url = server
    port = int(url.rsplit(":", 1)[1])
    with socket.create_connection(("127.0.0.1", port), timeout=10) as idle:
        idle.sendall(b"POST /navigator_reset HTTP/1.1\r\nContent-Length: 100\r\n\r\n{")  # then nothing
        started = time.perf_counter()
        assert idle.recv(1024) == b""  # the server hangs up (read_timeout 2 s)
        assert 1.5 < time.perf_counter() - started < 8
    assert "batch_size" in _get(url + "/health")


def test_topomap_json_endpoints(server):
    _, url = server
    _post_json(url + "/navigator_reset", {"batch_size": 2})
    assert _post_json(url + "/topomap_step", {"env_id": 0, "image": ""})[0] == 400
    assert _post_json(url + "/topomap_step", {"env_id": 1, "image": base64.b64encode(_encode(frames(1)[0])).decode()})[0] == 409
    assert _post_json(url + "/topomap_reset", {"env_id": 0, "topomap": "nope"})[0] == 404
    status, reply = _post_json(url + "/topomap_reset", {"env_id": 0, "topomap": "route"})
    assert status == 200 and reply["nodes"] == 4
    image = base64.b64encode(_encode(frames(1, seed=3)[0])).decode()
    status, decision = _post_json(url + "/topomap_step", {"env_id": 0, "image": image})
    assert status == 200 and decision["task"] == "topomap" and decision["ready"]
    assert decision["window"] == [0, 3] and len(decision["distances"]) == 4 and decision["closest_node"] in range(4)
    assert _post_json(url + "/topomap_step", {"env_id": 0, "image": "%%%"})[0] == 400


_HEARTBEAT = """
import sys, threading, time
done, worst = threading.Event(), 0.0
threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
while not done.is_set():
    started = time.perf_counter()
    time.sleep(0.005)
    worst = max(worst, time.perf_counter() - started - 0.005)
print(worst)
"""


@pytest.mark.slow
def test_health_answers_within_100_ms_under_load():
    """One huge batch and three busy clients: /health answers within 100 ms throughout.

    A separate process measures how late the operating system wakes a sleeping process meanwhile (on
    a CPU shared with other jobs, at nice 19, that alone can exceed 100 ms). The 100 ms bound is
    asserted on every probe when that delay stays below 20 ms, else on the 99th percentile; either
    way no probe may wait anywhere near as long as the batch takes. A measurement during which the
    operating system itself delayed a wake-up by the whole 100 ms says nothing about the server, so it
    is taken again (three tries at most); the assertions are those of the last try.

    The test runs inside a pytest worker whose heap holds every earlier test's objects; a full garbage
    collection over it stops every thread of the process for as long as it takes (0.55 s over 3 million
    small containers here). `strnet serve` runs in a process of its own, so those objects are frozen out
    of the collector for the test (`gc.freeze`), and the longest collection pause is reported.
    The server lowers the interpreter's switch interval, without which the handler of /health waits
    up to 5 ms for the interpreter lock after each of its socket calls behind the busy model threads.
    """
    import gc
    import sys

    pauses, started_at = [0.0], [0.0]

    def time_collections(phase: str, info: dict) -> None:
        if phase == "start":
            started_at[0] = time.perf_counter()
        else:
            pauses[0] = max(pauses[0], time.perf_counter() - started_at[0])

    backend = TorchBackend(tiny_policy("nomad"))
    policy_server = PolicyServer(backend, navdp_config(num_samples=2), topomaps={"route": Topomap.from_frames(frames(3, seed=9))})
    httpd, url = _start(policy_server)
    assert sys.getswitchinterval() <= SWITCH_INTERVAL
    gc.collect()
    gc.freeze()
    gc.callbacks.append(time_collections)
    try:
        for _ in range(3):
            latencies, seconds, os_delay, results = _health_under_load(url)
            if os_delay < 0.1:
                break
        (status, _), = results["huge"]
        assert status == 200 and seconds > 0.5, (status, seconds)  # the batch really was long
        assert results["clients"].count(200) >= 8 and set(results["clients"]) <= {200, 409}
        print(f"/health under load: {len(latencies)} probes over {seconds:.2f} s, max {latencies.max() * 1e3:.1f} ms, "
              f"p99 {np.quantile(latencies, 0.99) * 1e3:.1f} ms, median {np.median(latencies) * 1e3:.1f} ms; "
              f"{results['clients'].count(200)} small requests; OS wake-up delay up to {os_delay * 1e3:.1f} ms; "
              f"longest garbage-collection pause {pauses[0] * 1e3:.1f} ms")
        bounded = latencies.max() if os_delay < 0.02 else np.quantile(latencies, 0.99)
        assert bounded < 0.1, (np.sort(latencies)[-5:], f"OS delay {os_delay:.3f} s, gc pause {pauses[0]:.3f} s")
        assert latencies.max() < min(1.0, seconds / 4)
    finally:
        gc.callbacks.remove(time_collections)
        gc.unfreeze()
        httpd.shutdown()
        httpd.server_close()


def _health_under_load(url: str) -> tuple[np.ndarray, float, float, dict[str, list]]:
    """One huge batch and three busy clients against the server at `url`, /health probed every 20 ms
    meanwhile. -> (the probes' latencies, the batch's seconds, the OS's worst wake-up delay, the clients'
    results: "huge" [(status, seconds)], "clients" [status, ...])."""
    import subprocess
    import sys

    heartbeat = subprocess.Popen([sys.executable, "-c", _HEARTBEAT], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        batch = 12
        _post_json(url + "/navigator_reset", {"batch_size": batch})
        huge, huge_type = _multipart({"image": _navdp_encode(np.concatenate(frames(batch, seed=1))),
                                      "goal": _navdp_encode(np.concatenate(frames(batch, seed=2)))})
        image = base64.b64encode(_encode(frames(1, seed=4)[0])).decode()
        stop = threading.Event()
        results: dict[str, list] = {"huge": [], "clients": []}

        def huge_client():
            started = time.perf_counter()
            try:
                results["huge"].append((_post(url + "/imagegoal_step", huge, huge_type)[0], time.perf_counter() - started))
            except Exception as error:  # noqa: BLE001 - reported by the assertion below
                results["huge"].append((repr(error), time.perf_counter() - started))

        def small_client(env: int):
            # The huge batch steps every environment too (and turns it into an image-goal one): 409 then.
            while not stop.is_set():
                results["clients"].append(_post_json(url + "/topomap_reset", {"env_id": env, "topomap": "route"})[0])
                results["clients"].append(_post_json(url + "/topomap_step", {"env_id": env, "image": image})[0])

        threads = [threading.Thread(target=huge_client)] + [threading.Thread(target=small_client, args=(batch - 1 - k,)) for k in range(3)]
        for thread in threads:
            thread.start()
        latencies = []
        while threads[0].is_alive():
            started = time.perf_counter()
            assert _get(url + "/health")["arch"] == "nomad"
            latencies.append(time.perf_counter() - started)
            time.sleep(0.02)
        stop.set()
        for thread in threads:
            thread.join(timeout=60)
        os_delay = float(heartbeat.communicate("", timeout=30)[0])
    finally:
        if heartbeat.poll() is None:
            heartbeat.kill()
    (_, seconds), = results["huge"]
    return np.asarray(latencies), seconds, os_delay, results


@pytest.mark.slow
def test_strnet_serve_cli_defaults_are_navdp(tmp_path):
    """`strnet serve CKPT` (the real CLI) starts with NavDP's defaults and a flag changes them."""
    import os
    import subprocess
    import sys

    from helpers.deploy import save_checkpoint

    checkpoint = save_checkpoint(tiny_policy("nomad"), tmp_path / "ckpt")
    robot = tmp_path / "robot.yaml"
    robot.write_text("max_v: 0.2\nmax_w: 0.4\nframe_rate: 4\n")
    for extra, expected in (([], (0.8 / 3, "none", 16, "bgr", 7.0)), (["--robot-config", str(robot), "--crop", "4:3", "--stop-distance", "client",
                                                                     "--num-samples", "2", "--channel-order", "rgb"], (0.05, "4:3", 2, "rgb", "client"))):
        process = subprocess.Popen([sys.executable, "-m", "strnet.cli", "serve", str(checkpoint), "--port", "0", *extra],
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        try:
            line = process.stdout.readline()
            assert "strnet serve: nomad" in line, line + process.stdout.read()
            url = line.split(" on ", 1)[1].split(";", 1)[0]
            options = _get(url + "/health")["options"]
            got = (options["metres_per_unit"], options["crop"], options["num_samples"], options["channel_order"], options["stop_distance"])
            assert got[0] == pytest.approx(expected[0]) and got[1:] == expected[1:]
        finally:
            process.terminate()
            process.wait(timeout=30)
