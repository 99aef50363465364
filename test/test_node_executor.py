"""mannequin.nodes.stop_executor: no handler of a MultiThreadedExecutor outlives its guard condition.

A one-thread pool makes the race deterministic: the first timer callback blocks the
only worker, so the second timer's handler is still queued when spinning stops.
rclpy's own ``Executor.shutdown`` then destroys the guard that the queued handler
triggers when it runs, and the handler's task keeps the error, which rclpy prints when
the task is collected ("The following exception was never retrieved"); the tests read
the tasks' errors directly.
"""

import threading
import time
import warnings

from mannequin.nodes import stop_executor


def _spin_with_a_queued_handler(context):
    import rclpy
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.executors import MultiThreadedExecutor

    node = rclpy.create_node("stop_executor_test", context=context)
    release, started, calls = threading.Event(), threading.Event(), []
    group = ReentrantCallbackGroup()

    def blocking():
        calls.append("blocking")
        started.set()
        release.wait(5.0)

    node.create_timer(0.01, blocking, callback_group=group)
    node.create_timer(0.01, lambda: calls.append("queued"), callback_group=group)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "MultiThreadedExecutor is used with a single thread"
        executor = MultiThreadedExecutor(num_threads=1, context=context)
    executor.add_node(node)
    deadline = time.monotonic() + 10.0
    while not (started.is_set() and len(executor._futures) >= 2) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)  # the worker is blocked: the next handler queues
    assert started.is_set() and len(executor._futures) >= 2, "no handler queued behind the blocked one"
    threading.Timer(0.3, release.set).start()  # the blocked callback returns while we shut down
    return executor, node, calls


def _handler_errors(executor):
    """Errors kept by the executor's handler tasks (what rclpy would print at collection)."""
    return [str(f.exception()) for f in executor._futures if f.done() and f.exception() is not None]


def test_rclpy_shutdown_alone_leaves_a_handler_without_its_guard(rclpy_context):
    """The failure stop_executor exists for (if rclpy fixes it, this test says so)."""
    executor, node, calls = _spin_with_a_queued_handler(rclpy_context)
    executor.shutdown(timeout_sec=2.0)
    time.sleep(1.0)  # the release, then the queued handler against the destroyed guard
    assert any("destruction was requested" in e for e in _handler_errors(executor))
    node.destroy_node()


def test_stop_executor_lets_queued_handlers_finish_first(rclpy_context):
    executor, node, calls = _spin_with_a_queued_handler(rclpy_context)
    t = time.monotonic()
    assert stop_executor(executor, timeout_s=5.0)
    assert 0.2 < time.monotonic() - t < 5.0  # it waited for the blocked callback
    assert calls[:2] == ["blocking", "queued"]  # the queued handler ran, against a live guard
    assert _handler_errors(executor) == []
    node.destroy_node()


def test_stop_executor_gives_up_on_a_callback_that_never_returns(rclpy_context):
    import rclpy
    from rclpy.executors import MultiThreadedExecutor

    node = rclpy.create_node("stop_executor_stuck", context=rclpy_context)
    stuck, started = threading.Event(), threading.Event()
    node.create_timer(0.01, lambda: (started.set(), stuck.wait(10.0)))
    executor = MultiThreadedExecutor(num_threads=2, context=rclpy_context)
    executor.add_node(node)
    while not started.is_set():
        executor.spin_once(timeout_sec=0.05)
    t = time.monotonic()
    assert stop_executor(executor, timeout_s=0.5) is False
    assert time.monotonic() - t < 3.0
    stuck.set()
    node.destroy_node()
