"""Actuator housings under the rest skin: box model, buildability checks, placement (paper IV).

Housing model (metres, frame mannequin_base).  An actuator has the push direction
``t`` (t_bar, eq. 10, fixed here), its rod end ``r`` (where the rod meets the
inner patch surface at rest) and the rest stroke ``s0``.  With the roll ``phi``
about ``t`` the housing frame is ``[t, w, h]`` (columns, right-handed,
``t x w = h``): ``h`` is the height axis, at ``phi = 0`` the patch normal's
component orthogonal to ``t``.  The solid of an actuator is two oriented boxes
(centre ``c``, axes ``A`` as columns, half extents ``e``):

* housing: ``ACTUATOR_SIZE_M`` = 40 x 20 x 10 mm along ``(t, w, h)``, from the
  mount point ``r - (L + s0) t`` to the retracted rod end ``r - s0 t``;
* rod swept over the full stroke: ``ROD_DIAMETER_M`` square, from ``r - s0 t``
  to the fully extended end ``r + (STROKE_MAX_M - s0) t``.

Checks.
* skin: the signed depth of a point under the rest skin (the design's average
  surface, outward normals) is ``(c_p - x) . n_f`` with ``c_p`` the closest
  surface point and ``n_f`` its face normal; it is positive inside and, near an
  edge, never more than the true distance (conservative).  A point whose closest
  surface point is on the open rim (neck top, waist, arm ends) lies beyond the
  skin's end and counts as outside.  The housing's skin clearance is its minimum
  depth over surface samples minus ``t_skin`` (skin + patch thickness): the gap
  to the inner patch surface; it must be at least ``SKIN_CLEARANCE_M``.  (The
  rod's rest segment lies along ``t`` behind the rod end, inside when the
  housing is; beyond the rest stroke it pushes the skin out, so it is not checked
  against the rest skin.)
* collisions: separating-axis test of two oriented boxes (15 axes: 3 + 3 face
  normals, 9 edge-edge cross products).  ``obb_gap`` is the largest separation
  ``|T . L| - r_a(L) - r_b(L)`` over the axes: positive = disjoint, and for
  overlapping boxes minus the penetration depth (the minimum translation
  distance of two convex polytopes is along one of these axes).  The reported
  clearance of separated boxes is their exact distance (``box_distance``, a
  bounded linear least-squares problem).  Actuators on different supports
  (platforms slide along their stepper axes, the neck support is fixed) are
  checked at relative platform offsets sampled over the travel.

Placement rule (``place_actuators``).  Candidates per actuator: rod ends on its
patch (centroids of the patch's faces after one midpoint subdivision, moved
inward by ``t_skin`` along the interpolated vertex normal), at least
``ATTACH_MARGIN_M`` from the patch's border (half the 6 mm gap + a 5 mm rod
pad), times ``ROLL_STEPS`` rolls in [0, 180) deg (the box is symmetric under a
half turn; 30 deg steps).  Cost: distance from the patch centroid p_bar plus
``ROLL_COST_M_PER_RAD`` times the roll's distance from ``phi = 0`` (ties go to
the reference roll).  Each actuator takes its cheapest candidate with skin
clearance >= ``SKIN_CLEARANCE_M`` (housing sampled every ``SEARCH_STEP_M`` to
filter, every ``CHECK_STEP_M`` to decide: the lattices nest, so the coarse
clearance is an upper bound of the dense one); actuators whose housings then come closer
than ``HOUSING_GAP_M`` form groups (connected components), and each group is
re-placed by an exact branch and bound over its members' cheapest feasible
candidates (minimum total cost, every pair and every other actuator at least
``HOUSING_GAP_M`` apart), with a growing candidate budget.  This staggers the
three arm actuators along the arm, for instance.  An actuator for which no
candidate works is kept at its cheapest candidate (skin-clear if it has one) and
reported ``buildable: false`` with the reason (for the skin: the best clearance
anywhere on its patch and where the housing pokes out); it is left out of the
constraints of the others.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mannequin.geometry.robot import PATCH_NAMES
from mannequin.geometry.skin import boundary_edges

ACTUATOR_SIZE_M = (0.040, 0.020, 0.010)  # length (along t), width, height (paper IV)
STROKE_MAX_M = 0.020
ROD_DIAMETER_M = 4e-3  # assumption: the paper gives only the housing's size
SKIN_CLEARANCE_M = 2e-3  # housing to the inner patch surface
HOUSING_GAP_M = 1e-3  # housing/rod to any other housing/rod
ATTACH_MARGIN_M = 8e-3  # rod end to its patch's border: half gap 3 mm + rod pad 5 mm
ROLL_STEPS = 6  # rolls k * 30 deg, k = 0..5
ROLL_COST_M_PER_RAD = 1e-3
SEARCH_STEP_M = 10e-3  # housing surface samples while searching ...
CHECK_STEP_M = 2e-3  # ... and in the final check
TRAVEL_SAMPLES = 3  # platform offsets 0, T/2, T per platform
CANDIDATE_BUDGETS = (16, 64, 256, 1024)


# --------------------------------------------------------------------------- boxes
def housing_frame(direction, normal, roll_rad) -> np.ndarray:
    """(..., 3, 3) housing axes ``[t, w, h]`` as columns (module docstring).

    ``h0`` = the normal's part orthogonal to ``t`` (any perpendicular when ``n || t``),
    ``h = cos(phi) h0 + sin(phi) (t x h0)``, ``w = h x t``."""
    t = np.asarray(direction, float)
    t = t / np.linalg.norm(t, axis=-1, keepdims=True)
    n = np.broadcast_to(np.asarray(normal, float), t.shape)
    h0 = n - np.sum(n * t, axis=-1, keepdims=True) * t
    # fallback for a normal along the axis: the axis of t's smallest component, made orthogonal
    small = np.linalg.norm(h0, axis=-1) < 1e-6
    if np.any(small):
        e = np.eye(3)[np.argmin(np.abs(t), axis=-1)]
        alt = e - np.sum(e * t, axis=-1, keepdims=True) * t
        h0 = np.where(small[..., None], alt, h0)
    h0 = h0 / np.linalg.norm(h0, axis=-1, keepdims=True)
    phi = np.asarray(roll_rad, float)[..., None]
    h = np.cos(phi) * h0 + np.sin(phi) * np.cross(t, h0)
    w = np.cross(h, t)
    return np.stack([t, w, h], axis=-1)


def actuator_boxes(
    rod_end, frame, rest_stroke_m, size_m=ACTUATOR_SIZE_M, stroke_max_m=STROKE_MAX_M, rod_diameter_m=ROD_DIAMETER_M
):
    """Housing and swept rod of actuators: ``(centre (..., 2, 3), axes (..., 2, 3, 3), half (..., 2, 3))``
    with index 0 the housing, 1 the rod (module docstring)."""
    r = np.asarray(rod_end, float)
    A = np.asarray(frame, float)
    t = A[..., :, 0]
    s0 = np.asarray(rest_stroke_m, float)[..., None]
    L, W, H = size_m
    c_house = r - (s0 + 0.5 * L) * t
    c_rod = r + (0.5 * stroke_max_m - s0) * t
    centre = np.stack([c_house, c_rod], axis=-2)
    axes = np.stack([A, A], axis=-3)
    half = np.broadcast_to(
        np.array([[L, W, H], [stroke_max_m, rod_diameter_m, rod_diameter_m]]) / 2, centre.shape
    ).copy()
    return centre, axes, half


def mount_point(rod_end, direction, rest_stroke_m, length_m=ACTUATOR_SIZE_M[0]) -> np.ndarray:
    """The housing's base ``r - (L + s0) t``."""
    return np.asarray(rod_end) - (length_m + np.asarray(rest_stroke_m)[..., None]) * np.asarray(direction)


def box_surface_points(centre, axes, half, step_m) -> np.ndarray:
    """Points on the surface of boxes (corners, edges and faces on a lattice of spacing <= ``step_m``):
    ``(..., q, 3)`` for ``centre (..., 3)``, ``axes (..., 3, 3)``, ``half (3,)`` (same for all boxes)."""
    half = np.asarray(half, float)
    g = [np.linspace(-h, h, max(1, int(np.ceil(2 * h / step_m - 1e-9))) + 1) for h in half]
    u = np.stack(np.meshgrid(*g, indexing="ij"), axis=-1).reshape(-1, 3)
    u = u[np.any(np.isclose(np.abs(u), half), axis=1)]
    return np.asarray(centre)[..., None, :] + np.einsum("...ij,qj->...qi", np.asarray(axes), u)


def obb_gap(ca, Aa, ha, cb, Ab, hb) -> np.ndarray:
    """Separating-axis test of oriented boxes (broadcast over leading axes): the largest
    ``|T . L| - sum_k ha_k |a_k . L| - sum_k hb_k |b_k . L|`` over the 15 unit axes ``L``
    (face normals ``a_k``, ``b_k`` and the 9 ``a_i x b_j``; parallel pairs skipped).
    > 0: disjoint (a lower bound of their distance); <= 0: touching or overlapping by
    minus this depth."""
    L, reach = _separating_axes(Aa, ha, Ab, hb)
    T = np.asarray(cb, float) - np.asarray(ca, float)
    return (np.abs(np.einsum("...li,...i->...l", L, T)) - reach).max(axis=-1)


def _separating_axes(Aa, ha, Ab, hb):
    """The 15 unit axes L (..., 15, 3) of the separating-axis test of boxes with axes Aa, Ab
    (columns) and half sizes ha, hb, and the boxes' summed reach along each (..., 15) [m]
    (+inf on the cross axes of parallel pairs, which then never separate)."""
    Aa, Ab = np.asarray(Aa, float), np.asarray(Ab, float)
    a = np.swapaxes(Aa, -1, -2)  # rows = axes
    b = np.swapaxes(Ab, -1, -2)
    a, b = np.broadcast_arrays(a, b)
    cr = np.cross(a[..., :, None, :], b[..., None, :, :]).reshape(a.shape[:-2] + (9, 3))
    L = np.concatenate([a, b, cr], axis=-2)  # (..., 15, 3)
    nl = np.linalg.norm(L, axis=-1)
    valid = nl > 1e-9
    L = L / np.where(valid, nl, 1.0)[..., None]
    ra = np.einsum("...lk,...k->...l", np.abs(L @ Aa), np.asarray(ha, float))
    rb = np.einsum("...lk,...k->...l", np.abs(L @ Ab), np.asarray(hb, float))
    return L, np.where(valid, ra + rb, np.inf)


def box_distance(ca, Aa, ha, cb, Ab, hb) -> float:
    """Exact distance of two oriented boxes (0 when they meet):
    ``min |ca + Aa u - cb - Ab v|`` over ``|u| <= ha``, ``|v| <= hb`` (bounded least squares)."""
    from scipy.optimize import lsq_linear

    M = np.hstack([np.asarray(Aa, float), -np.asarray(Ab, float)])
    hi = np.concatenate([ha, hb]).astype(float)
    res = lsq_linear(M, np.asarray(cb, float) - np.asarray(ca, float), bounds=(-hi, hi), method="bvls")
    return float(np.sqrt(max(2.0 * res.cost, 0.0)))


def box_clearance(ca, Aa, ha, cb, Ab, hb) -> float:
    """Distance of two oriented boxes, or minus their penetration depth when they overlap."""
    g = float(obb_gap(ca, Aa, ha, cb, Ab, hb))
    return box_distance(ca, Aa, ha, cb, Ab, hb) if g > 0 else g


# --------------------------------------------------------------------------- skin
def segment_distance(points, a, b) -> np.ndarray:
    """(n, s) distances from points (n, 3) to segments ``a b`` (s, 3)."""
    p = np.asarray(points, float)[:, None, :]
    ab = b - a
    s = np.clip(np.einsum("nsi,si->ns", p - a, ab) / np.maximum(np.einsum("si,si->s", ab, ab), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[..., None] * ab), axis=-1)


def skin_depth(points, vertices, faces, return_rim=False):
    """Signed depth (m) of points under a surface with outward normals: ``(c_p - x) . n_f``;
    ``-|x - c_p|`` when the closest point is on the open rim (module docstring).  With
    ``return_rim`` also the mask of those points."""
    from mannequin.geometry.skin import closest_on_surface

    v, f = np.asarray(vertices, float), np.asarray(faces)
    x = np.asarray(points, float).reshape(-1, 3)
    cp, dist, fid = closest_on_surface(v, f, x)
    fn = np.cross(v[f[fid, 1]] - v[f[fid, 0]], v[f[fid, 2]] - v[f[fid, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    depth = np.einsum("ij,ij->i", cp - x, fn)
    rim = boundary_edges(f)
    on_rim = np.zeros(len(x), bool)
    if len(rim):
        # only a face with a rim vertex can have its closest point on the rim
        at_rim = np.zeros(len(v), bool)
        at_rim[rim.ravel()] = True
        q = np.flatnonzero(at_rim[f[fid]].any(axis=1))
        on_rim[q] = segment_distance(x[q], v[rim[:, 0]], v[rim[:, 1]]).min(axis=1) <= dist[q] + 1e-9
        depth[on_rim] = -dist[on_rim]
    shape = np.shape(points)[:-1]
    return (depth.reshape(shape), on_rim.reshape(shape)) if return_rim else depth.reshape(shape)


def housing_skin_clearance(rod_end, frame, rest_stroke_m, vertices, faces, t_skin_m, step_m=CHECK_STEP_M):
    """(...,) gap (m) between each housing and the inner patch surface (depth ``t_skin_m``); < 0: it
    pokes through."""
    c, A, _ = actuator_boxes(rod_end, frame, rest_stroke_m)
    pts = box_surface_points(c[..., 0, :], A[..., 0, :, :], np.asarray(ACTUATOR_SIZE_M) / 2, step_m)
    return skin_depth(pts, vertices, faces).min(axis=-1) - t_skin_m


# --------------------------------------------------------------------------- pairs
def _offsets(platform_a, platform_b, platform_axes, travel_m):
    """Relative translations of b's support with respect to a's sampled over the travel."""
    if platform_a == platform_b:
        return np.zeros((1, 3))
    s = np.linspace(0.0, travel_m, TRAVEL_SAMPLES)
    da = [np.zeros(3)] if platform_a not in platform_axes else [q * platform_axes[platform_a] for q in s]
    db = [np.zeros(3)] if platform_b not in platform_axes else [q * platform_axes[platform_b] for q in s]
    return np.array([y - x for x in da for y in db])


def compatible(boxes_a, boxes_b, offsets, gap_m=HOUSING_GAP_M, chunk=64) -> np.ndarray:
    """(Ka, Kb) True where actuator solids (housing + rod, ``actuator_boxes`` of Ka and Kb candidates)
    stay ``gap_m`` apart at every relative offset (boxes inflated by ``gap_m / 2`` each)."""
    ca, Aa, ha = boxes_a
    cb, Ab, hb = boxes_b
    offsets = np.asarray(offsets, float)
    ok = np.ones((len(ca), len(cb)), bool)
    for s in range(0, len(ca), chunk):  # rows in chunks: (chunk, Kb, 15, 3) arrays
        r = slice(s, s + chunk)
        for i in range(2):
            for j in range(2):
                # the axes do not depend on the offset: one set for all offsets (obb_gap's test)
                L, reach = _separating_axes(
                    Aa[r, None, i], ha[r, None, i] + 0.5 * gap_m, Ab[None, :, j], hb[None, :, j] + 0.5 * gap_m
                )
                T = (cb[None, :, j] - ca[r, None, i])[None] + offsets[:, None, None, :]  # (D, chunk, Kb, 3)
                gap = (np.abs(np.einsum("...li,d...i->d...l", L, T)) - reach).max(axis=-1)
                ok[r] &= (gap > 0).all(axis=0)
    return ok


def solid_clearance(boxes_a, boxes_b, offsets) -> float:
    """Smallest ``box_clearance`` between two actuators' solids (one candidate each) over the offsets."""
    ca, Aa, ha = boxes_a
    cb, Ab, hb = boxes_b
    return min(
        box_clearance(ca[i], Aa[i], ha[i], cb[j] + d, Ab[j], hb[j]) for d in offsets for i in range(2) for j in range(2)
    )


# --------------------------------------------------------------------------- placement
@dataclasses.dataclass
class Placement:
    """Where the actuators go (metres, radians), with their clearances."""

    rod_end: np.ndarray  # (27, 3)
    roll_rad: np.ndarray  # (27,)
    frame: np.ndarray  # (27, 3, 3) columns t, w, h
    mount_point: np.ndarray  # (27, 3)
    skin_clearance_m: np.ndarray  # (27,) housing to the inner patch surface
    housing_clearance_m: np.ndarray  # (27,) to the nearest other actuator's housing/rod (< 0: overlap)
    nearest: list  # (27,) index of that actuator
    offset_m: np.ndarray  # (27,) rod end's distance from the patch centroid
    buildable: np.ndarray  # (27,) bool
    reason: list  # (27,) '' when buildable
    candidates: list = dataclasses.field(default=None, repr=False)  # (27,) Candidates of the search


@dataclasses.dataclass
class Candidates:
    """Rod-end and roll candidates of one actuator with their (lazily computed) skin clearances."""

    rod_end: np.ndarray  # (K, 3)
    roll: np.ndarray  # (K,)
    cost: np.ndarray  # (K,) ascending
    skin: np.ndarray  # (K,) coarse skin clearance (SEARCH_STEP_M samples), NaN until evaluated
    dense: np.ndarray = None  # (K,) dense skin clearance (CHECK_STEP_M samples), NaN until evaluated

    def __post_init__(self):
        if self.dense is None:
            self.dense = np.full(len(self.cost), np.nan)


def patch_candidates(
    p, vertices, faces, face_patch, centroid, t_skin_m, margin_m=ATTACH_MARGIN_M, roll_steps=ROLL_STEPS
) -> Candidates:
    """Rod-end candidates on patch ``p`` (module docstring), sorted by cost."""
    import trimesh

    from mannequin.geometry.skin import subdivide_midpoint, vertex_normals

    v, f = np.asarray(vertices, float), np.asarray(faces)
    fp = np.flatnonzero(face_patch == p)
    sv, sf = subdivide_midpoint(v, f[fp], 1)
    sn, _ = trimesh.remesh.subdivide(vertex_normals(v, f), f[fp])  # same topology: midpoint normals
    pts = sv[sf].mean(axis=1)
    nrm = np.asarray(sn)[sf].mean(axis=1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    # the patch's own rim: its borders with other patches and the skin's open end
    seg = boundary_edges(f[fp])
    d = segment_distance(pts, v[seg[:, 0]], v[seg[:, 1]]).min(axis=1)
    keep = d >= margin_m
    if not np.any(keep):  # a patch too narrow for the margin: its most interior points
        keep = d >= d.max() - 1e-9
    pts, nrm = pts[keep], nrm[keep]
    rod = pts - t_skin_m * nrm
    roll = np.arange(roll_steps) * np.pi / roll_steps
    dist = np.linalg.norm(pts - centroid, axis=1)
    cost = dist[:, None] + ROLL_COST_M_PER_RAD * np.minimum(roll, np.pi - roll)[None, :]
    order = np.argsort(cost.ravel(), kind="stable")
    ip, ir = np.unravel_index(order, cost.shape)
    return Candidates(rod_end=rod[ip], roll=roll[ir], cost=cost.ravel()[order], skin=np.full(len(order), np.nan))


def _eval_skin(cand, idx, direction, normal, rest, vertices, faces, t_skin_m, dense=False, chunk=256):
    """Skin clearance of candidates ``idx`` (an index array, or ``k`` for the first ``k``), coarse
    or dense, cached in ``cand.skin`` / ``cand.dense``."""
    cache, step = (cand.dense, CHECK_STEP_M) if dense else (cand.skin, SEARCH_STEP_M)
    idx = np.arange(idx) if np.isscalar(idx) else np.asarray(idx, int)
    todo = idx[np.isnan(cache[idx])]
    for s in range(0, len(todo), chunk // (8 if dense else 1)):
        k = todo[s : s + chunk // (8 if dense else 1)]
        A = housing_frame(np.broadcast_to(direction, (len(k), 3)), normal, cand.roll[k])
        cache[k] = housing_skin_clearance(cand.rod_end[k], A, np.full(len(k), rest), vertices, faces, t_skin_m, step)


def _feasible(cand, n_want, direction, normal, rest, vertices, faces, t_skin_m, clearance_m, verify=True):
    """Indices of the ``n_want`` cheapest candidates whose housing clears the skin by ``clearance_m``.

    The coarse samples are a subset of the dense ones (the lattices nest), so the coarse
    clearance is never below the dense one: it filters, and the dense check decides, lazily in
    cost order (the dense-checked candidates are always a prefix of the coarse-passing ones).
    ``verify=False``: the coarse-passing candidates not known to fail the dense check."""
    k_hi = 0
    while True:
        k_hi = min(len(cand.cost), max(2 * k_hi, 4 * n_want))
        _eval_skin(cand, k_hi, direction, normal, rest, vertices, faces, t_skin_m)
        ok = np.flatnonzero(cand.skin[:k_hi] >= clearance_m)
        if not verify:
            ok = ok[~(cand.dense[ok] < clearance_m)]
            if len(ok) >= n_want or k_hi == len(cand.cost):
                return ok[:n_want]
            continue
        while True:
            passed = ok[cand.dense[ok] >= clearance_m]
            todo = ok[np.isnan(cand.dense[ok])]
            if len(passed) >= n_want or len(todo) == 0:
                break
            _eval_skin(
                cand,
                todo[: max(32, n_want - len(passed))],
                direction,
                normal,
                rest,
                vertices,
                faces,
                t_skin_m,
                dense=True,
            )
        if len(passed) >= n_want or k_hi == len(cand.cost):
            return passed[:n_want]


def rest_stroke_to_fit(
    p,
    vertices,
    faces,
    face_patch,
    centroid,
    normal,
    direction,
    rest_stroke_m,
    t_skin_m,
    step_m=1e-3,
    stroke_max_m=STROKE_MAX_M,
    n_try=128,
    cand=None,
):
    """A rest stroke > ``rest_stroke_m`` (the first on a ``step_m`` grid up to the full stroke) at
    which a candidate of patch ``p`` keeps its housing ``SKIN_CLEARANCE_M`` inside the body (coarse
    check), or ``None``.  A deeper housing clears a patch it is tilted under.  Only the ``n_try``
    cheapest candidates and the ``n_try`` best at ``rest_stroke_m`` are tried, so the stroke found
    fits but need not be the least that would.  ``cand``: the patch's candidates evaluated at
    ``rest_stroke_m`` already (``Placement.candidates``)."""
    c = cand if cand is not None else patch_candidates(p, vertices, faces, face_patch, centroid, t_skin_m)
    _eval_skin(c, len(c.cost), direction, normal, rest_stroke_m, vertices, faces, t_skin_m)
    k = np.union1d(np.arange(min(n_try, len(c.cost))), np.argsort(-c.skin)[:n_try])
    A = housing_frame(np.broadcast_to(direction, (len(k), 3)), normal, c.roll[k])
    for s0 in np.arange(rest_stroke_m + step_m, stroke_max_m + 1e-9, step_m):
        r = np.full(len(k), s0)
        coarse = housing_skin_clearance(c.rod_end[k], A, r, vertices, faces, t_skin_m, SEARCH_STEP_M)
        ok = coarse >= SKIN_CLEARANCE_M
        if np.any(ok) and np.any(
            housing_skin_clearance(c.rod_end[k][ok], A[ok], r[ok], vertices, faces, t_skin_m) >= SKIN_CLEARANCE_M
        ):
            return float(s0)
    return None


def _branch_and_bound(costs, pair_ok, unary_ok):
    """Exact minimum-total-cost choice of one candidate per member (``costs[m]`` ascending) with
    every ``unary_ok[m]`` (Km,) and ``pair_ok[(a, b)]`` (Ka, Kb) satisfied, by depth-first branch
    and bound with forward checking on candidate masks.  ``None`` when there is none."""
    n = len(costs)
    best = [np.inf, None]
    min_cost = [float(costs[m][unary_ok[m]].min()) if unary_ok[m].any() else np.inf for m in range(n)]

    def rec(m, chosen, masks, partial):
        if m == n:
            if partial < best[0]:
                best[0], best[1] = partial, list(chosen)
            return
        rest_lb = sum(min_cost[m + 1 :])
        for k in np.flatnonzero(masks[m]):
            c = partial + costs[m][k]
            if c + rest_lb >= best[0]:
                break  # costs ascending: nothing cheaper follows
            nm = list(masks)
            dead = False
            for q in range(m + 1, n):
                nm[q] = masks[q] & pair_ok[(m, q)][k]
                if not nm[q].any():
                    dead = True
                    break
            if not dead:
                rec(m + 1, chosen + [k], nm, c)

    rec(0, [], [u.copy() for u in unary_ok], 0.0)
    return best[1]


def _skin_reason(rod, frame, rest, vertices, faces, face_patch, t_skin_m, step_m=CHECK_STEP_M) -> str:
    """Where a housing pokes out: the worst surface sample's end of the box and the patch above it."""
    from mannequin.geometry.skin import closest_on_surface

    c, A, h = actuator_boxes(rod, frame, rest)
    pts = box_surface_points(c[0], A[0], h[0], step_m)
    depth, rim = skin_depth(pts, vertices, faces, return_rim=True)
    dep = depth - t_skin_m
    q = int(np.argmin(dep))
    u = A[0].T @ (pts[q] - c[0])
    end = (
        "front face (rod side)" if u[0] > h[0, 0] - 1e-9 else ("back end (mount)" if u[0] < -h[0, 0] + 1e-9 else "side")
    )
    _, _, fid = closest_on_surface(vertices, faces, pts[q][None])
    where = "beyond the skin's open end" if rim[q] else f"under {PATCH_NAMES[int(face_patch[fid[0]])]}"
    return f"its {end} comes {1e3 * dep[q]:.1f} mm from the inner patch surface {where}"


def place_actuators(
    vertices,
    faces,
    face_patch,
    centroid,
    normal,
    direction,
    rest_stroke_m,
    platform,
    t_skin_m,
    platform_axes=None,
    travel_m=0.0,
    initial_rod_end=None,
    log=print,
) -> Placement:
    """Place the actuators (module docstring).  ``platform`` names each actuator's support; the
    supports in ``platform_axes`` (name -> unit axis) slide over ``[0, travel_m]``.  With
    ``initial_rod_end`` the search is skipped: the given rod ends (roll 0) are only evaluated."""
    v, f = np.asarray(vertices, float), np.asarray(faces)
    fpatch = np.asarray(face_patch)
    n_a = len(centroid)
    platform_axes = {k: np.asarray(a, float) for k, a in (platform_axes or {}).items()}
    rest = np.asarray(rest_stroke_m, float)
    offsets = {
        (i, j): _offsets(platform[i], platform[j], platform_axes, travel_m)
        for i in range(n_a)
        for j in range(n_a)
        if i != j
    }
    if initial_rod_end is not None:
        rod = np.asarray(initial_rod_end, float)
        return _report(
            rod,
            np.zeros(n_a),
            v,
            f,
            fpatch,
            centroid,
            normal,
            direction,
            rest,
            t_skin_m,
            offsets,
            np.ones(n_a, bool),
            [""] * n_a,
        )

    cands = [patch_candidates(p, v, f, fpatch, centroid[p], t_skin_m) for p in range(n_a)]
    choice, active, reason = _search(cands, v, f, fpatch, normal, direction, rest, t_skin_m, offsets, log)
    rod = np.array([cands[i].rod_end[choice[i]] for i in range(n_a)])
    roll = np.array([cands[i].roll[choice[i]] for i in range(n_a)])
    out = _report(rod, roll, v, f, fpatch, centroid, normal, direction, rest, t_skin_m, offsets, active, reason)
    out.candidates = cands
    return out


def _search(cands, v, f, fpatch, normal, direction, rest, t_skin_m, offsets, log):
    """Skin-clear cheapest candidates, then conflict groups re-placed by branch and bound."""
    from scipy.sparse.csgraph import connected_components

    n_a = len(cands)
    reason = [""] * n_a
    active = np.ones(n_a, bool)
    choice = np.zeros(n_a, int)
    for i, c in enumerate(cands):
        ok = _feasible(c, 1, direction[i], normal[i], rest[i], v, f, t_skin_m, SKIN_CLEARANCE_M)
        if len(ok):
            choice[i] = ok[0]
            continue
        # not buildable: it stays at the cheapest candidate (the patch is pushed near its centroid),
        # the reason names the best place there is
        _eval_skin(c, len(c.cost), direction[i], normal[i], rest[i], v, f, t_skin_m)
        top = np.argsort(-c.skin)[:32]  # the best coarse places, checked densely
        _eval_skin(c, top, direction[i], normal[i], rest[i], v, f, t_skin_m, dense=True)
        best = int(top[np.argmax(c.dense[top])])
        choice[i] = 0
        active[i] = False
        A = housing_frame(direction[i], normal[i], c.roll[best])
        reason[i] = (
            f"no rod end on the patch and no roll keeps the housing {1e3 * SKIN_CLEARANCE_M:.0f} mm "
            f"inside the body (rest stroke {1e3 * rest[i]:.1f} mm, t.n = {direction[i] @ normal[i]:.2f}); "
            f"at the best place ({1e3 * c.cost[best]:.0f} mm from the patch centroid) "
            + _skin_reason(c.rod_end[best], A, rest[i], v, f, fpatch, t_skin_m)
            + "; kept at the place nearest the centroid"
        )

    def boxes(i, ks):
        A = housing_frame(np.broadcast_to(direction[i], (len(ks), 3)), normal[i], cands[i].roll[ks])
        return actuator_boxes(cands[i].rod_end[ks], A, np.full(len(ks), rest[i]))

    for _ in range(4 * n_a):  # each round settles one group
        cur = [boxes(i, [choice[i]]) for i in range(n_a)]
        conflict = np.zeros((n_a, n_a), bool)
        for i in range(n_a):
            for j in range(i + 1, n_a):
                if active[i] and active[j]:
                    conflict[i, j] = conflict[j, i] = not compatible(cur[i], cur[j], offsets[(i, j)])[0, 0]
        if not conflict.any():
            break
        _, comp = connected_components(conflict, directed=False)
        g = np.flatnonzero(comp == comp[np.flatnonzero(conflict.any(axis=1))[0]])
        others = [j for j in range(n_a) if active[j] and j not in g]
        sol = None
        for budget in CANDIDATE_BUDGETS:
            # candidates passing the coarse check (and not known to fail the dense one); the
            # solution's are then checked densely, and the group solved again if one fails
            while True:
                ks = [
                    _feasible(
                        cands[i],
                        budget,
                        direction[i],
                        normal[i],
                        rest[i],
                        v,
                        f,
                        t_skin_m,
                        SKIN_CLEARANCE_M,
                        verify=False,
                    )
                    for i in g
                ]
                bx = [boxes(i, k) for i, k in zip(g, ks)]
                unary = [np.ones(len(k), bool) for k in ks]
                for m, i in enumerate(g):
                    for j in others:
                        unary[m] &= compatible(bx[m], cur[j], offsets[(i, j)])[:, 0]
                pair = {
                    (a, b): compatible(bx[a], bx[b], offsets[(g[a], g[b])])
                    for a in range(len(g))
                    for b in range(a + 1, len(g))
                }
                sol = _branch_and_bound([cands[i].cost[k] for i, k in zip(g, ks)], pair, unary)
                if sol is None:
                    break
                for m, i in enumerate(g):
                    _eval_skin(cands[i], [ks[m][sol[m]]], direction[i], normal[i], rest[i], v, f, t_skin_m, dense=True)
                if all(cands[i].dense[ks[m][sol[m]]] >= SKIN_CLEARANCE_M for m, i in enumerate(g)):
                    break
            if sol is not None:
                for m, i in enumerate(g):
                    choice[i] = ks[m][sol[m]]
                break
        names = [PATCH_NAMES[i] for i in g]
        if sol is None:
            # give up on the member with the most conflicts: it keeps its place and is reported
            worst = g[np.argmax(conflict[np.ix_(g, g)].sum(axis=1))]
            active[worst] = False
            hit = [PATCH_NAMES[j] for j in np.flatnonzero(conflict[worst])]
            reason[worst] = (
                f"no rod end and roll among its {CANDIDATE_BUDGETS[-1]} cheapest skin-clear candidates "
                f"keeps its housing {1e3 * HOUSING_GAP_M:.0f} mm from {', '.join(hit)}"
            )
            log(f"placement: group {names} infeasible, {PATCH_NAMES[worst]} not buildable")
        else:
            log(f"placement: group {names} re-placed")
    return choice, active, reason


def _nearest_clearances(sol, offsets):
    """(n, n) clearance matrix, exact for each actuator's nearest neighbour (and all pairs whose
    bounding-sphere lower bound is below it), the lower bound elsewhere."""
    n_a = len(sol)
    c = np.array([s[0] for s in sol])  # (n, 2, 3)
    reach = np.array([np.linalg.norm(s[2], axis=1).max() for s in sol])
    lb = np.full((n_a, n_a), np.inf)
    for (i, j), d in offsets.items():
        dc = np.linalg.norm(c[j][None, :, None] + d[:, None, None] - c[i][None, None], axis=-1).min()
        lb[i, j] = dc - reach[i] - reach[j]
    M = lb.copy()
    exact = np.zeros((n_a, n_a), bool)
    for i in range(n_a):
        for j in np.argsort(lb[i]):
            if j == i or lb[i, j] > M[i][exact[i]].min(initial=np.inf):
                continue
            if not exact[i, j]:
                M[i, j] = M[j, i] = solid_clearance(sol[i], sol[j], offsets[(i, j)])
                exact[i, j] = exact[j, i] = True
    return M


def _report(rod, roll, v, f, fpatch, centroid, normal, direction, rest, t_skin_m, offsets, active, reason) -> Placement:
    """Dense skin check and exact nearest clearances of a placement; sets ``buildable``."""
    n_a = len(rod)
    A = housing_frame(direction, normal, roll)
    skin = housing_skin_clearance(rod, A, rest, v, f, t_skin_m, CHECK_STEP_M)
    c, Ax, h = actuator_boxes(rod, A, rest)
    M = _nearest_clearances([(c[i], Ax[i], h[i]) for i in range(n_a)], offsets)
    buildable = np.asarray(active, bool).copy()
    reason = list(reason)
    for i in range(n_a):
        if not buildable[i]:
            continue
        msg = []
        if skin[i] < SKIN_CLEARANCE_M - 1e-9:
            msg.append(_skin_reason(rod[i], A[i], rest[i], v, f, fpatch, t_skin_m))
        bad = [j for j in range(n_a) if active[j] and j != i and M[i, j] < HOUSING_GAP_M - 1e-9]
        if bad:
            msg.append(
                f"its housing is within {1e3 * HOUSING_GAP_M:.0f} mm of "
                + ", ".join(f"{PATCH_NAMES[j]} ({1e3 * M[i, j]:.1f} mm)" for j in bad)
            )
        if msg:
            buildable[i] = False
            reason[i] = "; ".join(msg)
    return Placement(
        rod_end=rod,
        roll_rad=roll,
        frame=A,
        mount_point=mount_point(rod, direction, rest),
        skin_clearance_m=skin,
        housing_clearance_m=M.min(axis=1),
        nearest=[int(np.argmin(M[i])) for i in range(n_a)],
        offset_m=np.linalg.norm(rod - centroid, axis=1),
        buildable=buildable,
        reason=reason,
    )
