"""Quadratic (10-node) version of a linear-tetrahedron ``Scene``: the element-order knob.

Every edge of the linear mesh gets a midpoint node; each tet becomes a
10-node tet (corners, then the midpoints of ``neohookean.QUADRATIC_EDGES``),
straight-sided, so the rest geometry is exactly the linear mesh's.  The outer
skin surface is returned as each triangle split in four at its edge midpoints
(the same faceted surface, with the midpoint nodes as vertices).  Node sets
carry over: a midpoint is fixed, driven by a rod or part of a patch when both
ends of its edge are.

Why: linear tets carry a strain that varies through a thin layer only by
shearing, so the 1.5 mm patches bend far too stiffly on meshes of 10-16 mm
elements (shear locking: ``neohookean``); quadratic elements carry a linear
bending strain through one element (tested on a clamped plate in
``test_physics_quadratic.py``).
"""

from __future__ import annotations

import numpy as np

from .neohookean import QUADRATIC_EDGES
from .scene import Scene


def edge_midpoints(nodes_m, tets):
    """(nodes (N + E, 3) [m], tets10 (T, 10), edges (E, 2)): a midpoint node on every edge of ``tets`` (T, 4).

    Midpoint node N + e sits on edges[e] (sorted pair); tets10[:, 4 + m] is the
    midpoint of the corner pair QUADRATIC_EDGES[m].
    """
    nodes_m = np.asarray(nodes_m, float)
    tets = np.asarray(tets, np.int64)
    pairs = np.sort(tets[:, np.array(QUADRATIC_EDGES)], axis=2).reshape(-1, 2)  # (6 T, 2)
    edges, inverse = np.unique(pairs, axis=0, return_inverse=True)
    n = nodes_m.shape[0]
    nodes = np.vstack([nodes_m, nodes_m[edges].mean(axis=1)])
    tets10 = np.hstack([tets, n + inverse.reshape(-1, 6)])
    return nodes, tets10, edges


def _midpoint_lookup(edges, n_nodes):
    """Function (a, b) arrays -> midpoint node index of edge {a, b} (-1 where not an edge)."""
    key = edges[:, 0] * n_nodes + edges[:, 1]  # sorted, since np.unique sorted the pairs

    def mid(a, b):
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        k = lo * n_nodes + hi
        pos = np.clip(np.searchsorted(key, k), 0, key.size - 1)
        return np.where(key[pos] == k, n_nodes + pos, -1)

    return mid


def _with_midpoints(node_set, edges, n_nodes):
    """``node_set`` plus the midpoints of the edges with both ends in it, sorted."""
    node_set = np.asarray(node_set, np.int64)
    inside = np.zeros(n_nodes, bool)
    inside[node_set] = True
    both = np.flatnonzero(inside[edges[:, 0]] & inside[edges[:, 1]])
    return np.unique(np.concatenate([node_set, n_nodes + both]))


def quadratic_scene(scene):
    """The ``Scene`` with 10-node tets on the same rest geometry (see the module docstring)."""
    tets = np.asarray(scene.tets, np.int64)
    if tets.shape[1] != 4:
        raise ValueError(f"need a linear (T, 4) scene, got tets of shape {tets.shape}")
    n = scene.nodes_m.shape[0]
    nodes, tets10, edges = edge_midpoints(scene.nodes_m, tets)
    mid = _midpoint_lookup(edges, n)
    f = np.asarray(scene.surface_faces, np.int64)
    mab, mbc, mca = mid(f[:, 0], f[:, 1]), mid(f[:, 1], f[:, 2]), mid(f[:, 2], f[:, 0])
    if np.any(np.c_[mab, mbc, mca] < 0):
        raise ValueError("a surface edge is not an edge of the tets")
    faces = np.concatenate(
        [np.c_[f[:, 0], mab, mca], np.c_[mab, f[:, 1], mbc], np.c_[mca, mbc, f[:, 2]], np.c_[mab, mbc, mca]]
    )  # orientation kept
    new_sn = np.unique(faces)
    corner = new_sn < n
    e = edges[new_sn[~corner] - n]

    def per_new_surface_node(values):
        # a surface label of the new nodes: corners keep theirs, a midpoint takes its edge's
        # common value, else -1 (a midpoint between a patch and the gap strip is in the gap)
        value = np.full(n, -1, np.int64)
        value[scene.surface_nodes] = values
        out = np.full(new_sn.size, -1, np.int64)
        out[corner] = value[new_sn[corner]]
        out[~corner] = np.where(value[e[:, 0]] == value[e[:, 1]], value[e[:, 0]], -1)
        return out

    sp = per_new_surface_node(scene.surface_patch)
    meta = dict(scene.meta)
    if "surface_region" in meta:
        meta["surface_region"] = per_new_surface_node(meta["surface_region"])
    return Scene(
        nodes,
        tets10,
        scene.body,
        scene.patch_of_tet,
        scene.bar_of_tet,
        scene.bar_of_tet2,
        faces,
        _with_midpoints(scene.fixed_nodes, edges, n),
        [_with_midpoints(r, edges, n) for r in scene.rod_nodes],
        [_with_midpoints(p, edges, n) for p in scene.patch_nodes],
        scene.push_dir,
        scene.platform,
        scene.platform_dir,
        list(scene.joint_names),
        list(scene.bar_names),
        name=f"{scene.name}_p2",
        resolution_m=scene.resolution_m,
        meta=meta,
        surface_patch=sp,
        bar_cover=scene.bar_cover,
        bar_cover2=scene.bar_cover2,
    )
