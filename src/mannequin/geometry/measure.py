"""Garment-anthropometry measurements on an upper-body mesh (metres, REP 103: x fwd, y left, z up).

Definitions follow the named measurements of ISO 8559-1:2017 (garment
construction anthropometry) and GB/T 16160-2017 (Chinese garment
anthropometry), taken on a surface mesh instead of a person.  Landmarks are
found geometrically, so any upright upper-body mesh (our body model, the
robot's skin, a user's PLY/OBJ/STL scan) can be measured.  Approximations:

* **Axilla level** ``z_ax``: highest horizontal section whose closed torso
  loop is apart from pieces of both arms.  Requires the
  arms held away from the torso (A-pose), as in the model and on the robot.
* **Neck**: closed sections, tilted forward by ``NECK_TILTS_DEG`` about y
  (the neck leans forward), from the top down until the loop is
  ``NECK_WIDENING`` times wider than the narrowest one (where the neck flares
  into the shoulders); the neck centre is the centroid of the narrowest.
* **Side neck point / acromion**: on the upper profile ``z_top(y)`` of the
  coronal section through the neck centre, from the neck side outwards, a
  continuous three-segment line is fitted (neck flare, shoulder line, arm);
  the first hinge is the side neck point, the second the acromion (shoulder
  point, where the shoulder line turns into the arm).
* **shoulder_width**: biacromial breadth, straight distance between the
  left and right acromion (ISO 8559-1 "shoulder width" as a straight breadth;
  GB/T 16160 measures the surface arc ("total shoulder width"), which is longer).
* **shoulder_slope**: angle (rad) between the shoulder line (side neck point
  to acromion) and the horizontal, mean of both sides.
* **shoulder_thickness**: largest antero-posterior (x) depth of the torso
  loop in horizontal sections from the axilla level down 4 cm
  (chest depth under the armpits).
* **neck_circumference**: neck girth, the smallest tape length (convex-hull
  perimeter) of those neck sections (the tape lies perpendicular to the
  inclined neck where its girth is smallest).
* **arm_circumference**: upper-arm girth, tape length of the arm section
  perpendicular to the upper-arm axis, ``ARM_GIRTH_BELOW_AXILLA_M`` below the
  axilla level (the robot's arm stub ends above the mid-arm level used by
  ISO 7250-1), mean of both arms.
* **chest_circumference**: chest (bust) girth, the largest horizontal tape
  length of the torso loop from the axilla level down
  ``CHEST_BAND_M`` (under the armpits, over the shoulder blades and the bust).

"Tape length" is the perimeter of the 2-D convex hull of the section loop: a
tape bridges concavities (between the breasts, over the spine) like the hull.

**Failed slices.**  A section can go wrong on a real mesh (a fold, a pinched or
refined neck, a section that caught a piece of the surface instead of the whole
girth).  Such a slice is detected, not measured: a neck section whose girth is below
``NECK_SLICE_MIN_RATIO`` of the median of its tilt's sections is left out (the neck's
girth changes smoothly, at most ``NECK_WIDENING`` along the sections), and a
measurement outside the adult ranges of ``PLAUSIBLE_RANGES`` raises
:class:`MeasurementError` naming it.  ``measure_all(..., notes=[])`` collects what
was left out.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import trimesh
from scipy.optimize import minimize_scalar
from scipy.spatial import ConvexHull

ARM_GIRTH_BELOW_AXILLA_M = 0.025
CHEST_BAND_M = 0.12
THICKNESS_BAND_M = 0.04
NECK_WIDENING = 1.25
NECK_TILTS_DEG = (-10.0, 0.0, 10.0, 20.0, 30.0)
PROFILE_BIN_M = 0.004
MIN_EXTENT_M, MAX_EXTENT_M = 0.05, 3.0
MEASUREMENT_NAMES = (
    "shoulder_width",
    "shoulder_slope",
    "shoulder_thickness",
    "neck_circumference",
    "arm_circumference",
    "chest_circumference",
)
NECK_SLICE_MIN_RATIO = 0.7
#: Far outside what adults measure (m; slope rad): a value beyond is a failed measurement,
#: not a body.  Adult neck girths are ~0.28-0.48 m, upper arms ~0.20-0.45 m, chests
#: ~0.70-1.40 m, biacromial breadths ~0.30-0.50 m (the robot's rest skin and the
#: population lie well inside).
PLAUSIBLE_RANGES = {
    "shoulder_width": (0.25, 0.60),
    "shoulder_slope": (np.radians(-10.0), np.radians(50.0)),
    "shoulder_thickness": (0.12, 0.40),
    "neck_circumference": (0.22, 0.60),
    "arm_circumference": (0.15, 0.55),
    "chest_circumference": (0.55, 1.70),
}


class MeasurementError(ValueError):
    """A measurement that failed (an implausible value or no usable section), named."""


# --------------------------------------------------------------------------- input checks
def as_mesh(mesh_or_path) -> trimesh.Trimesh:
    """A ``trimesh.Trimesh`` from a mesh, a ``(vertices, faces)`` pair or a PLY/OBJ/STL path."""
    if isinstance(mesh_or_path, trimesh.Trimesh):
        return mesh_or_path
    if isinstance(mesh_or_path, (str, pathlib.Path)):
        p = pathlib.Path(mesh_or_path)
        if not p.exists():
            raise ValueError(f"mesh file {p} does not exist")
        loaded = trimesh.load(p, force="mesh", process=False)
        if not isinstance(loaded, trimesh.Trimesh):
            raise ValueError(f"{p} holds no triangle mesh")
        return loaded
    if isinstance(mesh_or_path, (tuple, list)) and len(mesh_or_path) == 2:
        v = np.asarray(mesh_or_path[0], dtype=float)
        f = np.asarray(mesh_or_path[1], dtype=np.int64)
        if v.ndim != 2 or v.shape[-1] != 3 or f.ndim != 2 or f.shape[-1] != 3:
            raise ValueError(f"expected vertices (n, 3) and faces (m, 3), got {v.shape} and {f.shape}")
        return trimesh.Trimesh(v, f, process=False)
    raise ValueError(f"cannot make a mesh from {type(mesh_or_path).__name__}")


def validate_body_mesh(mesh_or_path, *, require_manifold: bool = True) -> trimesh.Trimesh:
    """Check a body mesh for measurement; return it as ``trimesh.Trimesh``.

    Raises ``ValueError`` naming the problem: empty mesh, NaN/inf vertices, face
    indices out of range, a size that is not metres (millimetres or centimetres
    give extents of hundreds), a wrong up axis (the depth ``x`` must be the
    smallest extent and the top narrower than the bottom: an upright body,
    REP 103), non-manifold edges (shared by more than two faces).
    """
    mesh = as_mesh(mesh_or_path)
    v = np.asarray(mesh.vertices, dtype=float)
    f = np.asarray(mesh.faces)
    if len(v) == 0 or len(f) == 0:
        raise ValueError("empty mesh: no vertices or no faces")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"mesh vertices contain NaN or inf ({int((~np.isfinite(v)).any(1).sum())} vertices)")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError("face indices out of range")
    ext = v.max(axis=0) - v.min(axis=0)
    if ext.max() > MAX_EXTENT_M:
        unit = "millimetres" if ext.max() > 100 * MAX_EXTENT_M else "centimetres or another unit"
        raise ValueError(
            f"mesh extent {ext.max():.1f} is too large for a body in metres; it looks like {unit}: scale it to metres"
        )
    if ext.max() < MIN_EXTENT_M:
        raise ValueError(f"mesh extent {ext.max():.4f} m is too small for a body in metres")
    if not (ext[0] < ext[1] and ext[0] < ext[2]):
        raise ValueError(
            f"wrong up axis: extents x={ext[0]:.3f}, y={ext[1]:.3f}, z={ext[2]:.3f} m; "
            "expected an upright body (z up, x forward: depth x the smallest extent), "
            "is the body lying down?"
        )
    z = v[:, 2]
    top = v[z > z.max() - 0.1 * ext[2], 1]
    bottom = v[z < z.min() + 0.1 * ext[2], 1]
    if np.ptp(top) > np.ptp(bottom):
        raise ValueError(
            "wrong up axis: the top of the mesh is wider than its bottom "
            "(an upright body has the neck on top); is it upside down?"
        )
    if require_manifold:
        _, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
        if np.any(counts > 2):
            raise ValueError(f"non-manifold mesh: {int((counts > 2).sum())} edges shared by more than two faces")
    return mesh


# --------------------------------------------------------------------------- sections
Z_UP = np.array([0.0, 0.0, 1.0])


@dataclasses.dataclass(frozen=True)
class Loop:
    """A connected piece of a plane section: points (k, 3) in order, closed or not."""

    points: np.ndarray
    closed: bool


def plane_section(vertices: np.ndarray, faces: np.ndarray, origin, normal) -> list[Loop]:
    """Pieces of the intersection of a triangle mesh with the plane ``(x - origin) . n = 0``.

    Each crossing face contributes one segment between two crossing edges; the
    segments are chained through the shared mesh edges, so the topology is exact
    (no merging of nearby points).  Vertices exactly on the plane are nudged to
    its positive side.  A piece is closed when its chain returns to its start,
    open when it ends on the mesh boundary.
    """
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    d = (vertices - np.asarray(origin, dtype=float)) @ n
    pos = d >= 0.0
    fs = pos[faces]
    crossing = fs.any(axis=1) & ~fs.all(axis=1)
    if not crossing.any():
        return []
    tri = faces[crossing]
    e = np.stack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], axis=1)  # (k, 3, 2)
    cut = pos[e[..., 0]] != pos[e[..., 1]]
    e = np.sort(e, axis=2)
    nv = len(vertices)
    keys = (e[..., 0] * nv + e[..., 1])[cut].reshape(-1, 2)  # two crossing edges per face
    uniq, inv = np.unique(keys, return_inverse=True)
    inv = inv.reshape(-1, 2)
    a, b = uniq // nv, uniq % nv
    t = d[a] / (d[a] - d[b])
    pts = vertices[a] + t[:, None] * (vertices[b] - vertices[a])
    # adjacency: each node has <= 2 neighbours on a manifold mesh
    m = len(uniq)
    ends = np.concatenate([inv, inv[:, ::-1]])  # directed (node, neighbour)
    order = np.argsort(ends[:, 0], kind="stable")
    ends = ends[order]
    deg = np.bincount(ends[:, 0], minlength=m)
    first = np.concatenate([[0], np.cumsum(deg)[:-1]])
    nbr = -np.ones((m, 2), dtype=np.int64)
    nbr[:, 0] = np.where(deg >= 1, ends[np.minimum(first, len(ends) - 1), 1], -1)
    nbr[:, 1] = np.where(deg >= 2, ends[np.minimum(first + 1, len(ends) - 1), 1], -1)
    seen = np.zeros(m, dtype=bool)
    loops = []
    starts = list(np.flatnonzero(deg == 1)) + list(range(m))
    for s in starts:
        if seen[s]:
            continue
        chain, prev, cur = [s], -1, s
        seen[s] = True
        closed = False
        while True:
            nxt = nbr[cur, 0] if nbr[cur, 0] != prev else nbr[cur, 1]
            if nxt < 0:
                break
            if nxt == s:
                closed = True
                break
            if seen[nxt]:
                break
            seen[nxt] = True
            chain.append(nxt)
            prev, cur = cur, nxt
        loops.append(Loop(points=pts[chain], closed=closed and len(chain) >= 3))
    return loops


def plane_basis(normal) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane with the given normal."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(helper, n)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def tape_length(points: np.ndarray, normal) -> float:
    """Tape-measure girth of a planar loop: perimeter of its 2-D convex hull (metres)."""
    u, w = plane_basis(normal)
    p2 = np.stack([points @ u, points @ w], axis=1)
    if len(p2) < 3:
        raise ValueError("section loop has fewer than 3 points")
    return float(ConvexHull(p2).area)  # 'area' of a 2-D hull is its perimeter


def _polygon_area(points: np.ndarray, normal) -> float:
    if normal is Z_UP:
        x, y = points[:, 0], points[:, 1]
    else:
        u, w = plane_basis(normal)
        x, y = points @ u, points @ w
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _contains(points: np.ndarray, normal, q) -> bool:
    from matplotlib.path import Path

    u, w = plane_basis(normal)
    return bool(Path(np.stack([points @ u, points @ w], 1)).contains_point((q @ u, q @ w)))


# --------------------------------------------------------------------------- landmarks


@dataclasses.dataclass(frozen=True)
class Landmarks:
    """Geometric landmarks of an upright upper body (metres)."""

    axilla_z: float
    neck_centre: np.ndarray  # centroid of the narrowest neck loop
    neck_loops: list  # (normal, Loop, width) of the closed neck sections
    acromion: np.ndarray  # (2, 3) left (+y), right (-y)
    side_neck_point: np.ndarray  # (2, 3)
    shoulder_slope: np.ndarray  # (2,) rad
    arm_axis_point: np.ndarray  # (2, 3) axis point at the girth level
    arm_axis: np.ndarray  # (2, 3) unit, pointing down the arm


@dataclasses.dataclass(frozen=True)
class _Plain:
    """Plain-ndarray view of a mesh (trimesh's tracked arrays are slow in tight loops)."""

    vertices: np.ndarray
    faces: np.ndarray

    @staticmethod
    def of(mesh) -> _Plain:
        return _Plain(np.array(mesh.vertices, dtype=float), np.array(mesh.faces, dtype=np.int64))


def _horizontal(mesh, z):
    return plane_section(mesh.vertices, mesh.faces, (0.0, 0.0, z), Z_UP)


def _torso_loop(loops: list[Loop]) -> Loop | None:
    """The closed loop around the mid-sagittal line (largest closed loop with centroid |y| small)."""
    best, best_area = None, 0.0
    for lp in loops:
        if not lp.closed:
            continue
        c = lp.points.mean(axis=0)
        if abs(c[1]) > 0.5 * np.ptp(lp.points[:, 1]):
            continue
        area = _polygon_area(lp.points, Z_UP)
        if area > best_area:
            best, best_area = lp, area
    return best


def _arms_apart(loops: list[Loop]) -> bool:
    """True when a closed torso loop exists and other pieces lie beyond it on both sides (y)."""
    torso = _torso_loop(loops)
    if torso is None:
        return False
    y0, y1 = torso.points[:, 1].min(), torso.points[:, 1].max()
    others = [lp for lp in loops if lp is not torso]
    left = any(lp.points[:, 1].min() > y1 for lp in others)
    right = any(lp.points[:, 1].max() < y0 for lp in others)
    return left and right


def find_axilla_z(mesh: trimesh.Trimesh, step_m: float = 0.01) -> float:
    """Armpit level: highest horizontal section whose torso loop is apart from both arms."""
    mesh = _Plain.of(mesh)
    z0, z1 = mesh.vertices[:, 2].min(), mesh.vertices[:, 2].max()
    zs = np.arange(z0 + step_m, z1 - step_m, step_m)
    apart = np.array([_arms_apart(_horizontal(mesh, z)) for z in zs])
    hits = np.flatnonzero(apart)
    if len(hits) == 0:
        raise ValueError(
            "no armpit found: no horizontal section separates the arms from the torso "
            "(arms must be held away from the body, A-pose)"
        )
    lo, hi = zs[hits[-1]], zs[hits[-1]] + step_m
    for _ in range(7):  # bisection to step/128
        mid = 0.5 * (lo + hi)
        if _arms_apart(_horizontal(mesh, mid)):
            lo = mid
        else:
            hi = mid
    return float(lo)


def _piecewise_fit(y: np.ndarray, z: np.ndarray, b1: float, b2: float):
    """SSE and coefficients of the continuous 3-segment line with hinges b1 < b2.

    ``z = c + s1 min(y - b1, 0) + s2 (clip(y, b1, b2) - b1) + s3 max(y - b2, 0)``."""
    A = np.stack([np.ones_like(y), np.minimum(y - b1, 0.0), np.clip(y, b1, b2) - b1, np.maximum(y - b2, 0.0)], axis=1)
    # normal equations (4 x 4): much cheaper than lstsq for the many hinge candidates
    coef = np.linalg.solve(A.T @ A + 1e-12 * np.eye(4), A.T @ z)
    r = A @ coef - z
    return float(r @ r), coef


def _densify(points: np.ndarray, closed: bool, step_m: float = 0.001) -> np.ndarray:
    """Points along a polyline with spacing <= step_m (linear interpolation)."""
    p = np.vstack([points, points[:1]]) if closed else points
    seg = np.diff(p, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / step_m).astype(int))
    t = np.concatenate([np.arange(k) / k for k in n])
    start = np.repeat(p[:-1], n, axis=0)
    return np.vstack([start + np.repeat(seg, n, axis=0) * t[:, None], p[-1:]])


def fit_shoulder_profile(y: np.ndarray, z: np.ndarray) -> tuple[float, float, float, float]:
    """Side neck point, acromion and shoulder slope from an upper profile ``z_top(y)``, ``y`` outward.

    Least-squares continuous three-segment line: neck flare (``y < b1``),
    shoulder line (``b1..b2``), arm (``y > b2``).  ``b1`` may sit at the start
    (no flare, e.g. a cylindrical neck).  Hinges on a grid, then refined one at a
    time by bounded scalar minimisation (scipy's ``minimize_scalar``).  Returns
    ``(b1, z(b1), b2, z(b2))``.
    """
    lo, hi = float(y.min()), float(y.max())
    span = hi - lo
    if span <= 0:
        raise ValueError("degenerate shoulder profile")

    def sse(b1, b2):
        return _piecewise_fit(y, z, b1, b2)[0]

    g1 = np.linspace(lo, lo + 0.5 * span, 16)
    best = (np.inf, lo, hi)
    for b1 in g1:
        for b2 in np.linspace(b1 + 0.1 * span, hi - 0.05 * span, 18):
            e = sse(b1, b2)
            if e < best[0]:
                best = (e, b1, b2)
    _, b1, b2 = best
    step1, step2 = 0.5 * span / 15, 0.06 * span

    def refine(f, a_, c_):
        # each hinge to 3e-6 of its search interval: ~1e-7 m on a body's profile
        res = minimize_scalar(f, bounds=(a_, c_), method="bounded", options={"xatol": 3e-6 * (c_ - a_)})
        return float(res.x)

    for _ in range(2):
        b2 = refine(lambda t, b1=b1: sse(b1, t), max(b2 - step2, b1 + 1e-4), min(b2 + step2, hi))
        b1 = refine(lambda t, b2=b2: sse(t, b2), max(b1 - step1, lo), min(b1 + step1, b2 - 1e-4))
    _, coef = _piecewise_fit(y, z, b1, b2)
    c, s2 = coef[0], coef[2]
    return float(b1), float(c), float(b2), float(c + s2 * (b2 - b1))


def _neck_loops(mesh, z_ax):
    """Closed mid-sagittal neck loops: for each forward tilt in ``NECK_TILTS_DEG``, planes
    stepped down from the top until the loop is ``NECK_WIDENING`` x wider than the
    narrowest seen (the neck flaring into the shoulders).  Returns (normal, loop, width)."""
    v = mesh.vertices
    found = []
    for theta in np.radians(NECK_TILTS_DEG):
        normal = np.array([np.sin(theta), 0.0, np.cos(theta)])
        h = v @ normal
        mine = []
        for off in np.arange(h.max() - 0.003, h.min(), -0.003):
            origin = normal * off
            loops = [lp for lp in plane_section(v, mesh.faces, origin, normal) if lp.closed]
            lp = _torso_loop(loops)
            if lp is None:
                if mine:
                    break
                continue
            if lp.points[:, 2].mean() < z_ax:
                break
            w = np.ptp(lp.points[:, 1])
            if mine and w > NECK_WIDENING * min(f[2] for f in mine):
                break
            mine.append((normal, lp, w))
        found += mine
    if not found:
        raise ValueError(
            "no neck found: need closed sections of the neck on top "
            "(is the mesh an upright upper body with its neck on top?)"
        )
    return found


def find_landmarks(mesh_or_path) -> Landmarks:
    """Axilla level, neck, acromia, side neck points, arm axes (see module docstring)."""
    mesh = _Plain.of(validate_body_mesh(mesh_or_path))
    v = mesh.vertices
    z_ax = find_axilla_z(mesh)

    found = _neck_loops(mesh, z_ax)
    _, loop_n, w_n = min(found, key=lambda f: f[2])
    neck_centre = loop_n.points.mean(axis=0)
    half_neck = 0.5 * w_n

    # coronal section through the neck centre -> upper profile per side -> 3-segment fit
    pts = np.concatenate(
        [_densify(lp.points, lp.closed) for lp in plane_section(v, mesh.faces, neck_centre, (1.0, 0.0, 0.0))]
    )
    acromion, snp, slope = np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2)
    for k, side in enumerate((1.0, -1.0)):
        yy = side * (pts[:, 1] - neck_centre[1])
        sel = (yy > half_neck) & (pts[:, 2] > z_ax)
        if sel.sum() < 10:
            raise ValueError("shoulder profile not found in the coronal section through the neck")
        ys, zs = yy[sel], pts[sel, 2]
        bins = np.arange(ys.min(), ys.max() + PROFILE_BIN_M, PROFILE_BIN_M)
        idx = np.digitize(ys, bins)
        groups = [np.flatnonzero(idx == i) for i in np.unique(idx)]
        top = [g[np.argmax(zs[g])] for g in groups]
        prof_y, prof_z = ys[top], zs[top]
        if len(prof_y) < 8:
            raise ValueError("shoulder profile too short to locate the acromion")
        b1, z1, b2, z2 = fit_shoulder_profile(prof_y, prof_z)
        snp[k] = (neck_centre[0], neck_centre[1] + side * b1, z1)
        acromion[k] = (neck_centre[0], neck_centre[1] + side * b2, z2)
        slope[k] = np.arctan2(z1 - z2, b2 - b1)

    # arms: closed horizontal loops below the axilla, off the mid-sagittal line
    arm_pts = {1.0: [], -1.0: []}
    for z in np.arange(z_ax - 0.004, v[:, 2].min(), -0.004):
        loops = [lp for lp in _horizontal(mesh, z) if lp.closed]
        torso = _torso_loop(loops)
        got = False
        for lp in loops:
            if lp is torso:
                continue
            c = lp.points.mean(axis=0)
            side = 1.0 if c[1] > 0 else -1.0
            arm_pts[side].append(c)
            got = True
        if not got and len(arm_pts[1.0]) > 2:
            break
    arm_point, arm_axis = np.zeros((2, 3)), np.zeros((2, 3))
    for k, side in enumerate((1.0, -1.0)):
        c = np.asarray(arm_pts[side])
        if len(c) < 3:
            raise ValueError("upper arm not found below the armpit (needs closed arm sections)")
        mean = c.mean(axis=0)
        a = np.linalg.svd(c - mean, full_matrices=False)[2][0]
        a = a if a[2] < 0 else -a
        z_g = z_ax - ARM_GIRTH_BELOW_AXILLA_M
        arm_point[k] = mean + a * (z_g - mean[2]) / a[2]
        arm_axis[k] = a
    return Landmarks(
        axilla_z=z_ax,
        neck_centre=neck_centre,
        neck_loops=found,
        acromion=acromion,
        side_neck_point=snp,
        shoulder_slope=slope,
        arm_axis_point=arm_point,
        arm_axis=arm_axis,
    )


# --------------------------------------------------------------------------- measurements
def _girth_at(mesh, origin, normal, inside_point) -> float | None:
    for lp in plane_section(mesh.vertices, mesh.faces, origin, normal):
        if lp.closed and _contains(lp.points, normal, np.asarray(inside_point)):
            return tape_length(lp.points, normal)
    return None


def neck_girths(neck_loops: list, notes: list | None = None) -> list[float]:
    """Tape lengths of the neck sections, failed slices left out (see the module docstring).

    ``neck_loops``: ``(normal, loop, width)`` as in :attr:`Landmarks.neck_loops`; the
    sections of one tilt (one normal) are compared with their median."""
    by_tilt: dict = {}
    for n, lp, _ in neck_loops:
        by_tilt.setdefault(tuple(np.round(n, 9)), []).append(tape_length(lp.points, n))
    out = []
    for n, girths in by_tilt.items():
        g = np.asarray(girths)
        ok = g >= NECK_SLICE_MIN_RATIO * np.median(g)
        if notes is not None and not ok.all():
            tilt = np.degrees(np.arctan2(n[0], n[2]))
            notes.append(
                f"neck: {int((~ok).sum())} failed section(s) at {tilt:.0f} deg tilt left out (girth "
                f"{', '.join(f'{x * 1e3:.0f}' for x in g[~ok])} mm against a median {np.median(g) * 1e3:.0f} mm)"
            )
        out += list(g[ok])
    return out


def check_plausible(measurements: dict) -> list[str]:
    """The measurements outside ``PLAUSIBLE_RANGES``, described (empty when all are plausible)."""
    bad = []
    for k, v in measurements.items():
        lo, hi = PLAUSIBLE_RANGES.get(k, (-np.inf, np.inf))
        if not lo <= v <= hi:
            unit, s = ("deg", 180.0 / np.pi) if k == "shoulder_slope" else ("mm", 1e3)
            bad.append(
                f"{k} {v * s:.0f} {unit} is no adult's (plausible {lo * s:.0f}-{hi * s:.0f} {unit}): "
                "a failed section, not a body"
            )
    return bad


def measure_all(mesh_or_path, landmarks: Landmarks | None = None, *, notes: list | None = None) -> dict[str, float]:
    """All six measurements (metres; shoulder_slope in radians) of an upright upper body.

    Raises :class:`MeasurementError` when a measurement fails (no usable section, or a
    value no adult has: ``PLAUSIBLE_RANGES``); ``notes``, a list, receives what was
    left out on the way (failed neck sections)."""
    mesh = validate_body_mesh(mesh_or_path)
    lm = landmarks or find_landmarks(mesh)
    mesh = _Plain.of(mesh)
    out = {
        "shoulder_width": float(np.linalg.norm(lm.acromion[0, :2] - lm.acromion[1, :2])),
        "shoulder_slope": float(lm.shoulder_slope.mean()),
    }
    z_min = mesh.vertices[:, 2].min() + 0.004
    depths, girths = [], []
    for z in np.linspace(lm.axilla_z - 0.002, max(lm.axilla_z - CHEST_BAND_M, z_min), 31):
        lp = _torso_loop(_horizontal(mesh, z))
        if lp is None:
            continue
        girths.append(tape_length(lp.points, Z_UP))
        if z >= lm.axilla_z - THICKNESS_BAND_M:
            depths.append(np.ptp(lp.points[:, 0]))
    if not girths or not depths:
        raise ValueError("no closed torso section below the armpit: is the torso open or cut at the armpit?")
    out["shoulder_thickness"] = float(max(depths))
    out["chest_circumference"] = float(max(girths))

    # neck: the tape sits where the neck is narrowest, perpendicular to it: the smallest
    # closed girth over the tilted neck sections
    girths = neck_girths(lm.neck_loops, notes)
    if not girths:
        raise MeasurementError("neck_circumference: every neck section failed")
    out["neck_circumference"] = float(min(girths))

    arms = []
    for k in range(2):
        g = _girth_at(mesh, lm.arm_axis_point[k], lm.arm_axis[k], lm.arm_axis_point[k])
        if g is None:
            raise ValueError("upper-arm section below the armpit is not closed (hole, or arm too short)")
        arms.append(g)
    out["arm_circumference"] = float(np.mean(arms))
    bad = check_plausible(out)
    if bad:
        raise MeasurementError("; ".join(bad))
    return {k: out[k] for k in MEASUREMENT_NAMES}


def shoulder_width(mesh_or_path) -> float:
    """Biacromial breadth (m): straight distance between the acromia (see module docstring)."""
    return measure_all(mesh_or_path)["shoulder_width"]


def shoulder_slope(mesh_or_path) -> float:
    """Shoulder slope (rad): side neck point to acromion line vs horizontal, mean of both sides."""
    return measure_all(mesh_or_path)["shoulder_slope"]


def shoulder_thickness(mesh_or_path) -> float:
    """Chest depth under the armpits (m): largest x-extent of the torso section near the axilla."""
    return measure_all(mesh_or_path)["shoulder_thickness"]


def neck_circumference(mesh_or_path) -> float:
    """Neck girth (m): smallest tape length perpendicular to the neck axis."""
    return measure_all(mesh_or_path)["neck_circumference"]


def arm_circumference(mesh_or_path) -> float:
    """Upper-arm girth (m) just below the armpit, perpendicular to the arm axis, mean of both arms."""
    return measure_all(mesh_or_path)["arm_circumference"]


def chest_circumference(mesh_or_path) -> float:
    """Chest girth (m): largest horizontal tape length of the torso under the armpits."""
    return measure_all(mesh_or_path)["chest_circumference"]
