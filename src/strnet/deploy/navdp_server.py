"""An HTTP policy server that stands in for NavDP's image-goal baseline servers (`strnet serve`).

NavDP (InternRobotics/NavDP) evaluates navigation policies in Isaac Sim through small HTTP servers
(`baselines/*/*_server.py`) driven by its client (`utils_tasks/client_utils.py`). This server speaks
the same protocol with the same semantics (navdp.py lists them; docs/design.md, "Deployment"):

  POST /navigator_reset      JSON {"intrinsic": 3x3, "stop_threshold": float, "batch_size": B}
                             -> {"algo": ...}; B environments, each with an empty frame queue
  POST /navigator_reset_env  JSON {"env_id": i} -> {"algo": ...}; empties environment i's queue
  POST /imagegoal_step       multipart: "image" (JPEG/PNG, the B camera frames stacked vertically),
                             "goal" (the B goal images stacked the same way), "depth" (accepted, unused)
  POST /nogoal_step          multipart: "image" [, "depth"]; exploration with the goal masked
  -> {"trajectory": (B, P, 2), "all_trajectory": (B, N, P, 2), "all_values": (B, N) zeros,
      "distance": (B,) predicted temporal distance to the goal (ours; null when exploring)}

Trajectories are metres in the robot frame (x forward, y left): by default NavDP's spline through the
origin and the waypoints (P = 10 L + 1 = 81 points), scaled by the robot config's max_v / frame_rate
(NavDP's 0.267 m per unit unless `--robot-config` names another file), zeroed on /imagegoal_step when
the predicted distance is at most the stop distance (NavDP's 7). "trajectory" is sample 0. Images are
decoded as NavDP's client encodes them (OpenCV: BGR in the file) and resized without a crop.
Each choice is a `ServeOptions` field (and a `strnet serve` flag) where a client needs another.

Our own JSON endpoints for topological-map navigation (maps given to `strnet serve --topomap DIR`):
  POST /topomap_reset  {"env_id": i, "topomap": NAME, "start_node": 0}
  POST /topomap_step   {"env_id": i, "image": base64 JPEG/PNG in true RGB} -> the Decision as JSON
  GET  /health         -> {"algo", "arch", "batch_size", "topomaps", "options"}

The server bounds its work before doing it (`ServerLimits`): bodies above `max_bytes` get 413 unread;
image dimensions are read from the JPEG/PNG header and refused above `max_image_pixels` before any
decoding; JSON is checked for nesting depth before parsing; every field is type-checked; a connection
that sends nothing for `read_timeout` seconds is closed. Every environment has its own Navigator and
lock, and model calls are serialised by one more lock, so /health takes no lock at all and one long
batch does not block other environments' requests between its model calls. A malformed request gets
a 4xx JSON {"error": message}; an unexpected fault gets 500 and its traceback in the server's log.

The handler threads share one interpreter lock with the model's Python code. CPython hands that lock
to a waiting thread only after its switch interval (5 ms by default), and a request waits for it
again after every socket read and write, so behind three busy model threads a /health request
waited up to 71 ms. The HTTP server therefore sets the process's switch interval to
`SWITCH_INTERVAL` (1 ms): under the same load the slowest /health answer took 12-48 ms over six
runs, against 29-71 ms before (the test in tests/test_deploy_navdp_server.py, on 2 cores kept busy
by two other processes).
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import io
import json
import re
import sys
import threading
import traceback
from dataclasses import asdict, dataclass, replace
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable

import numpy as np

from strnet.deploy.navdp import CHANNEL_ORDERS, NAVDP_ROBOT, NAVDP_SAMPLES, NAVDP_STOP_DISTANCE, spline_trajectory, stop_mask, swap_channels
from strnet.deploy.navigator import Navigator, NavigatorConfig

DEFAULT_MAX_BYTES = 16 * 1024 * 1024
MAX_ENVS = 256
SWITCH_INTERVAL = 0.001  # seconds; CPython hands its interpreter lock over after this (default 0.005)
TRAJECTORY_FORMATS = ("spline", "waypoints")
IMAGE_FORMATS = ("JPEG", "PNG")
MAX_MULTIPART_FIELDS = 16


class RequestError(Exception):
    """A client error: HTTP status and a message for the response body."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


@dataclass(frozen=True)
class ServerLimits:
    """Bounds checked before any work: body bytes, decoded image pixels, JSON nesting, idle seconds."""

    max_bytes: int = DEFAULT_MAX_BYTES
    max_image_pixels: int = 1 << 25  # 33.5 M pixels, ~100 MB decoded; 145 stacked 640x360 frames
    max_json_depth: int = 32
    read_timeout: float = 30.0
    max_envs: int = MAX_ENVS

    def __post_init__(self) -> None:
        for key in ("max_bytes", "max_image_pixels", "max_json_depth", "max_envs"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"ServerLimits: {key}={value!r} must be a positive integer")
        if isinstance(self.read_timeout, bool) or not isinstance(self.read_timeout, (int, float)) or self.read_timeout <= 0:
            raise ValueError(f"ServerLimits: read_timeout={self.read_timeout!r} must be a positive number of seconds")


@dataclass(frozen=True)
class ServeOptions:
    """How the NavDP endpoints read images and shape their answer (defaults: as NavDP's baselines).

    channel_order: "bgr" (NavDP's client: OpenCV-encoded RGB arrays) or "rgb" (true colours in the file).
    trajectory: "spline" (NavDP: (P = 10 L + 1, 2) points) or "waypoints" (the L raw waypoints).
    stop_distance: a number (NavDP: 7), or "client" to take the stop_threshold of /navigator_reset as
        the distance (NavDP's own evaluation sends its critic's threshold, -3, which NoMaD ignores).
    """

    channel_order: str = "bgr"
    trajectory: str = "spline"
    stop_distance: float | str = NAVDP_STOP_DISTANCE

    def __post_init__(self) -> None:
        if self.channel_order not in CHANNEL_ORDERS:
            raise ValueError(f"ServeOptions: channel_order={self.channel_order!r} is not one of {CHANNEL_ORDERS}")
        if self.trajectory not in TRAJECTORY_FORMATS:
            raise ValueError(f"ServeOptions: trajectory={self.trajectory!r} is not one of {TRAJECTORY_FORMATS}")
        if self.stop_distance != "client" and (isinstance(self.stop_distance, bool) or not isinstance(self.stop_distance, (int, float))):
            raise ValueError(f"ServeOptions: stop_distance={self.stop_distance!r} must be a number or 'client'")


# -------------------------------------------------------------------------------------------------
# Request parsing, bounded


def parse_multipart(content_type: str, body: bytes) -> dict[str, bytes]:
    """multipart/form-data body -> {field name: bytes}; at most MAX_MULTIPART_FIELDS fields."""
    match = re.match(r'multipart/form-data\s*;.*?boundary=(?:"([^"]+)"|([^;\s]+))', content_type, re.IGNORECASE)
    if match is None:
        raise RequestError(400, f"expected a multipart/form-data body with a boundary, got Content-Type {content_type!r}")
    delimiter = b"--" + (match.group(1) or match.group(2)).encode("latin-1")
    chunks = body.split(delimiter)
    if len(chunks) < 3 or not chunks[-1].startswith(b"--"):
        raise RequestError(400, "malformed multipart body: no closing boundary")
    if len(chunks) - 2 > MAX_MULTIPART_FIELDS:
        raise RequestError(400, f"multipart body has {len(chunks) - 2} fields; at most {MAX_MULTIPART_FIELDS} are accepted")
    fields: dict[str, bytes] = {}
    for chunk in chunks[1:-1]:
        if not chunk.startswith(b"\r\n") or not chunk.endswith(b"\r\n"):
            raise RequestError(400, "malformed multipart body: a part is not framed by CRLF")
        head, separator, content = chunk[2:-2].partition(b"\r\n\r\n")
        if not separator:
            raise RequestError(400, "malformed multipart body: a part has no header/body separator")
        name = re.search(rb'content-disposition:[^\r\n]*?[;\s]name="([^"]*)"', head, re.IGNORECASE)
        if name is None:
            raise RequestError(400, "malformed multipart body: a part has no Content-Disposition name")
        key = name.group(1).decode("utf-8", errors="replace")
        if key in fields:
            raise RequestError(400, f"multipart field {key!r} is given twice")
        fields[key] = content
    return fields


def json_depth(body: bytes) -> int:
    """Deepest nesting of [ and { outside strings, without parsing (vectorised, linear time)."""
    stripped = re.sub(rb'"(?:[^"\\]|\\.)*"', b'""', body)
    codes = np.frombuffer(stripped, dtype=np.uint8)
    steps = np.zeros(codes.shape, dtype=np.int32)
    steps[(codes == ord("[")) | (codes == ord("{"))] = 1
    steps[(codes == ord("]")) | (codes == ord("}"))] = -1
    return int(np.cumsum(steps).max(initial=0))


def parse_json(body: bytes, max_depth: int) -> dict[str, Any]:
    """A JSON object body, its nesting checked before parsing."""
    depth = json_depth(body)
    if depth > max_depth:
        raise RequestError(400, f"JSON nested {depth} deep; at most {max_depth} levels are accepted")
    try:
        data = json.loads(body.decode("utf-8") or "{}")
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
        raise RequestError(400, f"request body is not JSON: {error}") from None
    if not isinstance(data, dict):
        raise RequestError(400, f"expected a JSON object, got {type(data).__name__}")
    return data


def decode_bounded(data: bytes, what: str, max_pixels: int) -> np.ndarray:
    """An encoded JPEG / PNG -> (H, W, 3) uint8 as stored, its size checked from the header first."""
    from PIL import Image, UnidentifiedImageError

    if not data:
        raise RequestError(400, f"{what}: empty image")
    try:
        image = Image.open(io.BytesIO(data), formats=IMAGE_FORMATS)  # reads the header only
    except Image.DecompressionBombError as error:  # Pillow's own bound (2 x MAX_IMAGE_PIXELS), also from the header
        raise RequestError(413, f"{what}: {error}; this server's limit is {max_pixels} pixels (--max-image-pixels)") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as error:
        raise RequestError(400, f"{what}: cannot decode image ({error}); send a JPEG or PNG") from None
    width, height = image.size
    if width < 1 or height < 1 or width * height > max_pixels:
        raise RequestError(413, f"{what}: {width}x{height} = {width * height} pixels exceeds the limit of {max_pixels} (--max-image-pixels)")
    try:
        image.load()
        rgb = image if image.mode == "RGB" else image.convert("RGB")
        return np.asarray(rgb, dtype=np.uint8)
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as error:
        raise RequestError(400, f"{what}: cannot decode image ({error})") from None


def split_stacked(image: np.ndarray, batch_size: int, what: str) -> list[np.ndarray]:
    """(B * H, W, 3) frames stacked vertically -> B arrays (H, W, 3)."""
    if image.shape[0] % batch_size:
        raise RequestError(400, f"{what}: height {image.shape[0]} is not a multiple of batch_size={batch_size} (frames are stacked vertically)")
    height = image.shape[0] // batch_size
    return [image[i * height : (i + 1) * height] for i in range(batch_size)]


def _integer(data: dict[str, Any], key: str, default: Any, low: int, high: int | None = None) -> int:
    value = data.get(key, default)
    if isinstance(value, list) and len(value) == 1:  # NavDP's client may send numpy scalars as [v]
        value = value[0]
    if isinstance(value, bool) or not isinstance(value, int) or value < low or (high is not None and value > high):
        bounds = f"{low}..{high}" if high is not None else f">= {low}"
        raise RequestError(400, f"'{key}' must be an integer in {bounds}, got {value!r}")
    return value


def _number_or_none(data: dict[str, Any], key: str) -> float | None:
    value = data.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise RequestError(400, f"'{key}' must be a finite number, got {value!r}")
    return float(value)


def _intrinsic(data: dict[str, Any]) -> list[list[float]] | None:
    value = data.get("intrinsic")
    if value is None:
        return None
    rows_ok = isinstance(value, list) and len(value) in (3, 4) and all(isinstance(r, list) and len(r) == len(value) for r in value)
    if not rows_ok or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for r in value for v in r):
        raise RequestError(400, "'intrinsic' must be a 3x3 (or 4x4) matrix of numbers")
    return [[float(v) for v in row] for row in value]


# -------------------------------------------------------------------------------------------------
# Responses


class JsonArrays(dict):
    """A response whose array values are encoded row by row, so that one huge batch never holds the
    interpreter for long in a single `json.dumps` call (and /health keeps answering)."""


def encode_json(payload: dict[str, Any]) -> bytes:
    if not isinstance(payload, JsonArrays):
        return json.dumps(payload).encode("utf-8")
    parts = []
    for key, value in payload.items():
        if isinstance(value, np.ndarray):
            rows = ",".join(json.dumps(np.round(row.astype(np.float64), 6).tolist()) for row in value)
            parts.append(f"{json.dumps(key)}:[{rows}]")
        else:
            parts.append(f"{json.dumps(key)}:{json.dumps(value)}")
    return ("{" + ",".join(parts) + "}").encode("utf-8")


class _SerialBackend:
    """The backend with its model calls one at a time (a lock per call, not per request)."""

    _CALLS = ("encode_observations", "encode_goals", "fuse", "encode", "predict_distance", "sample", "sample_reference", "make_generator")

    def __init__(self, backend) -> None:
        self._backend = backend
        self._lock = threading.Lock()

    def __getattr__(self, name: str):
        attribute = getattr(self._backend, name)
        if name not in self._CALLS:
            return attribute

        def call(*args, **kwargs):
            with self._lock:
                return attribute(*args, **kwargs)

        return call


def navdp_config(**args: Any) -> NavigatorConfig:
    """The navigator settings of NavDP's baselines: no crop, their robot config's scale, 16 samples."""
    return NavigatorConfig(**{"crop": "none", "robot": NAVDP_ROBOT, "num_samples": NAVDP_SAMPLES, **args})


class PolicyServer:
    """The protocol logic, independent of the HTTP transport (`handle` is what the handler calls)."""

    def __init__(
        self,
        backend,
        config: NavigatorConfig | None = None,
        topomaps: dict[str, Any] | None = None,
        limits: ServerLimits | None = None,
        options: ServeOptions | None = None,
        algo: str | None = None,
    ) -> None:
        self.backend = _SerialBackend(backend)
        # The harness expects a trajectory from the first step: pad the context instead of waiting.
        self.config = replace(config or navdp_config(), pad_context=True)
        self.topomaps = dict(topomaps or {})
        self.limits = limits or ServerLimits()
        self.options = options or ServeOptions()
        self.algo = algo or "strnet"
        self.navigators: list[Navigator] = []
        self.env_locks: list[threading.Lock] = []
        self._goal_keys: list[bytes | None] = []
        self.intrinsic: list[list[float]] | None = None
        self.stop_threshold: float | None = None
        self._state_lock = threading.Lock()  # held only while the environment lists are swapped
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
        path = path.split("?", 1)[0]
        route = self.routes.get((method, path))
        if route is None:
            if any(p == path for _, p in self.routes):
                return 405, {"error": f"{method} is not allowed on {path}"}
            known = sorted(p for m, p in self.routes if m == method)
            return 404, {"error": f"unknown endpoint {method} {path}; known: {known}"}
        try:
            return 200, route(headers, body)
        except RequestError as error:
            return error.status, {"error": error.message}
        except ValueError as error:
            # Library validation errors (bad image, ViNT asked to explore, ...) are the client's.
            return 400, {"error": str(error)}
        except MemoryError:
            return 503, {"error": f"out of memory serving {method} {path}; send smaller batches or lower --max-image-pixels"}
        except Exception as error:  # noqa: BLE001 - the server must answer; the traceback goes to the log
            traceback.print_exc(file=sys.stderr)
            return 500, {"error": f"internal error serving {method} {path}: {type(error).__name__}: {error} (traceback in the server log; please report it)"}

    def _json(self, body: bytes) -> dict[str, Any]:
        return parse_json(body, self.limits.max_json_depth)

    def _snapshot(self) -> tuple[list[Navigator], list[threading.Lock], list[bytes | None]]:
        with self._state_lock:
            if not self.navigators:
                raise RequestError(409, "no environments: POST /navigator_reset with a batch_size first")
            return self.navigators, self.env_locks, self._goal_keys

    def _env(self, data: dict[str, Any], default: Any = None) -> int:
        navigators, _, _ = self._snapshot()
        value = data.get("env_id", default)
        if isinstance(value, str) and value.strip().lstrip("-").isdigit():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise RequestError(400, f"env_id must be an integer, got {value!r}")
        if not 0 <= value < len(navigators):
            raise RequestError(404, f"unknown env_id {value}; environments are 0..{len(navigators) - 1}")
        return value

    # ---------------------------------------------------------------------------------------------
    # NavDP protocol
    def navigator_reset(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        data = self._json(body)
        batch = _integer(data, "batch_size", 1, 1, self.limits.max_envs)
        intrinsic = _intrinsic(data)
        stop_threshold = _number_or_none(data, "stop_threshold")
        if self.options.stop_distance == "client" and stop_threshold is None:
            raise RequestError(400, "this server takes the stop distance from the client (--stop-distance client): send 'stop_threshold'")
        navigators = [Navigator(self.backend, self.config, seed=env) for env in range(batch)]
        with self._state_lock:
            self.navigators, self.env_locks, self._goal_keys = navigators, [threading.Lock() for _ in range(batch)], [None] * batch
            self.intrinsic, self.stop_threshold = intrinsic, stop_threshold
        return {"algo": self.algo}

    def navigator_reset_env(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        env = self._env(self._json(body))
        navigators, locks, goal_keys = self._snapshot()
        with locks[env]:
            navigators[env].reset(navigators[env].goal)
            goal_keys[env] = None
        return {"algo": self.algo}

    def _stacked(self, fields: dict[str, bytes], name: str, batch: int) -> list[np.ndarray]:
        if name not in fields:
            raise RequestError(400, f"multipart field {name!r} is missing (got {sorted(fields)})")
        image = decode_bounded(fields[name], name, self.limits.max_image_pixels)
        if self.options.channel_order == "bgr":
            image = swap_channels(image)
        return split_stacked(image, batch, name)

    def stop_distance(self) -> float:
        return float(self.stop_threshold if self.options.stop_distance == "client" else self.options.stop_distance)

    def _step_all(self, headers: dict[str, str], body: bytes, need_goal: bool) -> dict[str, Any]:
        navigators, locks, goal_keys = self._snapshot()
        fields = parse_multipart(headers.get("content-type", ""), body)
        batch = len(navigators)
        images = self._stacked(fields, "image", batch)
        goals = self._stacked(fields, "goal", batch) if need_goal else None
        decisions = []
        for env, (navigator, image) in enumerate(zip(navigators, images)):
            with locks[env]:
                if need_goal:
                    key = hashlib.sha1(goals[env].tobytes()).digest()
                    if navigator.task != "image_goal" or goal_keys[env] != key:
                        navigator.set_goal(goals[env])  # keeps the frame queue: the goal may arrive on every step
                        goal_keys[env] = key
                elif navigator.task != "explore":
                    navigator.set_goal(None)
                    goal_keys[env] = None
                decisions.append(navigator.step(image))
        return self._respond(decisions, stop=need_goal)

    def _respond(self, decisions: list[Any], stop: bool) -> dict[str, Any]:
        trajectories = np.stack([d.trajectories for d in decisions]).astype(np.float64)  # (B, N, L, 2) metres
        if self.options.trajectory == "spline":
            trajectories = spline_trajectory(trajectories)  # (B, N, 10 L + 1, 2)
        distances = [float(d.distances[0]) if d.distances is not None else None for d in decisions]
        if stop:
            trajectories = trajectories * stop_mask(np.asarray(distances, dtype=np.float64), self.stop_distance())[:, None, None, None]
        return JsonArrays(
            trajectory=trajectories[:, 0],
            all_trajectory=trajectories,
            all_values=np.zeros(trajectories.shape[:2]),
            distance=[None if d is None else round(d, 6) for d in distances],
        )

    def imagegoal_step(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        return self._step_all(headers, body, need_goal=True)

    def nogoal_step(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        if not self.backend.can_mask_goal:
            raise RequestError(400, f"{self.backend.arch} cannot explore (no goal masking); use /imagegoal_step")
        return self._step_all(headers, body, need_goal=False)

    # ---------------------------------------------------------------------------------------------
    # Topomap navigation (ours)
    def topomap_reset(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        data = self._json(body)
        env = self._env(data, 0)
        name = data.get("topomap")
        if not isinstance(name, str):
            raise RequestError(400, f"'topomap' must be a topomap name (a string), got {type(name).__name__}; this server has {sorted(self.topomaps)}")
        if name not in self.topomaps:
            raise RequestError(404, f"unknown topomap {name!r}; this server has {sorted(self.topomaps)}")
        topomap = self.topomaps[name]
        start = _integer(data, "start_node", 0, 0, topomap.last_node)
        navigators, locks, goal_keys = self._snapshot()
        with locks[env]:
            navigators[env].reset(topomap, start_node=start)
            goal_keys[env] = None
        return {"algo": self.algo, "env_id": env, "topomap": name, "nodes": len(topomap)}

    def topomap_step(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        data = self._json(body)
        env = self._env(data, 0)
        navigators, locks, _ = self._snapshot()
        encoded = data.get("image")
        if not isinstance(encoded, str):
            raise RequestError(400, f"'image' must be a base64 string of a JPEG or PNG, got {type(encoded).__name__}")
        try:
            raw = base64.b64decode(encoded, validate=True)
        except (binascii.Error, ValueError) as error:
            raise RequestError(400, f"'image' is not valid base64: {error}") from None
        image = decode_bounded(raw, "image", self.limits.max_image_pixels)
        with locks[env]:
            if navigators[env].task != "topomap":
                raise RequestError(409, f"env {env} has no topomap: POST /topomap_reset first")
            return navigators[env].step(image).to_dict()

    def health(self, headers: dict[str, str], body: bytes) -> dict[str, Any]:
        # No lock: answers while any step runs.
        return {
            "algo": self.algo, "arch": self.backend.arch, "batch_size": len(self.navigators), "topomaps": sorted(self.topomaps),
            "options": {**asdict(self.options), "crop": self.config.crop, "num_samples": self.config.num_samples,
                        "metres_per_unit": self.config.robot.metres_per_unit, "limits": asdict(self.limits)},
        }

    # ---------------------------------------------------------------------------------------------
    def make_http_server(self, host: str = "127.0.0.1", port: int = 8888) -> ThreadingHTTPServer:
        """A threading HTTP server for these endpoints; sets the process's switch interval (module docstring)."""
        server = self
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL))

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"
            timeout = server.limits.read_timeout  # per connection: a silent client is dropped, its thread freed

            def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - stdlib signature
                pass

            def log_error(self, format: str, *args: Any) -> None:  # noqa: A002
                sys.stderr.write(f"strnet serve: {self.address_string()}: {format % args}\n")

            def _send(self, status: int, payload: dict[str, Any]) -> None:
                data = encode_json(payload)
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
                    if length < 0 or length > server.limits.max_bytes:
                        return self._send(413, {"error": f"body of {length} bytes exceeds the limit of {server.limits.max_bytes} bytes (--max-bytes)"})
                    body = self.rfile.read(length)
                    if len(body) < length:
                        return self._send(400, {"error": f"body ended after {len(body)} of {length} bytes"})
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
