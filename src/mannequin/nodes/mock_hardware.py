"""``mock_hardware``: the three controller boards emulated on pseudo-terminals.

Starts :class:`mannequin.simulation.emulator.EmulatedRobot` and links each board's pty at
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

Scanner: ``/scanner/capture`` (CaptureScan) scans the simulated robot's skin (the physics
predictor with perturbed parameters, :mod:`mannequin.simulation.robot`) as the 3D
scanner would (:mod:`mannequin.simulation.scanner`); see :meth:`MockHardwareNode.attach_scanner`.
A request's ``save_path`` is a ``.ply`` name relative to the parameter ``results_dir``
(absolute paths, ``..``, symlinks out of it, directories are refused:
:func:`mannequin.guards.output_path`). One capture runs at a time, ``scanner.queue_depth``
wait, further ones are answered "busy" at once. Each scan is also published on ``/scanner/cloud``
(reliable, transient local: the last scan), in the frame hardware.yaml's ``scanner.frame_id`` names.
"""

from __future__ import annotations

import numpy as np
import yaml
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from std_srvs.srv import Trigger

from mannequin.guards import AdmissionGate, answer_errors, default_results_dir, output_path, write_output
from mannequin.hardware.config import load_config, scanner_frame
from mannequin.nodes import latched_qos, run_node, service_qos
from mannequin.simulation.emulator import EmulatedRobot, MotionFirmwareTypes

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
        self.create_service(
            Trigger, "/mock_hardware/clear_faults", answer_errors(self._on_clear, self.get_logger(), "clear_faults")
        )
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
        for _name, dev in self.robot.devices.items():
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
        """Serve ``/scanner/capture`` (CaptureScan): the simulated robot's skin for the
        emulator's true joint positions and bar pressures (physics predictor with perturbed
        parameters, see :mod:`mannequin.simulation.robot`), scanned by
        :mod:`mannequin.simulation.scanner`. The model builds at start-up in the background
        (``simulated_robot.build_on_start``) or on the first capture; the cloud is also
        published on ``/scanner/cloud``."""
        import threading

        from sensor_msgs.msg import PointCloud2

        from mannequin_interfaces.srv import CaptureScan

        d = lambda desc: ParameterDescriptor(description=desc)  # noqa: E731
        self._scan_enabled = self.declare_parameter(
            "scanner.enabled", True, d("serve /scanner/capture (needs the physics model)")
        ).value
        self._scan_seed = int(self.declare_parameter("scanner.seed", 0, d("seed of scan sampling and pose")).value)
        self._sim_fidelity = self.declare_parameter(
            "simulated_robot.fidelity", "reference", d("predictor level of the simulated robot")
        ).value
        self._sim_newton_iterations = int(
            self.declare_parameter(
                "simulated_robot.newton_iterations",
                30,
                d("fem_pass: Newton iterations the simulated skin settles from its last state"),
            ).value
        )
        self._sim_perturbation = {
            "push_dir_sigma_rad": self.declare_parameter(
                "simulated_robot.push_dir_sigma_rad", 0.035, d("std of mount direction tilt [rad]")
            ).value,
            "backlash_m": self.declare_parameter(
                "simulated_robot.backlash_m", 2.0e-4, d("max joint backlash offset [m]")
            ).value,
            "lambda_over_mu_scale": self.declare_parameter(
                "simulated_robot.lambda_over_mu_scale", 1.3, d("scale of the silicones' lambda/mu")
            ).value,
            "seed": self.declare_parameter("simulated_robot.seed", 7, d("seed of the perturbations")).value,
        }
        build_on_start = self.declare_parameter(
            "simulated_robot.build_on_start",
            False,
            d("build the simulated robot at start-up (else on the first capture)"),
        ).value
        self._sim_skin = None
        self._sim_error = "simulated robot model not built"
        self._sim_ready = threading.Event()
        self._sim_build_lock = threading.Lock()
        self._scan_count = 0
        self.results_dir = self.declare_parameter(
            "results_dir",
            default_results_dir("mock_hardware"),
            d("directory of the files a capture request names (save_path is relative to it)"),
        ).value
        queue_depth = self.declare_parameter(
            "scanner.queue_depth", 4, d("captures waiting while one runs; more are refused 'busy'")
        ).value
        queue_timeout = self.declare_parameter(
            "scanner.queue_timeout_s", 300.0, d("longest wait of a queued capture [s]")
        ).value
        self._capture_gate = AdmissionGate("/scanner/capture", 1, int(queue_depth), float(queue_timeout))
        self.executor_threads = self._capture_gate.threads_needed + 2  # + clear_faults, parameters
        self._cloud_pub = self.create_publisher(PointCloud2, "/scanner/cloud", latched_qos())
        self.create_service(
            CaptureScan,
            "/scanner/capture",
            answer_errors(self._on_capture, self.get_logger(), "/scanner/capture"),
            qos_profile=service_qos(self._capture_gate),
            callback_group=ReentrantCallbackGroup(),
        )
        if not self._scan_enabled:
            self._sim_error = "scanner disabled (parameter scanner.enabled is false)"
            self._sim_ready.set()
        elif build_on_start:
            threading.Thread(target=self._build_simulated_skin, daemon=True).start()

    def _build_simulated_skin(self) -> None:
        """Build the simulated robot once; a second caller waits for the first build."""
        from mannequin.config import node_parameters
        from mannequin.simulation.robot import Perturbation, SimulatedSkin

        with self._sim_build_lock:
            if self._sim_ready.is_set():
                return
            try:
                params = node_parameters("deformation_predictor.yaml", "deformation_predictor")
                self._sim_skin = SimulatedSkin(
                    params,
                    Perturbation(**self._sim_perturbation),
                    self._sim_fidelity,
                    newton_iterations=self._sim_newton_iterations,
                )
                self.get_logger().info(
                    f"simulated robot ready ({self._sim_fidelity}, {len(self._sim_skin.joint_names)} joints)"
                )
            except Exception as exc:  # noqa: BLE001 - reported on every capture request
                self._sim_error = f"simulated robot model failed to build: {exc}"
                self.get_logger().error(self._sim_error)
            finally:
                self._sim_ready.set()

    def _on_capture(self, request, response):
        response.success = False
        try:
            save_to = (
                output_path(self.results_dir, request.save_path, (".ply",), "save_path") if request.save_path else None
            )
        except (ValueError, OSError) as exc:
            response.message = f"scan refused: {exc}"
            return response
        with self._capture_gate.slot():
            return self._capture(request, response, save_to)

    def _capture(self, request, response, save_to):
        from scipy.spatial.transform import Rotation

        from mannequin.registration.io import pointcloud2_from_points, save_points_ply
        from mannequin.simulation.scanner import MIN_SCAN_POINTS, ScannerConfig, simulate_scan

        if not self._sim_ready.is_set():
            self._build_simulated_skin()  # waits for a build already running
        if self._sim_skin is None:
            response.message = self._sim_error
            return response
        try:
            config = ScannerConfig(seed=self._scan_seed + self._scan_count).for_request(
                request.spacing_m, request.noise_m
            )
            state = self.robot_state()
            joints = {**state["actuators"], **state["platforms"]}
            vertices, faces, _ = self._sim_skin.skin(joints, state["bars"])
            scan = simulate_scan(vertices, faces, config, random_pose_on=request.random_pose)
        except ValueError as exc:
            response.message = f"scan refused: {exc}"
            return response
        if len(scan.points) < MIN_SCAN_POINTS:
            response.message = (
                f"scan failed: {len(scan.points)} points (fewer than {MIN_SCAN_POINTS}); "
                f"spacing_m {config.spacing_m:g} m is too coarse for this surface"
            )
            return response
        self._scan_count += 1
        response.cloud = pointcloud2_from_points(
            scan.points, frame_id=scanner_frame(self.cfg)[0], stamp=self.get_clock().now().to_msg()
        )
        if save_to is not None:
            try:
                response.path = write_output(save_to, lambda tmp: save_points_ply(tmp, scan.points))
            except (OSError, ValueError) as exc:
                response.message = f"scan taken but not saved: {exc}"
                return response
        R, t = scan.pose[:3, :3], scan.pose[:3, 3]
        qx, qy, qz, qw = Rotation.from_matrix(R).as_quat()
        tf = response.scanner_pose
        tf.translation.x, tf.translation.y, tf.translation.z = map(float, t)
        tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = map(float, (qx, qy, qz, qw))
        self._cloud_pub.publish(response.cloud)
        response.success = True
        response.message = f"{len(scan.points)} points ({scan.sampled_count} sampled, visible and outside holes)"
        return response

    def destroy_node(self):
        self.robot.close()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(MockHardwareNode, args, num_threads=2)


if __name__ == "__main__":
    raise SystemExit(main())
