"""A process that serves every custom service and action type of mannequin_interfaces.

Each server answers with values computed from the request so the test on the other side of
the process boundary can check that data crossed both ways.
"""

import math
import sys
import time

import rclpy
from rclpy.action import ActionServer
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node

from mannequin_interfaces.action import ImitateBody, MoveActuators
from mannequin_interfaces.msg import RegionError
from mannequin_interfaces.srv import (
    CaptureScan,
    EvaluateScan,
    PlanImitation,
    PredictDeformation,
    SetJamming,
)

# rclpy's ActionClient drops feedback that arrives after the result (feedback is a topic, the
# result a service reply), so the server pauses between its last feedback and the result.
FEEDBACK_GRACE_S = 0.5


class EchoServer(Node):
    def __init__(self):
        super().__init__("echo_server")
        self.create_service(SetJamming, "echo/set_jamming", self.set_jamming)
        self.create_service(CaptureScan, "echo/capture_scan", self.capture_scan)
        self.create_service(PredictDeformation, "echo/predict", self.predict)
        self.create_service(EvaluateScan, "echo/evaluate", self.evaluate)
        self.create_service(PlanImitation, "echo/plan", self.plan)
        ActionServer(self, MoveActuators, "echo/move", self.move)
        ActionServer(self, ImitateBody, "echo/imitate", self.imitate)
        self.get_logger().info("echo server ready")

    def set_jamming(self, req, res):
        res.success = True
        res.bar_names = list(req.bar_names)
        res.settle_time_s = [abs(p) / 40000.0 for p in req.pressure_pa]
        res.message = f"{len(req.bar_names)} bars"
        return res

    def capture_scan(self, req, res):
        res.success = True
        res.path = req.save_path
        res.cloud.width = int(round(req.spacing_m * 1e4))
        res.scanner_pose.translation.x = req.noise_m
        return res

    def predict(self, req, res):
        res.success = True
        res.fidelity_used = req.fidelity or "laplacian"
        res.max_displacement_m = max(req.joint_positions, default=0.0)
        res.stage_names = list(req.bar_names)
        res.stage_times_s = list(req.bar_pressure_pa)
        res.skin.vertices = []
        return res

    def evaluate(self, req, res):
        res.success = True
        res.message = req.scan_path + "|" + req.target_path
        res.regions = [RegionError(region="neck", point_count=len(req.scan.data), max_m=1.5)]
        return res

    def plan(self, req, res):
        res.success = True
        res.joint_names = list(req.measurement_names)
        res.joint_positions = [2.0 * v for v in req.measurement_values]
        res.message = req.method
        return res

    def move(self, goal_handle):
        g = goal_handle.request
        for i in range(3):
            fb = MoveActuators.Feedback(
                joint_names=list(g.joint_names), positions=[p * (i + 1) / 3 for p in g.positions], elapsed_s=float(i)
            )
            goal_handle.publish_feedback(fb)
        time.sleep(FEEDBACK_GRACE_S)
        goal_handle.succeed()
        return MoveActuators.Result(
            success=True,
            outcome=MoveActuators.Result.REACHED,
            joint_names=list(g.joint_names),
            final_positions=list(g.positions),
            max_error_m=0.0,
        )

    def imitate(self, goal_handle):
        g = goal_handle.request
        for i, stage in enumerate(["plan", "predict"]):
            goal_handle.publish_feedback(
                ImitateBody.Feedback(stage=stage, stage_index=i + 1, stage_count=2, progress=(i + 1) / 2)
            )
        time.sleep(FEEDBACK_GRACE_S)
        goal_handle.succeed()
        return ImitateBody.Result(success=True, message=g.target_path, achieved_hausdorff_m=g.tolerance_m * math.pi)


def main():
    rclpy.init(args=sys.argv)
    node = EchoServer()
    ex = MultiThreadedExecutor()
    ex.add_node(node)
    try:
        ex.spin()
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
