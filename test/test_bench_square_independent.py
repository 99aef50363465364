"""The independent (NGSolve) reference of the square validation scene: its energy and
reaction against known answers, and the committed cache against the physics it describes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from bench import physics_square_independent as ind


def _uniaxial_first_piola(stretch: float, mu: float, lam: float) -> float:
    """P11 [MPa] of psi = mu/2 (I1-3) - mu ln J + lam/2 (ln J)^2 under F = diag(l, s, s) with
    the lateral stress free: P22 = mu (s - 1/s) + lam ln(J)/s = 0, J = l s²."""

    def p22(s):
        return mu * (s - 1 / s) + lam * math.log(stretch * s * s) / s

    s = brentq(p22, 0.2, 2.0, xtol=1e-15)
    return mu * (stretch - 1 / stretch) + lam * math.log(stretch * s * s) / stretch


def test_uniaxial_bar_reaction_is_the_analytic_neo_hookean_stress():
    # A unit cube (hexahedra, order 2) on symmetry planes x = 0, y = 0, z = 0, its face x = 1
    # pulled to stretch 1.6 in load steps: the field is homogeneous, so the reaction on that
    # face must be the analytic P11 (area 1 mm²) to solver precision, and the lateral
    # contraction the analytic s.
    import ngsolve as ngs
    from ngsolve.meshes import MakeStructured3DMesh

    ngs.SetNumThreads(1)
    mesh = MakeStructured3DMesh(hexes=True, nx=2)
    mu, lam = ind.MU_SKIN, ind.lame_lambda(ind.MU_SKIN)
    fes = ngs.VectorH1(mesh, order=2, dirichletx="back|front", dirichlety="left", dirichletz="bottom")
    u = fes.TrialFunction()
    a = ngs.BilinearForm(fes, symmetric=True, condense=True)
    a += ngs.Variation(ind.neo_hookean_density(ngs.Grad(u), mu, lam) * ngs.dx)
    gfu = ngs.GridFunction(fes)
    pull = ngs.GridFunction(fes)
    pull.Set(ngs.CF((1, 0, 0)), definedon=mesh.Boundaries("front"))
    solver = ind.StaticSolver(a, gfu)
    inc = gfu.vec.CreateVector()
    for _ in range(3):
        inc.data = 0.2 * pull.vec
        assert solver.predict(inc) and solver.newton()
    a.Apply(gfu.vec, solver.r)
    reaction = sum(solver.r.FV().NumPy() * pull.vec.FV().NumPy())
    assert reaction == pytest.approx(_uniaxial_first_piola(1.6, mu, lam), rel=1e-8)

    def p22(s):
        return mu * (s - 1 / s) + lam * math.log(1.6 * s * s) / s

    s = brentq(p22, 0.2, 2.0, xtol=1e-15)
    assert 1 + gfu(mesh(1.0, 1.0, 1.0))[1] == pytest.approx(s, rel=1e-8)
    # not a tautology: the analytic answer differs from the incompressible one by ~1%
    incompressible = mu * (1.6 - 1 / 1.6**2)
    assert abs(reaction - incompressible) / incompressible > 5e-3


def test_scene_reaction_is_the_derivative_of_the_minimised_energy():
    # At equilibrium dPi*/dd = F (the reaction does the work of the lift): a central
    # difference of the full-scene energy over d must match the reported full-scene force.
    # A wrong dof set, sign, quarter factor or unconverged Newton breaks the equality.
    lv = ind.Level("tiny", nt=2, n_in=2, n_out=2, nz_skin=1, nz_patch=1, order=2, growth=1.0)
    h = 0.05
    r = ind.solve_level(lv, d_mm=(6.0 - h, 6.0, 6.0 + h), profile_x=np.array([0.0, 50.0]))
    e = r["energy_nmm"]
    slope = (e[2] - e[0]) / (2 * h)
    assert r["force_n"][1] == pytest.approx(slope, rel=1e-4)
    assert r["force_n"][0] < r["force_n"][1] < r["force_n"][2]
    # clamped edge of the profile stays at the undeformed mid-surface, the centre is lifted
    assert r["profile"]["z_mm"][1] == pytest.approx(0.5 * ind.T_SKIN, abs=1e-9)
    assert 6.0 + h - 0.5 < r["profile"]["z_mm"][0] < 6.0 + h + 0.5 * ind.T_SKIN + 0.1


def test_mesh_has_the_scene_geometry():
    # The O-grid's boundaries and volume are the scene's: lifted face = quarter disc of
    # r = 35 mm (the circle is a mesh line), symmetry faces 50×1 + 35×1.5 mm², clamp 2×50×1,
    # to the accuracy of the order-3 geometry interpolation (a staircase or a polygon with
    # these cells would be off by > 1e-4).
    import ngsolve as ngs

    mesh, geometry = ind.ngsolve_mesh(ind.Level("g", nt=6, n_in=3, n_out=4, nz_skin=1, nz_patch=1, order=3, growth=1.3))
    mesh.SetDeformation(geometry)
    area = {b: ngs.Integrate(1, mesh, definedon=mesh.Boundaries(b)) for b in ind.BOUNDARIES}
    assert area["lift"] == pytest.approx(math.pi * ind.RADIUS**2 / 4, rel=1e-5)
    assert area["symx"] == pytest.approx(ind.HALF * ind.T_SKIN + ind.RADIUS * ind.T_PATCH, rel=1e-5)
    assert area["symy"] == pytest.approx(area["symx"], rel=1e-5)
    assert area["clamp"] == pytest.approx(2 * ind.HALF * ind.T_SKIN, rel=1e-5)
    vol = ngs.Integrate(1, mesh)
    assert vol == pytest.approx(ind.HALF**2 * ind.T_SKIN + math.pi * ind.RADIUS**2 / 4 * ind.T_PATCH, rel=1e-5)
    patch = ngs.Integrate(1, mesh, definedon=mesh.Materials("patch"))
    assert patch == pytest.approx(math.pi * ind.RADIUS**2 / 4 * ind.T_PATCH, rel=1e-5)


def test_cached_reference_is_converged_and_physical():
    ref = ind.load_reference()
    assert ref["library"].startswith("NGSolve ")
    assert ref["d_mm"] == [5.0, 10.0, 15.0, 20.0]
    f = np.array(ref["force_n"])
    assert np.all(np.diff(f) > 0) and f[0] > 0
    # stiffening: the secant stiffness F/d grows with d (membrane tension builds up)
    assert np.all(np.diff(f / np.array(ref["d_mm"])) > 0)
    # the reference must be good to well under the shell model's 1% goal; whether it meets the
    # 0.2% refinement criterion is recorded, and must agree with the numbers
    assert ref["rel_change_force_20mm"] < 5e-3
    assert ref["converged_within_0p2pct"] == (ref["rel_change_force_20mm"] < 2e-3)
    fine = ref["convergence"][-1]
    assert fine["force_n"] == ref["force_n"] and fine["dofs"] == ref["dofs"]
    assert abs(ref["convergence"][-2]["force_n"][-1] - f[-1]) / f[-1] == pytest.approx(
        ref["rel_change_force_20mm"], rel=1e-9
    )
    p = ref["profile"]
    x, z = np.array(p["x_mm"]), np.array(p["z_mm"])
    assert np.allclose(x, np.arange(0.0, 51.0)) and len(z) == len(x) == len(p["x_deformed_mm"])
    assert z[-1] == pytest.approx(0.5 * ind.T_SKIN, abs=1e-6)  # clamped
    assert np.all(np.diff(z) <= 1e-9)  # monotone down to the clamp
    # over the rigidly lifted patch the mid-surface is about d + 0.5 mm (flat, z' = 0 at the
    # symmetry axis, the patch barely compressed)
    assert abs(z[0] - (20.0 + 0.5 * ind.T_SKIN)) < 0.3
    assert abs(z[1] - z[0]) < 0.05
    # symmetry axis and clamp do not move in x
    xd = np.array(p["x_deformed_mm"])
    assert xd[0] == pytest.approx(0.0, abs=1e-9) and xd[-1] == pytest.approx(50.0, abs=1e-6)


@pytest.mark.parametrize("held", ["skin_bottom", "skin_disc"])
def test_held_variants_lift_the_region_they_name(held):
    # skin_bottom: no patch, the skin's bottom face over the disc lifted (a quarter disc of
    # r = 35 mm); skin_disc: no skin over the disc either, its rim r = 35, z in [0, 1]
    # lifted (a quarter cylinder 35 pi / 2 x 1 mm^2)
    import ngsolve as ngs

    lv = ind.Level("g", nt=6, n_in=3, n_out=4, nz_skin=1, nz_patch=1, order=3, growth=1.3)
    mesh, geometry = ind.ngsolve_mesh(lv, held)
    mesh.SetDeformation(geometry)
    lift = ngs.Integrate(1, mesh, definedon=mesh.Boundaries("lift"))
    vol = ngs.Integrate(1, mesh)
    quarter_disc = math.pi * ind.RADIUS**2 / 4
    if held == "skin_bottom":
        assert lift == pytest.approx(quarter_disc, rel=1e-5)
        assert vol == pytest.approx(ind.HALF**2 * ind.T_SKIN, rel=1e-5)
    else:
        assert lift == pytest.approx(math.pi * ind.RADIUS / 2 * ind.T_SKIN, rel=1e-5)
        assert vol == pytest.approx((ind.HALF**2 - quarter_disc) * ind.T_SKIN, rel=1e-5)
    assert ngs.Integrate(1, mesh, definedon=mesh.Materials("patch")) == 0.0
    with pytest.raises(ValueError, match="held must be one of"):
        ind.hex_mesh(lv, "patch_top")


def test_cached_held_variants_order_as_their_constraints():
    # Holding more of the body rigid minimises the same energy over fewer displacement
    # fields, so the equilibrium energy cannot drop: E(skin_bottom) <= E(skin_disc) at every
    # lift (a rigid skin disc has its bottom face lifted). Each variant's force is the slope
    # of its energy: Simpson's rule over F(0..20 mm) gives E(20 mm).
    ref = ind.load_reference()
    var = ref["held_variants"]
    assert set(var) == {"skin_bottom", "skin_disc"}
    for v in var.values():
        assert v["d_mm"] == ref["d_mm"] == [5.0, 10.0, 15.0, 20.0]
        f = np.r_[0.0, v["force_n"]]
        simpson = 5.0 / 3.0 * (f[0] + 4 * f[1] + 2 * f[2] + 4 * f[3] + f[4])
        assert simpson == pytest.approx(v["energy_nmm"][-1], rel=0.02)
    assert np.all(np.array(var["skin_bottom"]["energy_nmm"]) <= np.array(var["skin_disc"]["energy_nmm"]))
    # with the whole skin disc rigid there is nothing left over it: the profile is the lift
    p = var["skin_disc"]["profile"]
    inside = np.array(p["x_mm"]) < ind.RADIUS
    assert np.allclose(np.array(p["z_mm"])[inside], 20.0 + 0.5 * ind.T_SKIN)
