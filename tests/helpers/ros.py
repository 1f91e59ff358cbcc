"""A real ROS 1 graph on loopback for the node tests: a rosmaster and the strnet ROS 1 node.

The ROS 1 packages come from Debian (scripts/setup.sh installs them); the venv reaches them by appending
/usr/lib/python3/dist-packages to sys.path, after its own packages, so that its NumPy wins.
"""

from __future__ import annotations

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


@contextlib.contextmanager
def ros1_node(tmp_path: Path, node_args: list[str]) -> Iterator[subprocess.Popen]:
    """Start a rosmaster on a free port and `strnet.deploy.ros1_node` with `node_args`; yield the node.

    This process's environment points at the master and rospy is importable, so the test can
    `rospy.init_node` and talk to the node. Both processes are stopped (and rospy shut down) at exit.
    """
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
    launcher = f"import sys; sys.path.append({DIST_PACKAGES!r}); from strnet.deploy.ros1_node import main; sys.exit(main())"
    node = subprocess.Popen([sys.executable, "-c", launcher, *node_args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    try:
        yield node
    finally:
        rospy.signal_shutdown("test finished")
        for process in (node, master):
            _stop(process)
