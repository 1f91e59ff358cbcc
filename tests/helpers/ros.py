"""A real ROS 1 graph on loopback for the node tests: a rosmaster and the strnet ROS 1 node.

The ROS 1 packages come from Debian (scripts/setup.sh installs them); the venv reaches them by appending
/usr/lib/python3/dist-packages to sys.path, after its own packages, so that its NumPy wins.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

DIST_PACKAGES = "/usr/lib/python3/dist-packages"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, process: subprocess.Popen, timeout: float = 60.0) -> None:
    """Block until the master accepts connections (it takes seconds to start on a busy machine)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        assert process.poll() is None, f"rosmaster exited with code {process.returncode}"
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise AssertionError(f"rosmaster did not listen on port {port} within {timeout} s")


def _stop(process: subprocess.Popen) -> None:
    process.terminate()
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()


_MASTER: dict[str, object] = {}


def _master(tmp_path: Path) -> dict[str, str]:
    """One rosmaster per test process (rospy can join one graph per process), this process joined to it."""
    if _MASTER:
        return _MASTER["env"]  # type: ignore[return-value]
    if DIST_PACKAGES not in sys.path:
        sys.path.append(DIST_PACKAGES)
    import rospy

    port = free_port()
    env = {**os.environ, "ROS_MASTER_URI": f"http://127.0.0.1:{port}", "ROS_IP": "127.0.0.1", "ROS_HOME": str(tmp_path),
           "ROS_LOG_DIR": str(tmp_path / "log"), "OMP_NUM_THREADS": "1"}
    os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOME", "ROS_LOG_DIR")})
    master = subprocess.Popen(["/usr/bin/python3", "/usr/bin/rosmaster", "--core", "-p", str(port)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for_port(port, master)
    except AssertionError:
        master.kill()
        raise
    rospy.init_node("strnet_test_client", anonymous=True, disable_signals=True)

    def stop() -> None:
        rospy.signal_shutdown("tests finished")
        _stop(master)

    atexit.register(stop)
    _MASTER.update(env=env, master=master)
    return env


@contextlib.contextmanager
def ros1_node(tmp_path: Path, node_args: list[str]) -> Iterator[subprocess.Popen]:
    """Start `strnet.deploy.ros1_node` with `node_args` against this process's rosmaster; yield the node.

    The first call starts the master and joins this process to it (`rospy.init_node`), so the test can
    publish and subscribe with rospy right away. The node is stopped at exit; the master at process exit.
    """
    env = _master(tmp_path)
    launcher = f"import sys; sys.path.append({DIST_PACKAGES!r}); from strnet.deploy.ros1_node import main; sys.exit(main())"
    node = subprocess.Popen([sys.executable, "-c", launcher, *node_args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    try:
        yield node
    finally:
        _stop(node)


def publish_until(node: subprocess.Popen, topic: str, images, done, timeout: float = 120.0) -> None:
    """Publish `images` (RGB arrays, in turn) as sensor_msgs/Image on `topic` at 10 Hz until `done()` or `timeout`.

    Fails with the node's output if the node exits meanwhile.
    """
    import rospy
    from sensor_msgs.msg import Image

    from strnet.deploy.ros_common import rgb_to_image_payload

    camera = rospy.Publisher(topic, Image, queue_size=1)
    deadline = time.time() + timeout
    k = 0
    while time.time() < deadline and not done():
        assert node.poll() is None, node.stdout.read().decode(errors="replace")
        msg = Image(**rgb_to_image_payload(images[k % len(images)]))
        msg.header.stamp = rospy.Time.now()
        camera.publish(msg)
        k += 1
        time.sleep(0.1)
