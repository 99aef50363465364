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
* An indefinite stiffness (e.g. compressed thin skin) is shifted,
  K + tau mean(diag K) I with the smallest tau in 1e-4 .. 10 that makes the
  Cholesky factorisation succeed (Levenberg-Marquardt); ``neohookean.hessian``
  also offers per-element PSD projection, slower here (batched eigh).

The residual reported is the relative force imbalance
||g_free|| / max(||f_elastic|| (incl. reactions), ||f_ext||, round-off floor),
dimensionless.
"""

from __future__ import annotations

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


def _objective(model, x, f_ext):
    e = nh.energy(model, x)
    if f_ext is not None and np.isfinite(e):
        e -= float(np.sum(f_ext * x))
    return e


def _gradient(model, x, f_ext):
    f = nh.forces(model, x)
    g = -f
    if f_ext is not None:
        g = g - f_ext
    return g, f


def solve_static(model, x0, fixed_nodes=(), fixed_targets_m=None, external_force_n=None,
                 load_steps=1, max_iter=50, tol=1e-8, max_halvings=6, armijo=1e-4,
                 fixed_dofs=(), fixed_dof_targets_m=None):
    """Solve for equilibrium; returns a NewtonResult (never raises on non-convergence).

    model: neohookean.TetModel; x0: (N, 3) initial positions [m];
    fixed_nodes: (k,) node indices with Dirichlet conditions; fixed_targets_m:
    (k, 3) their final positions [m] (default: their x0 positions);
    external_force_n: (N, 3) dead loads [N] or None; load_steps: number of
    equal increments of the Dirichlet gap; max_iter: Newton iterations allowed
    in total; tol: relative residual for convergence.  fixed_dofs: extra
    single-component constraints as flat indices 3 node + axis, with targets
    fixed_dof_targets_m (default: x0 values), e.g. for sliding boundaries.
    Nodes not used by any element are held where x0 puts them.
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
    dof_targets = (x0.ravel()[fixed_dofs].copy() if fixed_dof_targets_m is None
                   else np.asarray(fixed_dof_targets_m, float).ravel())
    if dof_targets.shape != fixed_dofs.shape:
        raise ValueError("fixed_dof_targets_m must match fixed_dofs in length")
    if load_steps < 1 or max_iter < 1:
        raise ValueError("load_steps and max_iter must be >= 1")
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
    history = []
    iters = 0
    residual = np.inf
    frac, dfrac, halvings, steps_done = 0.0, 1.0 / load_steps, 0, 0
    while frac < 1.0 - 1e-12:
        step_to = min(1.0, frac + dfrac)
        goal = targets.copy() if step_to >= 1.0 else start + step_to * (targets - start)
        x_saved = x.copy()
        ok, why = False, ""
        while True:
            g, f_el = _gradient(model, x, f_ext)
            scale = max(np.linalg.norm(f_el), force_floor,
                        0.0 if f_ext is None else np.linalg.norm(f_ext))
            gap = goal - x.ravel()[cdof]
            gap_norm = np.linalg.norm(gap)
            residual = np.linalg.norm(g.ravel()[fdof]) / scale
            if gap_norm == 0.0 and residual < tol:
                ok = True
                break
            if iters >= max_iter:
                why = f"iteration limit {max_iter} reached with residual {residual:.3g}"
                break
            iters += 1
            dx = np.zeros(3 * n)
            dx[cdof] = gap
            step = None
            h = nh.hessian(model, x)
            h_ff = h[fdof][:, fdof].tocsc()
            rhs = -g.ravel()[fdof] - (h[fdof][:, cdof] @ dx[cdof] if cdof.size else 0.0)
            # indefinite stiffness (compressed thin skin): Levenberg-Marquardt shift
            # K + tau mean(diag K) I with the smallest tau that makes it definite
            dmean = float(np.mean(h_ff.diagonal())) if fdof.size else 1.0
            for tau in (0.0, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0):
                a = h_ff if tau == 0.0 else h_ff + sp.identity(fdof.size, format="csc") * (tau * dmean)
                try:
                    cand = linsolve.solve_spd(a, rhs)
                except linsolve.NotPositiveDefinite:
                    continue
                if np.all(np.isfinite(cand)) and (gap_norm > 0 or cand @ g.ravel()[fdof] < 0):
                    step = cand
                    break
            if step is None:
                step = -g.ravel()[fdof] / max(h.diagonal()[fdof].max(), 1e-30)
            dx[fdof] = step
            dx = dx.reshape(n, 3)
            if gap_norm == 0.0 and np.abs(step).max() < 1e-13 * length:
                ok = True  # Newton step at round-off level: nothing left to gain
                break
            e0 = _objective(model, x, f_ext)
            slope = float(np.sum(g * dx))
            alpha, accepted = 1.0, False
            for _ in range(30):
                xt = x + alpha * dx
                et = _objective(model, xt, f_ext)
                if np.isfinite(et) and (gap_norm > 0 or et <= e0 + armijo * alpha * slope + 1e-13 * abs(e0)):
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:
                why = "line search found no admissible (J > 0) decreasing step"
                break
            x = xt
            if gap_norm > 0 and alpha == 1.0:
                x.reshape(-1)[cdof] = goal  # exact constraint values, no round-off gap
            history.append({"residual": residual, "alpha": alpha,
                            "min_j": float(nh.jacobians(model, x).min())})
        if ok:
            frac, steps_done = step_to, steps_done + 1
            continue
        if why.startswith("line search") and halvings < max_halvings:
            x, dfrac, halvings = x_saved, dfrac / 2.0, halvings + 1
            continue
        notes.append(f"{why} at load fraction {step_to:.3g}")
        return NewtonResult(x, False, iters, float(residual), "; ".join(notes), steps_done,
                            _objective(model, x, f_ext), history)
    notes.append(f"converged in {iters} iterations")
    return NewtonResult(x, True, iters, float(residual), "; ".join(notes), steps_done,
                        _objective(model, x, f_ext), history)
