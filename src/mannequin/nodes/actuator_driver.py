"""``actuator_driver``: the 27 linear actuators over serial, as a lifecycle node.

Thin ROS adapter over :mod:`mannequin.hardware.supervisor` / ``drivers``. Interfaces
(``prefix`` = ``/actuators``; ``stepper_driver`` reuses this class with ``/platforms``):

* sub ``<prefix>/commands`` std_msgs/Float64MultiArray: one position [m] per joint, driver
  order (forward-command-controller style); a command beyond a limit is refused whole.
* pub ``<prefix>/joint_states`` sensor_msgs/JointState at ``state_rate_hz`` (>= 50 Hz):
  position [m], effort = measured load [N].
* action ``<prefix>/move`` mannequin_interfaces/action/MoveActuators (feedback; result
  REACHED / TIMEOUT / FAULT / CANCELED / REJECTED; cancel stops motion; a new goal or a
  topic command preempts the running goal).
* srv ``<prefix>/stop`` std_srvs/Trigger: stop now (what ``/estop`` calls).
* pub ``/diagnostics``: one status per board, in every lifecycle state.

Lifecycle: configure reads the parameters and opens + checks every board (version, type,
channel count); activate starts the control loop; deactivate stops motion; cleanup closes
the ports. ``autostart:=true`` configures and activates by itself (retrying configure
every ``autostart_retry_s`` until the devices answer).
"""

from __future__ import annotations

import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from mannequin.config import node_parameters
from mannequin.guards import answer_errors
from mannequin.hardware.config import load_config
from mannequin.hardware.drivers import STALE, DeviceError, Health, LimitError, boards_from_config
from mannequin.hardware.supervisor import CANCELED, FAULT, OUTCOME_NAMES, REACHED, REJECTED, MotionGroup, MoveTracker
from mannequin.nodes import declare_parameter, log_setup_failure, run_node
from mannequin_interfaces.action import MoveActuators

_LEVEL = {0: DiagnosticStatus.OK, 1: DiagnosticStatus.WARN, 2: DiagnosticStatus.ERROR, 3: DiagnosticStatus.STALE}


def diagnostic_status(node_name: str, board: str, device: str, health: Health, state: str) -> DiagnosticStatus:
    """One DiagnosticStatus from a Health record (values stringified)."""
    st = DiagnosticStatus()
    st.level = _LEVEL[health.level]
    st.name = f"{node_name}: {board}"
    st.hardware_id = device
    st.message = health.message
    st.values = [KeyValue(key="lifecycle_state", value=state)] + [
        KeyValue(key=str(k), value=str(v)) for k, v in health.values.items()
    ]
    return st


#: ranges [from, to] of the hardware nodes' rates, timeouts and tolerances (their descriptors';
#: commands and pressures are bounded by hardware.yaml's limits instead)
RANGES = {
    "state_rate_hz": (1.0, 1000.0),
    "diagnostics_rate_hz": (0.1, 100.0),
    "autostart_retry_s": (0.01, 60.0),
    "command_timeout_s": (0.0, 3600.0),
    "default_tolerance_m": (1e-6, 0.01),
    "default_timeout_s": (0.01, 3600.0),
    "stuck_timeout_s": (0.0, 60.0),
    "stuck_min_speed_m_s": (0.0, 0.1),
    "home_timeout_s": (0.1, 600.0),
    "tolerance_pa": (1.0, 80000.0),
    "leak_warn_s": (0.01, 600.0),
}


def declare(node, name: str, default, description: str, read_only: bool = False):
    """Declare a parameter with a descriptor (its range from RANGES); returns its value."""
    return declare_parameter(node, name, default, description, read_only, RANGES.get(name))


def declare_common(node, params_file: str) -> dict:
    """Parameters every hardware node shares. ``p["_defaults"]``: the node's parameter file
    (``config/<params_file>``, the same file the launchers pass), the one source of the
    defaults of every parameter the node declares; ``p["_cfg"]``: hardware.yaml (boards,
    limits, serial policy)."""
    d = node_parameters(params_file, node.get_name(), missing_ok=True)
    p = {"_defaults": d}
    for name, default, description in (
        ("config_file", "", "hardware.yaml path; empty = the package's config/hardware.yaml (read at start)"),
        (
            "hardware_profile",
            "",
            "hardware.<profile>.yaml merged over the config file (robot: the robot PC's serial devices); empty = none",
        ),
        (
            "device_dir",
            "",
            "if set, board <name> is opened at <device_dir>/<name> instead of its configured device (read at start)",
        ),
        ("autostart", False, "configure and activate on start (no lifecycle manager needed)"),
        ("autostart_retry_s", 1.0, "retry period of autostart configure [s]"),
        ("diagnostics_rate_hz", 2.0, "/diagnostics publishing rate [Hz] (read at start)"),
    ):
        p[name] = declare(node, name, type(default)(d.get(name, default)), description, read_only=True)
    p["_cfg"] = load_config(p["config_file"] or None, profile=p["hardware_profile"] or None)
    return p


class MotionDriverNode(LifecycleNode):
    """Lifecycle driver for one group of motion boards (actuators or platform steppers)."""

    board_type = "actuator"
    prefix = "/actuators"
    params_file = "actuator_driver.yaml"

    def __init__(self, node_name: str = "actuator_driver", **kwargs):
        super().__init__(node_name, **kwargs)
        self.p = declare_common(self, self.params_file)
        d = self.p["_defaults"]
        self.p["state_rate_hz"] = declare(
            self,
            "state_rate_hz",
            float(d.get("state_rate_hz", 100.0)),
            "JointState publishing / control loop rate [Hz] (>= 50)",
        )
        self.p["command_timeout_s"] = declare(
            self,
            "command_timeout_s",
            float(d.get("command_timeout_s", 5.0)),
            "watchdog: stop when no command/goal for this long while moving [s]; 0 = off",
        )
        self.p["default_tolerance_m"] = declare(
            self,
            "default_tolerance_m",
            float(d.get("default_tolerance_m", 3e-4)),
            "goal tolerance when a goal gives 0 [m]",
        )
        self.p["default_timeout_s"] = declare(
            self, "default_timeout_s", float(d.get("default_timeout_s", 10.0)), "goal timeout when a goal gives 0 [s]"
        )
        self.p["stuck_timeout_s"] = declare(
            self,
            "stuck_timeout_s",
            float(d.get("stuck_timeout_s", 0.5)),
            "no progress toward a target for this long -> channel fault [s]",
        )
        self.p["stuck_min_speed_m_s"] = declare(
            self,
            "stuck_min_speed_m_s",
            float(d.get("stuck_min_speed_m_s", 5e-4)),
            "slower than this counts as no progress [m/s]",
        )
        self.extra_parameters(d)
        if self.p["state_rate_hz"] < 50.0:
            self.get_logger().warn(f"state_rate_hz={self.p['state_rate_hz']} is below the required 50 Hz")
        self.group: MotionGroup | None = None
        self.devices: dict[str, str] = {}
        self.state_label = "unconfigured"
        self._closing = False
        self._cb_lock = threading.Lock()
        self._goal_lock = threading.Lock()
        self._goal_serial = 0  # preemption: a running goal ends when this changes
        self._stop_reason = ""
        self._last_levels: dict[str, int] = {}
        self._ctl_group = MutuallyExclusiveCallbackGroup()
        self._io_group = ReentrantCallbackGroup()
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.state_pub = self.create_lifecycle_publisher(JointState, f"{self.prefix}/joint_states", 10)
        self.create_subscription(
            Float64MultiArray, f"{self.prefix}/commands", self._on_command, 10, callback_group=self._io_group
        )
        self.create_service(
            Trigger,
            f"{self.prefix}/stop",
            answer_errors(self._on_stop, self.get_logger(), f"{self.prefix}/stop"),
            callback_group=self._io_group,
        )
        self.action = ActionServer(
            self,
            MoveActuators,
            f"{self.prefix}/move",
            execute_callback=self._execute,
            goal_callback=lambda g: GoalResponse.ACCEPT,
            cancel_callback=lambda g: CancelResponse.ACCEPT,
            handle_accepted_callback=self._accepted,
            callback_group=self._io_group,
        )
        self.control_timer = None
        self.diag_timer = self.create_timer(
            1.0 / self.p["diagnostics_rate_hz"], self._on_diag, callback_group=self._ctl_group
        )
        self._autostart_timer = None
        if self.p["autostart"]:
            self._autostart_since = time.monotonic()
            self._autostart_timer = self.create_timer(
                self.p["autostart_retry_s"], self._autostart, callback_group=self._ctl_group
            )
            self._autostart()

    def extra_parameters(self, defaults: dict) -> None:
        """Hook for subclasses (stepper homing parameters)."""

    # ------------------------------------------------------------------ lifecycle
    def _autostart(self) -> None:
        if self.state_label == "unconfigured":
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                return
        if self.state_label == "inactive":
            self.trigger_activate()
        if self.state_label == "active" and self._autostart_timer is not None:
            self._autostart_timer.cancel()
            self.destroy_timer(self._autostart_timer)
            self._autostart_timer = None

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        cfg = self.p["_cfg"]
        drv = {
            k: self.get_parameter(k).value for k in ("default_tolerance_m", "stuck_timeout_s", "stuck_min_speed_m_s")
        }
        if self.p["device_dir"]:
            cfg = {
                **cfg,
                "boards": {n: {**b, "device": f"{self.p['device_dir']}/{n}"} for n, b in cfg["boards"].items()},
            }
        boards = boards_from_config(cfg, self.board_type, drv)
        group = MotionGroup(boards, command_timeout_s=self.get_parameter("command_timeout_s").value)
        try:
            group.open()
        except DeviceError as exc:
            log_setup_failure(self, f"configure failed: {exc}")
            group.shutdown()
            self._publish_diag(group, "unconfigured")
            return TransitionCallbackReturn.FAILURE
        self.group = group
        self.devices = {b.name: b.link.device for b in boards}
        self.state_label = "inactive"
        self.get_logger().info(f"configured: {', '.join(f'{n} at {d}' for n, d in self.devices.items())}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if not self.prepare_activation():
            return TransitionCallbackReturn.FAILURE
        self.control_timer = self.create_timer(
            1.0 / self.get_parameter("state_rate_hz").value, self._on_control, callback_group=self._ctl_group
        )
        self.state_label = "active"
        self.get_logger().info(
            f"active: {len(self.group.joint_names)} joints, state at {self.get_parameter('state_rate_hz').value:g} Hz"
        )
        return super().on_activate(state)

    def prepare_activation(self) -> bool:
        """Hook: stepper homing. True to proceed."""
        return True

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._end_goals("driver deactivated")
        if self.control_timer is not None:
            self.destroy_timer(self.control_timer)
            self.control_timer = None
        if self.group is not None:
            self.group.stop(reason="deactivated")
        self.state_label = "inactive"
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        with self._cb_lock:  # not while a timer callback polls the group (its reader pool closes here)
            if self.group is not None:
                self.group.shutdown()
            self.group = None
            self.state_label = "unconfigured"
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._end_goals("shutdown")
        if self.control_timer is not None:
            self.destroy_timer(self.control_timer)
            self.control_timer = None
        with self._cb_lock:
            if self.group is not None:
                self.group.stop(reason="shutdown")
                self.group.shutdown()
                self.group = None
            self.state_label = "finalized"
        return TransitionCallbackReturn.SUCCESS

    # --------------------------------------------------------------------- loops
    def _on_control(self) -> None:
        with self._cb_lock:  # destroy_node waits for a running loop instead of pulling handles from under it
            if not self._closing:
                self._control_step()

    def _control_step(self) -> None:
        g = self.group
        if g is None or self.state_label != "active":
            return
        g.poll()
        pos = g.positions()
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = list(g.joint_names)
        msg.position = [float(v) for v in pos]
        msg.effort = [float(v) for v in g.loads()]
        self.state_pub.publish(msg)
        levels = {n: h.level for n, h in g.board_healths()}
        if levels != self._last_levels:  # publish level changes at once, not at the next diag tick
            self._last_levels = levels
            self._publish_diag(g, self.state_label)

    def _on_diag(self) -> None:
        with self._cb_lock:
            if self._closing:
                return
            g = self.group
            if g is not None and self.state_label == "inactive":
                g.poll()  # keep health truthful (and reconnect) while inactive
            self._publish_diag(g, self.state_label)

    def _publish_diag(self, group: MotionGroup | None, state: str) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        name = self.get_name()
        if group is None:
            cfg = self.p["_cfg"]
            for bname, b in cfg["boards"].items():
                if b["type"] == self.board_type:
                    dev = f"{self.p['device_dir']}/{bname}" if self.p["device_dir"] else b["device"]
                    arr.status.append(
                        diagnostic_status(name, bname, dev, Health(STALE, f"port closed ({state})"), state)
                    )
        else:
            for b in group.boards:
                arr.status.append(diagnostic_status(name, b.name, b.link.device, b.health(), state))
        self.diag_pub.publish(arr)

    # ----------------------------------------------------------------- commands
    def _on_command(self, msg: Float64MultiArray) -> None:
        g = self.group
        if g is None or self.state_label != "active":
            self.get_logger().warn("command ignored: driver not active", throttle_duration_sec=2.0)
            return
        try:
            g.check(msg.data)
            self._end_goals("preempted by a topic command")
            g.set_targets(msg.data)
        except (LimitError, ValueError) as exc:
            self.get_logger().error(f"command refused: {exc}", throttle_duration_sec=1.0)
        except DeviceError as exc:
            self.get_logger().error(f"command not delivered: {exc}", throttle_duration_sec=1.0)

    def _on_stop(self, request, response):
        self._end_goals("stopped by stop service")
        if self.group is None:
            response.success, response.message = True, "not configured: nothing to stop"
            return response
        ok = self.group.stop(reason="stop service")
        response.success = bool(ok)
        response.message = "stopped" if ok else "stop sent, but not every board acknowledged (see /diagnostics)"
        return response

    def _end_goals(self, reason: str) -> None:
        with self._goal_lock:
            self._goal_serial += 1
            self._stop_reason = reason

    def _accepted(self, goal_handle) -> None:
        self._end_goals("preempted by a new goal")
        goal_handle.execute()

    def _result(self, outcome: int, message: str, names, positions, max_err: float):
        res = MoveActuators.Result()
        res.success = outcome == REACHED
        res.outcome = outcome
        res.message = message
        res.joint_names = list(names)
        res.final_positions = [float(v) for v in positions]
        res.max_error_m = float(max_err)
        return res

    def _execute(self, goal_handle):
        """Run one goal; an exception is a driver bug: motion stops and the goal aborts FAULT
        with the reason (rclpy would otherwise abort it with an empty result: outcome 0 =
        REACHED, no message)."""
        try:
            return self._execute_goal(goal_handle)
        except Exception as exc:  # noqa: BLE001 - the goal must end truthfully, the rods must stop
            import traceback

            self.get_logger().error(f"goal failed with {type(exc).__name__}: {exc}\n{traceback.format_exc()}")
            stopped = False
            try:
                if self.group is not None:
                    stopped = self.group.stop(reason=f"fault: internal error {type(exc).__name__}")
            except Exception as stop_exc:  # noqa: BLE001 - report it in the result
                self.get_logger().error(f"stop after the failed goal failed too: {stop_exc!r}")
            try:
                goal_handle.abort()
            except Exception:  # noqa: BLE001 - already terminal: the result below still goes out
                pass
            names = list(goal_handle.request.joint_names)
            return self._result(
                FAULT,
                f"fault: internal error {type(exc).__name__}: {exc}; motion "
                f"{'stopped' if stopped else 'stop sent, not acknowledged'}",
                names,
                [],
                float("nan"),
            )

    def _execute_goal(self, goal_handle):
        goal = goal_handle.request
        g = self.group
        with self._goal_lock:
            serial = self._goal_serial
        names = list(goal.joint_names)
        if g is None or self.state_label != "active":
            goal_handle.abort()
            return self._result(REJECTED, f"rejected: driver is {self.state_label}", names, [], float("nan"))
        tol = goal.tolerance_m if goal.tolerance_m > 0 else self.get_parameter("default_tolerance_m").value
        tmo = goal.timeout_s if goal.timeout_s > 0 else self.get_parameter("default_timeout_s").value
        try:
            tr = MoveTracker(g, names, list(goal.positions), tol, tmo)
            tr.start()
        except (LimitError, ValueError) as exc:
            goal_handle.abort()
            return self._result(REJECTED, f"rejected: {exc}", names, [], float("nan"))
        except DeviceError as exc:
            # a board that took its targets before another failed would move: stop them all
            stopped = g.stop(reason=f"fault: {exc}")
            goal_handle.abort()
            return self._result(
                FAULT, f"fault: {exc}; motion {'stopped' if stopped else 'stop sent'}", names, [], float("nan")
            )
        period = 1.0 / self.get_parameter("state_rate_hz").value
        fb = MoveActuators.Feedback()
        fb.joint_names = list(tr.names)
        while rclpy.ok(context=self.context):
            time.sleep(period)
            if goal_handle.is_cancel_requested:
                tr.cancel()
                goal_handle.canceled()
                return self._result(CANCELED, "canceled: motion stopped", tr.names, tr.measured(), tr.max_error())
            with self._goal_lock:
                ended = serial != self._goal_serial
                reason = self._stop_reason
            if ended:
                goal_handle.abort()
                return self._result(CANCELED, f"canceled: {reason}", tr.names, tr.measured(), tr.max_error())
            out = tr.step()
            fb.positions = [float(v) for v in tr.measured()]
            fb.max_error_m = float(tr.max_error())
            fb.elapsed_s = float(tr.elapsed())
            goal_handle.publish_feedback(fb)
            if out is not None:
                if out == REACHED:
                    goal_handle.succeed()
                else:
                    goal_handle.abort()
                self.get_logger().info(f"goal {OUTCOME_NAMES[out]}: {tr.message}")
                return self._result(out, tr.message, tr.names, tr.measured(), tr.max_error())
        goal_handle.abort()
        return self._result(CANCELED, "canceled: shutting down", tr.names, tr.measured(), tr.max_error())

    def destroy_node(self):
        self._closing = True
        self._end_goals("node destroyed")
        # wait for a running loop, then let go: a timer callback the executor dispatched before
        # the timers died still takes this lock (and returns, _closing), and a lock never
        # released kept that executor thread, and so the process, from ever exiting
        held = self._cb_lock.acquire(timeout=2.0)
        try:
            if self.group is not None:
                self.group.stop(reason="node destroyed")
                self.group.shutdown()
        finally:
            if held:
                self._cb_lock.release()
            self.action.destroy()
            super().destroy_node()


def run(node_cls, args=None) -> int:
    """Main of the three lifecycle drivers (4 threads: state timer, actions, services)."""
    return run_node(node_cls, args, num_threads=4)


def main(args=None) -> int:
    return run(MotionDriverNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
