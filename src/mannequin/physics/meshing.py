"""Structured tetrahedral meshes (Kuhn subdivision of hexahedral cells).

Each hexahedral cell is split along its main diagonal into 6 tetrahedra; all
cells use the same diagonal, so neighbouring cells share conforming faces.
"""

from __future__ import annotations

import numpy as np

# The 6 Kuhn tetrahedra of the unit cube, corners numbered i + 2 j + 4 k.
_KUHN = np.array([[0, 1, 3, 7], [0, 3, 2, 7], [0, 2, 6, 7], [0, 6, 4, 7], [0, 4, 5, 7], [0, 5, 1, 7]])


def grid_nodes(xs, ys, zs):
    """Nodes (nx*ny*nz, 3) of the tensor grid xs x ys x zs, index i + nx (j + ny k)."""
    gx, gy, gz = np.meshgrid(xs, ys, zs, indexing="ij")
    return np.stack([gx.ravel(order="F"), gy.ravel(order="F"), gz.ravel(order="F")], axis=1)


def cell_tets(cells_ijk, shape):
    """Tetrahedra (6 C, 4) of hexahedral cells (C, 3) of a node grid of ``shape`` (nx, ny, nz)."""
    nx, ny, _ = shape
    c = np.asarray(cells_ijk, dtype=np.int64)
    corner = np.array([[i, j, k] for k in (0, 1) for j in (0, 1) for i in (0, 1)])
    ijk = c[:, None, :] + corner[None, :, :]
    idx = ijk[..., 0] + nx * (ijk[..., 1] + ny * ijk[..., 2])
    return idx[:, _KUHN].reshape(-1, 4)


def box_mesh(size_m, divisions):
    """Box [0, a] x [0, b] x [0, c] split into divisions (nx, ny, nz) cells -> (nodes, tets)."""
    a, b, c = size_m
    nx, ny, nz = divisions
    nodes = grid_nodes(np.linspace(0, a, nx + 1), np.linspace(0, b, ny + 1), np.linspace(0, c, nz + 1))
    cells = np.array([[i, j, k] for k in range(nz) for j in range(ny) for i in range(nx)])
    return nodes, cell_tets(cells, (nx + 1, ny + 1, nz + 1))


def compact(nodes, tets):
    """Drop nodes used by no tetrahedron; returns (nodes, tets, old_index_of_new)."""
    used = np.unique(tets)
    remap = -np.ones(nodes.shape[0], dtype=np.int64)
    remap[used] = np.arange(used.size)
    return nodes[used], remap[tets], used


def boundary_faces(tets):
    """Triangles (F, 3) appearing in exactly one tetrahedron, oriented outward."""
    tets = np.asarray(tets)
    local = np.array([[1, 3, 2], [0, 2, 3], [0, 3, 1], [0, 1, 2]])
    faces = tets[:, local].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[cnt[inv.ravel()] == 1]
