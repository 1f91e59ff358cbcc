"""The ROS-independent core that both ROS adapters (ros1_node.py, ros2_node.py) wrap.

It owns the Navigator and the PD controller, decodes image message payloads without ROS or
`numpy_msg` (which is broken with NumPy >= 2.3), and produces the plain values the adapters put into
messages, with the reference topic layout (visualnav-transformer `navigate.py`, `pd_controller.py`):

  image in          `image_topic` (sensor_msgs/Image, or CompressedImage when `compressed`)
  /waypoint         std_msgs/Float32MultiArray [dx, dy] metres, robot frame
  /sampled_actions  std_msgs/Float32MultiArray [0, then the N x L x 2 trajectories flattened] (reference layout)
  /topoplan/reached_goal  std_msgs/Bool
  cmd_vel           geometry_msgs/Twist from the PD controller at `pd_rate`, zero when stale or reached
  path (ROS 2)      nav_msgs/Path of the followed trajectory in `base_frame`

Every name is a parameter (`NodeParams`); the adapters only move these values in and out of ROS.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from strnet.deploy.navigator import Decision, Navigator
from strnet.deploy.pd_controller import PDController

# sensor_msgs/Image encodings we decode: name -> (channels, dtype, channel order)
_ENCODINGS = {
    "rgb8": (3, np.uint8, "rgb"),
    "bgr8": (3, np.uint8, "bgr"),
    "rgba8": (4, np.uint8, "rgb"),
    "bgra8": (4, np.uint8, "bgr"),
    "mono8": (1, np.uint8, "mono"),
    "8UC3": (3, np.uint8, "bgr"),
}


@dataclass
class NodeParams:
    """Topic names and frames of the navigation node (ROS parameters of the same names)."""

    image_topic: str = "/usb_cam/image_raw"
    compressed: bool = False
    waypoint_topic: str = "/waypoint"
    sampled_actions_topic: str = "/sampled_actions"
    reached_goal_topic: str = "/topoplan/reached_goal"
    cmd_vel_topic: str = "cmd_vel"
    path_topic: str = "/strnet/path"
    base_frame: str = "base_link"

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def from_lookup(cls, lookup) -> "NodeParams":
        """Read every field through `lookup(name, default)` (rospy.get_param or rclpy parameters)."""
        return cls(**{f.name: type(f.default)(lookup(f.name, f.default)) for f in fields(cls)})


def image_payload_to_rgb(encoding: str, height: int, width: int, step: int, data: bytes, is_bigendian: bool = False) -> np.ndarray:
    """The fields of a sensor_msgs/Image -> (H, W, 3) uint8 RGB."""
    if encoding not in _ENCODINGS:
        raise ValueError(f"sensor_msgs/Image encoding {encoding!r} is not supported; use one of {sorted(_ENCODINGS)}")
    channels, dtype, order = _ENCODINGS[encoding]
    row = width * channels * np.dtype(dtype).itemsize
    if step < row or len(data) < step * height:
        raise ValueError(f"sensor_msgs/Image: {len(data)} bytes, step {step}, for {height}x{width} {encoding}: too short")
    rows = np.frombuffer(bytes(data), dtype=np.uint8, count=step * height).reshape(height, step)[:, :row]
    pixels = rows.reshape(height, width, channels)
    if order == "mono":
        return np.repeat(pixels, 3, axis=2)
    pixels = pixels[..., :3]
    return np.ascontiguousarray(pixels[..., ::-1] if order == "bgr" else pixels)


def rgb_to_image_payload(image: np.ndarray) -> dict[str, Any]:
    """(H, W, 3) uint8 RGB -> the fields of an rgb8 sensor_msgs/Image (for publishers and tests)."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    return {"encoding": "rgb8", "height": image.shape[0], "width": image.shape[1], "step": image.shape[1] * 3, "is_bigendian": 0, "data": image.tobytes()}


def sampled_actions_data(decision: Decision) -> list[float]:
    """The reference /sampled_actions layout: a leading 0, then the trajectories flattened."""
    return [0.0, *np.asarray(decision.trajectories, dtype=np.float32).reshape(-1).tolist()]


class NavigationNodeCore:
    """What a ROS navigation node does, without ROS: hold the newest frame, decide, command."""

    def __init__(self, navigator: Navigator, params: NodeParams | None = None) -> None:
        self.navigator = navigator
        self.params = params or NodeParams()
        self.controller = PDController(navigator.config.robot)
        self._frame: np.ndarray | bytes | None = None
        self._fresh = False
        self.last_decision: Decision | None = None

    def on_image(self, frame: np.ndarray | bytes) -> None:
        """Store the newest camera frame (RGB array, or encoded bytes from a CompressedImage)."""
        self._frame, self._fresh = frame, True

    def on_control_tick(self, now: float) -> Decision | None:
        """At frame_rate: step the navigator on the newest frame (None when no new frame came)."""
        if not self._fresh:
            return None
        self._fresh = False
        decision = self.navigator.step(self._frame)
        self.last_decision = decision
        if decision.ready:
            self.controller.update(decision.waypoint, now, decision.reached)
        return decision

    def on_pd_tick(self, now: float) -> tuple[float, float]:
        """At pd_rate: (v, w) for cmd_vel."""
        return self.controller.tick(now)


def add_node_arguments(parser: argparse.ArgumentParser) -> None:
    """Command-line arguments shared by the ROS nodes (the model and the goal; topics are ROS params)."""
    parser.add_argument("checkpoint", help="reference-layout checkpoint (.pth/.safetensors), or an ONNX folder with --backend onnx")
    parser.add_argument("--config", help="training YAML / config.yaml with image_size etc. (default: config.yaml next to the checkpoint)")
    parser.add_argument("--backend", choices=("torch", "onnx"), default="torch")
    parser.add_argument("--robot-config", help="reference robot.yaml (max_v, max_w, frame_rate, ...)")
    goal = parser.add_mutually_exclusive_group()
    goal.add_argument("--topomap", help="topomap folder to navigate; neither this nor --goal-image: explore")
    goal.add_argument("--goal-image", help="a goal image to navigate to")
    parser.add_argument("--radius", type=int, default=4)
    parser.add_argument("--close-threshold", type=float, default=3.0)
    parser.add_argument("--waypoint", type=int, default=2, help="index of the followed waypoint")
    parser.add_argument("--num-samples", type=int, default=8)
    parser.add_argument("--device", default=None)
    parser.add_argument("--seed", type=int, default=0)


def build_navigator(args: argparse.Namespace):
    """(navigator, goal) from the parsed node / CLI arguments."""
    from strnet.deploy.navigator import NavigatorConfig
    from strnet.deploy.topomap import Topomap

    if args.backend == "onnx":
        from strnet.deploy.onnx_backend import OnnxBackend

        backend = OnnxBackend(args.checkpoint)
    else:
        from strnet.deploy.backend import TorchBackend, load_policy

        backend = TorchBackend(load_policy(args.checkpoint, args.config), device=args.device)
    config = NavigatorConfig.from_robot_yaml(
        args.robot_config, radius=args.radius, close_threshold=args.close_threshold,
        waypoint_index=args.waypoint, num_samples=args.num_samples,
    )
    goal: Any = None
    if getattr(args, "topomap", None):
        goal = Topomap.load(args.topomap)
    elif getattr(args, "goal_image", None):
        from strnet.data.image import decode_image

        goal = np.asarray(decode_image(args.goal_image), dtype=np.uint8)
    navigator = Navigator(backend, config, seed=args.seed)
    navigator.reset(goal)
    return navigator, goal
