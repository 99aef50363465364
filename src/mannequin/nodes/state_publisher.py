"""``state_publisher``: the robot's TF from its joint states (robot_state_publisher's job, for
machines without it; the same topics and QoS, so RViz and tf2 see no difference).

* pub ``/robot_description`` (std_msgs/String, reliable, transient local): the URDF, the
  parameter ``robot_description``, or when that is empty the one generated from the configured
  robot.yaml and hardware.yaml (:func:`mannequin.design.urdf.urdf_from_config`);
* pub ``/tf_static`` (tf2_msgs/TFMessage, transient local): every fixed joint once (the actuator
  housings on their platforms, ``mannequin_base`` -> the scanner's frame);
* sub the ``joint_state_topics`` (sensor_msgs/JointState; ``/actuators/joint_states``,
  ``/platforms/joint_states``), pub ``/tf``: the moving joints of each message, stamped with
  it, at most ``publish_frequency`` times a second per topic.

The transforms are computed by :mod:`mannequin.design.urdf` (ROS-free); this node adapts messages.
"""

from __future__ import annotations

import math
import sys
import time

from geometry_msgs.msg import TransformStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from mannequin.design.urdf import MOVING_TYPES, fixed_transforms, moving_transforms, urdf_joints
from mannequin.nodes import latched_qos, run_node

PARAMS = {
    "robot_description": ("", "URDF text; empty = generated from the configured robot.yaml and hardware.yaml"),
    "joint_state_topics": (
        ["/actuators/joint_states", "/platforms/joint_states"],
        "sensor_msgs/JointState topics whose joints move the TF frames",
    ),
    "publish_frequency": (20.0, "most /tf messages a second per joint-state topic [Hz]; 0 = one per joint state"),
}
TF_QOS_DEPTH = 100  # tf2_ros' dynamic broadcaster's depth


def transform_message(t, stamp) -> TransformStamped:
    """A :class:`mannequin.design.urdf.Transform` as a TransformStamped at ``stamp``."""
    msg = TransformStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = t.parent
    msg.child_frame_id = t.child
    msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z = t.translation
    r = msg.transform.rotation
    r.x, r.y, r.z, r.w = t.rotation_xyzw
    return msg


class StatePublisher(Node):
    def __init__(self, node_name: str = "state_publisher", **kwargs):
        super().__init__(node_name, **kwargs)
        for name, (default, description) in PARAMS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=description, read_only=True))
        urdf = self.get_parameter("robot_description").value
        if not urdf:
            from mannequin.design.urdf import urdf_from_config

            urdf, _ = urdf_from_config()
        self.joints = urdf_joints(urdf)
        self.moving = {j.name for j in self.joints if j.type in MOVING_TYPES}
        rate = float(self.get_parameter("publish_frequency").value)
        if not (rate >= 0 and math.isfinite(rate)):
            raise ValueError(f"publish_frequency must be >= 0 and finite, got {rate}")
        self.min_period_s = 1.0 / rate if rate > 0 else 0.0
        self.description_pub = self.create_publisher(String, "/robot_description", latched_qos())
        self.static_pub = self.create_publisher(TFMessage, "/tf_static", latched_qos())
        self.tf_pub = self.create_publisher(TFMessage, "/tf", TF_QOS_DEPTH)
        self.description_pub.publish(String(data=urdf))
        now = self.get_clock().now().to_msg()
        statics = fixed_transforms(self.joints)
        self.static_pub.publish(TFMessage(transforms=[transform_message(t, now) for t in statics]))
        self._last_publish: dict[str, float] = {}
        topics = list(self.get_parameter("joint_state_topics").value)
        for topic in topics:
            self.create_subscription(JointState, topic, lambda msg, topic=topic: self._on_joint_state(topic, msg), 10)
        self.get_logger().info(
            f"ready: {len(self.moving)} moving joints from {', '.join(topics)}, "
            f"{len(statics)} fixed transforms on /tf_static"
        )

    def _on_joint_state(self, topic: str, msg: JointState) -> None:
        """Publish the moving joints of ``msg`` on /tf (unless this topic published less than
        ``1 / publish_frequency`` ago); names it does not know and missing positions are skipped."""
        now = time.monotonic()
        if now - self._last_publish.get(topic, -math.inf) < self.min_period_s:
            return
        positions = {n: float(p) for n, p in zip(msg.name, msg.position) if n in self.moving and math.isfinite(p)}
        if not positions:
            return
        self._last_publish[topic] = now
        stamp = (
            msg.header.stamp if (msg.header.stamp.sec or msg.header.stamp.nanosec) else self.get_clock().now().to_msg()
        )
        self.tf_pub.publish(
            TFMessage(transforms=[transform_message(t, stamp) for t in moving_transforms(self.joints, positions)])
        )


def main(argv=None) -> int:
    return run_node(StatePublisher, argv, num_threads=2)


if __name__ == "__main__":
    sys.exit(main())
