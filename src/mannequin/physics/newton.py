"""Static equilibrium by Newton's method with an inversion-safe line search.

Minimises  Pi(x) = E(x) - f_ext . x  over the free nodes, E from a
``neohookean.TetModel``, with Dirichlet nodes driven to their targets.

* Dirichlet targets are reached inside the Newton steps: the step moves the
  constrained nodes by their remaining gap and the free nodes by the linear
  response  K_ff dx_f = -g_f - K_fc gap.
* Backtracking line search: a trial point is accepted only if every element
  keeps J > 0 (energy finite), and, once the constraints are met, if the
  Armijo condition holds.  An inverted configuration is therefore never
  accepted.
* Load stepping: the Dirichlet gap is applied in ``load_steps`` equal
  increments; an increment whose line search cannot keep J > 0 is halved
  (up to ``max_halvings`` times).
* An inverted start (some J <= 0 in x0) is recovered from by restarting from
  the rest configuration with load stepping; the result says so in ``reason``.
* An indefinite stiffness (compressed or stretched thin skin: the neo-Hookean
  twist modes) is made definite (``definiteness="element"``, the default) by the smallest fraction theta in 0.01 .. 1 of
  the element-local correction ``neohookean.definiteness_correction`` (it
  lifts the three twist modes of an element block that has negative ones, all
  modes of an element with stretched volume), then, if needed, by a
  Levenberg-Marquardt shift K + tau mean(diag K) I, tau in 1e-4 .. 10; the
  first level tried is one below the level that worked in the previous
  iteration; ``definiteness="uniform"`` is the Levenberg-Marquardt ladder alone.
  ``neohookean.hessian`` also offers per-element eigen-projection,
  slower (batched eigh).
* Assembly into a fixed pattern: ``FreeSystem`` (cached per mesh and free dof
  set) assembles the lower triangle of K_ff straight from the element blocks
  and keeps the sparse Cholesky's symbolic analysis, so an iteration costs one
  element-block evaluation, one bincount and a numeric factorisation.
* Near equilibrium the energy change of a Newton step can fall below the
  round-off of the total energy (the small-strain terms cancel to eps mu per
  element); a full step whose energy change is within that band is accepted
  if it lowers the force residual.

The residual reported is the relative force imbalance
||g_free|| / max(||f_elastic|| (incl. reactions), ||f_ext||, round-off floor),
dimensionless.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from . import linsolve
from . import neohookean as nh


@dataclass
class NewtonResult:
    """Outcome of ``solve_static``: positions x (N, 3) [m] and convergence report."""

    x: np.ndarray
    converged: bool
    iterations: int
    residual: float
    reason: str
    load_steps: int = 0
    energy_j: float = float("nan")
    #: per accepted step: relative residual before it, step length alpha, min J after it
    history: list = field(default_factory=list)
    #: stopped by ``max_iter`` (not by a failure); every Dirichlet target reached at the end
    iteration_limit: bool = False
    constraints_met: bool = True


def _objective(model, x, f_ext):
    return _objective_and_min_j(model, x, f_ext)[0]


def _objective_and_min_j(model, x, f_ext):
    e, min_j = nh.energy_and_min_jacobian(model, x)
    if f_ext is not None and np.isfinite(e):
        e -= float(np.sum(f_ext * x))
    return e, min_j


def _gradient(model, x, f_ext):
    f = nh.forces(model, x)
    g = -f
    if f_ext is not None:
        g = g - f_ext
    return g, f


#: round-off band of the total energy, relative to it, and per element in units of eps W mu
#: sqrt(T): the small-strain terms mu (I1 - 3) / 2 - mu log J cancel to eps mu per element,
#: summed with random signs (measured 7e-14 J on a 0.004 J sheet where W mu sums to ~1 J)
_ENERGY_NOISE = 1e-11
_ENERGY_NOISE_PER_ELEMENT = 64.0

#: (fraction theta of the element definiteness correction, Levenberg-Marquardt tau) tried in
#: order until K_ff + theta C + tau mean(diag K) I factorises (C: neohookean.definiteness_correction)
_LM_TAUS = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)
_ATTEMPTS = {
    "element": ((0.0, 0.0), (0.01, 0.0), (0.1, 0.0), (1.0, 0.0)) + tuple((1.0, t) for t in _LM_TAUS),
    "uniform": ((0.0, 0.0),) + tuple((0.0, t) for t in _LM_TAUS),
}


class FreeSystem:
    """Free-free stiffness K_ff of one mesh for one set of free dofs, in a fixed pattern.

    The lower triangle of K_ff is assembled straight from the element blocks
    (T, 3k, 3k) into CSC order by one bincount over precomputed slots, and
    the symbolic analysis of that pattern is done once
    (``linsolve.SpdFactor``): a Newton iteration only refactorises numerically.
    ``coupling`` is K_fc dx_c, the free rows of K times the constrained part of dx,
    computed element by element on the elements that touch a constrained dof.
    """

    def __init__(self, model, fdof):
        n = model.n_dof
        self.fdof = np.asarray(fdof, dtype=np.int64)
        nf = self.fdof.size
        pos = np.full(n, -1, dtype=np.int64)
        pos[self.fdof] = np.arange(nf)
        fr = pos[np.repeat(np.arange(n), np.diff(model.csr_indptr))]
        fc = pos[model.csr_indices]
        keep = np.flatnonzero((fr >= 0) & (fc >= 0) & (fr >= fc))
        order = np.argsort(fc[keep] * nf + fr[keep], kind="stable")  # CSC: by column, then row
        kept = keep[order]
        nnz = kept.size
        to_low = np.full(model.csr_indices.size, nnz, dtype=np.int64)  # nnz: dropped entries
        to_low[kept] = np.arange(nnz)
        # int32 halves the largest array here (T x 144 slots: 111 MB per system on the standard skin)
        self.slot = to_low[model.csr_slot].astype(np.int32 if nnz < 2**31 - 1 else np.int64)
        self.nnz = nnz
        rows, cols = fr[kept], fc[kept]
        indptr = np.zeros(nf + 1, dtype=np.int64)
        np.cumsum(np.bincount(cols, minlength=nf), out=indptr[1:])
        self.pattern = sp.csc_matrix((np.ones(nnz), rows, indptr), shape=(nf, nf))
        self.diag = np.flatnonzero(rows == cols)
        self.factor = linsolve.SpdFactor(self.pattern) if nf else None
        self._nk = 3 * model.tets.shape[1]  # dofs per element
        dof_e = (3 * model.tets[:, :, None] + np.arange(3)).reshape(-1, self._nk)
        constrained = pos < 0
        self._dof_e = dof_e
        self._touches = constrained[dof_e].any(axis=1)  # element has a constrained dof
        self._ctets = np.flatnonzero(self._touches)
        self._n = n
        self.pardiso = linsolve.USE_PARDISO  # backend the factor was built with

    def assemble(self, element_blocks):
        """Lower-triangle CSC values (nnz,) of K_ff from element blocks (T, 3k, 3k)."""
        return np.bincount(self.slot, weights=element_blocks.reshape(-1), minlength=self.nnz + 1)[: self.nnz]

    def assemble_elements(self, elements, blocks):
        """Lower-triangle CSC values of the stiffness of ``blocks`` (m, 3k, 3k) on ``elements`` (m,)."""
        slots = self.slot.reshape(-1, self._nk**2)[elements]
        return np.bincount(slots.ravel(), weights=blocks.reshape(-1), minlength=self.nnz + 1)[: self.nnz]

    def coupling(self, element_blocks, dx, elements=None):
        """(K dx_c)[fdof] (nf,) for the constrained part dx_c of dx (3 N,) (free entries ignored).

        element_blocks: (T, 3k, 3k) for every element, or (m, 3k, 3k) for ``elements`` (m,).
        """
        if elements is None:
            sel, blocks = self._ctets, element_blocks[self._ctets]
        else:
            touch = self._touches[elements]
            sel, blocks = np.asarray(elements)[touch], element_blocks[touch]
        if sel.size == 0:
            return np.zeros(self.fdof.size)
        dxc = np.asarray(dx, dtype=float).reshape(-1).copy()
        dxc[self.fdof] = 0.0
        dof_e = self._dof_e[sel]
        y = np.einsum("tij,tj->ti", blocks, dxc[dof_e])
        return np.bincount(dof_e.ravel(), weights=y.ravel(), minlength=self._n)[self.fdof]


_SYSTEMS: list[tuple] = []  # (tets array, fdof, FreeSystem, lock), most recent first
_SYSTEMS_LOCK = threading.Lock()
_MAX_SYSTEMS = 8


@contextmanager
def free_system(model, fdof):
    """FreeSystem for ``model``'s mesh and free dofs, held for the caller's ``with`` block.

    Cached across calls (the pattern does not depend on the material), so the
    coupling loop and repeated predictions reuse the symbolic factorisation.
    A cached system in use by another thread is not shared: a private one is built.
    """
    fdof = np.asarray(fdof, dtype=np.int64)
    hit = None
    with _SYSTEMS_LOCK:
        for i, (tets, f, system, lock) in enumerate(_SYSTEMS):
            if (
                tets is model.tets
                and np.array_equal(f, fdof)
                and system.pardiso == linsolve.USE_PARDISO
                and lock.acquire(blocking=False)
            ):
                hit = system, lock
                _SYSTEMS.insert(0, _SYSTEMS.pop(i))
                break
    if hit is None:
        hit = FreeSystem(model, fdof), threading.Lock()
        hit[1].acquire()
        with _SYSTEMS_LOCK:
            _SYSTEMS.insert(0, (model.tets, fdof.copy(), *hit))
            del _SYSTEMS[_MAX_SYSTEMS:]
    try:
        yield hit[0]
    finally:
        hit[1].release()


def solve_static(
    model,
    x0,
    fixed_nodes=(),
    fixed_targets_m=None,
    external_force_n=None,
    load_steps=1,
    max_iter=50,
    tol=1e-8,
    max_halvings=6,
    armijo=1e-4,
    definiteness="element",
    fixed_dofs=(),
    fixed_dof_targets_m=None,
    step_tol=None,
    chord_below=0.0,
):
    """Solve for equilibrium; returns a NewtonResult (never raises on non-convergence).

    model: neohookean.TetModel; x0: (N, 3) initial positions [m];
    fixed_nodes: (k,) node indices with Dirichlet conditions; fixed_targets_m:
    (k, 3) their final positions [m] (default: their x0 positions);
    external_force_n: (N, 3) dead loads [N] or None; load_steps: number of
    equal increments of the Dirichlet gap; max_iter: Newton iterations allowed
    in total; tol: relative residual for convergence; step_tol: the residual that ends
    a load step before the last (default tol; only the final state must be
    converged, a looser value skips Newton iterations on the way); chord_below: below
    this residual (with the constraints met) a step reuses the last factorised
    stiffness (a chord step: gradient and solve only, no assembly or
    factorisation) for as long as each one at least halves the residual; 0 = always
    full Newton.  fixed_dofs: extra
    single-component constraints as flat indices 3 node + axis, with targets
    fixed_dof_targets_m (default: x0 values), e.g. for sliding boundaries.
    Nodes not used by any element are held where x0 puts them.
    definiteness: how an indefinite K_ff is made definite, "element" (the
    element-local correction, then Levenberg-Marquardt; fewer iterations) or
    "uniform" (Levenberg-Marquardt alone from tau = 0 at every iteration:
    heavily damped steps, which the partitioned coupling's short sub-solves
    with large Dirichlet gaps rely on).
    """
    x0 = np.asarray(x0, dtype=float)
    n = x0.shape[0]
    if x0.shape != model.rest_m.shape:
        raise ValueError(f"x0 must have shape {model.rest_m.shape}, got {x0.shape}")
    if not np.all(np.isfinite(x0)):
        raise ValueError("x0 contains NaN or inf")
    fixed_nodes = np.asarray(fixed_nodes, dtype=np.int64).ravel()
    targets = x0[fixed_nodes].copy() if fixed_targets_m is None else np.asarray(fixed_targets_m, float)
    if targets.shape != (fixed_nodes.size, 3):
        raise ValueError(f"fixed_targets_m must be ({fixed_nodes.size}, 3), got {targets.shape}")
    fixed_dofs = np.asarray(fixed_dofs, dtype=np.int64).ravel()
    dof_targets = (
        x0.ravel()[fixed_dofs].copy() if fixed_dof_targets_m is None else np.asarray(fixed_dof_targets_m, float).ravel()
    )
    if dof_targets.shape != fixed_dofs.shape:
        raise ValueError("fixed_dof_targets_m must match fixed_dofs in length")
    if load_steps < 1 or max_iter < 1:
        raise ValueError("load_steps and max_iter must be >= 1")
    if definiteness not in _ATTEMPTS:
        raise ValueError(f"definiteness must be one of {sorted(_ATTEMPTS)}, got {definiteness!r}")
    f_ext = None if external_force_n is None else np.asarray(external_force_n, float)

    used = np.zeros(n, bool)
    used[model.tets.ravel()] = True
    cdof = np.concatenate([(3 * fixed_nodes[:, None] + np.arange(3)).ravel(), fixed_dofs])
    targets = np.concatenate([targets.ravel(), dof_targets])
    cdof, first = np.unique(cdof, return_index=True)
    targets = targets[first]
    is_free = np.repeat(used, 3)
    is_free[cdof] = False
    fdof = np.flatnonzero(is_free)
    step_tol = tol if step_tol is None else max(float(step_tol), tol)
    with free_system(model, fdof) as system:
        return _iterate(
            model,
            x0,
            used,
            cdof,
            targets,
            fdof,
            system,
            f_ext,
            load_steps,
            max_iter,
            tol,
            max_halvings,
            armijo,
            definiteness,
            step_tol,
            float(chord_below),
        )


def _iterate(
    model,
    x0,
    used,
    cdof,
    targets,
    fdof,
    system,
    f_ext,
    load_steps,
    max_iter,
    tol,
    max_halvings,
    armijo,
    definiteness,
    step_tol,
    chord_below,
):
    """The load-stepped Newton loop of ``solve_static`` (arguments validated there)."""
    n = x0.shape[0]
    notes = []
    x = x0.copy()
    if not np.isfinite(_objective(model, x, f_ext)):
        n_inv = int(np.sum(nh.jacobians(model, x) <= 0))
        notes.append(f"initial state had {n_inv} inverted elements; restarted from rest")
        x = model.rest_m.copy()
        x[~used] = x0[~used]
        load_steps = max(load_steps, 4)
    start = x.ravel()[cdof].copy()

    # floor of the residual scale: the force of a 1e-4 strain over the body's size,
    # so that an unloaded body at rest is judged against a meaningful force, not 0/0
    length = float(np.ptp(model.rest_m[used], axis=0).max())
    force_floor = 1e-4 * float(np.mean(model.mu_pa)) * length**2
    noise_j = (
        _ENERGY_NOISE_PER_ELEMENT
        * np.finfo(float).eps
        * np.sqrt(model.tets.shape[0])
        * float(np.sum(model.volume_m3 * model.mu_pa))
    )
    history = []
    iters = 0
    residual = np.inf
    frac, dfrac, halvings, steps_done = 0.0, 1.0 / load_steps, 0, 0
    attempts = _ATTEMPTS[definiteness]
    level = 0  # index in attempts of the last stiffness modification that factorised
    factored = False  # system.factor holds a usable factorisation (for chord steps)
    chord_residual = None  # residual before the last chord step (None: last step was full Newton)
    while frac < 1.0 - 1e-12:
        step_to = min(1.0, frac + dfrac)
        goal = targets.copy() if step_to >= 1.0 else start + step_to * (targets - start)
        x_saved, e_x = x.copy(), None
        ok, why = False, ""
        while True:
            g, f_el = _gradient(model, x, f_ext)
            scale = max(linsolve.norm(f_el), force_floor, 0.0 if f_ext is None else linsolve.norm(f_ext))
            gap = goal - x.ravel()[cdof]
            gap_norm = linsolve.norm(gap)
            residual = linsolve.norm(g.ravel()[fdof]) / scale
            if gap_norm == 0.0 and residual < (tol if step_to >= 1.0 else step_tol):
                ok = True
                break
            if iters >= max_iter:
                why = f"iteration limit {max_iter} reached with residual {residual:.3g}"
                break
            iters += 1
            dx = np.zeros(3 * n)
            dx[cdof] = gap
            step = None if fdof.size else np.zeros(0)  # nothing free: only the gap moves
            chord = (
                step is None
                and factored
                and gap_norm == 0.0
                and residual < chord_below
                and (chord_residual is None or residual < 0.5 * chord_residual)
            )
            chord_residual = residual if chord else None
            if chord:  # the factor is SPD, so -K^-1 g is a descent direction
                step = system.factor.solve(-g.ravel()[fdof])
            elif step is None:
                # start one level below the level that worked last time: the failed attempts
                # cost a (partial) factorisation each, and the level changes slowly
                step, level, diag_max = _newton_step(
                    model,
                    x,
                    g.ravel()[fdof],
                    dx,
                    gap_norm,
                    system,
                    attempts,
                    max(level - 1, 0) if definiteness == "element" else 0,
                )
                factored = step is not None
                if step is None:  # nothing factorised: a scaled gradient step
                    step = -g.ravel()[fdof] / max(diag_max, 1e-30)
            dx[fdof] = step
            dx = dx.reshape(n, 3)
            if gap_norm == 0.0 and np.abs(step).max(initial=0.0) < 1e-13 * length:
                ok = True  # Newton step at round-off level: nothing left to gain
                break
            e0 = _objective(model, x, f_ext) if e_x is None else e_x
            slope = float(np.sum(g * dx))
            alpha, accepted = 1.0, False
            for _ in range(30):
                xt = x + alpha * dx
                et, min_j = _objective_and_min_j(model, xt, f_ext)
                if np.isfinite(et) and (gap_norm > 0 or et <= e0 + armijo * alpha * slope + 1e-13 * abs(e0)):
                    accepted = True
                    break
                if (
                    np.isfinite(et)
                    and alpha == 1.0
                    and abs(et - e0) <= max(_ENERGY_NOISE * abs(e0), noise_j)
                    and linsolve.norm(_gradient(model, xt, f_ext)[0].ravel()[fdof]) < linsolve.norm(g.ravel()[fdof])
                ):
                    # energy change within its round-off (sums of small strain energies):
                    # the full Newton step is judged by the force residual instead
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted and chord:
                chord_residual = 0.0  # no chord step next time: a full Newton step
                iters -= 1
                continue
            if not accepted:
                why = "line search found no admissible (J > 0) decreasing step"
                break
            x, e_x = xt, et  # e_x: objective at x, reused as the next line search's e0
            if gap_norm > 0 and alpha == 1.0:
                x.reshape(-1)[cdof] = goal  # exact constraint values, no round-off gap
                e_x, min_j = _objective_and_min_j(model, x, f_ext)
            history.append({"residual": residual, "alpha": alpha, "min_j": min_j, "chord": chord})
        if ok:
            frac, steps_done = step_to, steps_done + 1
            continue
        if why.startswith("line search") and halvings < max_halvings:
            x, dfrac, halvings = x_saved, dfrac / 2.0, halvings + 1
            continue
        notes.append(f"{why} at load fraction {step_to:.3g}")
        return NewtonResult(
            x,
            False,
            iters,
            float(residual),
            "; ".join(notes),
            steps_done,
            _objective(model, x, f_ext),
            history,
            why.startswith("iteration limit"),
            bool(np.array_equal(x.ravel()[cdof], targets)),
        )
    notes.append(f"converged in {iters} iterations")
    return NewtonResult(
        x, True, iters, float(residual), "; ".join(notes), steps_done, _objective(model, x, f_ext), history
    )


def _newton_step(model, x, g_free, dx, gap_norm, system, attempts, first):
    """(step on the free dofs or None, level tried last, max diag K_ff) of one Newton iteration.

    dx: (3 N,) with the constrained dofs' gap set.  An indefinite stiffness (compressed
    or stretched thin skin) gets the smallest fraction theta of the element-local
    correction that makes every element block PSD, then, if still not definite, a
    Levenberg-Marquardt shift tau mean(diag K) I; ``attempts`` lists (theta, tau),
    tried from index ``first``.  The correction is a stiffness, so it enters the gap
    coupling K_fc gap as well: a rigid motion of the constrained nodes then still
    moves the free ones rigidly.
    """
    ke = nh.element_hessians(model, x)
    k_exact = system.assemble(ke)
    rhs_exact = -g_free - system.coupling(ke, dx)
    dmean = float(np.mean(k_exact[system.diag]))
    k_corr = r_corr = None
    level = first
    for level, (theta, tau) in enumerate(attempts):
        if level < first:
            continue
        if theta > 0.0 and k_corr is None:
            corr = nh.definiteness_correction(model, x)
            k_corr = system.assemble_elements(*corr)
            r_corr = system.coupling(corr[1], dx, corr[0]) if gap_norm > 0 else 0.0
        k_ff = k_exact if theta == 0.0 else k_exact + theta * k_corr
        rhs = rhs_exact if theta == 0.0 else rhs_exact - theta * r_corr
        if tau > 0.0:
            k_ff = k_ff.copy()
            k_ff[system.diag] += tau * dmean
        try:
            cand = system.factor.factorize(k_ff).solve(rhs)
        except linsolve.NotPositiveDefinite:
            continue
        if np.all(np.isfinite(cand)) and (gap_norm > 0 or linsolve.dot(cand, g_free) < 0):
            return cand, level, float(k_exact[system.diag].max())
    return None, level, float(k_exact[system.diag].max())
