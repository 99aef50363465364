"""TF on the mock graph: ``mannequin_launch --mock`` with the drivers and state_publisher as real
processes; /robot_description and /tf_static are latched (a late subscriber gets them), /tf
carries the joints from mannequin_base, and a rod moved by a MoveActuators goal moves its
frame by the same stroke."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from conftest import InProcessGraph

from mannequin.cli.graph import MockGraph, fresh_domain, prepare_config
from mannequin.design.urdf import BASE_LINK, Transform, link_poses, urdf_joints

NODES = ("mock_hardware", "actuator_driver", "stepper_driver", "state_publisher")
FAST = {
    "emulator": {"actuator": {"speed_m_s": 0.1, "accel_m_s2": 5.0}, "stepper": {"speed_m_s": 0.2, "accel_m_s2": 5.0}}
}
ROD = "patch_05"


class Listener:
    """The last transform of every (parent, child) seen on /tf and /tf_static, and the description."""

    def __init__(self, node, graph_log=lambda: "") -> None:
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String
        from tf2_msgs.msg import TFMessage

        from mannequin.nodes import latched_qos

        self.lock = threading.Lock()
        self.tf: dict[str, tuple[Transform, float]] = {}  # child -> (transform, stamp [s])
        self.static: dict[str, Transform] = {}
        self.description = ""
        self.strokes: dict[float, float] = {}  # joint-state stamp [s] -> ROD's measured stroke [m]
        self.received = {"/tf": 0, "/tf_static": 0, "/actuators/joint_states": 0}
        self.graph_log = graph_log
        node.create_subscription(TFMessage, "/tf", lambda m: self._on_tf(m, self.tf), 100)
        node.create_subscription(JointState, "/actuators/joint_states", self._on_joint_state, 100)
        node.create_subscription(TFMessage, "/tf_static", lambda m: self._on_tf(m, self.static), latched_qos())
        node.create_subscription(String, "/robot_description", self._on_description, latched_qos())

    def _on_tf(self, msg, into) -> None:
        with self.lock:
            self.received["/tf" if into is self.tf else "/tf_static"] += 1
            for t in msg.transforms:
                tr, r = t.transform.translation, t.transform.rotation
                tf = Transform(t.header.frame_id, t.child_frame_id, (tr.x, tr.y, tr.z), (r.x, r.y, r.z, r.w))
                stamp = t.header.stamp.sec + 1e-9 * t.header.stamp.nanosec
                into[t.child_frame_id] = (tf, stamp) if into is self.tf else tf

    def _on_joint_state(self, msg) -> None:
        with self.lock:
            self.received["/actuators/joint_states"] += 1
        if ROD in msg.name:
            with self.lock:
                self.strokes[msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec] = msg.position[msg.name.index(ROD)]

    def _on_description(self, msg) -> None:
        self.description = msg.data

    def wait(self, predicate, timeout_s: float, what: str):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if predicate():
                    return
            time.sleep(0.05)
        with self.lock:
            seen = f"messages received: {self.received}; /tf frames: {sorted(self.tf)}"
        pytest.fail(f"timed out after {timeout_s} s waiting for {what}; {seen}\n{self.graph_log()[-4000:]}")


@pytest.fixture(scope="module")
def mock_graph(tmp_path_factory):
    root = tmp_path_factory.mktemp("tf")
    cfg = prepare_config(root, hardware=FAST, mock={"scanner.enabled": False})
    domain = fresh_domain()
    env = dict(
        os.environ, ROS_DOMAIN_ID=domain, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", MANNEQUIN_CONFIG_DIR=str(cfg)
    )
    g = MockGraph(cfg, root / "graph.log", NODES, ready_timeout_s=45.0, env=env).start()
    ok, why = g.wait_ready()
    if not ok:
        log = g.log()
        g.stop()
        pytest.fail(f"mock graph did not come up: {why}\n{log[-4000:]}")
    try:
        yield g, domain
    finally:
        g.stop()


@pytest.fixture()
def client(mock_graph, monkeypatch):
    import rclpy
    from rclpy.context import Context

    g, domain = mock_graph
    monkeypatch.setenv("ROS_DOMAIN_ID", domain)
    ctx = Context()
    rclpy.init(context=ctx)
    graph = InProcessGraph(ctx)
    try:
        yield graph, g
    finally:
        graph.close()
        rclpy.try_shutdown(context=ctx)


def test_tf_from_mannequin_base_the_scanner_frame_and_a_moved_rod(client):
    from mannequin.nodes.action_client import ActionClient
    from mannequin_interfaces.action import MoveActuators

    graph, g = client
    node = graph.node("tf_test")
    tf = Listener(node, g.log)
    # latched: published at the node's start, received by this later subscriber
    tf.wait(lambda: tf.description and "scanner" in tf.static, 15.0, "/robot_description and /tf_static")
    joints = urdf_joints(tf.description)
    assert sum(j.type == "prismatic" for j in joints) == 29
    assert tf.static["scanner"].parent == BASE_LINK
    assert tf.static[f"{ROD}_housing"].parent == "platform_left_link"
    # a loaded machine can delay the drivers' first joint states, and so the first /tf, by seconds
    tf.wait(
        lambda: {"platform_left_link", "platform_right_link", f"{ROD}_rod"} <= tf.tf.keys(),
        30.0,
        "/tf of the platforms and the rods",
    )
    assert tf.tf["platform_left_link"][0].parent == BASE_LINK

    tf.wait(lambda: tf.tf[f"{ROD}_rod"][1] in tf.strokes, 5.0, "the joint state of the rod's /tf")
    with tf.lock:
        before, t_before = tf.tf[f"{ROD}_rod"]
        start = tf.strokes[t_before]
    length = next(j.xyz[2] for j in joints if j.name == ROD)  # rod frame: z = length + stroke
    assert before.translation[2] == pytest.approx(length + start, abs=1e-12)
    target = 0.012 if start < 0.008 else 0.004
    mover = ActionClient(node, MoveActuators, "/actuators/move")
    assert mover.wait_for_server(timeout_sec=15.0)
    handle = graph.wait_for(mover.send_goal_async(MoveActuators.Goal(joint_names=[ROD], positions=[target])), 10.0)
    assert handle.accepted
    result = graph.wait_for(handle.get_result_async(), 20.0).result
    assert result.success, result.message
    done = time.time()
    # a loaded machine can delay the next joint state and its /tf by seconds
    tf.wait(lambda: tf.tf[f"{ROD}_rod"][1] > done and tf.tf[f"{ROD}_rod"][1] in tf.strokes, 30.0, "/tf after the move")
    with tf.lock:
        after, t_after = tf.tf[f"{ROD}_rod"]
        stroke = tf.strokes[t_after] - start  # what the driver measured between the two joint states
        static = dict(tf.static)
    assert stroke == pytest.approx(target - start, abs=5e-4)
    # the frame moved along the rod by that stroke
    assert after.translation[2] - before.translation[2] == pytest.approx(stroke, abs=1e-12)
    np.testing.assert_allclose(after.translation[:2], before.translation[:2], atol=1e-12)
    # in mannequin_base: along the actuator's push direction, by the same stroke
    housing = static[f"{ROD}_housing"].matrix()
    moved = (housing @ after.matrix())[:3, 3] - (housing @ before.matrix())[:3, 3]
    direction = link_poses(joints, {})[f"{ROD}_housing"][:3, 2]
    np.testing.assert_allclose(moved, stroke * direction, atol=1e-9)
    assert g.alive()


def test_unknown_names_and_non_finite_positions_are_skipped_and_a_bad_rate_is_refused(rclpy_context):
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from mannequin.design.urdf import moving_transforms
    from mannequin.nodes.state_publisher import StatePublisher

    with pytest.raises(ValueError, match="publish_frequency"):
        StatePublisher(context=rclpy_context, parameter_overrides=[Parameter("publish_frequency", value=-1.0)])
    node = StatePublisher(context=rclpy_context, parameter_overrides=[Parameter("publish_frequency", value=0.0)])
    try:
        sent = []
        node.tf_pub.publish = sent.append  # what the callback publishes, without a subscriber
        msg = JointState(name=["nonexistent", "patch_01", ROD], position=[0.01, float("nan"), 0.004])
        msg.header.stamp.sec = 7
        node._on_joint_state("/actuators/joint_states", msg)
        assert len(sent) == 1
        want = moving_transforms(node.joints, {ROD: 0.004})
        assert [t.child_frame_id for t in sent[0].transforms] == [t.child for t in want]
        assert all(t.header.stamp.sec == 7 for t in sent[0].transforms)
        node._on_joint_state("/actuators/joint_states", JointState(name=["patch_01"], position=[float("inf")]))
        assert len(sent) == 1  # nothing it knows: nothing published
    finally:
        node.destroy_node()
