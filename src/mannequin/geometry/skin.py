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
(median edge ~17 mm) with vertices closer than ``SHORT_EDGE_M`` merged and
relaxed tangentially (``relax_tangential``, better-shaped triangles hence
better tets); ``draft`` a quadric decimation of it to ``DRAFT_FACES``
triangles (open3d), for quick tests.  Both get their patches from the design
(``mannequin design``, stored in ``mannequin/data/robot_patches.npz``: a label
per face of the design surface; a face takes the label of the nearest design
face), borders straightened (``smooth_labels``), and are cut open along the
borders into explicit gap strips ``GAP_WIDTH_M`` wide (``open_gaps``).
``standard`` (~8 mm) and ``fine`` (~4 mm) are one and two midpoint
subdivisions of that ``coarse`` mesh: the same rest surface and the same
patches, so two resolutions differ in their discretisation only (their answers also
in which of the skin's equilibria each solve reaches: it has several).

Labels: ``face_patch`` (0..26, -1 for gap faces); a vertex's ``patch`` is the
patch among its faces (border vertices lie on their patch's edge), -1 only
for vertices inside a strip (the midpoints of a subdivided strip).
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib
import warnings
from typing import ClassVar

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components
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
    vertices: np.ndarray  # (n, 3) outer surface
    faces: np.ndarray  # (m, 3), outward normals
    region: np.ndarray  # (n,) index into REGION_NAMES
    patch: np.ndarray  # (n,) patch 0..26 (border vertices: their own patch), -1 inside a gap
    face_patch: np.ndarray  # (m,) patch 0..26 of every face, -1 for gap faces
    tet_vertices: np.ndarray  # (2n, 3): outer vertices then inner vertices
    tets: np.ndarray  # (3m, 4), positive volume
    outer_index: np.ndarray  # (n,) rows of tet_vertices on the outer surface
    inner_index: np.ndarray  # (n,) rows of tet_vertices on the inner surface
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


@functools.lru_cache(maxsize=8)
def labelled_surface(resolution: str):
    """``(vertices, faces, face_patch)`` of the skin surface at a resolution, gaps open.

    ``draft``/``coarse`` are relaxed, labelled from the design (nearest design face),
    and cut along the patch borders into 6 mm gap strips (``open_gaps``); ``standard``
    and ``fine`` subdivide the coarse result, so every resolution above draft has the
    same rest surface and the same patches (nested meshes: the coarse vertices come
    first, and two resolutions differ in their discretisation only).  Without a design file all faces are
    gap faces (-1).  Cached; do not modify the arrays.
    """
    if resolution not in RESOLUTIONS:
        raise ValueError(f"unknown resolution {resolution!r}; choose one of {RESOLUTIONS}")
    if resolution in ("standard", "fine"):
        v, f, fp = labelled_surface("coarse")
        return subdivide_labelled(v, f, fp, RESOLUTIONS.index(resolution) - 1)
    base = average_body()
    v, f = merge_short_edges(np.asarray(base.vertices), np.asarray(base.faces))
    if resolution == "draft":
        v, f = decimate(v, f, DRAFT_FACES)
    v = relax_tangential(v, f)
    if trimesh.Trimesh(v, f, process=False).volume < 0:  # outward normals
        f = f[:, ::-1].copy()
    d = _design_data()
    if d is None:
        return v, f, -np.ones(len(f), np.int64)
    fp = faces_on_patches(
        v, f, d["average_vertices_m"], d["design_faces"].astype(np.int64), d["face_patch"].astype(np.int64)
    )
    v, f, fp = open_gaps(v, f, smooth_labels(f, fp))
    # faces next to a moved copy can get short edges: relax the patch interiors around
    # the (fixed) gap strips
    on_gap = np.zeros(len(v), bool)
    on_gap[f[fp < 0].ravel()] = True
    return relax_tangential(v, f, fixed=on_gap), f, fp


def surface_at(resolution: str) -> trimesh.Trimesh:
    """The skin surface at a resolution as a mesh (``labelled_surface`` without labels)."""
    v, f, _ = labelled_surface(resolution)
    return trimesh.Trimesh(v, f, process=False)


def closest_on_surface(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray):
    """Closest points on a triangle surface: open3d's BVH query (float32, relative to the
    mesh's centroid) picks each point's triangle, and the closest point on that triangle is
    recomputed in float64.  Returns (points, distance, face)."""
    import open3d as o3d

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    x = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    origin = v.mean(axis=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((v - origin).astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    fid = scene.compute_closest_points(o3d.core.Tensor((x - origin).astype(np.float32)))["primitive_ids"]
    fid = fid.numpy().astype(np.int64)
    cp = trimesh.triangles.closest_point(v[f[fid]], x)
    return cp, np.linalg.norm(cp - x, axis=1), fid


def boundary_edges(faces: np.ndarray) -> np.ndarray:
    """(k, 2) sorted vertex pairs of the edges used by one face only: a mesh's open border."""
    e = np.sort(trimesh.geometry.faces_to_edges(np.asarray(faces)), axis=1)
    return e[trimesh.grouping.group_rows(e, require_count=1)]


def boundary_vertices(faces: np.ndarray) -> np.ndarray:
    """Indices of the vertices on a mesh's open border."""
    return np.unique(boundary_edges(faces))


def relax_tangential(
    vertices: np.ndarray,
    faces: np.ndarray,
    iterations: int = RELAX_ITERATIONS,
    step: float = 0.5,
    fixed: np.ndarray | None = None,
) -> np.ndarray:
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
    boundary[boundary_vertices(faces)] = True
    if fixed is not None:
        boundary |= fixed
    incidence = face_incidence(faces, n)  # same faces every iteration
    for _ in range(iterations):
        acc = np.zeros_like(v)
        np.add.at(acc, edges[:, 0], v[edges[:, 1]])
        np.add.at(acc, edges[:, 1], v[edges[:, 0]])
        d = acc / deg[:, None] - v
        nrm = vertex_normals(v, faces, incidence)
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
def face_incidence(faces: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    """(n, m) sparse 0/1 matrix: vertex i is a corner of face j (for repeated normal sums)."""
    f = np.asarray(faces)
    return sp.csr_matrix((np.ones(f.size), (f.ravel(), np.repeat(np.arange(len(f)), 3))), shape=(n_vertices, len(f)))


def vertex_normals(vertices: np.ndarray, faces: np.ndarray, incidence: sp.csr_matrix | None = None) -> np.ndarray:
    """Area-weighted unit vertex normals (n, 3) of a triangle mesh (zero for unused vertices).

    ``incidence``: ``face_incidence(faces, n)`` when the caller has it (a repeated call on
    the same mesh then costs one sparse product)."""
    x, f = np.asarray(vertices, dtype=float), np.asarray(faces)
    fn = np.cross(x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]])
    vn = (face_incidence(f, len(x)) if incidence is None else incidence) @ fn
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
    return np.concatenate([np.stack([i, j, k, kp], 1), np.stack([i, j, jp, kp], 1), np.stack([i, ip, jp, kp], 1)])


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
    return {
        "n_tets": int(len(tets)),
        "min_volume_m3": float(vol.min()),
        "max_volume_m3": float(vol.max()),
        "min_dihedral_deg": float(dih.min()),
        "max_dihedral_deg": float(dih.max()),
        "inverted": int((vol <= 0).sum()),
    }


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


def faces_on_patches(
    vertices: np.ndarray,
    faces: np.ndarray,
    design_vertices: np.ndarray,
    design_faces: np.ndarray,
    design_face_patch: np.ndarray,
) -> np.ndarray:
    """(m,) patch of every face of a surface near the design surface: the design face
    nearest to the face's centroid."""
    _, _, fid = closest_on_surface(design_vertices, design_faces, np.asarray(vertices)[faces].mean(axis=1))
    return np.asarray(design_face_patch, np.int64)[fid]


def transfer_patches(
    vertices: np.ndarray,
    faces: np.ndarray,
    design_vertices: np.ndarray,
    design_faces: np.ndarray,
    design_face_patch: np.ndarray,
    gap_width_m: float = GAP_WIDTH_M,
) -> np.ndarray:
    """(n,) patch per vertex of any surface near the design surface (a scan, another mesh),
    -1 in gaps: within half the gap width of a design border, or between faces of
    different patches.  The skin itself has explicit gap strips (``open_gaps``)."""
    _, _, fid = closest_on_surface(design_vertices, design_faces, vertices)
    patch = design_face_patch[fid].astype(np.int64)
    border = _border_points(design_vertices, design_faces, design_face_patch)
    if len(border):
        dist, _ = cKDTree(border).query(vertices)
        patch[dist < 0.5 * gap_width_m] = -1
    fp = faces_on_patches(vertices, faces, design_vertices, design_faces, design_face_patch)
    lo = np.full(len(vertices), np.iinfo(np.int64).max)
    hi = np.full(len(vertices), np.iinfo(np.int64).min)
    for q in range(3):
        np.minimum.at(lo, faces[:, q], fp)
        np.maximum.at(hi, faces[:, q], fp)
    patch[lo != hi] = -1
    return patch


def _corner(faces: np.ndarray, face: np.ndarray, vertex: np.ndarray) -> np.ndarray:
    """Corner index 3 f + k of ``vertex`` in ``face`` (vectorised)."""
    return 3 * face + np.argmax(faces[face] == vertex[:, None], axis=1)


def _fill_junctions(faces: np.ndarray, original: np.ndarray) -> np.ndarray:
    """Triangle fans closing the holes left where three or more patches meet.

    A hole is a chain of half-edges without a twin whose two ends are copies of the
    same original vertex; the fan (u0, u_{j+1}, u_j) gives each of them its twin."""
    he = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = he[:, 0] * (faces.max() + 1) + he[:, 1]
    twin = he[:, 1] * (faces.max() + 1) + he[:, 0]
    lone = he[~np.isin(twin, key) & (original[he[:, 0]] == original[he[:, 1]])]
    fans = []
    for o in np.unique(original[lone[:, 0]]):
        chain = lone[original[lone[:, 0]] == o]
        nxt = dict(zip(chain[:, 0].tolist(), chain[:, 1].tolist()))
        if len(nxt) != len(chain):
            raise ValueError(f"patch junction at vertex {o} is not a simple fan")
        starts = set(nxt) - set(nxt.values())  # a path (mesh border) or a cycle
        u = [starts.pop() if starts else chain[0, 0]]
        while u[-1] in nxt and len(u) <= len(chain):
            u.append(nxt[u[-1]])
        if u[-1] == u[0]:
            u.pop()
        fans += [(u[0], u[j + 1], u[j]) for j in range(1, len(u) - 1)]
    return np.array(fans, np.int64).reshape(-1, 3)


def smooth_labels(faces: np.ndarray, face_patch: np.ndarray, max_rounds: int = 10) -> np.ndarray:
    """Straighten patch borders by relabelling (the paper smooths them by hand): a face
    whose three edge neighbours include two of another patch joins it, until nothing
    changes; no patch loses its last face.

    A border along mesh edges zigzags; a one-triangle tooth has a 60 deg corner, where a
    mitred 3 mm offset is 6 mm, so the gap would be twice as wide there."""
    fp = np.array(face_patch, np.int64)
    _, pairs = interior_edges(faces)
    m = len(fp)
    src, dst = np.concatenate([pairs[:, 0], pairs[:, 1]]), np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    slot = np.arange(len(src)) - np.searchsorted(src, src)  # 0, 1, 2 within each face
    nb = np.full((m, 3), -1)
    nb[src, slot] = dst
    for _ in range(max_rounds):
        lab = np.where(nb >= 0, fp[np.maximum(nb, 0)], -2)
        two = np.full(m, -2)
        for x, y in ((0, 1), (0, 2), (1, 2)):
            hit = (lab[:, x] == lab[:, y]) & (lab[:, x] >= 0) & (lab[:, x] != fp)
            two[hit] = lab[hit, x]
        change = np.flatnonzero(two >= 0)
        counts = np.bincount(fp, minlength=fp.max() + 1)
        change = change[counts[fp[change]] > 1]
        if change.size == 0:
            break
        fp[change] = two[change]
    return fp


def open_gaps(
    vertices: np.ndarray,
    faces: np.ndarray,
    face_patch: np.ndarray,
    gap_width_m: float = GAP_WIDTH_M,
    max_halvings: int = 6,
):
    """Cut a labelled surface along its patch borders and insert explicit gap strips.

    Every vertex on a border is split into one copy per fan sector of equally labelled
    faces; each copy moves into its own patch by ``h = gap_width_m / 2`` along ``s / |s|``,
    ``s`` the sum of the unit inward normals ``n x e`` of its (one or two) border edges
    ``e`` — perpendicular to the chord through its border neighbours, so paired copies end
    ``2 h`` apart even where the border zigzags along mesh edges (a mitred offset would be
    twice as wide at every 60 deg tooth) — and is projected back onto the surface.  The
    opened border edges are joined by strips of two triangles, and the holes at junctions
    of three or more patches by fans.  A copy whose move would flip one of its faces moves
    half as far (up to ``max_halvings`` times).

    Returns ``(vertices, faces, face_patch)``: gap faces have patch -1; every vertex
    belongs to exactly one patch (the copies lie on their patch's border), see
    ``vertex_patch_of_faces``.
    Patch faces keep their order; gap faces follow.  Midpoint subdivision of the result
    keeps the gaps and the geometry (``subdivide_labelled``).
    """
    v0 = np.asarray(vertices, float)
    f0 = np.asarray(faces, np.int64)
    fp = np.asarray(face_patch, np.int64)
    m = len(f0)
    if fp.shape != (m,):
        raise ValueError(f"face_patch must have one label per face ({m}), got shape {fp.shape}")
    if not np.all(np.isfinite(v0)):
        raise ValueError("vertices contain NaN or inf")
    edges, pairs = interior_edges(f0)
    same = fp[pairs[:, 0]] == fp[pairs[:, 1]]
    links = [(_corner(f0, pairs[same, 0], u), _corner(f0, pairs[same, 1], u)) for u in edges[same].T]
    a, b = np.concatenate([l[0] for l in links]), np.concatenate([l[1] for l in links])
    graph = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(3 * m, 3 * m))
    _, comp = connected_components(graph, directed=False)  # one new vertex per corner sector
    _, first, copy_of_corner = np.unique(comp, return_index=True, return_inverse=True)
    original = f0.ravel()[first]
    f1 = copy_of_corner.reshape(m, 3)

    # strips across every border edge (a, b): g1 holds the directed edge a -> b
    be, bp = edges[~same], pairs[~same]
    k1 = np.argmax(f0[bp[:, 0]] == be[:, :1], axis=1)
    forward = f0[bp[:, 0], (k1 + 1) % 3] == be[:, 1]
    g1 = np.where(forward, bp[:, 0], bp[:, 1])
    g2 = np.where(forward, bp[:, 1], bp[:, 0])
    a1 = copy_of_corner[_corner(f0, g1, be[:, 0])]
    b1 = copy_of_corner[_corner(f0, g1, be[:, 1])]
    a2 = copy_of_corner[_corner(f0, g2, be[:, 0])]
    b2 = copy_of_corner[_corner(f0, g2, be[:, 1])]

    # inward border normals n x (edge), n the surface normal at the original vertex
    nrm = vertex_normals(v0, f0)
    x = v0[original]
    s = np.zeros_like(x)
    cnt = np.zeros(len(x))  # border edges per copy
    for tail, head in ((a1, b1), (b2, a2)):  # border edges as their patch face has them
        for c in (tail, head):
            d = np.cross(nrm[original[c]], x[head] - x[tail])
            d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
            np.add.at(s, c, d)
            np.add.at(cnt, c, 1.0)
    h = 0.5 * gap_width_m
    on = cnt > 0
    disp = np.zeros_like(x)
    disp[on] = h * s[on] / np.maximum(np.linalg.norm(s[on], axis=1, keepdims=True), 1e-300)
    fn0 = np.cross(v0[f0[:, 1]] - v0[f0[:, 0]], v0[f0[:, 2]] - v0[f0[:, 0]])
    scale = np.ones(len(x))
    for _ in range(max_halvings + 1):
        moved = x.copy()
        moved[on] = closest_on_surface(v0, f0, x[on] + scale[on, None] * disp[on])[0]
        fn1 = np.cross(moved[f1[:, 1]] - moved[f1[:, 0]], moved[f1[:, 2]] - moved[f1[:, 0]])
        flipped = np.einsum("ij,ij->i", fn0, fn1) <= 0.05 * np.linalg.norm(fn0, axis=1) ** 2
        if not flipped.any():
            break
        scale[np.unique(f1[flipped])] *= 0.5
    else:
        raise ValueError(f"opening {gap_width_m * 1e3:.1f} mm gaps flips {int(flipped.sum())} faces")
    # quad b1 -> a1 -> a2 -> b2: split along its shorter diagonal
    short = (np.linalg.norm(moved[b1] - moved[a2], axis=1) <= np.linalg.norm(moved[a1] - moved[b2], axis=1))[:, None]
    strips = np.concatenate(
        [
            np.where(short, np.stack([b1, a1, a2], 1), np.stack([b1, a1, b2], 1)),
            np.where(short, np.stack([b1, a2, b2], 1), np.stack([a1, a2, b2], 1)),
        ]
    )
    faces_out = np.concatenate([f1, strips])
    faces_out = np.concatenate([faces_out, _fill_junctions(faces_out, original)])
    face_patch_out = np.concatenate([fp, np.full(len(faces_out) - m, -1, np.int64)])
    return moved, faces_out, face_patch_out


def vertex_patch_of_faces(faces: np.ndarray, face_patch: np.ndarray, n_vertices: int) -> np.ndarray:
    """(n,) patch of each vertex: the patch label among its faces, -1 when it only touches
    gap faces.  Raises when a vertex touches two patches (the gaps were not opened)."""
    lo = np.full(n_vertices, np.iinfo(np.int64).max)
    hi = np.full(n_vertices, -1)
    on = face_patch >= 0
    for q in range(3):
        np.minimum.at(lo, faces[on, q], face_patch[on])
        np.maximum.at(hi, faces[on, q], face_patch[on])
    if np.any((hi >= 0) & (lo != hi)):
        raise ValueError("vertices shared by two patches: open the gaps first (open_gaps)")
    return hi


def subdivide_labelled(vertices: np.ndarray, faces: np.ndarray, face_patch: np.ndarray, times: int):
    """Midpoint subdivision keeping face labels (each child has its parent's patch)."""
    v, f = subdivide_midpoint(vertices, faces, times)  # children of face i: rows 4^t i .. 4^t (i + 1) - 1
    return v, f, np.repeat(np.asarray(face_patch), 4**times)


def gap_widths(vertices: np.ndarray, faces: np.ndarray, face_patch: np.ndarray) -> np.ndarray:
    """Width (m) of the gap strip at every vertex on a patch border: the distance from the
    vertex to the nearest face of another patch."""
    vp = vertex_patch_of_faces(faces, face_patch, len(vertices))
    border = np.unique(faces[face_patch < 0])
    border = border[vp[border] >= 0]
    out = np.full(len(border), np.inf)
    for p in np.unique(vp[border]):
        mine = border[vp[border] == p]
        others = faces[(face_patch >= 0) & (face_patch != p)]
        if len(others):
            out[vp[border] == p] = closest_on_surface(vertices, others, vertices[mine])[1]
    return out


# --------------------------------------------------------------------------- build
@functools.lru_cache(maxsize=8)
def build_skin(resolution: str = "standard") -> Skin:
    """The robot's skin at a resolution (cached; arrays are shared, do not modify them)."""
    v, f, fp = (np.array(a) for a in labelled_surface(resolution))
    v, f, fp = v.astype(float), f.astype(np.int64), fp.astype(np.int64)
    if _design_data() is None:
        warnings.warn(f"{PATCH_DATA} missing: run `mannequin design`; all skin vertices get patch -1", stacklevel=2)
    region = region_labels(trimesh.Trimesh(v, f, process=False))
    patch = vertex_patch_of_faces(f, fp, len(v))
    x, tets, outer, inner = tet_layer(v, f)
    q = mesh_quality(x, tets)
    if (fp >= 0).any():
        w = gap_widths(v, f, fp)
        area = trimesh.triangles.area(v[f])
        q.update(
            {
                "gap_width_median_m": float(np.median(w)),
                "gap_width_min_m": float(w.min()),
                "gap_width_p95_m": float(np.percentile(w, 95)),
                "gap_area_fraction": float(area[fp < 0].sum() / area.sum()),
                "gap_vertex_fraction": float(np.mean(patch < 0)),
            }
        )
    for arr in (v, f, fp, region, patch, x, tets, outer, inner):
        arr.setflags(write=False)
    return Skin(
        vertices=v,
        faces=f,
        region=region,
        patch=patch,
        face_patch=fp,
        tet_vertices=x,
        tets=tets,
        outer_index=outer,
        inner_index=inner,
        resolution=resolution,
        quality=q,
    )
