"""One module per rclpy node (executable); the algorithms live in the ROS-free rooms."""
from __future__ import annotations

import sys
from typing import Callable


def run_node(node_factory: Callable[[], object], args=None, num_threads: int = 2) -> int:
    """The Jazzy-style main of every node: init, build, spin on a multi-threaded executor,
    destroy, ``try_shutdown``. A configuration error (ValueError / FileNotFoundError while
    building the node) is printed and gives exit code 1; Ctrl-C and external shutdown give 0."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

    rclpy.init(args=args if args is not None else sys.argv)
    node = None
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
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
