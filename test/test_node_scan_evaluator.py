"""scan_evaluator node in-process: evaluation from files and messages, error cloud,
bad requests answered with success=false, node keeps serving, parameters."""

import math
import time

import numpy as np
import pytest
import trimesh
from rclpy.parameter import Parameter
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import PointCloud2

from mannequin.nodes.conversions import mesh_to_msg
from mannequin.registration import REGION_NAMES, pose_error, rigid_transform
from mannequin.registration.io import pointcloud2_from_points, save_points_ply, unpack_rgb
from mannequin.registration.synthetic import shoulder_like_mesh
from mannequin.simulation.scanner import ScannerConfig, simulate_scan
from mannequin_interfaces.srv import EvaluateScan


@pytest.fixture(scope="module")
def body():
    return shoulder_like_mesh(24)


@pytest.fixture(scope="module")
def scan(body):
    v, f, _ = body
    return simulate_scan(v, f, ScannerConfig(spacing_m=0.003, seed=21))


@pytest.fixture()
def evaluator(graph, tmp_path):
    from mannequin.nodes.scan_evaluator import ScanEvaluatorNode

    node = graph.add(
        ScanEvaluatorNode(
            context=graph.context, parameter_overrides=[Parameter("results_dir", value=str(tmp_path / "results"))]
        )
    )
    client_node = graph.node("evaluate_client")
    client = client_node.create_client(EvaluateScan, "/scan/evaluate")
    assert client.wait_for_service(timeout_sec=10.0)
    clouds = []
    client_node.create_subscription(PointCloud2, "/scan/error_cloud", clouds.append, 1)
    return graph, node, client, clouds


def _matrix(tf):
    q = [tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w]
    return rigid_transform(Rotation.from_quat(q).as_matrix(), [tf.translation.x, tf.translation.y, tf.translation.z])


def test_evaluates_files_with_regions_and_publishes_error_cloud(evaluator, body, scan, tmp_path):
    graph, node, client, clouds = evaluator
    v, f, region = body
    target_path = str(tmp_path / "target.ply")
    trimesh.Trimesh(v, f, process=False).export(target_path)
    np.save(target_path + ".regions.npy", region)
    scan_path = save_points_ply(tmp_path / "scan.ply", scan.points)
    heat = (tmp_path / "results" / "maps" / "heat.png").resolve()

    res = graph.call(client, scan_path=scan_path, target_path=target_path, heatmap_path="maps/heat.png")
    assert res.success, res.message
    assert res.trusted and res.fitness > 0.95
    angle, trans = pose_error(_matrix(res.scan_to_target), np.linalg.inv(scan.pose), v.mean(axis=0))
    assert angle < math.radians(0.1) and trans < 1e-4
    # Same surface, 0.1 mm range noise: p95 of |N(0, 0.1 mm)| = 0.196 mm.
    assert res.p95_m == pytest.approx(1.96e-4, rel=0.2)
    assert res.hausdorff_m == pytest.approx(max(res.scan_to_target_max_m, res.target_to_scan_max_m))
    # The unscanned underside of the closed target is what the target -> scan maximum sees.
    assert res.target_to_scan_max_m > 10 * res.scan_to_target_max_m
    names = [r.region for r in res.regions]
    assert names[0] == "all" and set(names[1:]) == set(REGION_NAMES)
    assert sum(r.point_count for r in res.regions[1:]) == res.regions[0].point_count == len(scan.points)
    assert res.heatmap_path == str(heat) and heat.stat().st_size > 1000
    assert res.time_s > 0

    deadline = time.monotonic() + 5.0
    while not clouds and time.monotonic() < deadline:
        time.sleep(0.02)
    assert clouds, "no cloud on /scan/error_cloud"
    cloud = clouds[-1]
    assert cloud.header.frame_id == "mannequin_base" and cloud.width == len(scan.points)
    assert [fl.name for fl in cloud.fields] == ["x", "y", "z", "rgb"]
    rec = np.frombuffer(bytes(cloud.data), dtype=np.float32).reshape(-1, 4)
    rgb = unpack_rgb(rec[:, 3])
    assert rgb[:, 2].mean() > rgb[:, 0].mean()  # small errors against 5 mm full scale: mostly blue


def test_evaluates_messages_and_caches_the_target(evaluator, body, scan):
    graph, node, client, _ = evaluator
    v, f, _ = body
    cloud = pointcloud2_from_points(scan.points)
    mesh = mesh_to_msg(v, f)
    first = graph.call(client, scan=cloud, target=mesh)
    assert first.success, first.message
    assert len(node._cache) == 1
    again = graph.call(client, scan=cloud, target=mesh)
    assert again.success and len(node._cache) == 1
    assert again.p95_m == pytest.approx(first.p95_m, rel=1e-9)  # seeded: same answer
    # No region labels file and no body landmarks on this shape: only "all", said in the message.
    assert [r.region for r in first.regions] == ["all"]
    assert "no region labels" in first.message


def test_skip_global_from_a_far_pose_is_not_trusted(evaluator, body, scan):
    graph, node, client, _ = evaluator
    v, f, _ = body
    res = graph.call(client, scan=pointcloud2_from_points(scan.points), target=mesh_to_msg(v, f), skip_global=True)
    assert res.success and not res.trusted
    assert "NOT trusted" in res.message


def _nan_cloud():
    p = np.random.default_rng(0).random((100, 3)) * 0.1
    p[3] = np.nan
    return pointcloud2_from_points(p)  # is_dense = True with a NaN inside


BAD_REQUESTS = [
    (lambda tmp, m: {"scan": PointCloud2(), "target": m}, "empty"),
    (lambda tmp, m: {"scan": pointcloud2_from_points(np.array([[0.1, 0.2, 0.3]])), "target": m}, "1 point"),
    (
        lambda tmp, m: {"scan": pointcloud2_from_points(np.outer(np.linspace(0, 0.2, 50), [1, 1, 0])), "target": m},
        "collinear",
    ),
    (lambda tmp, m: {"scan": _nan_cloud(), "target": m}, "NaN"),
    (
        lambda tmp, m: {"scan": pointcloud2_from_points(np.random.default_rng(1).random((50, 3)) * 400.0), "target": m},
        "millimetres",
    ),
    (lambda tmp, m: {"scan_path": str(tmp / "missing.ply"), "target": m}, "no such file"),
    (lambda tmp, m: {"scan": pointcloud2_from_points(np.random.default_rng(1).random((50, 3)) * 0.2)}, "no target"),
    (
        lambda tmp, m: {
            "scan": pointcloud2_from_points(np.random.default_rng(1).random((50, 3)) * 0.2),
            "target_path": str(tmp / "nope.stl"),
        },
        "no such file",
    ),
]


def test_bad_requests_answered_and_node_keeps_serving(evaluator, body, scan, tmp_path):
    graph, node, client, _ = evaluator
    v, f, _ = body
    mesh = mesh_to_msg(v, f)
    for make, word in BAD_REQUESTS:
        res = graph.call(client, **make(tmp_path, mesh))
        assert not res.success
        assert word in res.message, res.message
    ok = graph.call(client, scan=pointcloud2_from_points(scan.points), target=mesh)
    assert ok.success, ok.message


def test_uncreatable_heatmap_is_refused_and_node_keeps_serving(evaluator, body, scan, tmp_path):
    graph, node, client, _ = evaluator
    v, f, _ = body
    blocker = tmp_path / "results" / "file"
    blocker.parent.mkdir(parents=True, exist_ok=True)
    blocker.write_text("x")
    res = graph.call(
        client, scan=pointcloud2_from_points(scan.points), target=mesh_to_msg(v, f), heatmap_path="file/heat.png"
    )  # a regular file where a directory should be
    assert not res.success and res.heatmap_path == "" and "heatmap_path" in res.message
    assert blocker.read_text() == "x"
    res = graph.call(client, scan=pointcloud2_from_points(scan.points), target=mesh_to_msg(v, f), heatmap_path="ok.png")
    assert res.success and res.heatmap_path.endswith("ok.png"), res.message


def test_parameters_are_declared_validated_and_applied(evaluator):
    graph, node, client, _ = evaluator
    d = node.describe_parameter("trust_min_fitness")
    assert d.description
    assert node.get_parameter("icp_scales").value == [2.0, 1.0, 0.5]  # from config/scan_evaluator.yaml
    bad = node.set_parameters([Parameter("robust_kernel", value="cauchy2")])[0]
    assert not bad.successful and "robust_kernel" in bad.reason
    bad = node.set_parameters([Parameter("region_source", value="guess")])[0]
    assert not bad.successful
    node._cache["x"] = None
    ok = node.set_parameters([Parameter("voxel_divisions", value=40.0)])[0]
    assert ok.successful and node.config.voxel_divisions == 40.0 and not node._cache


def test_last_skin_marker_is_the_default_target(evaluator, body, scan):
    """Empty target_path and target: the last /deformation/skin TRIANGLE_LIST is the target."""
    from geometry_msgs.msg import Point
    from visualization_msgs.msg import Marker

    graph, node, client, _ = evaluator
    v, f, _ = body
    cloud = pointcloud2_from_points(scan.points)
    res = graph.call(client, scan=cloud)
    assert not res.success and "no target" in res.message
    marker = Marker(type=Marker.TRIANGLE_LIST, action=Marker.ADD)
    marker.header.frame_id = "mannequin_base"
    marker.points = [Point(x=float(a), y=float(b), z=float(c)) for a, b, c in v[f.ravel()]]
    pub = graph.node("skin_publisher").create_publisher(Marker, "/deformation/skin", 1)
    deadline = time.monotonic() + 5.0
    while node._skin is None and time.monotonic() < deadline:
        pub.publish(marker)
        time.sleep(0.05)
    assert node._skin is not None and len(node._skin[0]) == len(v)  # shared corners merged back
    res = graph.call(client, scan=cloud)
    assert res.success and res.trusted, res.message
    angle, trans = pose_error(_matrix(res.scan_to_target), np.linalg.inv(scan.pose), v.mean(axis=0))
    assert angle < math.radians(0.1) and trans < 1e-4
