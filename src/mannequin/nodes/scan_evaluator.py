"""scan_evaluator: align a scan to a target and measure the shape error, as a ROS 2 service.

Service ``/scan/evaluate`` (mannequin_interfaces/srv/EvaluateScan): a scan (file path or
sensor_msgs/PointCloud2, metres) and a target (file path, shape_msgs/Mesh, or, when both
are empty, the last skin prediction seen on ``skin_topic``) in; the scan -> target
transform, the registration's fitness / inlier RMSE / trust, and the point-to-surface
errors (symmetric Hausdorff, both one-sided maxima, mean, RMS, p95, per region) out.
Bad requests (empty, one-point, collinear or NaN clouds, millimetre data, unreadable
files, no target) get ``success=false`` with the reason; the node keeps serving.

``heatmap_path`` is a file name (.png/.pdf/.svg) relative to the parameter ``results_dir``;
absolute paths, ``..``, symlinks leading out, directories are refused
(:func:`mannequin.guards.output_path`). One evaluation runs at a time, ``queue_depth`` wait
(each at most ``queue_timeout_s``), further requests are answered "busy: ..." at once.

Topic ``/scan/error_cloud`` (sensor_msgs/PointCloud2 with an ``rgb`` field, frame
``frame_id``, transient local): the aligned scan coloured by its distance to the target
(blue 0 .. red ``error_color_max_m``), for RViz.

Region labels of a target: a file ``<target_path>.regions.npy`` (one label per vertex,
names or codes into neck|shoulder|chest|back|upper_arm), else garment landmarks found on
the target itself (``mannequin.geometry.skin.region_labels``); a target without a
recognisable body gets only the region ``all``.

Parameters: config/scan_evaluator.yaml (registration parameters of
``mannequin.registration.RegistrationConfig`` plus the node's own); all may change at run
time (prepared targets are then rebuilt). The algorithms live in
``mannequin.registration``; this module only adapts messages.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
from collections import OrderedDict

import numpy as np
from geometry_msgs.msg import Transform
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import Marker

from mannequin.config import node_parameters
from mannequin.guards import AdmissionGate, answer_errors, default_results_dir, output_path, write_output
from mannequin.nodes import latched_qos, run_node, service_qos
from mannequin.nodes.conversions import mesh_from_msg
from mannequin.registration import (
    REGION_NAMES,
    RegistrationConfig,
    error_colors,
    evaluate,
    prepare_target,
    write_heatmap,
)
from mannequin.registration.io import (
    check_mesh,
    load_mesh,
    load_points,
    pointcloud2_from_points,
    points_from_pointcloud2,
)
from mannequin.registration.metrics import region_labels

NODE_NAME = "scan_evaluator"
CONFIG_FILE = "scan_evaluator.yaml"

_REG_DESCRIPTIONS = {
    "voxel_m": "coarse voxel for features/RANSAC [m]; 0 = target bbox diagonal / voxel_divisions",
    "voxel_divisions": "target bbox diagonal / automatic voxel (fidelity knob)",
    "fine_voxel_m": "voxel of the final ICP [m]; 0 = voxel_m / 4",
    "normal_radius_factor": "normal estimation radius / voxel",
    "feature_radius_factor": "FPFH feature radius / voxel",
    "feature_max_nn": "neighbours per FPFH histogram",
    "ransac_distance_factor": "RANSAC inlier distance / voxel",
    "ransac_max_iterations": "RANSAC iteration limit per run",
    "ransac_confidence": "RANSAC stopping confidence",
    "global_restarts": "at most this many RANSAC runs; the best after a coarse ICP wins",
    "early_accept_fitness": "a candidate with this coarse fitness ends the global search (> 1: never)",
    "accept_good_init": "let an already good initial pose skip the global search",
    "icp_iterations": "ICP iterations per scale",
    "icp_scales": "ICP max correspondence distances / voxel_m, coarse to fine",
    "robust_kernel": "ICP robust kernel: tukey | huber | none",
    "max_fine_points": "scan points used by the final ICP",
    "fitness_distance_m": "inlier distance of fitness and RMSE [m]; 0 = last ICP scale distance",
    "trust_min_fitness": "trusted only with at least this inlier fraction",
    "trust_max_inlier_rmse_m": "trusted only with an inlier RMS distance below this [m]",
    "seed": "RANSAC and subsampling seed",
}
_NODE_DEFAULTS = {
    "frame_id": ("mannequin_base", "frame of the target and of /scan/error_cloud"),
    "error_cloud_max_points": (200000, "points published on /scan/error_cloud (random subset; 0 = all)"),
    "error_color_max_m": (0.005, "distance drawn red in the error cloud and heat map [m]; 0 = 99th percentile"),
    "target_cache_size": (4, "prepared targets kept for repeated requests"),
    "skin_topic": ("/deformation/skin", "Marker (TRIANGLE_LIST) of the current skin, the target when none is given"),
    "region_source": ("auto", "auto: <target>.regions.npy, else garment landmarks | landmarks | none"),
    "results_dir": (
        "",
        "directory of the heat maps a request names (heatmap_path is relative to it; "
        "empty = $MANNEQUIN_RESULTS_DIR/scan_evaluator or ~/mannequin_results/scan_evaluator)",
    ),
    "queue_depth": (8, "evaluations waiting while one runs (read at start); more are refused 'busy' at once"),
    "queue_timeout_s": (300.0, "longest wait of a queued evaluation before it is refused 'busy' [s] (read at start)"),
}
#: heat map formats matplotlib writes
_HEATMAP_SUFFIXES = (".png", ".pdf", ".svg")
_REGION_SOURCES = ("auto", "landmarks", "none")


def transform_message(T) -> Transform:
    """geometry_msgs/Transform of a 4x4 rigid transform."""
    msg = Transform()
    msg.translation.x, msg.translation.y, msg.translation.z = (float(x) for x in T[:3, 3])
    qx, qy, qz, qw = Rotation.from_matrix(T[:3, :3]).as_quat()
    msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = float(qx), float(qy), float(qz), float(qw)
    return msg


def mesh_from_marker(marker: Marker) -> tuple[np.ndarray, np.ndarray]:
    """Indexed mesh from a TRIANGLE_LIST marker (3 points per triangle, shared corners merged)."""
    import trimesh

    p = np.array([[q.x, q.y, q.z] for q in marker.points], dtype=np.float64).reshape(-1, 3)
    if len(p) < 3 or len(p) % 3:
        raise ValueError(f"skin marker has {len(p)} points, not a triangle list")
    m = trimesh.Trimesh(p, np.arange(len(p)).reshape(-1, 3), process=False)
    m.merge_vertices()
    return np.asarray(m.vertices), np.asarray(m.faces)


class ScanEvaluatorNode(Node):
    """rclpy adapter around :func:`mannequin.registration.evaluate`."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        from mannequin_interfaces.srv import EvaluateScan

        from_file = node_parameters(CONFIG_FILE, NODE_NAME, missing_ok=True)
        reg_defaults = RegistrationConfig().as_dict()
        for name, description in _REG_DESCRIPTIONS.items():
            value = from_file.get(name, reg_defaults[name])
            if isinstance(reg_defaults[name], float):
                value = float(value)
            elif isinstance(reg_defaults[name], tuple):
                value = [float(x) for x in value]
            self.declare_parameter(name, value, ParameterDescriptor(description=description))
        for name, (default, description) in _NODE_DEFAULTS.items():
            value = from_file.get(name, default)
            value = float(value) if isinstance(default, float) else value
            self.declare_parameter(name, value, ParameterDescriptor(description=description))
        self.config = self._registration_config({})
        self._check_node_params({})
        self.add_on_set_parameters_callback(self._on_parameters)

        self._cache: OrderedDict = OrderedDict()
        self._skin: tuple | None = None  # (vertices, faces, key) of the last skin marker
        self.cloud_pub = self.create_publisher(PointCloud2, "/scan/error_cloud", latched_qos())
        self.create_subscription(Marker, self.get_parameter("skin_topic").value, self._on_skin, 1)
        self._gate = AdmissionGate(
            "/scan/evaluate",
            1,
            int(self.get_parameter("queue_depth").value),
            float(self.get_parameter("queue_timeout_s").value),
        )
        self.executor_threads = self._gate.threads_needed + 1  # + parameter services and the skin topic
        self.srv = self.create_service(
            EvaluateScan,
            "/scan/evaluate",
            answer_errors(self._on_evaluate, self.get_logger(), "/scan/evaluate"),
            qos_profile=service_qos(self._gate),
            callback_group=ReentrantCallbackGroup(),
        )
        self._rng = np.random.default_rng(0)
        self.get_logger().info("ready: /scan/evaluate, publishing /scan/error_cloud")

    # ------------------------------------------------------------ parameters
    def _registration_config(self, changed: dict) -> RegistrationConfig:
        values = {n: changed.get(n, self.get_parameter(n).value) for n in _REG_DESCRIPTIONS}
        return RegistrationConfig.from_dict(values)

    def _check_node_params(self, changed: dict) -> None:
        get = lambda n: changed.get(n, self.get_parameter(n).value)  # noqa: E731
        if get("region_source") not in _REGION_SOURCES:
            raise ValueError(f"region_source must be one of {_REGION_SOURCES}, got {get('region_source')!r}")
        for n in ("error_cloud_max_points", "target_cache_size", "error_color_max_m"):
            if not get(n) >= 0:
                raise ValueError(f"{n} must be >= 0, got {get(n)}")

    def _on_parameters(self, params):
        changed = {p.name: p.value for p in params}
        try:
            config = self._registration_config(changed)
            self._check_node_params(changed)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if config != self.config:
            self.config = config
            self._cache.clear()  # prepared targets depend on the voxel sizes
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------ targets
    def _on_skin(self, marker: Marker) -> None:
        if marker.type != Marker.TRIANGLE_LIST or marker.action != Marker.ADD:
            return
        try:
            v, f = mesh_from_marker(marker)
        except ValueError as exc:
            self.get_logger().warning(f"ignoring skin marker: {exc}")
            return
        self._skin = (v, f, ("skin", hashlib.sha1(v.tobytes() + f.tobytes()).hexdigest()))

    def _target(self, request):
        """(PreparedTarget, region labels or None, note) for a request, cached."""
        path = request.target_path.strip()
        sidecar = None
        if path:
            if not os.path.isfile(path):
                raise ValueError(f"target_path {path}: no such file")
            st = os.stat(path)
            key = ("file", os.path.abspath(path), st.st_mtime_ns, st.st_size)
            sidecar = path + ".regions.npy"
            load = lambda: load_mesh(path)  # noqa: E731
        elif len(request.target.vertices):
            v, f = mesh_from_msg(request.target)
            v, f = check_mesh(v, f, name="target mesh")
            key = ("mesh", hashlib.sha1(v.tobytes() + f.tobytes()).hexdigest())
            load = lambda: (v, f)  # noqa: E731
        elif self._skin is not None:
            v, f, key = self._skin
            load = lambda: (v, f)  # noqa: E731
        else:
            raise ValueError(
                "no target: give target_path or target, or publish a skin prediction on "
                f"{self.get_parameter('skin_topic').value}"
            )
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        v, f = load()
        prepared = prepare_target(v, f, self.config)
        region, note = self._regions(prepared.vertices, prepared.faces, sidecar)
        entry = (prepared, region, note)
        size = int(self.get_parameter("target_cache_size").value)
        if size > 0:
            self._cache[key] = entry
            while len(self._cache) > size:
                self._cache.popitem(last=False)
        return entry

    def _regions(self, v, f, sidecar):
        source = self.get_parameter("region_source").value
        if source == "none":
            return None, ""
        if source == "auto" and sidecar and os.path.isfile(sidecar):
            labels = np.load(sidecar, allow_pickle=False)
            region_labels(labels, len(v), REGION_NAMES)  # validates; raises ValueError with the reason
            return labels, ""
        try:
            import trimesh

            from mannequin.geometry.skin import region_labels as landmark_regions

            return landmark_regions(trimesh.Trimesh(v, f, process=False)), ""
        except Exception as exc:  # noqa: BLE001 - any landmark failure means "no regions"
            return None, f"no region labels ({exc})"

    # ------------------------------------------------------------ service
    def _scan(self, request) -> np.ndarray:
        path = request.scan_path.strip()
        if path:
            return load_points(path)
        if request.scan.width * request.scan.height == 0:
            raise ValueError("scan: the point cloud is empty (no scan_path and an empty scan)")
        return points_from_pointcloud2(request.scan)

    def _on_evaluate(self, request, response):
        t0 = time.perf_counter()
        try:
            root = self.get_parameter("results_dir").value or default_results_dir(NODE_NAME)
            heatmap = (
                output_path(root, request.heatmap_path, _HEATMAP_SUFFIXES, "heatmap_path")
                if request.heatmap_path
                else None
            )
        except (ValueError, OSError) as exc:
            response.success, response.message = False, f"bad request: {exc}"
            return response
        with self._gate.slot():
            return self._evaluate(request, response, heatmap, t0)

    def _evaluate(self, request, response, heatmap, t0):
        try:
            scan = self._scan(request)
            target, region, note = self._target(request)
            ev = evaluate(
                scan, target=target, target_region=region, config=self.config, skip_global=request.skip_global
            )
        except ValueError as exc:
            response.success = False
            response.message = f"bad request: {exc}"
            response.time_s = time.perf_counter() - t0
            return response
        except Exception as exc:  # noqa: BLE001 - a failure must not take the node down
            self.get_logger().error(f"evaluation failed: {exc!r}")
            response.success = False
            response.message = f"evaluation failed: {exc!r}"
            response.time_s = time.perf_counter() - t0
            return response
        vmax = float(self.get_parameter("error_color_max_m").value) or None
        notes = [note] if note else []
        if heatmap is not None:
            try:
                response.heatmap_path = write_output(heatmap, lambda tmp: write_heatmap(ev, tmp, vmax_m=vmax))
            except Exception as exc:  # noqa: BLE001 - the numbers are still valid without the picture
                notes.append(f"heat map not written ({exc})")
        self._publish_cloud(ev.aligned_points, ev.metrics.distance_m, vmax)

        reg, m = ev.registration, ev.metrics
        response.success = True
        response.trusted = reg.trusted
        response.fitness = reg.fitness
        response.inlier_rmse_m = reg.inlier_rmse_m
        response.scan_to_target = transform_message(reg.transform)
        response.hausdorff_m = m.hausdorff_m
        response.scan_to_target_max_m = m.scan_to_target.max_m
        response.target_to_scan_max_m = m.target_to_scan.max_m
        response.mean_m = m.scan_to_target.mean_m
        response.rms_m = m.scan_to_target.rms_m
        response.p95_m = m.scan_to_target.p95_m
        response.regions = [self._region_msg(name, s) for name, s in m.regions.items()]
        response.time_s = time.perf_counter() - t0
        trust = (
            "trusted"
            if reg.trusted
            else (
                f"NOT trusted (fitness {reg.fitness:.3f} < {self.config.trust_min_fitness}"
                f" or inlier RMSE {reg.inlier_rmse_m * 1e3:.2f} mm"
                f" > {self.config.trust_max_inlier_rmse_m * 1e3:.2f} mm)"
            )
        )
        response.message = "; ".join(
            [f"{len(scan)} points, {reg.method}, {trust}, p95 {m.scan_to_target.p95_m * 1e3:.3f} mm"] + notes
        )
        return response

    @staticmethod
    def _region_msg(name, stats):
        from mannequin_interfaces.msg import RegionError

        return RegionError(
            region=name,
            point_count=int(stats.count),
            mean_m=float(stats.mean_m),
            rms_m=float(stats.rms_m),
            p95_m=float(stats.p95_m),
            max_m=float(stats.max_m),
        )

    def _publish_cloud(self, points, distance_m, vmax):
        n = int(self.get_parameter("error_cloud_max_points").value)
        if n and len(points) > n:
            idx = np.sort(self._rng.choice(len(points), n, replace=False))
            points, distance_m = points[idx], distance_m[idx]
        msg = pointcloud2_from_points(
            points,
            error_colors(distance_m, vmax),
            frame_id=self.get_parameter("frame_id").value,
            stamp=self.get_clock().now().to_msg(),
        )
        self.cloud_pub.publish(msg)


def main(args=None) -> int:
    return run_node(ScanEvaluatorNode, args, num_threads=2)


if __name__ == "__main__":
    sys.exit(main())
