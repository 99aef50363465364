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
    faces = np.sort(np.concatenate([tets[:, [0, 1, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 3]],
                                    tets[:, [1, 2, 3]]]), axis=1)
    _, counts = np.unique(faces, axis=0, return_counts=True)
    assert counts.max() == 2                              # no face shared by 3 tets
    assert (counts == 1).sum() == 2 * len(f)             # boundary = both surfaces only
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
    np.testing.assert_allclose(np.linalg.norm(s.tet_vertices[s.outer_index] - s.tet_vertices[s.inner_index],
                                              axis=1), SK.SKIN_THICKNESS_M)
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


def test_patches_from_design(coarse):
    s = coarse
    assert s.patch.min() >= -1 and s.patch.max() <= 26
    if SK._design_data() is None:
        pytest.skip("no design file yet")
    assert set(np.unique(s.patch[s.patch >= 0])) == set(range(27))
    assert 0 < np.mean(s.patch == -1) < 0.5
    std = SK.build_skin("standard")
    assert set(np.unique(std.patch[std.patch >= 0])) == set(range(27))


def test_cached_and_read_only(coarse):
    assert SK.build_skin("coarse") is coarse
    with pytest.raises(ValueError):
        coarse.vertices[0, 0] = 1.0


def test_bad_resolution_and_thickness():
    with pytest.raises(ValueError, match="resolution"):
        SK.build_skin("ultra")
    with pytest.raises(ValueError, match="thickness"):
        SK.tet_layer(np.zeros((3, 3)), np.array([[0, 1, 2]]), 0.0)
