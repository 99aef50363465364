"""Static equilibrium of a shell scene: cold start, Newton with line search, continuation.

For joint positions q [m] (from the scene's rest) and bar pressures [Pa]:

* Cold start (``cold_start``): the shell's linear response at its rest equilibrium
  (``linear_state``), or the Laplacian initialisation (paper §III.A, eq. 12-13: the skin
  over each patch translates with its actuator, the rest follows by rotation-corrected
  Laplacian deformation, ``laplacian.LaplacianDeformer``), which folds the gap strips
  between patches moved apart; rod vertices are then exactly at their targets.  The
  Laplacian's linear response also predicts each load step of a continuation.
* Newton on the free dofs (vertices and mid-edge angles) with the rod and clamped
  vertices held: exact Hessian (``ShellModel``), sparse Cholesky (``linsolve.SpdFactor``,
  pattern analysed once); where the exact Hessian is indefinite (compressed gap strips
  far from equilibrium) ``PROJECTED_RUN`` iterations on the element-projected one, with
  the smallest Levenberg-Marquardt shift K + tau mean(diag K) I that factorises, then
  the exact one again; a backtracking line search on the energy (Armijo) that never
  accepts a degenerate triangle or a folded hinge (energy +inf).  A step on the projected
  Hessian that lowers the energy at full length is doubled, up to
  ``line_search_expansions`` times, while the energy keeps falling: the projected Hessian
  drops the negative curvature of a buckle or a lobe rolling off its rod, so its full step
  is too short along exactly the motion that has to happen.
* Continuation along the robot's load path (``solve(..., start=...)``): from a
  converged state at q0 to q in steps of at most ``step_max_m`` in every joint, each
  step predicted by the Laplacian's change and corrected by Newton.  The first step from
  the last converged solve's state (a warm start: its Hessian is kept), if no joint moves
  more than ``QUASI_NEWTON_STEP_M``, starts at that state's tangent instead and is
  corrected by L-BFGS preconditioned with that Hessian's factorisation (a gradient, an
  energy and a back-substitution an iteration, against Newton's assembly and factorisation),
  up to ``quasi_newton_iterations``, then by Newton.  A step in which
  some vertex moves more than the rods do plus ``jump_tol_m`` is bisected (up to
  ``max_bisections`` times); if halving it does not shrink that excess by
  ``SMOOTH_RATIO`` the path has a jump (snap-through, or a wrinkle or buckle forming:
  motion ~ sqrt(load)) and the report names it: ``jumps`` holds (path fraction, excess
  motion [m], vertex).  A cold solve (no start) that fails from its start falls back
  to continuation from rest.  Newton from the cold start has its own iteration limit
  (``cold_start_max_iter``), above a load step's (``newton_max_iter``): the start is far
  from equilibrium (the linear response stretches what the skin rotates or buckles, the
  Laplacian shears the gap strips), and the continuation it saves costs several times more.

Residual: ||g_free|| / max(||g|| incl. reactions, floor), dimensionless.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from .. import laplacian as lp
from .. import linsolve
from .. import materials as mat
from . import weight
from .model import Material, ShellModel
from .scenes import ShellScene, material, springs


@dataclass
class ShellReport:
    """Positions x (N, 3) [m], the full state (positions and mid-edge angles), and how
    they were obtained."""

    x: np.ndarray
    state: np.ndarray
    converged: bool
    iterations: int
    residual: float
    reason: str
    stage_times_s: dict = field(default_factory=dict)
    load_steps: int = 1
    jumps: list = field(default_factory=list)
    iteration_limit: bool = False
    constraints_met: bool = True


#: NewtonResult.status: how a Newton solve ended
CONVERGED = "converged"
ITERATION_LIMIT = "iteration_limit"  # the budget ran out; the last iterate is returned
LINE_SEARCH_FAILED = "line_search_failed"  # no step lowered the energy
STALLED = "stalled"  # steps below 1e-13 m with the residual above the tolerance
INADMISSIBLE = "inadmissible_start"  # the start has a degenerate triangle or a folded hinge: no iteration made

#: where a cold solve's Newton starts: the shell's linear response at rest, or the Laplacian (§III.A)
COLD_STARTS = ("linear", "laplacian")


class NewtonResult(NamedTuple):
    """The end of :meth:`ShellSolver.newton`: the state, whether it converged, the iterations
    made, the relative residual, a note for people and the ``status`` for code."""

    state: np.ndarray
    converged: bool
    iterations: int
    residual: float
    note: str
    status: str


class SolveCancelled(Exception):
    """A solve stopped on request, between two Newton iterations (``ShellSolver.should_stop``)."""


class _Kept(NamedTuple):
    """The last converged solve, for a warm step from it (``ShellSolver._tangent_start``)."""

    state: np.ndarray
    pressure_key: bytes
    hessian: sp.csr_matrix  # of the state (after quasi-Newton: of the equilibrium it started from)
    factorization: int | None  # _FreeSystem.factorizations when its factor held that Hessian, else None


class _FreeSystem:
    """K_ff of one free-dof set: the lower-triangle pattern, its sparse Cholesky analysis
    (``linsolve.SpdFactor``), the data map."""

    def __init__(self, pattern, free):
        probe = pattern.copy()
        probe.data = np.arange(1, probe.nnz + 1, dtype=float)
        sub = probe[free][:, free]
        low = sp.tril(sub).tocsc()
        low.sort_indices()
        self.map = (low.data - 1).astype(np.int64)
        self.diag = np.flatnonzero(low.indices == np.repeat(np.arange(low.shape[1]), np.diff(low.indptr)))
        low.data = np.ones_like(low.data)
        self.factor = linsolve.SpdFactor(low)
        self.free = free
        self.factorizations = 0  # counts them: names the matrix the factor holds

    def factorize(self, k_data, shift=0.0):
        data = k_data[self.map].copy()
        if shift:
            data[self.diag] += shift * np.mean(np.abs(data[self.diag]))
        self.factorizations += 1
        self.factor.factorize(data)

    def solve(self, k_data, rhs, shift):
        self.factorize(k_data, shift)
        return self.factor.solve(rhs)


class ShellSolver:
    """Shell equilibrium on one ShellScene; the Laplacian is factorised at construction.

    Knobs (config/deformation_predictor.yaml): lambda_over_mu, laplacian_weight,
    asap_iterations, newton_tol, newton_max_iter, step_max_m, jump_tol_m, max_bisections,
    line_search_expansions, quasi_newton_iterations, cold_start_max_iter, cold_start, tension_field,
    tension_field_residual, mid_edge_form (``ShellModel``), layer_weight (the layers' weight along
    -z as a load, ``weight.py``; the load path from rest then starts where the skin settles under it).
    """

    SHIFTS = (0.0, 1e-8, 1e-6, 1e-4, 1e-2, 1e-1, 1.0)
    #: after an indefinite exact Hessian, iterations on the projected one before trying it again
    PROJECTED_RUN = 4
    #: rest tangents (``linear_state``) kept, one per bar pressures (each n_dofs x joints floats)
    REST_TANGENTS = 4
    #: a force imbalance below this is round-off whatever the load [N] (the relative residual
    #: is meaningless where every force vanishes, e.g. a rigid motion)
    FORCE_FLOOR_N = 1e-10
    #: a step whose motion beyond the rods exceeds jump_tol_m is halved; if the motion then
    #: shrinks by less than this factor (smooth paths halve it, a fold or a bifurcation does
    #: not: a jump of finite size, or motion ~ sqrt(step)), the step is a jump
    SMOOTH_RATIO = 0.6
    #: asked before every Newton iteration; True stops the solve (SolveCancelled)
    should_stop: Callable[[], bool] | None = None
    #: told the Newton iterations made since the solve began, after each one
    on_iteration: Callable[[int], None] | None = None
    _iterations_made = 0
    #: the last converged solve (``_tangent_start``)
    _converged: _Kept | None = None
    #: the factorisation count of the last exact, unshifted Newton Hessian
    _exact_factor = -1
    #: quasi-Newton: (s, y) pairs kept
    LBFGS_MEMORY = 20
    #: a first load step whose joints change by more than this [m] is Newton's alone: on the
    #: shoulder skin L-BFGS needs 8-12 iterations for 1 mm but 24-40 for 3 mm, where Newton
    #: needs 6-12; later steps of a path (near the buckles that made it bisect) are Newton's too
    QUASI_NEWTON_STEP_M = 0.002
    #: NEWTON_PARTS: wall time [s] of Newton's parts since the solve began: assembling the
    #: gradient and Hessian, the linear solves (factorisations, projections and shifts
    #: included) and the line search's energy trials; a report's stage_times_s holds them as
    #: "newton.<part>" beside the whole stage ("shell" or "continuation")
    NEWTON_PARTS = ("assembly", "linear_solve", "line_search")

    def __init__(
        self,
        scene: ShellScene,
        lambda_over_mu=mat.LAMBDA_OVER_MU,
        laplacian_weight=100.0,
        asap_iterations=1,
        newton_tol=1e-6,
        newton_max_iter=60,
        step_max_m=0.005,
        jump_tol_m=0.003,
        max_bisections=3,
        line_search_expansions=4,
        quasi_newton_iterations=20,
        cold_start_max_iter=200,
        tension_field=False,
        tension_field_residual=0.0,
        layer_weight=False,
        mid_edge_form="angle",
        cold_start="linear",
    ):
        if cold_start not in COLD_STARTS:
            raise ValueError(f"cold_start must be one of {COLD_STARTS}, got {cold_start!r}")
        self.cold_start = cold_start
        self.scene = scene
        self.lambda_over_mu = float(lambda_over_mu)
        self.laplacian_weight = float(laplacian_weight)
        self.asap_iterations = int(asap_iterations)
        self.newton_tol = float(newton_tol)
        self.newton_max_iter = int(newton_max_iter)
        self.step_max_m = float(step_max_m)
        self.jump_tol_m = float(jump_tol_m)
        self.max_bisections = int(max_bisections)
        self.line_search_expansions = int(line_search_expansions)
        self.quasi_newton_iterations = int(quasi_newton_iterations)
        self.cold_start_max_iter = int(cold_start_max_iter)
        self._materials: dict[bytes, Material] = {}
        self.model = ShellModel(
            scene.nodes_m,
            scene.faces,
            self._material(np.zeros(len(scene.bar_names))),
            hinge_faces=scene.hinge_faces,
            springs=springs(scene, self.lambda_over_mu),
            tension_field=tension_field,
            tension_field_residual=tension_field_residual,
            mid_edge_form=mid_edge_form,
        )
        self.layer_weight = bool(layer_weight)
        if self.layer_weight:
            m = self.model
            m.load_n = weight.layer_weight_n(m.n, m.faces, m.area, m.material.h)
        self._rest_equilibria: dict[bytes, np.ndarray] = {}
        self._rest_tangents: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        self.rods = np.concatenate(scene.rod_nodes)
        self._rod_dofs = (3 * self.rods[:, None] + np.arange(3)).ravel()
        self._rod_owner = np.concatenate([np.full(len(r), i) for i, r in enumerate(scene.rod_nodes)])
        self.jm = scene.joint_matrix()
        held = np.unique(np.concatenate([np.asarray(scene.fixed_nodes, np.int64), self.rods]))
        self.held = held
        free_v = np.setdiff1d(np.arange(len(scene.nodes_m)), held)
        self.free = np.r_[
            (3 * free_v[:, None] + np.arange(3)).ravel(), 3 * len(scene.nodes_m) + np.arange(self.model.n_edges)
        ]
        self._system = _FreeSystem(self.model.pattern, self.free)
        self._begin()
        self._shift_level = 0
        # Laplacian on the surface: vertices over patch i move with actuator i, held vertices stay
        ns = scene.n_surface
        sp_ = np.asarray(scene.surface_patch)
        fixed_s = np.zeros(ns, bool)
        fixed_s[scene.fixed_nodes[scene.fixed_nodes < ns]] = True
        rows = np.flatnonzero((sp_ >= 0) | fixed_s)
        self._lap_t0 = scene.nodes_m[rows]
        tq = np.zeros((rows.size, 3, scene.n_joints))
        over = sp_[rows] >= 0
        tq[over] = self.jm[sp_[rows][over]]
        self._lap_tq = tq
        self.laplacian = lp.LaplacianDeformer(
            scene.nodes_m[:ns],
            lp.edges_from_cells(scene.faces),
            lp.point_constraints(ns, rows),
            laplacian_weight,
            faces=scene.faces,
        )
        self._plain = self.laplacian.linear_response(self._lap_t0, self._lap_tq)

    #: the constructor's knobs that are the solver's attributes (the model holds the tension field)
    KNOBS = (
        "lambda_over_mu",
        "laplacian_weight",
        "asap_iterations",
        "newton_tol",
        "newton_max_iter",
        "step_max_m",
        "jump_tol_m",
        "max_bisections",
        "line_search_expansions",
        "quasi_newton_iterations",
        "cold_start_max_iter",
        "layer_weight",
        "cold_start",
    )

    def variant(self, **changes) -> ShellSolver:
        """A new solver on the same scene with this one's knobs as they are now (run-time changes
        included) but ``changes`` (constructor keywords): its own model, factorisations and
        caches, so what it solves leaves this one as it was.  TypeError for an unknown knob."""
        knobs = {k: getattr(self, k) for k in self.KNOBS}
        m = self.model
        knobs.update(
            tension_field=m.tension_field,
            tension_field_residual=m.tension_field_residual,
            mid_edge_form=m.mid_edge_form,
        )
        unknown = sorted(set(changes) - set(knobs))
        if unknown:
            raise TypeError(f"not a ShellSolver knob: {', '.join(unknown)}")
        return ShellSolver(self.scene, **{**knobs, **changes})

    # -- pieces -------------------------------------------------------------
    @staticmethod
    def _pressure_key(pressures):
        return np.asarray(pressures, float).tobytes()

    def _material(self, pressures):
        key = self._pressure_key(pressures)
        if key not in self._materials:
            if len(self._materials) > 16:
                self._materials.clear()
            self._materials[key] = material(self.scene, pressures, self.lambda_over_mu)
        return self._materials[key]

    def energy(self, state, pressures):
        """Elastic energy [J] of a state (``ShellModel.state``) with the bars at ``pressures`` [Pa]."""
        self.model.set_material(self._material(pressures))
        return float(self.model.energy(state))

    def rod_targets(self, q):
        """Rod vertex positions (R, 3) [m] for joint positions q (J,)."""
        return self.scene.nodes_m[self.rods] + (self.jm @ np.asarray(q, float))[self._rod_owner]

    def laplacian_surface(self, q, rotate=True):
        """Laplacian deformation of the skin surface (n, 3) [m] (§III.A)."""
        q = np.asarray(q, float)
        a, b = self._plain
        return self.laplacian.deform(
            self._lap_t0 + self._lap_tq @ q,
            rotate=rotate,
            iterations=self.asap_iterations,
            plain_m=(b + np.einsum("ij,j->i", a, q)).reshape(-1, 3),
        )

    def linear_response(self, q0=None):
        """Surface positions as x = b + A q: A (3 n, J) [m/m], b (3 n,) [m] (plain Laplacian,
        or rotations frozen at the solution for q0)."""
        if q0 is None:
            return self._plain[0].copy(), self._plain[1].copy()
        rhs = self.laplacian.rotated_delta_rhs(self.laplacian_surface(q0))
        return self.laplacian.linear_response(self._lap_t0, self._lap_tq, rhs)

    def laplacian_positions(self, q):
        """Every vertex (N, 3) [m]: the Laplacian surface, ghosts at rest, rods at their targets."""
        x = self.scene.nodes_m.copy()
        x[: self.scene.n_surface] = self.laplacian_surface(q)
        x[self.rods] = self.rod_targets(q)
        return x

    def linear_state(self, q, pressures):
        """The shell's linear response to joints q (J,) [m] at its rest equilibrium y0
        (``rest_equilibrium``): y0 + dy with the rods moved by dy_r and K_ff dy_f = -K_fr dy_r
        (K the Hessian at y0; the projected one with the smallest shift that factorises where
        K_ff is not positive definite).  Small-displacement elasticity: no fold, where the
        Laplacian shears each gap strip between two rigidly moved patches.  y0 and the change
        per joint are kept per pressures, so a later cold solve at them assembles and
        factorises nothing for its start."""
        y0, dy = self._rest_tangent(pressures)
        return y0 + dy @ np.asarray(q, float)

    def _rest_tangent(self, pressures):
        """(y0, dy (n_dofs, J)): the rest equilibrium (``rest_equilibrium``) and the state's
        change per joint there (``_tangent``), kept per pressures (the last ``REST_TANGENTS``),
        except where the rest equilibrium under a load was not kept (it did not converge)."""
        key = self._pressure_key(pressures)
        if key in self._rest_tangents:
            return self._rest_tangents[key]
        y0 = self.rest_equilibrium(pressures)
        dy = self._tangent(y0, pressures)
        if not np.any(self.model.load_n) or key in self._rest_equilibria:
            if len(self._rest_tangents) >= self.REST_TANGENTS:
                self._rest_tangents.pop(next(iter(self._rest_tangents)))
            self._rest_tangents[key] = (y0, dy)
        return y0, dy

    def cold_state(self, q, pressures):
        """A cold solve's start at joints q (``cold_start``): ``linear_state``, or the
        Laplacian positions with mid-edge angles 0."""
        if self.cold_start == "linear":
            return self.linear_state(q, pressures)
        return self.model.state(self.laplacian_positions(q))

    def tangent_response(self, state, pressures):
        """A (3 n_surface, J) [m/m]: the surface's change per joint at the equilibrium ``state``,
        dx/dq of the shell linearised there (implicit function theorem on grad E = 0 at the
        free dofs f, the rods r moved by the joints, the clamped border still):

            K_ff dy_f = -K_fr dy_r,   dy_r = (joint matrix of each rod's patch) dq.

        One factorisation of K_ff and J solves.  Where K_ff is not positive definite (a state
        off equilibrium or on a buckle) the projected Hessian with the smallest shift that
        factorises is used instead, as Newton does.  Rows (surface vertex, xyz), as
        ``laplacian_surface``."""
        return self._tangent(state, pressures)[: 3 * self.scene.n_surface]

    def _tangent(self, state, pressures):
        """dy (n_dofs, J): the whole state's change per joint at ``state`` (``tangent_response``)."""
        model = self.model
        model.set_material(self._material(pressures))
        _, k = model.gradient_hessian(np.asarray(state, float))
        J = self.scene.n_joints
        dy_r = self.jm[self._rod_owner].reshape(-1, J)  # (3 R, J)
        rhs = self._rod_load(k, dy_r)
        dy = np.zeros((model.n_dofs, J))
        try:
            dy[self.free] = self._system.solve(k.data, rhs, 0.0)
        except linsolve.NotPositiveDefinite:
            dy[self.free] = self._shifted(model.projected_hessian_data(), -rhs)
        dy[self._rod_dofs] = dy_r
        return dy

    def _rod_load(self, k, dy_r):
        """-K_fr dy_r: the force on the free dofs of the rods moved by dy_r (3 R,) or (3 R, J)
        (one vector: K times dy_r placed at the rod dofs, cheaper than slicing K_fr out of K)."""
        if dy_r.ndim == 1:
            v = np.zeros(k.shape[0])
            v[self._rod_dofs] = dy_r
            return -(k @ v)[self.free]
        return -(k[self.free][:, self._rod_dofs] @ dy_r)

    def reaction_n(self, state, pressures, nodes=None):
        """Sum (3,) [N] of the elastic forces on the held ``nodes`` (default: all rods) at a state."""
        self.model.set_material(self._material(pressures))
        g = self.model.positions(self.model.gradient(state))
        return g[self.rods if nodes is None else nodes].sum(axis=0)

    # -- Newton -------------------------------------------------------------
    def newton(self, x, pressures, tol=None, max_iter=None, force_n=None):
        """Minimise E(y) - force_n . x over the free dofs from the state x (``ShellModel``
        state, or positions (N, 3) with mid-edge angles 0); held vertices stay where x has
        them; force_n (N, 3) [N] external loads (None: none).

        Returns a :class:`NewtonResult`."""
        tol = self.newton_tol if tol is None else float(tol)
        max_iter = self.newton_max_iter if max_iter is None else int(max_iter)
        model = self.model
        model.set_material(self._material(pressures))
        x = np.array(x, float)
        if x.ndim == 2:
            x = model.state(x)
        f_ext = None if force_n is None else np.r_[np.asarray(force_n, float).ravel(), np.zeros(model.n_edges)]

        def total(xx):
            e = model.energy(xx)
            return e if f_ext is None or not np.isfinite(e) else e - linsolve.dot(f_ext, xx)

        energy = total(x)
        if not np.isfinite(energy):
            return NewtonResult(
                x, False, 0, float("inf"), "start has a degenerate triangle or a folded hinge", INADMISSIBLE
            )
        free = self.free
        residual = float("inf")
        projected = 0  # iterations left on the projected Hessian before the exact one is tried again
        for it in range(max_iter + 1):
            if self.should_stop is not None and self.should_stop():
                raise SolveCancelled(f"cancelled after {self._iterations_made} Newton iterations")
            t_part = time.perf_counter()
            g, k = model.gradient_hessian(x, project=projected > 0)
            self._parts_s["assembly"] += time.perf_counter() - t_part
            scale = linsolve.norm(g) if f_ext is None else max(linsolve.norm(g), linsolve.norm(f_ext))
            if f_ext is not None:
                g = g - f_ext
            gf = g[free]
            residual = linsolve.norm(gf) / max(scale, 1e-12)
            if residual <= tol or linsolve.norm(gf) <= self.FORCE_FLOOR_N:
                if projected == 0 and f_ext is None:
                    # the factor holds the exact Hessian of the iterate before x unless a
                    # projected or shifted one was factorised since
                    held = self._system.factorizations if self._exact_factor == self._system.factorizations else None
                    self._converged = _Kept(x.copy(), self._pressure_key(pressures), k, held)
                return NewtonResult(x, True, it, residual, f"converged in {it} Newton iterations", CONVERGED)
            if it == max_iter:
                break
            t_part = time.perf_counter()
            used_projected = projected > 0
            if projected > 0:
                dx = self._shifted(k.data, gf)
                projected -= 1
            else:
                dx = self._direction(x, k.data, gf)
                self._exact_factor = self._system.factorizations if dx is not None else -1
                if dx is None:
                    dx = self._shifted(model.projected_hessian_data(), gf)
                    projected = self.PROJECTED_RUN
                    used_projected = True
            t_search = time.perf_counter()
            self._parts_s["linear_solve"] += t_search - t_part
            band = 1e-12 * max(abs(energy), 1e-30) * len(free)
            xt, et, alpha = self._backtrack(total, x, dx, energy, linsolve.dot(gf, dx), band)
            accepted = xt is not None
            if accepted and alpha == 1.0 and used_projected:
                # the projected model is too stiff where the exact one is not convex: go further
                while alpha < 2.0**self.line_search_expansions:
                    xe = x.copy()
                    xe[free] += 2 * alpha * dx
                    ee = total(xe)
                    if not (np.isfinite(ee) and ee < et):
                        break
                    xt, et, alpha = xe, ee, 2 * alpha
            self._parts_s["line_search"] += time.perf_counter() - t_search
            if not accepted:
                return NewtonResult(
                    x, False, it, residual, f"line search failed after {it} Newton iterations", LINE_SEARCH_FAILED
                )
            x, energy = xt, et
            self._tick()
            if alpha * np.abs(dx).max() < 1e-13:
                g = model.gradient(x) - (0.0 if f_ext is None else f_ext)
                residual = linsolve.norm(g[free]) / max(scale, 1e-12)
                ok = residual <= max(tol, 1e-8)
                return NewtonResult(x, ok, it + 1, residual, "step below 1e-13 m", CONVERGED if ok else STALLED)
        note = f"iteration limit {max_iter} (relative residual {residual:.2g})"
        return NewtonResult(x, False, max_iter, residual, note, ITERATION_LIMIT)

    def _backtrack(self, total, x, dx, energy, slope, band=None):
        """Armijo backtracking on the free dofs from x along dx (halvings, at most 40): (the
        accepted state, its energy, alpha), or (None, None, alpha) where no step lowers
        ``total`` by 1e-4 alpha slope.  A change within ``band`` [J] (round-off; None: none) is
        accepted too."""
        alpha = 1.0
        for _ in range(40):
            xt = x.copy()
            xt[self.free] += alpha * dx
            et = total(xt)
            if np.isfinite(et) and (
                et <= energy + 1e-4 * alpha * slope or (band is not None and abs(et - energy) <= band)
            ):
                return xt, et, alpha
            alpha *= 0.5
        return None, None, alpha

    def _tick(self):
        """One (quasi-)Newton iteration made: counted, and told to ``on_iteration``."""
        self._iterations_made += 1
        if self.on_iteration is not None:
            self.on_iteration(self._iterations_made)

    def quasi_newton(self, x, pressures, tol=None, max_iter=None):
        """L-BFGS on the free dofs from the state x, its initial inverse Hessian the
        factorisation ``self._system`` holds (the Hessian of a nearby equilibrium):
        ``LBFGS_MEMORY`` pairs, pairs with s . y <= 0 dropped, a direction that does not descend
        restarts from the factorisation alone, Armijo backtracking on energies computed with
        their gradients (``energy_gradient``: the accepted trial's is the next iteration's).  Each
        iteration costs that and a back-substitution instead of Newton's assembly and
        factorisation.  Returns a :class:`NewtonResult` (ITERATION_LIMIT: not converged
        within max_iter; LINE_SEARCH_FAILED: no step lowered the energy)."""
        tol = self.newton_tol if tol is None else float(tol)
        max_iter = self.quasi_newton_iterations if max_iter is None else int(max_iter)
        model, free, solve = self.model, self.free, self._system.factor.solve
        model.set_material(self._material(pressures))
        x = np.array(x, float)
        t_part = time.perf_counter()
        energy, g = model.energy_gradient(x)
        self._parts_s["assembly"] += time.perf_counter() - t_part
        if g is None:
            return NewtonResult(
                x, False, 0, float("inf"), "start has a degenerate triangle or a folded hinge", INADMISSIBLE
            )
        pairs = []  # (s, y, 1 / s.y), oldest first
        residual = float("inf")
        for it in range(max_iter + 1):
            if self.should_stop is not None and self.should_stop():
                raise SolveCancelled(f"cancelled after {self._iterations_made} Newton iterations")
            gf = g[free]
            residual = linsolve.norm(gf) / max(linsolve.norm(g), 1e-12)
            if residual <= tol or linsolve.norm(gf) <= self.FORCE_FLOOR_N:
                return NewtonResult(x, True, it, residual, f"converged in {it} quasi-Newton iterations", CONVERGED)
            if it == max_iter:
                break
            t_part = time.perf_counter()
            r, coef = gf.copy(), []
            for sv, yv, rho in reversed(pairs):  # two-loop recursion
                a = rho * linsolve.dot(sv, r)
                r -= a * yv
                coef.append(a)
            r = solve(r)
            for (sv, yv, rho), a in zip(pairs, reversed(coef)):
                r += (a - rho * linsolve.dot(yv, r)) * sv
            dx = -r
            slope = linsolve.dot(gf, dx)
            if slope >= 0:
                pairs.clear()
                dx = -solve(gf)
                slope = linsolve.dot(gf, dx)
            t_search = time.perf_counter()
            self._parts_s["linear_solve"] += t_search - t_part
            trial = {}

            def total(xt, trial=trial):  # a trial's energy, its gradient kept for the next iteration
                trial["e"], trial["g"] = model.energy_gradient(xt)
                return trial["e"]

            xt, et, _ = self._backtrack(total, x, dx, energy, slope)
            self._parts_s["line_search"] += time.perf_counter() - t_search
            if xt is None:
                note = f"line search failed after {it} quasi-Newton iterations"
                return NewtonResult(x, False, it, residual, note, LINE_SEARCH_FAILED)
            gt = trial["g"]
            sv, yv = xt[free] - x[free], gt[free] - gf
            sy = linsolve.dot(sv, yv)
            if sy > 0:
                pairs = (pairs + [(sv, yv, 1.0 / sy)])[-self.LBFGS_MEMORY :]
            x, energy, g = xt, et, gt
            self._tick()
        note = f"quasi-Newton iteration limit {max_iter} (relative residual {residual:.2g})"
        return NewtonResult(x, False, max_iter, residual, note, ITERATION_LIMIT)

    def _tangent_start(self, x, qa, qb, pressures):
        """The equilibrium x at joints qa moved to qb by its tangent (``tangent_response`` for
        this one change of the rods), the kept Hessian factorised in ``self._system``; None
        unless x is the last converged solve's state at these pressures (whether the moved
        state is admissible is :meth:`quasi_newton`'s first check).  The Hessian kept is x's own
        after a Newton solve, after a quasi-Newton one that of the equilibrium the step started
        from; its factorisation is reused where the factor still holds it (after Newton: that
        of the last iterate before x, which differs from x's by the last step, second order)."""
        kept = self._converged
        if kept is None or kept.pressure_key != self._pressure_key(pressures) or not np.array_equal(kept.state, x):
            return None
        k = kept.hessian
        dy_r = (self.jm @ (np.asarray(qb) - np.asarray(qa)))[self._rod_owner].ravel()
        t_part = time.perf_counter()
        if kept.factorization != self._system.factorizations:
            try:
                self._system.factorize(k.data)
            except linsolve.NotPositiveDefinite:
                return None
            self._converged = kept._replace(factorization=self._system.factorizations)
        moved = np.array(x, float)
        moved[self.free] += self._system.factor.solve(self._rod_load(k, dy_r))
        moved[self._rod_dofs] += dy_r
        self._parts_s["linear_solve"] += time.perf_counter() - t_part
        return moved

    def _step(self, x, qa, qb, pressures, tol, max_iter, quasi):
        """One converged load step from the equilibrium x at qa to qb (a NewtonResult): with
        ``quasi`` (the first step of a path: where the caller's state is), from the last
        converged solve's state and no joint changing by more than ``QUASI_NEWTON_STEP_M``,
        its tangent and up to ``quasi_newton_iterations`` of :meth:`quasi_newton`, then Newton
        from where that got; otherwise, or where the tangent folds a triangle or a hinge, Newton
        from the Laplacian's prediction.  A budgeted step (max_iter) is Newton's alone."""
        start = None
        small = float(np.max(np.abs(np.asarray(qb) - np.asarray(qa)), initial=0.0)) <= self.QUASI_NEWTON_STEP_M
        if quasi and max_iter is None and self.quasi_newton_iterations > 0 and small:
            start = self._tangent_start(x, qa, qb, pressures)
        lbfgs = None if start is None else self.quasi_newton(start, pressures, tol)
        if lbfgs is None or lbfgs.status == INADMISSIBLE:
            return self.newton(self.predicted_state(x, qa, qb), pressures, tol, max_iter)
        if lbfgs.converged:
            # the next small step starts from here with the Hessian of the equilibrium next to it
            self._converged = self._converged._replace(state=lbfgs.state.copy())
            return lbfgs
        rest = self.newton(lbfgs.state, pressures, tol)
        return rest._replace(iterations=lbfgs.iterations + rest.iterations)

    def _direction(self, x, k_data, gf):
        """Newton direction with the exact Hessian, None where it is not positive definite
        on the free dofs."""
        try:
            return -self._system.solve(k_data, gf, 0.0)
        except linsolve.NotPositiveDefinite:
            return None

    def _shifted(self, k_data, gf):
        """Direction with a positive semidefinite Hessian (the projected one) and the
        smallest Levenberg-Marquardt shift that factorises."""
        levels = self.SHIFTS
        start = max(0, self._shift_level - 1)
        for lvl in range(start, len(levels)):
            try:
                dx = -self._system.solve(k_data, gf, levels[lvl])
            except linsolve.NotPositiveDefinite:
                continue
            self._shift_level = lvl
            return dx
        raise FloatingPointError("shell stiffness could not be made positive definite")

    # -- solves -------------------------------------------------------------
    def _begin(self):
        """A solve starts: its Newton iteration count and part times from 0."""
        self._iterations_made = 0
        self._parts_s = dict.fromkeys(self.NEWTON_PARTS, 0.0)

    def _with_parts(self, rep: ShellReport) -> ShellReport:
        rep.stage_times_s.update({f"newton.{k}": v for k, v in self._parts_s.items()})
        return rep

    def _newton_report(self, result: NewtonResult, reason: str, times: dict) -> ShellReport:
        """The report of one Newton solve (a budgeted pass: converged or not, the flags say which)."""
        x = result.state
        rep = ShellReport(
            self.model.positions(x),
            x,
            result.converged,
            result.iterations,
            result.residual,
            reason + result.note,
            times,
            iteration_limit=result.status == ITERATION_LIMIT,
        )
        return self._with_parts(rep)

    def solve(self, q, pressures, start=None, tol=None, max_iter=None, fallback=None):
        """Equilibrium at joints q (J,) [m] (from rest) and bar pressures (B,) [Pa].

        start: None (cold: Newton from the cold start, ``cold_state``, for up to
        ``cold_start_max_iter`` iterations, continuation from rest if that fails or the
        start folds a hinge) or (q0, y0): a converged state (``ShellReport.state``) to
        continue from along the load path.  max_iter: Newton iterations per solve (a
        budgeted pass from an admissible cold start returns its last iterate).  A
        budgeted pass whose cold start folds a hinge has no pass to make: it runs
        ``max_iter`` iterations from ``fallback`` (q0, y0), a state reached before, moved to q
        (as :meth:`relax`), else the continuation from rest, each step converged (a budget
        per step stalls on the first).
        A continuation that stops part way returns the last equilibrium it reached with
        ``converged`` False: never a silent answer.
        """
        q = np.asarray(q, float)
        self._begin()
        times, t0 = {}, time.perf_counter()
        if start is None:
            x0 = self.cold_state(q, pressures)
            times[f"{self.cold_start}_start"] = time.perf_counter() - t0
            t1 = time.perf_counter()
            budget = self.cold_start_max_iter if max_iter is None else max_iter
            result = self.newton(x0, pressures, tol, budget)
            times["shell"] = time.perf_counter() - t1
            started = result.status != INADMISSIBLE  # the cold start was admissible
            name = "linear" if self.cold_start == "linear" else "Laplacian"
            if result.converged or (max_iter is not None and started):
                # a budgeted pass returns its last iterate, converged or not (the flags say which)
                return self._newton_report(result, f"{name} start; ", times)
            if max_iter is not None and fallback is not None:
                t1 = time.perf_counter()
                q0, y0 = fallback
                relaxed = self.newton(self.predicted_state(y0, q0, q), pressures, tol, max_iter)
                if relaxed.status != INADMISSIBLE:
                    times["shell"] += time.perf_counter() - t1
                    return self._newton_report(
                        relaxed, f"the {name} start: {result.note}; from the nearest state reached before; ", times
                    )
            rep = self.continuation(np.zeros_like(q), self.rest_equilibrium(pressures, tol), q, pressures, tol)
            rep.reason = f"from the {name} start: {result.note}; continuation from rest: " + rep.reason
            rep.iterations += result.iterations
            rep.stage_times_s = {**times, "continuation": rep.stage_times_s["continuation"]}
            return self._with_parts(rep)
        q0, x0 = start
        rep = self.continuation(np.asarray(q0, float), np.asarray(x0, float), q, pressures, tol, max_iter)
        return self._with_parts(rep)

    def rest_equilibrium(self, pressures, tol=None):
        """The state at rest joints (q = 0) where the load path from rest starts: the rest state,
        or under a load (``ShellModel.load_n``, the layers' weight) the equilibrium Newton reaches
        from it (kept per pressures; the rest state itself, not kept, if Newton does not converge
        within ``cold_start_max_iter``: the path's first step then carries the settling)."""
        if not np.any(self.model.load_n):
            return self.model.rest_state
        key = self._pressure_key(pressures)
        if key not in self._rest_equilibria:
            r = self.newton(self.model.rest_state, pressures, tol, self.cold_start_max_iter)
            if not r.converged:  # not kept: a later call (a higher limit) may settle it
                return self.model.rest_state
            self._rest_equilibria[key] = r.state
        return self._rest_equilibria[key]

    def predicted_state(self, x, qa, qb):
        """The state x (at joints qa) moved to joints qb by the Laplacian's linear response
        (surface positions + a (qb - qa)), rods at their targets: a load step's start."""
        pred = np.array(x, float)
        pos = pred[: 3 * len(self.scene.nodes_m)].reshape(-1, 3)  # a view into pred
        a, _ = self._plain
        pos[: self.scene.n_surface] += np.einsum("ij,j->i", a, np.asarray(qb) - np.asarray(qa)).reshape(-1, 3)
        pos[self.rods] = self.rod_targets(qb)
        return pred

    def relax(self, q0, x0, q1, pressures, max_iter, tol=None):
        """``max_iter`` Newton iterations at joints q1 from the state x0 the skin had at q0
        (moved there by ``predicted_state``): a skin that settles from where it was, for a
        budget, converged or not (the report says which).  A start that folds a hinge or
        degenerates a triangle falls back to the budgeted pass from the cold start."""
        t0 = time.perf_counter()
        q1 = np.asarray(q1, float)
        self._begin()
        result = self.newton(self.predicted_state(x0, q0, q1), pressures, tol, max_iter)
        if result.status == INADMISSIBLE:
            rep = self.solve(q1, pressures, tol=tol, max_iter=max_iter)
            rep.reason = f"from the last state: {result.note}; " + rep.reason
            return rep
        return self._newton_report(result, "from the last state; ", {"shell": time.perf_counter() - t0})

    def continuation(self, q0, x0, q1, pressures, tol=None, max_iter=None):
        """Follow the equilibrium from (q0, state x0) to q1 in steps of at most step_max_m per joint."""
        t0 = time.perf_counter()
        span = float(np.max(np.abs(q1 - q0))) if q1.size else 0.0
        n_steps = max(1, int(np.ceil(span / self.step_max_m - 1e-9)))
        x, s, total_it, jumps = np.array(x0, float), 0.0, 0, []
        ds = 1.0 / n_steps
        steps, note, ok, res = 0, "", True, 0.0
        ns = self.scene.n_surface
        while s < 1.0 - 1e-12:
            ds = min(ds, 1.0 - s)
            prev_excess, jumped = None, False
            for bis in range(self.max_bisections + 1):
                qa, qb = q0 + s * (q1 - q0), q0 + (s + ds) * (q1 - q0)
                xn, ok, it, res, note, _ = self._step(x, qa, qb, pressures, tol, max_iter, quasi=steps == 0)
                total_it += it
                rod_move = float(np.linalg.norm((self.jm @ (qb - qa)), axis=1).max()) if qb.size else 0.0
                move = np.linalg.norm(self.model.positions(xn)[:ns] - self.model.positions(x)[:ns], axis=1)
                excess = float(move.max()) - rod_move
                if ok and prev_excess is not None and excess > self.SMOOTH_RATIO * prev_excess:
                    jumped = True  # halving the step did not halve the motion: not a smooth path
                    break
                if ok and excess <= self.jump_tol_m:
                    break
                if ok:
                    prev_excess = excess
                if bis == self.max_bisections:
                    jumped = ok
                    break
                ds *= 0.5
            if not ok:
                return ShellReport(
                    self.model.positions(x),
                    x,
                    False,
                    total_it,
                    res,
                    f"continuation stopped at {s:.3f} of the path: {note}",
                    {"continuation": time.perf_counter() - t0},
                    steps,
                    jumps,
                    constraints_met=False,
                )
            if jumped:
                jumps.append((s + ds, excess, int(np.argmax(move))))
            x, s, steps = xn, s + ds, steps + 1
            ds = min(2 * ds, 1.0 / n_steps)
        reason = f"continuation in {steps} steps, {total_it} Newton iterations"
        if jumps:
            worst = max(jumps, key=lambda j: j[1])
            reason += (
                f"; the skin jumps (snap-through, a buckle or wrinkle) {len(jumps)} time(s) along the path, "
                "the largest "
                f"{worst[1] * 1e3:.1f} mm beyond the rods' motion at vertex {worst[2]} "
                f"({worst[0]:.2f} of the way)"
            )
        return ShellReport(
            self.model.positions(x),
            x,
            True,
            total_it,
            res,
            reason,
            {"continuation": time.perf_counter() - t0},
            steps,
            jumps,
        )
