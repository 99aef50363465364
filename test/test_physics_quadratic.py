"""Quadratic (10-node) tetrahedra: shape functions, exactness, bending without shear locking, scenes
(forces and Hessian against finite differences: test_physics_fem.py, both element orders)."""

import numpy as np
import pytest

from mannequin.physics import materials as mat
from mannequin.physics import meshing, newton
from mannequin.physics import neohookean as nh
from mannequin.physics.quadratic import edge_midpoints, quadratic_scene
from mannequin.physics.scene import square_scene

MU = mat.SKIN_MU_PA


def _cube10(div=1, size=0.01, ratio=20.0):
    nodes, tets = meshing.box_mesh((size, size, size), (div, div, div))
    tets = nh.orient_tets(nodes, tets)
    nodes10, tets10, _ = edge_midpoints(nodes, tets)
    return nh.make_model(nodes10, tets10, MU, ratio * MU)


def test_shape_functions_partition_unity_and_reproduce_linear_fields():
    m = _cube10()
    g = m.grad  # (T 4, 10, 3)
    assert np.abs(g.sum(axis=1)).max() < 1e-9 * np.abs(g).max()  # sum_k grad N_k = 0
    a = np.array([[0.3, -0.2, 0.1], [0.05, 0.4, -0.3], [0.2, 0.1, 0.6]])
    f = np.einsum("tkd,tke->tde", (m.rest_m @ a.T)[np.repeat(m.tets, 4, axis=0)], g)
    assert np.allclose(f, a, atol=1e-12)  # the gradient of an affine field, at every quadrature point
    assert np.isclose(m.element_volume_m3.sum(), 1e-6, rtol=1e-12)


def test_definiteness_correction_makes_every_quadrature_block_definite():
    m = _cube10()
    x = m.rest_m.copy()
    x[:, 2] *= 0.7  # compression: negative twist modes
    x[:, 0] *= 1.2
    elements, blocks = nh.definiteness_correction(m, x)
    assert elements.size and elements.max() < m.tets.shape[0]
    k = nh.hessian(m, x).toarray()
    assert np.linalg.eigvalsh(k).min() < -1e-6 * np.abs(k).max()  # indefinite before the correction
    assert np.linalg.eigvalsh(k + _assemble(m, elements, blocks)).min() > -1e-9 * np.abs(k).max()


def _assemble(m, elements, blocks):
    n = m.n_dof
    out = np.zeros((n, n))
    dof = (3 * m.tets[elements][:, :, None] + np.arange(3)).reshape(len(elements), -1)
    for d, b in zip(dof, blocks):
        out[np.ix_(d, d)] += b
    return out


def test_patch_test_affine_state_is_reproduced_exactly():
    nodes, tets = meshing.box_mesh((0.02, 0.02, 0.01), (2, 2, 2))
    tets = nh.orient_tets(nodes, tets)
    nodes10, tets10, _ = edge_midpoints(nodes, tets)
    m = nh.make_model(nodes10, tets10, MU, 20 * MU)
    a = np.eye(3) + np.array([[0.10, 0.03, 0.0], [-0.02, -0.05, 0.04], [0.0, 0.02, 0.08]])
    on_box = np.any(np.isclose(nodes10, 0.0) | np.isclose(nodes10, [0.02, 0.02, 0.01]), axis=1)
    exact = nodes10 @ a.T + [1e-3, 0, -2e-3]
    res = newton.solve_static(m, nodes10, np.flatnonzero(on_box), exact[on_box], tol=1e-12, max_iter=30)
    assert res.converged and (~on_box).sum() > 0
    assert np.abs(res.x - exact).max() < 1e-10


def test_rigid_motion_gives_zero_force():
    m = _cube10()
    c, s = np.cos(0.7), np.sin(0.7)
    r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    x = m.rest_m @ r.T + [0.01, -0.02, 0.005]
    assert np.abs(nh.forces(m, x)).max() < 1e-12 * MU * 1e-4
    assert abs(nh.energy(m, x)) < 1e-12 * MU * 1e-6


def _cantilever_tip_deflection(quadratic, length=0.06, width=0.01, thick=1.5e-3, cells=6, load_n=1.5e-5):
    """Clamped at x = 0, a transverse load at the free end, one element through the thickness."""
    nodes, tets = meshing.box_mesh((length, width, thick), (cells, 1, 1))
    tets = nh.orient_tets(nodes, tets)
    if quadratic:
        nodes, tets, _ = edge_midpoints(nodes, tets)
    lam_over_mu = 0.75  # nu = 0.214: compressible, no volumetric locking; only the bending is tested
    m = nh.make_model(nodes, tets, MU, lam_over_mu * MU)
    tip = np.flatnonzero(np.isclose(nodes[:, 0], length))
    f = np.zeros_like(nodes)
    f[tip, 2] = load_n / tip.size
    clamp = np.flatnonzero(np.isclose(nodes[:, 0], 0.0))
    res = newton.solve_static(m, nodes, clamp, nodes[clamp], external_force_n=f, tol=1e-10, max_iter=50)
    assert res.converged, res.reason
    e = MU * (3 * lam_over_mu + 2) / (lam_over_mu + 1)
    beam = load_n * length**3 / (3 * e * width * thick**3 / 12)  # Euler-Bernoulli
    return float(np.mean(res.x[tip, 2] - nodes[tip, 2])), beam


def test_quadratic_tets_bend_where_linear_ones_lock():
    """A 60 x 10 x 1.5 mm cantilever with 10 mm elements (the patches' aspect): linear tets
    deflect a few per cent of the beam value (shear locking), quadratic ones match it
    (small load: 1% of the length; shear deformation and the plate effect are below 5%)."""
    lin, beam = _cantilever_tip_deflection(False)
    quad, _ = _cantilever_tip_deflection(True)
    assert lin < 0.2 * beam
    assert abs(quad / beam - 1.0) < 0.08


def test_quadratic_scene_keeps_the_geometry_and_node_sets():
    lin = square_scene(10e-3)
    sc = quadratic_scene(lin)
    n = lin.nodes_m.shape[0]
    assert sc.tets.shape == (lin.tets.shape[0], 10)
    assert np.allclose(sc.nodes_m[:n], lin.nodes_m)
    m1 = nh.make_model(lin.nodes_m, lin.tets, 1.0, 1.0)
    m2 = nh.make_model(sc.nodes_m, sc.tets, 1.0, 1.0)
    assert np.isclose(m2.element_volume_m3.sum(), m1.volume_m3.sum(), rtol=1e-12)
    assert sc.surface_faces.shape[0] == 4 * lin.surface_faces.shape[0]
    for old, new in zip(lin.rod_nodes, sc.rod_nodes):
        assert set(old) <= set(new) and len(new) > len(old)
        assert np.all(np.isin(new[new >= n], n + np.arange(sc.nodes_m.shape[0] - n)))
    assert set(lin.fixed_nodes) <= set(sc.fixed_nodes)
    assert np.all(np.isin(sc.surface_patch, np.r_[-1, np.unique(lin.surface_patch)]))
    with pytest.raises(ValueError, match="linear"):
        quadratic_scene(sc)


def test_bad_quadratic_meshes_are_refused():
    m = _cube10()
    flipped = m.tets.copy()
    flipped[0, [0, 1]] = flipped[0, [1, 0]]  # corners negatively oriented (midpoints then mislabelled too)
    with pytest.raises(ValueError, match="1 degenerate or inverted"):
        nh.make_model(m.rest_m, flipped, MU, MU)
    lin = square_scene(10e-3)
    lin.surface_faces = lin.surface_faces.copy()
    lin.surface_faces[0] = [lin.surface_faces[0, 0], lin.surface_faces[0, 1], lin.surface_faces[5, 2]]
    with pytest.raises(ValueError, match="surface edge is not an edge of the tets"):
        quadratic_scene(lin)


def test_predictor_element_order_knob():
    """The square is mirror-symmetric in x and y, its Kuhn-split mesh is not: the predicted skin's
    asymmetry is discretisation error, 1.3 mm of a 10 mm push with linear tets on 10 mm cells and
    8x less with quadratic ones on the same cells."""
    from scipy.spatial import cKDTree

    from mannequin.physics.predictor import Predictor

    asymmetry = {}
    for order in (1, 2):
        p = Predictor.from_params(
            {
                "scene": "square_tet",
                "resolution_m": 0.01,
                "reference_resolution_m": 0.01,
                "element_order": order,
                "coupled_method": "monolithic",
            }
        )
        assert p.scene.tets.shape[1] == (4 if order == 1 else 10)
        r = p.predict(np.array([0.010, 0.0, 0.0]), None, fidelity="coupled")
        assert r.converged, r.reason
        assert abs(r.max_displacement_m - 0.010) < 5e-4
        v = r.skin_vertices
        asymmetry[order] = max(cKDTree(v).query(v * m)[0].max() for m in ([-1, 1, 1], [1, -1, 1]))
    assert p.reference_solver.scene.tets.shape[1] == 4  # reference_element_order defaults to 1
    assert asymmetry[2] < 0.25 * asymmetry[1]
    with pytest.raises(ValueError, match="element order must be 1 or 2"):
        Predictor.from_params({"scene": "square_tet", "resolution_m": 0.01, "element_order": 3})
