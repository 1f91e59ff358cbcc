"""ROS adapters: the shared core without ROS, and the ROS 1 node against a real rosmaster on loopback.

The ROS 1 packages come from Debian bookworm (python3-rospy, python3-rosmaster, python3-std-msgs,
python3-sensor-msgs, python3-geometry-msgs, python3-nav-msgs; scripts/setup.sh installs them); the venv
reaches them by appending /usr/lib/python3/dist-packages to sys.path (after the venv's own packages,
so its NumPy wins). The ROS 2 node cannot run here (no rclpy in Debian or PyPI); all its logic is the
core tested below.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from strnet.deploy.backend import TorchBackend
from strnet.deploy.navigator import Navigator, NavigatorConfig
from strnet.deploy.robot_config import RobotConfig
from strnet.deploy.ros_common import NavigationNodeCore, NodeParams, image_payload_to_rgb, rgb_to_image_payload, sampled_actions_data
from test_deploy_support import frames, one_thread, save_checkpoint, tiny_policy  # noqa: F401 (autouse fixture)

DIST_PACKAGES = "/usr/lib/python3/dist-packages"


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


def test_core_ticks_and_params():
    params = NodeParams.from_lookup(lambda name, default: "/cam" if name == "image_topic" else default)
    assert params.image_topic == "/cam" and params.waypoint_topic == "/waypoint" and params.reached_goal_topic == "/topoplan/reached_goal"
    navigator = Navigator(TorchBackend(tiny_policy("nomad")), NavigatorConfig(num_samples=2, robot=RobotConfig(waypoint_timeout=1.0)))
    core = NavigationNodeCore(navigator, params)
    assert core.on_control_tick(0.0) is None  # no frame yet
    for t, frame in enumerate(frames(3)):
        core.on_image(frame)
        decision = core.on_control_tick(float(t))
    assert core.on_control_tick(3.0) is None  # no new frame since the last tick
    assert decision.ready and len(sampled_actions_data(decision)) == 1 + 2 * 8 * 2
    v, w = core.on_pd_tick(2.5)
    assert (v, w) == core.controller.command(decision.waypoint)
    assert core.on_pd_tick(3.5) == (0.0, 0.0)  # waypoint older than the timeout


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_port(port: int, process: subprocess.Popen, timeout: float = 60.0) -> None:
    """Block until the master accepts connections (it takes seconds to start on a busy machine)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        assert process.poll() is None, f"rosmaster exited with code {process.returncode}"
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise AssertionError(f"rosmaster did not listen on port {port} within {timeout} s")


def test_ros1_node_against_real_master(tmp_path):
    if DIST_PACKAGES not in sys.path:
        sys.path.append(DIST_PACKAGES)
    import rospy
    from geometry_msgs.msg import Twist
    from sensor_msgs.msg import Image
    from std_msgs.msg import Bool, Float32MultiArray

    port = _free_port()
    env = {**os.environ, "ROS_MASTER_URI": f"http://127.0.0.1:{port}", "ROS_IP": "127.0.0.1", "ROS_HOME": str(tmp_path),
           "ROS_LOG_DIR": str(tmp_path / "log"), "OMP_NUM_THREADS": "1"}
    os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOME", "ROS_LOG_DIR")})
    checkpoint = save_checkpoint(tiny_policy("strnet"), tmp_path / "ckpt")
    master = subprocess.Popen(["/usr/bin/python3", "/usr/bin/rosmaster", "--core", "-p", str(port)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for_port(port, master)
    except AssertionError:
        master.kill()
        raise
    launcher = f"import sys; sys.path.append({DIST_PACKAGES!r}); from strnet.deploy.ros1_node import main; sys.exit(main())"
    node = subprocess.Popen(
        [sys.executable, "-c", launcher, str(checkpoint), "--num-samples", "4", "__name:=strnet_under_test",
         "_image_topic:=/camera/image_raw", "_cmd_vel_topic:=/robot/cmd_vel"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )
    received: dict[str, list] = {"waypoint": [], "twist": [], "actions": [], "reached": []}
    try:
        rospy.init_node("strnet_camera_test", anonymous=True, disable_signals=True)
        camera = rospy.Publisher("/camera/image_raw", Image, queue_size=1)
        rospy.Subscriber("/waypoint", Float32MultiArray, lambda m: received["waypoint"].append(list(m.data)))
        rospy.Subscriber("/sampled_actions", Float32MultiArray, lambda m: received["actions"].append(list(m.data)))
        rospy.Subscriber("/topoplan/reached_goal", Bool, lambda m: received["reached"].append(m.data))
        rospy.Subscriber("/robot/cmd_vel", Twist, lambda m: received["twist"].append((m.linear.x, m.angular.z)))
        deadline = time.time() + 120
        images = frames(8, seed=3)
        k = 0
        while time.time() < deadline and not (received["waypoint"] and any(v != 0 or w != 0 for v, w in received["twist"])):
            assert node.poll() is None, node.stdout.read().decode(errors="replace")
            msg = Image(**rgb_to_image_payload(images[k % len(images)]))
            msg.header.stamp = rospy.Time.now()
            camera.publish(msg)
            k += 1
            time.sleep(0.1)
        assert received["waypoint"], "no /waypoint message within 120 s"
        assert len(received["waypoint"][0]) == 2 and np.isfinite(received["waypoint"][0]).all()
        assert received["actions"] and len(received["actions"][0]) == 1 + 4 * 8 * 2
        assert received["reached"] and received["reached"][0] is False  # exploring: never reached
        moving = [(v, w) for v, w in received["twist"] if v != 0 or w != 0]
        assert moving, f"cmd_vel only carried zero commands: {received['twist'][:5]}"
        v, w = moving[0]
        assert 0 <= v <= 0.2 + 1e-9 and abs(w) <= 0.4 + 1e-9  # robot.yaml defaults: max_v 0.2, max_w 0.4
    finally:
        rospy.signal_shutdown("test finished")
        for process in (node, master):
            process.terminate()
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
