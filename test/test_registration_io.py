"""Scan/target input: sanity checks, file round trips, ROS message round trips."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from mannequin.registration import io
from mannequin.registration.synthetic import shoulder_like_mesh


@pytest.fixture(scope="module")
def mesh():
    v, f, _ = shoulder_like_mesh(8)
    return v, f


@pytest.mark.parametrize(
    "points, match",
    [
        (np.empty((0, 3)), "empty"),
        (np.array([[0.1, 0.2, 0.3]]), "1 point"),
        (np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]]), "collinear"),
        (np.array([[0.0, 0, 0], [0.1, 0, 0], [0.0, np.nan, 0]]), "NaN"),
        (np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 0, np.inf]]), "NaN or infinite"),
        (np.array([[0.0, 0, 0], [320.0, 0, 0], [0, 200.0, 0]]), "millimetres"),
        (np.zeros((5, 3)), "coincide"),
        (np.zeros((5, 2)), r"\(N, 3\)"),
        ([["a", "b", "c"]], "cannot be read"),
    ],
)
def test_bad_clouds_are_refused_with_a_reason(points, match):
    with pytest.raises(ValueError, match=match):
        io.check_points(points, "scan")


def test_planar_cloud_is_accepted_unless_refused():
    rng = np.random.default_rng(0)
    plane = np.column_stack([rng.random((50, 2)), np.zeros(50)])
    assert io.check_points(plane).shape == (50, 3)
    with pytest.raises(ValueError, match="one plane"):
        io.check_points(plane, allow_planar=False)


def test_bad_meshes_are_refused(mesh):
    v, f = mesh
    with pytest.raises(ValueError, match="outside"):
        io.check_mesh(v, f + len(v))
    with pytest.raises(ValueError, match="F >= 1"):
        io.check_mesh(v, np.empty((0, 3), int))
    with pytest.raises(ValueError, match="integers"):
        io.check_mesh(v, f + 0.5)
    with pytest.raises(ValueError, match="zero area"):
        io.check_mesh(v, np.array([[0, 0, 1], [2, 2, 2]]))
    with pytest.raises(ValueError, match="millimetres"):
        io.check_mesh(v * 1000.0, f)


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".stl", ".off"])
def test_mesh_file_round_trip(tmp_path, mesh, suffix):
    v, f = mesh
    path = tmp_path / f"target{suffix}"
    trimesh.Trimesh(v, f, process=False).export(path)
    v2, f2 = io.load_mesh(path)
    # STL keeps three vertices per triangle; loading merges them back to the same set.
    assert len(v2) == len(v) and len(f2) == len(f)
    d, _ = cKDTree(v).query(v2)
    assert d.max() < 1e-6
    # Same surface: same total area.
    area = lambda vv, ff: trimesh.Trimesh(vv, ff, process=False).area  # noqa: E731
    assert area(v2, f2) == pytest.approx(area(v, f), rel=1e-6)


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz"])
def test_point_file_round_trip(tmp_path, suffix):
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.2, 0.2, (1000, 3))
    path = tmp_path / f"scan{suffix}"
    if suffix == ".xyz":
        np.savetxt(path, pts, fmt="%.9f")
    else:
        io.save_points_ply(path, pts) if suffix == ".ply" else _write_pcd(path, pts)
    loaded = io.load_points(path)
    assert loaded.shape == pts.shape
    assert np.abs(loaded - pts).max() < 1e-6


def _write_pcd(path, pts):
    import open3d as o3d

    o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)))


def test_mesh_file_gives_its_vertices_as_points(tmp_path, mesh):
    v, f = mesh
    path = tmp_path / "scan.obj"
    trimesh.Trimesh(v, f, process=False).export(path)
    assert io.load_points(path).shape == v.shape


def test_file_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        io.load_points(tmp_path / "missing.ply")
    bad = tmp_path / "scan.docx"
    bad.write_text("x")
    with pytest.raises(ValueError, match="unsupported"):
        io.load_points(bad)
    empty = tmp_path / "empty.ply"
    empty.write_text(
        "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    with pytest.raises(ValueError, match="empty"):
        io.load_points(empty)
    pcd = tmp_path / "cloud.ply"
    io.save_points_ply(pcd, np.random.default_rng(0).random((10, 3)))
    with pytest.raises(ValueError, match="no triangles"):
        io.load_mesh(pcd)


def test_rgb_packing_round_trip():
    c = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [12, 34, 56]], dtype=np.uint8)
    packed = io.pack_rgb(c)
    assert packed.dtype == np.float32
    assert packed[:1].view(np.uint32)[0] == 0x00FF0000
    assert np.array_equal(io.unpack_rgb(packed), c)


# ---------------------------------------------------------------- ROS messages
sensor_msgs = pytest.importorskip("sensor_msgs.msg")


def test_pointcloud2_round_trip_with_colours():
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.3, 0.3, (500, 3))
    colours = rng.integers(0, 256, (500, 3)).astype(np.uint8)
    msg = io.pointcloud2_from_points(pts, colours, frame_id="scanner")
    assert msg.header.frame_id == "scanner" and msg.width == 500 and msg.point_step == 16
    assert [f.name for f in msg.fields] == ["x", "y", "z", "rgb"]
    back = io.points_from_pointcloud2(msg)
    assert np.abs(back - pts).max() < 1e-7  # float32 at 0.3 m: ~3e-8 m
    rgb = np.frombuffer(bytes(msg.data), dtype=np.float32).reshape(-1, 4)[:, 3]
    assert np.array_equal(io.unpack_rgb(rgb), colours)


def _cloud_msg(points, dtype, offsets, point_step, is_dense=True, bigendian=False, height=1):
    from sensor_msgs.msg import PointCloud2, PointField

    code = {"f4": PointField.FLOAT32, "f8": PointField.FLOAT64}[dtype]
    order = ">" if bigendian else "<"
    n = len(points)
    buf = np.zeros(n * point_step, np.uint8)
    for k, off in enumerate(offsets):
        col = np.ascontiguousarray(points[:, k], dtype=order + dtype).view(np.uint8).reshape(n, -1)
        rows = buf.reshape(n, point_step)
        rows[:, off : off + col.shape[1]] = col
    msg = PointCloud2()
    msg.height, msg.width = height, n // height
    msg.fields = [PointField(name=a, offset=o, datatype=code, count=1) for a, o in zip("xyz", offsets)]
    msg.is_bigendian = bigendian
    msg.point_step = point_step
    msg.row_step = point_step * msg.width
    msg.is_dense = is_dense
    msg.data = buf.tobytes()
    return msg


def test_pointcloud2_other_layouts():
    """Padded float64 fields, big-endian, organised clouds (as drivers publish them)."""
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.3, 0.3, (120, 3))
    msg = _cloud_msg(pts, "f8", (0, 8, 16), 32)
    assert np.array_equal(io.points_from_pointcloud2(msg), pts)
    msg = _cloud_msg(pts, "f4", (4, 8, 12), 20, bigendian=True, height=4)
    assert np.abs(io.points_from_pointcloud2(msg) - pts).max() < 1e-7


def test_pointcloud2_nan_handling():
    pts = np.random.default_rng(4).uniform(-0.3, 0.3, (50, 3))
    pts[7] = np.nan
    sparse = _cloud_msg(pts, "f4", (0, 4, 8), 12, is_dense=False)
    assert len(io.points_from_pointcloud2(sparse)) == 49  # NaN = no return, dropped
    dense = _cloud_msg(pts, "f4", (0, 4, 8), 12, is_dense=True)
    with pytest.raises(ValueError, match="is_dense but 1 of 50"):
        io.points_from_pointcloud2(dense)


def test_pointcloud2_without_xyz_is_refused():
    from sensor_msgs.msg import PointCloud2, PointField

    msg = PointCloud2()
    msg.fields = [PointField(name="intensity", offset=0, datatype=PointField.FLOAT32, count=1)]
    with pytest.raises(ValueError, match="no field"):
        io.points_from_pointcloud2(msg)


def test_core_imports_without_ros():
    """The registration core and the scanner must not pull in ROS (message modules are
    imported lazily by the converters only)."""
    import subprocess
    import sys

    code = (
        "import sys, mannequin.registration, mannequin.registration.io, mannequin.simulation.scanner\n"
        "ros = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'sensor_msgs', 'shape_msgs', 'geometry_msgs')]\n"
        "assert not ros, ros\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
