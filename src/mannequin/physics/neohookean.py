"""Compressible neo-Hookean FEM on linear tetrahedra, vectorised over elements.

Energy density (paper eq. 1), with F the deformation gradient, I1 = tr(F^T F),
J = det F, shear modulus mu and Lamé lambda [Pa]::

    Psi(F) = mu/2 (I1 - 3) - mu log J + lambda/2 log(J)^2

First Piola-Kirchhoff stress (eq. 17 plus the compressible term)::

    P = mu F - mu F^-T + lambda log(J) F^-T

Per element with rest shape matrix Dm (eq. 18, columns X_i - X_4), rest
volume W = |det Dm| / 6 and F = Ds Dm^-1, the elastic nodal forces are
(eq. 16)  [f1 f2 f3] = -W P Dm^-T,  f4 = -(f1 + f2 + f3).  (The paper prints
Dm^T; the derivative of F = Ds Dm^-1 gives Dm^-T, which is what is used here.)
Forces are accumulated over the elements sharing a node (eq. 19).

The stiffness (Hessian of E = sum W Psi) uses the tangent
dP/dF_{ab,cd} = mu d_ac d_bd + (mu - lambda log J) Fi_bc Fi_da + lambda Fi_ba Fi_dc
(Fi = F^-1), assembled into a scipy.sparse matrix from COO triplets.

log J is undefined once an element inverts: ``energy`` returns +inf for any
J <= 0, so a line search that requires a finite, decreasing energy never
accepts an inverted configuration (see ``newton.py``).  We do not use the
"stable neo-Hookean" energy (patented, DESIGN.md §5).

Locking: linear tets lock as lambda/mu grows; see ``materials.py`` for the
moderate ratio and the several-elements-through-thickness meshes used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class TetModel:
    """A set of linear tetrahedra over a global node array, with per-element material.

    rest_m: (N, 3) rest node positions [m]; tets: (T, 4) node indices;
    mu_pa, lam_pa: (T,) Lamé parameters [Pa]; dm_inv: (T, 3, 3) Dm^-1;
    volume_m3: (T,) rest volumes W; grad: (T, 4, 3) shape-function gradients
    (F = sum_k x_k outer grad_k); rows/cols: COO indices of the 12x12 element blocks.
    """

    rest_m: np.ndarray
    tets: np.ndarray
    mu_pa: np.ndarray
    lam_pa: np.ndarray
    dm_inv: np.ndarray
    volume_m3: np.ndarray
    grad: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    csr_indptr: np.ndarray = None
    csr_indices: np.ndarray = None
    csr_slot: np.ndarray = None

    @property
    def n_dof(self):
        return 3 * self.rest_m.shape[0]

    @property
    def nodes(self):
        """Sorted indices of the nodes used by at least one element."""
        return np.unique(self.tets)


def shape_matrix(x, tets):
    """Shape matrices D (T, 3, 3), columns x_1 - x_4, x_2 - x_4, x_3 - x_4 (eq. 18) [m]."""
    p = x[tets]
    return np.transpose(p[:, :3, :] - p[:, 3:4, :], (0, 2, 1))


def orient_tets(rest_m, tets):
    """Return ``tets`` with rows swapped where needed so that det Dm > 0 at rest."""
    tets = np.array(tets, dtype=np.int64, copy=True)
    neg = np.linalg.det(shape_matrix(rest_m, tets)) < 0
    tets[neg, 0], tets[neg, 1] = tets[neg, 1].copy(), tets[neg, 0].copy()
    return tets


def make_model(rest_m, tets, mu_pa, lam_pa):
    """Precompute Dm^-1, W and the assembly pattern for ``tets`` (re-oriented to det Dm > 0).

    ``mu_pa``/``lam_pa`` are scalars or (T,) arrays [Pa].  Degenerate elements
    (rest volume below 1e-12 of the mean) raise ValueError.
    """
    rest_m = np.asarray(rest_m, dtype=float)
    if rest_m.ndim != 2 or rest_m.shape[1] != 3:
        raise ValueError(f"rest_m must be (N, 3), got {rest_m.shape}")
    tets = np.asarray(tets, dtype=np.int64)
    if tets.ndim != 2 or tets.shape[1] != 4 or tets.shape[0] == 0:
        raise ValueError(f"tets must be (T, 4) with T > 0, got {tets.shape}")
    if tets.min() < 0 or tets.max() >= rest_m.shape[0]:
        raise ValueError("tets index outside the node array")
    tets = orient_tets(rest_m, tets)
    dm = shape_matrix(rest_m, tets)
    det = np.linalg.det(dm)
    if np.any(det <= 1e-12 * np.mean(np.abs(det))):
        raise ValueError(f"{int(np.sum(det <= 1e-12 * np.mean(np.abs(det))))} degenerate rest tetrahedra")
    dm_inv = np.linalg.inv(dm)
    grad = np.empty((tets.shape[0], 4, 3))
    grad[:, :3, :] = dm_inv  # row c of Dm^-1 is the gradient of node c's shape function
    grad[:, 3, :] = -dm_inv.sum(axis=1)
    dof = (3 * tets[:, :, None] + np.arange(3)[None, None, :]).reshape(-1, 12)
    rows = np.repeat(dof, 12, axis=1).ravel()
    cols = np.tile(dof, (1, 12)).ravel()
    t = tets.shape[0]
    mu = np.broadcast_to(np.asarray(mu_pa, dtype=float), (t,)).copy()
    lam = np.broadcast_to(np.asarray(lam_pa, dtype=float), (t,)).copy()
    # CSR pattern once: each COO triplet's slot in the CSR data array
    n = 3 * rest_m.shape[0]
    key = rows * n + cols
    uniq, slot = np.unique(key, return_inverse=True)
    r_u = uniq // n
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(r_u, minlength=n), out=indptr[1:])
    return TetModel(rest_m, tets, mu, lam, dm_inv, det / 6.0, grad, rows, cols,
                    indptr, (uniq % n).astype(np.int64), slot.ravel())


def with_material(model, mu_pa, lam_pa):
    """The same mesh with new per-element Lamé parameters (no recomputation of geometry)."""
    t = model.tets.shape[0]
    mu = np.broadcast_to(np.asarray(mu_pa, dtype=float), (t,)).copy()
    lam = np.broadcast_to(np.asarray(lam_pa, dtype=float), (t,)).copy()
    return TetModel(model.rest_m, model.tets, mu, lam, model.dm_inv, model.volume_m3,
                    model.grad, model.rows, model.cols, model.csr_indptr, model.csr_indices,
                    model.csr_slot)


def deformation_gradient(model, x):
    """F = Ds Dm^-1 per element, (T, 3, 3)."""
    return shape_matrix(x, model.tets) @ model.dm_inv


def jacobians(model, x):
    """J = det F per element, (T,)."""
    return np.linalg.det(deformation_gradient(model, x))


def energy_density(f, mu_pa, lam_pa):
    """Psi(F) of eq. 1 [J/m^3], (T,); +inf where J <= 0 (log J undefined)."""
    j = np.linalg.det(f)
    i1 = np.einsum("tij,tij->t", f, f)
    ok = j > 0.0
    logj = np.log(np.where(ok, j, 1.0))
    psi = 0.5 * mu_pa * (i1 - 3.0) - mu_pa * logj + 0.5 * lam_pa * logj**2
    return np.where(ok, psi, np.inf)


def first_piola(f, mu_pa, lam_pa):
    """P = mu (F - F^-T) + lambda log(J) F^-T [Pa], (T, 3, 3); requires J > 0."""
    j = np.linalg.det(f)
    if np.any(j <= 0.0):
        raise ValueError(f"{int(np.sum(j <= 0))} inverted elements (J <= 0): P undefined")
    fit = np.transpose(np.linalg.inv(f), (0, 2, 1))
    mu = np.asarray(mu_pa, dtype=float).reshape(-1, 1, 1)
    lam = np.asarray(lam_pa, dtype=float).reshape(-1, 1, 1)
    return mu * (f - fit) + lam * np.log(j)[:, None, None] * fit


def stress_tangent(f, mu_pa, lam_pa):
    """dP/dF as (T, 9, 9) with index 3a+b for F_ab; requires J > 0."""
    fi = np.linalg.inv(f)
    logj = np.log(np.linalg.det(f))
    t = f.shape[0]
    mu = np.broadcast_to(np.asarray(mu_pa, dtype=float), (t,))
    lam = np.broadcast_to(np.asarray(lam_pa, dtype=float), (t,))
    eye = np.eye(3)
    a = mu[:, None, None, None, None] * np.einsum("ac,bd->abcd", eye, eye)[None]
    a = a + (mu - lam * logj)[:, None, None, None, None] * np.einsum("tbc,tda->tabcd", fi, fi)
    a = a + lam[:, None, None, None, None] * np.einsum("tba,tdc->tabcd", fi, fi)
    return a.reshape(t, 9, 9)


def energy(model, x):
    """Elastic energy E = sum_t W_t Psi(F_t) [J] (eq. 14); +inf if any element is inverted."""
    psi = energy_density(deformation_gradient(model, x), model.mu_pa, model.lam_pa)
    return float(model.volume_m3 @ psi)


def element_forces(model, x):
    """Per-element nodal forces (T, 4, 3) [N]: f_k = -W P grad_k (eq. 16)."""
    p = first_piola(deformation_gradient(model, x), model.mu_pa, model.lam_pa)
    return -model.volume_m3[:, None, None] * np.einsum("tab,tkb->tka", p, model.grad)


def forces(model, x):
    """Elastic nodal forces (N, 3) [N] = -dE/dx, accumulated over elements (eq. 19)."""
    fe = element_forces(model, x)
    out = np.zeros_like(x, dtype=float)
    np.add.at(out, model.tets.ravel(), fe.reshape(-1, 3))
    return out


def _b_matrix(model):
    """B (T, 9, 12): dF_ab / dx_(k, a') = delta_aa' grad_kb."""
    t = model.tets.shape[0]
    b = np.zeros((t, 3, 3, 4, 3))
    for a in range(3):
        b[:, a, :, :, a] = np.transpose(model.grad, (0, 2, 1))
    return b.reshape(t, 9, 12)


def element_hessians(model, x, project=False):
    """Element stiffness blocks (T, 12, 12) [N/m] = W B^T (dP/dF) B.

    project=True clamps negative eigenvalues of every block to zero (projected
    Newton), which makes the assembled matrix positive semidefinite.
    """
    a = stress_tangent(deformation_gradient(model, x), model.mu_pa, model.lam_pa)
    b = _b_matrix(model)
    ke = model.volume_m3[:, None, None] * (np.transpose(b, (0, 2, 1)) @ a @ b)
    ke = 0.5 * (ke + np.transpose(ke, (0, 2, 1)))
    if project:
        w, v = np.linalg.eigh(ke)
        ke = (v * np.maximum(w, 0.0)[:, None, :]) @ np.transpose(v, (0, 2, 1))
    return ke


def hessian(model, x, project=False):
    """Sparse Hessian d2E/dx2 (3N, 3N) CSR, dof order (node, xyz)."""
    ke = element_hessians(model, x, project=project)
    n = model.n_dof
    data = np.bincount(model.csr_slot, weights=ke.ravel(), minlength=model.csr_indices.size)
    return sp.csr_matrix((data, model.csr_indices, model.csr_indptr), shape=(n, n))
