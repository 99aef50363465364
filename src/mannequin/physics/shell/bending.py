"""Bending energy from a discrete second fundamental form (mid-edge normals).

Mid-edge normals (libshell's mid-edge formulations; Weischedel 2012; Grinspun et al.
2006 "Computing discrete shape operators"): on each edge a unit normal perpendicular to
the edge, and the normal field is linear on a face through its three mid-edge values.  For face f with vertices p0,
p1, p2 (edge i opposite p_i) its
second fundamental form in the basis e1 = p1 - p0, e2 = p2 - p0 is

    b = -2 [[beta0 + beta1, beta0], [beta0, beta0 + beta2]],

    beta_i = h_i psi_i   (``mid_edge(angle=True)``; libshell's theta formulation)

for edge i = (a, b) with f's opposite vertex c = p_i: h_i the height of c over the edge
and psi_i the angle from n_f to the mid-edge normal (towards the outside of f).  With
the edge's own unknown xi (``model.py``: one per edge, the Morley-like mid-edge angle
formulation that Chen et al. 2018 find convergent), psi = theta/2 + sigma xi, theta
the dihedral angle and sigma = +-1 the edge's orientation in f, so

    beta_i = h (atan2(A, B) + sigma xi),  A = h sin(theta/2) = n_g . (a - c) / |n_f + n_g|,
    B = h cos(theta/2) = sqrt(h^2 - A^2)

(``half_hinge`` gives A, ``height_squared`` h^2).  The energy is then quadratic in each
xi.  The sin form, beta_i = h sin psi_i = A cos xi + sigma B sin xi (``angle=False``),
agrees to second order in psi but is periodic in xi: xi + pi turns the mid-edge normal
over and, on a flat stretch, costs nothing (a spurious crease a solve can settle in).
A free boundary edge has A = 0, B = h; a clamped edge keeps the rest normal n_c beyond
it: A = n_c . (a - c) with xi = 0.  With xi = 0 on every edge this is the mid-edge
average formulation, which misses half of the twist and does not converge on a clamped
plate.

Per face, with the rest metric A (2 x 2, same basis) and M = A^-1 (b - b_rest), the
Koiter bending energy of an isotropic plate of rigidity D [N m] and Poisson ratio nu,
plus stiffeners of rigidity D_k [N m] along rest unit directions t_k (in the same
basis: t^T A t = 1, bending along them measured by the normal curvature t^T (b -
b_rest) t), is

    W_f = area_f [D/2 (nu tr(M)^2 + (1 - nu) tr(M^2)) + sum_k D_k/2 (t_k^T (b - b_rest) t_k)^2]

which is quadratic in delta beta = beta - beta_rest: W_f = 1/2 delta^T K_f delta with a
constant 3 x 3 K_f (``face_stiffness``).  The derivatives of each beta_i by its four
vertices are exact (``half_hinge``): unit normals n = N / |N| with N = u x v, dn/dN =
P / |N| (P = I - n n^T), d2 n_i / dN_j dN_k = -(P_ik n_j + P_ij n_k + n_i P_jk) / |N|^2.

Energies in J, gradients in N, Hessians in N/m.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: db / dbeta_i in the (e1, e2) basis: b = sum_i beta_i B[i]
B_BASIS = -2.0 * np.array([[[1.0, 1.0], [1.0, 1.0]], [[1.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [0.0, 1.0]]])


# The half-hinge, height and mid-edge derivatives are element loops compiled by numba: per element they
# are products of 9 x 9 and 12 x 12 matrices, which numpy's stacked operations spend most of
# their time dispatching.  The loops allocate nothing per element (numba's small arrays are heap
# objects): every intermediate lives in scratch buffers made once per call.  error_model numpy: a
# degenerate element gives inf / nan (which the energy turns into +inf), not ZeroDivisionError.


@njit(cache=True, error_model="numpy")
def _cross_into(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True, error_model="numpy")
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True, error_model="numpy")
def _skew_into(v, out, r0, c0, scale):
    """out[r0:r0+3, c0:c0+3] += scale [v]x ([v]x w = v x w)."""
    out[r0 + 0, c0 + 1] -= scale * v[2]
    out[r0 + 0, c0 + 2] += scale * v[1]
    out[r0 + 1, c0 + 0] += scale * v[2]
    out[r0 + 1, c0 + 2] -= scale * v[0]
    out[r0 + 2, c0 + 0] -= scale * v[1]
    out[r0 + 2, c0 + 1] += scale * v[0]


@njit(cache=True, error_model="numpy")
def _normal_into(u, v, n, proj, jn):
    """For N = u x v: n = N / |N| into n, P = I - n n^T into proj, dN/d(u, v) = [-[v]x | [u]x]
    (3, 6) into jn; returns |N|."""
    _cross_into(u, v, n)
    ln = np.sqrt(_dot(n, n))
    for i in range(3):
        n[i] /= ln
    for i in range(3):
        for j in range(3):
            proj[i, j] = (1.0 if i == j else 0.0) - n[i] * n[j]
    jn[:, :] = 0.0
    _skew_into(v, jn, 0, 0, -1.0)
    _skew_into(u, jn, 0, 3, 1.0)
    return ln


@njit(cache=True, error_model="numpy")
def _mm_into(a, b, out, scale):
    """out = scale a b."""
    for i in range(a.shape[0]):
        for j in range(b.shape[1]):
            acc = 0.0
            for k in range(a.shape[1]):
                acc += a[i, k] * b[k, j]
            out[i, j] = scale * acc


@njit(cache=True, error_model="numpy")
def _congruence_into(j, h, tmp, out):
    """out = j^T h j (tmp: a buffer of j's shape)."""
    _mm_into(h, j, tmp, 1.0)
    for a in range(j.shape[1]):
        for b in range(j.shape[1]):
            acc = 0.0
            for k in range(j.shape[0]):
                acc += j[k, a] * tmp[k, b]
            out[a, b] = acc


@njit(cache=True, error_model="numpy")
def _add_normal_hessian(lam, n, ln, proj, jn, pl, hnn, tmp, cont, out, idx):
    """out[idx, idx] += sum_i lam_i d2 n_i / d(u, v)^2 for n = unit(u x v), weights lam (3,),
    jn = dN/d(u, v) (3, 6); pl (3,), hnn (3, 3), tmp (3, 6), cont (6, 6) are buffers."""
    for i in range(3):
        pl[i] = proj[i, 0] * lam[0] + proj[i, 1] * lam[1] + proj[i, 2] * lam[2]
    lam_n = _dot(lam, n)
    for i in range(3):
        for j in range(3):
            hnn[i, j] = -(n[i] * pl[j] + pl[i] * n[j] + lam_n * proj[i, j]) / (ln * ln)
    _congruence_into(jn, hnn, tmp, cont)
    # sum_j mu_j d2 N_j / du dv for N = u x v, mu = (dn/dN)^T lam = P lam / |N|:
    # mu . (u x v) = -u^T [mu]x v
    for i in range(3):
        pl[i] /= ln
    _skew_into(pl, cont, 0, 3, -1.0)
    _skew_into(pl, cont, 3, 0, 1.0)
    for a in range(6):
        for b in range(6):
            out[idx[a], idx[b]] += cont[a, b]


@njit(cache=True, error_model="numpy")
def _to_vertices(hz, out):
    """Hessian hz (3k, 3k) by the edge vectors z_i = p_(i+1) - p_0 into out (3(k+1), 3(k+1)) by
    the vertices (p_0, ..., p_k): out = T^T hz T, T the difference map, as block sums."""
    k = hz.shape[0] // 3
    out[:, :] = 0.0
    for i in range(k):
        for j in range(k):
            for r in range(3):
                for c in range(3):
                    z = hz[3 * i + r, 3 * j + c]
                    out[3 + 3 * i + r, 3 + 3 * j + c] = z
                    out[r, 3 + 3 * j + c] -= z
                    out[3 + 3 * i + r, c] -= z
                    out[r, c] += z


@njit(cache=True, error_model="numpy")
def _half_hinge_kernel(x, verts, rows, want_grad, want_hessian, beta, grad, hess):
    u, v, w, r = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    nf, ng = np.empty(3), np.empty(3)
    pf, pg = np.empty((3, 3)), np.empty((3, 3))
    jf, jg = np.empty((3, 6)), np.empty((3, 6))  # dN_f/d(u, v), dN_g/d(w, u)
    jnf, jng = np.empty((3, 6)), np.empty((3, 6))  # dn_f/d(u, v), dn_g/d(w, u)
    d_nf, d_ng, d_r = np.empty(3), np.empty(3), np.empty(3)
    tf, tg, gfu, gfv, ggw, ggu = np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    h_y, jy, tmp9, h_z = np.zeros((9, 9)), np.zeros((9, 9)), np.empty((9, 9)), np.empty((9, 9))
    pl, hnn, tmp36, cont = np.empty(3), np.empty((3, 3)), np.empty((3, 6)), np.empty((6, 6))
    idx_f = np.arange(6)
    idx_g = np.array([6, 7, 8, 0, 1, 2])  # (w, u) among (u, v, w)
    for e in rows:
        ia, ib, ic, id_ = verts[e, 0], verts[e, 1], verts[e, 2], verts[e, 3]
        for i in range(3):
            u[i], v[i], w[i] = x[ib, i] - x[ia, i], x[ic, i] - x[ia, i], x[id_, i] - x[ia, i]
            r[i] = -v[i]
        lf = _normal_into(u, v, nf, pf, jf)
        lg = _normal_into(w, u, ng, pg, jg)
        s = np.sqrt(2.0 + 2.0 * _dot(nf, ng))
        p = _dot(ng, r)
        beta[e] = p / s
        if not want_grad:
            continue
        s3, s5 = s**3, s**5
        # first derivatives by (n_f, n_g, r)
        for i in range(3):
            d_r[i] = ng[i] / s
            d_ng[i] = r[i] / s - (p / s3) * nf[i]
            d_nf[i] = -(p / s3) * ng[i]
        # through n = P N / |N|: d . dn = t . dN, t = P d / |N|; N_f = u x v gives
        # t . (du x v + u x dv) = du . (v x t) + dv . (t x u), N_g = w x u likewise
        for i in range(3):
            tf[i] = _dot(pf[i], d_nf) / lf
            tg[i] = _dot(pg[i], d_ng) / lg
        _cross_into(v, tf, gfu)
        _cross_into(tf, u, gfv)
        _cross_into(u, tg, ggw)
        _cross_into(tg, w, ggu)
        for k in range(3):
            gu, gv, gw = gfu[k] + ggu[k], gfv[k] - d_r[k], ggw[k]
            # (u, v, w) -> (a, b, c, d): u = b - a, v = c - a, w = d - a
            grad[e, 0, k] = -(gu + gv + gw)
            grad[e, 1, k], grad[e, 2, k], grad[e, 3, k] = gu, gv, gw
        if not want_hessian:
            continue
        _mm_into(pf, jf, jnf, 1.0 / lf)
        _mm_into(pg, jg, jng, 1.0 / lg)
        # second derivatives by y = (n_f, n_g, r); the (r, r) block is 0
        big = 3.0 * p / s5
        for i in range(3):
            for j in range(3):
                dij = 1.0 if i == j else 0.0
                h_y[i, j] = big * ng[i] * ng[j]
                h_y[3 + i, 3 + j] = -(r[i] * nf[j] + nf[i] * r[j]) / s3 + big * nf[i] * nf[j]
                h_fg = -(ng[i] * r[j] + p * dij) / s3 + big * ng[i] * nf[j]  # d2 / dn_f,i dn_g,j
                h_y[i, 3 + j] = h_y[3 + j, i] = h_fg
                h_rg = dij / s - ng[i] * nf[j] / s3  # d2 / dr_i dn_g,j
                h_y[6 + i, 3 + j] = h_y[3 + j, 6 + i] = h_rg
                h_rf = -ng[i] * ng[j] / s3  # d2 / dr_i dn_f,j
                h_y[6 + i, j] = h_y[j, 6 + i] = h_rf
        # Jacobian of y by z = (u, v, w): n_f(u, v), n_g(w, u), r = -v
        for i in range(3):
            for k in range(3):
                jy[i, k], jy[i, 3 + k] = jnf[i, k], jnf[i, 3 + k]
                jy[3 + i, 6 + k], jy[3 + i, k] = jng[i, k], jng[i, 3 + k]
            jy[6 + i, 3 + i] = -1.0
        _congruence_into(jy, h_y, tmp9, h_z)
        _add_normal_hessian(d_nf, nf, lf, pf, jf, pl, hnn, tmp36, cont, h_z, idx_f)
        _add_normal_hessian(d_ng, ng, lg, pg, jg, pl, hnn, tmp36, cont, h_z, idx_g)
        _to_vertices(h_z, hess[e])


def half_hinge(a, b, c, d, hessian=True, derivatives=True):
    """beta = n_g . (a - c) / |n_f + n_g| and its derivatives by (a, b, c, d).

    a, b (E, 3): edge endpoints, c: the opposite vertex of face f = (a, b, c), d: of the
    neighbour face g = (b, a, d) (both oriented alike).  Returns beta (E,), gradient
    (E, 4, 3) and Hessian (E, 12, 12) (or None), vertex order (a, b, c, d).
    """
    e = len(a)
    x = np.concatenate([np.asarray(p, float) for p in (a, b, c, d)])
    verts = np.arange(4 * e).reshape(4, e).T
    return half_hinge_at(x, verts, np.arange(e), hessian=hessian, derivatives=derivatives)


def half_hinge_at(x, verts, rows, hessian=True, derivatives=True):
    """``half_hinge`` of the hinges ``verts[rows]`` (vertex indices (a, b, c, d) into the
    positions x (N, 3)), read from x in place: beta (H,), gradient (H, 4, 3), Hessian
    (H, 12, 12) (or None) over all H = len(verts) hinges, zero on the rows not asked for."""
    x = np.ascontiguousarray(x, dtype=float)
    h = len(verts)
    want_h = derivatives and hessian
    beta = np.zeros(h)
    grad = np.zeros((h, 4, 3)) if derivatives else np.empty((0, 4, 3))
    hess = np.zeros((h, 12, 12)) if want_h else np.empty((0, 12, 12))
    _half_hinge_kernel(
        x, np.ascontiguousarray(verts, np.int64), np.asarray(rows, np.int64), derivatives, want_h, beta, grad, hess
    )
    return beta, (grad if derivatives else None), (hess if want_h else None)


@njit(cache=True, error_model="numpy")
def _height_squared_kernel(x, verts, derivatives, want_hessian, h2, grad, hess):
    u, v, big_n = np.empty(3), np.empty(3), np.empty(3)
    vn, nu = np.empty(3), np.empty(3)
    gp, gq, g = np.empty(6), np.zeros(6), np.empty(6)
    jn, h = np.zeros((3, 6)), np.empty((6, 6))
    for e in range(verts.shape[0]):
        ia, ib, ic = verts[e, 0], verts[e, 1], verts[e, 2]
        for i in range(3):
            u[i], v[i] = x[ib, i] - x[ia, i], x[ic, i] - x[ia, i]
        _cross_into(u, v, big_n)
        p = _dot(big_n, big_n)
        q = _dot(u, u)
        h2[e] = p / q
        if not derivatives:
            continue
        # p = N . N and q = u . u: gradients and Hessians by z = (u, v)
        _cross_into(v, big_n, vn)
        _cross_into(big_n, u, nu)
        for i in range(3):
            gp[i], gp[3 + i] = 2.0 * vn[i], 2.0 * nu[i]
            gq[i] = 2.0 * u[i]
        for i in range(6):
            g[i] = gp[i] / q - (p / q**2) * gq[i]
        for k in range(3):
            grad[e, 1, k], grad[e, 2, k] = g[k], g[3 + k]
            grad[e, 0, k] = -(g[k] + g[3 + k])
        if not want_hessian:
            continue
        jn[:, :] = 0.0  # dN / d(u, v)
        _skew_into(v, jn, 0, 0, -1.0)
        _skew_into(u, jn, 0, 3, 1.0)
        for i in range(6):
            for j in range(6):
                acc = 0.0
                for k in range(3):
                    acc += jn[k, i] * jn[k, j]
                h[i, j] = 2.0 * acc / q - (gp[i] * gq[j] + gq[i] * gp[j]) / q**2 + (2.0 * p / q**3) * gq[i] * gq[j]
        # hp's terms of d2 (N . N) / du dv = -2 [N]x, and - (p / q^2) d2q/du2 = - (2 p / q^2) I
        _skew_into(big_n, h, 0, 3, -2.0 / q)
        _skew_into(big_n, h, 3, 0, 2.0 / q)
        for i in range(3):
            h[i, i] -= 2.0 * p / q**2
        _to_vertices(h, hess[e])


def height_squared(a, b, c, derivatives=True, hessian=True):
    """H2 = h^2 = |(b - a) x (c - a)|^2 / |b - a|^2 (height of c over the edge a-b, squared)
    and its gradient (E, 3, 3) and Hessian (E, 9, 9) (or None) by (a, b, c)."""
    e = len(a)
    x = np.concatenate([np.asarray(p, float) for p in (a, b, c)])
    return height_squared_at(x, np.arange(3 * e).reshape(3, e).T, derivatives=derivatives, hessian=hessian)


def height_squared_at(x, verts, derivatives=True, hessian=True):
    """``height_squared`` of the triangles ``verts`` (E, 3) (vertex indices (a, b, c) into the
    positions x (N, 3)), read from x in place."""
    x = np.ascontiguousarray(x, dtype=float)
    e = len(verts)
    want_h = derivatives and hessian
    h2 = np.empty(e)
    grad = np.empty((e, 3, 3)) if derivatives else np.empty((0, 3, 3))
    hess = np.empty((e, 9, 9)) if want_h else np.empty((0, 9, 9))
    _height_squared_kernel(x, np.ascontiguousarray(verts, np.int64), derivatives, want_h, h2, grad, hess)
    return h2, (grad if derivatives else None), (hess if want_h else None)


@njit(cache=True, error_model="numpy")
def _mid_edge_kernel(a_val, a_grad, a_hess, h2, h2_grad, h2_hess, xi, sign, want_grad, want_hessian, beta, grad, hess):
    gb = np.empty(12)
    for e in range(a_val.shape[0]):
        av = a_val[e]
        bv = np.sqrt(h2[e] - av * av)
        cx, sx = np.cos(xi[e]), np.sin(xi[e])
        cs, sn = cx, sign[e] * sx
        beta[e] = av * cs + bv * sn
        if not want_grad:
            continue
        # B = sqrt(h^2 - A^2): dB = (dh^2 - 2 A dA) / (2 B)
        for i in range(12):
            gi = h2_grad[e, i] if i < 9 else 0.0
            gb[i] = (gi - 2.0 * av * a_grad[e, i]) / (2.0 * bv)
            grad[e, i] = cs * a_grad[e, i] + sn * gb[i]
        grad[e, 12] = -av * sx + sign[e] * bv * cx
        if not want_hessian:
            continue
        for i in range(12):
            for j in range(12):
                hh = h2_hess[e, i, j] if i < 9 and j < 9 else 0.0
                hb = (hh - 2.0 * a_grad[e, i] * a_grad[e, j] - 2.0 * av * a_hess[e, i, j]) / (2.0 * bv) - gb[i] * gb[
                    j
                ] / bv
                hess[e, i, j] = cs * a_hess[e, i, j] + sn * hb
            cross = -sx * a_grad[e, i] + sign[e] * cx * gb[i]
            hess[e, i, 12] = hess[e, 12, i] = cross
        hess[e, 12, 12] = -beta[e]


@njit(cache=True, error_model="numpy")
def _mid_edge_angle_kernel(
    a_val, a_grad, a_hess, h2, h2_grad, h2_hess, xi, sign, want_grad, want_hessian, beta, grad, hess
):
    # beta(u, v, xi) = h t, u = A, v = h^2, h = sqrt(v), B = sqrt(v - u^2), t = atan2(u, B) + sigma xi:
    # beta_u = h / B, beta_v = t / (2h) - u / (2 h B), beta_xi = sigma h, beta_uu = h u / B^3,
    # beta_uv = -u^2 / (2 h B^3), beta_vv = u / (4 h B^3) - t / (4 h^3), beta_vxi = sigma / (2h)
    gv = np.empty(12)
    for e in range(a_val.shape[0]):
        u, v = a_val[e], h2[e]
        h = np.sqrt(v)
        bv = np.sqrt(v - u * u)
        t = np.arctan2(u, bv) + sign[e] * xi[e]
        beta[e] = h * t
        if not want_grad:
            continue
        b3 = bv**3
        d_u, d_v = h / bv, t / (2.0 * h) - u / (2.0 * h * bv)
        for i in range(12):
            gv[i] = h2_grad[e, i] if i < 9 else 0.0
            grad[e, i] = d_u * a_grad[e, i] + d_v * gv[i]
        grad[e, 12] = sign[e] * h
        if not want_hessian:
            continue
        d_uu, d_uv = h * u / b3, -u * u / (2.0 * h * b3)
        d_vv = u / (4.0 * h * b3) - t / (4.0 * h**3)
        d_vxi = sign[e] / (2.0 * h)
        for i in range(12):
            ga = a_grad[e, i]
            for j in range(12):
                hh = h2_hess[e, i, j] if i < 9 and j < 9 else 0.0
                hess[e, i, j] = (
                    d_u * a_hess[e, i, j]
                    + d_v * hh
                    + d_uu * ga * a_grad[e, j]
                    + d_uv * (ga * gv[j] + gv[i] * a_grad[e, j])
                    + d_vv * gv[i] * gv[j]
                )
            hess[e, i, 12] = hess[e, 12, i] = d_vxi * gv[i]
        hess[e, 12, 12] = 0.0


def mid_edge(a_val, a_grad, a_hess, h2, h2_grad, h2_hess, xi, sign, hessian=True, derivatives=True, angle=True):
    """beta per half-hinge (module docstring) and its gradient (E, 13) and Hessian (E, 13, 13)
    (or None) by (a, b, c, d, xi): with ``angle``, beta = h (atan2(A, B) + sigma xi), the mid-edge
    normal's angle psi itself; otherwise beta = h sin psi = A cos xi + sigma B sin xi; B = sqrt(h^2
    - A^2).  From A (``half_hinge``: value (E,), gradient (E, 4, 3), Hessian (E, 12, 12); zeros
    on a free edge), h^2 (``height_squared``: (E,), (E, 3, 3), (E, 9, 9)), the angles xi (E,)
    [rad] and the edge orientations sigma (E,) = +-1.  Without derivatives (beta only) the
    gradients and Hessians are not read (None will do), without the Hessian the Hessians."""
    e = len(a_val)
    want_h = derivatives and hessian
    beta = np.empty(e)
    grad = np.empty((e, 13)) if derivatives else np.empty((0, 13))
    hess = np.empty((e, 13, 13)) if want_h else np.empty((0, 13, 13))
    (_mid_edge_angle_kernel if angle else _mid_edge_kernel)(
        np.ascontiguousarray(a_val, dtype=float),
        np.ascontiguousarray(a_grad, dtype=float).reshape(e, 12) if derivatives else np.empty((0, 12)),
        np.ascontiguousarray(a_hess, dtype=float) if want_h else np.empty((0, 12, 12)),
        np.ascontiguousarray(h2, dtype=float),
        np.ascontiguousarray(h2_grad, dtype=float).reshape(e, 9) if derivatives else np.empty((0, 9)),
        np.ascontiguousarray(h2_hess, dtype=float) if want_h else np.empty((0, 9, 9)),
        np.ascontiguousarray(xi, dtype=float),
        np.ascontiguousarray(sign, dtype=float),
        derivatives,
        want_h,
        beta,
        grad,
        hess,
    )
    return beta, (grad if derivatives else None), (hess if want_h else None)


def face_stiffness(metric, area, rigidity, poisson, stiffener_dirs=(), stiffener_rigidity=()):
    """K (F, 3, 3) [N m] with W_f = 1/2 (beta - beta_rest)^T K (beta - beta_rest).

    metric: rest metric A (F, 2, 2) in the (e1, e2) basis; area (F,) [m^2]; rigidity D
    (F,) [N m]; poisson nu (F,); stiffener_dirs: iterable of (F, 2) rest unit directions
    in the (e1, e2) basis; stiffener_rigidity: matching (F,) rigidities [N m] (0: none).
    """
    ainv = np.linalg.inv(metric)
    mb = np.einsum("fij,kjl->fkil", ainv, B_BASIS)  # A^-1 B_k
    tr = np.einsum("fkii->fk", mb)
    trmm = np.einsum("fkij,flji->fkl", mb, mb)
    k = (rigidity * poisson)[:, None, None] * np.einsum("fk,fl->fkl", tr, tr) + (rigidity * (1.0 - poisson))[
        :, None, None
    ] * trmm
    for t, dk in zip(stiffener_dirs, stiffener_rigidity):
        c = np.einsum("fi,kij,fj->fk", t, B_BASIS, t)
        k = k + dk[:, None, None] * np.einsum("fk,fl->fkl", c, c)
    return area[:, None, None] * k


def energy(beta, beta_rest, stiffness):
    """Bending energy (F,) [J] of faces from their beta (F, 3)."""
    d = beta - beta_rest
    return 0.5 * np.einsum("fi,fij,fj->f", d, stiffness, d)
