"""The ROS nodes' ONNX path with a NaviBridger export (cvae prior: the context frames go to the prior's graphs).

As tests/test_deploy_ros.py does for the other policies: the shared core (ros_common) without ROS, built from the node's
own command-line arguments (`--backend onnx FOLDER`), publishes what a torch-backed core publishes given the same draws;
and the ROS 1 node runs the export against a real rosmaster on loopback (slow). The ROS 2 node has no rclpy here; its
logic is the core.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pytest
import torch

import strnet
from strnet.deploy.backend import TorchBackend
from strnet.deploy.navigator import Navigator
from strnet.deploy.pd_controller import pd_command
from strnet.deploy.ros_common import NavigationNodeCore, NodeParams, add_node_arguments, build_navigator, waypoint_data
from strnet.models import navibridger as nb

from helpers.deploy import frames
from test_deploy_onnx_navibridger import SMALL, TorchDraws, save_run
from helpers.ros import publish_until, ros1_node

pytestmark = [pytest.mark.usefixtures("one_thread"), pytest.mark.slow]  # each needs an ONNX export (about 40 s here)


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    """(policy, ONNX folder) of a small cvae-prior NaviBridger, exported by the CLI from its run folder."""
    from strnet.cli import main

    root = tmp_path_factory.mktemp("ros_nb")
    torch.manual_seed(0)
    policy = strnet.build_policy("navibridger", prior_policy="cvae", **SMALL).eval()
    policy.config.prior_checkpoint = str(nb.save_cvae_checkpoint(policy.prior.module, root / "cvae.pth"))
    run = save_run(policy, root / "run")
    assert main(["export", "onnx", str(run), str(root / "graphs"), "--no-optimize"]) == 0
    return policy, root / "graphs"


def test_node_core_over_the_onnx_export_publishes_what_torch_does(export, tmp_path, monkeypatch):
    policy, folder = export
    robot_yaml = tmp_path / "robot.yaml"
    robot_yaml.write_text("max_v: 0.2\nmax_w: 0.4\nframe_rate: 4\n")
    parser = argparse.ArgumentParser()
    add_node_arguments(parser)
    args = parser.parse_args([str(folder), "--backend", "onnx", "--num-samples", "3", "--robot-config", str(robot_yaml)])
    navigator, goal = build_navigator(args)
    assert goal is None and navigator.task == "explore" and navigator.backend.name == "onnx"
    assert navigator.backend.arch == "navibridger" and navigator.backend.sampling_reads_frames
    # The same draws on both sides (torch's), so the published values can be compared.
    monkeypatch.setattr(navigator.backend, "make_generator", lambda seed: TorchDraws(seed))
    navigator.reset(None, seed=0)
    torch_navigator = Navigator(TorchBackend(policy), navigator.config, seed=0)
    torch_navigator.reset(None)
    cores = {"onnx": NavigationNodeCore(navigator, NodeParams()), "torch": NavigationNodeCore(torch_navigator, NodeParams())}
    published = {name: [] for name in cores}
    for t, frame in enumerate(frames(5, seed=5)):
        for name, core in cores.items():
            core.on_image(frame)
            decision = core.on_control_tick(float(t))
            assert decision.ready == (t >= 2)  # context_size 2: ready once three frames came
            if decision.ready:
                published[name].append((waypoint_data(decision), core.sampled_actions(decision), core.on_pd_tick(t + 0.1)))
    assert len(published["onnx"]) == 3
    for (wp_onnx, actions_onnx, cmd_onnx), (wp_torch, actions_torch, cmd_torch) in zip(published["onnx"], published["torch"]):
        assert len(actions_onnx) == 1 + 3 * 8 * 2 and actions_onnx[0] == 0
        np.testing.assert_allclose(actions_onnx, actions_torch, atol=1e-4)
        np.testing.assert_allclose(wp_onnx, wp_torch, atol=1e-5)
        np.testing.assert_allclose(cmd_onnx, cmd_torch, atol=1e-4)
        assert cmd_onnx == pd_command(wp_onnx, 0.2, 0.4, 0.25)
    # The frames reach the cvae prior: other frames, other trajectories from the same draws.
    assert not np.allclose(published["onnx"][0][1], published["onnx"][-1][1])


def test_ros1_node_runs_the_onnx_export_against_real_master(export, tmp_path):
    _, folder = export
    node_args = [str(folder), "--backend", "onnx", "--num-samples", "2", "__name:=strnet_nb_under_test",
                 "_image_topic:=/camera/image_raw"]
    with ros1_node(tmp_path, node_args) as node:
        import rospy
        from std_msgs.msg import Float32MultiArray

        received: dict[str, list] = {"waypoint": [], "actions": []}
        rospy.Subscriber("/waypoint", Float32MultiArray, lambda m: received["waypoint"].append(list(m.data)))
        rospy.Subscriber("/sampled_actions", Float32MultiArray, lambda m: received["actions"].append(list(m.data)))
        publish_until(node, "/camera/image_raw", frames(6, seed=4), lambda: bool(received["waypoint"] and received["actions"]))
        assert received["waypoint"], "no /waypoint message within 120 s"
        assert received["actions"] and len(received["actions"][0]) == 1 + 2 * 8 * 2
        assert np.isfinite(received["actions"][0]).all() and np.isfinite(received["waypoint"][0]).all()
        # The followed waypoint (sample 0, index 2) in metres: normalised units times the reference robot's 0.2 / 4.
        followed = [np.asarray(a[1:]).reshape(2, 8, 2)[0, 2] * 0.05 for a in received["actions"]]
        time.sleep(0.5)
        assert any(np.allclose(f, w, rtol=1e-5, atol=1e-7) for f in followed for w in received["waypoint"])
