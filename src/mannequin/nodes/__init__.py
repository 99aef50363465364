"""One module per rclpy node (executable); the algorithms live in the ROS-free rooms."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable


def declare_parameter(node, name: str, value, description: str, read_only: bool = False, value_range=None):
    """Declare ``name`` on ``node`` with a ParameterDescriptor; ``value_range`` (from, to) is its
    range (integer for two ints, else floating point), shown by ``ros2 param describe`` and
    enforced by rclpy at start and on every set. Returns the value (an override wins over
    ``value``); ValueError naming the parameter when rclpy refuses the value."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    from rclpy.exceptions import InvalidParameterValueException

    desc = ParameterDescriptor(description=description, read_only=read_only)
    if value_range is not None:
        lo, hi = value_range
        if isinstance(lo, int) and isinstance(hi, int):
            desc.integer_range = [IntegerRange(from_value=lo, to_value=hi)]
        else:
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi))]
        desc.description += f" [{lo:g}, {hi:g}]"
    try:
        node.declare_parameter(name, value, desc)
    except InvalidParameterValueException as exc:
        allowed = "" if value_range is None else f" (allowed [{value_range[0]:g}, {value_range[1]:g}])"
        raise ValueError(f"parameter {name} refused{allowed}: {exc}") from exc
    return node.get_parameter(name).value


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


AUTOSTART_QUIET_S = 30.0
"""How long autostart's failed configure / activate attempts are expected (WARN, retried):
the boards answer once the emulator or the board has started, and a busy machine delays
the first replies; failing longer than this is an ERROR."""


def log_setup_failure(node, text: str) -> None:
    """Log a configure / activate failure: WARN while autostart retries it (for
    ``AUTOSTART_QUIET_S`` after it began: ``node._autostart_since``, a monotonic time),
    ERROR when nothing retries it or it has failed for longer."""
    import time

    since = getattr(node, "_autostart_since", None)
    if (
        getattr(node, "_autostart_timer", None) is not None
        and since is not None
        and time.monotonic() - since < AUTOSTART_QUIET_S
    ):
        node.get_logger().warn(f"{text} (autostart retries: expected while the boards come up)")
    else:
        node.get_logger().error(text)


def throttled(
    send: Callable[..., None], period_s: float = 0.2, clock: Callable[[], float] = time.monotonic
) -> Callable[..., None]:
    """``send(*args)`` at most once every ``period_s`` [s] of ``clock``, the first call always:
    action feedback after every step of long work without flooding the client."""
    last = [-float("inf")]

    def call(*args) -> None:
        now = clock()
        if now - last[0] >= period_s:
            last[0] = now
            send(*args)

    return call


def service_qos(gate=None, depth: int = 100):
    """QoS of a service whose request history holds a burst of callers: ``depth`` requests,
    or four times the executor threads of ``gate`` (a :class:`mannequin.guards.AdmissionGate`)
    when that is more. rclpy's default keeps 10: while the callbacks were busy, the 11th
    waiting request was dropped and its caller never answered. A client that sends a burst
    needs the same on its side: its reply history otherwise keeps the last 10 replies."""
    from rclpy.qos import QoSProfile
    from rclpy.qos import qos_profile_services_default as default

    if gate is not None:
        depth = max(int(depth), 4 * gate.threads_needed)
    return QoSProfile(
        history=default.history, depth=int(depth), reliability=default.reliability, durability=default.durability
    )


def latched_qos(depth: int = 1):
    """QoS of a topic whose last ``depth`` messages a late subscriber still gets (reliable,
    transient local: /robot_description, /tf_static, the skin marker, the error cloud). A
    subscriber asking for transient local needs it on the publisher too; a volatile one gets
    new messages only."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=int(depth),
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def run_node(
    node_factory: Callable[[], object], args=None, num_threads: int = 2, executor: str = "multi_threaded"
) -> int:
    """The Jazzy-style main of every node: init, build, spin, destroy, ``try_shutdown``.

    ``executor``: ``multi_threaded`` (rclpy's MultiThreadedExecutor, ``num_threads``
    threads: nodes whose callbacks block, e.g. an action waiting for a motion) or ``events``
    (rclpy's EventsExecutor, one thread: nodes whose callbacks are all short). The
    MultiThreadedExecutor rebuilds its wait set in Python on every wake-up, about twice per
    message; a node receiving 150 messages/s spends ~0.5 core on that, the EventsExecutor
    a tenth of it.

    Only building the node may stop it: a configuration error (ValueError /
    FileNotFoundError from ``node_factory``) is printed and gives exit code 1. Once spinning,
    an exception that escapes a callback is a bug in that callback: it is logged with its
    traceback and the node keeps spinning (the services answer their errors themselves,
    see :func:`mannequin.guards.answer_errors`). Ctrl-C and external shutdown give 0.
    A node with an ``executor_threads`` attribute gets at least that many threads (its
    services' admission gates need them, see :class:`mannequin.guards.AdmissionGate`).

    SIGINT / SIGTERM end the spin loop and nothing else: the context stays valid until the
    callbacks in flight are done and the node is destroyed. (rclpy's own signal handler
    shuts the context down at once, so a timer callback running at that moment failed to
    publish, "publisher's context is invalid", on every stop of the graph.)
    """
    import signal
    import traceback

    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    if executor not in ("multi_threaded", "events"):
        raise ValueError(f"executor must be multi_threaded | events, got {executor!r}")
    rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    name = getattr(node_factory, "__name__", "node")
    node = ex = None
    stopping = threading.Event()

    def on_signal(signum, frame):
        stopping.set()
        if ex is not None:
            ex.wake()

    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            node = node_factory()
        except (ValueError, FileNotFoundError) as exc:
            print(f"[{name}] error: {exc}", file=sys.stderr, flush=True)
            return 1
        if executor == "events":
            from rclpy.experimental import EventsExecutor

            ex = EventsExecutor()
        else:
            threads = max(int(num_threads), int(getattr(node, "executor_threads", 0) or 0))
            ex = MultiThreadedExecutor(num_threads=threads)
        ex.add_node(node)
        while rclpy.ok() and not stopping.is_set():
            try:
                ex.spin_once(timeout_sec=0.25)
            except (KeyboardInterrupt, ExternalShutdownException):
                raise
            except Exception as exc:  # noqa: BLE001 - a callback's bug must not stop the node
                text = (
                    f"a callback raised {type(exc).__name__}: {exc}; the node keeps running\n{traceback.format_exc()}"
                )
                try:
                    node.get_logger().error(text)
                except Exception:  # noqa: BLE001 - the logger itself failed: stderr still works
                    print(f"[{name}] {text}", file=sys.stderr, flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if ex is not None and not stop_executor(ex):
            print(
                f"[{name}] a callback is still running after 5 s; the process exits when it returns",
                file=sys.stderr,
                flush=True,
            )
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
