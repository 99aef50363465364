"""mannequin.nodes.action_client: goals sent from a thread other than the spinning one are
never lost, even when the response overtakes the client's own bookkeeping."""

import time

from rclpy.action import ActionServer

from mannequin.nodes.action_client import ActionClient
from mannequin_interfaces.action import MoveActuators


class _SlowSend:
    """The client's rcl handle, with a pause after each request is sent: the window in which
    rclpy's executor thread can take the response before the future is registered."""

    def __init__(self, handle, pause_s):
        self._handle, self._pause_s = handle, pause_s

    def __getattr__(self, name):
        attr = getattr(self._handle, name)
        if name.startswith("send_"):

            def send(*args):
                seq = attr(*args)
                time.sleep(self._pause_s)
                return seq

            return send
        return attr

    def __enter__(self):
        return self._handle.__enter__()

    def __exit__(self, *exc):
        return self._handle.__exit__(*exc)


def _server(graph):
    node = graph.node("move_server")

    def execute(goal_handle):
        goal_handle.succeed()
        return MoveActuators.Result(success=True, joint_names=list(goal_handle.request.joint_names))

    ActionServer(node, MoveActuators, "/test/move", execute_callback=execute)
    return node


def test_responses_faster_than_the_bookkeeping_are_not_dropped(graph):
    _server(graph)
    client = ActionClient(graph.node("move_client"), MoveActuators, "/test/move")
    assert client.wait_for_server(timeout_sec=30)
    client._client_handle = _SlowSend(client._client_handle, 0.3)
    for k in range(3):  # goal, result, and again: every response arrives inside the pause
        goal = graph.wait_for(client.send_goal_async(MoveActuators.Goal(joint_names=[f"j{k}"])), 10)
        assert goal.accepted
        result = graph.wait_for(goal.get_result_async(), 10).result
        assert result.success and list(result.joint_names) == [f"j{k}"]
