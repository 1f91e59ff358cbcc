"""The ROS-independent core that both ROS adapters (ros1_node.py, ros2_node.py) wrap.

It owns the Navigator and the PD controller, decodes image message payloads without ROS or
`numpy_msg` (which is broken with NumPy >= 2.3), and produces the plain values the adapters put into
messages, with the reference topic layout (visualnav-transformer `navigate.py`, `pd_controller.py`,
`topic_names.py`, `config/robot.yaml`):

  image in          `image_topic` (sensor_msgs/Image, or CompressedImage when `compressed`),
                    reference /usb_cam/image_raw
  /waypoint         std_msgs/Float32MultiArray [dx, dy] metres, robot frame (normalised units times
                    max_v / frame_rate)
  /sampled_actions  std_msgs/Float32MultiArray [0, then the N x L x 2 trajectories flattened], in
                    normalised units, as the reference publishes them
  /topoplan/reached_goal  std_msgs/Bool
  velocity          geometry_msgs/Twist from the PD controller at `pd_rate`, zero when stale or
                    reached, on robot.yaml's `vel_navi_topic` (reference /cmd_vel_mux/input/navi)
  path (ROS 2)      nav_msgs/Path of the followed trajectory in `base_frame`

Every name is a `NodeParams` field. Its value comes from the ROS parameter of that name when set,
else from the robot.yaml key of that name (`vel_navi_topic` for the velocity topic; the other names
are strnet keys a robot.yaml may add), else the reference name. The adapters only move these values
in and out of ROS.

The model is any navigation policy behind either backend (`--backend torch` with a checkpoint, `--backend onnx`
with a folder of `strnet export onnx`), NaviBridger's three priors included: the Navigator hands a prior that
samples from the frames (the cvae prior) the context stack with every control step
(tests/test_deploy_ros_navibridger.py runs the ONNX export through this core and through the ROS 1 node).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from strnet.deploy.navigator import Decision, Navigator, NavigatorConfig
from strnet.deploy.pd_controller import PDController
from strnet.deploy.robot_config import RobotConfig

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
    cmd_vel_topic: str = "/cmd_vel_mux/input/navi"
    path_topic: str = "/strnet/path"
    base_frame: str = "base_link"

    # robot.yaml keys that name a field differently (the reference file's own key for the velocity topic)
    ROBOT_YAML_KEYS = {"cmd_vel_topic": "vel_navi_topic"}

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def defaults(cls, robot: RobotConfig | None = None) -> "NodeParams":
        """The reference names, replaced by those a robot.yaml gives (`RobotConfig.extra`)."""
        extra = robot.extra if robot is not None else {}
        values = {}
        for f in fields(cls):
            key = cls.ROBOT_YAML_KEYS.get(f.name, f.name)
            if key in extra and extra[key] is not None:
                values[f.name] = _typed(f.name, extra[key], type(f.default), f"robot.yaml key {key!r}")
        return cls(**values)

    @classmethod
    def from_lookup(cls, lookup, robot: RobotConfig | None = None) -> "NodeParams":
        """Every field through `lookup(name, default)` (rospy.get_param or rclpy parameters), the
        defaults being `defaults(robot)`."""
        base = cls.defaults(robot)
        return cls(**{f.name: _typed(f.name, lookup(f.name, getattr(base, f.name)), type(f.default), "ROS parameter") for f in fields(cls)})


def _typed(name: str, value: Any, kind: type, where: str) -> Any:
    if kind is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0"):
            return value.lower() in ("true", "1")
        raise ValueError(f"{where} {name}={value!r}: expected true or false")
    if not isinstance(value, str) or not value:
        raise ValueError(f"{where} {name}={value!r}: expected a topic / frame name")
    return value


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


def sampled_actions_data(decision: Decision, metres_per_unit: float) -> list[float]:
    """The reference /sampled_actions: a leading 0, then the trajectories (N, L, 2) flattened, in the
    policy's normalised units (the Decision holds metres: divided by max_v / frame_rate)."""
    units = np.asarray(decision.trajectories, dtype=np.float64) / float(metres_per_unit)
    return [0.0, *units.astype(np.float32).reshape(-1).tolist()]


def waypoint_data(decision: Decision) -> list[float]:
    """/waypoint: [dx, dy] metres as float32 values (what a Float32MultiArray carries)."""
    return [float(v) for v in np.asarray(decision.waypoint, dtype=np.float32)]


class NavigationNodeCore:
    """What a ROS navigation node does, without ROS: hold the newest frame, decide, command."""

    def __init__(self, navigator: Navigator, params: NodeParams | None = None) -> None:
        self.navigator = navigator
        self.params = params or NodeParams.defaults(navigator.config.robot)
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
            # The float32 values that /waypoint carries: the command equals what the reference
            # pd_controller.py computes from the published message.
            self.controller.update(waypoint_data(decision), now, decision.reached)
        return decision

    def on_pd_tick(self, now: float) -> tuple[float, float]:
        """At pd_rate: (v, w) for the velocity topic."""
        return self.controller.tick(now)

    def sampled_actions(self, decision: Decision) -> list[float]:
        return sampled_actions_data(decision, self.navigator.config.robot.metres_per_unit)


def add_node_arguments(parser: argparse.ArgumentParser) -> None:
    """Command-line arguments shared by the ROS nodes (the model and the goal; topics are ROS params)."""
    parser.add_argument("checkpoint", help="reference-layout checkpoint (.pth/.safetensors), or an ONNX folder with --backend onnx")
    parser.add_argument("--config", help="training YAML / config.yaml with image_size etc. (default: config.yaml next to the checkpoint)")
    parser.add_argument("--backend", choices=("torch", "onnx"), default="torch")
    parser.add_argument("--robot-config", help="reference robot.yaml (max_v, max_w, frame_rate, vel_navi_topic, ...)")
    parser.add_argument("--crop", choices=("4:3", "none"), default="4:3",
                        help="frame preprocessing: 4:3 = the training crop (default); none = resize only, as the reference navigate.py")
    goal = parser.add_mutually_exclusive_group()
    goal.add_argument("--topomap", help="topomap folder to navigate; neither this nor --goal-image: explore")
    goal.add_argument("--goal-image", help="a goal image to navigate to")
    add_navigation_arguments(parser)


def add_topomap_arguments(parser: argparse.ArgumentParser) -> None:
    """The Navigator's topological-map options, with NavigatorConfig's defaults (the reference's), shared by
    the deployment commands and `strnet bench`."""
    defaults = NavigatorConfig()
    parser.add_argument("--radius", type=int, default=defaults.radius,
                        help="topological-map nodes searched on each side of the closest one (the reference's --radius)")
    parser.add_argument("--close-threshold", type=float, default=defaults.close_threshold,
                        help="the subgoal is the node after the closest when the closest one's predicted distance is below "
                             "this (the reference's --close-threshold; inf: always the next node)")
    parser.add_argument("--arrival-threshold", type=float, default=defaults.arrival_threshold,
                        help="arrival also needs the last node's predicted distance below this (default: the reference's "
                             "rule, the last node being the closest)")
    parser.add_argument("--arrival-confirmations", type=int, default=defaults.arrival_confirmations, metavar="N",
                        help="arrival needs its rule to hold at N consecutive decisions (default: the reference's 1)")
    parser.add_argument("--backtrack", type=int, default=defaults.backtrack,
                        help="learned localisation: search no further than this many nodes behind the furthest closest "
                             "node so far (default: the reference's window, --radius behind the closest node)")


def add_navigation_arguments(parser: argparse.ArgumentParser) -> None:
    """The Navigator's options (NavigatorConfig), shared by the ROS nodes, `strnet navigate` and `strnet serve`;
    the defaults are the reference's navigate.py."""
    add_topomap_arguments(parser)
    parser.add_argument("--waypoint", type=int, default=2, help="index of the followed waypoint")
    parser.add_argument("--num-samples", type=int, default=8)
    parser.add_argument("--guidance", type=float, default=1.0,
                        help="classifier-free guidance of the denoiser by the goal (1: none, the reference; strnet and nomad)")
    parser.add_argument("--device", default=None)
    parser.add_argument("--seed", type=int, default=0)


def build_navigator(args: argparse.Namespace):
    """(navigator, goal) from the parsed node / CLI arguments."""
    from strnet.deploy.topomap import Topomap

    if args.backend == "onnx":
        from strnet.deploy.onnx_backend import OnnxBackend

        backend = OnnxBackend(args.checkpoint)
    else:
        from strnet.deploy.backend import TorchBackend
        from strnet.loading import load_policy

        backend = TorchBackend(load_policy(args.checkpoint, args.config), device=args.device)
    config = NavigatorConfig.from_robot_yaml(
        args.robot_config, radius=args.radius, close_threshold=args.close_threshold,
        waypoint_index=args.waypoint, num_samples=args.num_samples, crop=getattr(args, "crop", "4:3"),
        guidance=getattr(args, "guidance", 1.0), arrival_threshold=getattr(args, "arrival_threshold", None),
        backtrack=getattr(args, "backtrack", None), arrival_confirmations=getattr(args, "arrival_confirmations", 1),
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
