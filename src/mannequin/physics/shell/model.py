"""A thin shell on a triangle mesh: membrane + bending energy, assembled gradient and Hessian.

Unknowns: the positions x (N, 3) [m] of the mesh vertices (3 per vertex).  Energy

    E(x) = sum_faces W_membrane(F) + sum_faces 1/2 (beta - beta_rest)^T K (beta - beta_rest)
           + sum_springs 1/2 r^T K_s r - sum_v f_v . (x_v - X_v)

(``membrane.py``, ``bending.py``; the springs tie vertices to anchors through a layer
under the shell, ``foundation.py``; f a constant load such as the layers' weight,
``weight.py``).  Per face the material is given as a laminate (``laminate.py``):
membrane layers (thickness, mu, lambda), a bending rigidity D about the laminate's
neutral surface and its Poisson ratio, and up to two fibres (jamming bars: axial
stiffness along a rest direction, bending rigidity along it).

The Hessian is assembled into one fixed sparse pattern (``ShellModel.pattern``): a face
contributes a 9 x 9 membrane block over its vertices and an 18 x 18 bending block over
its vertices and the three vertices across its edges, a spring a 6 x 6 block over its pair.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numba import njit

from . import bending, foundation, membrane, weight


def face_neighbours(faces, hinge_faces=None):
    """(F, 3) vertex across edge i (opposite vertex i) of each face, -1 on a boundary edge.

    hinge_faces: (G, 3) extra faces that only provide neighbours (the ghost faces of
    clamped edges).  Raises ValueError if an edge has more than two faces or two faces
    disagree in orientation.
    """
    f0 = np.asarray(faces, np.int64)
    f = f0 if hinge_faces is None or len(hinge_faces) == 0 else np.vstack([f0, np.asarray(hinge_faces, np.int64)])
    nf = len(f)
    a = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])  # edge i = (p_{i+1}, p_{i+2})
    b = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    c = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    slot = np.repeat(np.arange(3), nf) * nf + np.tile(np.arange(nf), 3)
    key_dir = a * (f.max() + 1) + b
    if np.unique(key_dir).size != key_dir.size:
        raise ValueError(
            "faces are not consistently oriented (a directed edge appears twice) or an edge has more than two faces"
        )
    key_rev = b * (f.max() + 1) + a
    order = np.argsort(key_dir)
    pos = np.searchsorted(key_dir[order], key_rev)
    pos = np.minimum(pos, key_dir.size - 1)
    found = key_dir[order][pos] == key_rev
    out = -np.ones(3 * nf, np.int64)
    out[found] = c[order[pos[found]]]
    res = np.empty((nf, 3), np.int64)
    res[slot % nf, slot // nf] = out
    return res[: len(f0)]


@njit(cache=True, error_model="numpy")
def _scatter_add(data, index, blocks, scale):
    """data[index[e, k]] += scale[e] blocks[e, k] (scale None: 1): element blocks into the sparse
    pattern's values, a loop compiled by numba (numpy's bincount needs the weights copied into
    one array first)."""
    for e in range(blocks.shape[0]):
        w = 1.0 if scale is None else scale[e]
        for k in range(blocks.shape[1]):
            data[index[e, k]] += w * blocks[e, k]


#: a block whose Cholesky factorisation with this shift (relative to its largest diagonal
#: entry) succeeds has no eigenvalue below -shift: it is its positive semidefinite part to
#: round-off, and psd_part keeps it as it is
PSD_SHIFT = 1e-12
#: ``bending.mid_edge``'s second fundamental forms: beta = h psi (angle) or h sin psi (sin)
MID_EDGE_FORMS = ("angle", "sin")


@njit(cache=True)
def _factorizes(blocks, shift):
    """(E,) bool: does Cholesky of each block + shift max(diag) I succeed."""
    n = blocks.shape[1]
    ok = np.ones(blocks.shape[0], np.bool_)
    low = np.empty((n, n))
    for e in range(blocks.shape[0]):
        top = 0.0
        for i in range(n):
            top = max(top, abs(blocks[e, i, i]))
        for j in range(n):
            d = blocks[e, j, j] + shift * top
            for k in range(j):
                d -= low[j, k] * low[j, k]
            if not d > 0.0:
                ok[e] = False
                break
            low[j, j] = np.sqrt(d)
            for i in range(j + 1, n):
                acc = blocks[e, i, j]
                for k in range(j):
                    acc -= low[i, k] * low[j, k]
                low[i, j] = acc / low[j, j]
    return ok


def psd_part(blocks):
    """Symmetric blocks (E, n, n) with their negative eigenvalues set to 0 (those with none
    below -PSD_SHIFT max(diag) are returned as they are)."""
    out = np.array(blocks, float)
    bad = np.flatnonzero(~_factorizes(out, PSD_SHIFT))
    if bad.size:
        w, v = np.linalg.eigh(out[bad])
        out[bad] = np.matmul(v * np.maximum(w, 0.0)[:, None, :], np.transpose(v, (0, 2, 1)))
    return out


@dataclass
class Material:
    """Per-face laminate of a shell (see ``laminate.py``), SI units.

    h, mu, lam (F, K): membrane layers' thickness [m], shear modulus and Lame lambda [Pa];
    rigidity (F,) [N m] and poisson (F,): isotropic bending; fibre_dir: list of (F, 3)
    rest unit directions (zero rows: none), fibre_k: list of (F,) axial stiffness [N/m],
    fibre_rigidity: list of (F,) bending rigidity along the fibre [N m].
    """

    h: np.ndarray
    mu: np.ndarray
    lam: np.ndarray
    rigidity: np.ndarray
    poisson: np.ndarray
    fibre_dir: list
    fibre_k: list
    fibre_rigidity: list


class ShellModel:
    """Energy, gradient and Hessian of a shell on (x_rest, faces) with a Material.

    The state is y = [x.ravel(), xi]: vertex positions x (N, 3) [m] and one mid-edge
    angle xi [rad] per edge that has a mid-edge unknown (``bending.py``: interior and
    free boundary edges; clamped edges have none).  ``n_dofs`` = 3 N + n_edges;
    ``rest_state`` is y at rest (xi = 0).

    hinge_faces: (G, 3) faces that carry no energy and only mark clamped edges: their
    third vertex (a ghost, mirrored across the edge and held fixed by the solver) gives
    the rest normal n_c that the mid-edge normal keeps there, so beta = n_c . (a - c).
    springs: ``foundation.Springs`` (None: none).
    tension_field: the membrane's relaxed energy, no stiffness against compression across
    (``membrane.py``: a wrinkling sheet); False: the plain plane-stress energy.
    tension_field_residual: the share in [0, 1] of the plain energy a relaxed element keeps.
    load_n: (N, 3) [N] a constant load on the vertices, e.g. the layers' weight (``weight.py``);
    None: none.
    mid_edge_form: "angle" (beta = h psi: quadratic in each mid-edge angle, one minimum) or
    "sin" (beta = h sin psi: periodic in it, so a mid-edge normal can settle flipped, psi + pi).
    """

    def __init__(
        self,
        x_rest,
        faces,
        material: Material,
        hinge_faces=None,
        springs: foundation.Springs | None = None,
        tension_field=False,
        tension_field_residual=0.0,
        load_n=None,
        mid_edge_form="angle",
    ):
        if mid_edge_form not in MID_EDGE_FORMS:
            raise ValueError(f"mid_edge_form must be one of {MID_EDGE_FORMS}, got {mid_edge_form!r}")
        self.mid_edge_form = mid_edge_form
        r = tension_field_residual
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not 0.0 <= r <= 1.0:
            raise ValueError(f"tension_field_residual must be a share in [0, 1], got {r!r}")
        self.tension_field = bool(tension_field)
        self.tension_field_residual = float(r)
        self.x_rest = np.asarray(x_rest, float)
        self.faces = np.asarray(faces, np.int64)
        springs = foundation.no_springs() if springs is None else springs
        self.springs = foundation.Springs(np.asarray(springs.pairs, np.int64), np.asarray(springs.stiffness, float))
        self.n = len(self.x_rest)
        self.load_n = np.zeros((self.n, 3)) if load_n is None else np.asarray(load_n, float).reshape(self.n, 3)
        nf = len(self.faces)
        self.dm_inv, self.area, self.frame = membrane.rest_frames(self.x_rest, self.faces)
        self.opposite = face_neighbours(self.faces, hinge_faces)
        f, opp = self.faces, self.opposite
        # one half-hinge per (face, local edge i): edge (a, b) = (p_{i+1}, p_{i+2}), c = p_i,
        # d = the vertex across (c itself on a free edge, with no contribution)
        hf, hi = np.repeat(np.arange(nf), 3), np.tile(np.arange(3), nf)
        self.hinge_face, self.hinge_edge = hf, hi
        across = opp[hf, hi]
        self.hinge_verts = np.stack(
            [f[hf, (hi + 1) % 3], f[hf, (hi + 2) % 3], f[hf, hi], np.where(across >= 0, across, f[hf, hi])], 1
        )
        in_faces = np.zeros(self.n, bool)
        in_faces[f.ravel()] = True
        has = across >= 0
        self.clamped = has & ~in_faces[np.maximum(across, 0)]
        self.interior = has & ~self.clamped
        self._interior_rows = np.flatnonzero(self.interior)
        hv = self.x_rest[self.hinge_verts[self.clamped]]
        nc = np.cross(hv[:, 0] - hv[:, 1], hv[:, 3] - hv[:, 1])  # ghost face (b, a, d)
        self.clamp_normal = nc / np.linalg.norm(nc, axis=1, keepdims=True)
        # mid-edge unknowns: every edge that is not clamped; sign +1 where a < b
        a, b = self.hinge_verts[:, 0], self.hinge_verts[:, 1]
        key = np.minimum(a, b) * self.n + np.maximum(a, b)
        open_ = ~self.clamped
        uniq, inv = np.unique(key[open_], return_inverse=True)
        self.n_edges = uniq.size
        self.hinge_xi = -np.ones(len(hf), np.int64)
        self.hinge_xi[open_] = inv
        self.hinge_sign = np.where(a < b, 1.0, -1.0)
        self.n_dofs = 3 * self.n + self.n_edges
        self.rest_state = np.r_[self.x_rest.ravel(), np.zeros(self.n_edges)]
        # the 21 dofs of a face: its 3 vertices, the 3 across its edges (itself if none), its 3 edges
        slots = np.concatenate([f, np.where(opp >= 0, opp, f)], axis=1)
        vdof = (3 * slots[:, :, None] + np.arange(3)).reshape(nf, 18)
        xi_face = self.hinge_xi.reshape(nf, 3)
        self._face_dofs = np.concatenate([vdof, np.where(xi_face >= 0, 3 * self.n + xi_face, vdof[:, :3])], 1)
        self._face_has_xi = xi_face >= 0
        # position of each half-hinge's 13 local dofs (a, b, c, d, xi) among its face's 21
        loc = np.stack([(hi + 1) % 3, (hi + 2) % 3, hi, 3 + hi], 1)
        self._hinge_local = np.concatenate(
            [(3 * loc[:, :, None] + np.arange(3)).reshape(-1, 12), (18 + hi)[:, None]], 1
        )
        e = self.x_rest[f[:, 1:]] - self.x_rest[f[:, :1]]  # (F, 2, 3)
        self.metric = np.einsum("fid,fjd->fij", e, e)
        self._edges = e
        self.beta_rest = self.beta(self.rest_state)
        self._pattern()
        self.set_material(material)

    # -- material -----------------------------------------------------------
    def set_material(self, material: Material):
        """Use ``material`` (per-face laminate) from now on: recomputes the bending stiffness
        (nothing to do if it is the material in use: materials are not changed in place)."""
        if material is getattr(self, "material", None):
            return
        self.material = material
        m = material
        dirs2, dirs_frame = [], []
        for d in m.fibre_dir:
            # the direction projected on the rest face plane, unit (zero rows stay zero)
            d = np.einsum("fdi,fi->fd", self.frame, np.einsum("fdi,fd->fi", self.frame, np.asarray(d, float)))
            norm = np.linalg.norm(d, axis=1, keepdims=True)
            d = np.divide(d, norm, out=np.zeros_like(d), where=norm > 0)
            # rest direction as coefficients in (e1, e2): solve A t = E^T d
            t = np.linalg.solve(self.metric, np.einsum("fid,fd->fi", self._edges, d)[..., None])[..., 0]
            dirs2.append(t)
            dirs_frame.append(np.einsum("fdi,fd->fi", self.frame, d))  # in the orthonormal rest frame
        self._fibre_frame = dirs_frame
        self.stiffness = bending.face_stiffness(
            self.metric,
            self.area,
            np.asarray(m.rigidity, float),
            np.asarray(m.poisson, float),
            dirs2,
            [np.asarray(r, float) for r in m.fibre_rigidity],
        )

    # -- state --------------------------------------------------------------
    def positions(self, y):
        """Vertex positions (N, 3) [m] of a state y."""
        return np.asarray(y, float)[: 3 * self.n].reshape(-1, 3)

    def state(self, x, xi=None):
        """State y from positions (N, 3) [m] and mid-edge angles (n_edges,) [rad] (None: 0)."""
        return np.r_[np.asarray(x, float).ravel(), np.zeros(self.n_edges) if xi is None else np.asarray(xi, float)]

    # -- pieces -------------------------------------------------------------
    def beta(self, y, derivatives=False, hessian=True):
        """beta (F, 3) of every face's edges; with derivatives, also each half-hinge's
        gradient (3F, 13) and Hessian (3F, 13, 13) by its (a, b, c, d, xi)."""
        y = np.asarray(y, float)
        x = y[: 3 * self.n].reshape(-1, 3)
        want_h = derivatives and hessian
        hv = self.hinge_verts
        a_val, a_grad, a_hess = bending.half_hinge_at(
            x, hv, self._interior_rows, hessian=want_h, derivatives=derivatives
        )
        h2, h2g, h2h = bending.height_squared_at(x, hv[:, :3], derivatives=derivatives, hessian=want_h)
        # a clamped edge: A = n_c . (a - c) = h sin psi, linear in a and c, with xi = 0
        cl = self.clamped
        nc = self.clamp_normal
        a_val[cl] = np.einsum("ei,ei->e", nc, x[hv[cl, 0]] - x[hv[cl, 2]])
        if derivatives:
            a_grad[cl] = 0.0
            a_grad[cl, 0], a_grad[cl, 2] = nc, -nc
        xi = np.where(self.hinge_xi >= 0, y[3 * self.n + np.maximum(self.hinge_xi, 0)], 0.0)
        beta_h, grad, hess = bending.mid_edge(
            a_val,
            a_grad,
            a_hess,
            h2,
            h2g,
            h2h,
            xi,
            self.hinge_sign,
            hessian=want_h,
            derivatives=derivatives,
            angle=self.mid_edge_form == "angle",
        )
        beta = beta_h.reshape(-1, 3)
        if not derivatives:
            return beta
        no_xi = self.hinge_xi < 0
        grad[no_xi, 12] = 0.0
        if not want_h:
            return beta, grad, None
        hess[no_xi, 12, :] = 0.0
        hess[no_xi, :, 12] = 0.0
        return beta, grad, hess

    def energy(self, y):
        """Total energy [J]; +inf where a triangle degenerates or a hinge folds flat."""
        w, _ = self._membrane(y, gradient=False)
        if not np.all(np.isfinite(w)):
            return float("inf")
        with np.errstate(invalid="ignore", divide="ignore"):
            beta = self.beta(y)
        return self._total(y, w, beta)

    def energy_gradient(self, y):
        """(energy [J], gradient) in one pass, for a line search that keeps the gradient of the
        step it accepts: the energy equal to ``energy``'s to the bit, the gradient
        ``gradient``'s; (inf, None) where a triangle degenerates or a hinge folds flat."""
        w, gm = self._membrane(y, gradient=True)
        if not np.all(np.isfinite(w)):
            return float("inf"), None
        with np.errstate(invalid="ignore", divide="ignore"):
            g, _, beta = self._assemble(y, hessian=False, with_beta=True, membrane_gradient=gm)
        e = self._total(y, w, beta)
        return (e, g) if np.isfinite(e) else (float("inf"), None)

    def _membrane_inputs(self, y):
        """(arguments, options) of the ``membrane`` functions at y: positions, rest frames,
        layers and fibres; the tension field."""
        m = self.material
        args = (self.positions(y), self.faces, self.dm_inv, self.area, m.h, m.mu, m.lam, self._fibre_frame, m.fibre_k)
        return args, {"relax": self.tension_field, "residual": self.tension_field_residual}

    def _membrane(self, y, gradient):
        """The membrane's (energy (F,), gradient (F, 3, 3) or None) at y (``membrane.energy_gradient``)."""
        args, options = self._membrane_inputs(y)
        return membrane.energy_gradient(*args, gradient, **options)

    def _total(self, y, w, beta):
        """The energy [J] from the membrane's per face w and the betas (+inf if one is not finite)."""
        if not np.all(np.isfinite(beta)):
            return float("inf")
        x = self.positions(y)
        e_springs = foundation.energy(x, self.x_rest, self.springs).sum()
        e_load = weight.energy(x, self.x_rest, self.load_n)
        return float(w.sum() + bending.energy(beta, self.beta_rest, self.stiffness).sum() + e_springs + e_load)

    def gradient(self, y):
        """dE/dy (n_dofs,): [N] on positions, [N m] on mid-edge angles."""
        return self._assemble(y, hessian=False)[0]

    def gradient_hessian(self, y, project=False):
        """(gradient (n_dofs,), Hessian (n_dofs, n_dofs) CSR).

        project=True: a positive semidefinite stand-in for states far from equilibrium
        (compressed gap strips): each membrane block (9 x 9) projected onto its positive
        semidefinite part (eigenvalues clamped at 0), bending by its Gauss-Newton part
        G^T K G alone (the half-hinges' curvature terms dropped); not the exact Hessian.
        """
        return self._assemble(y, hessian=True, project=project)

    # -- assembly -----------------------------------------------------------
    def _pattern(self):
        f = self.faces
        nf = len(f)
        dof_m = (3 * f[:, :, None] + np.arange(3)).reshape(nf, 9)
        dof_b = self._face_dofs
        dof_s = (3 * self.springs.pairs[:, :, None] + np.arange(3)).reshape(-1, 6)
        nd = self.n_dofs
        rows = np.concatenate(
            [np.repeat(dof_m, 9, axis=1).ravel(), np.repeat(dof_b, 21, axis=1).ravel(), np.repeat(dof_s, 6, 1).ravel()]
        )
        cols = np.concatenate(
            [np.tile(dof_m, (1, 9)).ravel(), np.tile(dof_b, (1, 21)).ravel(), np.tile(dof_s, (1, 6)).ravel()]
        )
        key = rows * nd + cols
        uniq, scatter = np.unique(key, return_inverse=True)
        self.pattern = sp.csr_matrix((np.zeros(uniq.size), (uniq // nd, uniq % nd)), shape=(nd, nd))
        self.pattern.sort_indices()
        # csr data order equals sorted unique keys (row-major), so data[k] belongs to uniq[k]
        self._nnz = uniq.size
        self._dof_m = dof_m
        hd = np.take_along_axis(dof_b[self.hinge_face], self._hinge_local, axis=1)  # (3F, 13)
        self._hinge_dofs = hd
        hkey = np.repeat(hd, 13, axis=1).ravel() * nd + np.tile(hd, (1, 13)).ravel()
        self._scatter_hinge = np.searchsorted(uniq, hkey).reshape(len(hd), 169)
        self._scatter_m = scatter[: nf * 81].reshape(nf, 81)
        self._scatter_b = scatter[nf * 81 : nf * 522].reshape(nf, 441)
        self._scatter_s = scatter[nf * 522 :].reshape(-1, 36)
        self._dof_s = dof_s
        # the springs' Hessian is constant: their share of the pattern's values
        self._spring_data = np.zeros(self._nnz)
        _scatter_add(self._spring_data, self._scatter_s, foundation.hessian(self.springs).reshape(-1, 36), None)

    def _face_data(self, hm, hb):
        """The pattern's values (nnz,) of the membrane (F, 9, 9) and bending (F, 21, 21) face
        blocks and of the springs."""
        data = self._spring_data.copy()
        _scatter_add(data, self._scatter_m, hm.reshape(len(hm), 81), None)
        _scatter_add(data, self._scatter_b, hb.reshape(len(hb), 441), None)
        return data

    def _assemble(self, y, hessian=True, project=False, with_beta=False, membrane_gradient=None):
        nf = len(self.faces)
        x = self.positions(y)
        if membrane_gradient is not None and not hessian:
            gm, hm = membrane_gradient, None
        else:
            args, options = self._membrane_inputs(y)
            gm, hm = membrane.gradient_hessian(*args, hessian=hessian, **options)
        beta, gh, hh = self.beta(y, derivatives=True, hessian=hessian and not project)
        delta = beta - self.beta_rest
        kd = np.einsum("fij,fj->fi", self.stiffness, delta)  # dW/dbeta (F, 3)
        nd = self.n_dofs
        # each half-hinge's beta gradient in its 13 dofs, weighted by its dW/dbeta
        g = np.bincount(self._dof_m.ravel(), weights=gm.reshape(-1), minlength=nd) + np.bincount(
            self._hinge_dofs.ravel(), weights=(gh * kd.reshape(-1, 1)).ravel(), minlength=nd
        )
        if len(self.springs.pairs):
            gs = foundation.gradient(x, self.x_rest, self.springs)
            g += np.bincount(self._dof_s.ravel(), weights=gs.ravel(), minlength=nd)
        g[: 3 * self.n] += weight.gradient(self.load_n).ravel()
        if not hessian:
            return (g, None, beta) if with_beta else (g, None)
        # gradients of each face's betas in its 21 dofs
        gface = np.zeros((nf * 3, 21))
        np.put_along_axis(gface, self._hinge_local, gh, axis=1)
        gface = gface.reshape(nf, 3, 21)
        hb = np.matmul(np.matmul(np.transpose(gface, (0, 2, 1)), self.stiffness), gface)
        # second-derivative terms of the betas: weight dW/dbeta_i of the half-hinge
        self._blocks = (hm, hb)
        data = self._face_data(psd_part(hm) if project else hm, hb)
        if not project:
            _scatter_add(data, self._scatter_hinge, hh.reshape(len(hh), 169), kd.reshape(-1))
        k = self.pattern.copy()
        k.data = data
        return g, k

    def projected_hessian_data(self):
        """``gradient_hessian(y, project=True)``'s Hessian values (pattern order) at the y of the
        last Hessian assembly, from its cached element blocks."""
        hm, hb = self._blocks
        return self._face_data(psd_part(hm), hb)
