"""``mock_hardware``: the three controller boards emulated on pseudo-terminals.

Starts :class:`mannequin.hardware.emulator.EmulatedRobot` and links each board's pty at
its configured device path (``config/hardware.yaml`` ``boards.<name>.device``, or
``<device_dir>/<name>``), which is where the drivers open them.

Fault injection by parameters (settable at run time, e.g. ``ros2 param set``, i.e. the
node's SetParameters service), per board ``<b>`` in ``actuators_a``, ``actuators_b``,
``steppers``, ``pneumatics``:

* ``<b>.unplugged`` (bool): pty and link vanish / come back as a new pty
* ``<b>.garble_prob``, ``<b>.drop_prob`` (0..1), ``<b>.delay_s`` (extra reply latency [s])
* ``<b>.silent`` (bool): stop answering, device stays present
* ``<b>.stuck_channels`` (int[]; motion boards): channels that do not move
* ``<b>.external_load_n`` (double[] per channel; motion boards): extra load [N]
* ``pneumatics.leaking_bars`` (string[]) with ``pneumatics.leak_tau_s``

and by service ``/mock_hardware/clear_faults`` (std_srvs/Trigger). ``emulator_overrides``
(YAML text, e.g. ``"{emulator: {actuator: {speed_m_s: 0.05}}}"``) is merged over the config.

Scanner hook: ``/scanner/capture`` (CaptureScan) is served here for the simulated robot
skin; it needs ``mannequin.hardware.scanner`` and the physics predictor, which other parts
provide. See :meth:`MockHardwareNode.attach_scanner` (not implemented here on purpose).
"""

from __future__ import annotations

import numpy as np
import rclpy
import yaml
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger

from mannequin.hardware.config import load_config
from mannequin.hardware.emulator import EmulatedRobot, MotionFirmwareTypes

FAULT_KEYS = ("unplugged", "garble_prob", "drop_prob", "delay_s", "silent")


class MockHardwareNode(Node):
    def __init__(self, node_name: str = "mock_hardware", **kwargs):
        super().__init__(node_name, **kwargs)
        d = lambda desc: ParameterDescriptor(description=desc)  # noqa: E731
        cfg_file = self.declare_parameter("config_file", "", d("hardware.yaml path; empty = package config")).value
        device_dir = self.declare_parameter("device_dir", "", d("serve board <name> at <device_dir>/<name>")).value
        overrides = self.declare_parameter("emulator_overrides", "", d("YAML merged over the config")).value
        seed = self.declare_parameter("seed", 0, d("random seed of the emulated noise")).value
        try:
            over = yaml.safe_load(overrides) if overrides else None
        except yaml.YAMLError as exc:
            raise ValueError(f"emulator_overrides is not valid YAML: {exc}") from exc
        if over is not None and not isinstance(over, dict):
            raise ValueError("emulator_overrides must be a YAML mapping")
        self.cfg = load_config(cfg_file or None, overrides=over)
        self.robot = EmulatedRobot(self.cfg, link_dir=device_dir or None, seed=int(seed)).start()
        for name, dev in self.robot.devices.items():
            self.declare_parameter(f"{name}.unplugged", False, d("cable pulled"))
            self.declare_parameter(f"{name}.garble_prob", 0.0, d("probability a reply is corrupted"))
            self.declare_parameter(f"{name}.drop_prob", 0.0, d("probability a reply is lost"))
            self.declare_parameter(f"{name}.delay_s", 0.0, d("extra reply latency [s]"))
            self.declare_parameter(f"{name}.silent", False, d("board stops answering"))
            if isinstance(dev.fw, MotionFirmwareTypes):
                self.declare_parameter(f"{name}.stuck_channels", [-1], d("channels that do not move (-1 = none)"))
                self.declare_parameter(f"{name}.external_load_n", [0.0] * dev.fw.n, d("extra load per channel [N]"))
            self.get_logger().info(f"{name}: {type(dev.fw).__name__} at {dev.device} -> {dev.path}")
        self.declare_parameter("pneumatics.leaking_bars", [""], d("bars with a leak"))
        self.declare_parameter("pneumatics.leak_tau_s", 0.3, d("leak time constant of a leaking bar [s]"))
        self.add_on_set_parameters_callback(self._on_params)
        self.create_service(Trigger, "/mock_hardware/clear_faults", self._on_clear)
        self.attach_scanner()

    # -------------------------------------------------------------- faults
    def _on_params(self, params) -> SetParametersResult:
        try:
            for prm in params:
                self.apply_fault(prm.name, prm.value)
        except (ValueError, KeyError, IndexError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def apply_fault(self, name: str, value) -> None:
        """Apply one fault parameter ``<board>.<key>`` to the emulator (ValueError if invalid)."""
        if "." not in name:
            return
        board, key = name.split(".", 1)
        if board not in self.robot.devices:
            return
        dev = self.robot.devices[board]
        fw = dev.fw
        if key == "unplugged":
            dev.unplug() if value else dev.replug()
        elif key in ("garble_prob", "drop_prob"):
            if not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1]")
            setattr(dev, key, float(value))
        elif key == "delay_s":
            if float(value) < 0:
                raise ValueError(f"{name} must be >= 0")
            dev.delay_s = float(value)
        elif key == "silent":
            dev.silent = bool(value)
        elif key == "stuck_channels":
            ch = [int(c) for c in value if int(c) >= 0]
            if any(c >= fw.n for c in ch):
                raise ValueError(f"{name}: channel beyond {fw.n - 1}")
            with fw.lock:
                fw.stuck[:] = False
                fw.stuck[ch] = True
        elif key == "external_load_n":
            arr = np.asarray(value, dtype=float)
            if arr.size != fw.n:
                raise ValueError(f"{name} needs {fw.n} values")
            with fw.lock:
                fw.ext_load_n[:] = arr
        elif key in ("leaking_bars", "leak_tau_s"):
            bars = value if key == "leaking_bars" else self.get_parameter("pneumatics.leaking_bars").value
            tau = float(value) if key == "leak_tau_s" else self.get_parameter("pneumatics.leak_tau_s").value
            names = [b for b in bars if b]
            unknown = [b for b in names if b not in self.cfg["boards"][board]["bars"]]
            if unknown:
                raise ValueError(f"unknown bar(s) {unknown}")
            if tau <= 0:
                raise ValueError("leak_tau_s must be > 0")
            healthy = float(self.cfg["emulator"]["pneumatic"]["leak_tau_s"])
            idx = [self.cfg["boards"][board]["bars"].index(b) for b in names]
            with fw.lock:
                fw.leak_tau[:] = healthy
                fw.leak_tau[idx] = tau

    def _on_clear(self, request, response):
        for name, dev in self.robot.devices.items():
            dev.clear_faults()
            dev.replug()
            with dev.fw.lock:
                if hasattr(dev.fw, "stuck"):
                    dev.fw.stuck[:] = False
                    dev.fw.ext_load_n[:] = 0.0
                if hasattr(dev.fw, "leak_tau"):
                    dev.fw.leak_tau[:] = float(self.cfg["emulator"]["pneumatic"]["leak_tau_s"])
        response.success, response.message = True, "all faults cleared"
        return response

    # ------------------------------------------------------------ robot state
    def robot_state(self) -> dict:
        """Ground truth of the emulated robot, SI units, for the simulated scanner/skin:
        ``{"actuators": {joint: stroke_m}, "platforms": {joint: position_m}, "bars": {bar: pressure_pa}}``."""
        out = {"actuators": {}, "platforms": {}, "bars": {}}
        for name, b in self.cfg["boards"].items():
            fw = self.robot.devices[name].fw
            with fw.lock:
                if b["type"] == "actuator":
                    out["actuators"].update(zip(b["joints"], map(float, fw.x)))
                elif b["type"] == "stepper":
                    out["platforms"].update(zip(b["joints"], map(float, fw.true_x)))
                else:
                    out["bars"].update(zip(b["bars"], map(float, fw.p)))
        return out

    def attach_scanner(self) -> None:
        """HOOK (the lead wires it): serve ``/scanner/capture`` (CaptureScan).

        Intended wiring: ``skin = predictor(self.robot_state())`` using the physics
        predictor, then ``mannequin.hardware.scanner`` samples/perturbs ``skin`` into the
        response cloud. Left empty here: no physics in the hardware room.
        """
        return None

    def destroy_node(self):
        self.robot.close()
        return super().destroy_node()


def main(args=None) -> int:
    rclpy.init(args=args)
    node = None
    try:
        node = MockHardwareNode()
        ex = MultiThreadedExecutor(num_threads=2)
        ex.add_node(node)
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
