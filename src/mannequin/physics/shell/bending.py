"""Bending energy from a discrete second fundamental form (mid-edge normals).

Mid-edge normals (libshell's mid-edge formulations; Weischedel 2012; Grinspun et al.
2006 "Computing discrete shape operators"): on each edge a unit normal perpendicular to
the edge, and the normal field is linear on a face through its three mid-edge values.  For face f with vertices p0,
p1, p2 (edge i opposite p_i) its
second fundamental form in the basis e1 = p1 - p0, e2 = p2 - p0 is

    b = -2 [[beta0 + beta1, beta0], [beta0, beta0 + beta2]],

    beta_i = h_i sin(psi_i),

for edge i = (a, b) with f's opposite vertex c = p_i: h_i the height of c over the edge
and psi_i the angle from n_f to the mid-edge normal (towards the outside of f).  With
the edge's own unknown xi (``model.py``: one per edge, the Morley-like mid-edge angle
formulation that Chen et al. 2018 find convergent), psi = theta/2 + sigma xi, theta
the dihedral angle and sigma = +-1 the edge's orientation in f, so

    beta_i = A cos xi + sigma B sin xi,  A = h sin(theta/2) = n_g . (a - c) / |n_f + n_g|,
    B = h cos(theta/2) = sqrt(h^2 - A^2)

(``half_hinge`` gives A, ``height_squared`` h^2).  A free boundary edge has A = 0,
B = h; a clamped edge keeps the rest normal n_c beyond it: beta = n_c . (a - c).
With xi = 0 on every edge this is the mid-edge average formulation, which misses half
of the twist and does not converge on a clamped plate.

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

#: db / dbeta_i in the (e1, e2) basis: b = sum_i beta_i B[i]
B_BASIS = -2.0 * np.array([[[1.0, 1.0], [1.0, 1.0]], [[1.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [0.0, 1.0]]])


def _skew(v):
    """[v]x (E, 3, 3): [v]x w = v x w."""
    z = np.zeros(v.shape[0])
    return np.stack(
        [np.stack([z, -v[:, 2], v[:, 1]], 1), np.stack([v[:, 2], z, -v[:, 0]], 1), np.stack([-v[:, 1], v[:, 0], z], 1)],
        1,
    )


def _unit_normal_terms(u, v):
    """n, dn/du, dn/dv (E, 3, 3), and the pieces for its second derivative, of n = unit(u x v)."""
    big_n = np.cross(u, v)
    ln = np.linalg.norm(big_n, axis=1)
    n = big_n / ln[:, None]
    proj = np.eye(3)[None] - np.einsum("ei,ej->eij", n, n)
    dn_dn = proj / ln[:, None, None]
    jn_u = -_skew(v)  # d(u x v)/du
    jn_v = _skew(u)  # d(u x v)/dv
    return n, ln, proj, dn_dn, jn_u, jn_v


def _contract_normal_hessian(lam, n, ln, proj, dn_dn, jn_u, jn_v):
    """sum_i lam_i d2 n_i / d(u, v)^2 as (E, 6, 6) for n = unit(u x v), weights lam (E, 3)."""
    pl = np.einsum("eij,ej->ei", proj, lam)
    ln_ = np.einsum("ei,ei->e", lam, n)
    h_nn = (
        -(np.einsum("ej,ek->ejk", n, pl) + np.einsum("ej,ek->ejk", pl, n) + ln_[:, None, None] * proj)
        / (ln * ln)[:, None, None]
    )
    jn = np.concatenate([jn_u, jn_v], axis=2)  # (E, 3, 6)
    out = np.matmul(np.matmul(np.transpose(jn, (0, 2, 1)), h_nn), jn)
    mu = np.einsum("ej,eji->ei", lam, dn_dn)  # weights on N
    # sum_j mu_j d2 N_j / du dv for N = u x v: mu . (u x v) = -u^T [mu]x v
    s = _skew(mu)
    out[:, :3, 3:] -= s
    out[:, 3:, :3] += s  # (-[mu]x)^T = [mu]x
    return out


def half_hinge(a, b, c, d, hessian=True):
    """beta = n_g . (a - c) / |n_f + n_g| and its derivatives by (a, b, c, d).

    a, b (E, 3): edge endpoints, c: the opposite vertex of face f = (a, b, c), d: of the
    neighbour face g = (b, a, d) (both oriented alike).  Returns beta (E,), gradient
    (E, 4, 3) and Hessian (E, 12, 12) (or None), vertex order (a, b, c, d).
    """
    u, v, w = b - a, c - a, d - a
    nf, lf, pf, dnf, jfu, jfv = _unit_normal_terms(u, v)  # N_f = u x v
    ng, lg, pg, dng, jgw, jgu = _unit_normal_terms(w, u)  # N_g = w x u
    r = -v
    cc = np.einsum("ei,ei->e", nf, ng)
    s = np.sqrt(2.0 + 2.0 * cc)
    p = np.einsum("ei,ei->e", ng, r)
    beta = p / s
    s3 = s**3
    # first derivatives by (n_f, n_g, r)
    d_r = ng / s[:, None]
    d_ng = r / s[:, None] - (p / s3)[:, None] * nf
    d_nf = -(p / s3)[:, None] * ng
    # chain to (u, v, w): n_f(u, v), n_g(w, u), r(v)
    jnf = np.matmul(dnf, np.concatenate([jfu, jfv], 2))  # (E, 3, 6): (u, v)
    jng = np.matmul(dng, np.concatenate([jgw, jgu], 2))  # (E, 3, 6): (w, u)
    g_uvw = np.zeros((len(a), 9))
    g_nf = np.einsum("ei,eik->ek", d_nf, jnf)
    g_ng = np.einsum("ei,eik->ek", d_ng, jng)
    g_uvw[:, 0:3] += g_nf[:, :3]
    g_uvw[:, 3:6] += g_nf[:, 3:] - d_r
    g_uvw[:, 6:9] += g_ng[:, :3]
    g_uvw[:, 0:3] += g_ng[:, 3:]
    # (u, v, w) -> (a, b, c, d): u = b - a, v = c - a, w = d - a
    g = np.empty((len(a), 4, 3))
    gu, gv, gw = g_uvw[:, 0:3], g_uvw[:, 3:6], g_uvw[:, 6:9]
    g[:, 0] = -(gu + gv + gw)
    g[:, 1], g[:, 2], g[:, 3] = gu, gv, gw
    if not hessian:
        return beta, g, None
    eye = np.eye(3)[None]
    ngnf = np.einsum("ei,ej->eij", ng, nf)
    # second derivatives by y = (n_f, n_g, r): blocks
    h_y = np.zeros((len(a), 9, 9))
    h_y[:, 0:3, 0:3] = (3.0 * p / s**5)[:, None, None] * np.einsum("ei,ej->eij", ng, ng)
    h_y[:, 3:6, 3:6] = -(np.einsum("ei,ej->eij", r, nf) + np.einsum("ei,ej->eij", nf, r)) / s3[:, None, None] + (
        3.0 * p / s**5
    )[:, None, None] * np.einsum("ei,ej->eij", nf, nf)
    h_fg = (
        -(np.einsum("ei,ej->eij", ng, r) + p[:, None, None] * eye) / s3[:, None, None]
        + (3.0 * p / s**5)[:, None, None] * ngnf
    )  # d2 / dn_f dn_g (row n_f)
    h_y[:, 0:3, 3:6] = h_fg
    h_y[:, 3:6, 0:3] = np.transpose(h_fg, (0, 2, 1))
    h_rg = eye / s[:, None, None] - np.einsum("ei,ej->eij", ng, nf) / s3[:, None, None]  # d2/dr dn_g
    h_rf = -np.einsum("ei,ej->eij", ng, ng) / s3[:, None, None]  # d2/dr dn_f
    h_y[:, 6:9, 3:6] = h_rg
    h_y[:, 3:6, 6:9] = np.transpose(h_rg, (0, 2, 1))
    h_y[:, 6:9, 0:3] = h_rf
    h_y[:, 0:3, 6:9] = np.transpose(h_rf, (0, 2, 1))
    # Jacobian of y by z = (u, v, w)
    jy = np.zeros((len(a), 9, 9))
    jy[:, 0:3, 0:6] = jnf
    jy[:, 3:6, 6:9] = jng[:, :, :3]
    jy[:, 3:6, 0:3] = jng[:, :, 3:]
    jy[:, 6:9, 3:6] = -eye
    h_z = np.matmul(np.matmul(np.transpose(jy, (0, 2, 1)), h_y), jy)
    hf = _contract_normal_hessian(d_nf, nf, lf, pf, dnf, jfu, jfv)  # over (u, v)
    h_z[:, 0:6, 0:6] += hf
    hg = _contract_normal_hessian(d_ng, ng, lg, pg, dng, jgw, jgu)  # over (w, u)
    idx = np.r_[6:9, 0:3]
    h_z[:, idx[:, None], idx[None, :]] += hg
    # z -> (a, b, c, d)
    t = np.zeros((9, 12))
    for k, col in ((0, 3), (1, 6), (2, 9)):  # u = b - a, v = c - a, w = d - a
        t[3 * k : 3 * k + 3, col : col + 3] = np.eye(3)
        t[3 * k : 3 * k + 3, 0:3] = -np.eye(3)
    h = np.matmul(np.matmul(t.T, h_z), t)
    return beta, g, h


def height_squared(a, b, c, derivatives=True, hessian=True):
    """H2 = h^2 = |(b - a) x (c - a)|^2 / |b - a|^2 (height of c over the edge a-b, squared)
    and its gradient (E, 3, 3) and Hessian (E, 9, 9) (or None) by (a, b, c)."""
    u, v = b - a, c - a
    big_n = np.cross(u, v)
    p = np.einsum("ei,ei->e", big_n, big_n)
    q = np.einsum("ei,ei->e", u, u)
    h2 = p / q
    if not derivatives:
        return h2, None, None
    e = len(a)
    # p = N . N: gradient and Hessian by z = (u, v)
    gp = np.concatenate([2.0 * np.cross(v, big_n), 2.0 * np.cross(big_n, u)], 1)
    gq = np.concatenate([2.0 * u, np.zeros((e, 3))], 1)
    g = gp / q[:, None] - (p / q**2)[:, None] * gq
    # (u, v) -> (a, b, c)
    g3 = np.empty((e, 3, 3))
    g3[:, 1], g3[:, 2] = g[:, :3], g[:, 3:]
    g3[:, 0] = -(g[:, :3] + g[:, 3:])
    if not hessian:
        return h2, g3, None
    jn = np.concatenate([-_skew(v), _skew(u)], 2)  # dN / d(u, v)
    hp = 2.0 * np.matmul(np.transpose(jn, (0, 2, 1)), jn)
    sn = _skew(big_n)
    hp[:, :3, 3:] -= 2.0 * sn
    hp[:, 3:, :3] += 2.0 * sn
    hq = np.zeros((e, 6, 6))
    hq[:, :3, :3] = 2.0 * np.eye(3)
    h = (
        hp / q[:, None, None]
        - (np.einsum("ei,ej->eij", gp, gq) + np.einsum("ei,ej->eij", gq, gp)) / (q**2)[:, None, None]
        + (2.0 * p / q**3)[:, None, None] * np.einsum("ei,ej->eij", gq, gq)
        - (p / q**2)[:, None, None] * hq
    )
    t = np.zeros((6, 9))
    t[0:3, 3:6] = t[3:6, 6:9] = np.eye(3)
    t[0:3, 0:3] = t[3:6, 0:3] = -np.eye(3)
    return h2, g3, np.matmul(np.matmul(t.T, h), t)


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
