"""Laplacian mesh deformation with rotated Laplacian coordinates (paper eq. 12-13).

Uniform graph Laplacian (eq. 12), d_i the number of neighbours of v_i::

    delta_i = L(v_i) = v_i - 1/d_i sum_{j in N(i)} v_j

Deformation (eq. 13) with soft (weighted least-squares) linear constraints
C x = t, where each row of C is a barycentric combination of vertices (a single
1 for a constrained vertex, (alpha, beta, gamma) for a point on a triangle)::

    min_x  sum_i ||L(x)_i - R_i delta_i||^2 + w^2 ||C x - t||^2
    (L^T L + w^2 C^T C) x = L^T (R delta) + w^2 C^T t

The matrix does not depend on the command: it is factorised once
(scipy.sparse.linalg.splu) and every solve is three back-substitutions.

R_i (the ASAP step of the paper) is the rotation that best maps the rest
one-ring edges of v_i onto the current ones (Kabsch / SVD); alternating the
rotation fit and the linear solve a few times makes the result follow large
rotations, which plain Laplacian editing (R_i = I) cannot: it shears and
shrinks rotated parts (tested).

For fixed rotations x is affine in the constraint targets, so with targets
t = t0 + T q (q the joint positions) x = b + A q; ``linear_response`` returns
A and b, exact for the plain Laplacian and a frozen-rotation linearisation for
the rotated one.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from mannequin.geometry.skin import vertex_normals


def edges_from_cells(cells):
    """Unique undirected edges (E, 2) of triangles (F, 3) or tetrahedra (T, 4)."""
    cells = np.asarray(cells, dtype=np.int64)
    k = cells.shape[1]
    pairs = np.array([(a, b) for a in range(k) for b in range(a + 1, k)])
    e = np.sort(cells[:, pairs].reshape(-1, 2), axis=1)
    return np.unique(e, axis=0)


def uniform_laplacian(n, edges):
    """Sparse L = I - D^-1 A (n, n) of the graph with ``edges`` (eq. 12)."""
    e = np.asarray(edges, dtype=np.int64)
    a = sp.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                      shape=(n, n)).tocsr()
    deg = np.asarray(a.sum(axis=1)).ravel()
    if np.any(deg == 0):
        raise ValueError(f"{int(np.sum(deg == 0))} isolated vertices: Laplacian undefined")
    return (sp.identity(n, format="csr") - sp.diags(1.0 / deg) @ a).tocsr()


def point_constraints(n, vertex_ids):
    """Constraint matrix (k, n) with one 1 per row: vertex vertex_ids[r] is held."""
    v = np.asarray(vertex_ids, dtype=np.int64)
    return sp.csr_matrix((np.ones(v.size), (np.arange(v.size), v)), shape=(v.size, n))


def barycentric_constraints(n, triangles, weights):
    """Constraint matrix (k, n): row r = sum_c weights[r, c] x[triangles[r, c]] (alpha+beta+gamma = 1)."""
    tri = np.asarray(triangles, dtype=np.int64)
    w = np.asarray(weights, dtype=float)
    if tri.shape != w.shape:
        raise ValueError("triangles and weights must have the same shape")
    if not np.allclose(w.sum(axis=1), 1.0):
        raise ValueError("barycentric weights must sum to 1 per row")
    rows = np.repeat(np.arange(tri.shape[0]), tri.shape[1])
    return sp.csr_matrix((w.ravel(), (rows, tri.ravel())), shape=(tri.shape[0], n))


def edge_incidence(n, edges):
    """Sparse (n, E) matrix with a 1 at both end vertices of every edge."""
    e = np.asarray(edges, dtype=np.int64)
    k = np.arange(len(e))
    return sp.csr_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[k, k])), shape=(n, len(e)))


def _cofactor(a):
    """Cofactor matrices (n, 3, 3): cof(A) = det(A) A^-T, row i = row(i+1) x row(i+2)."""
    r0, r1, r2 = a[:, 0], a[:, 1], a[:, 2]
    return np.stack([np.cross(r1, r2), np.cross(r2, r0), np.cross(r0, r1)], axis=1)


def polar_rotation(m, iterations=12):
    """Orthogonal polar factor of each (n, 3, 3) matrix with det > 0, by scaled Newton.

    X <- (g X + X^-T / g) / 2, g = |det X|^(-1/3); X^-T = cof(X) / det(X) in
    closed form, so the whole batch is a few array operations (numpy's batched
    SVD costs ~15 us per 3x3).  Matrices with det <= 0 or ill-conditioned fall
    back to the SVD with the sign fix.
    """
    x = np.array(m, dtype=float)
    scale = np.linalg.norm(x, axis=(1, 2))
    det0 = np.linalg.det(x)
    good = (scale > 0) & (det0 > 1e-6 * scale**3)
    x[good] /= scale[good, None, None]
    xg = x[good]
    for _ in range(iterations):
        c = _cofactor(xg)
        d = np.einsum("nij,nij->n", xg, c) / 3.0  # det X = (1/3) sum X_ij cof_ij
        g = np.abs(d) ** (-1.0 / 3.0)
        new = 0.5 * (g[:, None, None] * xg + c / (g * d)[:, None, None])
        done = new.size == 0 or np.abs(new - xg).max() < 1e-13
        xg = new
        if done:
            break
    out = np.empty_like(x)
    out[good] = xg
    out[scale == 0] = np.eye(3)  # no information (e.g. no edges): identity
    bad = ~good & (scale > 0)
    if np.any(bad):
        u, _, vt = np.linalg.svd(np.asarray(m, float)[bad])
        r = u @ vt
        neg = np.linalg.det(r) < 0
        u[neg, :, 2] *= -1.0
        out[bad] = u @ vt
    return out


def fit_rotations(rest, current, edges, incidence=None, normals=None):
    """Per-vertex rotations (n, 3, 3) best mapping rest one-ring edges to current ones.

    S_i = sum over edges at i of e0 e1^T (plus w n0 n1^T with the rest and
    current vertex normals for a surface, which makes S_i full rank);
    R_i = argmax tr(R S_i) = orthogonal polar factor of S_i^T (Kabsch).
    normals: optional pair (n0 (n, 3), n1 (n, 3)).
    """
    e = np.asarray(edges)
    d0 = rest[e[:, 1]] - rest[e[:, 0]]
    d1 = current[e[:, 1]] - current[e[:, 0]]
    outer = (d0[:, :, None] * d1[:, None, :]).reshape(-1, 9)
    inc = edge_incidence(rest.shape[0], e) if incidence is None else incidence
    s = (inc @ outer).reshape(-1, 3, 3)
    if normals is not None:
        n0, n1 = normals
        w = (inc @ np.einsum("ei,ei->e", d0, d0)) / np.maximum(np.asarray(inc.sum(axis=1)).ravel(), 1)
        s = s + w[:, None, None] * n0[:, :, None] * n1[:, None, :]
    return polar_rotation(np.transpose(s, (0, 2, 1)))


class LaplacianDeformer:
    """Factorised Laplacian deformation of a vertex graph under soft linear constraints.

    rest_m: (n, 3) rest positions [m]; edges: (E, 2); constraints: sparse (k, n)
    barycentric rows; weight: w, the constraint weight relative to the
    Laplacian rows (large = nearly hard constraints); faces: triangles when the
    graph is a surface (adds the normal term to the rotation fit).
    """

    def __init__(self, rest_m, edges, constraints, weight=100.0, faces=None):
        self.rest_m = np.asarray(rest_m, dtype=float)
        n = self.rest_m.shape[0]
        self.edges = np.asarray(edges, dtype=np.int64)
        self.lap = uniform_laplacian(n, self.edges)
        self.c = sp.csr_matrix(constraints)
        if self.c.shape[1] != n:
            raise ValueError(f"constraints have {self.c.shape[1]} columns for {n} vertices")
        self.weight = float(weight)
        self.delta = self.lap @ self.rest_m
        k = (self.lap.T @ self.lap + self.weight**2 * (self.c.T @ self.c)).tocsc()
        try:
            self._lu = spla.splu(k)
        except RuntimeError as exc:
            raise ValueError("Laplacian system is singular: constrain at least one vertex "
                             "of every connected component") from exc
        self._lt = self.lap.T.tocsr()
        self._wct = (self.weight**2 * self.c.T).tocsr()
        # seed rotations: each constraint row is represented by its dominant vertex;
        # edges between two such vertices carry the handles' rigid motion
        cc = self.c.tocsr()
        self._dom = np.asarray(abs(cc).argmax(axis=1)).ravel()
        self._dom_offset = self.rest_m[self._dom] - cc @ self.rest_m
        is_dom = np.zeros(n, bool)
        is_dom[self._dom] = True
        self._handle_edges = self.edges[is_dom[self.edges[:, 0]] & is_dom[self.edges[:, 1]]]
        self._inc = edge_incidence(n, self.edges)
        self.faces = None if faces is None else np.asarray(faces, dtype=np.int64)
        self._n0 = None if faces is None else vertex_normals(self.rest_m, self.faces)
        self._handle_inc = edge_incidence(n, self._handle_edges)

    def _solve(self, rhs):
        return self._lu.solve(np.ascontiguousarray(rhs))

    def deform(self, targets_m, rotate=True, iterations=3):
        """Deformed positions (n, 3) [m] for constraint targets (k, 3) [m].

        rotate=False is plain Laplacian editing (R_i = I); rotate=True alternates
        ``iterations`` rotation fits with the linear solve.
        """
        t = np.asarray(targets_m, dtype=float)
        if t.shape != (self.c.shape[0], 3):
            raise ValueError(f"targets must be ({self.c.shape[0]}, 3), got {t.shape}")
        ct = self._wct @ t
        if not rotate:
            return self._solve(self._lt @ self.delta + ct)
        r = self.seed_rotations(t)
        x = self._solve(self._lt @ np.einsum("nij,nj->ni", r, self.delta) + ct)
        for _ in range(int(iterations)):
            x = self._solve(self.rotated_delta_rhs(x) + ct)
        return x

    def seed_rotations(self, targets_m):
        """Initial rotation field (n, 3, 3): handle rotations, smoothly interpolated.

        Rotations are fitted on edges whose both ends are constrained (the
        handles' own rigid motion), interpolated over the mesh with the same
        factorised operator (biharmonic-like, R = const is reproduced exactly)
        and projected back onto SO(3).  Without this seed the local/global
        alternation starts from the shrunken plain-Laplacian solution and
        converges very slowly for large rotations.
        """
        xg = self.rest_m.copy()
        xg[self._dom] = np.asarray(targets_m, float) + self._dom_offset
        e = self._handle_edges
        d0 = self.rest_m[e[:, 1]] - self.rest_m[e[:, 0]]
        d1 = xg[e[:, 1]] - xg[e[:, 0]]
        if e.size == 0 or np.abs(d1 - d0).max() <= 1e-12 * np.abs(d0).max():
            # every handle only translates (the actuators' case): R = I, no fit needed
            return np.broadcast_to(np.eye(3), (self.rest_m.shape[0], 3, 3))
        r_handles = fit_rotations(self.rest_m, xg, self._handle_edges, self._handle_inc)[self._dom]
        if np.abs(r_handles - np.eye(3)).max() < 1e-9:  # handles only translate: R = I
            return np.broadcast_to(np.eye(3), (self.rest_m.shape[0], 3, 3))
        field = self._solve(self._wct @ r_handles.reshape(-1, 9)).reshape(-1, 3, 3)
        u, _, vt = np.linalg.svd(field)
        r = u @ vt
        neg = np.linalg.det(r) < 0
        if np.any(neg):
            u = u.copy()
            u[neg, :, 2] *= -1.0
            r = u @ vt
        return r

    def rotated_delta_rhs(self, x):
        """L^T R(x) delta for rotations fitted at positions x (n, 3)."""
        return self._lt @ np.einsum("nij,nj->ni", self.rotations(x), self.delta)

    def rotations(self, x):
        """Fitted per-vertex rotations (n, 3, 3) at positions x."""
        normals = None if self.faces is None else (self._n0, vertex_normals(x, self.faces))
        return fit_rotations(self.rest_m, x, self.edges, self._inc, normals)

    def linear_response(self, t0_m, t_per_joint, delta_rhs=None, rows=None):
        """Affine map x = b + A q for targets t = t0 + T q.

        t0_m: (k, 3) targets at q = 0 [m]; t_per_joint: (k, 3, nq) target
        change per unit joint position; delta_rhs: L^T R delta (default R = I);
        rows: vertex subset of the output.  Returns (A (3 m, nq), b (3 m,)),
        row order (vertex, xyz), units m per joint unit and m.
        """
        tq = np.asarray(t_per_joint, dtype=float)
        nq = tq.shape[2]
        rhs0 = self._lt @ self.delta if delta_rhs is None else delta_rhs
        b = self._solve(rhs0 + self._wct @ np.asarray(t0_m, float))
        cols = self._wct @ tq.reshape(tq.shape[0], 3 * nq)  # (n, 3 nq)
        sol = self._solve(cols).reshape(-1, 3, nq)
        if rows is not None:
            b, sol = b[rows], sol[rows]
        return sol.reshape(-1, nq), b.ravel()
