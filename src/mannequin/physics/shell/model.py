"""A thin shell on a triangle mesh: membrane + bending energy, assembled gradient and Hessian.

Unknowns: the positions x (N, 3) [m] of the mesh vertices (3 per vertex).  Energy

    E(x) = sum_faces W_membrane(F) + sum_faces 1/2 (beta - beta_rest)^T K (beta - beta_rest)

(``membrane.py``, ``bending.py``).  Per face the material is given as a laminate
(``laminate.py``): membrane layers (thickness, mu, lambda), a bending rigidity D about
the laminate's neutral surface and its Poisson ratio, and up to two fibres (jamming
bars: axial stiffness along a rest direction, bending rigidity along it).

The Hessian is assembled into one fixed sparse pattern (``ShellModel.pattern``): a face
contributes a 9 x 9 membrane block over its vertices and an 18 x 18 bending block over
its vertices and the three vertices across its edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from . import bending, membrane


def face_neighbours(faces, hinge_faces=None):
    """(F, 3) vertex across edge i (opposite vertex i) of each face, -1 on a boundary edge.

    hinge_faces: (G, 3) extra faces that only provide neighbours (the ghost faces of
    clamped edges).  Raises ValueError if an edge has more than two faces or two faces
    disagree in orientation.
    """
    f0 = np.asarray(faces, np.int64)
    f = f0 if hinge_faces is None or len(hinge_faces) == 0 else np.vstack([f0, np.asarray(hinge_faces, np.int64)])
    nf = len(f)
    a = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])   # edge i = (p_{i+1}, p_{i+2})
    b = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    c = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    slot = np.repeat(np.arange(3), nf) * nf + np.tile(np.arange(nf), 3)
    key_dir = a * (f.max() + 1) + b
    if np.unique(key_dir).size != key_dir.size:
        raise ValueError("faces are not consistently oriented (a directed edge appears twice) "
                         "or an edge has more than two faces")
    key_rev = b * (f.max() + 1) + a
    order = np.argsort(key_dir)
    pos = np.searchsorted(key_dir[order], key_rev)
    pos = np.minimum(pos, key_dir.size - 1)
    found = key_dir[order][pos] == key_rev
    out = -np.ones(3 * nf, np.int64)
    out[found] = c[order[pos[found]]]
    res = np.empty((nf, 3), np.int64)
    res[slot % nf, slot // nf] = out
    return res[:len(f0)]


def psd_part(blocks):
    """Symmetric blocks (E, n, n) with their negative eigenvalues set to 0."""
    w, v = np.linalg.eigh(blocks)
    return np.matmul(v * np.maximum(w, 0.0)[:, None, :], np.transpose(v, (0, 2, 1)))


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

    hinge_faces: (G, 3) faces that carry no energy and only mark clamped edges: their
    third vertex (a ghost, mirrored across the edge and held fixed by the solver) gives
    the rest normal n_c that the mid-edge normal keeps there, so beta = n_c . (a - c)
    (linear in the face's own vertices; no averaging with the face normal).
    """

    def __init__(self, x_rest, faces, material: Material, hinge_faces=None):
        self.x_rest = np.asarray(x_rest, float)
        self.faces = np.asarray(faces, np.int64)
        self.n = len(self.x_rest)
        self.dm_inv, self.area, self.frame = membrane.rest_frames(self.x_rest, self.faces)
        self.opposite = face_neighbours(self.faces, hinge_faces)
        f, opp = self.faces, self.opposite
        # half-hinges: (face, local edge i) with a neighbour
        hf, hi = np.nonzero(opp >= 0)
        self.hinge_face, self.hinge_edge = hf, hi
        self.hinge_verts = np.stack([f[hf, (hi + 1) % 3], f[hf, (hi + 2) % 3], f[hf, hi], opp[hf, hi]], 1)
        # clamped half-hinges: the neighbour is a ghost vertex (not a vertex of any energy face)
        in_faces = np.zeros(self.n, bool)
        in_faces[f.ravel()] = True
        self.clamped = ~in_faces[self.hinge_verts[:, 3]]
        hv = self.x_rest[self.hinge_verts[self.clamped]]
        nc = np.cross(hv[:, 0] - hv[:, 1], hv[:, 3] - hv[:, 1])     # ghost face (b, a, d)
        self.clamp_normal = nc / np.linalg.norm(nc, axis=1, keepdims=True)
        # the 18 slots of a face: its vertices, then the vertices across its edges (itself if none)
        self.slots = np.concatenate([f, np.where(opp >= 0, opp, f)], axis=1)
        self.hinge_slots = np.stack([(hi + 1) % 3, (hi + 2) % 3, hi, 3 + hi], 1)
        e = self.x_rest[f[:, 1:]] - self.x_rest[f[:, :1]]          # (F, 2, 3)
        self.metric = np.einsum("fid,fjd->fij", e, e)
        self._edges = e
        self.beta_rest = self.beta(self.x_rest)
        self._pattern()
        self.set_material(material)

    # -- material -----------------------------------------------------------
    def set_material(self, material: Material):
        """Use ``material`` (per-face laminate) from now on: recomputes the bending stiffness."""
        self.material = material
        m = material
        dirs2, dirs_frame, ks = [], [], []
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
        self.stiffness = bending.face_stiffness(self.metric, self.area, np.asarray(m.rigidity, float),
                                                np.asarray(m.poisson, float), dirs2,
                                                [np.asarray(r, float) for r in m.fibre_rigidity])

    # -- pieces -------------------------------------------------------------
    def beta(self, x, derivatives=False, hessian=True):
        """beta (F, 3) of every face's edges (0 on free edges); with derivatives, also the
        half-hinge gradients (H, 4, 3) and Hessians (H, 12, 12)."""
        v = np.asarray(x, float)[self.hinge_verts]
        out = list(bending.half_hinge(v[:, 0], v[:, 1], v[:, 2], v[:, 3], hessian=derivatives and hessian))
        cl = self.clamped
        if np.any(cl):
            nc = self.clamp_normal
            out[0][cl] = np.einsum("ei,ei->e", nc, v[cl, 0] - v[cl, 2])
            out[1][cl] = 0.0
            out[1][cl, 0], out[1][cl, 2] = nc, -nc
            if out[2] is not None:
                out[2][cl] = 0.0
        beta = np.zeros((len(self.faces), 3))
        beta[self.hinge_face, self.hinge_edge] = out[0]
        return (beta, out[1], out[2]) if derivatives else beta

    def energy(self, x):
        """Total energy [J]; +inf where a triangle degenerates or a hinge folds flat."""
        m = self.material
        w = membrane.energy(x, self.faces, self.dm_inv, self.area, m.h, m.mu, m.lam,
                            self._fibre_frame, m.fibre_k)
        if not np.all(np.isfinite(w)):
            return float("inf")
        with np.errstate(invalid="ignore", divide="ignore"):
            beta = self.beta(x)
        if not np.all(np.isfinite(beta)):
            return float("inf")
        return float(w.sum() + bending.energy(beta, self.beta_rest, self.stiffness).sum())

    def energy_parts(self, x):
        """(membrane [J], bending [J]) of the whole mesh."""
        m = self.material
        w = membrane.energy(x, self.faces, self.dm_inv, self.area, m.h, m.mu, m.lam, self._fibre_frame, m.fibre_k)
        return float(w.sum()), float(bending.energy(self.beta(x), self.beta_rest, self.stiffness).sum())

    def gradient(self, x):
        """dE/dx (N, 3) [N]."""
        return self._assemble(x, hessian=False)[0]

    def gradient_hessian(self, x, project=False):
        """(gradient (N, 3) [N], Hessian (3N, 3N) CSR [N/m]).

        project=True: every element's block (membrane 9 x 9, bending Gauss-Newton part,
        each half-hinge's curvature term 12 x 12) projected onto its positive
        semidefinite part (eigenvalues clamped at 0): a descent direction's matrix for
        states far from equilibrium (compressed gap strips), not the exact Hessian.
        """
        return self._assemble(x, hessian=True, project=project)

    # -- assembly -----------------------------------------------------------
    def _pattern(self):
        f, s = self.faces, self.slots
        dof_m = (3 * f[:, :, None] + np.arange(3)).reshape(len(f), 9)
        dof_b = (3 * s[:, :, None] + np.arange(3)).reshape(len(f), 18)
        rows = np.concatenate([np.repeat(dof_m, 9, axis=1).ravel(), np.repeat(dof_b, 18, axis=1).ravel()])
        cols = np.concatenate([np.tile(dof_m, (1, 9)).ravel(), np.tile(dof_b, (1, 18)).ravel()])
        nd = 3 * self.n
        key = rows * nd + cols
        uniq, self._scatter = np.unique(key, return_inverse=True)
        self.pattern = sp.csr_matrix((np.zeros(uniq.size), (uniq // nd, uniq % nd)), shape=(nd, nd))
        self.pattern.sort_indices()
        # csr data order equals sorted unique keys (row-major), so data[k] belongs to uniq[k]
        self._nnz = uniq.size
        self._dof_m, self._dof_b = dof_m, dof_b
        dof_h = (3 * self.hinge_verts[:, :, None] + np.arange(3)).reshape(-1, 12)
        hkey = np.repeat(dof_h, 12, axis=1).ravel() * nd + np.tile(dof_h, (1, 12)).ravel()
        self._scatter_hinge = np.searchsorted(uniq, hkey)

    def _assemble(self, x, hessian=True, project=False):
        m = self.material
        nf = len(self.faces)
        gm, hm = membrane.gradient_hessian(x, self.faces, self.dm_inv, self.area, m.h, m.mu, m.lam,
                                           self._fibre_frame, m.fibre_k, hessian=hessian)
        beta, gh, hh = self.beta(x, derivatives=True, hessian=hessian)
        delta = beta - self.beta_rest
        kd = np.einsum("fij,fj->fi", self.stiffness, delta)           # dW/dbeta (F, 3)
        # gradients of each face's betas in its 18 slots
        gface = np.zeros((nf, 3, 6, 3))
        gface[self.hinge_face[:, None], self.hinge_edge[:, None], self.hinge_slots] = gh
        gface = gface.reshape(nf, 3, 18)
        gb = np.einsum("fi,fia->fa", kd, gface)
        nd = 3 * self.n
        g = (np.bincount(self._dof_m.ravel(), weights=gm.reshape(-1), minlength=nd)
             + np.bincount(self._dof_b.ravel(), weights=gb.ravel(), minlength=nd))
        if not hessian:
            return g.reshape(-1, 3), None
        hb = np.matmul(np.matmul(np.transpose(gface, (0, 2, 1)), self.stiffness), gface)
        # second-derivative terms of the betas: weight dW/dbeta_i of the half-hinge
        wgt = kd[self.hinge_face, self.hinge_edge]
        hc = wgt[:, None, None] * hh
        if project:
            hm, hc = psd_part(hm), psd_part(hc)
        data = (np.bincount(self._scatter, weights=np.concatenate([hm.ravel(), hb.ravel()]), minlength=self._nnz)
                + np.bincount(self._scatter_hinge, weights=hc.ravel(), minlength=self._nnz))
        k = self.pattern.copy()
        k.data = data
        return g.reshape(-1, 3), k
