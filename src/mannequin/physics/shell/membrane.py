"""Membrane energy of a thin neo-Hookean layer on a triangle mesh, plane-stress reduced.

Per triangle with rest edge matrix Dm (2 x 2, in an orthonormal frame of the rest
triangle) and current edges Ds = [x1 - x0, x2 - x0] (3 x 2), the in-plane deformation
gradient is F = Ds Dm^-1 (3 x 2) and C = F^T F (2 x 2).  A layer of thickness h [m]
with the compressible neo-Hookean energy of the paper (eq. 1)

    psi(F3) = mu/2 (I1 - 3) - mu ln J + lambda/2 (ln J)^2           [J/m^3]

deforms in plane stress: its thickness stretch l3 = e^t is the one that makes the
through-thickness stress vanish, d psi / d t = 0.  With L = ln sqrt(det C) (so
ln J = L + t and I1 = tr C + e^(2t)) that is the scalar equation

    mu (e^(2t) - 1) + lambda (L + t) = 0,

solved per element by Newton (its left side is convex and increasing in t, so Newton
from the linearised root converges monotonically).  The reduced energy per area is

    W(C) = h [mu/2 (tr C - 2) + g(L)],   g(L) = mu/2 (e^(2t) - 1) - mu (L + t) + lambda/2 (L + t)^2,

and by the envelope theorem g'(L) = -mu + lambda (L + t),
g''(L) = 2 mu lambda e^(2t) / (2 mu e^(2t) + lambda).  For lambda -> inf this is the
incompressible membrane (l3 = 1 / sqrt(det C)).  Layers of one face add up
(``h``, ``mu``, ``lam`` are per layer, shape (E, K) for K layers).

First Piola stress (3 x 2): P = sum_k h_k [mu_k F + g'_k(L) Q], Q = F C^-1, and its
derivative dP_ij / dF_kl =
    m d_ik d_jl + kappa Q_ij Q_kl + gamma (d_ik Ci_lj - Q_il Q_kj - Pi_ik Ci_lj),
m = sum h mu, gamma = sum h g', kappa = sum h g'', Ci = C^-1, Pi = F C^-1 F^T.

A fibre along the rest direction d (unit, 2-vector in the rest frame) with axial
stiffness k [N/m] adds W = k/2 eps^2 per area, eps = (|F d|^2 - 1) / 2 (Green strain
along d): the bars' in-plane stiffness.

Energies in J, gradients in N, Hessians in N/m.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: maps the three vertex positions of a triangle to its two edges: Ds = X^T G
EDGE_MAP = np.array([[-1.0, -1.0], [1.0, 0.0], [0.0, 1.0]])


def rest_frames(x_rest, faces):
    """(Dm_inv (F, 2, 2), area (F,) [m^2], frame (F, 3, 2)) of the rest triangles.

    frame columns are an orthonormal basis of each rest triangle's plane (first along
    its edge x1 - x0); Dm is the edge matrix in that basis.
    """
    p = np.asarray(x_rest, float)[faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    t1 = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
    n = np.cross(e1, e2)
    area = 0.5 * np.linalg.norm(n, axis=1)
    if np.any(area <= 1e-14):
        bad = np.flatnonzero(area <= 1e-14)
        raise ValueError(f"{bad.size} degenerate rest triangles (zero area), e.g. face {int(bad[0])}")
    n /= (2.0 * area)[:, None]
    t2 = np.cross(n, t1)
    frame = np.stack([t1, t2], axis=2)
    dm = np.stack(
        [
            np.stack([np.einsum("fi,fi->f", e1, t1), np.einsum("fi,fi->f", e2, t1)], 1),
            np.stack([np.zeros(len(e1)), np.einsum("fi,fi->f", e2, t2)], 1),
        ],
        axis=1,
    )
    return np.linalg.inv(dm), area, frame


def thickness_log_stretch(log_area_stretch, mu, lam, iterations=30):
    """t = ln l3 with mu (e^(2t) - 1) + lam (L + t) = 0, elementwise (plane stress)."""
    big_l = np.asarray(log_area_stretch, float)
    t = -lam * big_l / (2.0 * mu + lam)
    for _ in range(iterations):
        e2t = np.exp(2.0 * t)
        f = mu * (e2t - 1.0) + lam * (big_l + t)
        step = f / (2.0 * mu * e2t + lam)
        t = t - step
        if np.all(np.abs(step) < 1e-15):
            break
    return t


def _layer_terms(big_l, h, mu, lam):
    """(energy g, gamma = sum h g', kappa = sum h g'') per element; layers on the last axis."""
    bl = big_l[:, None]
    t = thickness_log_stretch(np.broadcast_to(bl, mu.shape), mu, lam)
    e2t = np.exp(2.0 * t)
    lnj = bl + t
    g = 0.5 * mu * (e2t - 1.0) - mu * lnj + 0.5 * lam * lnj * lnj
    g1 = -mu + lam * lnj
    g2 = 2.0 * mu * lam * e2t / (2.0 * mu * e2t + lam)
    return (h * g).sum(1), (h * g1).sum(1), (h * g2).sum(1)


def deformation(x, faces, dm_inv):
    """F (E, 3, 2) = Ds Dm^-1 of each triangle."""
    p = np.asarray(x, float)[faces]
    ds = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=2)
    return np.einsum("eik,ekj->eij", ds, dm_inv)


def energy(x, faces, dm_inv, area, h, mu, lam, fibre_dir=None, fibre_k=None):
    """Membrane energy [J] of every element (E,); +inf where a triangle degenerates."""
    f = deformation(x, faces, dm_inv)
    c = np.einsum("eki,ekj->eij", f, f)
    det = c[:, 0, 0] * c[:, 1, 1] - c[:, 0, 1] * c[:, 1, 0]
    w = np.full(len(f), np.inf)
    ok = det > 0
    big_l = 0.5 * np.log(np.where(ok, det, 1.0))
    g, _, _ = _layer_terms(big_l, h, mu, lam)
    m = (h * mu).sum(1)
    w = np.where(ok, 0.5 * m * (c[:, 0, 0] + c[:, 1, 1] - 2.0) + g, np.inf)
    if fibre_dir is not None:
        for d, k in zip(fibre_dir, fibre_k):
            fd = np.einsum("eij,ej->ei", f, d)
            eps = 0.5 * (np.einsum("ei,ei->e", fd, fd) - 1.0)
            w = w + 0.5 * k * eps * eps
    return area * w


def gradient_hessian(x, faces, dm_inv, area, h, mu, lam, fibre_dir=None, fibre_k=None, hessian=True):
    """(gradient (E, 3, 3) [N] per vertex and coordinate, Hessian (E, 9, 9) [N/m] or None).

    Raises FloatingPointError if a triangle has degenerated (det C <= 0).
    """
    f = deformation(x, faces, dm_inv)
    c = np.einsum("eki,ekj->eij", f, f)
    det = c[:, 0, 0] * c[:, 1, 1] - c[:, 0, 1] * c[:, 1, 0]
    if np.any(det <= 0):
        raise FloatingPointError(f"{int(np.sum(det <= 0))} degenerate triangles")
    ci = (
        np.stack([np.stack([c[:, 1, 1], -c[:, 0, 1]], 1), np.stack([-c[:, 1, 0], c[:, 0, 0]], 1)], 1)
        / det[:, None, None]
    )
    q = np.einsum("eij,ejk->eik", f, ci)
    big_l = 0.5 * np.log(det)
    _, gamma, kappa = _layer_terms(big_l, h, mu, lam)
    m = (h * mu).sum(1)
    p = m[:, None, None] * f + gamma[:, None, None] * q
    fibres = list(zip(fibre_dir, fibre_k)) if fibre_dir is not None else []
    n_fib = len(fibres)
    fib_d, fib_k = np.zeros((n_fib, len(f), 2)), np.zeros((n_fib, len(f)))
    fib_fd, fib_eps = np.zeros((n_fib, len(f), 3)), np.zeros((n_fib, len(f)))
    for n, (d, k) in enumerate(fibres):
        fd = np.einsum("eij,ej->ei", f, d)
        eps = 0.5 * (np.einsum("ei,ei->e", fd, fd) - 1.0)
        p = p + (k * eps)[:, None, None] * np.einsum("ei,ej->eij", fd, d)
        fib_d[n], fib_k[n], fib_fd[n], fib_eps[n] = d, k, fd, eps
    dmat = np.einsum("aj,ejl->eal", EDGE_MAP, dm_inv)  # (E, 3 vertices, 2)
    grad = area[:, None, None] * np.einsum("eaj,eij->eai", dmat, p)
    if not hessian:
        return grad, None
    hess = np.empty((len(f), 9, 9))
    c_arrays = (np.ascontiguousarray(a, dtype=float) for a in (f, q, ci, m, gamma, kappa, dmat, area))
    _hessian_kernel(*c_arrays, fib_d, fib_k, fib_fd, fib_eps, hess)
    return grad, hess


@njit(cache=True, error_model="numpy")
def _hessian_kernel(f, q, ci, m, gamma, kappa, dmat, area, fib_d, fib_k, fib_fd, fib_eps, hess):
    """H[(a, i), (b, k)] = area sum_jl D_aj T_ijkl D_bl per element, T = dP/dF (module docstring)
    plus the fibres' k (fd_i d_j fd_k d_l + eps d_ik d_j d_l); an element loop (numba)."""
    tan = np.empty((3, 2, 3, 2))
    pi = np.empty((3, 3))
    for e in range(f.shape[0]):
        for i in range(3):
            for k in range(3):
                pi[i, k] = q[e, i, 0] * f[e, k, 0] + q[e, i, 1] * f[e, k, 1]
        for i in range(3):
            for j in range(2):
                for k in range(3):
                    for l in range(2):
                        dik = 1.0 if i == k else 0.0
                        t = m[e] * dik * (1.0 if j == l else 0.0) + kappa[e] * q[e, i, j] * q[e, k, l]
                        t += gamma[e] * (dik * ci[e, l, j] - q[e, i, l] * q[e, k, j] - pi[i, k] * ci[e, l, j])
                        for n in range(fib_k.shape[0]):
                            dd = fib_d[n, e, j] * fib_d[n, e, l]
                            t += fib_k[n, e] * (fib_fd[n, e, i] * fib_fd[n, e, k] * dd + fib_eps[n, e] * dik * dd)
                        tan[i, j, k, l] = t
        for a in range(3):
            for i in range(3):
                for b in range(3):
                    for k in range(3):
                        acc = 0.0
                        for j in range(2):
                            for l in range(2):
                                acc += dmat[e, a, j] * tan[i, j, k, l] * dmat[e, b, l]
                        hess[e, 3 * a + i, 3 * b + k] = area[e] * acc
