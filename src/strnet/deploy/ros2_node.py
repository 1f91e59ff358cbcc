"""ROS 2 (rclpy) adapter of the navigation loop: `python -m strnet.deploy.ros2_node CKPT [--topomap DIR]`.

The same parameters and topics as the ROS 1 node (ros1_node.py; declared as node parameters:
image_topic, compressed, waypoint_topic, sampled_actions_topic, reached_goal_topic, cmd_vel_topic,
path_topic, base_frame, defaulting to robot.yaml's names and then the reference ones), plus a nav_msgs/Path of the followed trajectory on `path_topic` in
`base_frame`. All logic is ros_common.NavigationNodeCore, which the test suite exercises; this file
only converts messages.

Not run in strnet's CI: rclpy is neither in Debian bookworm nor on PyPI (install ROS 2 Humble/Jazzy and
source its setup script). Only this adapter imports rclpy.
"""

from __future__ import annotations

import argparse
import sys

from strnet.deploy.ros_common import NavigationNodeCore, NodeParams, add_node_arguments, build_navigator, image_payload_to_rgb, waypoint_data


def _import_rclpy():
    try:
        import rclpy
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Path
        from rclpy.node import Node
        from sensor_msgs.msg import CompressedImage, Image
        from std_msgs.msg import Bool, Float32MultiArray
    except ImportError as error:
        raise RuntimeError(f"the ROS 2 node needs rclpy and the message packages ({error}); source your ROS 2 setup.bash") from None
    return rclpy, Node, PoseStamped, Twist, Path, CompressedImage, Image, Bool, Float32MultiArray


def make_node(core_factory, node_name: str = "strnet_navigate", defaults: NodeParams | None = None):
    """Build the rclpy node; `core_factory(lookup)` receives the parameter lookup and returns the core.
    `defaults`: the parameters' values when not set (`NodeParams.defaults(robot)`)."""
    defaults = defaults or NodeParams()
    rclpy, Node, PoseStamped, Twist, Path, CompressedImage, Image, Bool, Float32MultiArray = _import_rclpy()

    class Ros2NavigationNode(Node):
        def __init__(self) -> None:
            super().__init__(node_name)
            for name, default in defaults.__dict__.items():
                self.declare_parameter(name, default)
            self.core: NavigationNodeCore = core_factory(lambda name, default: self.get_parameter(name).value)
            params = self.core.params
            if params.compressed:
                self.create_subscription(CompressedImage, params.image_topic, lambda m: self.core.on_image(bytes(m.data)), 1)
            else:
                self.create_subscription(Image, params.image_topic, self._on_image, 1)
            self.waypoint_pub = self.create_publisher(Float32MultiArray, params.waypoint_topic, 1)
            self.actions_pub = self.create_publisher(Float32MultiArray, params.sampled_actions_topic, 1)
            self.reached_pub = self.create_publisher(Bool, params.reached_goal_topic, 1)
            self.cmd_pub = self.create_publisher(Twist, params.cmd_vel_topic, 1)
            self.path_pub = self.create_publisher(Path, params.path_topic, 1)
            robot = self.core.navigator.config.robot
            self.create_timer(1.0 / robot.frame_rate, self._on_control)
            self.create_timer(1.0 / robot.pd_rate, self._on_pd)

        def _now(self) -> float:
            return self.get_clock().now().nanoseconds * 1e-9

        def _on_image(self, msg) -> None:
            try:
                self.core.on_image(image_payload_to_rgb(msg.encoding, msg.height, msg.width, msg.step, bytes(msg.data)))
            except ValueError as error:
                self.get_logger().warning(f"dropped an image: {error}", throttle_duration_sec=5.0)

        def _on_control(self) -> None:
            try:
                decision = self.core.on_control_tick(self._now())
            except ValueError as error:
                self.get_logger().warning(f"control step failed: {error}", throttle_duration_sec=5.0)
                return
            if decision is None or not decision.ready:
                return
            self.waypoint_pub.publish(Float32MultiArray(data=waypoint_data(decision)))
            self.actions_pub.publish(Float32MultiArray(data=self.core.sampled_actions(decision)))
            self.reached_pub.publish(Bool(data=bool(decision.reached)))
            path = Path()
            path.header.frame_id = self.core.params.base_frame
            path.header.stamp = self.get_clock().now().to_msg()
            for x, y in decision.trajectories[0]:
                pose = PoseStamped()
                pose.header = path.header
                pose.pose.position.x, pose.pose.position.y = float(x), float(y)
                pose.pose.orientation.w = 1.0
                path.poses.append(pose)
            self.path_pub.publish(path)

        def _on_pd(self) -> None:
            v, w = self.core.on_pd_tick(self._now())
            twist = Twist()
            twist.linear.x, twist.angular.z = v, w
            self.cmd_pub.publish(twist)

    return rclpy, Ros2NavigationNode()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="strnet-ros2-node", description=__doc__.splitlines()[0])
    add_node_arguments(parser)
    parser.add_argument("--node-name", default="strnet_navigate")
    rclpy = _import_rclpy()[0]
    rclpy.init(args=sys.argv if argv is None else None)
    from rclpy.utilities import remove_ros_args

    args = parser.parse_args(remove_ros_args(sys.argv)[1:] if argv is None else argv)
    navigator, _ = build_navigator(args)
    robot = navigator.config.robot
    _, node = make_node(lambda lookup: NavigationNodeCore(navigator, NodeParams.from_lookup(lookup, robot)), args.node_name,
                        NodeParams.defaults(robot))
    try:
        rclpy.spin(node)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
