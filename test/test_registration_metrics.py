"""Surface error metrics: analytic Hausdorff cases, robustness of p95, regions, colours."""

import numpy as np
import pytest
import trimesh

from mannequin.registration import (
    REGION_NAMES,
    ErrorStats,
    TargetSurface,
    error_colors,
    evaluate,
    prepare_target,
    save_heatmap,
    surface_errors,
)
from mannequin.registration.metrics import region_labels
from mannequin.registration.synthetic import shoulder_like_mesh
from mannequin.simulation.scanner import ScannerConfig, simulate_scan


def fibonacci_sphere(n, radius):
    """n nearly uniform points on a sphere (golden-angle spiral)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5**0.5) * k
    r = np.sqrt(1.0 - z**2)
    return radius * np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def grid_plane(half_m, n):
    """Square z = 0 mesh of n x n vertices spanning [-half, half]^2."""
    t = np.linspace(-half_m, half_m, n)
    x, y = np.meshgrid(t, t, indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return v, f


@pytest.mark.parametrize("r_scan", [0.105, 0.097])
def test_sphere_against_scaled_sphere_gives_radius_difference(r_scan):
    r_target = 0.1
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=r_target)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    # The flat triangles lie inside the true sphere by at most their sagitta r - r cos(a),
    # a = angle from a triangle's centroid direction to its vertices.
    cen = v[f].mean(axis=1)
    cos_a = np.einsum("ijk,ik->ij", v[f], cen / np.linalg.norm(cen, axis=1, keepdims=True)) / r_target
    sagitta = r_target * (1.0 - cos_a.min())
    scan = fibonacci_sphere(200_000, r_scan)
    spacing = np.sqrt(4 * np.pi * r_scan**2 / len(scan))  # mean point spacing of the scan
    m = surface_errors(scan, v, f)
    delta = abs(r_scan - r_target)
    # Scan -> target: every point is delta (+- the sagitta) from the surface.
    assert m.scan_to_target.max_m == pytest.approx(delta, abs=sagitta + 1e-7)
    assert m.scan_to_target.mean_m == pytest.approx(delta, abs=sagitta + 1e-7)
    # Target -> scan: vertices are on the true sphere; their nearest scan point is at least
    # delta away and at most sqrt(delta^2 + spacing^2).
    assert delta - 1e-9 <= m.target_to_scan.max_m <= np.hypot(delta, spacing)
    assert m.hausdorff_m == pytest.approx(delta, abs=max(sagitta, np.hypot(delta, spacing) - delta) + 1e-7)
    # Signed distance follows the outward normals: outside positive, inside negative.
    assert np.sign(np.median(m.signed_m)) == np.sign(r_scan - r_target)


def test_plane_against_bumped_plane_gives_bump_height():
    h, sigma = 0.003, 0.02
    v, f = grid_plane(0.1, 41)  # vertex at the origin, under the bump's peak
    t = np.linspace(-0.1, 0.1, 201)  # includes x = y = 0, the peak
    x, y = np.meshgrid(t, t, indexing="ij")
    z = h * np.exp(-(x**2 + y**2) / (2 * sigma**2))
    scan = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    m = surface_errors(scan, v, f)
    # The peak is h above the plane; for sigma > h, the closest scan point to the vertex
    # under the peak is the peak itself (|p|^2 = r^2 + h^2 g(r)^2 >= h^2).
    assert m.scan_to_target.max_m == pytest.approx(h, rel=1e-6)
    assert m.target_to_scan.max_m == pytest.approx(h, rel=1e-6)
    assert m.hausdorff_m == pytest.approx(h, rel=1e-6)


def test_distance_is_to_triangles_not_vertices():
    """Points on the face of a two-triangle square are at 0, though far from every vertex."""
    v, f = grid_plane(0.1, 2)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.05, 0.05, (500, 2)), np.zeros(500)])
    m = surface_errors(pts, v, f)
    assert m.scan_to_target.max_m < 1e-7
    assert np.linalg.norm(pts[:, None, :] - v[None], axis=2).min() > 0.05


def test_closest_barycentric_weights_rebuild_the_closest_point(body):
    """``closest``'s barycentric weights (non-negative, summing to 1) blend the triangle's
    vertices into the closest point it reports (points off the surface, on both sides)."""
    from mannequin.registration.metrics import TargetSurface

    v, f = body[0], body[1]
    rng = np.random.default_rng(1)
    pts = v[rng.choice(len(v), 300)] + rng.normal(0.0, 0.004, (300, 3))
    c = TargetSurface(v, f).closest(pts)
    w = c["barycentric"]
    assert np.all(w >= -1e-6) and np.allclose(w.sum(axis=1), 1.0)
    rebuilt = np.einsum("mk,mki->mi", w, v[f[c["triangle"]]])
    assert np.abs(rebuilt - c["points"]).max() < 1e-6


@pytest.fixture(scope="module")
def body():
    return shoulder_like_mesh(30)


def test_gross_outliers_move_p95_little_while_max_reports_them(body):
    v, f, region = body
    scan = simulate_scan(v, f, ScannerConfig(spacing_m=0.003, seed=5))
    rng = np.random.default_rng(1)
    n_out = len(scan.points) // 100  # 1 %
    pick = rng.choice(len(scan.points), n_out, replace=False)
    offset = rng.uniform(0.01, 0.03, n_out)  # 10 .. 30 mm off the surface, outward
    dirty = scan.points.copy()
    dirty[pick] += offset[:, None] * scan.normals[pick]
    target = prepare_target(v, f)
    clean = evaluate(scan.points, target=target, target_region=region).metrics
    noisy = evaluate(dirty, target=target, target_region=region).metrics
    assert abs(noisy.scan_to_target.p95_m - clean.scan_to_target.p95_m) < 1e-4
    # The maximum is ruled by the outliers (a point moved outward by d along the normal of a
    # convex-ish surface is at most d away, and at least 5 mm for these).
    assert noisy.scan_to_target.max_m > 0.005 > 5 * clean.scan_to_target.max_m
    assert noisy.scan_to_target.max_m <= offset.max() + 1e-3


def test_region_statistics_follow_the_target_labels(body):
    """Push the scan 2 mm out only where the target says 'neck': only the neck reports it."""
    v, f, region = body
    scan = simulate_scan(v, f, ScannerConfig(spacing_m=0.003, noise_m=0.0, hole_count=0), random_pose_on=False)
    surface = TargetSurface(v, f)
    neck_vertex = surface.closest(scan.points)["vertex"]
    is_neck = region[neck_vertex] == REGION_NAMES.index("neck")
    pts = scan.points + 0.002 * is_neck[:, None] * scan.normals
    m = surface_errors(pts, target_region=region, surface=surface)
    assert m.regions["neck"].mean_m == pytest.approx(0.002, abs=5e-5)
    for name in ("shoulder", "chest", "back", "upper_arm"):
        assert m.regions[name].max_m < 0.0021  # boundary points may see the neck's offset
        assert m.regions[name].mean_m < 2e-4
    assert m.regions["all"].count == len(pts) == sum(m.regions[n].count for n in REGION_NAMES)
    # String labels give the same answer as integer codes.
    m2 = surface_errors(pts, target_region=np.asarray(REGION_NAMES)[region], surface=surface)
    assert m2.regions["neck"] == m.regions["neck"]


def test_region_labels_are_validated():
    with pytest.raises(ValueError, match="one label per target vertex"):
        region_labels(np.zeros(3, int), 4)
    with pytest.raises(ValueError, match="codes must be in"):
        region_labels(np.array([0, 1, 9]), 3)
    assert list(region_labels(np.array([-1, 0]), 2)) == ["unlabelled", "neck"]


def test_error_stats_of_known_values():
    s = ErrorStats.of(np.arange(1, 101, dtype=float) * 1e-3)
    assert s.mean_m == pytest.approx(50.5e-3)
    assert s.rms_m == pytest.approx(np.sqrt(np.mean((np.arange(1, 101) * 1e-3) ** 2)))
    assert s.p95_m == pytest.approx(95.05e-3)  # linear interpolation between 95 and 96 mm
    assert s.max_m == pytest.approx(0.1) and s.count == 100


def test_error_colors_span_the_colormap():
    from matplotlib import colormaps

    c = error_colors(np.array([0.0, 0.005, 0.01, 0.5]), vmax_m=0.01)
    jet = (np.asarray(colormaps["jet"]([0.0, 0.5, 1.0]))[:, :3] * 255 + 0.5).astype(np.uint8)
    assert c.dtype == np.uint8 and c.shape == (4, 3)
    assert np.array_equal(c[:3], jet)
    assert np.array_equal(c[3], c[2])  # clipped at vmax


def test_heatmap_png_is_written(tmp_path, body):
    v, f, _ = body
    rng = np.random.default_rng(0)
    d = rng.uniform(0, 0.004, len(v))
    path = save_heatmap(tmp_path / "sub" / "heat.png", v, d, title="test")
    with open(path, "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="differ in length"):
        save_heatmap(tmp_path / "x.png", v, d[:-1])
