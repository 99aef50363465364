"""deformation_predictor: the Laplacian + neo-Hookean FEM skin predictor as a ROS 2 service.

Service ``/deformation/predict`` (mannequin_interfaces/srv/PredictDeformation): joint
positions (strokes and platform positions, m) and jamming pressures (Pa) in, the predicted
outer skin (shape_msgs/Mesh, frame ``mannequin_base``) and how it was obtained out.  Bad
requests (wrong length, NaN, out of range, unknown names or fidelity) get
``success=false`` with the reason; the node keeps serving.

A named request that leaves out the platform joints predicts them at their rest
positions. Duplicate joint or bar names are refused; ``tolerance_m`` below
``min_tolerance_m`` is refused. One prediction runs at a time, ``queue_depth`` wait (each at
most ``queue_timeout_s``), further requests are answered "busy: ..." at once.

Action ``/deformation/predict_skin`` (PredictSkin): the same request and answer, with feedback
(Newton iterations so far) and cancel, taken between two Newton iterations of the shell
model (the tet contrast model runs to its end); it shares the service's queue.

Topic ``/deformation/skin`` (visualization_msgs/Marker, TRIANGLE_LIST; reliable, transient
local, so RViz started later shows it): the last prediction, when the request sets
``publish_marker``.

Parameters (config/deformation_predictor.yaml) are those of
``mannequin.physics.predictor.DEFAULTS`` plus ``frame_id`` and ``marker_color_rgba``;
tolerances and iteration limits may be changed at run time, the scene and mesh not.
The algorithms live in ``mannequin.physics``; this module only adapts messages.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from geometry_msgs.msg import Point
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.action import ActionServer, CancelResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker

from mannequin.config import node_parameters
from mannequin.guards import AdmissionGate, Busy, answer_errors, require_unique
from mannequin.nodes import latched_qos, run_node, service_qos, throttled
from mannequin.nodes.conversions import mesh_to_msg
from mannequin.physics.predictor import DEFAULTS, FIDELITIES, Predictor, check_params, with_calibration
from mannequin.physics.shell.solver import SolveCancelled
from mannequin_interfaces.action import PredictSkin

NODE_NAME = "deformation_predictor"
CONFIG_FILE = "deformation_predictor.yaml"

_DESCRIPTIONS = {
    "scene": "scene to predict on: square (paper's 100 mm sample) | shoulder_like (27-patch tet stand-in) "
    "| skin (the robot's skin from geometry.skin and config/robot.yaml) | square_tet",
    "model": "skin and square scenes: shell (thin-shell laminate on the skin's surface mesh) | tet (tetrahedra)",
    "step_max_m": "shell continuation along the load path: largest joint change per load step [m]",
    "jump_tol_m": "shell continuation: a vertex moving this far beyond the rods in one step is checked for a "
    "jump (snap-through, buckle) [m]",
    "line_search_expansions": "shell Newton: a step on the projected Hessian that lowers the energy at full length is "
    "doubled up to this many times while the energy keeps falling (0: plain backtracking)",
    "quasi_newton_iterations": "shell: a load step of at most 2 mm from the last converged state starts at its "
    "tangent and runs this many L-BFGS iterations on that state's factorised Hessian before Newton (0: Newton only)",
    "tension_field": "shell: the layers' relaxed (tension-field) membrane energy, no stiffness against compression "
    "across, as a wrinkling sheet; false: the plain plane-stress energy",
    "tension_field_residual": "shell, tension_field: share in [0, 1] of the plain membrane energy kept where the "
    "skin is compressed across (0: none; the slack skin is then held by its bending alone)",
    "layer_weight": "shell: the skin's and patches' own weight (silicone 1070 kg/m^3, along -z of the scene) as a "
    "load; the load path from rest starts where the skin settles under it",
    "mid_edge_form": "shell bending: angle (beta = h psi, one minimum per mid-edge angle) | sin (beta = h sin psi: "
    "periodic, so a mid-edge normal can settle turned over)",
    "cold_start": "shell: where Newton starts a cold solve: linear (the shell's linear response at rest) | laplacian "
    "(the Laplacian surface, paper eq. 12-13; it folds the gap strips between patches moved apart)",
    "skin_resolution": "geometry.skin resolution of the standard mesh (scene skin): draft|coarse|standard|fine",
    "reference_skin_resolution": "geometry.skin resolution of the reference mesh (scene skin)",
    "skin_layers": "skin elements through the skin's thickness on the standard mesh (scene skin, >= 1)",
    "reference_skin_layers": "skin elements through the skin's thickness on the reference mesh (scene skin, >= 1)",
    "element_order": "1: linear tetrahedra, 2: quadratic (10-node) tetrahedra on the standard mesh (bend without "
    "shear locking; about 10x the cost on the same mesh)",
    "reference_element_order": "element order (1 | 2) of the reference mesh",
    "resolution_m": "in-plane element size of the standard mesh [m]",
    "reference_resolution_m": "element size of the reference mesh [m]",
    "default_tolerance_m": "accuracy used when a request gives tolerance_m = 0 [m]",
    "coupling_tolerance_m": "skin/patch iteration ends below this surface change [m]",
    "max_couplings": "skin/patch iteration limit",
    "coupled_method": "coupled level: partitioned (paper's skin/patch iteration) | monolithic (one Newton solve)",
    "newton_tol": "relative force residual of the FEM sub-solves",
    "reference_newton_tol": "relative force residual of the reference solve",
    "newton_max_iter": "Newton iteration limit per solve (shell: per load step on a path)",
    "cold_start_max_iter": "shell: Newton iteration limit from the start of a cold solve (cold_start), before "
    "the continuation from rest",
    "sub_iterations": "Newton iterations per patch/skin sub-solve inside the coupling loop",
    "monolithic_load_steps": "load increments of the monolithic solve (halved where a step would invert)",
    "fem_pass_newton_iterations": "fem_pass: Newton iterations of the pass (shell; tet with coupled_method monolithic)",
    "chord_below": "below this relative residual Newton reuses the last factorised stiffness (0: never)",
    "warm_start_max_m": "coupled (monolithic): start Newton from a cached converged state within this distance "
    "in every joint, same bar pressures [m] (0: always from the Laplacian start or rest)",
    "warm_start_cache": "converged coupled states kept for warm starts",
    "lambda_over_mu": "Lame lambda / mu of the silicones (near-incompressibility)",
    "laplacian_weight": "weight of the patch constraints in the Laplacian least squares",
    "asap_iterations": "rotation-fit / solve alternations of the Laplacian stage",
    "expected_error_laplacian_m": "calibrated Hausdorff error of the laplacian level [m]",
    "expected_error_fem_pass_m": "calibrated Hausdorff error of the fem_pass level [m]",
    "expected_error_coupled_m": "calibrated Hausdorff error of the coupled level [m]",
    "expected_time_laplacian_s": "calibrated wall time of the laplacian level [s] (0: unknown)",
    "expected_time_fem_pass_s": "calibrated wall time of the fem_pass level [s] (0: unknown)",
    "expected_time_coupled_s": "calibrated wall time of the coupled level [s] (0: unknown)",
    "expected_time_reference_s": "calibrated wall time of the reference level [s] (0: unknown)",
    "stroke_min_m": "smallest actuator stroke accepted [m]",
    "stroke_max_m": "largest actuator stroke accepted [m]",
    "platform_min_m": "smallest platform position accepted [m]",
    "platform_max_m": "largest platform position accepted [m]",
    "pressure_min_pa": "lowest jamming gauge pressure accepted [Pa]",
    "pressure_max_pa": "highest jamming gauge pressure accepted [Pa]",
    "frame_id": "frame of the predicted skin mesh and marker",
    "marker_color_rgba": "colour of the /deformation/skin marker (r, g, b, a in [0, 1])",
}
#: the node's own parameters (not the predictor's): default, description
_NODE_PARAMS = {
    "min_tolerance_m": (0.001, "smallest tolerance_m a request may ask for [m]; below it the request is refused"),
    "queue_depth": (8, "predictions waiting while one runs (read at start); more are refused 'busy' at once"),
    "queue_timeout_s": (600.0, "longest wait of a queued prediction before it is refused 'busy' [s] (read at start)"),
}
#: parameters that may change while running (the mesh and its factorisation may not)
_RUNTIME = {
    "default_tolerance_m",
    "coupling_tolerance_m",
    "max_couplings",
    "coupled_method",
    "newton_tol",
    "fem_pass_newton_iterations",
    "newton_max_iter",
    "cold_start_max_iter",
    "sub_iterations",
    "warm_start_max_m",
    "warm_start_cache",
    "expected_error_laplacian_m",
    "expected_error_fem_pass_m",
    "expected_error_coupled_m",
    "expected_time_laplacian_s",
    "expected_time_fem_pass_s",
    "expected_time_coupled_s",
    "expected_time_reference_s",
    "marker_color_rgba",
}


def _element_count(scene) -> str:
    """``"<n> tets"`` of a tetrahedral scene, ``"<n> shell triangles"`` of a shell scene."""
    for attr, what in (("tets", "tets"), ("faces", "shell triangles"), ("triangles", "shell triangles")):
        arr = getattr(scene, attr, None)
        if arr is not None and hasattr(arr, "shape"):
            return f"{arr.shape[0]} {what}"
    return "elements unknown"


def marker_message(vertices, faces, frame_id, rgba, stamp) -> Marker:
    """visualization_msgs/Marker TRIANGLE_LIST of the skin (3 points per triangle)."""
    m = Marker()
    m.header.frame_id = frame_id
    m.header.stamp = stamp
    m.ns = "deformation"
    m.id = 0
    m.type = Marker.TRIANGLE_LIST
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = 1.0
    m.color = ColorRGBA(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))
    pts = np.asarray(vertices)[np.asarray(faces).ravel()]
    m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in pts]
    return m


class DeformationPredictorNode(Node):
    """rclpy adapter around :class:`mannequin.physics.predictor.Predictor`."""

    def __init__(self, predictor: Predictor | None = None, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        from mannequin_interfaces.srv import PredictDeformation

        from_file = node_parameters(CONFIG_FILE, NODE_NAME)
        # DEFAULTS, the generated calibration of the configured scene, then the parameter file
        defaults = {"frame_id": "mannequin_base", "marker_color_rgba": [0.95, 0.75, 0.6, 0.9]}
        defaults.update(with_calibration({k: v for k, v in from_file.items() if k in DEFAULTS}))
        defaults.update(from_file)
        undescribed = {
            k: "predictor parameter (mannequin.physics.predictor.DEFAULTS)" for k in DEFAULTS if k not in _DESCRIPTIONS
        }
        for name, description in {**_DESCRIPTIONS, **undescribed}.items():
            value = defaults[name]
            if isinstance(value, int) and not isinstance(value, bool) and isinstance(DEFAULTS.get(name), float):
                value = float(value)
            self.declare_parameter(
                name, value, ParameterDescriptor(description=description, read_only=name not in _RUNTIME)
            )
        params = {k: self.get_parameter(k).value for k in DEFAULTS}
        t0 = time.perf_counter()
        self.predictor = predictor if predictor is not None else Predictor.from_params(params)
        if predictor is not None:
            self.predictor.params.update({k: params[k] for k in _RUNTIME if k in DEFAULTS})
        self._sync_expected_errors()
        for name, (default, description) in _NODE_PARAMS.items():
            value = defaults.get(name, default)
            self.declare_parameter(
                name,
                type(default)(value),
                ParameterDescriptor(description=description, read_only=name in ("queue_depth", "queue_timeout_s")),
            )
        if not self.get_parameter("min_tolerance_m").value > 0:
            raise ValueError("min_tolerance_m must be > 0")
        self._gate = AdmissionGate(
            "/deformation/predict",
            1,
            self.get_parameter("queue_depth").value,
            self.get_parameter("queue_timeout_s").value,
        )
        # + the parameter services, + the action's goal / cancel callbacks beside a running goal
        self.executor_threads = self._gate.threads_needed + 2
        self.add_on_set_parameters_callback(self._on_parameters)
        self.marker_pub = self.create_publisher(Marker, "/deformation/skin", latched_qos())
        self.srv = self.create_service(
            PredictDeformation,
            "/deformation/predict",
            answer_errors(self._on_predict, self.get_logger(), "/deformation/predict"),
            qos_profile=service_qos(self._gate),
            callback_group=ReentrantCallbackGroup(),
        )
        self.action = ActionServer(
            self,
            PredictSkin,
            "/deformation/predict_skin",
            execute_callback=self._execute_predict,
            cancel_callback=lambda _: CancelResponse.ACCEPT,
            callback_group=ReentrantCallbackGroup(),
        )
        self.get_logger().info(
            f"ready: scene {self.predictor.scene.name}, {_element_count(self.predictor.scene)}, "
            f"{len(self.predictor.joint_names)} joints, {len(self.predictor.bar_names)} bars "
            f"(built in {time.perf_counter() - t0:.2f} s)"
        )

    def _sync_expected_errors(self):
        for level in ("laplacian", "fem_pass", "coupled"):
            self.predictor.expected_error_m[level] = float(self.predictor.params[f"expected_error_{level}_m"])

    def _on_parameters(self, params):
        for p in params:
            if p.name == "min_tolerance_m" and not (np.isfinite(p.value) and p.value > 0):
                return SetParametersResult(successful=False, reason="min_tolerance_m must be > 0")
            if p.name == "coupled_method" and p.value not in ("partitioned", "monolithic"):
                return SetParametersResult(successful=False, reason="coupled_method: partitioned | monolithic")
            if p.name in DEFAULTS:
                v = p.value
                if isinstance(v, (int, float)) and not isinstance(v, bool) and (not np.isfinite(v) or v < 0):
                    return SetParametersResult(successful=False, reason=f"{p.name} must be >= 0 and finite")
        try:
            check_params({p.name: p.value for p in params})
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        for p in params:
            if p.name in DEFAULTS:
                self.predictor.params[p.name] = p.value
        self._sync_expected_errors()
        return SetParametersResult(successful=True)

    def _joints(self, request):
        """(names or None, positions): platforms a named request leaves out are at rest."""
        names = require_unique(request.joint_names, "joint_names")
        q = [float(v) for v in request.joint_positions]
        if not names:
            return None, q
        if len(names) != len(q):
            raise ValueError(f"{len(names)} joint names for {len(q)} joint positions")
        known = list(self.predictor.joint_names)
        rest = dict(zip(known, (float(v) for v in self.predictor.joint_rest)))
        for n in known:
            if n not in names and n.startswith("platform_"):
                names.append(n)
                q.append(rest[n])
        return names, q

    def _check(self, request):
        """(fidelity, tolerance, joint names, joint positions) of a request; ValueError naming
        what is wrong."""
        fidelity = request.fidelity.strip()
        if fidelity and fidelity not in FIDELITIES:
            raise ValueError(f"unknown fidelity {fidelity!r}: expected one of {list(FIDELITIES)} or empty")
        if len(request.bar_names) != len(request.bar_pressure_pa):
            if len(request.bar_names) or len(request.bar_pressure_pa) != len(self.predictor.bar_names):
                raise ValueError(f"{len(request.bar_names)} bar names for {len(request.bar_pressure_pa)} pressures")
        require_unique(request.bar_names, "bar_names")
        tol = float(request.tolerance_m)
        if not np.isfinite(tol) or tol < 0:
            raise ValueError(f"tolerance_m must be >= 0 (0 = default), got {tol}")
        tol_min = float(self.get_parameter("min_tolerance_m").value)
        if 0 < tol < tol_min:
            raise ValueError(
                f"tolerance_m {tol:g} m is below min_tolerance_m {tol_min:g} m (no level is "
                "calibrated that fine; 0 = default)"
            )
        joint_names, q = self._joints(request)
        return fidelity, tol, joint_names, q

    def _on_predict(self, request, response):
        try:
            checked = self._check(request)
        except ValueError as exc:
            response.success = False
            response.message = f"bad request: {exc}"
            return response
        with self._gate.slot():
            return self._predict(request, response, *checked)

    def _execute_predict(self, goal_handle):
        """/deformation/predict_skin: the service's work as an action, feedback after every Newton
        iteration (at most 5 a second) and cancel between two iterations."""
        t0 = time.perf_counter()
        res = PredictSkin.Result()
        on_iteration = throttled(
            lambda n: goal_handle.publish_feedback(
                PredictSkin.Feedback(iterations=n, elapsed_s=time.perf_counter() - t0, detail=f"{n} Newton iterations")
            )
        )

        try:
            checked = self._check(goal_handle.request)
            with self._gate.slot():
                self._predict(
                    goal_handle.request,
                    res,
                    *checked,
                    should_stop=lambda: goal_handle.is_cancel_requested,
                    on_iteration=on_iteration,
                )
        except SolveCancelled as exc:
            goal_handle.canceled()
            res.success, res.message = False, f"{exc} ({time.perf_counter() - t0:.2f} s)"
            return res
        except (ValueError, Busy) as exc:
            goal_handle.abort()
            res.success, res.message = False, (f"bad request: {exc}" if isinstance(exc, ValueError) else str(exc))
            return res
        (goal_handle.succeed if res.success else goal_handle.abort)()
        return res

    def _predict(self, request, response, fidelity, tol, joint_names, q, should_stop=None, on_iteration=None):
        try:
            pred = self.predictor.predict(
                np.asarray(q, dtype=float),
                np.asarray(request.bar_pressure_pa, dtype=float),
                tolerance_m=tol if tol > 0 else None,
                fidelity=fidelity or None,
                joint_names=joint_names,
                bar_names=list(request.bar_names) or None,
                should_stop=should_stop,
                on_iteration=on_iteration,
            )
        except SolveCancelled:
            raise
        except ValueError as exc:
            response.success = False
            response.message = f"bad request: {exc}"
            return response
        except Exception as exc:  # noqa: BLE001 - a solver failure must not take the node down
            self.get_logger().error(f"prediction failed: {exc!r}")
            response.success = False
            response.message = f"prediction failed: {exc!r}"
            return response
        response.success = True
        response.message = pred.reason
        response.fidelity_used = pred.fidelity_used
        response.expected_error_m = float(pred.expected_error_m)
        response.iterations = int(pred.iterations)
        response.residual = float(pred.residual) if np.isfinite(pred.residual) else 0.0
        response.converged = bool(pred.converged)
        response.stage_names = list(pred.stage_times_s)
        response.stage_times_s = [float(v) for v in pred.stage_times_s.values()]
        response.max_displacement_m = float(pred.max_displacement_m)
        response.skin = mesh_to_msg(pred.skin_vertices, pred.faces)
        if request.publish_marker:
            self.marker_pub.publish(
                marker_message(
                    pred.skin_vertices,
                    pred.faces,
                    self.get_parameter("frame_id").value,
                    self.get_parameter("marker_color_rgba").value,
                    self.get_clock().now().to_msg(),
                )
            )
        return response


def main(args=None) -> int:
    return run_node(DeformationPredictorNode, args, num_threads=2)


if __name__ == "__main__":
    sys.exit(main())
