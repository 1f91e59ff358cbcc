"""ROS adapters: the shared core without ROS, and the ROS 1 node against a real rosmaster on loopback.

The ROS 1 packages come from Debian bookworm (python3-rospy, python3-rosmaster, python3-std-msgs,
python3-sensor-msgs, python3-geometry-msgs, python3-nav-msgs; scripts/setup.sh installs them); the venv
reaches them by appending /usr/lib/python3/dist-packages to sys.path (after the venv's own packages,
so its NumPy wins). The ROS 2 node cannot run here (no rclpy in Debian or PyPI); all its logic is the
core tested below.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from strnet.deploy.backend import TorchBackend
from strnet.deploy.navigator import Navigator, NavigatorConfig
from strnet.deploy.pd_controller import pd_command
from strnet.deploy.robot_config import RobotConfig
from strnet.deploy.ros_common import NavigationNodeCore, NodeParams, image_payload_to_rgb, rgb_to_image_payload, waypoint_data
from helpers.deploy import frames, save_checkpoint, tiny_policy
from helpers.ros import publish_until, ros1_node

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: torch on one thread in this module

def test_image_payload_decoding():
    rgb = frames(1, size=(4, 5))[0]
    payload = rgb_to_image_payload(rgb)
    np.testing.assert_array_equal(image_payload_to_rgb(payload["encoding"], 4, 5, payload["step"], payload["data"]), rgb)
    bgr_padded = np.zeros((4, 16 + 4), dtype=np.uint8)  # rows padded to 20 bytes (step > width * 3)
    bgr_padded[:, :15] = rgb[..., ::-1].reshape(4, 15)
    np.testing.assert_array_equal(image_payload_to_rgb("bgr8", 4, 5, 20, bgr_padded.tobytes()), rgb)
    mono = image_payload_to_rgb("mono8", 2, 2, 2, bytes([1, 2, 3, 4]))
    assert mono.shape == (2, 2, 3) and mono[1, 1].tolist() == [4, 4, 4]
    with pytest.raises(ValueError, match="too short"):
        image_payload_to_rgb("rgb8", 4, 5, 15, b"\x00" * 10)
    with pytest.raises(ValueError, match="not supported"):
        image_payload_to_rgb("32FC1", 4, 5, 20, b"\x00" * 80)


def test_topic_names_from_robot_yaml(tmp_path):
    # No robot.yaml: the reference names, the velocity on the reference mux input.
    assert NodeParams.defaults() == NodeParams() and NodeParams().cmd_vel_topic == "/cmd_vel_mux/input/navi"
    path = tmp_path / "robot.yaml"
    path.write_text("max_v: 0.2\nmax_w: 0.4\nframe_rate: 4\nvel_navi_topic: /mux/navi\nvel_teleop_topic: /mux/teleop\n"
                    "image_topic: /front/image_raw\ncompressed: true\n")
    robot = RobotConfig.from_yaml(path)
    params = NodeParams.defaults(robot)
    assert (params.cmd_vel_topic, params.image_topic, params.compressed, params.waypoint_topic) == ("/mux/navi", "/front/image_raw", True, "/waypoint")
    # A ROS parameter that is set wins over robot.yaml.
    params = NodeParams.from_lookup(lambda name, default: "/cam" if name == "image_topic" else default, robot)
    assert params.image_topic == "/cam" and params.cmd_vel_topic == "/mux/navi"
    path.write_text("vel_navi_topic: 3\n")
    with pytest.raises(ValueError, match="vel_navi_topic"):
        NodeParams.defaults(RobotConfig.from_yaml(path))


def test_core_ticks_and_params():
    params = NodeParams.from_lookup(lambda name, default: "/cam" if name == "image_topic" else default)
    assert params.image_topic == "/cam" and params.waypoint_topic == "/waypoint" and params.reached_goal_topic == "/topoplan/reached_goal"
    robot = RobotConfig(max_v=0.3, frame_rate=5, waypoint_timeout=1.0)
    navigator = Navigator(TorchBackend(tiny_policy("nomad")), NavigatorConfig(num_samples=2, robot=robot))
    core = NavigationNodeCore(navigator, params)
    assert core.on_control_tick(0.0) is None  # no frame yet
    for t, frame in enumerate(frames(3)):
        core.on_image(frame)
        decision = core.on_control_tick(float(t))
    assert core.on_control_tick(3.0) is None  # no new frame since the last tick
    # /sampled_actions: a leading 0, then normalised units (the reference's); /waypoint is metres.
    actions = np.asarray(core.sampled_actions(decision))
    assert actions.shape == (1 + 2 * 8 * 2,) and actions[0] == 0
    np.testing.assert_allclose(actions[1:].reshape(2, 8, 2) * robot.metres_per_unit, decision.trajectories, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(waypoint_data(decision), actions[1:].reshape(2, 8, 2)[0, 2] * 0.06, rtol=1e-6)
    v, w = core.on_pd_tick(2.5)
    assert (v, w) == core.controller.command(waypoint_data(decision))  # the command of the published float32 waypoint
    assert core.on_pd_tick(3.5) == (0.0, 0.0)  # waypoint older than the timeout


@pytest.mark.slow
def test_ros1_node_against_real_master(tmp_path):
    checkpoint = save_checkpoint(tiny_policy("strnet"), tmp_path / "ckpt")
    robot_yaml = tmp_path / "robot.yaml"  # the reference file's keys; its velocity topic must be used
    robot_yaml.write_text("max_v: 0.2\nmax_w: 0.4\nframe_rate: 4\ngraph_rate: 0.3333\nvel_teleop_topic: /cmd_vel_mux/input/teleop\n"
                          "vel_navi_topic: /robot/navi\nvel_recovery_topic: /cmd_vel_mux/input/recovery\n")
    node_args = [str(checkpoint), "--num-samples", "4", "--robot-config", str(robot_yaml), "__name:=strnet_under_test",
                 "_image_topic:=/camera/image_raw"]
    with ros1_node(tmp_path, node_args) as node:
        import rospy
        from geometry_msgs.msg import Twist
        from std_msgs.msg import Bool, Float32MultiArray

        received: dict[str, list] = {"waypoint": [], "twist": [], "actions": [], "reached": []}
        rospy.Subscriber("/waypoint", Float32MultiArray, lambda m: received["waypoint"].append(list(m.data)))
        rospy.Subscriber("/sampled_actions", Float32MultiArray, lambda m: received["actions"].append(list(m.data)))
        rospy.Subscriber("/topoplan/reached_goal", Bool, lambda m: received["reached"].append(m.data))
        rospy.Subscriber("/robot/navi", Twist, lambda m: received["twist"].append((m.linear.x, m.angular.z)))
        publish_until(node, "/camera/image_raw", frames(8, seed=3), lambda: bool(received["waypoint"] and any(v != 0 or w != 0 for v, w in received["twist"])))
        assert received["waypoint"], "no /waypoint message within 120 s"
        assert len(received["waypoint"][0]) == 2 and np.isfinite(received["waypoint"][0]).all()
        assert received["actions"] and len(received["actions"][0]) == 1 + 4 * 8 * 2
        # /sampled_actions in normalised units: the followed waypoint (sample 0, index 2) times max_v / frame_rate.
        followed = [np.asarray(a[1:]).reshape(4, 8, 2)[0, 2] * 0.05 for a in received["actions"]]
        assert any(np.allclose(f, received["waypoint"][0], rtol=1e-5, atol=1e-7) for f in followed)
        assert received["reached"] and received["reached"][0] is False  # exploring: never reached
        moving = [(v, w) for v, w in received["twist"] if v != 0 or w != 0]
        assert moving, f"cmd_vel only carried zero commands: {received['twist'][:5]}"
        v, w = moving[0]
        assert 0 <= v <= 0.2 + 1e-9 and abs(w) <= 0.4 + 1e-9  # robot.yaml: max_v 0.2, max_w 0.4
        # The command is the reference PD law of a published /waypoint (late messages: wait a little).
        time.sleep(0.5)
        assert moving[0] in {pd_command(wp, 0.2, 0.4, 0.25) for wp in received["waypoint"]}
