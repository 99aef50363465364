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
(Fi = F^-1); contracted with the shape-function gradients it has a closed
form per element block (``element_hessians``), assembled into a fixed CSR
pattern by one bincount.  3x3 determinants and inverses are closed-form
(cofactors), several times faster than numpy's batched LAPACK calls.

log J is undefined once an element inverts: ``energy`` returns +inf for any
J <= 0, so a line search that requires a finite, decreasing energy never
accepts an inverted configuration (see ``newton.py``).  We do not use the
"stable neo-Hookean" energy (patented, DESIGN.md §5).

Locking: linear tets lock as lambda/mu grows; see ``materials.py`` for the
moderate ratio and the several-elements-through-thickness meshes used.

Quadratic tetrahedra (10 nodes: corners, then the midpoints of edges
``QUADRATIC_EDGES``; straight-sided) are the remedy for bending: linear tets
represent a strain that varies through a thin layer only by shearing, so a
1.5 mm patch meshed with 10 mm elements bends far too stiffly (shear
locking), while quadratic ones carry a linear bending strain through one
element.  Their F varies over the element; the energy is integrated with the
4-point Gauss rule (exact for quadratic integrands: the stiffness at rest).
Every per-element formula above then holds per quadrature point, with W the
point's weight and g_k the gradient of node k's shape function there: a
model's rows (``grad``, ``volume_m3``, ``mu_pa``, ``lam_pa``) are quadrature
points, ``quad`` per element, and element blocks are their sums.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .linsolve import dot


@dataclass(frozen=True)
class TetModel:
    """Linear or quadratic tetrahedra over a global node array, with per-element material.

    rest_m: (N, 3) rest node positions [m]; tets: (T, k) node indices, k = 4
    (linear) or 10 (quadratic); quad: quadrature points per element (1 for
    linear); rows of mu_pa, lam_pa (T quad,) Lamé parameters [Pa], volume_m3
    (T quad,) weights W (for linear tets the rest volumes) and grad (T quad, k, 3)
    shape-function gradients (F = sum_k x_k outer grad_k) are quadrature points,
    element by element; dm_inv: (T, 3, 3) Dm^-1 (linear only, else None);
    rows/cols: COO indices of the 3k x 3k element blocks.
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
    csr_indptr: np.ndarray | None = None
    csr_indices: np.ndarray | None = None
    csr_slot: np.ndarray | None = None
    quad: int = 1

    @property
    def n_dof(self):
        return 3 * self.rest_m.shape[0]

    @property
    def element_volume_m3(self):
        """(T,) rest volume of each element [m^3]."""
        return self.volume_m3.reshape(-1, self.quad).sum(axis=1)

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


#: edge (corner pair) of each midpoint node 4..9 of a quadratic tet
QUADRATIC_EDGES = ((0, 1), (1, 2), (0, 2), (0, 3), (1, 3), (2, 3))
#: 4-point Gauss rule on the tetrahedron (degree 2): barycentric points, equal weights 1/4
_GAUSS_A, _GAUSS_B = 0.5854101966249685, 0.1381966011250105
GAUSS4_BARYCENTRIC = np.full((4, 4), _GAUSS_B) + np.eye(4) * (_GAUSS_A - _GAUSS_B)


def quadratic_gradients(grad_linear, barycentric):
    """Gradients (T, Q, 10, 3) [1/m] of the quadratic shape functions at barycentric points (Q, 4).

    With L_i the linear (barycentric) functions of constant gradient g_i
    (grad_linear (T, 4, 3)): corners N_i = L_i (2 L_i - 1), so grad N_i =
    (4 L_i - 1) g_i; midpoints N_ij = 4 L_i L_j, grad N_ij = 4 (L_i g_j + L_j g_i).
    """
    lb = np.asarray(barycentric, float)
    g = np.asarray(grad_linear, float)
    out = np.empty((g.shape[0], lb.shape[0], 10, 3))
    out[:, :, :4] = (4.0 * lb - 1.0)[None, :, :, None] * g[:, None, :, :]
    for m, (i, j) in enumerate(QUADRATIC_EDGES):
        out[:, :, 4 + m] = 4.0 * (lb[None, :, i, None] * g[:, None, j] + lb[None, :, j, None] * g[:, None, i])
    return out


def make_model(rest_m, tets, mu_pa, lam_pa):
    """Precompute gradients, weights and the assembly pattern for ``tets``.

    Linear tets (T, 4) are re-oriented to det Dm > 0.  Quadratic tets (T, 10):
    corners first, then the midpoint nodes of ``QUADRATIC_EDGES``; straight
    edges assumed (gradients from the corners, the subparametric element), and
    the corners must be positively oriented.  ``mu_pa``/``lam_pa`` are scalars
    or (T,) arrays [Pa].  Degenerate elements (rest volume below 1e-12 of the
    mean) raise ValueError.
    """
    rest_m = np.asarray(rest_m, dtype=float)
    if rest_m.ndim != 2 or rest_m.shape[1] != 3:
        raise ValueError(f"rest_m must be (N, 3), got {rest_m.shape}")
    tets = np.asarray(tets, dtype=np.int64)
    if tets.ndim != 2 or tets.shape[1] not in (4, 10) or tets.shape[0] == 0:
        raise ValueError(f"tets must be (T, 4) or (T, 10) with T > 0, got {tets.shape}")
    if tets.min() < 0 or tets.max() >= rest_m.shape[0]:
        raise ValueError("tets index outside the node array")
    k = tets.shape[1]
    if k == 4:
        tets = orient_tets(rest_m, tets)
    dm = shape_matrix(rest_m, tets[:, :4])
    det = np.linalg.det(dm)
    if np.any(det <= 1e-12 * np.mean(np.abs(det))):
        raise ValueError(f"{int(np.sum(det <= 1e-12 * np.mean(np.abs(det))))} degenerate or inverted rest tetrahedra")
    dm_inv = np.linalg.inv(dm)
    grad = np.empty((tets.shape[0], 4, 3))
    grad[:, :3, :] = dm_inv  # row c of Dm^-1 is the gradient of node c's shape function
    grad[:, 3, :] = -dm_inv.sum(axis=1)
    quad = 1
    weight = det / 6.0
    if k == 10:
        quad = GAUSS4_BARYCENTRIC.shape[0]
        grad = quadratic_gradients(grad, GAUSS4_BARYCENTRIC).reshape(-1, 10, 3)
        weight = np.repeat(det / 6.0 / quad, quad)
        dm_inv = None
    nk = 3 * k
    dof = (3 * tets[:, :, None] + np.arange(3)[None, None, :]).reshape(-1, nk)
    rows = np.repeat(dof, nk, axis=1).ravel()
    cols = np.tile(dof, (1, nk)).ravel()
    t = tets.shape[0]
    mu = np.repeat(np.broadcast_to(np.asarray(mu_pa, dtype=float), (t,)), quad)
    lam = np.repeat(np.broadcast_to(np.asarray(lam_pa, dtype=float), (t,)), quad)
    # CSR pattern once: each COO triplet's slot in the CSR data array
    n = 3 * rest_m.shape[0]
    key = rows * n + cols
    uniq, slot = np.unique(key, return_inverse=True)
    r_u = uniq // n
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(r_u, minlength=n), out=indptr[1:])
    return TetModel(
        rest_m, tets, mu, lam, dm_inv, weight, grad, rows, cols, indptr, (uniq % n).astype(np.int64), slot.ravel(), quad
    )


def with_material(model, mu_pa, lam_pa):
    """The same mesh with new per-element Lamé parameters (no recomputation of geometry)."""
    t = model.tets.shape[0]
    mu = np.repeat(np.broadcast_to(np.asarray(mu_pa, dtype=float), (t,)), model.quad)
    lam = np.repeat(np.broadcast_to(np.asarray(lam_pa, dtype=float), (t,)), model.quad)
    return TetModel(
        model.rest_m,
        model.tets,
        mu,
        lam,
        model.dm_inv,
        model.volume_m3,
        model.grad,
        model.rows,
        model.cols,
        model.csr_indptr,
        model.csr_indices,
        model.csr_slot,
        model.quad,
    )


def _per_element(model, values):
    """Sum quadrature-point rows (T quad, ...) into elements (T, ...)."""
    if model.quad == 1:
        return values
    return values.reshape((-1, model.quad) + values.shape[1:]).sum(axis=1)


# cof(F)_ij = F_(i+1)(j+1) F_(i+2)(j+2) - F_(i+1)(j+2) F_(i+2)(j+1), indices mod 3, as four
# gathers of the 9 entries (row-major 3 i + j): closed-form 3x3 determinants and inverses are
# several times faster than numpy's batched LAPACK calls on (T, 3, 3) stacks
_I3 = np.arange(3)
COFACTOR_TERMS = tuple(
    (3 * ((_I3[:, None] + a) % 3) + (_I3[None, :] + b) % 3).ravel() for a, b in ((1, 1), (2, 2), (1, 2), (2, 1))
)


def cofactor(f):
    """Cofactor matrices (..., 3, 3) of (..., 3, 3): cof(F) = det(F) F^-T."""
    f9 = f.reshape(f.shape[:-2] + (9,))
    a, b, c, d = COFACTOR_TERMS
    return (f9[..., a] * f9[..., b] - f9[..., c] * f9[..., d]).reshape(f.shape)


def cofactor_det(f):
    """(cof(F) (T, 3, 3), det F (T,)), det expanded along row 0."""
    cof = cofactor(f)
    return cof, np.einsum("tj,tj->t", f[:, 0], cof[:, 0])


def deformation_gradient(model, x):
    """F per quadrature point, (T quad, 3, 3): Ds Dm^-1 for linear tets, sum_k x_k outer grad_k otherwise."""
    if model.dm_inv is not None:
        return shape_matrix(x, model.tets) @ model.dm_inv
    xe = x[model.tets]  # (T, k, 3)
    g = model.grad.reshape(xe.shape[0], model.quad, -1, 3)
    return np.einsum("tkd,tqke->tqde", xe, g).reshape(-1, 3, 3)


def jacobians(model, x):
    """J = det F per quadrature point (per element for linear tets), (T quad,)."""
    return cofactor_det(deformation_gradient(model, x))[1]


def energy_density(f, mu_pa, lam_pa):
    """Psi(F) of eq. 1 [J/m^3], (T,); +inf where J <= 0 (log J undefined)."""
    return _density_and_jacobian(f, mu_pa, lam_pa)[0]


def _density_and_jacobian(f, mu_pa, lam_pa):
    j = cofactor_det(f)[1]
    i1 = np.einsum("tij,tij->t", f, f)
    ok = j > 0.0
    logj = np.log(np.where(ok, j, 1.0))
    psi = 0.5 * mu_pa * (i1 - 3.0) - mu_pa * logj + 0.5 * lam_pa * logj**2
    return np.where(ok, psi, np.inf), j


def _kinematics(f):
    """(F^-T (T, 3, 3), log J (T,)); ValueError if some J <= 0."""
    cof, j = cofactor_det(f)
    if np.any(j <= 0.0):
        raise ValueError(f"{int(np.sum(j <= 0))} inverted elements (J <= 0): P undefined")
    return cof / j[:, None, None], np.log(j)


def first_piola(f, mu_pa, lam_pa):
    """P = mu (F - F^-T) + lambda log(J) F^-T [Pa], (T, 3, 3); requires J > 0."""
    fit, logj = _kinematics(f)
    mu = np.asarray(mu_pa, dtype=float).reshape(-1, 1, 1)
    lam = np.asarray(lam_pa, dtype=float).reshape(-1, 1, 1)
    return mu * (f - fit) + lam * logj[:, None, None] * fit


def stress_tangent(f, mu_pa, lam_pa):
    """dP/dF as (T, 9, 9) with index 3a+b for F_ab; requires J > 0."""
    fit, logj = _kinematics(f)
    fi = np.transpose(fit, (0, 2, 1))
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
    return energy_and_min_jacobian(model, x)[0]


def energy_and_min_jacobian(model, x):
    """(E [J] as in ``energy``, min_t J_t) from one evaluation of F."""
    psi, j = _density_and_jacobian(deformation_gradient(model, x), model.mu_pa, model.lam_pa)
    e = dot(model.volume_m3, psi) if np.all(j > 0.0) else np.inf  # dot: no BLAS thread hand-off
    return e, float(j.min())


def element_forces(model, x):
    """Per-element nodal forces (T, k, 3) [N]: f_k = -W P grad_k (eq. 16), summed over quadrature points."""
    p = first_piola(deformation_gradient(model, x), model.mu_pa, model.lam_pa)
    return _per_element(model, -model.volume_m3[:, None, None] * (model.grad @ np.transpose(p, (0, 2, 1))))


def accumulate(model, element_values, n_nodes=None):
    """Sum per-element nodal vectors (T, k, 3) into nodes (N, 3) (eq. 19), by bincount."""
    n = model.rest_m.shape[0] if n_nodes is None else n_nodes
    idx = model.tets.ravel()
    v = element_values.reshape(-1, 3)
    return np.stack([np.bincount(idx, weights=v[:, c], minlength=n) for c in range(3)], axis=1)


def forces(model, x):
    """Elastic nodal forces (N, 3) [N] = -dE/dx, accumulated over elements (eq. 19)."""
    return accumulate(model, element_forces(model, x), x.shape[0])


def element_hessians(model, x, project=False):
    """Element stiffness blocks (T, 3k, 3k) [N/m], row/column 3 k + a (node k, axis a).

    Contracting the tangent dP/dF with the shape-function gradients g_k gives,
    with h_k = F^-T g_k (rows of G F^-1) and W the rest volume, in closed form::

        K_(ka),(lc) = W [ mu (g_k . g_l) d_ac + (mu - lambda log J) h_kc h_la + lambda h_ka h_lc ]

    (= W B^T (dP/dF) B; symmetric by construction).  project=True clamps
    negative eigenvalues of every block to zero (projected Newton), which
    makes the assembled matrix positive semidefinite.  Quadratic tets: the
    sum of these blocks over the element's quadrature points.
    """
    f = deformation_gradient(model, x)
    fit, logj = _kinematics(f)
    t = f.shape[0]
    nn = model.grad.shape[1]  # nodes per element
    w = model.volume_m3
    g = model.grad
    h = g @ np.transpose(fit, (0, 2, 1))  # (T, k, 3): h[t, k] = F^-T g_k
    hf = h.reshape(t, 3 * nn)
    hs = (w * (model.mu_pa - model.lam_pa * logj))[:, None] * hf
    if model.quad == 1:
        ke = hf[:, :, None] * (w * model.lam_pa)[:, None, None] * hf[:, None, :]
        # second term from the contiguous outer product o[(l,a),(k,c)] = hs_la h_kc, read transposed
        o = hs[:, :, None] * hf[:, None, :]
        gg = modulus_blocks(model, model.mu_pa)
    else:
        # the sums over an element's quadrature points as batched products (T, 3k, Q) @ (T, Q, 3k):
        # no per-point (3k)^2 blocks (4x the memory and time of the element blocks)
        te, q = t // model.quad, model.quad
        h3 = hf.reshape(te, q, 3 * nn)
        hl = ((w * model.lam_pa)[:, None] * hf).reshape(te, q, 3 * nn)
        ke = np.matmul(np.transpose(hl, (0, 2, 1)), h3)
        o = np.matmul(np.transpose(hs.reshape(te, q, 3 * nn), (0, 2, 1)), h3)
        g4 = np.transpose(g.reshape(te, q, nn, 3), (0, 2, 1, 3)).reshape(te, nn, 3 * q)
        gw = g4 * np.repeat((w * model.mu_pa).reshape(te, q), 3, axis=1)[:, None, :]
        gg = np.matmul(gw, np.transpose(g4, (0, 2, 1)))
        gg = 0.5 * (gg + np.transpose(gg, (0, 2, 1)))
        t = te
    k5 = ke.reshape(t, nn, 3, nn, 3)
    k5 += o.reshape(t, nn, 3, nn, 3).transpose(0, 3, 2, 1, 4)
    for a in range(3):
        k5[:, :, a, :, a] += gg
    if project:
        ev, v = np.linalg.eigh(ke)
        ke = (v * np.maximum(ev, 0.0)[:, None, :]) @ np.transpose(v, (0, 2, 1))
    return ke


def extreme_singular_values(f):
    """(sigma_max, sigma_min) (T,) of F (T, 3, 3), from the eigenvalues of C = F^T F.

    Closed-form (trigonometric) eigenvalues of the symmetric 3x3 C: a few
    dozen array operations instead of a batched SVD (~15 us per matrix).
    """
    c = np.transpose(f, (0, 2, 1)) @ f
    q = np.trace(c, axis1=1, axis2=2) / 3.0
    p1 = c[:, 0, 1] ** 2 + c[:, 0, 2] ** 2 + c[:, 1, 2] ** 2
    d = np.diagonal(c, axis1=1, axis2=2) - q[:, None]
    p = np.sqrt(np.maximum((np.sum(d**2, axis=1) + 2.0 * p1) / 6.0, 0.0))
    safe = np.where(p > 0, p, 1.0)
    b = (c - q[:, None, None] * np.eye(3)) / safe[:, None, None]
    r = np.clip(cofactor_det(b)[1] / 2.0, -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    top = np.where(p > 0, q + 2.0 * p * np.cos(phi), q)
    low = np.where(p > 0, q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0), q)
    return np.sqrt(np.maximum(top, 0.0)), np.sqrt(np.maximum(low, 0.0))


def definiteness_correction(model, x, margin=1e-3):
    """Per-element stiffness corrections that make every element block PSD: (elements (m,), blocks (m, 3k, 3k)).

    With F = U diag(sigma) V^T and dF = U M V^T the tangent maps M_ij to
    mu M_ij + c M_ji / (sigma_i sigma_j) (+ lambda times a rank-one PSD term on
    the diagonal of M), c = mu - lambda log J.  For c >= 0 the only negative
    eigenvalues are those of the three twist modes (M antisymmetric, i.e.
    dF = R A with R the polar rotation of F and A antisymmetric), mu - c /
    (sigma_i sigma_j) >= mu - c sigma_1 / J.  Adding s P with P the orthogonal
    projector onto them, P(dF) = R skew(R^T dF), s = c sigma_1 / J - mu,
    makes the tangent PSD and leaves the other six modes exact; its element
    block is (W s / 2) [(g_k . g_l) d_ac - r_la r_kc], r_k = R g_k.  For
    c < 0 (volume stretched beyond e^(mu/lambda)) the bound is mu - |c| / sigma_3^2
    on all modes and the correction is isotropic, W s (g_k . g_l) d_ac.
    s is scaled by 1 + margin against round-off.  Only elements that need a
    correction are returned (quadratic tets: one block per quadrature point
    that needs one, with its element's index; an element may appear more than once).  Used by ``newton`` when K is
    not definite: far
    cheaper than per-element eigen-projection, and unlike a uniform
    Levenberg-Marquardt shift it does not stiffen the rest of the mesh.
    """
    f = deformation_gradient(model, x)
    j = cofactor_det(f)[1]
    if np.any(j <= 0.0):
        raise ValueError(f"{int(np.sum(j <= 0))} inverted elements (J <= 0): stiffness undefined")
    c = model.mu_pa - model.lam_pa * np.log(j)
    s_max, s_min = extreme_singular_values(f)
    need = np.where(c >= 0, c * s_max / j, -c / np.maximum(s_min, 1e-150) ** 2)
    shift = need * (1.0 + margin) - model.mu_pa
    idx = np.flatnonzero(shift > 0)
    twist = c[idx] >= 0
    w = model.volume_m3[idx] * shift[idx]
    from .laplacian import polar_rotation

    # the twist term for every corrected element (coefficient 0 for the isotropic ones): one
    # contiguous outer product o[(l,a),(k,c)] = r_la r_kc, copied transposed into the blocks
    nn = model.grad.shape[1]
    r = model.grad[idx] @ np.transpose(polar_rotation(f[idx]), (0, 2, 1))  # r[e, k] = R g_k
    rf = r.reshape(-1, 3 * nn)
    o = rf[:, :, None] * (np.where(twist, -0.5 * w, 0.0)[:, None] * rf)[:, None, :]
    blocks = np.ascontiguousarray(o.reshape(-1, nn, 3, nn, 3).transpose(0, 3, 2, 1, 4))
    gg = modulus_blocks(model, np.where(twist, 0.5, 1.0) * shift[idx], idx)
    for a in range(3):
        blocks[:, :, a, :, a] += gg
    return idx // model.quad, blocks.reshape(-1, 3 * nn, 3 * nn)


def modulus_blocks(model, modulus_pa, elements=None):
    """Per-row (m, k, k) blocks W m (g_k . g_l) [N/m] for a modulus m [Pa] per row.

    Times I_3 (node k axis a with node l axis a) they are the stiffness term
    mu (g_k . g_l) d_ac of ``element_hessians``; elements: subset of the model's
    rows (quadrature points; elements for linear tets), default all.
    """
    sel = slice(None) if elements is None else elements
    g = model.grad[sel]
    gg = g @ np.transpose(g, (0, 2, 1))
    gg = 0.5 * (gg + np.transpose(gg, (0, 2, 1)))
    return (model.volume_m3[sel] * np.asarray(modulus_pa, float))[:, None, None] * gg


def hessian(model, x, project=False):
    """Sparse Hessian d2E/dx2 (3N, 3N) CSR, dof order (node, xyz)."""
    ke = element_hessians(model, x, project=project)
    n = model.n_dof
    data = np.bincount(model.csr_slot, weights=ke.ravel(), minlength=model.csr_indices.size)
    return sp.csr_matrix((data, model.csr_indices, model.csr_indptr), shape=(n, n))
