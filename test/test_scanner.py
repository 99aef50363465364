"""Simulated scanner: density, noise, visibility, holes, pose."""

import numpy as np
import pytest
import trimesh

from mannequin.registration import TargetSurface, transform_points
from mannequin.registration.synthetic import shoulder_like_mesh
from mannequin.simulation.scanner import ScannerConfig, simulate_scan, viewpoints


@pytest.fixture(scope="module")
def body():
    v, f, _ = shoulder_like_mesh(24)
    return v, f


def _area(v, f):
    return trimesh.Trimesh(v, f, process=False).area


def test_sample_count_matches_spacing(body):
    v, f = body
    spacing = 0.002
    s = simulate_scan(v, f, ScannerConfig(spacing_m=spacing, seed=1))
    expected = _area(v, f) / spacing**2
    # Per-triangle floor(x + U) is unbiased; the spread is < sqrt(F) samples.
    assert abs(s.sampled_count - expected) < 4 * np.sqrt(len(f))


def test_points_lie_on_the_surface_with_the_configured_noise(body):
    v, f = body
    surface = TargetSurface(v, f)
    for noise in (0.0, 1e-4, 5e-4):
        s = simulate_scan(v, f, ScannerConfig(spacing_m=0.003, noise_m=noise, seed=2))
        skin_frame = transform_points(np.linalg.inv(s.pose), s.points)
        d = surface.closest(skin_frame)["signed"]
        if noise == 0.0:
            assert np.abs(d).max() < 1e-6
        else:
            # Noise along the normal of a smooth surface: signed distance ~ N(0, noise).
            assert np.std(d) == pytest.approx(noise, rel=0.05)
            assert abs(np.mean(d)) < 5 * noise / np.sqrt(len(d)) + 2e-6


def test_only_visible_sides_are_scanned(body):
    """The underside (normals pointing down) faces no viewpoint; everything returned faces one."""
    v, f = body
    cfg = ScannerConfig(spacing_m=0.003, noise_m=0.0, hole_count=0)
    s = simulate_scan(v, f, cfg, random_pose_on=False)
    assert np.all(s.normals[:, 2] > -0.95)
    assert 0.3 < len(s.points) / s.sampled_count < 0.95
    views = viewpoints(v.mean(axis=0), cfg)
    to_view = views[None, :, :] - s.points[:, None, :]
    to_view /= np.linalg.norm(to_view, axis=2, keepdims=True)
    best = np.einsum("nk,nvk->nv", s.normals, to_view).max(axis=1)
    assert best.min() > np.cos(cfg.max_incidence_rad) - 1e-9


def test_occluded_surface_is_not_scanned():
    """A sphere inside a sphere: the inner one is hidden from every viewpoint."""
    outer = trimesh.creation.icosphere(subdivisions=3, radius=0.15)
    inner = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    v = np.concatenate([outer.vertices, inner.vertices])
    f = np.concatenate([outer.faces, inner.faces + len(outer.vertices)])
    s = simulate_scan(v, f, ScannerConfig(spacing_m=0.004, noise_m=0.0, hole_count=0), random_pose_on=False)
    r = np.linalg.norm(s.points, axis=1)
    assert len(s.points) > 1000
    assert r.min() > 0.14  # nothing of the inner sphere


def test_holes_are_empty_discs(body):
    v, f = body
    cfg = ScannerConfig(spacing_m=0.002, hole_count=5, hole_radius_m=(0.01, 0.02), seed=4)
    s = simulate_scan(v, f, cfg, random_pose_on=False)
    assert s.hole_centres.shape == (5, 3)
    assert np.all((s.hole_radii >= 0.01) & (s.hole_radii <= 0.02))
    d = np.linalg.norm(s.points[:, None, :] - s.hole_centres[None], axis=2)
    assert np.all(d > s.hole_radii[None, :] - 5e-4)  # 5 noise sigma
    no_holes = simulate_scan(v, f, ScannerConfig(spacing_m=0.002, hole_count=0, seed=4), random_pose_on=False)
    d0 = np.linalg.norm(no_holes.points[:, None, :] - s.hole_centres[None], axis=2)
    assert np.all((d0 < s.hole_radii[None, :] - 1e-3).sum(axis=0) > 0)  # those discs had points


def test_random_pose_is_rigid_seeded_and_inverts(body):
    v, f = body
    a = simulate_scan(v, f, ScannerConfig(spacing_m=0.004, noise_m=0.0, seed=7))
    b = simulate_scan(v, f, ScannerConfig(spacing_m=0.004, noise_m=0.0, seed=7))
    c = simulate_scan(v, f, ScannerConfig(spacing_m=0.004, noise_m=0.0, seed=8))
    R = a.pose[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.array_equal(a.points, b.points) and not np.allclose(a.pose, c.pose)
    fixed = simulate_scan(v, f, ScannerConfig(spacing_m=0.004, noise_m=0.0, seed=7), random_pose_on=False)
    assert np.array_equal(fixed.pose, np.eye(4))
    # Same samples, moved: the pose maps the identity scan onto the posed one.
    assert np.allclose(transform_points(a.pose, fixed.points), a.points, atol=1e-12)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"spacing_m": 0.0}, "spacing_m"),
        ({"noise_m": -1.0}, "noise_m"),
        ({"view_count": 0, "top_views": 0}, "viewpoint"),
        ({"max_incidence_rad": 2.0}, "max_incidence_rad"),
        ({"hole_radius_m": (0.02, 0.01)}, "hole_radius_m"),
    ],
)
def test_bad_scanner_config_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ScannerConfig(**kwargs)


def test_too_fine_spacing_is_refused(body):
    v, f = body
    with pytest.raises(ValueError, match="too many"):
        simulate_scan(v, f, ScannerConfig(spacing_m=1e-5))


def test_capture_request_overrides():
    base = ScannerConfig()
    assert base.for_request(0.0, -1.0) == base  # CaptureScan: 0 / <0 = scanner default
    c = base.for_request(0.001, 0.0, seed=5)
    assert (c.spacing_m, c.noise_m, c.seed) == (0.001, 0.0, 5)
    with pytest.raises(ValueError, match="spacing_m"):
        base.for_request(-0.001, 0.0)
    with pytest.raises(ValueError, match="finite"):
        base.for_request(0.001, float("nan"))
