"""rclpy's ActionClient, safe to use from a thread other than the one spinning it.

Why: rclpy (Jazzy) sends a goal, cancel or result request and only afterwards registers
the future for the request's sequence number (and the goal's feedback callback). An
executor thread that takes the response in between finds no pending request, logs
"Ignoring unexpected goal response", drops it, and the caller waits until its timeout
although the server accepted the goal (so an ``/imitate`` goal can run while the operator's
client, which dropped its response, still waits). Our callers send
from their own threads (the operator API, the commander's execute callback on a
multi-threaded executor), so one lock spans "send + register" and "take the responses".
"""

from __future__ import annotations

import threading

from rclpy.action import ActionClient as _RclpyActionClient


class ActionClient(_RclpyActionClient):
    """Drop-in for ``rclpy.action.ActionClient`` (same arguments and methods)."""

    def __init__(self, *args, **kwargs) -> None:
        # before rclpy's __init__: it adds the client to the node, and a spinning executor
        # may call take_data from then on
        self._request_lock = threading.Lock()
        super().__init__(*args, **kwargs)

    def send_goal_async(self, goal, feedback_callback=None, goal_uuid=None):
        with self._request_lock:
            return super().send_goal_async(goal, feedback_callback, goal_uuid)

    def _cancel_goal_async(self, goal_handle):
        with self._request_lock:
            return super()._cancel_goal_async(goal_handle)

    def _get_result_async(self, goal_handle):
        with self._request_lock:
            return super()._get_result_async(goal_handle)

    def take_data(self):
        with self._request_lock:
            return super().take_data()
