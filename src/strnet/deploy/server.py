"""An HTTP policy server speaking the NavDP benchmark's baseline-server protocol (`strnet serve`).

NavDP (InternRobotics/NavDP) evaluates navigation policies in Isaac Sim through small HTTP servers
(`baselines/*/*_server.py`); with this one, strnet policies run in that harness unchanged:

  POST /navigator_reset      JSON {"intrinsic": 3x3, "stop_threshold": float, "batch_size": B}
                             -> {"algo": "strnet"}; B environments, each with an empty frame queue
  POST /navigator_reset_env  JSON {"env_id": i} -> {"algo": ...}; empties environment i's queue
  POST /imagegoal_step       multipart: "image" (JPEG/PNG, the B camera frames stacked vertically),
                             "goal" (the B goal images stacked the same way), "depth" (accepted, unused)
  POST /nogoal_step          multipart: "image" [, "depth"]; exploration with the goal masked
  -> {"trajectory": (B, L, 3), "all_trajectory": (B, N, L, 3), "all_values": (B, N)}

Trajectories are metres in the robot frame as (x forward, y left, 0); "trajectory" is the followed
sample. "all_values" are higher-is-better scores as in NavDP: minus the predicted temporal distance
to the goal (the same for every sample of an environment), zeros when exploring.

Our own JSON endpoints for topological-map navigation (maps given to `strnet serve --topomap DIR`):
  POST /topomap_reset  {"env_id": i, "topomap": NAME, "start_node": 0}
  POST /topomap_step   {"env_id": i, "image": base64 JPEG/PNG} -> the Decision as JSON
  GET  /health         -> {"algo", "arch", "batch_size", "topomaps"}

Every environment has its own Navigator (and so its own frame queue and sampler), sharing one model.
Requests are served one model call at a time (a lock), bodies above `max_bytes` get 413, and every
malformed request gets a 4xx JSON {"error": message}; the server never crashes on input.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import threading
from dataclasses import replace
from email.parser import BytesParser
from email.policy import HTTP
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable

import numpy as np

from strnet.deploy.navigator import Navigator, NavigatorConfig

DEFAULT_MAX_BYTES = 16 * 1024 * 1024
MAX_ENVS = 256


class RequestError(Exception):
    """A client error: HTTP status and a message for the response body."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


def parse_multipart(content_type: str, body: bytes) -> dict[str, bytes]:
    """multipart/form-data body -> {field name: bytes}."""
    if not content_type.startswith("multipart/form-data") or "boundary=" not in content_type:
        raise RequestError(400, f"expected a multipart/form-data body with a boundary, got Content-Type {content_type!r}")
    message = BytesParser(policy=HTTP).parsebytes(b"Content-Type: " + content_type.encode("latin-1") + b"\r\n\r\n" + body)
    if not message.is_multipart():
        raise RequestError(400, "malformed multipart body")
    fields: dict[str, bytes] = {}
    for part in message.iter_parts():
        name = part.get_param("name", header="content-disposition")
        if name:
            fields[str(name)] = part.get_payload(decode=True) or b""
    return fields


def split_stacked(data: bytes, batch_size: int, what: str) -> list[np.ndarray]:
    """An encoded image holding `batch_size` frames stacked vertically -> list of (H, W, 3) uint8."""
    from strnet.data.image import decode_image

    try:
        image = np.asarray(decode_image(data, what), dtype=np.uint8)
    except ValueError as error:
        raise RequestError(400, str(error)) from None
    if image.shape[0] % batch_size:
        raise RequestError(400, f"{what}: height {image.shape[0]} is not a multiple of batch_size={batch_size} (frames are stacked vertically)")
    height = image.shape[0] // batch_size
    return [image[i * height : (i + 1) * height] for i in range(batch_size)]


class PolicyServer:
    """The protocol logic, independent of the HTTP transport (`handle` is what the handler calls)."""

    def __init__(
        self,
        backend,
        config: NavigatorConfig | None = None,
        topomaps: dict[str, Any] | None = None,
        max_bytes: int = DEFAULT_MAX_BYTES,
        algo: str | None = None,
    ) -> None:
        self.backend = backend
        # The harness expects a trajectory from the first step: pad the context instead of waiting.
        self.config = replace(config or NavigatorConfig(), pad_context=True)
        self.topomaps = dict(topomaps or {})
        self.max_bytes = int(max_bytes)
        self.algo = algo or "strnet"
        self.navigators: list[Navigator] = []
        self._goal_keys: list[bytes | None] = []
        self.lock = threading.Lock()
        self.routes: dict[tuple[str, str], Callable[[dict[str, str], bytes], dict[str, Any]]] = {
            ("POST", "/navigator_reset"): self.navigator_reset,
            ("POST", "/navigator_reset_env"): self.navigator_reset_env,
            ("POST", "/imagegoal_step"): self.imagegoal_step,
            ("POST", "/nogoal_step"): self.nogoal_step,
            ("POST", "/topomap_reset"): self.topomap_reset,
            ("POST", "/topomap_step"): self.topomap_step,
            ("GET", "/health"): self.health,
        }

    # ---------------------------------------------------------------------------------------------
    def handle(self, method: str, path: str, headers: dict[str, str], body: bytes) -> tuple[int, dict[str, Any]]:
        route = self.routes.get((method, path.split("?", 1)[0]))
        if route is None:
            known = sorted(p for m, p in self.routes if m == method)
            if any(p == path for _, p in self.routes):
                return 405, {"error": f"{method} is not allowed on {path}"}
            return 404, {"error": f"unknown endpoint {method} {path}; known: {known}"}
        try:
            with self.lock:
                return 200, route(headers, body)
        except RequestError as error:
            return error.status, {"error": error.message}
        except ValueError as error:
            # Library validation errors (bad image, ViNT asked to explore, ...) are the client's.
            return 400, {"error": str(error)}

    @staticmethod
    def _json(body: bytes) -> dict[str, Any]:
        try:
            data = json.loads(body.decode("utf-8") or "{}")
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise RequestError(400, f"request body is not JSON: {error}") from None
        if not isinstance(data, dict):
            raise RequestError(400, f"expected a JSON object, got {type(data).__name__}")
        return data

    def _env(self, value: Any) -> int:
        if not self.navigators:
            raise RequestError(409, "no environments: POST /navigator_reset with a batch_size first")
        if isinstance(value, bool) or not isinstance(value, (int, str)) or not str(value).lstrip("-").isdigit():
            raise RequestError(400, f"env_id must be an integer, got {value!r}")
        env = int(value)
        if not 0 <= env < len(self.navigators):
            raise RequestError(404, f"unknown env_id {env}; environments are 0..{len(self.navigators) - 1}")
        return env

    # ---------------------------------------------------------------------------------------------
    # NavDP protocol
    def navigator_reset(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        data = self._json(body)
        batch = data.get("batch_size", 1)
        if isinstance(batch, list) and len(batch) == 1:
            batch = batch[0]
        if isinstance(batch, bool) or not isinstance(batch, int) or not 1 <= batch <= MAX_ENVS:
            raise RequestError(400, f"batch_size must be an integer in 1..{MAX_ENVS}, got {batch!r}")
        self.navigators = [Navigator(self.backend, self.config, seed=env) for env in range(batch)]
        self._goal_keys = [None] * batch
        self.intrinsic = data.get("intrinsic")
        self.stop_threshold = data.get("stop_threshold")
        return {"algo": self.algo}

    def navigator_reset_env(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        env = self._env(self._json(body).get("env_id"))
        navigator = self.navigators[env]
        navigator.reset(navigator.goal)
        self._goal_keys[env] = None
        return {"algo": self.algo}

    def _frames(self, headers: dict[str, str], body: bytes, need_goal: bool) -> tuple[list[np.ndarray], list[np.ndarray] | None, list[bytes]]:
        if not self.navigators:
            raise RequestError(409, "no environments: POST /navigator_reset with a batch_size first")
        fields = parse_multipart(headers.get("content-type", ""), body)
        if "image" not in fields:
            raise RequestError(400, f"multipart field 'image' is missing (got {sorted(fields)})")
        batch = len(self.navigators)
        images = split_stacked(fields["image"], batch, "image")
        goals, keys = None, []
        if need_goal:
            if "goal" not in fields:
                raise RequestError(400, f"multipart field 'goal' is missing (got {sorted(fields)})")
            goals = split_stacked(fields["goal"], batch, "goal")
            keys = [hashlib.sha1(goal.tobytes()).digest() for goal in goals]
        return images, goals, keys

    @staticmethod
    def _with_heading(points: np.ndarray) -> np.ndarray:
        return np.concatenate([points, np.zeros((*points.shape[:-1], 1))], axis=-1)

    def _respond(self, decisions: list[Any]) -> dict[str, Any]:
        trajectories = np.stack([d.trajectories for d in decisions])  # (B, N, L, 2)
        values = np.stack(
            [np.full(d.trajectories.shape[0], -float(d.distances[0]) if d.distances is not None else 0.0) for d in decisions]
        )
        return {
            "trajectory": self._with_heading(trajectories[:, 0]).round(6).tolist(),
            "all_trajectory": self._with_heading(trajectories).round(6).tolist(),
            "all_values": values.round(6).tolist(),
        }

    def imagegoal_step(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        images, goals, keys = self._frames(headers, body, need_goal=True)
        decisions = []
        for env, (navigator, image) in enumerate(zip(self.navigators, images)):
            if navigator.task != "image_goal" or self._goal_keys[env] != keys[env]:
                navigator.set_goal(goals[env])  # keeps the frame queue: the goal may arrive on every step
                self._goal_keys[env] = keys[env]
            decisions.append(navigator.step(image))
        return self._respond(decisions)

    def nogoal_step(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        if not self.backend.can_mask_goal:
            raise RequestError(400, f"{self.backend.arch} cannot explore (no goal masking); use /imagegoal_step")
        images, _, _ = self._frames(headers, body, need_goal=False)
        decisions = []
        for env, (navigator, image) in enumerate(zip(self.navigators, images)):
            if navigator.task != "explore":
                navigator.set_goal(None)
                self._goal_keys[env] = None
            decisions.append(navigator.step(image))
        return self._respond(decisions)

    # ---------------------------------------------------------------------------------------------
    # Topomap navigation (ours)
    def topomap_reset(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        data = self._json(body)
        env = self._env(data.get("env_id", 0))
        name = data.get("topomap")
        if name not in self.topomaps:
            raise RequestError(404, f"unknown topomap {name!r}; this server has {sorted(self.topomaps)}")
        start = data.get("start_node", 0)
        if isinstance(start, bool) or not isinstance(start, int):
            raise RequestError(400, f"start_node must be an integer, got {start!r}")
        self.navigators[env].reset(self.topomaps[name], start_node=start)
        self._goal_keys[env] = None
        return {"algo": self.algo, "env_id": env, "topomap": name, "nodes": len(self.topomaps[name])}

    def topomap_step(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        data = self._json(body)
        env = self._env(data.get("env_id", 0))
        navigator = self.navigators[env]
        if navigator.task != "topomap":
            raise RequestError(409, f"env {env} has no topomap: POST /topomap_reset first")
        encoded = data.get("image")
        if not isinstance(encoded, str):
            raise RequestError(400, "'image' must be a base64 string of a JPEG or PNG")
        try:
            image = base64.b64decode(encoded, validate=True)
        except (binascii.Error, ValueError) as error:
            raise RequestError(400, f"'image' is not valid base64: {error}") from None
        return navigator.step(image).to_dict()

    def health(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        return {"algo": self.algo, "arch": self.backend.arch, "batch_size": len(self.navigators), "topomaps": sorted(self.topomaps)}

    # ---------------------------------------------------------------------------------------------
    def make_http_server(self, host: str = "127.0.0.1", port: int = 8888) -> ThreadingHTTPServer:
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - stdlib signature
                pass

            def _send(self, status: int, payload: dict[str, Any]) -> None:
                data = json.dumps(payload).encode("utf-8")
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                if status >= 400:
                    self.send_header("Connection", "close")
                    self.close_connection = True
                self.end_headers()
                self.wfile.write(data)

            def _dispatch(self, method: str) -> None:
                length_header = self.headers.get("Content-Length")
                body = b""
                if method == "POST":
                    if length_header is None:
                        return self._send(HTTPStatus.LENGTH_REQUIRED, {"error": "Content-Length is required"})
                    try:
                        length = int(length_header)
                    except ValueError:
                        return self._send(400, {"error": f"bad Content-Length {length_header!r}"})
                    if length < 0 or length > server.max_bytes:
                        return self._send(413, {"error": f"body of {length} bytes exceeds the limit of {server.max_bytes} bytes"})
                    body = self.rfile.read(length)
                headers = {k.lower(): v for k, v in self.headers.items()}
                status, payload = server.handle(method, self.path, headers, body)
                self._send(status, payload)

            def do_POST(self) -> None:  # noqa: N802 - stdlib naming
                self._dispatch("POST")

            def do_GET(self) -> None:  # noqa: N802
                self._dispatch("GET")

        httpd = ThreadingHTTPServer((host, port), Handler)
        httpd.daemon_threads = True
        return httpd
