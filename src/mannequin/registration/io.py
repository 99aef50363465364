"""Scan and target input/output, sanity checks, and numpy <-> PointCloud2 converters.

Everything here is ROS-free at import time: the converters import ``sensor_msgs`` only
when called, so the core can be used and tested without a ROS graph.

Units are metres. The checks reject what would otherwise give a silent wrong number:
empty or one-point clouds, NaN/inf, degenerate (collinear) geometry, and data whose
extent says it is in millimetres (a body is well below ``max_extent_m`` = 5 m).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

#: Bounding-box diagonal above which data are taken for millimetres, not metres [m].
MAX_EXTENT_M = 5.0

_MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf")
_POINT_SUFFIXES = (".ply", ".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts", ".obj", ".stl", ".off")


# --------------------------------------------------------------------------- checks
def check_points(
    points,
    name: str = "scan",
    *,
    min_points: int = 3,
    max_extent_m: float = MAX_EXTENT_M,
    allow_planar: bool = True,
) -> np.ndarray:
    """Validate a point cloud and return it as a C-contiguous ``(N, 3)`` float64 array.

    Raises ``ValueError`` naming ``name`` when the cloud is not (N, 3), has fewer than
    ``min_points`` points, contains NaN/inf, is degenerate (all points on one line, or on
    one plane when ``allow_planar`` is false: judged by the singular values ``s`` of the
    centred cloud, ``s_k / s_0 < 1e-9``), or spans more than ``max_extent_m`` (a hint that
    the data are in millimetres).
    """
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot be read as an array of numbers ({exc})") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name}: expected an (N, 3) array of points, got shape {p.shape}")
    n = len(p)
    if n == 0:
        raise ValueError(f"{name}: the point cloud is empty")
    if n < min_points:
        raise ValueError(f"{name}: {n} point(s), at least {min_points} are needed")
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        raise ValueError(f"{name}: {int(bad.sum())} of {n} points are NaN or infinite")
    lo, hi = p.min(axis=0), p.max(axis=0)
    extent = float(np.linalg.norm(hi - lo))
    if extent > max_extent_m:
        raise ValueError(
            f"{name}: bounding-box diagonal {extent:.4g} m exceeds {max_extent_m:g} m;"
            " the data look like millimetres (convert to metres)"
        )
    if extent == 0.0:
        raise ValueError(f"{name}: all {n} points coincide (degenerate cloud)")
    # SVD of a subsample is enough to judge rank and keeps this O(1) for huge clouds.
    sub = p[:: max(1, n // 20000)]
    s = np.linalg.svd(sub - sub.mean(axis=0), compute_uv=False)
    if s[1] < 1e-9 * s[0]:
        raise ValueError(f"{name}: all points lie on one line (collinear, degenerate cloud)")
    if not allow_planar and s[2] < 1e-9 * s[0]:
        raise ValueError(f"{name}: all points lie on one plane (degenerate for registration)")
    return np.ascontiguousarray(p)


def check_mesh(
    vertices,
    faces,
    name: str = "target",
    *,
    max_extent_m: float = MAX_EXTENT_M,
) -> tuple[np.ndarray, np.ndarray]:
    """Validate a triangle mesh; return ``(vertices (V, 3) float64, faces (F, 3) int64)``.

    Raises ``ValueError`` for bad vertices (see :func:`check_points`), faces that are not
    (F, 3) integers in ``[0, V)``, no faces, or zero total area.
    """
    v = check_points(vertices, f"{name} vertices", max_extent_m=max_extent_m)
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"{name}: expected (F, 3) triangle indices with F >= 1, got shape {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.equal(np.mod(f, 1), 0)):
            raise ValueError(f"{name}: face indices must be integers")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"{name}: face indices outside [0, {len(v)})")
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not area.sum() > 0.0:
        raise ValueError(f"{name}: all triangles have zero area (degenerate mesh)")
    return v, np.ascontiguousarray(f)


# --------------------------------------------------------------------------- files
def load_mesh(path: str | os.PathLike, *, check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh (PLY/OBJ/STL/OFF/glTF) with trimesh; returns ``(V, F)``.

    Vertex order is kept as in the file (per-vertex data such as region labels stay
    valid), except for STL, which stores three vertices per triangle: those are merged.
    Several bodies in one file are concatenated. Units are taken as metres and checked.
    """
    import trimesh

    path = os.fspath(path)
    _require_file(path, _MESH_SUFFIXES, "mesh")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
        if not isinstance(mesh, trimesh.Trimesh):
            raise ValueError(f"read as {type(mesh).__name__}, not a triangle mesh")
        if path.lower().endswith(".stl"):
            mesh.merge_vertices()
    except Exception as exc:  # trimesh raises many types for malformed files
        raise ValueError(f"{path}: cannot be read as a mesh ({exc})") from None
    v = np.asarray(getattr(mesh, "vertices", np.empty((0, 3))), dtype=np.float64)
    f = np.asarray(getattr(mesh, "faces", np.empty((0, 3))), dtype=np.int64)
    if len(f) == 0:
        raise ValueError(f"{path}: contains no triangles (a point cloud is not a target mesh)")
    return check_mesh(v, f, name=path) if check else (v, f)


def load_points(path: str | os.PathLike, *, check: bool = True) -> np.ndarray:
    """Read scan points from PLY/PCD/XYZ (open3d) or the vertices of an OBJ/STL/OFF mesh.

    Returns ``(N, 3)`` float64 [m]; checked with :func:`check_points` when ``check``.
    """
    path = os.fspath(path)
    _require_file(path, _POINT_SUFFIXES, "point cloud")
    suffix = os.path.splitext(path)[1].lower()
    if suffix in (".obj", ".stl", ".off"):
        points = load_mesh(path, check=False)[0]
    else:
        import open3d as o3d

        cloud = o3d.io.read_point_cloud(Path(path))
        points = np.asarray(cloud.points, dtype=np.float64)
        if len(points) == 0 and suffix == ".ply":
            # A PLY mesh whose vertices open3d did not read as a cloud: fall back to trimesh.
            try:
                points = load_mesh(path, check=False)[0]
            except ValueError:
                pass
    return check_points(points, name=path) if check else points


def save_points_ply(path: str | os.PathLike, points, colors=None) -> str:
    """Write points (and optional ``(N, 3)`` uint8 or [0, 1] colours) to a binary PLY."""
    import open3d as o3d

    path = os.fspath(path)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if colors is not None:
        c = np.asarray(colors)
        c = c / 255.0 if c.dtype == np.uint8 else c
        cloud.colors = o3d.utility.Vector3dVector(np.asarray(c, dtype=np.float64))
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if not o3d.io.write_point_cloud(Path(path), cloud, write_ascii=False):
        raise ValueError(f"{path}: could not be written")
    return path


def _require_file(path: str, suffixes: tuple[str, ...], what: str) -> None:
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such file")
    if os.path.splitext(path)[1].lower() not in suffixes:
        raise ValueError(f"{path}: unsupported {what} format (use one of {', '.join(suffixes)})")


# --------------------------------------------------------------------------- ROS messages
_PF_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def points_from_pointcloud2(msg) -> np.ndarray:
    """``(N, 3)`` float64 points [m] from a ``sensor_msgs/PointCloud2`` (x, y, z fields).

    Honours ``point_step``/``row_step``, endianness and any numeric field type. Points
    with NaN are the ROS convention for "no return" when ``is_dense`` is false and are
    dropped; in a cloud that claims ``is_dense`` they are an error.
    """
    fields = {f.name: f for f in msg.fields}
    missing = [k for k in "xyz" if k not in fields]
    if missing:
        raise ValueError(f"PointCloud2 has no field(s) {', '.join(missing)}")
    n = int(msg.width) * int(msg.height)
    if n == 0:
        return np.empty((0, 3))
    step = int(msg.point_step)
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if msg.height > 1 and msg.row_step != msg.width * step:
        rows = data[: msg.height * msg.row_step].reshape(msg.height, msg.row_step)
        data = rows[:, : msg.width * step].reshape(-1)
    if data.size < n * step:
        raise ValueError(f"PointCloud2 data has {data.size} bytes, {n * step} expected")
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for k in "xyz":
        f = fields[k]
        if f.datatype not in _PF_DTYPES:
            raise ValueError(f"PointCloud2 field {k} has unknown datatype {f.datatype}")
        names.append(k)
        formats.append(order + _PF_DTYPES[f.datatype])
        offsets.append(int(f.offset))
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    rec = np.frombuffer(data[: n * step].tobytes(), dtype=dtype, count=n)
    points = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        if msg.is_dense:
            raise ValueError(f"PointCloud2 is_dense but {int(bad.sum())} of {n} points are NaN/inf")
        points = points[~bad]
    return points


def pack_rgb(colors) -> np.ndarray:
    """Pack ``(N, 3)`` uint8 colours into float32 the way RViz reads a ``rgb`` field
    (the bits of the uint32 ``0x00RRGGBB`` reinterpreted as float32)."""
    c = np.asarray(colors, dtype=np.uint32)
    return ((c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]).astype(np.uint32).view(np.float32)


def unpack_rgb(rgb) -> np.ndarray:
    """Inverse of :func:`pack_rgb`: ``(N, 3)`` uint8 from the float32 ``rgb`` field."""
    u = np.asarray(rgb, dtype=np.float32).view(np.uint32)
    return np.stack([(u >> 16) & 255, (u >> 8) & 255, u & 255], axis=1).astype(np.uint8)


def pointcloud2_from_points(points, colors=None, *, frame_id: str = "mannequin_base", stamp=None):
    """``sensor_msgs/PointCloud2`` with float32 x, y, z (+ packed ``rgb`` if ``colors``).

    ``colors`` is ``(N, 3)`` uint8. Unorganised cloud: ``height = 1``, ``is_dense = True``.
    """
    from sensor_msgs.msg import PointCloud2, PointField

    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    names = ["x", "y", "z"] + (["rgb"] if colors is not None else [])
    rec = np.zeros(len(p), dtype=[(k, "<f4") for k in names])
    rec["x"], rec["y"], rec["z"] = p[:, 0], p[:, 1], p[:, 2]
    if colors is not None:
        c = np.asarray(colors)
        if c.shape != (len(p), 3):
            raise ValueError(f"colors must be ({len(p)}, 3) uint8, got shape {c.shape}")
        rec["rgb"] = pack_rgb(c)
    msg = PointCloud2()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.height, msg.width = 1, len(p)
    msg.fields = [PointField(name=k, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, k in enumerate(names)]
    msg.is_bigendian = False
    msg.point_step = 4 * len(names)
    msg.row_step = msg.point_step * len(p)
    msg.is_dense = True
    msg.data = rec.tobytes()
    return msg
