"""Laplacian deformation (eq. 12-13): rotation handling, constraints, linear response."""

import numpy as np
import pytest

from mannequin.physics import laplacian as lp
from mannequin.physics import meshing


def _bar():
    nodes, tets = meshing.box_mesh((0.1, 0.01, 0.01), (20, 2, 2))
    ends = np.flatnonzero((nodes[:, 0] <= 0.0051) | (nodes[:, 0] >= 0.0949))
    d = lp.LaplacianDeformer(nodes, lp.edges_from_cells(tets), lp.point_constraints(len(nodes), ends))
    return nodes, tets, ends, d


def _rot_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_delta_is_vertex_minus_neighbour_mean():
    nodes, tets, _, d = _bar()
    e = lp.edges_from_cells(tets)
    i = 5
    nbr = np.r_[e[e[:, 0] == i, 1], e[e[:, 1] == i, 0]]
    assert np.allclose(d.delta[i], nodes[i] - nodes[nbr].mean(axis=0))


def test_plain_laplacian_fails_large_rotation_that_asap_passes():
    # Both handles undergo the same rigid 90 deg rotation: the exact answer is the rotated bar.
    nodes, _, ends, d = _bar()
    exact = nodes @ _rot_z(np.pi / 2).T + np.array([0.02, 0.01, 0.0])
    plain = d.deform(exact[ends], rotate=False)
    asap = d.deform(exact[ends], rotate=True, iterations=2)
    length = 0.1
    assert np.abs(plain - exact).max() > 0.1 * length  # visibly sheared: >10 mm on a 100 mm bar
    assert np.abs(asap - exact).max() < 1e-6 * length


def test_asap_reduces_edge_strain_when_bending_a_bar():
    nodes, tets, ends, d = _bar()
    e = lp.edges_from_cells(tets)
    t = nodes[ends].copy()
    far = t[:, 0] > 0.05
    t[far] = (t[far] - [0.1, 0, 0]) @ _rot_z(np.pi / 2).T + [0.08, 0.02, 0.0]
    rest_len = np.linalg.norm(np.diff(nodes[e], axis=1)[:, 0], axis=1)

    def median_strain(x):
        return np.median(np.abs(np.linalg.norm(np.diff(x[e], axis=1)[:, 0], axis=1) / rest_len - 1))

    assert median_strain(d.deform(t, rotate=True)) < 0.8 * median_strain(d.deform(t, rotate=False))


def test_translation_reproduced_and_constraints_met():
    nodes, _, ends, d = _bar()
    shift = np.array([0.003, -0.002, 0.02])
    for rotate in (False, True):
        x = d.deform(nodes[ends] + shift, rotate=rotate)
        assert np.abs(x - (nodes + shift)).max() < 1e-12


def test_linear_response_matches_plain_solve():
    nodes, _, ends, d = _bar()
    rng = np.random.default_rng(3)
    t_q = rng.standard_normal((ends.size, 3, 4)) * 1e-3
    a, b = d.linear_response(nodes[ends], t_q)
    q = rng.standard_normal(4)
    x = d.deform(nodes[ends] + t_q @ q, rotate=False)
    assert np.allclose(b + a @ q, x.ravel(), atol=1e-14)
    rows = np.array([3, 7])
    a2, b2 = d.linear_response(nodes[ends], t_q, rows=rows)
    assert np.allclose(b2 + a2 @ q, x[rows].ravel(), atol=1e-14)


def test_barycentric_constraint_holds_a_point_inside_a_triangle():
    nodes, tets = meshing.box_mesh((0.02, 0.02, 0.002), (4, 4, 1))
    n = len(nodes)
    c0 = lp.point_constraints(n, np.flatnonzero(np.isclose(nodes[:, 0], 0) | np.isclose(nodes[:, 0], 0.02)))
    tri = np.array([[30, 31, 36]])
    w = np.array([[0.2, 0.3, 0.5]])
    import scipy.sparse as sp

    c = sp.vstack([c0, lp.barycentric_constraints(n, tri, w)])
    d = lp.LaplacianDeformer(nodes, lp.edges_from_cells(tets), c, weight=1e3)
    t = np.vstack(
        [
            nodes[np.flatnonzero(np.isclose(nodes[:, 0], 0) | np.isclose(nodes[:, 0], 0.02))],
            (w @ nodes[tri[0]]) + [0, 0, 0.004],
        ]
    )
    x = d.deform(t)
    assert np.allclose(w @ x[tri[0]], t[-1], atol=1e-5)


def test_bad_inputs():
    nodes, tets, ends, d = _bar()
    with pytest.raises(ValueError, match="targets"):
        d.deform(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="sum to 1"):
        lp.barycentric_constraints(10, [[0, 1, 2]], [[0.5, 0.5, 0.5]])
    with pytest.raises(ValueError, match="isolated"):
        lp.uniform_laplacian(3, [[0, 1]])


def test_polar_rotation_matches_svd_including_fallbacks():
    # reference: R = U V^T with the sign of the last singular direction fixed (det R = +1)
    rng = np.random.default_rng(7)
    m = np.eye(3) + 0.4 * rng.standard_normal((200, 3, 3))
    m[0] = 0.0  # no information: identity
    m[1] = np.diag([1.0, 1.0, 1e-9])  # nearly singular: SVD fallback
    m[2] = np.diag([1.0, 1.0, -0.5])  # reflection: SVD fallback with sign fix
    u, _, vt = np.linalg.svd(m[1:])
    u[np.linalg.det(u @ vt) < 0, :, 2] *= -1.0
    r = lp.polar_rotation(m)
    assert np.allclose(r[0], np.eye(3))
    assert np.abs(r[1:] - u @ vt).max() < 1e-12
    assert np.allclose(np.linalg.det(r), 1.0)
    soa = lp.polar_rotation_soa(np.moveaxis(m, 0, 2))
    assert np.array_equal(np.moveaxis(soa, 2, 0), r)


def test_rotation_fit_recovers_a_rigid_rotation_on_a_surface():
    # Kabsch is exact for a rigid motion; the normal term must agree with the edges
    nodes, tets = meshing.box_mesh((0.02, 0.02, 0.002), (4, 4, 1))
    top = np.flatnonzero(np.isclose(nodes[:, 2], 0.002))
    grid = nodes[top]
    key = {(round(p[0] * 1e4), round(p[1] * 1e4)): i for i, p in enumerate(grid)}
    faces = []
    for i in range(4):
        for j in range(4):
            a, b = key[(i * 50, j * 50)], key[((i + 1) * 50, j * 50)]
            c, d = key[((i + 1) * 50, (j + 1) * 50)], key[(i * 50, (j + 1) * 50)]
            faces += [[a, b, c], [a, c, d]]
    faces = np.array(faces)
    rot = _rot_z(0.7) @ np.array([[1, 0, 0], [0, np.cos(0.4), -np.sin(0.4)], [0, np.sin(0.4), np.cos(0.4)]])
    fit = lp.RotationFit(grid, lp.edges_from_cells(faces), faces)
    r = fit(grid @ rot.T + [0.01, 0.0, 0.03])
    assert np.abs(r - rot).max() < 1e-12


def test_unconstrained_component_is_refused():
    nodes, tets = meshing.box_mesh((0.01, 0.01, 0.01), (1, 1, 1))
    two = np.vstack([nodes, nodes + [0.05, 0, 0]])
    e = lp.edges_from_cells(np.vstack([tets, tets + len(nodes)]))
    with pytest.raises(ValueError, match="1 of 2 connected components have no constrained vertex"):
        lp.LaplacianDeformer(two, e, lp.point_constraints(len(two), [0]))


def test_plain_first_iterate_gives_the_same_deformation():
    # each end translates rigidly (identity seed): the plain solution from linear_response
    # replaces the first solve and must not change the answer
    nodes, _, ends, d = _bar()
    t_q = np.zeros((ends.size, 3, 2))
    far = nodes[ends, 0] > 0.05
    t_q[far, 2, 0] = 1.0  # joint 0 lifts the far end
    t_q[~far, 1, 1] = 1.0  # joint 1 shifts the near end sideways
    a, b = d.linear_response(nodes[ends], t_q)
    q = np.array([0.03, -0.01])
    t = nodes[ends] + t_q @ q
    ref = d.deform(t, rotate=True, iterations=2)
    fast = d.deform(t, rotate=True, iterations=2, plain_m=(b + a @ q).reshape(-1, 3))
    assert np.abs(fast - ref).max() < 1e-14
    assert np.abs(d.deform(t, rotate=False) - (b + a @ q).reshape(-1, 3)).max() < 1e-14
