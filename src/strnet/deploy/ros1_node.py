"""ROS 1 (rospy) adapter of the navigation loop: `python -m strnet.deploy.ros1_node CKPT [--topomap DIR]`.

All logic lives in ros_common.NavigationNodeCore (tested without ROS); this module only moves values
between rospy and the core. Topics are private parameters (`~image_topic`, `~waypoint_topic`,
`~sampled_actions_topic`, `~reached_goal_topic`, `~cmd_vel_topic`, `~compressed`); unset, they come
from `--robot-config` (the velocity topic from its `vel_navi_topic`), else the reference names. A
control timer at the robot's frame_rate steps the Navigator on the newest frame and publishes
/waypoint, /sampled_actions and /topoplan/reached_goal; a PD timer at pd_rate publishes the velocity
(geometry_msgs/Twist), by default on /cmd_vel_mux/input/navi as the reference pd_controller.py does,
so it replaces both reference nodes (navigate.py and pd_controller.py).

rospy comes from the system (Debian bookworm: python3-rospy, python3-std-msgs, python3-sensor-msgs,
python3-geometry-msgs, python3-nav-msgs); a virtual environment reaches it through
`--system-site-packages` or a .pth line with /usr/lib/python3/dist-packages. numpy_msg is not used.
"""

from __future__ import annotations

import argparse
import sys

from strnet.deploy.ros_common import NavigationNodeCore, NodeParams, add_node_arguments, build_navigator, image_payload_to_rgb, waypoint_data


def _import_rospy():
    try:
        import rospy
        from geometry_msgs.msg import Twist
        from sensor_msgs.msg import CompressedImage, Image
        from std_msgs.msg import Bool, Float32MultiArray
    except ImportError as error:
        raise RuntimeError(
            f"the ROS 1 node needs rospy and the message packages ({error}); on Debian: apt-get install python3-rospy "
            "python3-std-msgs python3-sensor-msgs python3-geometry-msgs, and make /usr/lib/python3/dist-packages "
            "visible to this Python (venv --system-site-packages or a .pth file)"
        ) from None
    return rospy, Twist, Image, CompressedImage, Bool, Float32MultiArray


class Ros1NavigationNode:
    """Subscribes the camera, publishes waypoint / sampled actions / reached flag / cmd_vel."""

    def __init__(self, core: NavigationNodeCore) -> None:
        rospy, Twist, Image, CompressedImage, Bool, Float32MultiArray = _import_rospy()
        self.rospy, self.Twist, self.Bool, self.Float32MultiArray = rospy, Twist, Bool, Float32MultiArray
        self.core = core
        params = core.params
        if params.compressed:
            self.image_sub = rospy.Subscriber(params.image_topic, CompressedImage, self._on_compressed, queue_size=1)
        else:
            self.image_sub = rospy.Subscriber(params.image_topic, Image, self._on_image, queue_size=1)
        self.waypoint_pub = rospy.Publisher(params.waypoint_topic, Float32MultiArray, queue_size=1)
        self.actions_pub = rospy.Publisher(params.sampled_actions_topic, Float32MultiArray, queue_size=1)
        self.reached_pub = rospy.Publisher(params.reached_goal_topic, Bool, queue_size=1)
        self.cmd_pub = rospy.Publisher(params.cmd_vel_topic, Twist, queue_size=1)
        robot = core.navigator.config.robot
        self.control_timer = rospy.Timer(rospy.Duration(1.0 / robot.frame_rate), self._on_control)
        self.pd_timer = rospy.Timer(rospy.Duration(1.0 / robot.pd_rate), self._on_pd)

    def _on_image(self, msg) -> None:
        try:
            self.core.on_image(image_payload_to_rgb(msg.encoding, msg.height, msg.width, msg.step, msg.data))
        except ValueError as error:
            self.rospy.logwarn_throttle(5.0, f"strnet: dropped an image: {error}")

    def _on_compressed(self, msg) -> None:
        self.core.on_image(bytes(msg.data))

    def _on_control(self, event) -> None:
        try:
            decision = self.core.on_control_tick(self.rospy.get_time())
        except ValueError as error:
            self.rospy.logwarn_throttle(5.0, f"strnet: control step failed: {error}")
            return
        if decision is None or not decision.ready:
            return
        self.waypoint_pub.publish(self.Float32MultiArray(data=waypoint_data(decision)))
        self.actions_pub.publish(self.Float32MultiArray(data=self.core.sampled_actions(decision)))
        self.reached_pub.publish(self.Bool(data=bool(decision.reached)))

    def _on_pd(self, event) -> None:
        v, w = self.core.on_pd_tick(self.rospy.get_time())
        twist = self.Twist()
        twist.linear.x, twist.angular.z = v, w
        self.cmd_pub.publish(twist)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="strnet-ros1-node", description=__doc__.splitlines()[0])
    add_node_arguments(parser)
    parser.add_argument("--node-name", default="strnet_navigate")
    rospy = _import_rospy()[0]
    args = parser.parse_args(rospy.myargv(sys.argv)[1:] if argv is None else argv)
    rospy.init_node(args.node_name)
    navigator, _ = build_navigator(args)
    params = NodeParams.from_lookup(lambda name, default: rospy.get_param("~" + name, default), navigator.config.robot)
    Ros1NavigationNode(NavigationNodeCore(navigator, params))
    rospy.loginfo(f"strnet: {navigator.backend.arch} navigating ({navigator.task}), camera {params.image_topic}")
    rospy.spin()
    return 0


if __name__ == "__main__":
    sys.exit(main())
