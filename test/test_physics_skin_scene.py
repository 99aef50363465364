"""scene_from_skin on a small synthetic skin + robot description (same fields as geometry.skin.Skin
and geometry.robot.RobotDescription), independent of the design data."""

from types import SimpleNamespace

import numpy as np
import pytest

from mannequin.physics.predictor import Predictor
from mannequin.physics.scene import BAR, PATCH, SKIN
from mannequin.physics.skin_scene import scene_from_skin


def _sheet(nx=20, ny=10, size=(0.2, 0.1)):
    xs, ys = np.linspace(0, size[0], nx + 1), np.linspace(0, size[1], ny + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    v = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    idx = np.arange(v.shape[0]).reshape(nx + 1, ny + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.r_[np.c_[a, b, c], np.c_[a, c, d]]  # counter-clockwise seen from +z: outward normal +z
    patch = np.where(v[:, 0] < 0.095, 0, np.where(v[:, 0] > 0.105, 1, -1))
    pf = patch[f]  # the column of faces at x = 0.095..0.105 m is the gap strip
    face_patch = np.where((pf == pf[:, :1]).all(axis=1), pf[:, 0], -1)
    return SimpleNamespace(vertices=v, faces=f, patch=patch, face_patch=face_patch, resolution="test")


def _robot():
    act = [SimpleNamespace(name=f"patch_0{i + 1}", patch=i, platform=("platform_left", "platform_right")[i],
                           rod_end_m=np.array([0.05 + 0.1 * i, 0.05, -0.004]), direction=np.array([0.0, 0, 1.0]))
           for i in range(2)]
    bars = [SimpleNamespace(name=f"patch_0{i + 1}_a", patch=f"patch_0{i + 1}", direction=np.array([1.0, 0, 0]),
                            length_m=0.06, width_m=0.02) for i in range(2)]
    steppers = [SimpleNamespace(name="platform_left", axis=np.array([-1.0, 0, 0])),
                SimpleNamespace(name="platform_right", axis=np.array([1.0, 0, 0]))]
    return SimpleNamespace(skin_thickness_m=1.5e-3, actuators=act, bars=bars, steppers=steppers,
                           joint_names=("patch_01", "patch_02", "platform_left", "platform_right"),
                           rest_positions=np.array([0.005, 0.005, 0.0, 0.0]),
                           lower_limits=np.array([0.0, 0.0, 0.0, 0.0]),
                           upper_limits=np.array([0.02, 0.02, 0.05, 0.05]))


@pytest.fixture(scope="module")
def scene():
    return scene_from_skin(_sheet(), _robot())


def test_layers_patches_bars_rods(scene):
    s = scene
    assert set(np.unique(s.body)) == {SKIN, PATCH, BAR}
    # surface nodes are the skin's vertices, in order, at rest
    assert np.allclose(s.nodes_m[s.surface_nodes], _sheet().vertices)
    # every tet positive, patches under their own half, bars inside their 60 x 20 mm rectangle
    from mannequin.physics import neohookean as nh
    m = nh.make_model(s.nodes_m, s.tets, 1.0, 1.0)
    assert np.all(m.volume_m3 > 0)
    for i in range(2):
        c = s.nodes_m[s.tets[(s.body == BAR) & (s.patch_of_tet == i)]].mean(axis=1)
        # face centroids inside the rectangle: tet centroids within one 10 mm cell of it
        assert np.all(np.abs(c[:, 0] - (0.05 + 0.1 * i)) <= 0.04) and np.all(np.abs(c[:, 1] - 0.05) <= 0.02)
        rod = s.nodes_m[s.rod_nodes[i]]
        assert np.all(rod[:, 2] < -3.0e-3)  # innermost (bar) level, 3.0 + 2 mm deep
        # within the rod radius of the patch face nearest the rod end (<= 1 cell from it)
        assert np.all(np.linalg.norm(rod[:, :2] - [0.05 + 0.1 * i, 0.05], axis=1) <= 0.012 + 0.01)
    assert s.fixed_nodes.size == 0  # border free by default
    assert np.array_equal(s.platform, [0, 1])
    assert np.array_equal(np.unique(s.surface_patch), [-1, 0, 1])


def test_predictor_from_skin_rest_and_push():
    p = Predictor.from_skin(_sheet(), _robot())
    rest = p.predict(p.joint_rest, None, fidelity="laplacian")
    assert rest.max_displacement_m < 1e-9  # at the rest joint positions the skin is at rest
    q = p.joint_rest + np.array([0.0, 0.010, 0.0, 0.0])  # patch_02 out by 10 mm
    lap = p.predict(q, None, fidelity="laplacian")
    v = _sheet().vertices
    over2 = v[:, 0] > 0.12
    assert np.allclose(lap.skin_vertices[over2] - v[over2], [0, 0, 0.010], atol=1e-4)
    with pytest.raises(ValueError, match="platform position outside"):
        p.predict(np.array([0.005, 0.005, 0.06, 0.0]))
    a, b = p.linear_response()
    assert np.allclose(b + a @ p.joint_rest, v.ravel(), atol=1e-12)
    res = p.predict(q, {"patch_02_a": -40e3}, fidelity="reference")
    assert res.converged, res.reason
    assert abs(res.max_displacement_m - 0.010) < 1.5e-3


@pytest.mark.parametrize("layers", [1, 2, 3])
def test_skin_layers_split_the_skin_thickness(layers):
    s = scene_from_skin(_sheet(), _robot(), skin_layers=layers)
    n_faces = len(_sheet().faces)
    assert np.sum(s.body == SKIN) == 3 * n_faces * layers  # three tets per prism, one prism per face and layer
    # the skin's innermost nodes are at its thickness whatever the layer count (the sheet is flat, normal +z)
    skin_z = s.nodes_m[np.unique(s.tets[s.body == SKIN]), 2]
    assert np.isclose(skin_z.min(), -1.5e-3, atol=1e-15) and np.isclose(skin_z.max(), 0.0, atol=1e-15)
    assert np.unique(np.round(skin_z, 12)).size == layers + 1
    from mannequin.physics import neohookean as nh
    assert np.all(nh.make_model(s.nodes_m, s.tets, 1.0, 1.0).volume_m3 > 0)


@pytest.mark.parametrize("bad", [0, -1, 1.5])
def test_skin_layers_must_be_a_positive_integer(bad):
    with pytest.raises(ValueError, match="skin_layers must be an integer >= 1"):
        scene_from_skin(_sheet(), _robot(), skin_layers=bad)


def test_predictor_takes_its_skin_layers_and_the_reference_its_own():
    p = Predictor.from_skin(_sheet(), _robot(), {"skin_layers": 1, "reference_skin_layers": 2},
                            reference_skin=_sheet())
    n_faces = len(_sheet().faces)
    assert np.sum(p.scene.body == SKIN) == 3 * n_faces
    assert np.sum(p.reference_solver.scene.body == SKIN) == 6 * n_faces


@pytest.mark.parametrize("layers", [1, 2])
def test_equal_pushes_translate_the_free_sheet_rigidly_at_any_layer_count(layers):
    """Both patches pushed 7 mm along +z and the border free: the rigid translation is the
    unique strain-free equilibrium, so the converged skin is the rest sheet moved 7 mm."""
    p = Predictor.from_skin(_sheet(), _robot(), {"skin_layers": layers})
    q = p.joint_rest + np.array([0.007, 0.007, 0.0, 0.0])
    for fidelity in ("coupled", "reference"):
        res = p.predict(q, None, fidelity=fidelity)
        assert res.converged, res.reason
        assert np.allclose(res.skin_vertices, _sheet().vertices + [0, 0, 0.007], atol=1e-9)
