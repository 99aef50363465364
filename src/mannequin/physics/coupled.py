"""Skin / patch coupled deformation (paper §III): Laplacian start, FEM, iteration.

Given joint positions q (actuator strokes and platform positions, m) and
jamming pressures (Pa), on a ``scene.Scene``:

1. Laplacian initialisation (§III.A): every patch (with its bars) is
   translated rigidly by its actuator, p' = p + d t (+ platform motion), the
   fixed rim stays, and the rest of the mesh follows by Laplacian deformation
   with rotated Laplacian coordinates (``laplacian.py``, factorised once).
2. Patch step (§III.B): the skin's elastic forces on the shared (glued)
   nodes, f_i = -dE_skin/dx_i, are applied to the patch as loads; the patch
   (mu = 0.41 MPa, bars with the modulus of their jamming pressure) is solved
   for equilibrium with its rod nodes at the actuator's position.
3. Skin step (§III.C): the skin is solved with the shared nodes at the patch
   positions and the rim fixed (minimum elastic energy, eq. 20).
4. Steps 2-3 repeat until the largest change of a skin surface vertex
   between two iterations, an upper bound of the Hausdorff distance between
   the two surfaces, is below the tolerance, and so is the largest
   unrelaxed patch update (a small relaxation factor would otherwise stop
   the iteration early).  Interface updates are relaxed
   with Aitken's dynamic factor (a plain Dirichlet-Neumann alternation can
   oscillate when the patch is soft against the tensioned skin).

``solve_monolithic`` solves skin, patches and bars as one body (the
converged limit of the iteration on the same mesh); it is the reference.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import laplacian as lp
from . import linsolve, newton
from . import materials as mat
from . import neohookean as nh
from .scene import BAR, SKIN


@dataclass
class SolveReport:
    """Positions x (N, 3) [m] and how they were obtained."""

    x: np.ndarray
    converged: bool
    iterations: int
    residual: float
    reason: str
    stage_times_s: dict = field(default_factory=dict)
    couplings: int = 0
    newton_iterations: int = 0
    #: monolithic solve: stopped by its iteration limit; rods and rim at their targets at the end
    iteration_limit: bool = False
    constraints_met: bool = True


def tet_materials(scene, bar_pressure_pa, lambda_over_mu=mat.LAMBDA_OVER_MU):
    """Per-tet (mu, lambda) [Pa]: skin and patch silicones, bars from their jamming pressure.

    bar_pressure_pa: (B,) gauge pressures [Pa] in scene.bar_names order.  A
    bar cell's Young's modulus is the bar's times the fraction of the cell's
    footprint the bar covers (``scene.bar_cover``: in-plane, bar material and
    the void beside it strain together, so the moduli mix by area); a cell
    where two bars cross takes the stiffer of the two.
    """
    p = np.asarray(bar_pressure_pa, dtype=float)
    if p.shape != (len(scene.bar_names),):
        raise ValueError(f"need {len(scene.bar_names)} bar pressures, got shape {p.shape}")
    mu = np.where(scene.body == SKIN, mat.SKIN_MU_PA, mat.PATCH_MU_PA).astype(float)
    lam = mat.lame_lambda(mu, lambda_over_mu)
    is_bar = scene.body == BAR
    if np.any(is_bar) and p.size:
        e_bar = mat.bar_youngs_modulus(p)
        e1 = e_bar[scene.bar_of_tet[is_bar]] * scene.bar_cover[is_bar]
        second = scene.bar_of_tet2[is_bar]
        e2 = np.where(second >= 0, e_bar[np.maximum(second, 0)] * scene.bar_cover2[is_bar], 0.0)
        mu_b, lam_b = mat.lame_from_youngs(np.maximum(e1, e2))
        mu[is_bar], lam[is_bar] = mu_b, lam_b
    return mu, lam


class CoupledSolver:
    """All solver stages on one scene; geometry and Laplacian factorised at construction.

    options: lambda_over_mu, laplacian_weight, asap_iterations, newton_tol,
    newton_max_iter, load_steps, sub_iterations, monolithic_load_steps, chord_below
    (see config/deformation_predictor.yaml).
    """

    def __init__(
        self,
        scene,
        lambda_over_mu=mat.LAMBDA_OVER_MU,
        laplacian_weight=100.0,
        asap_iterations=2,
        newton_tol=1e-6,
        newton_max_iter=60,
        load_steps=2,
        sub_iterations=3,
        monolithic_load_steps=1,
        chord_below=1e-2,
    ):
        self.scene = scene
        self.lambda_over_mu = float(lambda_over_mu)
        self.asap_iterations = int(asap_iterations)
        self.newton_tol = float(newton_tol)
        self.newton_max_iter = int(newton_max_iter)
        self.load_steps = int(load_steps)
        # the monolithic solve: one load step (the line search halves it where J <= 0 would
        # follow) and chord steps near equilibrium; measured on the skin, 3 commands:
        # (two skin layers) 2 load steps, full Newton 12-20 iterations, 2.9-4.7 s; these 11-18, 2.2-3.6 s
        self.monolithic_load_steps = int(monolithic_load_steps)
        self.chord_below = float(chord_below)
        # Newton iterations per patch / skin sub-solve inside the coupling loop: the
        # sub-problems need not be solved exactly while the interface still moves
        self.sub_iterations = int(sub_iterations)
        mu, lam = tet_materials(scene, np.zeros(len(scene.bar_names)), self.lambda_over_mu)
        self.full = nh.make_model(scene.nodes_m, scene.tets, mu, lam)
        skin = scene.body == SKIN
        self._skin_sel, self._patch_sel = skin, ~skin
        self.skin_model = nh.make_model(scene.nodes_m, scene.tets[skin], mu[skin], lam[skin])
        self.patch_model = nh.make_model(scene.nodes_m, scene.tets[~skin], mu[~skin], lam[~skin])
        n = scene.nodes_m.shape[0]
        in_skin = np.zeros(n, bool)
        in_skin[scene.tets[skin].ravel()] = True
        in_patch = np.zeros(n, bool)
        in_patch[scene.tets[~skin].ravel()] = True
        self.interface = np.flatnonzero(in_skin & in_patch)
        self.patch_only = np.flatnonzero(in_patch & ~in_skin)
        self.rods = np.concatenate(scene.rod_nodes)
        self._rod_owner = np.concatenate([np.full(len(r), i) for i, r in enumerate(scene.rod_nodes)])
        self.jm = scene.joint_matrix()
        # Laplacian on the outer skin surface (§III.A): skin vertices over patch i
        # move with actuator i, rim vertices stay; volume nodes follow (see below)
        sn = scene.surface_nodes
        sp_ = scene.surface_patch
        on_rim = np.isin(sn, scene.fixed_nodes)
        rows = np.flatnonzero((sp_ >= 0) | on_rim)
        self._lap_rows = rows
        self._lap_t0 = scene.nodes_m[sn[rows]]
        tq = np.zeros((rows.size, 3, scene.n_joints))
        over = sp_[rows] >= 0
        tq[over] = self.jm[sp_[rows][over]]
        self._lap_tq = tq
        self._surf_edges = lp.edges_from_cells(scene.surface_faces_local)
        # volume reconstruction: patch bodies translate rigidly with their actuator,
        # rim nodes stay, other skin nodes ride on their nearest surface vertex
        pn_owner = -np.ones(n, dtype=np.int64)
        for i, p in enumerate(scene.patch_nodes):
            pn_owner[p] = i
        self._pn_owner = pn_owner
        from scipy.spatial import cKDTree

        rest = scene.nodes_m
        self._anchor = cKDTree(rest[sn]).query(rest)[1]
        self._anchored = np.flatnonzero((pn_owner < 0) & ~np.isin(np.arange(n), scene.fixed_nodes))
        t0 = time.perf_counter()
        self.laplacian = lp.LaplacianDeformer(
            rest[sn],
            self._surf_edges,
            lp.point_constraints(sn.size, rows),
            laplacian_weight,
            faces=scene.surface_faces_local,
        )
        # targets are affine in q, so the plain (R = I) solution is x = b + A q: the first
        # iterate of every rotated deformation without a solve (patches only translate)
        self._plain = self.laplacian.linear_response(self._lap_t0, self._lap_tq)
        self.factorisation_time_s = time.perf_counter() - t0

    # -- stages -------------------------------------------------------------
    def rod_targets(self, q):
        """Rod node positions (R, 3) [m] for joint positions q (J,)."""
        disp = self.jm @ np.asarray(q, float)  # (A, 3)
        return self.scene.nodes_m[self.rods] + disp[self._rod_owner]

    def laplacian_surface(self, q, rotate=True):
        """Laplacian deformation of the outer skin surface (n, 3) [m] (§III.A)."""
        q = np.asarray(q, float)
        t = self._lap_t0 + self._lap_tq @ q
        a, b = self._plain
        # einsum, not a @ q: a multithreaded BLAS dgemv of this size costs 10-20 ms on a
        # loaded 2-core machine (thread hand-off), the plain loop 0.2 ms
        return self.laplacian.deform(
            t, rotate=rotate, iterations=self.asap_iterations, plain_m=(b + np.einsum("ij,j->i", a, q)).reshape(-1, 3)
        )

    def laplacian_positions(self, q, rotate=True, rotate_offsets=True):
        """Laplacian initialisation of every node (N, 3) [m].

        Skin nodes below the surface ride on their nearest surface vertex with
        the rest offset rotated by that vertex's fitted rotation
        (rotate_offsets=True) or only translated (False; never folds the
        through-thickness columns, used when the rotated start inverts elements).
        """
        q = np.asarray(q, float)
        sn = self.scene.surface_nodes
        xs = self.laplacian_surface(q, rotate)
        rest = self.scene.nodes_m
        x = rest.copy()
        own = self._pn_owner >= 0
        x[own] += (self.jm @ q)[self._pn_owner[own]]
        a = self._anchored
        off = rest[a] - rest[sn][self._anchor[a]]
        if rotate_offsets:
            off = np.einsum("nij,nj->ni", self.laplacian.rotations(xs)[self._anchor[a]], off)
        x[a] = xs[self._anchor[a]] + off
        x[sn] = xs
        return x

    def linear_response(self, q0=None):
        """Skin surface positions as x = b + A q: A (3 n, J) [m/m], b (3 n,) [m].

        Row order (surface vertex, xyz), vertices in scene.surface_nodes order.
        With q0 given, Laplacian rotations are frozen at the solution for q0
        (linearisation); without, the plain Laplacian response (exact affine).
        """
        if q0 is None:
            return self._plain[0].copy(), self._plain[1].copy()
        rhs = self.laplacian.rotated_delta_rhs(self.laplacian_surface(q0))
        return self.laplacian.linear_response(self._lap_t0, self._lap_tq, rhs)

    def _materials(self, bar_pressure_pa):
        mu, lam = tet_materials(self.scene, bar_pressure_pa, self.lambda_over_mu)
        return (
            nh.with_material(self.full, mu, lam),
            nh.with_material(self.skin_model, mu[self._skin_sel], lam[self._skin_sel]),
            nh.with_material(self.patch_model, mu[self._patch_sel], lam[self._patch_sel]),
        )

    def solve_monolithic(self, q, bar_pressure_pa, x0=None, tol=None, max_iter=None):
        """Skin + patches + bars as one body: rim fixed, rods at their targets."""
        full, _, _ = self._materials(bar_pressure_pa)
        times = {}
        t = time.perf_counter()
        notes = []
        if x0 is None:
            x0 = self.admissible_start(q, notes)
            times["laplacian"] = time.perf_counter() - t
            t = time.perf_counter()
        fixed = np.concatenate([self.scene.fixed_nodes, self.rods])
        targets = np.vstack([self.scene.nodes_m[self.scene.fixed_nodes], self.rod_targets(q)])
        res = newton.solve_static(
            full,
            x0,
            fixed,
            targets,
            load_steps=self.monolithic_load_steps,
            max_iter=max_iter or self.newton_max_iter,
            tol=tol or self.newton_tol,
            chord_below=self.chord_below,
        )
        times["fem"] = time.perf_counter() - t
        return SolveReport(
            res.x,
            res.converged,
            res.iterations,
            res.residual,
            "; ".join(notes + [res.reason]),
            times,
            0,
            res.iterations,
            res.iteration_limit,
            res.constraints_met,
        )

    def solve_coupled(self, q, bar_pressure_pa, tol_m=1e-4, max_couplings=30, one_pass=False, x0=None):
        """The §III.B-C iteration from the Laplacian start; one_pass stops after one round.

        The sub-solves keep Newton's uniform Levenberg-Marquardt damping
        (``definiteness="uniform"``): their few iterations against large
        interface gaps rely on its short, damped steps.
        """
        _, skin, patch = self._materials(bar_pressure_pa)
        times = {"laplacian": 0.0, "patch_fem": 0.0, "skin_fem": 0.0}
        reasons, notes, newton_iters, converged = [], [], 0, False
        t = time.perf_counter()
        x = self.admissible_start(q, notes) if x0 is None else np.array(x0, float)
        times["laplacian"] = time.perf_counter() - t
        rods_t = self.rod_targets(q)
        fixed_skin = np.concatenate([self.scene.fixed_nodes, self.interface])
        sn = self.scene.surface_nodes
        residual, change, patch_step = np.nan, np.inf, np.inf
        omega, prev_r = 0.5, None
        pnodes = np.concatenate([self.interface, self.patch_only])
        # the Laplacian start can leave the skin far from equilibrium: settle it first
        t = time.perf_counter()
        rs = newton.solve_static(
            skin,
            x,
            fixed_skin,
            x[fixed_skin],
            load_steps=1,
            max_iter=self.sub_iterations,
            tol=self.newton_tol,
            definiteness="uniform",
        )
        times["skin_fem"] += time.perf_counter() - t
        if "restarted" in rs.reason:  # must not happen: admissible_start guarantees J > 0
            reasons.append(f"initial skin solve: {rs.reason}")
        newton_iters += rs.iterations
        x = rs.x
        k = 0
        for k in range(1, max_couplings + 1):
            x_old_surface = x[sn].copy()
            t = time.perf_counter()
            f_skin = np.zeros_like(x)
            f_skin[self.interface] = nh.forces(skin, x)[self.interface]
            rp = newton.solve_static(
                patch,
                x,
                self.rods,
                rods_t,
                external_force_n=f_skin,
                load_steps=1,
                max_iter=self.sub_iterations,
                tol=self.newton_tol,
                definiteness="uniform",
            )
            times["patch_fem"] += time.perf_counter() - t
            newton_iters += rp.iterations
            if not rp.converged and not rp.reason.startswith("iteration limit"):
                reasons.append(f"patch solve {k}: {rp.reason}")
            # Aitken-relaxed update of the patch nodes
            r = (rp.x[pnodes] - x[pnodes]).ravel()
            # unrelaxed patch update: with a small relaxation factor the surface change alone
            # can fall below the tolerance far from the fixed point, so both must be small
            patch_step = float(np.abs(r).reshape(-1, 3).max()) if r.size else 0.0
            if prev_r is not None:
                dr = r - prev_r
                denom = float(dr @ dr)
                if denom > 0:
                    omega = float(np.clip(-omega * (prev_r @ dr) / denom, 0.05, 1.0))
            prev_r = r
            x_try = x.copy()
            x_try[pnodes] += omega * r.reshape(-1, 3)
            if not np.isfinite(nh.energy(patch, x_try)):
                x_try[pnodes] = rp.x[pnodes]  # relaxed state inverted: take the solved one
            # skin step from the last admissible skin state: the interface moves as a
            # Dirichlet gap inside Newton, so the line search keeps every skin J > 0
            x_start = x.copy()
            x_start[self.patch_only] = x_try[self.patch_only]
            t = time.perf_counter()
            rs = newton.solve_static(
                skin,
                x_start,
                fixed_skin,
                x_try[fixed_skin],
                load_steps=1,
                max_iter=self.sub_iterations,
                tol=self.newton_tol,
                definiteness="uniform",
            )
            newton_iters += rs.iterations
            if np.abs(rs.x[fixed_skin] - x_try[fixed_skin]).max() > 1e-12:
                # the skin must reach the patch before the next round: finish this solve
                rs = newton.solve_static(
                    skin,
                    rs.x,
                    fixed_skin,
                    x_try[fixed_skin],
                    load_steps=self.load_steps,
                    max_iter=self.newton_max_iter,
                    tol=self.newton_tol,
                    definiteness="uniform",
                )
                newton_iters += rs.iterations
                if np.abs(rs.x[fixed_skin] - x_try[fixed_skin]).max() > 1e-12:
                    reasons.append(f"skin could not follow the patch in round {k}: {rs.reason}")
                    times["skin_fem"] += time.perf_counter() - t
                    x = x_start
                    break
            times["skin_fem"] += time.perf_counter() - t
            if not rs.converged and not rs.reason.startswith("iteration limit"):
                reasons.append(f"skin solve {k}: {rs.reason}")
            x = rs.x
            change = float(np.linalg.norm(x[sn] - x_old_surface, axis=1).max())
            residual = self.equilibrium_residual(x, bar_pressure_pa)
            if one_pass:
                break
            if change < tol_m and patch_step < tol_m:
                converged = True
                break
        if one_pass:
            reason = f"one coupling pass; last surface change {change * 1e3:.3g} mm"
            converged = not reasons
        elif converged:
            reason = (
                f"coupling converged in {k} iterations (surface change {change * 1e3:.3g} mm, "
                f"patch update {patch_step * 1e3:.3g} mm)"
            )
        else:
            reason = (
                f"coupling iteration limit {max_couplings} reached (surface change {change * 1e3:.3g} mm, "
                f"patch update {patch_step * 1e3:.3g} mm)"
            )
        if notes:
            reason += "; " + "; ".join(notes)
        if reasons:
            reason += "; " + "; ".join(reasons[-3:])
            converged = False if not one_pass else converged
        return SolveReport(x, converged, k, residual, reason, times, k, newton_iters)

    def admissible_start(self, q, notes=None):
        """Laplacian start with every J > 0: rotated offsets, else translated, else rest.

        From rest the rods are then moved inside the patch solves (Dirichlet
        gap with the inversion-safe line search), the skin follows in the skin
        solves: the coupling iteration itself does the load stepping.
        """
        for rotate_offsets in (True, False):
            x = self.laplacian_positions(q, rotate_offsets=rotate_offsets)
            if np.isfinite(nh.energy(self.full, x)):
                if not rotate_offsets and notes is not None:
                    notes.append("Laplacian start with rotated offsets inverted elements; used translated offsets")
                return x
        if notes is not None:
            n_inv = int(np.sum(nh.jacobians(self.full, x) <= 0))
            notes.append(f"Laplacian start inverted {n_inv} elements; started from rest")
        return self.scene.nodes_m.copy()

    def equilibrium_residual(self, x, bar_pressure_pa):
        """Relative force imbalance of the whole body at x (free nodes), dimensionless."""
        full, _, _ = self._materials(bar_pressure_pa)
        if not np.isfinite(nh.energy(full, x)):
            return float("nan")
        f = nh.forces(full, x)
        free = np.ones(x.shape[0], bool)
        free[self.scene.fixed_nodes] = False
        free[self.rods] = False
        return float(linsolve.norm(f[free]) / max(linsolve.norm(f), 1e-30))
