"""A node whose timer raises once and whose /raising/boom service raises on every call
(wrapped by answer_errors), run through mannequin.nodes.run_node: test_run_node checks that
the process survives both and keeps serving /raising/ok."""

import sys

from rclpy.node import Node
from std_srvs.srv import Trigger

from mannequin.guards import answer_errors
from mannequin.nodes import run_node


class RaisingNode(Node):
    def __init__(self):
        super().__init__("raising")
        self.ticks = 0
        self.create_timer(0.05, self._tick)
        self.create_service(Trigger, "/raising/boom", answer_errors(self._boom, self.get_logger(), "/raising/boom"))
        self.create_service(Trigger, "/raising/ok", self._ok)

    def _tick(self):
        self.ticks += 1
        if self.ticks == 2:
            raise RuntimeError("timer bug")

    def _boom(self, request, response):
        raise ZeroDivisionError("service bug")

    def _ok(self, request, response):
        response.success, response.message = True, f"ticks {self.ticks}"
        return response


if __name__ == "__main__":
    sys.exit(run_node(RaisingNode, sys.argv))
