"""The robot's skin: average body -> shoulder-region surface -> regions, patches, 1.5 mm tet layer.

Pipeline (paper II.B): the skin's rest shape is the average of a population of
bodies (same topology, so the average is the vertex-wise mean).  The surface is
the body model's region (neck, shoulders, chest, back, upper arms).  The
solid skin is the layer between this outer surface and the surface offset
inward by ``SKIN_THICKNESS_M`` along the vertex normals; each triangular prism
is split into three tetrahedra with the global-vertex-order rule (the
diagonal of every quad side joins its lower-index outer vertex to its
higher-index inner vertex), so neighbouring prisms agree on the shared faces
and the mesh is conforming.  Tets are oriented to positive volume.

Resolutions (the fidelity knob): ``coarse`` is the body model's own mesh
(median edge ~17 mm) with vertices closer than ``SHORT_EDGE_M`` merged,
``standard`` one midpoint subdivision (~8 mm), ``fine`` two (~4 mm), ``draft``
a quadric decimation of ``coarse`` to ``DRAFT_FACES`` triangles (open3d), for
quick tests.  Every resolution is then relaxed tangentially
(``relax_tangential``) for better-shaped triangles, hence better tets.

The patch of each vertex comes from the design (``mannequin design``), stored
in ``mannequin/data/robot_patches.npz``: a label per face of the design
surface; a vertex gets the label of the nearest design face, and is in a gap
(-1) when it lies within half the gap width of a border between two patches,
or when its incident faces carry different patches (so even a coarse mesh has
patches separated by a row of gap vertices).
"""
from __future__ import annotations

import dataclasses
import functools
import pathlib
import warnings
from typing import ClassVar

import numpy as np
import trimesh
from scipy.spatial import cKDTree

SKIN_THICKNESS_M = 1.5e-3
GAP_WIDTH_M = 6e-3
RESOLUTIONS = ("draft", "coarse", "standard", "fine")
DRAFT_FACES = 1200
RELAX_ITERATIONS = 8
SHORT_EDGE_M = 3e-3
REGION_NAMES = ("neck", "shoulder", "chest", "back", "upper_arm")
POPULATION_SIZE = 200
POPULATION_SEED = 0
PATCH_DATA = pathlib.Path(__file__).resolve().parent.parent / "data" / "robot_patches.npz"


@dataclasses.dataclass(frozen=True)
class Skin:
    """Skin surface, labels and tetrahedral layer (metres, frame mannequin_base)."""

    REGION_NAMES: ClassVar[tuple] = REGION_NAMES
    vertices: np.ndarray      # (n, 3) outer surface
    faces: np.ndarray         # (m, 3), outward normals
    region: np.ndarray        # (n,) index into REGION_NAMES
    patch: np.ndarray         # (n,) patch 0..26, -1 in a gap (all -1 without a design)
    tet_vertices: np.ndarray  # (2n, 3): outer vertices then inner vertices
    tets: np.ndarray          # (3m, 4), positive volume
    outer_index: np.ndarray   # (n,) rows of tet_vertices on the outer surface
    inner_index: np.ndarray   # (n,) rows of tet_vertices on the inner surface
    resolution: str = "standard"
    quality: dict = dataclasses.field(default_factory=dict)


# --------------------------------------------------------------------------- average body
def average_vertices(n: int = POPULATION_SIZE, seed: int = POPULATION_SEED) -> np.ndarray:
    """Vertex-wise mean (n_v, 3) of a seeded population of the body model (both sexes)."""
    from mannequin.geometry.body import BodyModel, sample_population

    model = BodyModel()
    pop = sample_population(n, seed=seed)
    return model.vertices([p for _, p in pop]).mean(axis=0)


@functools.lru_cache(maxsize=1)
def _design_data():
    if not PATCH_DATA.exists():
        return None
    d = np.load(PATCH_DATA)
    return {k: d[k] for k in d.files}


def average_body(n: int = POPULATION_SIZE, seed: int = POPULATION_SEED) -> trimesh.Trimesh:
    """The skin's rest shape at the body model's resolution (from the design file when present,
    so every process gets the same skin the design used)."""
    from mannequin.geometry.body import BodyModel

    faces = BodyModel().faces
    d = _design_data()
    if d is not None and n == POPULATION_SIZE and seed == POPULATION_SEED:
        v = d["average_vertices_m"]
    else:
        v = average_vertices(n, seed)
    return trimesh.Trimesh(v, faces, process=False)


# --------------------------------------------------------------------------- resolution
def subdivide_midpoint(vertices: np.ndarray, faces: np.ndarray, times: int):
    """Midpoint subdivision (each triangle -> 4), ``times`` times; keeps orientation."""
    v, f = np.asarray(vertices), np.asarray(faces)
    for _ in range(times):
        v, f = trimesh.remesh.subdivide(v, f)
    return np.asarray(v), np.asarray(f)


def decimate(vertices: np.ndarray, faces: np.ndarray, n_faces: int):
    """Quadric-error decimation (open3d) to about ``n_faces`` triangles, boundary kept."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(faces))
    s = m.simplify_quadric_decimation(int(n_faces), boundary_weight=1e3)
    s.remove_unreferenced_vertices()
    return np.asarray(s.vertices), np.asarray(s.triangles, dtype=np.int64)


def merge_short_edges(vertices: np.ndarray, faces: np.ndarray, eps_m: float = SHORT_EDGE_M):
    """Merge vertices closer than ``eps_m`` (open3d), dropping degenerate / duplicate faces.

    MakeHuman's nipple fans have ~1 mm edges; in a 1.5 mm layer they make needle tets."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(faces))
    m = m.merge_close_vertices(eps_m)
    m.remove_degenerate_triangles()
    m.remove_duplicated_triangles()
    m.remove_unreferenced_vertices()
    return np.asarray(m.vertices), np.asarray(m.triangles, dtype=np.int64)


def surface_at(resolution: str) -> trimesh.Trimesh:
    """The average body's region surface at a resolution (see module docstring)."""
    if resolution not in RESOLUTIONS:
        raise ValueError(f"unknown resolution {resolution!r}; choose one of {RESOLUTIONS}")
    base = average_body()
    v, f = merge_short_edges(np.asarray(base.vertices), np.asarray(base.faces))
    if resolution == "draft":
        v, f = decimate(v, f, DRAFT_FACES)
    elif resolution == "standard":
        v, f = subdivide_midpoint(v, f, 1)
    elif resolution == "fine":
        v, f = subdivide_midpoint(v, f, 2)
    v = relax_tangential(v, f)
    mesh = trimesh.Trimesh(v, f, process=False)
    if mesh.volume < 0:  # decimation keeps orientation; guard anyway (outward normals)
        mesh.invert()
    return mesh


def closest_on_surface(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, k: int = 12):
    """Closest points on a triangle surface: exact point-triangle distance over the ``k``
    faces with the nearest centroids (no rtree needed).  Returns (points, distance, face)."""
    tri = np.asarray(vertices)[np.asarray(faces)]
    k = min(k, len(tri))
    _, cand = cKDTree(tri.mean(axis=1)).query(points, k=k)
    cand = cand.reshape(len(points), k)
    rep = np.repeat(np.asarray(points, dtype=float), k, axis=0)
    cp = trimesh.triangles.closest_point(tri[cand.ravel()], rep).reshape(len(points), k, 3)
    dist = np.linalg.norm(cp - np.asarray(points)[:, None, :], axis=2)
    best = dist.argmin(axis=1)
    rows = np.arange(len(points))
    return cp[rows, best], dist[rows, best], cand[rows, best]


def relax_tangential(vertices: np.ndarray, faces: np.ndarray, iterations: int = RELAX_ITERATIONS,
                     step: float = 0.5) -> np.ndarray:
    """Improve triangle shapes: move interior vertices toward their neighbours' mean within
    the tangent plane (umbrella operator minus its normal part), boundary fixed, then
    project back onto the original surface.  MakeHuman's nipple fans and the midpoint
    subdivision make slivers otherwise (near-0 deg dihedral angles in the tet layer)."""
    v = np.array(vertices, dtype=float)
    mesh = trimesh.Trimesh(v, faces, process=False)
    edges = mesh.edges_unique
    n = len(v)
    deg = np.bincount(edges.ravel(), minlength=n).astype(float)
    boundary = np.zeros(n, bool)
    _, inv, cnt = np.unique(mesh.edges_sorted, axis=0, return_inverse=True, return_counts=True)
    be = mesh.edges_sorted[cnt[inv.ravel()] == 1]
    boundary[be.ravel()] = True
    for _ in range(iterations):
        acc = np.zeros_like(v)
        np.add.at(acc, edges[:, 0], v[edges[:, 1]])
        np.add.at(acc, edges[:, 1], v[edges[:, 0]])
        d = acc / deg[:, None] - v
        nrm = vertex_normals(v, faces)
        d -= np.einsum("ij,ij->i", d, nrm)[:, None] * nrm
        d[boundary] = 0.0
        v += step * d
    v[~boundary] = closest_on_surface(vertices, faces, v[~boundary])[0]
    return v


# --------------------------------------------------------------------------- regions
def region_labels(mesh: trimesh.Trimesh, landmarks=None) -> np.ndarray:
    """(n,) index into REGION_NAMES from garment landmarks of the surface itself.

    neck: above the side-neck-point level and within the neck's width;
    upper_arm: lateral of the acromia; shoulder: the rest of the band above
    the middle between armpit and acromion levels; chest / back: the rest,
    in front of / behind the coronal plane through the neck centre.
    """
    from mannequin.geometry.measure import find_landmarks

    lm = landmarks or find_landmarks(mesh)
    v = np.asarray(mesh.vertices)
    y_snp = np.abs(lm.side_neck_point[:, 1]).mean()
    z_snp = lm.side_neck_point[:, 2].mean()
    y_acr = np.abs(lm.acromion[:, 1]).mean()
    z_acr = lm.acromion[:, 2].mean()
    ay = np.abs(v[:, 1] - lm.neck_centre[1])
    region = np.where(v[:, 0] >= lm.neck_centre[0], REGION_NAMES.index("chest"), REGION_NAMES.index("back"))
    shoulder = v[:, 2] > 0.5 * (lm.axilla_z + z_acr)
    region[shoulder] = REGION_NAMES.index("shoulder")
    region[ay > y_acr] = REGION_NAMES.index("upper_arm")
    region[(v[:, 2] > z_snp - 0.01) & (ay < y_snp + 0.01)] = REGION_NAMES.index("neck")
    return region


# --------------------------------------------------------------------------- tet layer
def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (n, 3) of a triangle mesh (zero for unused vertices)."""
    x, f = np.asarray(vertices, dtype=float), np.asarray(faces)
    fn = np.cross(x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]])
    vn = np.zeros_like(x)
    for c in range(3):
        vn += np.stack([np.bincount(f[:, c], weights=fn[:, k], minlength=len(x)) for k in range(3)], 1)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)


def prism_tets(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(3m, 4) tets of the prisms between outer faces and their copies offset by n_vertices.

    With the triangle's vertices sorted by global index (i < j < k) and primes
    for inner copies: (i, j, k, k'), (i, j, j', k'), (i, i', j', k'): every
    quad side (a, b, b', a'), a < b, is split along a-b' in both prisms sharing it.
    """
    s = np.sort(faces, axis=1)
    i, j, k = s.T
    ip, jp, kp = i + n_vertices, j + n_vertices, k + n_vertices
    return np.concatenate([np.stack([i, j, k, kp], 1), np.stack([i, j, jp, kp], 1),
                           np.stack([i, ip, jp, kp], 1)])


def tet_volumes(x: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volumes det[x1-x0, x2-x0, x3-x0] / 6."""
    a, b, c, d = (x[tets[:, q]] for q in range(4))
    return np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) / 6.0


def orient_positive(x: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Swap two vertices of negative tets so every volume is positive."""
    t = tets.copy()
    neg = tet_volumes(x, t) < 0
    t[neg, 2], t[neg, 3] = tets[neg, 3], tets[neg, 2]
    return t


def dihedral_angles(x: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(T, 6) interior dihedral angles (rad) at the six edges of each tet."""
    p = [x[tets[:, q]] for q in range(4)]
    faces = [(1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2)]  # face opposite vertex q
    normals = []
    for q, (a, b, c) in enumerate(faces):
        n = np.cross(p[b] - p[a], p[c] - p[a])
        # orient outward: away from the opposite vertex
        s = np.sign(np.einsum("ij,ij->i", n, p[a] - p[q]))[:, None]
        normals.append(n * s / np.linalg.norm(n, axis=1, keepdims=True))
    out = []
    for a, b in [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]:
        # edge shared by the faces opposite the two other vertices
        cos = -np.einsum("ij,ij->i", normals[a], normals[b])
        out.append(np.arccos(np.clip(cos, -1.0, 1.0)))
    return np.stack(out, axis=1)


def mesh_quality(x: np.ndarray, tets: np.ndarray) -> dict:
    """Min/max volume (m^3) and worst (smallest / largest) dihedral angles (deg) of a tet mesh."""
    vol = tet_volumes(x, tets)
    dih = np.degrees(dihedral_angles(x, tets))
    return {"n_tets": int(len(tets)), "min_volume_m3": float(vol.min()), "max_volume_m3": float(vol.max()),
            "min_dihedral_deg": float(dih.min()), "max_dihedral_deg": float(dih.max()),
            "inverted": int((vol <= 0).sum())}


def tet_layer(vertices: np.ndarray, faces: np.ndarray, thickness_m: float = SKIN_THICKNESS_M):
    """Tet layer of a given thickness inside an outward-oriented surface.

    Returns ``(tet_vertices (2n, 3), tets (3m, 4), outer_index, inner_index)``.
    """
    if thickness_m <= 0:
        raise ValueError(f"skin thickness must be positive, got {thickness_m}")
    n = len(vertices)
    inner = vertices - thickness_m * vertex_normals(vertices, faces)
    x = np.vstack([vertices, inner])
    tets = orient_positive(x, prism_tets(faces, n))
    return x, tets, np.arange(n), np.arange(n, 2 * n)


# --------------------------------------------------------------------------- patches
def interior_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edges shared by two faces: ``(edges (e, 2) vertex pairs, face_pairs (e, 2))``."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    fid = np.tile(np.arange(len(faces)), 3)
    key = np.sort(e, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, fid = key[order], fid[order]
    i = np.flatnonzero(np.all(key[1:] == key[:-1], axis=1))
    return key[i], np.stack([fid[i], fid[i + 1]], axis=1)


def _border_points(vertices, faces, face_patch, step_m=5e-4):
    """Dense points on the edges separating faces of different patches."""
    edges, pairs = interior_edges(faces)
    edges = edges[face_patch[pairs[:, 0]] != face_patch[pairs[:, 1]]]
    if len(edges) == 0:
        return np.zeros((0, 3))
    a, b = vertices[edges[:, 0]], vertices[edges[:, 1]]
    k = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / step_m).astype(int))
    t = np.concatenate([np.arange(q + 1) / q for q in k])
    return np.repeat(a, k + 1, axis=0) + np.repeat(b - a, k + 1, axis=0) * t[:, None]


def transfer_patches(vertices: np.ndarray, faces: np.ndarray, design_vertices: np.ndarray,
                     design_faces: np.ndarray, design_face_patch: np.ndarray,
                     gap_width_m: float = GAP_WIDTH_M) -> np.ndarray:
    """(n,) patch per vertex of any surface near the design surface, -1 in gaps (module docstring)."""
    _, _, fid = closest_on_surface(design_vertices, design_faces, vertices)
    patch = design_face_patch[fid].astype(np.int64)
    border = _border_points(design_vertices, design_faces, design_face_patch)
    if len(border):
        dist, _ = cKDTree(border).query(vertices)
        patch[dist < 0.5 * gap_width_m] = -1
    # faces of this surface: patch of their centre; vertices between different patches are gaps
    _, _, fid_c = closest_on_surface(design_vertices, design_faces, vertices[faces].mean(axis=1))
    fp = design_face_patch[fid_c]
    lo = np.full(len(vertices), np.iinfo(np.int64).max)
    hi = np.full(len(vertices), np.iinfo(np.int64).min)
    for q in range(3):
        np.minimum.at(lo, faces[:, q], fp)
        np.maximum.at(hi, faces[:, q], fp)
    patch[lo != hi] = -1
    return patch


# --------------------------------------------------------------------------- build
@functools.lru_cache(maxsize=8)
def build_skin(resolution: str = "standard") -> Skin:
    """The robot's skin at a resolution (cached; arrays are shared, do not modify them)."""
    surf = surface_at(resolution)
    v, f = np.asarray(surf.vertices, dtype=float), np.asarray(surf.faces, dtype=np.int64)
    region = region_labels(surf)
    d = _design_data()
    if d is None:
        warnings.warn(f"{PATCH_DATA} missing: run `mannequin design`; all skin vertices get patch -1")
        patch = -np.ones(len(v), dtype=np.int64)
    else:
        patch = transfer_patches(v, f, d["average_vertices_m"], d["design_faces"].astype(np.int64),
                                 d["face_patch"].astype(np.int64))
    x, tets, outer, inner = tet_layer(v, f)
    q = mesh_quality(x, tets)
    for arr in (v, f, region, patch, x, tets, outer, inner):
        arr.setflags(write=False)
    return Skin(vertices=v, faces=f, region=region, patch=patch, tet_vertices=x, tets=tets,
                outer_index=outer, inner_index=inner, resolution=resolution, quality=q)
