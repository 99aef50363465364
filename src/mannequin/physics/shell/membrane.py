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

Tension field (``relax=True``): a sheet this thin wrinkles rather than carry compression, so
the relaxed energy replaces W where the layers are compressed across.  With C's eigenvalues
l1^2 >= l2^2 (eigenvectors v1, v2; u_i = F v_i / l_i) and s(l1) the width of the sheet in
uniaxial tension l1 (the root of m s^2 + gamma(ln l1 s) = 0, where the stress across vanishes):

    taut      (l2 >= s(l1)):        W                                  (unchanged)
    wrinkled  (l2 <  s(l1), l1 > 1): W_w(l1) = W(diag(l1^2, s^2))       (uniaxial tension along u1)
    slack     (l1 <= 1):             0

It is C^1 (the stress across is 0 where taut meets wrinkled, W_w' = 0 at l1 = 1).  Wrinkled:
P = W_w' u1 v1^T with W_w' = m (l1^2 - s^2) / l1 and W_w'' = W11 - W12^2 / W22 (W11 = m + m s^2/l1^2
+ kappa / l1^2, W12 = kappa / (l1 s), W22 = 2 m + kappa / s^2, kappa at ln l1 s), and
dP/dF = W_w'' N N + W_w' [(M21 M21 + M31 M31) / l1 + A A / (l1 (l1^2 - l2^2))], N = u1 v1^T,
M_ab = u_a v_b^T, A = l1 M12 + l2 M21, u3 the deformed normal (the second derivative of the
largest singular value): positive semidefinite.  With ``residual`` r a wrinkled or slack
element keeps the share r of the plain energy, (1 - r) W_relaxed + r W (still C^1, and
at most W).  The fibres are not relaxed.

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


def deformation(x, faces, dm_inv):
    """F (E, 3, 2) = Ds Dm^-1 of each triangle."""
    p = np.asarray(x, float)[faces]
    ds = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=2)
    return np.einsum("eik,ekj->eij", ds, dm_inv)


def principal_stresses(x, faces, dm_inv, mu, lam):
    """In-plane principal Cauchy stresses (E, 2) [Pa], ascending, of a plane-stress neo-Hookean
    layer (mu, lam [Pa]: scalars or per face) on each triangle.

    With in-plane principal stretches l1, l2 (C's eigenvalues l_i^2), the thickness stretch
    l3 = e^t of zero through-thickness stress (module docstring, by Newton from the linearised
    root) and J = l1 l2 l3, the 3D Cauchy stress mu (l_i^2 - 1) / J + lam ln J / J becomes
    sigma_i = mu (l_i^2 - l3^2) / J: negative where the layer is compressed across (l_i < l3),
    where a thin sheet wrinkles."""
    f = deformation(x, faces, dm_inv)
    ev = np.linalg.eigvalsh(np.einsum("eki,ekj->eij", f, f))
    mu = np.broadcast_to(np.asarray(mu, float), (len(faces),))
    lam = np.broadcast_to(np.asarray(lam, float), (len(faces),))
    big_l = 0.5 * np.log(ev[:, 0] * ev[:, 1])
    t = _log_thickness_stretches(np.ascontiguousarray(mu), np.ascontiguousarray(lam), big_l)
    j = np.exp(big_l + t)
    return mu[:, None] * (ev - np.exp(2.0 * t)[:, None]) / j[:, None]


@njit(cache=True, error_model="numpy")
def _log_thickness_stretch(mk, lk, big_l):
    """t = ln l3 of a layer (mu mk, lambda lk [Pa]) at L = ln sqrt(det C): the root of
    mk (e^2t - 1) + lk (L + t) = 0 (convex and increasing in t), by Newton from the linearised root."""
    t = -lk * big_l / (2.0 * mk + lk)
    for _ in range(30):
        e2t = np.exp(2.0 * t)
        step = (mk * (e2t - 1.0) + lk * (big_l + t)) / (2.0 * mk * e2t + lk)
        t -= step
        if abs(step) < 1e-15:
            break
    return t


@njit(cache=True, error_model="numpy")
def _layer_sums(h, mu, lam, e, big_l):
    """(m, g, gamma, kappa) = sum over element e's layers of h (mu, g(L), g'(L), g''(L)) at
    L = ln sqrt(det C) (module docstring)."""
    m, g, gamma, kappa = 0.0, 0.0, 0.0, 0.0
    for k in range(h.shape[1]):
        mk, lk = mu[e, k], lam[e, k]
        t = _log_thickness_stretch(mk, lk, big_l)
        e2t = np.exp(2.0 * t)
        lnj = big_l + t
        m += h[e, k] * mk
        g += h[e, k] * (0.5 * mk * (e2t - 1.0) - mk * lnj + 0.5 * lk * lnj * lnj)
        gamma += h[e, k] * (-mk + lk * lnj)
        kappa += h[e, k] * 2.0 * mk * lk * e2t / (2.0 * mk * e2t + lk)
    return m, g, gamma, kappa


@njit(cache=True, error_model="numpy")
def _log_uniaxial_width(h, mu, lam, e, m, ln_l1):
    """ln s of element e's layers in uniaxial tension l1 = e^ln_l1 > 1: the root of
    m s^2 + gamma(ln l1 + ln s) = 0 (increasing in ln s; bracketed by [-ln l1, 0]), by Newton
    kept inside the bracket (bisection when a step leaves it)."""
    lo, hi = -ln_l1, 0.0
    r = -0.5 * ln_l1
    for _ in range(60):
        _, _, gamma, kappa = _layer_sums(h, mu, lam, e, ln_l1 + r)
        e2r = np.exp(2.0 * r)
        phi = m * e2r + gamma
        if phi > 0.0:
            hi = r
        else:
            lo = r
        step = phi / (2.0 * m * e2r + kappa)
        nxt = r - step
        if not (lo < nxt < hi):
            nxt = 0.5 * (lo + hi)
        if abs(nxt - r) < 1e-15:
            return nxt
        r = nxt
    return r


@njit(cache=True, error_model="numpy")
def _principal_2x2(c00, c11, c01):
    """(c1, c2, v1x, v1y): eigenvalues c1 >= c2 of the symmetric [[c00, c01], [c01, c11]] and a
    unit eigenvector of c1 (v2 = (-v1y, v1x))."""
    mean = 0.5 * (c00 + c11)
    r = np.sqrt(0.25 * (c00 - c11) ** 2 + c01 * c01)
    c1, c2 = mean + r, mean - r
    ax, ay = c1 - c11, c01  # both rows of (C - c2 I) span v1; take the longer
    bx, by = c01, c1 - c00
    if ax * ax + ay * ay >= bx * bx + by * by:
        vx, vy = ax, ay
    else:
        vx, vy = bx, by
    nv = np.sqrt(vx * vx + vy * vy)
    if nv == 0.0:
        return c1, c2, 1.0, 0.0
    return c1, c2, vx / nv, vy / nv


@njit(cache=True, error_model="numpy")
def _log_thickness_stretches(mu, lam, big_l):
    """``_log_thickness_stretch`` of every element (E,)."""
    t = np.empty(big_l.size)
    for e in range(big_l.size):
        t[e] = _log_thickness_stretch(mu[e], lam[e], big_l[e])
    return t


def _fibre_arrays(n_faces, fibre_dir, fibre_k):
    """The fibres as arrays: directions (n, E, 2) and stiffness (n, E)."""
    fibres = list(zip(fibre_dir, fibre_k)) if fibre_dir is not None else []
    d = np.zeros((len(fibres), n_faces, 2))
    k = np.zeros((len(fibres), n_faces))
    for n, (dn, kn) in enumerate(fibres):
        d[n], k[n] = dn, kn
    return d, k


def energy_gradient(
    x, faces, dm_inv, area, h, mu, lam, fibre_dir=None, fibre_k=None, gradient=True, relax=False, residual=0.0
):
    """(energy per element (E,) [J] (+inf where det C <= 0), gradient (E, 3, 3) [N] or None),
    one element loop; relax: the tension-field energy (module docstring)."""
    w, grad, _ = _element_loop(x, faces, dm_inv, area, h, mu, lam, fibre_dir, fibre_k, relax, gradient, False, residual)
    return w, grad


def _element_loop(x, faces, dm_inv, area, h, mu, lam, fibre_dir, fibre_k, relax, gradient, layer_terms, residual=0.0):
    """(w (E,), gradient (E, 3, 3) or None, (gamma, kappa, mode, W_w', W_w'', l1^2, l2^2, v1x, v1y)
    (E,) each or None) by the kernel."""
    nf = len(faces)
    fib_d, fib_k = _fibre_arrays(nf, fibre_dir, fibre_k)
    w = np.empty(nf)
    grad = np.zeros((nf if gradient else 0, 3, 3))
    terms = np.zeros((nf if layer_terms else 0, 9))
    c_arrays = (np.ascontiguousarray(a, dtype=float) for a in (x, dm_inv, area, h, mu, lam))
    faces = np.ascontiguousarray(faces, np.int64)
    _energy_gradient_kernel(faces, *c_arrays, fib_d, fib_k, bool(relax), float(residual), gradient, w, grad, terms)
    return w, (grad if gradient else None), (tuple(terms.T) if layer_terms else None)


@njit(cache=True, error_model="numpy")
def _energy_gradient_kernel(
    faces, x, dm_inv, area, h, mu, lam, fib_d, fib_k, relax, residual, gradient, w, grad, terms
):
    """Per element: area W(C) (module docstring: layers plane-stress reduced by Newton on
    the thickness stretch, relaxed where compressed across if ``relax``, fibres) into w, with
    ``gradient`` area P Dm^-T G^T into grad, and where ``terms`` has rows
    (gamma, kappa, mode, W_w', W_w'', c1, c2, v1) into them (the Hessian's; mode 0 taut, 1 wrinkled,
    2 slack; C's eigenvalues and major eigenvector where relaxed);
    w = +inf where det C <= 0 (its gradient left 0).  An element loop (numba)."""
    f = np.empty((3, 2))
    for e in range(faces.shape[0]):
        a, b, c = faces[e, 0], faces[e, 1], faces[e, 2]
        for i in range(3):
            d1, d2 = x[b, i] - x[a, i], x[c, i] - x[a, i]
            for j in range(2):
                f[i, j] = d1 * dm_inv[e, 0, j] + d2 * dm_inv[e, 1, j]
        c00 = f[0, 0] * f[0, 0] + f[1, 0] * f[1, 0] + f[2, 0] * f[2, 0]
        c11 = f[0, 1] * f[0, 1] + f[1, 1] * f[1, 1] + f[2, 1] * f[2, 1]
        c01 = f[0, 0] * f[0, 1] + f[1, 0] * f[1, 1] + f[2, 0] * f[2, 1]
        det = c00 * c11 - c01 * c01
        if not det > 0.0:
            w[e] = np.inf
            continue
        big_l = 0.5 * np.log(det)
        m, g, gamma, kappa = _layer_sums(h, mu, lam, e, big_l)
        mode, dw1, dw2 = 0, 0.0, 0.0
        c1, c2, v0, v1 = 1.0, 1.0, 1.0, 0.0
        p = np.empty((3, 2))
        if relax:
            c1, c2, v0, v1 = _principal_2x2(c00, c11, c01)
            if m * c2 + gamma < 0.0:  # compressed across: wrinkled or slack
                mode = 1 if c1 > 1.0 else 2
        # the plain energy and P = m F + gamma F C^-1, kept in the share ``keep`` where relaxed
        keep = 1.0 if mode == 0 else residual
        energy = keep * (0.5 * m * (c00 + c11 - 2.0) + g)
        i00, i11, i01 = c11 / det, c00 / det, -c01 / det
        for i in range(3):
            p[i, 0] = keep * (m * f[i, 0] + gamma * (f[i, 0] * i00 + f[i, 1] * i01))
            p[i, 1] = keep * (m * f[i, 1] + gamma * (f[i, 0] * i01 + f[i, 1] * i11))
        if mode == 1:
            l1 = np.sqrt(c1)
            ln_s = _log_uniaxial_width(h, mu, lam, e, m, np.log(l1))
            s, s2 = np.exp(ln_s), np.exp(2.0 * ln_s)
            _, gw, _, kw = _layer_sums(h, mu, lam, e, np.log(l1) + ln_s)
            energy += (1.0 - residual) * (0.5 * m * (c1 + s2 - 2.0) + gw)
            dw1 = (1.0 - residual) * m * (c1 - s2) / l1
            w12 = kw / (l1 * s)
            dw2 = (1.0 - residual) * (m + m * s2 / c1 + kw / c1 - w12 * w12 / (2.0 * m + kw / s2))
            for i in range(3):  # P = W_w' u1 v1^T, u1 = F v1 / l1
                u = (f[i, 0] * v0 + f[i, 1] * v1) / l1
                p[i, 0] += dw1 * u * v0
                p[i, 1] += dw1 * u * v1
        if terms.shape[0]:
            terms[e, 0], terms[e, 1], terms[e, 2], terms[e, 3], terms[e, 4] = gamma, kappa, mode, dw1, dw2
            terms[e, 5], terms[e, 6], terms[e, 7], terms[e, 8] = c1, c2, v0, v1
        for n in range(fib_k.shape[0]):
            kn = fib_k[n, e]
            if kn == 0.0:
                continue
            d0, d1 = fib_d[n, e, 0], fib_d[n, e, 1]
            fd0 = f[0, 0] * d0 + f[0, 1] * d1
            fd1 = f[1, 0] * d0 + f[1, 1] * d1
            fd2 = f[2, 0] * d0 + f[2, 1] * d1
            eps = 0.5 * (fd0 * fd0 + fd1 * fd1 + fd2 * fd2 - 1.0)
            energy += 0.5 * kn * eps * eps
            s = kn * eps
            p[0, 0] += s * fd0 * d0
            p[0, 1] += s * fd0 * d1
            p[1, 0] += s * fd1 * d0
            p[1, 1] += s * fd1 * d1
            p[2, 0] += s * fd2 * d0
            p[2, 1] += s * fd2 * d1
        w[e] = area[e] * energy
        if gradient:
            # dW/dx_v = area P Dm^-T (row v of G): G = EDGE_MAP (x0: -(e1 + e2), x1: e1, x2: e2)
            for i in range(3):
                q0 = p[i, 0] * dm_inv[e, 0, 0] + p[i, 1] * dm_inv[e, 0, 1]
                q1 = p[i, 0] * dm_inv[e, 1, 0] + p[i, 1] * dm_inv[e, 1, 1]
                grad[e, 1, i] = area[e] * q0
                grad[e, 2, i] = area[e] * q1
                grad[e, 0, i] = -area[e] * (q0 + q1)


def energy(x, faces, dm_inv, area, h, mu, lam, fibre_dir=None, fibre_k=None, relax=False, residual=0.0):
    """Membrane energy [J] of every element (E,); +inf where a triangle degenerates."""
    return energy_gradient(x, faces, dm_inv, area, h, mu, lam, fibre_dir, fibre_k, False, relax, residual)[0]


def gradient_hessian(
    x, faces, dm_inv, area, h, mu, lam, fibre_dir=None, fibre_k=None, hessian=True, relax=False, residual=0.0
):
    """(gradient (E, 3, 3) [N] per vertex and coordinate, Hessian (E, 9, 9) [N/m] or None).

    Raises FloatingPointError if a triangle has degenerated (det C <= 0).
    """
    w, grad, terms = _element_loop(
        x, faces, dm_inv, area, h, mu, lam, fibre_dir, fibre_k, relax, True, hessian, residual
    )
    if not np.all(np.isfinite(w)):
        raise FloatingPointError(f"{int(np.sum(~np.isfinite(w)))} degenerate triangles")
    if not hessian:
        return grad, None
    f = deformation(x, faces, dm_inv)
    c = np.einsum("eki,ekj->eij", f, f)
    det = c[:, 0, 0] * c[:, 1, 1] - c[:, 0, 1] * c[:, 1, 0]
    ci = (
        np.stack([np.stack([c[:, 1, 1], -c[:, 0, 1]], 1), np.stack([-c[:, 1, 0], c[:, 0, 0]], 1)], 1)
        / det[:, None, None]
    )
    q = np.einsum("eij,ejk->eik", f, ci)
    gamma, kappa, mode, dw1, dw2, *principal = terms
    m = (h * mu).sum(1)
    fib_d, fib_k = _fibre_arrays(len(f), fibre_dir, fibre_k)
    fib_fd = np.einsum("eij,nej->nei", f, fib_d)
    fib_eps = 0.5 * (np.einsum("nei,nei->ne", fib_fd, fib_fd) - 1.0)
    dmat = np.einsum("aj,ejl->eal", EDGE_MAP, dm_inv)  # (E, 3 vertices, 2)
    hess = np.empty((len(f), 9, 9))
    keep = np.where(mode == 0, 1.0, residual)
    c_arrays = (
        np.ascontiguousarray(a, dtype=float)
        for a in (f, q, ci, m, gamma, kappa, mode, keep, dw1, dw2, np.stack(principal, 1), dmat, area)
    )
    _hessian_kernel(*c_arrays, fib_d, fib_k, fib_fd, fib_eps, hess)
    return grad, hess


@njit(cache=True, error_model="numpy")
def _hessian_kernel(
    f, q, ci, m, gamma, kappa, mode, keep, dw1, dw2, principal, dmat, area, fib_d, fib_k, fib_fd, fib_eps, hess
):
    """H[(a, i), (b, k)] = area sum_jl D_aj T_ijkl D_bl per element, T = dP/dF (module docstring:
    taut, or by ``mode`` wrinkled or slack; ``principal`` rows (l1^2, l2^2, v1x, v1y) of C from the
    energy kernel) plus the fibres' k (fd_i d_j fd_k d_l + eps d_ik d_j d_l); an element loop (numba)."""
    tan = np.empty((3, 2, 3, 2))
    pi = np.empty((3, 3))
    u = np.empty((3, 3))  # columns u1, u2, u3
    v = np.empty((2, 2))  # columns v1, v2
    for e in range(f.shape[0]):
        l1, l2, split = 1.0, 1.0, 0.0
        if mode[e] == 1:
            c1, c2, v0, v1 = principal[e, 0], principal[e, 1], principal[e, 2], principal[e, 3]
            l1, l2 = np.sqrt(c1), np.sqrt(c2)
            v[0, 0], v[1, 0], v[0, 1], v[1, 1] = v0, v1, -v1, v0
            for i in range(3):
                u[i, 0] = (f[e, i, 0] * v[0, 0] + f[e, i, 1] * v[1, 0]) / l1
                u[i, 1] = (f[e, i, 0] * v[0, 1] + f[e, i, 1] * v[1, 1]) / l2
            u[0, 2] = u[1, 0] * u[2, 1] - u[2, 0] * u[1, 1]
            u[1, 2] = u[2, 0] * u[0, 1] - u[0, 0] * u[2, 1]
            u[2, 2] = u[0, 0] * u[1, 1] - u[1, 0] * u[0, 1]
            nu3 = np.sqrt(u[0, 2] ** 2 + u[1, 2] ** 2 + u[2, 2] ** 2)
            for i in range(3):
                u[i, 2] /= nu3
            split = 1.0 / (l1 * (c1 - c2))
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
                        t *= keep[e]
                        if mode[e] == 1:
                            n_ij, n_kl = u[i, 0] * v[j, 0], u[k, 0] * v[l, 0]
                            m21 = u[i, 1] * v[j, 0] * u[k, 1] * v[l, 0]
                            m31 = u[i, 2] * v[j, 0] * u[k, 2] * v[l, 0]
                            a_ij = l1 * u[i, 0] * v[j, 1] + l2 * u[i, 1] * v[j, 0]
                            a_kl = l1 * u[k, 0] * v[l, 1] + l2 * u[k, 1] * v[l, 0]
                            t += dw2[e] * n_ij * n_kl + dw1[e] * ((m21 + m31) / l1 + split * a_ij * a_kl)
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
