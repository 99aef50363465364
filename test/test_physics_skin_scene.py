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
    act = [
        SimpleNamespace(
            name=f"patch_0{i + 1}",
            patch=i,
            platform=("platform_left", "platform_right")[i],
            rod_end_m=np.array([0.05 + 0.1 * i, 0.05, -0.004]),
            direction=np.array([0.0, 0, 1.0]),
        )
        for i in range(2)
    ]
    bars = [
        SimpleNamespace(
            name=f"patch_0{i + 1}_a",
            patch=f"patch_0{i + 1}",
            direction=np.array([1.0, 0, 0]),
            length_m=0.06,
            width_m=0.02,
        )
        for i in range(2)
    ]
    steppers = [
        SimpleNamespace(name="platform_left", axis=np.array([-1.0, 0, 0])),
        SimpleNamespace(name="platform_right", axis=np.array([1.0, 0, 0])),
    ]
    return SimpleNamespace(
        skin_thickness_m=1.5e-3,
        actuators=act,
        bars=bars,
        steppers=steppers,
        joint_names=("patch_01", "patch_02", "platform_left", "platform_right"),
        rest_positions=np.array([0.005, 0.005, 0.0, 0.0]),
        lower_limits=np.array([0.0, 0.0, 0.0, 0.0]),
        upper_limits=np.array([0.02, 0.02, 0.05, 0.05]),
    )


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
    p = Predictor.from_skin(_sheet(), _robot(), {"model": "tet"})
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


@pytest.mark.parametrize("knob", ["skin_layers", "patch_layers", "bar_layers"])
@pytest.mark.parametrize("bad", [0, -1, 1.5])
def test_layer_counts_must_be_positive_integers(knob, bad):
    with pytest.raises(ValueError, match=f"{knob} must be an integer >= 1"):
        scene_from_skin(_sheet(), _robot(), **{knob: bad})


def test_predictor_passes_its_layer_count_on_unrounded():
    with pytest.raises(ValueError, match="skin_layers must be an integer >= 1"):
        Predictor.from_skin(_sheet(), _robot(), {"model": "tet", "skin_layers": 1.5})


def test_predictor_takes_its_skin_layers_and_the_reference_its_own():
    p = Predictor.from_skin(
        _sheet(), _robot(), {"model": "tet", "skin_layers": 1, "reference_skin_layers": 2}, reference_skin=_sheet()
    )
    n_faces = len(_sheet().faces)
    assert np.sum(p.scene.body == SKIN) == 3 * n_faces
    assert np.sum(p.reference_solver.scene.body == SKIN) == 6 * n_faces


@pytest.mark.parametrize("layers", [1, 2])
def test_equal_pushes_translate_the_free_sheet_rigidly_at_any_layer_count(layers):
    """Both patches pushed 7 mm along +z and the border free: the rigid translation is the
    unique strain-free equilibrium, so the converged skin is the rest sheet moved 7 mm."""
    p = Predictor.from_skin(_sheet(), _robot(), {"model": "tet", "skin_layers": layers})
    q = p.joint_rest + np.array([0.007, 0.007, 0.0, 0.0])
    for fidelity in ("coupled", "reference"):
        res = p.predict(q, None, fidelity=fidelity)
        assert res.converged, res.reason
        assert np.allclose(res.skin_vertices, _sheet().vertices + [0, 0, 0.007], atol=1e-9)


def test_equal_pushes_translate_the_free_sheet_rigidly_on_the_shell():
    """The same on the shell model (the predictor's default): the rest sheet moved 7 mm, and a
    jammed bar changes nothing where nothing bends."""
    p = Predictor.from_skin(_sheet(), _robot())
    assert p.shell
    q = p.joint_rest + np.array([0.007, 0.007, 0.0, 0.0])
    for fidelity, pressures in (("coupled", None), ("reference", {p.bar_names[0]: -40e3})):
        res = p.predict(q, pressures, fidelity=fidelity)
        assert res.converged, res.reason
        assert np.allclose(res.skin_vertices, _sheet().vertices + [0, 0, 0.007], atol=1e-9)


def test_rectangle_cover_is_the_area_fraction():
    from mannequin.physics.skin_scene import rectangle_cover

    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    x, y = np.array([1.0, 0, 0]), np.array([0.0, 1, 0])
    assert rectangle_cover(tri, [0, 0, 0], x, y, 10.0, 10.0)[0] == 1.0
    assert rectangle_cover(tri, [5, 5, 0], x, y, 1.0, 1.0)[0] == 0.0
    # |x| <= 0.5 keeps all but the corner triangle x > 0.5 (area 1/8 of 1/2): 3/4, exact at k = 8,
    # whose sub-triangle edges include the line x = 0.5
    assert rectangle_cover(tri, [0, 0, 0], x, y, 1.0, 10.0)[0] == 0.75


@pytest.mark.parametrize("grid", [(20, 10), (27, 13), (40, 20)])
def test_bar_cells_carry_the_bar_area_at_any_resolution(grid):
    """The cover-weighted footprint of each 60 x 20 mm bar is its area: to the sampling error
    (faces the rectangle's border crosses, 1/8 of a face each) on 10 and 7.4 mm cells, and to
    0.5% on 5 mm cells; a face-centroid rule is off by whole rows of cells."""
    s = scene_from_skin(_sheet(*grid), _robot())
    x, t = s.nodes_m, s.tets
    volume = np.abs(np.linalg.det(np.transpose(x[t[:, :3]] - x[t[:, 3:4]], (0, 2, 1)))) / 6.0
    for b in range(2):
        bar = (s.body == BAR) & (s.bar_of_tet == b)
        area = float(np.sum(volume[bar] * s.bar_cover[bar])) / 2.0e-3  # bars are 2 mm thick
        assert abs(area / (0.06 * 0.02) - 1.0) <= (0.03 if grid[0] < 40 else 0.005)


def test_bar_modulus_scales_with_its_cover(scene):
    from mannequin.physics import materials as mat
    from mannequin.physics.coupled import tet_materials

    mu, lam = tet_materials(scene, np.array([-40e3, 0.0]))  # bar 0 jammed, bar 1 vented
    for b, e_pa in ((0, mat.BAR_E_JAMMED_PA), (1, mat.BAR_E_UNJAMMED_PA)):
        cells = (scene.body == BAR) & (scene.bar_of_tet == b) & (scene.bar_of_tet2 < 0)
        mu_expected, lam_expected = mat.lame_from_youngs(e_pa * scene.bar_cover[cells])
        assert np.allclose(mu[cells], mu_expected, rtol=1e-12) and np.allclose(lam[cells], lam_expected, rtol=1e-12)
    assert np.any(scene.bar_cover[scene.body == BAR] < 1)  # the sheet's bars do cut cells


def test_rectangle_cover_ignores_the_far_side_of_a_wrapped_surface():
    """A tube of radius 20 mm around the x axis: the 60 x 20 mm rectangle on its top (normal +z)
    projects the bottom faces into itself too; only the top counts."""
    from mannequin.physics.skin_scene import rectangle_cover

    angles = np.linspace(0, 2 * np.pi, 25)[:-1]
    xs = np.linspace(-0.05, 0.05, 11)
    ring = np.c_[np.zeros_like(angles), 0.02 * np.sin(angles), 0.02 * np.cos(angles)]  # angle 0 on top
    grid = np.array([[x, y, z] for x in xs for _, y, z in ring]).reshape(len(xs), len(angles), 3)
    tris = []
    for i in range(len(xs) - 1):
        for j in range(len(angles)):
            a, b = grid[i, j], grid[i, (j + 1) % len(angles)]
            c, d = grid[i + 1, (j + 1) % len(angles)], grid[i + 1, j]
            tris += [[a, b, c], [a, c, d]]
    tris = np.array(tris)
    cover = rectangle_cover(tris, [0, 0, 0.02], [1.0, 0, 0], [0, 1.0, 0], 0.06, 0.02)
    c = tris.mean(axis=1)
    assert cover[c[:, 2] < 0].max() == 0.0  # the bottom half would project into |y| <= 10 mm as well
    top = (c[:, 2] > 0) & (np.abs(c[:, 0]) < 0.025) & (np.abs(c[:, 1]) < 0.005)
    assert top.sum() >= 8 and cover[top].min() == 1.0  # the top strip under the rectangle is covered


def test_a_shell_prediction_reports_its_newton_iterations_and_stops_when_asked():
    from mannequin.physics.shell.solver import SolveCancelled

    p = Predictor.from_skin(_sheet(), _robot())
    one_side = p.joint_rest + np.array([0.008, 0.0, 0.0, 0.0])
    seen = []
    full = p.predict(one_side, None, fidelity="coupled", on_iteration=seen.append)
    assert full.converged and len(seen) >= 3 and seen == list(range(1, len(seen) + 1))
    count = []
    other_side = p.joint_rest + np.array([0.0, 0.008, 0.0, 0.0])
    with pytest.raises(SolveCancelled, match="cancelled after 2 Newton iterations"):
        p.predict(other_side, None, fidelity="coupled", should_stop=lambda: len(count) >= 2, on_iteration=count.append)
    assert count == [1, 2]
    # the hooks end with their call: the next prediction runs to its end
    again = p.predict(other_side, None, fidelity="coupled")
    assert again.converged, again.reason
