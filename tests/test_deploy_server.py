"""The policy server over real HTTP: NavDP-format requests for two environments, malformed ones too."""

from __future__ import annotations

import base64
import io
import json
import threading
import urllib.error
import urllib.request
import uuid

import numpy as np
import pytest

from strnet.deploy.backend import TorchBackend
from strnet.deploy.navigator import NavigatorConfig
from strnet.deploy.server import PolicyServer
from strnet.deploy.topomap import Topomap
from test_deploy_support import frames, one_thread, tiny_policy  # noqa: F401 (autouse fixture)


def _encode(image: np.ndarray, fmt: str = "JPEG") -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format=fmt)
    return buffer.getvalue()


def _multipart(fields: dict[str, bytes]) -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    body = b""
    for name, data in fields.items():
        body += (f"--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"{name}.jpg\"\r\n"
                 f"Content-Type: application/octet-stream\r\n\r\n").encode() + data + b"\r\n"
    return body + f"--{boundary}--\r\n".encode(), f"multipart/form-data; boundary={boundary}"


@pytest.fixture(scope="module")
def server():
    backend = TorchBackend(tiny_policy("strnet"))
    policy_server = PolicyServer(backend, NavigatorConfig(num_samples=4), topomaps={"route": Topomap.from_frames(frames(4, seed=9))}, max_bytes=200_000)
    httpd = policy_server.make_http_server("127.0.0.1", 0)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield policy_server, f"http://127.0.0.1:{httpd.server_address[1]}"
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


def test_navdp_protocol_two_envs(server):
    policy_server, url = server
    assert _post_json(url + "/navigator_reset", {"intrinsic": np.eye(3).tolist(), "stop_threshold": -0.5, "batch_size": 2}) == (200, {"algo": "strnet"})
    cams, goals = frames(2, seed=1), frames(2, seed=2)
    body, ctype = _multipart({"image": _encode(np.concatenate(cams)), "depth": _encode(np.zeros((96, 64), np.uint16), "PNG"),
                              "goal": _encode(np.concatenate(goals))})
    status, reply = _post(url + "/imagegoal_step", body, ctype)
    assert status == 200, reply
    assert np.asarray(reply["trajectory"]).shape == (2, 8, 3)
    assert np.asarray(reply["all_trajectory"]).shape == (2, 4, 8, 3)
    assert np.asarray(reply["all_values"]).shape == (2, 4)
    assert np.all(np.asarray(reply["trajectory"])[..., 2] == 0)
    # One frame queue per environment; a second step grows both, reset_env empties only env 1.
    _post(url + "/imagegoal_step", body, ctype)
    assert [len(n.cache) for n in policy_server.navigators] == [3, 3]  # context_size 2 -> 3 frames (padded)
    assert _post_json(url + "/navigator_reset_env", {"env_id": 1})[0] == 200
    assert [len(n.cache) for n in policy_server.navigators] == [3, 0]
    body, ctype = _multipart({"image": _encode(np.concatenate(cams)), "depth": b""})
    status, reply = _post(url + "/nogoal_step", body, ctype)
    assert status == 200 and np.asarray(reply["all_values"]).tolist() == [[0.0] * 4] * 2


def test_malformed_requests_get_4xx(server):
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
    assert _post(url + "/navigator_reset", b"{not json", "application/json")[0] == 400
    assert _post_json(url + "/no_such_endpoint", {})[0] == 404
    status, reply = _post(url + "/imagegoal_step", b"x" * 300_000, ctype)
    assert status == 413 and "limit" in reply["error"]
    # The server still answers after all that.
    with urllib.request.urlopen(url + "/health", timeout=10) as response:
        assert json.loads(response.read())["batch_size"] == 2


def test_topomap_json_endpoints(server):
    _, url = server
    _post_json(url + "/navigator_reset", {"batch_size": 2})
    assert _post_json(url + "/topomap_step", {"env_id": 0, "image": ""})[0] == 409
    assert _post_json(url + "/topomap_reset", {"env_id": 0, "topomap": "nope"})[0] == 404
    status, reply = _post_json(url + "/topomap_reset", {"env_id": 0, "topomap": "route"})
    assert status == 200 and reply["nodes"] == 4
    image = base64.b64encode(_encode(frames(1, seed=3)[0])).decode()
    status, decision = _post_json(url + "/topomap_step", {"env_id": 0, "image": image})
    assert status == 200 and decision["task"] == "topomap" and decision["ready"]
    assert decision["window"] == [0, 3] and len(decision["distances"]) == 4 and decision["closest_node"] in range(4)
    assert _post_json(url + "/topomap_step", {"env_id": 0, "image": "%%%"})[0] == 400
