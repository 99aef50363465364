"""A full-body stand-in around the upper-body model, for testing what a whole-body scan does.

A customer's scan shows the whole person, the body model (``mannequin.geometry.body``)
only the robot's region (neck, shoulders, chest, back, upper arms). This module closes
each open cut of an upper-body mesh with made-up geometry: a head on the neck cut, one
column for hips and legs under the torso cut, a forearm with a closed end on each arm
cut. Each part is a stack of rings, the cut loop itself scaled about its centroid by a
profile and shifted along the loop's outward axis, and ends in one apex vertex; the
result is closed (watertight) and joins the upper body along its cut loops, so the
upper body is a part of the surface exactly as it is.

The extra parts only have to be plausible in size and placement (a fit must leave them
out as beyond the model's boundary); they are not anatomy. Lengths in metres, frame
``mannequin_base`` (REP 103: x forward, y left, z up).

:func:`to_scan_frame` turns such a mesh into what a scanner exports: millimetres and/or
Y up (the inverse of ``mannequin fit-scan --units mm --up y``).
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.interpolate import PchipInterpolator

#: (distance along the outward axis [m], loop scale) control points of each part's profile
PROFILES = {
    "head": ((0.0, 1.0), (0.04, 1.0), (0.08, 1.3), (0.14, 1.6), (0.20, 1.45), (0.24, 1.0), (0.265, 0.5), (0.275, 0.0)),
    "lower_body": (
        (0.0, 1.0),
        (0.10, 1.02),
        (0.22, 1.08),
        (0.35, 0.95),
        (0.60, 0.65),
        (0.90, 0.45),
        (0.98, 0.3),
        (1.0, 0.0),
    ),
    "forearm": ((0.0, 1.0), (0.10, 0.92), (0.25, 0.78), (0.40, 0.58), (0.47, 0.5), (0.515, 0.25), (0.525, 0.0)),
}


def _part_of(centroid: np.ndarray, axis: np.ndarray) -> str:
    if axis[2] > 0.7:
        return "head"
    if axis[2] < -0.7 and abs(centroid[1]) < 0.1:
        return "lower_body"
    return "forearm"


def full_body(vertices, faces, *, subdivide: int = 1, ring_step_m: float = 0.015) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (n, 3), faces (m, 3))`` of a closed full-body-like mesh around the
    upper body ``(vertices, faces)`` (see the module docstring).

    ``subdivide`` midpoint subdivisions of the upper body first (the surface does not
    change; the cut loops get more points, so the rings are finer); ``ring_step_m`` is
    the spacing of the rings along each part. The defaults give about 16k vertices for
    the body model's mesh, the vertex count of a coarse whole-body scan export.
    """
    from mannequin.geometry.skin import subdivide_midpoint

    v, f = subdivide_midpoint(np.asarray(vertices, float), np.asarray(faces, np.int64), subdivide)
    mesh = trimesh.Trimesh(v, f, process=False)
    body_centre = v.mean(axis=0)
    verts, tris = [v], [f]
    n = len(v)
    for entity in mesh.outline().entities:
        loop = np.asarray(entity.points)
        if loop[0] == loop[-1]:
            loop = loop[:-1]
        P = v[loop]
        c = P.mean(axis=0)
        axis = np.linalg.svd(P - c)[2][2]
        if axis @ (c - body_centre) < 0:
            axis = -axis
        s_ctl, k_ctl = np.array(PROFILES[_part_of(c, axis)]).T
        profile = PchipInterpolator(s_ctl, k_ctl)
        steps = max(2, int(np.ceil(s_ctl[-1] / ring_step_m)))
        s = np.linspace(0.0, s_ctl[-1], steps + 1)[1:-1]  # rings between the loop and the apex
        rings = c + s[:, None, None] * axis + profile(s)[:, None, None] * (P - c)
        k = len(loop)
        ring_index = n + np.arange(len(s) * k).reshape(len(s), k)
        apex = n + len(s) * k
        idx = np.vstack([loop[None], ring_index])  # (rings + 1, k)
        a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
        a2, b2 = idx[1:], np.roll(idx[1:], -1, axis=1)
        quads = np.concatenate([np.stack([a, b, b2], -1).reshape(-1, 3), np.stack([a, b2, a2], -1).reshape(-1, 3)])
        last = idx[-1]
        fan = np.stack([last, np.roll(last, -1), np.full(k, apex)], axis=1)
        part = np.concatenate([quads, fan])
        # the winding must agree with the upper body's along the shared loop edges: the
        # part's faces run each loop edge the other way round
        body_dir = _edge_direction(f, loop[0], loop[1])
        if body_dir == _edge_direction(part, loop[0], loop[1]):
            part = part[:, ::-1]
        verts += [rings.reshape(-1, 3), (c + s_ctl[-1] * axis)[None]]
        tris.append(part)
        n = apex + 1
    out_v, out_f = np.concatenate(verts), np.concatenate(tris)
    return out_v, out_f


def _edge_direction(faces: np.ndarray, i: int, j: int) -> int:
    """+1 when a face of ``faces`` runs the edge i -> j, -1 when j -> i, 0 when none does."""
    for a, b in ((0, 1), (1, 2), (2, 0)):
        if np.any((faces[:, a] == i) & (faces[:, b] == j)):
            return 1
        if np.any((faces[:, a] == j) & (faces[:, b] == i)):
            return -1
    return 0


def to_scan_frame(vertices, *, units: str = "m", up: str = "z") -> np.ndarray:
    """Vertices [m] of ``mannequin_base`` (z up) as a scanner exports them: ``units`` mm or m,
    ``up`` z (unchanged) or y (x forward, y up, z right: a proper rotation about x)."""
    from mannequin.fitting.scan import scan_to_base

    T = scan_to_base(units, up)
    return np.asarray(vertices, float) @ np.linalg.inv(T[:3, :3]).T
