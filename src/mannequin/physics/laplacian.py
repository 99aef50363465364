"""Laplacian mesh deformation with rotated Laplacian coordinates (paper eq. 12-13).

Uniform graph Laplacian (eq. 12), d_i the number of neighbours of v_i::

    delta_i = L(v_i) = v_i - 1/d_i sum_{j in N(i)} v_j

Deformation (eq. 13) with soft (weighted least-squares) linear constraints
C x = t, where each row of C is a barycentric combination of vertices (a single
1 for a constrained vertex, (alpha, beta, gamma) for a point on a triangle)::

    min_x  sum_i ||L(x)_i - R_i delta_i||^2 + w^2 ||C x - t||^2
    (L^T L + w^2 C^T C) x = L^T (R delta) + w^2 C^T t

The matrix does not depend on the command: it is Cholesky-factorised once
(``linsolve.SpdFactor``) and every solve is one back-substitution
with the three right-hand sides x, y, z.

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
from scipy.sparse.csgraph import connected_components

from mannequin.geometry.skin import face_incidence, vertex_normals

from . import linsolve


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
    a = sp.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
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


# cof(X)_ij = X_(i+1)(j+1) X_(i+2)(j+2) - X_(i+1)(j+2) X_(i+2)(j+1) (indices mod 3) as gathers of
# the rows of a (9, n) entry-major batch: one cofactor step is four gathers and three products
_I = np.arange(3)
_COF = [((3 * ((_I[:, None] + a) % 3) + (_I[None, :] + b) % 3).ravel()) for a, b in ((1, 1), (2, 2), (1, 2), (2, 1))]


def _cofactor_soa(x):
    """Cofactors (9, n) of matrices stored as (9, n), row 3 i + j = entry (i, j): cof(X) = det(X) X^-T."""
    return x[_COF[0]] * x[_COF[1]] - x[_COF[2]] * x[_COF[3]]


#: scaled Newton steps taken before the first convergence test (a step from a converged R returns R)
_UNCHECKED_ITERATIONS = 3
#: a matrix whose Newton update is below this leaves the loop with the updated iterate: the
#: iteration converges quadratically (error ~ update^2 / 2), so that iterate is exact to ~1e-17
_POLAR_UPDATE_TOL = 1e-8


def polar_rotation_soa(m, iterations=12):
    """Orthogonal polar factors (3, 3, n) of (3, 3, n) matrices (entry [i, j, k] = M_k[i, j]).

    Scaled Newton, X <- (g X + X^-T / g) / 2 with g = |det X|^(-1/3) and
    X^-T = cof(X) / det(X) in closed form.  The batch is stored entry-major
    so that every step is a dozen operations on contiguous arrays (numpy's
    batched SVD costs ~15 us per 3x3); a matrix leaves the loop once its
    update is below 1e-8 (quadratic convergence: its new iterate is exact to
    round-off).  Matrices with det <= 0 or ill-conditioned fall back to the
    SVD with the sign fix.
    """
    m = np.asarray(m, dtype=float)
    n = m.shape[2]
    flat = m.reshape(9, n)
    scale = np.sqrt(np.einsum("kn,kn->n", flat, flat))
    det0 = np.einsum("kn,kn->n", flat[:3], _cofactor_soa(flat)[:3])
    good = (scale > 0) & (det0 > 1e-6 * scale**3)
    out = np.empty((9, n))
    idx = np.flatnonzero(good)
    xg = flat[:, idx] / scale[idx]
    for it in range(iterations):
        if idx.size == 0:
            break
        c = _cofactor_soa(xg)
        d = np.einsum("kn,kn->n", xg[:3], c[:3])  # det X, expanded along row 0
        g = np.abs(d) ** (-1.0 / 3.0)
        new = (0.5 * g) * xg + c * (0.5 / (g * d))
        if it < _UNCHECKED_ITERATIONS:  # nothing converges this early; extra steps keep a converged R
            xg = new
            continue
        moving = np.abs(new - xg).max(axis=0) >= _POLAR_UPDATE_TOL
        if moving.all():
            xg = new
            continue
        out[:, idx[~moving]] = new[:, ~moving]
        idx, xg = idx[moving], new[:, moving]
    out[:, idx] = xg  # iteration limit reached: best iterate
    out[:, scale == 0] = np.eye(3).reshape(9, 1)  # no information (e.g. no edges): identity
    bad = np.flatnonzero(~good & (scale > 0))
    if bad.size:
        u, _, vt = np.linalg.svd(np.moveaxis(m[:, :, bad], 2, 0))
        neg = np.linalg.det(u @ vt) < 0
        u[neg, :, 2] *= -1.0
        out[:, bad] = np.moveaxis(u @ vt, 0, 2).reshape(9, -1)
    return out.reshape(3, 3, n)


def polar_rotation(m, iterations=12):
    """Orthogonal polar factor of each (n, 3, 3) matrix (see ``polar_rotation_soa``)."""
    return np.moveaxis(polar_rotation_soa(np.moveaxis(np.asarray(m, dtype=float), 0, 2), iterations), 2, 0)


class RotationFit:
    """Per-vertex rotations best mapping rest one-ring edges to current ones (Kabsch).

    S_i = sum over edges e at i of e0 e1^T (plus w_i n0_i n1_i^T with the rest
    and current vertex normals for a surface (``faces`` given), which makes
    S_i full rank; w_i the mean squared rest length of the edges at i);
    R_i = argmax tr(R S_i) = orthogonal polar factor of S_i^T.

    e1 = x[b] - x[a] is linear in x, so S is one precomputed sparse operator
    applied to x: S[:, a, b] = M_a x[:, b], M_a = Inc diag(e0_a) D (Inc the
    (n, E) edge incidence, D the (E, n) edge difference).
    """

    def __init__(self, rest_m, edges, faces=None):
        rest = np.asarray(rest_m, dtype=float)
        e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        n, k = rest.shape[0], len(e)
        self.n = n
        d0 = rest[e[:, 1]] - rest[e[:, 0]]
        inc = edge_incidence(n, e)
        diff = sp.csr_matrix(
            (np.r_[-np.ones(k), np.ones(k)], (np.r_[np.arange(k), np.arange(k)], np.r_[e[:, 0], e[:, 1]])), shape=(k, n)
        )
        self._op = sp.vstack([inc @ sp.diags(d0[:, a]) @ diff for a in range(3)]).tocsr()
        self.faces = None if faces is None else np.asarray(faces, dtype=np.int64)
        if self.faces is not None:
            w = (inc @ np.einsum("ei,ei->e", d0, d0)) / np.maximum(np.asarray(inc.sum(axis=1)).ravel(), 1)
            self._incidence = face_incidence(self.faces, len(rest))
            self._wn0 = (w[:, None] * vertex_normals(rest, self.faces, self._incidence)).T  # (3, n)

    def soa(self, x):
        """Rotations (3, 3, n) at positions x (n, 3) [m], entry [i, j, k] = R_k[i, j]."""
        # st[p, q, i] = S_i[q, p] (the transposed S_i, entry-major)
        st = np.transpose((self._op @ np.asarray(x, dtype=float)).reshape(3, self.n, 3), (2, 0, 1))
        if self.faces is not None:
            st = st + vertex_normals(x, self.faces, self._incidence).T[:, None, :] * self._wn0[None, :, :]
        return polar_rotation_soa(st)

    def __call__(self, x):
        """Rotations (n, 3, 3) at positions x (n, 3) [m]."""
        return np.moveaxis(self.soa(x), 2, 0)


def rotate_soa(r, v):
    """R_k v_k for rotations (3, 3, n) (entry-major) and vectors (n, 3); returns (n, 3)."""
    return np.einsum("ijn,nj->ni", r, v)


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
        _require_constrained_components(n, self.edges, self.c)
        self.weight = float(weight)
        self.delta = self.lap @ self.rest_m
        k = (self.lap.T @ self.lap + self.weight**2 * (self.c.T @ self.c)).tocsc()
        try:
            self._factor = linsolve.SpdFactor.of(k, supernodal=False)
        except linsolve.NotPositiveDefinite as exc:  # semidefinite up to round-off
            raise ValueError(
                "Laplacian system is singular: constrain at least one vertex of every connected component"
            ) from exc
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
        self.faces = None if faces is None else np.asarray(faces, dtype=np.int64)
        self._fit = RotationFit(self.rest_m, self.edges, self.faces)
        self._handle_fit = RotationFit(self.rest_m, self._handle_edges)

    def _solve(self, rhs):
        return self._factor.solve(rhs)

    def deform(self, targets_m, rotate=True, iterations=3, plain_m=None):
        """Deformed positions (n, 3) [m] for constraint targets (k, 3) [m].

        rotate=False is plain Laplacian editing (R_i = I); rotate=True alternates
        ``iterations`` rotation fits with the linear solve.  plain_m: the plain
        solution (n, 3) for these targets when the caller has it (e.g. from
        ``linear_response``); it is the first iterate whenever the seed
        rotations are the identity, which saves one solve.
        """
        t = np.asarray(targets_m, dtype=float)
        if t.shape != (self.c.shape[0], 3):
            raise ValueError(f"targets must be ({self.c.shape[0]}, 3), got {t.shape}")
        ct = self._wct @ t
        if not rotate:
            return self._solve(self._lt @ self.delta + ct) if plain_m is None else np.array(plain_m, float)
        r = self._seed(t)
        if r is None:  # handles only translate: the first iterate is the plain solution
            x = (
                self._solve(self._lt @ self.delta + ct)
                if plain_m is None
                else np.asarray(plain_m, dtype=float).reshape(-1, 3)
            )
        else:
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
        r = self._seed(targets_m)
        return np.broadcast_to(np.eye(3), (self.rest_m.shape[0], 3, 3)) if r is None else r

    def _seed(self, targets_m):
        """``seed_rotations``, None when it is the identity (every handle only translates)."""
        xg = self.rest_m.copy()
        xg[self._dom] = np.asarray(targets_m, float) + self._dom_offset
        e = self._handle_edges
        d0 = self.rest_m[e[:, 1]] - self.rest_m[e[:, 0]]
        d1 = xg[e[:, 1]] - xg[e[:, 0]]
        if e.size == 0 or np.abs(d1 - d0).max() <= 1e-12 * np.abs(d0).max():
            return None  # every handle only translates (the actuators' case): R = I, no fit needed
        r_handles = self._handle_fit(xg)[self._dom]
        if np.abs(r_handles - np.eye(3)).max() < 1e-9:  # handles only translate: R = I
            return None
        field = self._solve(self._wct @ r_handles.reshape(-1, 9)).reshape(-1, 3, 3)
        return polar_rotation(field)  # the nearest rotation (SVD with the sign fix where det <= 0)

    def rotated_delta_rhs(self, x):
        """L^T R(x) delta for rotations fitted at positions x (n, 3)."""
        return self._lt @ rotate_soa(self._fit.soa(x), self.delta)

    def rotations(self, x):
        """Fitted per-vertex rotations (n, 3, 3) at positions x."""
        return self._fit(x)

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


def _require_constrained_components(n, edges, constraints):
    """ValueError unless every connected component of the graph has a constrained vertex."""
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    n_comp, label = connected_components(graph, directed=False)
    held = np.zeros(n_comp, bool)
    held[label[np.unique(constraints.tocoo().col)]] = True
    if not held.all():
        raise ValueError(
            f"Laplacian system is singular: {int(np.sum(~held))} of {n_comp} connected "
            "components have no constrained vertex (constrain at least one vertex of each)"
        )
