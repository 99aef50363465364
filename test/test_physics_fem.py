"""Neo-Hookean elements and the Newton solver: derivatives, analytic cases, failure modes."""

import numpy as np
import pytest

from mannequin.physics import materials as mat
from mannequin.physics import meshing, newton
from mannequin.physics import neohookean as nh

MU = mat.SKIN_MU_PA


def _cube(div=2, size=0.01, ratio=20.0, order=1):
    nodes, tets = meshing.box_mesh((size, size, size), (div, div, div))
    if order == 2:  # 10-node tets on the same cells
        from mannequin.physics.quadratic import edge_midpoints

        nodes, tets, _ = edge_midpoints(nodes, nh.orient_tets(nodes, tets))
    return nh.make_model(nodes, tets, MU, ratio * MU)


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


@pytest.mark.parametrize("order", [1, 2])
def test_forces_are_minus_energy_gradient(order):
    m = _cube(order=order)
    rng = np.random.default_rng(0)
    x = m.rest_m + 4e-4 / order**2 * rng.standard_normal(m.rest_m.shape)  # midpoint nodes: half the spacing
    f = nh.forces(m, x)
    eps = 1e-8
    g = np.zeros_like(x)
    for i in range(x.shape[0]):
        for a in range(3):
            xp, xm = x.copy(), x.copy()
            xp[i, a] += eps
            xm[i, a] -= eps
            g[i, a] = (nh.energy(m, xp) - nh.energy(m, xm)) / (2 * eps)
    assert np.abs(g + f).max() < 1e-5 * np.abs(f).max()


@pytest.mark.parametrize("order", [1, 2])
def test_hessian_matches_finite_difference_of_forces(order):
    m = _cube(order=order)
    rng = np.random.default_rng(1)
    x = m.rest_m + 4e-4 / order**2 * rng.standard_normal(m.rest_m.shape)  # midpoint nodes: half the spacing
    h = nh.hessian(m, x).toarray()
    eps = 1e-8
    hn = np.zeros_like(h)
    for i in range(x.shape[0]):
        for a in range(3):
            xp, xm = x.copy(), x.copy()
            xp[i, a] += eps
            xm[i, a] -= eps
            hn[:, 3 * i + a] = -((nh.forces(m, xp) - nh.forces(m, xm)) / (2 * eps)).ravel()
    assert np.abs(h - hn).max() < 1e-5 * np.abs(h).max()
    assert np.abs(h - h.T).max() < 1e-9 * np.abs(h).max()
    # projected Hessian is positive semidefinite
    hp = nh.hessian(m, x, project=True).toarray()
    assert np.linalg.eigvalsh(hp).min() > -1e-8 * np.abs(hp).max()


def test_rigid_motion_gives_zero_force_and_energy():
    m = _cube()
    r = _rotation([1, 2, 3], 1.1)
    x = m.rest_m @ r.T + np.array([0.3, -0.2, 0.1])
    scale = MU * 0.01**2  # force scale of a unit strain on a 10 mm cube face
    assert np.abs(nh.forces(m, x)).max() < 1e-9 * scale
    assert abs(nh.energy(m, x)) < 1e-9 * MU * 0.01**3


def test_energy_is_inf_and_piola_refuses_when_inverted():
    m = _cube(div=1)
    x = m.rest_m.copy()
    x[:, 2] *= -1.0  # mirror: every J < 0
    assert nh.energy(m, x) == np.inf
    with pytest.raises(ValueError, match="inverted"):
        nh.forces(m, x)


def test_patch_test_affine_field_reproduced_exactly():
    # Boundary nodes on an affine map, interior free: linear tets reproduce it exactly.
    nodes, tets = meshing.box_mesh((0.01, 0.01, 0.01), (3, 3, 3))
    m = nh.make_model(nodes, tets, MU, 20 * MU)
    a = np.array([[1.2, 0.1, 0.0], [0.05, 0.9, 0.1], [0.0, -0.1, 1.1]])
    c = np.array([0.001, 0.002, -0.001])
    exact = nodes @ a.T + c
    on_boundary = np.any(np.isclose(nodes, 0.0) | np.isclose(nodes, 0.01), axis=1)
    assert np.sum(~on_boundary) == 8
    res = newton.solve_static(m, nodes, np.flatnonzero(on_boundary), exact[on_boundary], tol=1e-12)
    assert res.converged, res.reason
    assert np.abs(res.x - exact).max() < 1e-10


def test_uniaxial_tension_matches_incompressible_formula():
    # Sliding supports on three faces, stretch l along x, lateral faces free.
    # lambda/mu = 1000 approaches incompressibility; Cauchy stress must match eq. 2 within 1 %.
    size = 0.01
    nodes, tets = meshing.box_mesh((size, size, size), (2, 2, 2))
    m = nh.make_model(nodes, tets, MU, 1000 * MU)
    for stretch in (1.2, 1.5, 2.0):
        x_lo = np.flatnonzero(np.isclose(nodes[:, 0], 0))
        x_hi = np.flatnonzero(np.isclose(nodes[:, 0], size))
        y_lo = np.flatnonzero(np.isclose(nodes[:, 1], 0))
        z_lo = np.flatnonzero(np.isclose(nodes[:, 2], 0))
        dofs = np.concatenate([3 * x_lo, 3 * x_hi, 3 * y_lo + 1, 3 * z_lo + 2])
        vals = np.concatenate([0 * x_lo, stretch * size + 0 * x_hi, 0 * y_lo, 0 * z_lo]).astype(float)
        res = newton.solve_static(m, nodes, fixed_dofs=dofs, fixed_dof_targets_m=vals, load_steps=4, tol=1e-11)
        assert res.converged, res.reason
        f = nh.forces(m, res.x)
        nominal = -f[x_hi, 0].sum() / size**2  # applied force / reference area
        j = float(np.mean(nh.jacobians(m, res.x)))
        cauchy = nominal * stretch / j
        expected = mat.uniaxial_cauchy_stress(stretch, MU)
        assert abs(cauchy - expected) / expected < 0.01


def test_line_search_never_accepts_inversion_and_reports_backtracking():
    # A 9 mm pull of one corner of a 10 mm cube in a single load step: the full Newton step
    # inverts elements; every accepted iterate must keep J > 0.
    m = _cube(div=2)
    corner = int(np.argmin(np.linalg.norm(m.rest_m - 0.01, axis=1)))
    base = np.flatnonzero(np.isclose(m.rest_m[:, 2], 0.0))
    target = m.rest_m[corner] + np.array([-0.009, -0.009, -0.009])
    fixed = np.concatenate([base, [corner]])
    res = newton.solve_static(m, m.rest_m, fixed, np.vstack([m.rest_m[base], target]), load_steps=1, max_iter=200)
    assert res.history, "solver took no step"
    assert min(h["min_j"] for h in res.history) > 0
    assert any(h["alpha"] < 1.0 for h in res.history)
    assert np.all(nh.jacobians(m, res.x) > 0)
    if res.converged:
        assert np.linalg.norm(res.x[corner] - target) < 1e-12


def test_inverted_start_is_recovered_and_reported():
    nodes, tets = meshing.box_mesh((0.01, 0.01, 0.01), (3, 3, 3))
    m = nh.make_model(nodes, tets, MU, 20 * MU)
    on_boundary = np.any(np.isclose(nodes, 0.0) | np.isclose(nodes, 0.01), axis=1)
    x0 = nodes.copy()
    inner = np.flatnonzero(~on_boundary)[0]
    x0[inner] += np.array([0.0, 0.0, 0.008])  # push an interior node through its neighbours
    assert np.any(nh.jacobians(m, x0) <= 0)
    res = newton.solve_static(m, x0, np.flatnonzero(on_boundary), tol=1e-9)
    assert "inverted" in res.reason and "restarted" in res.reason
    assert res.converged
    assert np.abs(res.x - nodes).max() < 1e-9  # the boundary is at rest, so is the solution


def test_iteration_limit_returns_not_converged_with_reason():
    m = _cube(div=2)
    top = np.flatnonzero(np.isclose(m.rest_m[:, 2], 0.01))
    base = np.flatnonzero(np.isclose(m.rest_m[:, 2], 0.0))
    tgt = np.vstack([m.rest_m[base], m.rest_m[top] + [0.0, 0.0, 0.01]])
    res = newton.solve_static(m, m.rest_m, np.concatenate([base, top]), tgt, max_iter=2)
    assert not res.converged
    assert "iteration limit 2" in res.reason
    assert res.iterations == 2
    assert np.isfinite(res.residual) and res.residual > 1e-8
    # the same problem converges with a normal budget (so the limit, not the problem, failed)
    ok = newton.solve_static(m, m.rest_m, np.concatenate([base, top]), tgt, max_iter=50)
    assert ok.converged, ok.reason


def test_bad_inputs_raise_value_error():
    m = _cube(div=1)
    with pytest.raises(ValueError, match="shape"):
        newton.solve_static(m, m.rest_m[:-1], [0])
    bad = m.rest_m.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        newton.solve_static(m, bad, [0])
    with pytest.raises(ValueError, match="degenerate"):
        nh.make_model(np.zeros((4, 3)), [[0, 1, 2, 3]], MU, MU)


def test_superlu_fallback_without_pardiso(monkeypatch):
    # the fast backend (PARDISO) is optional: the same solve must work with SuperLU alone
    from mannequin.physics import linsolve

    monkeypatch.setattr(linsolve, "USE_PARDISO", False)
    m = _cube(div=2)
    top = np.flatnonzero(np.isclose(m.rest_m[:, 2], 0.01))
    base = np.flatnonzero(np.isclose(m.rest_m[:, 2], 0.0))
    tgt = np.vstack([m.rest_m[base], m.rest_m[top] + [0.0, 0.0, 0.004]])
    res = newton.solve_static(m, m.rest_m, np.concatenate([base, top]), tgt)
    assert res.converged, res.reason
    monkeypatch.setattr(linsolve, "USE_PARDISO", True)
    ref = newton.solve_static(m, m.rest_m, np.concatenate([base, top]), tgt)
    assert np.abs(res.x - ref.x).max() < 1e-10


@pytest.mark.parametrize("pardiso", [True, False])
def test_spd_factor_refactorises_one_pattern(monkeypatch, pardiso):
    # one symbolic analysis, new values: each solve must match a dense solve
    import scipy.sparse as sp

    from mannequin.physics import linsolve

    monkeypatch.setattr(linsolve, "USE_PARDISO", pardiso and linsolve.USE_PARDISO)
    m = _cube(div=2)
    k = nh.hessian(m, m.rest_m) + sp.identity(m.n_dof) * 1e3  # rest stiffness is PSD (rigid modes)
    low = linsolve.lower_pattern(k)
    f = linsolve.SpdFactor(low)
    b = np.random.default_rng(0).standard_normal((m.n_dof, 2))
    for scale in (1.0, 3.0):
        f.factorize(scale * low.data)
        assert (
            np.abs(f.solve(b) - np.linalg.solve(scale * k.toarray(), b)).max()
            < 1e-9 * np.abs(np.linalg.solve(scale * k.toarray(), b)).max()
        )
    with pytest.raises(ValueError, match="values"):
        f.factorize(low.data[:-1])
    if linsolve.USE_PARDISO:
        with pytest.raises(linsolve.NotPositiveDefinite):
            f.factorize(-low.data)
        with pytest.raises(RuntimeError, match="factorize"):
            f.solve(b)


def test_extreme_singular_values_match_svd():
    rng = np.random.default_rng(4)
    f = np.eye(3) + 0.3 * rng.standard_normal((500, 3, 3))
    f[0] = np.eye(3)  # repeated singular values (p = 0 branch)
    f[1] = np.diag([2.0, 2.0, 0.5])
    s = np.linalg.svd(f, compute_uv=False)
    top, low = nh.extreme_singular_values(f)
    assert np.abs(top - s[:, 0]).max() < 1e-9
    assert np.abs(low - s[:, 2]).max() < 1e-7  # sqrt of a small eigenvalue loses digits


@pytest.mark.parametrize("kind", ["compressed", "stretched", "volume_stretched"])
def test_definiteness_correction_makes_every_element_psd(kind):
    # compressed or stretched neo-Hookean elements have negative twist-mode stiffness; the
    # correction must remove exactly that (PSD after, untouched where already PSD)
    m = _cube(div=2)
    rng = np.random.default_rng(5)
    lin = {
        "compressed": np.diag([0.7, 0.95, 0.95]),
        "stretched": np.diag([1.8, 0.8, 0.8]),
        "volume_stretched": np.diag([1.15, 1.15, 1.15]),
    }[kind]
    x = m.rest_m @ lin.T + 2e-4 * rng.standard_normal(m.rest_m.shape)
    ke = nh.element_hessians(m, x)
    ev0 = np.linalg.eigvalsh(ke)
    idx, blocks = nh.definiteness_correction(m, x)
    assert np.any(ev0[:, 0] < -1e-6 * ev0[:, -1])  # the case is really indefinite
    assert set(np.flatnonzero(ev0[:, 0] < -1e-9 * ev0[:, -1])) <= set(idx)
    fixed = ke.copy()
    fixed[idx] += blocks
    ev1 = np.linalg.eigvalsh(fixed)
    assert np.all(ev1[:, 0] > -1e-9 * ev1[:, -1])
    # symmetric, rigid translations stay in the null space (the correction is a stiffness)
    assert np.abs(blocks - np.transpose(blocks, (0, 2, 1))).max() < 1e-12 * np.abs(blocks).max()
    t = np.tile(np.eye(3), (4, 1))  # (12, 3) unit translations
    assert np.abs(blocks @ t).max() < 1e-9 * np.abs(blocks).max()


def _squashed_block():
    """(model, fixed nodes, their targets): a 10 mm cube, base held, top squashed 4 mm and
    sheared 3 mm (indefinite stiffness on the way to equilibrium)."""
    m = _cube(div=3)
    top = np.flatnonzero(np.isclose(m.rest_m[:, 2], 0.01))
    base = np.flatnonzero(np.isclose(m.rest_m[:, 2], 0.0))
    tgt = np.vstack([m.rest_m[base], m.rest_m[top] + [0.003, 0.0, -0.004]])
    return m, np.concatenate([base, top]), tgt


def test_both_definiteness_strategies_reach_the_same_equilibrium():
    # a squashed, sheared block (indefinite stiffness on the way): the element-local
    # correction only changes the path, not the equilibrium
    m, fixed, tgt = _squashed_block()
    fast = newton.solve_static(m, m.rest_m, fixed, tgt, load_steps=2, tol=1e-10)
    ref = newton.solve_static(m, m.rest_m, fixed, tgt, load_steps=2, tol=1e-10, definiteness="uniform")
    assert fast.converged and ref.converged, (fast.reason, ref.reason)
    assert np.abs(fast.x - ref.x).max() < 1e-9
    with pytest.raises(ValueError, match="definiteness"):
        newton.solve_static(m, m.rest_m, fixed, tgt, definiteness="eigen")


def test_chord_steps_and_loose_load_steps_reach_the_same_equilibrium():
    # reusing the factor near equilibrium and stopping early in the intermediate load steps
    # only change the path: the final state must satisfy the same residual tolerance
    m, fixed, tgt = _squashed_block()
    ref = newton.solve_static(m, m.rest_m, fixed, tgt, load_steps=3, tol=1e-10)
    fast = newton.solve_static(m, m.rest_m, fixed, tgt, load_steps=3, tol=1e-10, step_tol=1e-2, chord_below=1e-1)
    assert fast.converged and ref.converged, (fast.reason, ref.reason)
    assert fast.residual < 1e-10
    assert np.abs(fast.x - ref.x).max() < 1e-9
    chords = [h["chord"] for h in fast.history]
    assert any(chords) and not any(h["chord"] for h in ref.history)
    # a chord step follows a full one or a chord step that at least halved the residual
    for k, h in enumerate(fast.history[1:], start=1):
        if h["chord"] and fast.history[k - 1]["chord"]:
            assert h["residual"] < 0.5 * fast.history[k - 1]["residual"]
    # loose intermediate load steps alone: fewer Newton iterations than tight ones
    loose = newton.solve_static(m, m.rest_m, fixed, tgt, load_steps=3, tol=1e-10, step_tol=1e-2)
    assert loose.converged and loose.iterations < ref.iterations


def test_blas_free_dot_and_norm_match_numpy():
    from mannequin.physics import linsolve

    rng = np.random.default_rng(6)
    a, b = rng.standard_normal((2, 30000, 3))
    assert linsolve.dot(a, b) == pytest.approx(float(np.sum(a * b)), rel=1e-12)
    assert linsolve.norm(a) == pytest.approx(float(np.linalg.norm(a)), rel=1e-12)


def test_closed_form_element_stiffness_equals_b_transpose_tangent_b():
    # K_e = W B^T (dP/dF) B with B the (9, 12) map dx -> dF: the closed form must agree
    m = _cube(div=1)
    rng = np.random.default_rng(8)
    x = m.rest_m @ np.diag([1.3, 0.9, 0.8]).T + 3e-4 * rng.standard_normal(m.rest_m.shape)
    a = nh.stress_tangent(nh.deformation_gradient(m, x), m.mu_pa, m.lam_pa)
    b = np.zeros((m.tets.shape[0], 3, 3, 4, 3))
    for ax in range(3):
        b[:, ax, :, :, ax] = np.transpose(m.grad, (0, 2, 1))
    b = b.reshape(-1, 9, 12)
    ref = m.volume_m3[:, None, None] * (np.transpose(b, (0, 2, 1)) @ a @ b)
    ke = nh.element_hessians(m, x)
    assert np.abs(ke - ref).max() < 1e-10 * np.abs(ref).max()
