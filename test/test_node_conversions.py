"""numpy <-> ROS message converters (mannequin.nodes.conversions)."""

import numpy as np
import pytest

from mannequin.nodes.conversions import mesh_from_msg, mesh_to_msg
from mannequin.registration.synthetic import shoulder_like_mesh

pytest.importorskip("shape_msgs.msg")


def test_mesh_msg_round_trip():
    v, f, _ = shoulder_like_mesh(8)
    msg = mesh_to_msg(v, f)
    assert len(msg.vertices) == len(v) and len(msg.triangles) == len(f)
    v2, f2 = mesh_from_msg(msg)
    assert v2.dtype == np.float64 and f2.dtype == np.int64
    assert np.array_equal(v2, v) and np.array_equal(f2, f)


def test_empty_mesh_round_trip():
    v, f = mesh_from_msg(mesh_to_msg(np.zeros((0, 3)), np.zeros((0, 3), dtype=int)))
    assert v.shape == (0, 3) and f.shape == (0, 3)


def test_negative_face_index_is_refused():
    with pytest.raises(ValueError, match="face indices"):
        mesh_to_msg(np.zeros((3, 3)), [[0, 1, -1]])
