"""Deployment: topological maps, the navigation / exploration loop, controllers, servers, ROS, ONNX.

Everything here is framework-free except the thin adapters (`server`, `ros1_node`, `ros2_node`), and
the heavy parts (PyTorch, onnxruntime, ROS) are imported inside the functions that need them, so
`import strnet.deploy` stays light. docs/design.md ("Deployment") gives the reference semantics
that `Navigator` follows.

    topomap = Topomap.load("topomaps/lab")
    navigator = Navigator(TorchBackend(policy), NavigatorConfig.from_robot_yaml("robot.yaml"))
    navigator.reset(topomap)              # or a goal image, or None to explore
    decision = navigator.step(frame)      # waypoint, sampled trajectories, distances, subgoal, reached
    v, w = PDController(navigator.config.robot).command(decision.waypoint)
"""

from __future__ import annotations

from strnet.lazy import lazy_getattr

_LAZY = {
    "RobotConfig": "strnet.deploy.robot_config",
    "Topomap": "strnet.deploy.topomap",
    "select_nodes": "strnet.deploy.topomap",
    "FrameFeatureCache": "strnet.deploy.feature_cache",
    "TorchBackend": "strnet.deploy.backend",
    "load_policy": "strnet.loading",
    "Navigator": "strnet.deploy.navigator",
    "NavigatorConfig": "strnet.deploy.navigator",
    "Decision": "strnet.deploy.navigator",
    "PDController": "strnet.deploy.pd_controller",
    "pd_command": "strnet.deploy.pd_controller",
    "CameraModel": "strnet.deploy.projection",
    "project_ground_points": "strnet.deploy.projection",
    "draw_overlay": "strnet.deploy.overlay",
    "export_onnx": "strnet.deploy.onnx_export",
    "OnnxBackend": "strnet.deploy.onnx_backend",
    "PolicyServer": "strnet.deploy.navdp_server",
}

__all__ = sorted(_LAZY)


__getattr__ = lazy_getattr(__name__, _LAZY)
