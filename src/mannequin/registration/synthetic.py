"""Synthetic, deliberately asymmetric shoulder-like surfaces for tests and benchmarks.

A sphere cannot test rigid registration (every rotation maps it onto itself), and a real
skin belongs to the geometry room. This module builds a closed, star-shaped "torso top"
with a neck, two arm stubs of different size, chest and one shoulder-blade bump, in the
REP 103 body frame: x forward (chest), y left, z up, metres. It has no rotational
symmetry, so a recovered pose is unique.

The surface is a *cube sphere*: a cube's faces gridded with ``n`` points per edge and
projected onto the unit sphere, giving ``6 n^2 - 12 n + 8`` vertices of nearly uniform
size (``n = 58`` gives 19 496 vertices, the 20k-vertex benchmark target). Each unit
direction ``u`` is then scaled by the radius function

    r(u) = r_ellipsoid(u) + sum_k a_k exp(-(1 - u . c_k) / w_k^2),

a semi-axes ellipsoid plus Gaussian bumps on the sphere around centres ``c_k``.
"""

from __future__ import annotations

import numpy as np
import trimesh

from .metrics import REGION_NAMES

# (centre direction, amplitude [m], angular width [rad]); asymmetric on purpose:
# left arm stub larger than the right one, one shoulder blade only.
_BUMPS = (
    ((0.0, 0.0, 1.0), 0.070, 0.30),  # neck
    ((0.0, 1.0, -0.25), 0.055, 0.33),  # left upper arm
    ((0.0, -1.0, -0.25), 0.040, 0.30),  # right upper arm
    ((1.0, 0.45, -0.35), 0.018, 0.30),  # left chest
    ((1.0, -0.45, -0.35), 0.012, 0.25),  # right chest
    ((-1.0, 0.5, 0.2), 0.014, 0.25),  # left shoulder blade
    ((0.3, 0.55, 0.8), 0.010, 0.20),  # left clavicle ridge
)


def cube_sphere(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere triangulated from a gridded cube, ``n >= 2`` points per cube edge.

    Returns ``(vertices (V, 3), faces (F, 3))`` with outward counter-clockwise faces.
    """
    if n < 2:
        raise ValueError(f"cube_sphere needs n >= 2 points per edge, got {n}")
    t = np.linspace(-1.0, 1.0, n)
    grid_a, grid_b = np.meshgrid(t, t, indexing="ij")
    a, b = grid_a.ravel(), grid_b.ravel()
    one = np.ones_like(a)
    idx = np.arange(n * n).reshape(n, n)
    q0, q1, q2, q3 = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    quads = np.stack([q0, q1, q2, q3], axis=-1).reshape(-1, 4)
    grid_faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    verts: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            p = np.empty((n * n, 3))
            others = [i for i in range(3) if i != axis]
            p[:, axis] = sign * one
            p[:, others[0]] = a
            p[:, others[1]] = b
            faces.append(grid_faces + sum(len(v) for v in verts))
            verts.append(p)
    v = np.concatenate(verts)
    f = np.concatenate(faces)
    mesh = trimesh.Trimesh(v / np.linalg.norm(v, axis=1, keepdims=True), f, process=True)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces).copy()
    # The grid winding differs per cube face; on a sphere "outward" means the face normal
    # points along the face centroid, so flip the faces where it does not.
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", normal, tri.mean(axis=1)) < 0.0
    f[inward] = f[inward][:, ::-1]
    return v, f


def shoulder_like_mesh(
    n: int = 40,
    half_axes_m: tuple[float, float, float] = (0.11, 0.20, 0.14),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Asymmetric closed shoulder-like surface and its per-vertex region labels.

    ``half_axes_m`` are the ellipsoid semi-axes along x (depth), y (width), z (height).
    Returns ``(vertices (V, 3) [m], faces (F, 3), region (V,) int codes into REGION_NAMES)``.
    """
    u, faces = cube_sphere(n)
    ax = np.asarray(half_axes_m, dtype=float)
    r = 1.0 / np.sqrt(np.sum((u / ax) ** 2, axis=1))
    for centre, amp, width in _BUMPS:
        c = np.asarray(centre) / np.linalg.norm(centre)
        r = r + amp * np.exp(-(1.0 - u @ c) / width**2)
    vertices = u * r[:, None]
    return vertices, faces, shoulder_like_regions(u)


def shoulder_like_regions(directions: np.ndarray) -> np.ndarray:
    """Region code per unit direction from the body centre (x forward, y left, z up).

    neck: within ~27 deg of +z; upper_arm: |y| > 0.8; shoulder: z > 0.35; else chest
    (x >= 0) or back (x < 0).
    """
    u = np.asarray(directions, dtype=float)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    region = np.where(u[:, 0] >= 0.0, REGION_NAMES.index("chest"), REGION_NAMES.index("back"))
    region = np.where(u[:, 2] > 0.35, REGION_NAMES.index("shoulder"), region)
    region = np.where(np.abs(u[:, 1]) > 0.8, REGION_NAMES.index("upper_arm"), region)
    region = np.where(u[:, 2] > np.cos(0.47), REGION_NAMES.index("neck"), region)
    return region.astype(np.int64)
