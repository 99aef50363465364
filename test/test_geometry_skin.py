"""The skin: tet layer construction (conforming, oriented, right thickness), labels, patches."""

import numpy as np
import pytest
import trimesh

from mannequin.geometry import skin as SK


@pytest.fixture(scope="module")
def coarse():
    return SK.build_skin("coarse")


def test_prism_split_is_conforming_and_positive():
    # a closed surface (icosphere): the layer's boundary is exactly outer + inner triangles
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    x, tets, outer, inner = SK.tet_layer(v, f, 0.0015)
    vol = SK.tet_volumes(x, tets)
    assert np.all(vol > 0)
    faces = np.sort(
        np.concatenate([tets[:, [0, 1, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 3]], tets[:, [1, 2, 3]]]), axis=1
    )
    _, counts = np.unique(faces, axis=0, return_counts=True)
    assert counts.max() == 2  # no face shared by 3 tets
    assert (counts == 1).sum() == 2 * len(f)  # boundary = both surfaces only
    # the tets fill exactly the shell between the polyhedron and its offset copy
    inner_mesh = trimesh.Trimesh(x[inner], f, process=False)
    assert vol.sum() == pytest.approx(sphere.volume - inner_mesh.volume, rel=1e-9)
    np.testing.assert_allclose(np.linalg.norm(x[outer] - x[inner], axis=1), 0.0015)


def test_dihedral_angles_of_regular_tet():
    x = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    ang = SK.dihedral_angles(x, np.array([[0, 1, 2, 3]]))
    np.testing.assert_allclose(np.degrees(ang), np.degrees(np.arccos(1 / 3)), atol=1e-9)
    ortho = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    a = np.sort(np.degrees(SK.dihedral_angles(ortho, np.array([[0, 1, 2, 3]]))[0]))
    np.testing.assert_allclose(a, [54.7356103, 54.7356103, 54.7356103, 90, 90, 90], atol=1e-6)


def test_skin_layer_quality_and_fields(coarse):
    s = coarse
    n = len(s.vertices)
    assert s.tet_vertices.shape == (2 * n, 3) and s.tets.shape == (3 * len(s.faces), 4)
    assert s.quality["inverted"] == 0 and s.quality["min_volume_m3"] > 0
    assert 0 < s.quality["min_dihedral_deg"] < s.quality["max_dihedral_deg"] < 180
    np.testing.assert_allclose(s.tet_vertices[s.outer_index], s.vertices)
    np.testing.assert_allclose(
        np.linalg.norm(s.tet_vertices[s.outer_index] - s.tet_vertices[s.inner_index], axis=1), SK.SKIN_THICKNESS_M
    )
    mesh = trimesh.Trimesh(s.vertices, s.faces, process=False)
    assert mesh.is_winding_consistent and mesh.volume > 0
    # inner surface is inside: offset along the inward normal
    assert SK.tet_volumes(s.tet_vertices, s.tets).sum() == pytest.approx(mesh.area * SK.SKIN_THICKNESS_M, rel=0.05)


def test_regions_cover_and_mirror(coarse):
    s = coarse
    counts = np.bincount(s.region, minlength=len(SK.REGION_NAMES))
    assert np.all(counts > 0) and s.REGION_NAMES == SK.REGION_NAMES
    arm = s.region == SK.REGION_NAMES.index("upper_arm")
    neck = s.region == SK.REGION_NAMES.index("neck")
    assert abs(np.sum(arm & (s.vertices[:, 1] > 0)) - np.sum(arm & (s.vertices[:, 1] < 0))) <= 0.05 * arm.sum()
    assert s.vertices[neck, 2].mean() > s.vertices[~neck, 2].mean()
    chest = s.region == SK.REGION_NAMES.index("chest")
    back = s.region == SK.REGION_NAMES.index("back")
    assert s.vertices[chest, 0].mean() > s.vertices[back, 0].mean()


def _grid(n=10, size_m=0.1):
    """Flat n x n square grid in z = 0, two triangles per cell, normals +z."""
    xs = np.linspace(0.0, size_m, n + 1)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    v = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    f = np.concatenate([np.stack([a, a + n + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + 1], 1)])
    return v, f


def _areas(v, f):
    return trimesh.triangles.area(v[f])


def test_open_gaps_straight_border_is_exactly_six_mm():
    v, f = _grid()
    fp = (v[f].mean(axis=1)[:, 0] > 0.05).astype(np.int64)
    v2, f2, fp2 = SK.open_gaps(v, f, fp)
    vp = SK.vertex_patch_of_faces(f2, fp2, len(v2))
    mesh = trimesh.Trimesh(v2, f2, process=False)
    assert mesh.is_winding_consistent and np.all(mesh.face_normals[:, 2] > 0)
    # the plane stays covered: total area conserved; the strip is 6 mm x 100 mm
    assert _areas(v2, f2).sum() == pytest.approx(0.01, rel=1e-12)
    assert _areas(v2, f2)[fp2 < 0].sum() == pytest.approx(0.006 * 0.1, rel=1e-9)
    np.testing.assert_allclose(v2[vp == 0, 0].max(), 0.047, atol=1e-12)
    np.testing.assert_allclose(v2[vp == 1, 0].min(), 0.053, atol=1e-12)
    assert np.all(vp >= 0)  # every vertex on a patch, none inside the strip
    np.testing.assert_allclose(SK.gap_widths(v2, f2, fp2), 0.006, atol=1e-12)


def test_open_gaps_junction_of_three_patches_is_closed():
    v, f = _grid()
    c = v[f].mean(axis=1)
    fp = np.where(c[:, 0] > 0.05, 2, np.where(c[:, 1] > 0.05, 1, 0))
    v2, f2, fp2 = SK.open_gaps(v, f, fp)
    vp = SK.vertex_patch_of_faces(f2, fp2, len(v2))
    mesh = trimesh.Trimesh(v2, f2, process=False)
    assert mesh.is_winding_consistent
    # no hole at the junction: the only open border is the square's outline
    edges = np.sort(mesh.edges, axis=1)
    _, cnt = np.unique(edges, axis=0, return_counts=True)
    assert cnt.max() == 2
    # two triangles per opened edge (10 along x = 50 mm, 5 along y = 50 mm) + one junction triangle
    assert (fp2 < 0).sum() == 2 * (10 + 5) + 1
    assert _areas(v2, f2).sum() == pytest.approx(0.01, rel=1e-12)
    outline = v2[SK.boundary_vertices(f2)]
    on_square = (
        np.isclose(outline[:, 0], 0)
        | np.isclose(outline[:, 0], 0.1)
        | np.isclose(outline[:, 1], 0)
        | np.isclose(outline[:, 1], 0.1)
    )
    assert on_square.all()
    assert set(np.unique(vp)) == {0, 1, 2}


def test_open_gaps_narrower_where_the_faces_are_too_small():
    v, f = _grid(n=4, size_m=0.01)  # 2.5 mm cells cannot hold a 3 mm offset without flipping
    fp = (v[f].mean(axis=1)[:, 0] > 0.005).astype(np.int64)
    v2, f2, fp2 = SK.open_gaps(v, f, fp, gap_width_m=0.006)
    n = trimesh.Trimesh(v2, f2, process=False).face_normals
    assert np.all(n[:, 2] > 0)  # nothing flipped ...
    w = SK.gap_widths(v2, f2, fp2)
    assert np.all((w > 0) & (w < 0.006))  # ... and the report says the gap is narrower


def test_open_gaps_reports_flips_it_cannot_avoid():
    v, f = _grid(n=4, size_m=0.01)  # 2.5 mm cells, 3 mm offsets, no halving allowed
    fp = (v[f].mean(axis=1)[:, 0] > 0.005).astype(np.int64)
    with pytest.raises(ValueError, match="gaps flips"):
        SK.open_gaps(v, f, fp, gap_width_m=0.006, max_halvings=0)


def test_smooth_labels_keeps_the_last_face_of_a_patch():
    v, f = _grid()
    fp = np.zeros(len(f), np.int64)
    c = v[f].mean(axis=1)
    lone = np.flatnonzero((c[:, 0] > 0.04) & (c[:, 0] < 0.05) & (c[:, 1] > 0.04) & (c[:, 1] < 0.05))[0]
    fp[lone] = 1  # all three neighbours are patch 0, but it is patch 1's only face
    np.testing.assert_array_equal(SK.smooth_labels(f, fp), fp)


def test_open_gaps_bad_input():
    v, f = _grid(n=4)
    with pytest.raises(ValueError, match="one label per face"):
        SK.open_gaps(v, f, np.zeros(len(f) - 1, np.int64))
    v[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        SK.open_gaps(v, f, np.zeros(len(f), np.int64))


def test_subdivision_keeps_labels_and_surface():
    v, f = _grid(n=4)
    fp = (v[f].mean(axis=1)[:, 0] > 0.05).astype(np.int64)
    v2, f2, fp2 = SK.open_gaps(v, f, fp)
    for times in (1, 2):
        v3, f3, fp3 = SK.subdivide_labelled(v2, f2, fp2, times)
        for p in (-1, 0, 1):
            assert _areas(v3, f3)[fp3 == p].sum() == pytest.approx(_areas(v2, f2)[fp2 == p].sum(), rel=1e-12)
        np.testing.assert_array_equal(v3[: len(v2)], v2)


def test_smooth_labels_removes_a_tooth():
    v, f = _grid()
    fp = (v[f].mean(axis=1)[:, 0] > 0.05).astype(np.int64)
    fp_t = fp.copy()
    c = v[f].mean(axis=1)
    fp_t[np.flatnonzero((c[:, 0] < 0.04) & (c[:, 0] > 0.03))[0]] = 1  # a lone face of patch 1 in patch 0
    np.testing.assert_array_equal(SK.smooth_labels(f, fp_t), fp)


def test_patches_from_design(coarse):
    s = coarse
    assert s.patch.min() >= -1 and s.patch.max() <= 26
    if SK._design_data() is None:
        pytest.skip("no design file yet")
    assert set(np.unique(s.face_patch[s.face_patch >= 0])) == set(range(27))
    np.testing.assert_array_equal(s.patch, SK.vertex_patch_of_faces(s.faces, s.face_patch, len(s.vertices)))
    assert np.all(s.patch >= 0)  # coarse: every vertex on a patch (gaps are faces)
    q = s.quality
    assert 0.0055 <= q["gap_width_median_m"] <= 0.0065 and q["gap_width_p95_m"] <= 0.0065
    assert 0.05 < q["gap_area_fraction"] < 0.35


def test_standard_is_nested_in_coarse(coarse):
    if SK._design_data() is None:
        pytest.skip("no design file yet")
    std = SK.build_skin("standard")
    # same rest surface: every standard vertex lies on the coarse surface
    _, dist, _ = SK.closest_on_surface(coarse.vertices, coarse.faces, std.vertices)
    assert dist.max() < 1e-12
    # same patches: the area of every patch is the same
    a_c = np.bincount(coarse.face_patch + 1, weights=_areas(coarse.vertices, coarse.faces))
    a_s = np.bincount(std.face_patch + 1, weights=_areas(std.vertices, std.faces))
    np.testing.assert_allclose(a_s, a_c, rtol=1e-12)
    assert std.quality["inverted"] == 0


def test_cached_and_read_only(coarse):
    assert SK.build_skin("coarse") is coarse
    with pytest.raises(ValueError):
        coarse.vertices[0, 0] = 1.0


def test_bad_resolution_and_thickness():
    with pytest.raises(ValueError, match="resolution"):
        SK.build_skin("ultra")
    with pytest.raises(ValueError, match="thickness"):
        SK.tet_layer(np.zeros((3, 3)), np.array([[0, 1, 2]]), 0.0)


def test_vertex_patches_need_opened_gaps():
    # before open_gaps a border vertex belongs to faces of two patches: no single label
    v, f = _grid(4)
    fp = np.where(v[f].mean(axis=1)[:, 0] < 0.05, 0, 1)
    with pytest.raises(ValueError, match="open the gaps first"):
        SK.vertex_patch_of_faces(f, fp, len(v))
