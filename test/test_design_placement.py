"""Actuator housings (design.placement): separating-axis test and exact box distance on boxes
with known answers, signed depth under closed and open surfaces of known radius, the placement
on a synthetic three-patch "arm", and the committed description's housings."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mannequin.design import placement as PL
from mannequin.geometry.skin import boundary_edges

I3 = np.eye(3)
CUBE = np.array([1.0, 1.0, 1.0])  # half extents of a 2 m cube


def _gap_and_distance(ca, Aa, ha, cb, Ab, hb):
    return float(PL.obb_gap(ca, Aa, ha, cb, Ab, hb)), PL.box_distance(ca, Aa, ha, cb, Ab, hb)


@pytest.mark.parametrize("dx, gap", [(2.0, 0.0), (2.25, 0.25), (1.7, -0.3)])
def test_sat_face_axis_touching_separated_overlapping(dx, gap):
    # two axis-aligned 2 m cubes along x: the face axis x decides; penetration depth 2 - dx
    g, d = _gap_and_distance(np.zeros(3), I3, CUBE, np.array([dx, 0.3, -0.2]), I3, CUBE)
    assert g == pytest.approx(gap, abs=1e-12)
    assert d == pytest.approx(max(gap, 0.0), abs=1e-9)
    assert PL.box_clearance(np.zeros(3), I3, CUBE, np.array([dx, 0.3, -0.2]), I3, CUBE) == pytest.approx(gap, abs=1e-9)


def test_sat_corner_to_corner_is_a_lower_bound_of_the_distance():
    # diagonal offset: best single axis gives 0.1, the true distance between the corners is 0.1 * sqrt(2)
    g, d = _gap_and_distance(np.zeros(3), I3, CUBE, np.array([2.1, 2.1, 0.0]), I3, CUBE)
    assert g == pytest.approx(0.1, abs=1e-12)
    assert d == pytest.approx(0.1 * np.sqrt(2), abs=1e-9)


@pytest.mark.parametrize("delta", [0.1, -0.1])
def test_sat_edge_edge_axis(delta):
    # A rolled 45 deg about x shows an edge along x at height sqrt(2); B rolled 45 deg about y,
    # above it, shows an edge along y at height zB - sqrt(2).  Only the cross product x × y = z
    # separates them (every face axis overlaps): gap = zB - 2 sqrt(2) = delta
    Aa = Rotation.from_euler("x", 45, degrees=True).as_matrix()
    Ab = Rotation.from_euler("y", 45, degrees=True).as_matrix()
    cb = np.array([0.0, 0.0, 2 * np.sqrt(2) + delta])
    g, d = _gap_and_distance(np.zeros(3), Aa, CUBE, cb, Ab, CUBE)
    assert g == pytest.approx(delta, abs=1e-12)
    assert d == pytest.approx(max(delta, 0.0), abs=1e-9)
    # the face axes alone would call the separated pair overlapping
    for axes in (Aa, Ab):
        for L in axes.T:
            ra = np.abs(L @ Aa) @ CUBE
            rb = np.abs(L @ Ab) @ CUBE
            assert abs(cb @ L) - ra - rb < 0


def test_sat_agrees_with_exact_distance_on_random_boxes():
    rng = np.random.default_rng(7)
    n = 300
    ca, cb = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    Aa, Ab = Rotation.random(n, random_state=1).as_matrix(), Rotation.random(n, random_state=2).as_matrix()
    ha, hb = rng.uniform(0.1, 1.0, (n, 3)), rng.uniform(0.1, 1.0, (n, 3))
    g = PL.obb_gap(ca, Aa, ha, cb, Ab, hb)  # batched
    d = np.array([PL.box_distance(ca[k], Aa[k], ha[k], cb[k], Ab[k], hb[k]) for k in range(n)])
    sep = g > 1e-9
    assert 30 < sep.sum() < n - 30  # both cases occur
    # SAT is exact about disjointness (a convex pair is disjoint iff some axis separates it)
    np.testing.assert_array_equal(sep, d > 1e-9)
    assert np.all(g[sep] <= d[sep] + 1e-9)  # a gap along an axis never exceeds the distance
    # symmetric in the two boxes
    np.testing.assert_allclose(PL.obb_gap(cb, Ab, hb, ca, Aa, ha), g, atol=1e-12)


def test_compatible_is_the_pairwise_separating_axis_test_at_every_offset():
    # compatible() tests every candidate pair at every relative offset with one set of axes
    # per box pair; the answer must be obb_gap's, box by box and offset by offset
    rng = np.random.default_rng(11)
    ka, kb, d = 7, 5, 4

    def boxes(k, seed):
        c = rng.normal(scale=0.04, size=(k, 2, 3))
        A = Rotation.random(2 * k, random_state=seed).as_matrix().reshape(k, 2, 3, 3)
        return c, A, rng.uniform(0.005, 0.03, (k, 2, 3))

    a, b = boxes(ka, 3), boxes(kb, 4)
    offsets = rng.normal(scale=0.02, size=(d, 3))
    gap_m = 0.002
    got = PL.compatible(a, b, offsets, gap_m=gap_m, chunk=3)
    want = np.ones((ka, kb), bool)
    for p in range(ka):
        for q in range(kb):
            for off in offsets:
                for i in range(2):
                    for j in range(2):
                        g = PL.obb_gap(
                            a[0][p, i],
                            a[1][p, i],
                            a[2][p, i] + gap_m / 2,
                            b[0][q, j] + off,
                            b[1][q, j],
                            b[2][q, j] + gap_m / 2,
                        )
                        want[p, q] &= bool(g > 0)
    assert 0 < want.sum() < want.size  # both answers occur
    np.testing.assert_array_equal(got, want)


def test_coarse_housing_samples_are_a_subset_of_the_dense_ones():
    # so the coarse skin clearance (search filter) is never below the dense one (decision)
    half = np.array(PL.ACTUATOR_SIZE_M) / 2
    A = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    c = np.array([0.01, 0.02, -0.03])
    coarse = PL.box_surface_points(c, A, half, PL.SEARCH_STEP_M)
    dense = PL.box_surface_points(c, A, half, PL.CHECK_STEP_M)
    d = np.linalg.norm(coarse[:, None] - dense[None], axis=2).min(axis=1)
    assert d.max() < 1e-12 and len(coarse) < len(dense) // 10
    # every corner is sampled, and every sample is on the surface
    u = (dense - c) @ A
    assert np.all(np.isclose(np.abs(u), half).any(axis=1)) and np.all(np.abs(u) <= half + 1e-12)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
    assert all(np.isclose(np.linalg.norm(u - k, axis=1), 0).any() for k in corners)


def _sphere(radius):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _tube(radius, length, n_around=96, n_along=40, y0=0.0):
    """Open cylinder along y (no caps), outward normals."""
    th = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    ys = np.linspace(y0 - length / 2, y0 + length / 2, n_along + 1)
    v = np.array([[radius * np.cos(a), y, radius * np.sin(a)] for y in ys for a in th])
    idx = np.arange(len(v)).reshape(n_along + 1, n_around)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = np.roll(idx[1:], -1, axis=1), idx[1:]
    f = np.r_[np.c_[a.ravel(), b.ravel(), c.ravel()], np.c_[a.ravel(), c.ravel(), d.ravel()]]
    # orient outward
    cen = v[f].mean(axis=1)
    nrm = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    radial = cen * [1, 0, 1]
    flip = np.einsum("ij,ij->i", nrm, radial) < 0
    f[flip] = f[flip][:, [0, 2, 1]]
    return v, f


def test_depth_inside_outside_sphere():
    R = 0.05
    v, f = _sphere(R)
    rng = np.random.default_rng(0)
    u = rng.normal(size=(200, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    rho = rng.uniform(0.0, 0.09, 200)
    depth = PL.skin_depth(u * rho[:, None], v, f)
    # the icosphere's facets lie between the inscribed radius and R: error below their sagitta
    edge = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1).max()
    sag = edge**2 / (4 * R)
    np.testing.assert_allclose(depth, R - rho, atol=sag)
    clear = np.abs(rho - R) > sag
    np.testing.assert_array_equal((depth > 0)[clear], (rho < R)[clear])


def test_depth_in_open_tube_and_beyond_its_ends():
    R, L = 0.04, 0.2
    v, f = _tube(R, L)
    # on the perpendicular through a side's middle of the 96-gon (angle pi/96, distance
    # R cos(pi/96) from the axis) the depth is exact, inside and outside
    a = np.pi / 96
    rho = np.array([0.0, 0.02, 0.035, 0.05])
    pts = np.c_[rho * np.cos(a), [0.0, 0.05, -0.05, 0.0], rho * np.sin(a)]
    np.testing.assert_allclose(PL.skin_depth(pts, v, f), R * np.cos(a) - rho, atol=1e-12)
    # off the middle (a vertex at angle 0) the depth is the conservative face-normal part
    x = np.array([[0.03, 0.0, 0.0]])
    assert R * np.cos(a) - 0.03 - 1e-12 < PL.skin_depth(x, v, f)[0] <= R - 0.03
    # beyond an open end the nearest surface point is on the rim: outside, by its distance
    beyond = np.array([[0.0, L / 2 + 0.01, 0.0], [0.01, -L / 2 - 0.02, 0.0]])
    depth, rim = PL.skin_depth(beyond, v, f, return_rim=True)
    assert np.all(rim) and np.all(depth < -0.01)


def test_housing_clearance_radial_actuator_in_a_tube():
    # radial actuator at the top of a tube of radius R (axis y): the normal is along t, so the
    # height axis falls back to x (t's smallest component), the width lies along the tube.
    # The worst points are the front face's corners at radius sqrt(rho_f^2 + (H/2)^2),
    # rho_f = R' - t_skin - s0 (R' = R cos(pi/n), the polygon's face centres)
    R, n, t_skin, s0 = 0.04, 256, 3e-3, 0.005
    v, f = _tube(R, 0.3, n_around=n, n_along=30)
    Rp = R * np.cos(np.pi / n)
    rod = np.array([0.0, 0.0, Rp - t_skin])
    t = np.array([0.0, 0.0, 1.0])
    A = PL.housing_frame(t, t, 0.0)
    np.testing.assert_allclose(A, np.c_[t, [0, -1, 0], [1, 0, 0]], atol=1e-12)  # [t, w, h]
    expect = Rp - np.hypot(rod[2] - s0, PL.ACTUATOR_SIZE_M[2] / 2) - t_skin
    got = float(PL.housing_skin_clearance(rod, A, s0, v, f, t_skin))
    assert got == pytest.approx(expect, abs=1e-5)
    # a quarter roll puts the 20 mm width around the tube: the corners rise, clearance drops
    A90 = PL.housing_frame(t, t, np.pi / 2)
    expect90 = Rp - np.hypot(rod[2] - s0, PL.ACTUATOR_SIZE_M[1] / 2) - t_skin
    assert float(PL.housing_skin_clearance(rod, A90, s0, v, f, t_skin)) == pytest.approx(expect90, abs=1e-5)


def _sheet(size=0.2, n=10):
    """A flat square skin in z = 0, outward normal +z, one patch."""
    xs = np.linspace(-size / 2, size / 2, n + 1)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    v = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    idx = np.arange(len(v)).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return v, np.r_[np.c_[a, b, c], np.c_[a, c, d]]


@pytest.mark.parametrize("tilt_deg, expect_m", [(35.0, 0.006), (80.0, None)])
def test_rest_stroke_to_fit_on_a_flat_skin(tilt_deg, expect_m):
    # push direction tilted by theta from the normal, roll 0 (height along the tilt): the front
    # face's upper edge is (H/2) sin(theta) above its centre, which is s0 cos(theta) under the
    # inner patch surface, so it clears 2 mm from s0 = (2 + 5 sin) / cos mm: 5.94 mm at 35 deg
    # (6 mm on the 1 mm grid), 39.8 mm at 80 deg (beyond the 20 mm stroke: None)
    v, f = _sheet()
    th = np.radians(tilt_deg)
    t = np.array([0.0, np.sin(th), np.cos(th)])
    n = np.array([0.0, 0.0, 1.0])
    s = PL.rest_stroke_to_fit(0, v, f, np.zeros(len(f), int), np.zeros(3), n, t, 0.0, 3e-3)
    assert s == (pytest.approx(expect_m, abs=1e-9) if expect_m is not None else None)
    if expect_m is not None:
        rod = np.array([0.0, 0.0, -3e-3])
        for s0, ok in ((expect_m, True), (expect_m - 1e-3, False)):
            clear = float(PL.housing_skin_clearance(rod, PL.housing_frame(t, n, 0.0), s0, v, f, 3e-3))
            assert clear == pytest.approx(s0 * np.cos(th) - 0.005 * np.sin(th), abs=1e-9)
            assert (clear >= PL.SKIN_CLEARANCE_M) == ok


def _arm(R=0.04, length=0.2, n_around=16, n_along=12):
    """A tube "arm" with three patches: sectors of 120 deg centred at 0, 120, 240 deg."""
    v, f = _tube(R, length, n_around=n_around, n_along=n_along)
    cen = v[f].mean(axis=1)
    ang = np.degrees(np.arctan2(cen[:, 2], cen[:, 0])) % 360
    patch = (((ang + 60) % 360) // 120).astype(int)
    centroid = np.array([v[np.unique(f[patch == p])].mean(axis=0) for p in range(3)])
    th = np.radians([0, 120, 240])
    normal = np.c_[np.cos(th), np.zeros(3), np.sin(th)]
    return v, f, patch, centroid, normal


def test_branch_and_bound_matches_brute_force():
    import itertools

    rng = np.random.default_rng(5)
    for _trial in range(20):
        K = (6, 7, 5)
        costs = [np.sort(rng.uniform(0, 1, k)) for k in K]
        unary = [rng.uniform(size=k) < 0.8 for k in K]
        pair = {(a, b): rng.uniform(size=(K[a], K[b])) < 0.5 for a in range(3) for b in range(a + 1, 3)}
        best, arg = np.inf, None
        for ch in itertools.product(*[range(k) for k in K]):
            if all(unary[m][ch[m]] for m in range(3)) and all(pair[(a, b)][ch[a], ch[b]] for a, b in pair):
                c = sum(costs[m][ch[m]] for m in range(3))
                if c < best:
                    best, arg = c, list(ch)
        sol = PL._branch_and_bound(costs, pair, unary)
        if arg is None:
            assert sol is None
        else:
            assert sum(costs[m][sol[m]] for m in range(3)) == pytest.approx(best, abs=1e-12)


def test_patch_candidates_stay_on_their_patch_away_from_its_border():
    from mannequin.geometry.skin import closest_on_surface

    v, f, patch, centroid, normal = _arm()
    c = PL.patch_candidates(1, v, f, patch, centroid[1], 3e-3)
    cp, d, fid = closest_on_surface(v, f, c.rod_end)
    np.testing.assert_allclose(d, 3e-3, atol=2e-4)  # 3 mm under the skin ...
    assert np.all(patch[fid] == 1)  # ... of their own patch ...
    rim = boundary_edges(f[patch == 1])  # ... at least the margin inside its border
    assert PL.segment_distance(cp, v[rim[:, 0]], v[rim[:, 1]]).min() >= PL.ATTACH_MARGIN_M - 5e-4
    assert np.all(np.diff(c.cost) >= 0) and len(np.unique(c.roll)) == PL.ROLL_STEPS
    # cost: distance from the centroid (+ < 1.6 mm for the roll)
    assert np.all(c.cost - np.linalg.norm(cp - centroid[1], axis=1) < 2e-3)


def test_placement_staggers_three_arm_actuators():
    v, f, patch, centroid, normal = _arm()
    direction = normal.copy()  # radial push: the housings meet on the axis
    rest = np.full(3, 0.010)
    plat = ["platform_left"] * 3
    t_skin = 3e-3
    # at the patch centroids (projected onto the skin) the three 53 mm deep housings cross
    # the 40 mm tube's axis and overlap
    from mannequin.geometry.skin import closest_on_surface

    before_rod = closest_on_surface(v, f, centroid)[0] - t_skin * normal
    before = PL.place_actuators(
        v, f, patch, centroid, normal, direction, rest, plat, t_skin, initial_rod_end=before_rod, log=lambda *_: None
    )
    assert np.all(before.housing_clearance_m < 0) and not before.buildable.any()
    after = PL.place_actuators(v, f, patch, centroid, normal, direction, rest, plat, t_skin, log=lambda *_: None)
    assert after.buildable.all(), after.reason
    assert np.all(after.skin_clearance_m >= PL.SKIN_CLEARANCE_M)
    assert np.all(after.housing_clearance_m >= PL.HOUSING_GAP_M - 1e-9)
    # the rod ends stay on their patches, moved along the arm (y)
    y = after.rod_end[:, 1]
    assert np.ptp(y) > PL.ACTUATOR_SIZE_M[2]  # staggered by more than a housing's height
    ang = np.degrees(np.arctan2(after.rod_end[:, 2], after.rod_end[:, 0])) % 360
    assert np.all(np.abs(((ang - [0, 120, 240] + 180) % 360) - 180) < 60)
    # the cheapest layout moves the rod ends by little more than a housing's height (the
    # centroids lie 7 mm inside the tube: a 120 deg arc's chord)
    assert after.offset_m.max() < 0.02
    # the reported clearance is exact, to the nearest actuator: recompute every pair from the
    # boxes (one platform: no travel offsets)
    c, A, h = PL.actuator_boxes(after.rod_end, after.frame, rest)
    pair = {
        k: min(
            PL.box_distance(c[0, i], A[0, i], h[0, i], c[k, j], A[k, j], h[k, j]) for i in range(2) for j in range(2)
        )
        for k in (1, 2)
    }
    assert after.nearest[0] == min(pair, key=pair.get)
    assert after.housing_clearance_m[0] == pytest.approx(pair[after.nearest[0]], abs=1e-9)


def test_placement_reports_an_actuator_that_cannot_fit():
    # in a tube of radius 20 mm every chord along a radial push direction is at most 40 mm
    # long, shorter than the 3 + 10 + 40 mm the housing needs: nothing fits, and it says so
    v, f, patch, centroid, normal = _arm(R=0.02)
    pl = PL.place_actuators(
        v, f, patch, centroid, normal, normal, np.full(3, 0.010), ["neck"] * 3, 3e-3, log=lambda *_: None
    )
    assert not pl.buildable.any()
    assert all("inside the body" in r and "back end" in r for r in pl.reason)
    assert np.all(pl.skin_clearance_m < 0)


# --------------------------------------------------------------------------- committed description
@pytest.fixture(scope="module")
def robot():
    from mannequin.geometry.robot import load_robot

    return load_robot(check_skin=False)


# actuators whose housing did not fit at the coverage-best rest stroke: the two low back patches
# (rest stroke 0, the housing's front face tilted 35 deg to the patch sat right under it) and the
# lower arm patches (pushing 43 deg off their normal, along the arm, the housing left the arm);
# the design raised their rest strokes until it fits (see buildable_reason)
EXPECTED_RAISED = {"patch_11", "patch_13", "patch_23", "patch_25"}


def test_committed_housings_all_buildable(robot):
    assert all(a.buildable for a in robot.actuators)
    for a in robot.actuators:
        assert a.skin_clearance_m >= PL.SKIN_CLEARANCE_M - 1e-6
        assert a.housing_clearance_m >= PL.HOUSING_GAP_M - 1e-6
        assert ("rest stroke raised" in a.buildable_reason) == (a.name in EXPECTED_RAISED)


def test_committed_clearances_recompute_from_the_description(robot):
    # round trip: rebuild the housing boxes from mount point, direction and height axis and
    # recompute the skin clearance on the design surface
    acts = robot.actuators
    rod = np.array([a.rod_end_m for a in acts])
    t = np.array([a.direction for a in acts])
    h = np.array([a.housing_height_axis for a in acts])
    frame = np.stack([t, np.cross(h, t), h], axis=-1)
    rest = np.array([a.rest_stroke_m for a in acts])
    np.testing.assert_allclose(PL.mount_point(rod, t, rest), [a.mount_point_m for a in acts], atol=2e-6)
    t_skin = robot.skin_thickness_m + robot.raw["assumptions"]["patch_thickness_m"]
    skin = PL.housing_skin_clearance(rod, frame, rest, robot.average_vertices_m, robot.design_faces, t_skin)
    np.testing.assert_allclose(skin, [a.skin_clearance_m for a in acts], atol=2e-5)
    # the nearest pair's clearance (same support: no platform offsets)
    c, A, hh = PL.actuator_boxes(rod, frame, rest)
    names = [a.name for a in acts]
    for a in acts:
        i, j = names.index(a.name), names.index(a.nearest_housing)
        if a.platform == acts[j].platform:
            d = min(
                PL.box_clearance(c[i, p], A[i, p], hh[i, p], c[j, q], A[j, q], hh[j, q])
                for p in range(2)
                for q in range(2)
            )
            assert d == pytest.approx(a.housing_clearance_m, abs=2e-5)
