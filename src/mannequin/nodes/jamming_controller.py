"""``jamming_controller``: pump, vacuum regulator and bar valves, as a lifecycle node.

* srv ``/jamming/set`` mannequin_interfaces/srv/SetJamming: setpoints [Pa] in
  [-80 kPa, 0] (validated before anything is sent), optional wait for settling; the
  response carries each bar's settle time [s] (NaN when not waited / not reached).
* pub ``/jamming/state`` mannequin_interfaces/msg/JammingState at ``state_rate_hz``.
* srv ``/jamming/stop`` std_srvs/Trigger: pump off and every bar vented.
* pub ``/diagnostics`` (also while inactive).

configure opens and checks the pneumatic board; activate starts pump and regulator;
deactivate vents every bar and stops the pump; cleanup closes the port.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from std_srvs.srv import Trigger

from mannequin.guards import answer_errors, require_unique
from mannequin.hardware.drivers import STALE, DeviceError, Health, LimitError, boards_from_config
from mannequin.hardware.supervisor import JammingSystem
from mannequin.nodes import log_setup_failure
from mannequin.nodes.actuator_driver import (
    declare,
    declare_common,
    diagnostic_status,
    run,
)
from mannequin_interfaces.msg import JammingState
from mannequin_interfaces.srv import SetJamming

#: longest settle wait a /jamming/set request may ask for [s]
MAX_WAIT_S = 120.0


class JammingControllerNode(LifecycleNode):
    def __init__(self, node_name: str = "jamming_controller", **kwargs):
        super().__init__(node_name, **kwargs)
        self.p = declare_common(self, "jamming_controller.yaml")
        d = self.p["_defaults"]
        self.p["state_rate_hz"] = declare(
            self, "state_rate_hz", float(d.get("state_rate_hz", 20.0)), "JammingState publishing rate [Hz]"
        )
        self.p["pump_pa"] = declare(
            self, "pump_pa", float(d.get("pump_pa", 600000.0)), "pump outlet setpoint while active [Pa] (<= 0.8 MPa)"
        )
        self.p["regulator_pa"] = declare(
            self, "regulator_pa", float(d.get("regulator_pa", -80000.0)), "vacuum line setpoint [Pa] in [-80 kPa, 0]"
        )
        self.p["tolerance_pa"] = declare(
            self,
            "tolerance_pa",
            float(d.get("tolerance_pa", 2000.0)),
            "a bar is settled when |p - setpoint| <= this [Pa]",
        )
        self.p["jam_threshold_pa"] = declare(
            self,
            "jam_threshold_pa",
            float(d.get("jam_threshold_pa", -20000.0)),
            "settled bars with a setpoint below this count as jammed [Pa]",
        )
        self.p["default_timeout_s"] = declare(
            self,
            "default_timeout_s",
            float(d.get("default_timeout_s", 5.0)),
            "wait timeout when a request gives 0 [s]; also the leak/unreached warning time",
        )
        self.p["leak_warn_s"] = declare(
            self,
            "leak_warn_s",
            float(d.get("leak_warn_s", 0.5)),
            "a settled bar out of band this long -> leak warning [s]",
        )
        self.jam: JammingSystem | None = None
        self.state_label = "unconfigured"
        self._closing = False
        self._cb_lock = threading.Lock()
        self._ctl = MutuallyExclusiveCallbackGroup()
        self._io = ReentrantCallbackGroup()
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.state_pub = self.create_lifecycle_publisher(JammingState, "/jamming/state", 10)
        self.create_service(
            SetJamming,
            "/jamming/set",
            answer_errors(self._on_set, self.get_logger(), "/jamming/set"),
            callback_group=self._io,
        )
        self.create_service(
            Trigger,
            "/jamming/stop",
            answer_errors(self._on_stop, self.get_logger(), "/jamming/stop"),
            callback_group=self._io,
        )
        self.state_timer = None
        self._last_level = None
        self.diag_timer = self.create_timer(
            1.0 / self.p["diagnostics_rate_hz"], self._on_diag, callback_group=self._ctl
        )
        self._autostart_timer = None
        if self.p["autostart"]:
            self._autostart_since = time.monotonic()
            self._autostart_timer = self.create_timer(
                self.p["autostart_retry_s"], self._autostart, callback_group=self._ctl
            )
            self._autostart()

    def _autostart(self) -> None:
        if self.state_label == "unconfigured" and self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            return
        if self.state_label == "inactive":
            self.trigger_activate()
        if self.state_label == "active" and self._autostart_timer is not None:
            self.destroy_timer(self._autostart_timer)
            self._autostart_timer = None

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        cfg = self.p["_cfg"]
        if self.p["device_dir"]:
            cfg = {
                **cfg,
                "boards": {n: {**b, "device": f"{self.p['device_dir']}/{n}"} for n, b in cfg["boards"].items()},
            }
        boards = boards_from_config(cfg, "pneumatic")
        if len(boards) != 1:
            self.get_logger().error(f"expected exactly one pneumatic board in the config, found {len(boards)}")
            return TransitionCallbackReturn.FAILURE
        gp = lambda k: self.get_parameter(k).value  # noqa: E731
        try:
            jam = JammingSystem(
                boards[0],
                pump_pa=gp("pump_pa"),
                regulator_pa=gp("regulator_pa"),
                tolerance_pa=gp("tolerance_pa"),
                jam_threshold_pa=gp("jam_threshold_pa"),
                leak_warn_s=gp("leak_warn_s"),
                settle_timeout_s=gp("default_timeout_s"),
            )
            if not 0.0 <= gp("pump_pa") <= boards[0].pump_max:
                raise LimitError(f"pump_pa {gp('pump_pa')} outside [0, {boards[0].pump_max}] Pa")
            jam.open()
        except (DeviceError, LimitError, ValueError) as exc:
            log_setup_failure(self, f"configure failed: {exc}")
            boards[0].close()
            return TransitionCallbackReturn.FAILURE
        self.jam = jam
        self.state_label = "inactive"
        self.get_logger().info(f"configured: {boards[0].name} at {boards[0].link.device}, {boards[0].n} bars")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.jam.start()
        except DeviceError as exc:
            log_setup_failure(self, f"activate failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.state_timer = self.create_timer(
            1.0 / self.get_parameter("state_rate_hz").value, self._on_state, callback_group=self._ctl
        )
        self.state_label = "active"
        self.get_logger().info(f"active: pump {self.jam.pump_pa:g} Pa, regulator {self.jam.regulator_pa:g} Pa")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.state_timer is not None:
            self.destroy_timer(self.state_timer)
            self.state_timer = None
        if self.jam is not None:
            self.jam.vent_all()
        self.state_label = "inactive"
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        with self._cb_lock:  # not while a timer callback polls the board it closes
            if self.jam is not None:
                self.jam.close()
            self.jam = None
            self.state_label = "unconfigured"
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        with self._cb_lock:
            if self.jam is not None:
                self.jam.vent_all()
                self.jam.close()
                self.jam = None
            self.state_label = "finalized"
        return TransitionCallbackReturn.SUCCESS

    # --------------------------------------------------------------------- loops
    def _on_state(self) -> None:
        with self._cb_lock:  # destroy_node waits for a running callback
            if not self._closing:
                self._state_step()

    def _state_step(self) -> None:
        jam = self.jam
        if jam is None or self.state_label != "active":
            return
        h = jam.poll()
        r = jam.board.last
        msg = JammingState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.bar_names = list(jam.bar_names)
        n = len(jam.bar_names)
        msg.pressure_pa = [float(v) for v in (r.pressure_pa if r is not None else np.full(n, np.nan))]
        msg.setpoint_pa = [float(v) for v in jam.setpoint]
        msg.jammed = [bool(v) for v in jam.jammed()]
        msg.settled = [bool(v) for v in jam.settled()]
        msg.settle_time_s = [float(v) for v in jam.settle_times()]
        msg.supply_pressure_pa = float(r.supply_pa) if r is not None else float("nan")
        self.state_pub.publish(msg)
        if h.level != self._last_level:
            self._last_level = h.level
            self._publish_diag()

    def destroy_node(self):
        self._closing = True
        held = self._cb_lock.acquire(timeout=2.0)  # wait for a running callback, then let go (see actuator_driver)
        try:
            if self.jam is not None:
                self.jam.vent_all()
                self.jam.close()
                self.jam = None
        finally:
            if held:
                self._cb_lock.release()
        return super().destroy_node()

    def _on_diag(self) -> None:
        with self._cb_lock:
            if self._closing:
                return
            if self.jam is not None and self.state_label == "inactive":
                self.jam.poll()
            self._publish_diag()

    def _publish_diag(self) -> None:
        if self._closing:
            return
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        if self.jam is None:
            for name, b in self.p["_cfg"]["boards"].items():
                if b["type"] == "pneumatic":
                    dev = f"{self.p['device_dir']}/{name}" if self.p["device_dir"] else b["device"]
                    arr.status.append(
                        diagnostic_status(
                            self.get_name(),
                            name,
                            dev,
                            Health(STALE, f"port closed ({self.state_label})"),
                            self.state_label,
                        )
                    )
        else:
            b = self.jam.board
            arr.status.append(
                diagnostic_status(self.get_name(), b.name, b.link.device, self.jam.health(), self.state_label)
            )
        self.diag_pub.publish(arr)

    # ------------------------------------------------------------------ services
    def _on_set(self, request, response):
        response.bar_names = list(request.bar_names)
        response.settle_time_s = []
        jam = self.jam
        if jam is None or self.state_label != "active":
            response.success, response.message = False, f"jamming_controller is {self.state_label}, not active"
            return response
        try:
            names = require_unique(request.bar_names, "bar_names") or list(jam.bar_names)
        except ValueError as exc:
            response.success, response.message = False, f"refused: {exc}"
            return response
        if request.wait and not (0.0 <= request.timeout_s <= MAX_WAIT_S):
            response.success = False
            response.message = f"refused: timeout_s {request.timeout_s:g} s outside [0, {MAX_WAIT_S:g}] (0 = default)"
            return response
        p = list(request.pressure_pa)
        if len(p) not in (1, len(names)):
            response.success = False
            response.message = f"pressure_pa has {len(p)} values; give 1 or one per bar ({len(names)})"
            return response
        try:
            idx = jam.set(p, names)
        except LimitError as exc:
            response.success, response.message = False, f"refused: {exc}"
            return response
        except ValueError as exc:
            response.success, response.message = False, f"refused: {exc}"
            return response
        except DeviceError as exc:
            response.success, response.message = False, f"not delivered: {exc}"
            return response
        response.bar_names = [jam.bar_names[i] for i in idx]
        if not request.wait:
            response.settle_time_s = [math.nan] * len(idx)
            response.success, response.message = True, f"set {len(idx)} bar(s)"
            return response
        timeout = request.timeout_s if request.timeout_s > 0 else self.get_parameter("default_timeout_s").value
        st = jam.wait(idx, timeout)
        response.settle_time_s = [float(v) for v in st]
        done = np.isfinite(st)
        response.success = bool(done.all())
        if response.success:
            response.message = f"{len(idx)} bar(s) settled, slowest {float(np.max(st)) if st.size else 0.0:.2f} s"
        else:
            late = [jam.bar_names[i] for i in idx[~done]]
            response.message = f"not settled within {timeout:g} s: {late}; {jam.health().message}"
        return response

    def _on_stop(self, request, response):
        if self.jam is None:
            response.success, response.message = True, "not configured: nothing to vent"
            return response
        ok = self.jam.vent_all()
        response.success = bool(ok)
        response.message = "pump off, all bars venting" if ok else "vent sent, not acknowledged (see /diagnostics)"
        return response


def main(args=None) -> int:
    return run(JammingControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
