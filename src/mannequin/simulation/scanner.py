"""Simulated hand-held 3D scanner (ROS-free core of ``/scanner/capture``).

Models what matters for evaluating a scan, after the paper's Artec EVA (0.5 mm
resolution): a surface is sampled at about ``spacing_m`` (uniform random samples on the
triangles, ``area / spacing^2`` of them), only where a scanner standing at one of
``view_count`` viewpoints around the body (and ``top_views`` above it) sees the surface:
the sample faces the viewpoint within ``max_incidence_rad`` and the ray from the
viewpoint reaches the sample before any other triangle (ray casting). Range noise is
Gaussian along the surface normal, ``noise_m`` standard deviation. ``hole_count``
random discs (radius uniform in ``hole_radius_m``) are removed, as where a real scan
misses patches. Finally the cloud is put under a random rigid pose (rotation uniform on
SO(3), translation uniform in a cube of ``max_translation_m``) as a hand-held scanner's
own frame would be: ``scan = pose * skin``.

Frame: REP 103 body frame, z up. The mesh to scan is given; which robot produced it is
the caller's concern.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ..registration.align import rigid_transform, transform_points
from ..registration.io import check_mesh


@dataclass(frozen=True)
class ScannerConfig:
    """Scanner model parameters (SI units)."""

    spacing_m: float = 0.0005  # sample spacing (Artec EVA resolution 0.5 mm)
    noise_m: float = 0.0001  # range noise standard deviation along the normal
    view_count: int = 6  # viewpoints on a ring around the body (z axis)
    top_views: int = 2  # viewpoints above the body, looking down
    view_distance_m: float = 0.7  # distance of the viewpoints from the body centre
    view_elevation_rad: float = 0.35  # elevation of the ring above the body centre
    max_incidence_rad: float = 1.3  # ~75 deg: grazing surfaces return nothing
    hole_count: int = 4
    hole_radius_m: tuple = (0.005, 0.015)
    max_translation_m: float = 0.5  # random pose translation range, per axis +-
    seed: int | None = 0

    def __post_init__(self):
        if not self.spacing_m > 0:
            raise ValueError(f"spacing_m must be > 0, got {self.spacing_m}")
        if not self.noise_m >= 0:
            raise ValueError(f"noise_m must be >= 0, got {self.noise_m}")
        if self.view_count + self.top_views < 1:
            raise ValueError("the scanner needs at least one viewpoint")
        if not 0 < self.max_incidence_rad <= np.pi / 2:
            raise ValueError(f"max_incidence_rad must be in (0, pi/2], got {self.max_incidence_rad}")
        lo, hi = self.hole_radius_m
        if self.hole_count < 0 or not 0 <= lo <= hi:
            raise ValueError("hole_count >= 0 and 0 <= hole_radius_m[0] <= hole_radius_m[1] required")

    def for_request(self, spacing_m: float = 0.0, noise_m: float = -1.0, seed=None) -> ScannerConfig:
        """This config with a CaptureScan request's overrides: ``spacing_m`` 0 and
        ``noise_m`` < 0 mean "scanner default" (as in CaptureScan.srv)."""
        from dataclasses import replace

        if not (np.isfinite(spacing_m) and np.isfinite(noise_m)) or spacing_m < 0:
            raise ValueError(f"spacing_m must be >= 0 and finite, noise_m finite; got {spacing_m}, {noise_m}")
        if spacing_m > 0 and not REQUEST_SPACING_M[0] <= spacing_m <= REQUEST_SPACING_M[1]:
            raise ValueError(
                f"spacing_m {spacing_m:g} m outside [{REQUEST_SPACING_M[0]:g}, {REQUEST_SPACING_M[1]:g}] m "
                "(0 = scanner default)"
            )
        if noise_m > REQUEST_NOISE_MAX_M:
            raise ValueError(f"noise_m {noise_m:g} m above {REQUEST_NOISE_MAX_M:g} m: not a scanner's range noise")
        return replace(
            self,
            spacing_m=spacing_m if spacing_m > 0 else self.spacing_m,
            noise_m=noise_m if noise_m >= 0 else self.noise_m,
            seed=self.seed if seed is None else seed,
        )


#: spacing a capture request may ask for [m]: the scanner's resolution (0.5 mm) .. 5 cm
REQUEST_SPACING_M = (0.0005, 0.05)
#: largest range noise a capture request may ask for [m] (50x the Artec EVA's 0.1 mm)
REQUEST_NOISE_MAX_M = 0.005
#: a scan with fewer points is refused (nothing an evaluation could use)
MIN_SCAN_POINTS = 100


@dataclass
class SimulatedScan:
    """Points in the scanner frame and the pose that put them there."""

    points: np.ndarray  # (N, 3) [m], scanner frame
    pose: np.ndarray  # (4, 4): scan = pose * skin; scan -> skin is inv(pose)
    normals: np.ndarray  # (N, 3) true surface normals, scanner frame
    triangle: np.ndarray  # (N,) index of the triangle each point was sampled on
    sampled_count: int  # samples before visibility and holes
    hole_centres: np.ndarray  # (H, 3) centres of the removed discs, skin frame [m]
    hole_radii: np.ndarray  # (H,) their radii [m]


def viewpoints(centre_m, config: ScannerConfig) -> np.ndarray:
    """Scanner positions [m]: a ring around the z axis plus views from above."""
    c = np.asarray(centre_m, dtype=float)
    az = np.linspace(0.0, 2 * np.pi, config.view_count, endpoint=False)
    el = config.view_elevation_rad
    ring = np.stack([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.full_like(az, np.sin(el))], axis=1)
    taz = np.linspace(0.0, 2 * np.pi, config.top_views, endpoint=False) + np.pi / 4
    top = np.stack([0.3 * np.cos(taz), 0.3 * np.sin(taz), np.ones_like(taz)], axis=1)
    d = np.concatenate([ring, top])
    return c + config.view_distance_m * d / np.linalg.norm(d, axis=1, keepdims=True)


def sample_surface(vertices, faces, spacing_m: float, rng: np.random.Generator):
    """Uniform random surface samples, on average one per ``spacing_m^2`` of area.

    Returns ``(points (N, 3), normals (N, 3), triangle (N,))``.
    """
    tri = vertices[faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    cross = np.cross(e1, e2)
    area2 = np.linalg.norm(cross, axis=1)
    count = np.floor(0.5 * area2 / spacing_m**2 + rng.random(len(faces))).astype(np.int64)
    idx = np.repeat(np.arange(len(faces)), count)
    a, b = rng.random((2, len(idx)))
    flip = a + b > 1.0
    a[flip], b[flip] = 1.0 - a[flip], 1.0 - b[flip]
    points = tri[idx, 0] + a[:, None] * e1[idx] + b[:, None] * e2[idx]
    normals = cross[idx] / np.maximum(area2[idx], 1e-300)[:, None]
    return points, normals, idx


def visible(points, normals, vertices, faces, views, max_incidence_rad: float) -> np.ndarray:
    """Mask of points seen from at least one of ``views`` (facing and not occluded)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(vertices, dtype=np.float32)), o3d.core.Tensor(np.asarray(faces, dtype=np.uint32))
    )
    seen = np.zeros(len(points), dtype=bool)
    cos_max = np.cos(max_incidence_rad)
    for c in views:
        todo = ~seen
        d = c - points[todo]
        dist = np.linalg.norm(d, axis=1)
        d /= dist[:, None]
        facing = np.einsum("ij,ij->i", normals[todo], d) > cos_max
        cand = np.flatnonzero(todo)[facing]
        if len(cand) == 0:
            continue
        rays = np.concatenate([np.broadcast_to(c, (len(cand), 3)), -d[facing]], axis=1).astype(np.float32)
        hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        # The first hit must be the sample itself (to float32 precision of the scene).
        tol = 1e-5 + 1e-5 * dist[facing]
        seen[cand[hit >= dist[facing] - tol]] = True
    return seen


def random_pose(rng: np.random.Generator, max_translation_m: float) -> np.ndarray:
    """Rigid pose with rotation uniform on SO(3) and translation uniform in a cube."""
    R = Rotation.random(random_state=rng).as_matrix()
    return rigid_transform(R, rng.uniform(-max_translation_m, max_translation_m, 3))


def simulate_scan(
    vertices,
    faces,
    config: ScannerConfig | None = None,
    *,
    pose: np.ndarray | None = None,
    random_pose_on: bool = True,
    rng: np.random.Generator | None = None,
) -> SimulatedScan:
    """Scan the mesh ``(vertices [m], faces)``; see the module docstring for the model.

    ``pose`` (4x4) overrides the random pose; ``random_pose_on=False`` gives identity.
    ``rng`` overrides ``config.seed``.
    """
    config = config or ScannerConfig()
    v, f = check_mesh(vertices, faces, name="skin")
    rng = rng if rng is not None else np.random.default_rng(config.seed)
    expected = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum()
    expected /= config.spacing_m**2
    if expected > 2e7:
        raise ValueError(f"spacing_m = {config.spacing_m} m would sample {expected:.3g} points; too many (> 2e7)")
    points, normals, tri = sample_surface(v, f, config.spacing_m, rng)
    sampled = len(points)
    keep = visible(points, normals, v, f, viewpoints(v.mean(axis=0), config), config.max_incidence_rad)
    centres, radii = np.empty((0, 3)), np.empty(0)
    if config.hole_count and keep.any():
        centres = points[rng.choice(np.flatnonzero(keep), config.hole_count)]
        radii = rng.uniform(*config.hole_radius_m, config.hole_count)
        tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
        for c, r in zip(centres, radii):
            keep[tree.query_ball_point(c, r)] = False
    points, normals, tri = points[keep], normals[keep], tri[keep]
    if config.noise_m > 0:
        points = points + rng.normal(0.0, config.noise_m, len(points))[:, None] * normals
    if pose is None:
        pose = random_pose(rng, config.max_translation_m) if random_pose_on else np.eye(4)
    pose = np.asarray(pose, dtype=float)
    return SimulatedScan(
        points=transform_points(pose, points),
        pose=pose,
        normals=normals @ pose[:3, :3].T,
        triangle=tri,
        sampled_count=sampled,
        hole_centres=centres,
        hole_radii=radii,
    )
