"""numpy <-> ROS message converters shared by the nodes and the client.

The message packages are imported when a converter is called, so this module (and any
module importing it) stays importable on a machine without ROS.
"""

from __future__ import annotations

import numpy as np


def mesh_from_msg(msg) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (V, 3) float64 [m], faces (F, 3) int64)`` of a ``shape_msgs/Mesh``."""
    v = np.array([[p.x, p.y, p.z] for p in msg.vertices], dtype=np.float64).reshape(-1, 3)
    f = np.array([t.vertex_indices for t in msg.triangles], dtype=np.int64).reshape(-1, 3)
    return v, f


def mesh_to_msg(vertices, faces):
    """``shape_msgs/Mesh`` of ``(V, 3)`` vertices [m] and ``(F, 3)`` vertex-index triangles."""
    from geometry_msgs.msg import Point
    from shape_msgs.msg import Mesh, MeshTriangle

    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if f.size and (f.min() < 0 or f.max() > np.iinfo(np.uint32).max):
        raise ValueError(f"face indices must be in 0..2**32-1, got {f.min()}..{f.max()}")
    msg = Mesh()
    msg.vertices = [Point(x=x, y=y, z=z) for x, y, z in v.tolist()]
    msg.triangles = [MeshTriangle(vertex_indices=t) for t in f.astype(np.uint32)]
    return msg
