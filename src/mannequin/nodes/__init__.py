"""One module per rclpy node (executable); the algorithms live in the ROS-free rooms."""
from __future__ import annotations

import sys
import threading
from typing import Callable


def stop_executor(executor, timeout_s: float = 5.0) -> bool:
    """Shut down an executor that has stopped spinning, once the callbacks it handed out are done.

    rclpy's MultiThreadedExecutor (Jazzy) runs each ready callback's handler on a thread
    pool, and every handler triggers the executor's guard condition.  ``Executor.shutdown``
    destroys that guard without waiting for the pool (its wait is skipped: it tests
    ``_is_shutdown`` just after setting it), so a handler still queued raises "cannot use
    Destroyable because destruction was requested", which rclpy prints at exit as "The
    following exception was never retrieved".  Joining the pool first lets every handler
    finish against live entities.  The join is bounded by ``timeout_s`` so that the caller
    can go on shutting down; a callback that never returns still holds the interpreter at
    exit (it joins the pool's worker threads), and its handler then meets a destroyed guard.
    Destroy the nodes after this.  Returns whether the pool finished in time.
    """
    pool = getattr(executor, "_executor", None)  # the MultiThreadedExecutor's ThreadPoolExecutor
    finished = True
    if pool is not None:
        joiner = threading.Thread(target=pool.shutdown, kwargs={"wait": True}, daemon=True)
        joiner.start()
        joiner.join(timeout_s)
        finished = not joiner.is_alive()
    executor.shutdown(timeout_sec=0.0)  # nothing left to wait for (and rclpy skips its wait anyway)
    return finished


def run_node(node_factory: Callable[[], object], args=None, num_threads: int = 2) -> int:
    """The Jazzy-style main of every node: init, build, spin on a multi-threaded executor,
    destroy, ``try_shutdown``. A configuration error (ValueError / FileNotFoundError while
    building the node) is printed and gives exit code 1; Ctrl-C and external shutdown give 0."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

    rclpy.init(args=args if args is not None else sys.argv)
    node = executor = None
    try:
        node = node_factory()
        executor = MultiThreadedExecutor(num_threads=num_threads)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, FileNotFoundError) as exc:
        name = getattr(node_factory, "__name__", "node")
        print(f"[{name}] error: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        if executor is not None and not stop_executor(executor):
            name = getattr(node_factory, "__name__", "node")
            print(f"[{name}] a callback is still running after 5 s; the process exits when it returns",
                  file=sys.stderr, flush=True)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
