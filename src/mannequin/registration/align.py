"""Rigid registration of a scan onto a target surface: global, then robust local.

Plain ICP minimises ``sum_i || R p_i + t - q(i) ||`` over nearest-neighbour pairs
``q(i)``; it converges to the nearest local minimum, so it fails from a poor initial pose
(rotations beyond a few tens of degrees) and drifts on partial scans. This module does

1. **global coarse alignment**: both clouds are voxel-downsampled at ``voxel_m`` (the
   fidelity knob; automatic: the smaller of the scan's and the target's bounding-box
   diagonal / ``voxel_divisions``), FPFH features (Rusu et al. 2009) are matched, and
   RANSAC over 3-point correspondences proposes rigid transforms; the initial pose and
   up to ``global_restarts`` independent RANSAC runs are candidates,
2. each candidate is refined by a short point-to-plane ICP at the coarse voxel and
   scored by its fitness to the target's triangles (then RMSE); the best wins, and a
   candidate reaching ``early_accept_fitness`` ends the search (no more restarts),
3. **robust local refinement**: point-to-plane ICP, coarse to fine, with Tukey's
   biweight kernel ``rho(r) = k^2/6 (1 - (1 - (r/k)^2)^3)`` for ``|r| <= k`` (constant
   beyond), so that scan points without a counterpart on the target (partial scans,
   outliers, shape differences larger than ``k``) stop pulling.

The transform returned maps scan points onto the target: ``q = T[:3, :3] p + T[:3, 3]``.
Fitness is the fraction of (fine-voxel) scan points whose distance to the target's
triangles is within ``fitness_distance_m``; the inlier RMSE is the RMS of those
distances (point-to-surface, so it does not depend on how densely the target is sampled).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np
import open3d as o3d

from .io import check_mesh, check_points
from .metrics import TargetSurface

reg = o3d.pipelines.registration


@dataclass(frozen=True)
class RegistrationConfig:
    """Parameters of :func:`register`; lengths in metres (0 means "automatic")."""

    voxel_m: float = 0.0  # coarse voxel for features/RANSAC; 0 = min(target, scan) bbox diagonal / voxel_divisions
    voxel_divisions: float = 45.0
    fine_voxel_m: float = 0.0  # voxel of the final ICP; 0 = voxel_m / 4
    normal_radius_factor: float = 2.5  # normal estimation radius / voxel
    feature_radius_factor: float = 5.0  # FPFH radius / voxel
    feature_max_nn: int = 100  # neighbours per FPFH histogram (cost ~ linear in it)
    ransac_distance_factor: float = 1.5  # RANSAC inlier distance / voxel
    ransac_max_iterations: int = 100000
    ransac_confidence: float = 0.999
    global_restarts: int = 3  # at most this many independent RANSAC runs; the best after coarse ICP wins
    early_accept_fitness: float = 0.97  # a candidate this good (coarse fitness) ends the search; > 1: never
    accept_good_init: bool = False  # also let a good initial pose skip the global stage
    icp_iterations: int = 30  # per ICP scale
    icp_scales: tuple = (2.0, 1.0, 0.5)  # max correspondence distance / voxel_m, coarse to fine
    robust_kernel: str = "tukey"  # tukey | huber | none
    max_fine_points: int = 5000  # scan points used by the final ICP (random subset of the fine voxels)
    fitness_distance_m: float = 0.0  # 0 = last ICP scale distance
    trust_min_fitness: float = 0.9
    trust_max_inlier_rmse_m: float = 0.003
    seed: int = 0

    def __post_init__(self):
        for f in ("voxel_m", "fine_voxel_m", "fitness_distance_m", "trust_max_inlier_rmse_m"):
            if not getattr(self, f) >= 0.0:
                raise ValueError(f"RegistrationConfig.{f} must be >= 0, got {getattr(self, f)}")
        if self.voxel_divisions <= 1 or self.global_restarts < 1 or self.icp_iterations < 1:
            raise ValueError("RegistrationConfig: voxel_divisions > 1, global_restarts >= 1, icp_iterations >= 1")
        if not 0.0 <= self.trust_min_fitness <= 1.0:
            raise ValueError(f"RegistrationConfig.trust_min_fitness must be in [0, 1], got {self.trust_min_fitness}")
        if self.robust_kernel not in ("tukey", "huber", "none"):
            raise ValueError(f"RegistrationConfig.robust_kernel must be tukey|huber|none, got {self.robust_kernel!r}")
        if len(self.icp_scales) == 0 or min(self.icp_scales) <= 0:
            raise ValueError("RegistrationConfig.icp_scales must be positive numbers")

    @classmethod
    def from_dict(cls, values: dict) -> RegistrationConfig:
        """Build from a (YAML/ROS parameter) dict; unknown keys are an error."""
        names = {f.name for f in fields(cls)}
        unknown = set(values) - names
        if unknown:
            raise ValueError(f"unknown registration parameter(s): {', '.join(sorted(unknown))}")
        v = dict(values)
        if "icp_scales" in v:
            v["icp_scales"] = tuple(float(x) for x in v["icp_scales"])
        return cls(**v)

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class Registration:
    """Result of :func:`register` / :func:`plain_icp`."""

    transform: np.ndarray  # (4, 4) scan -> target
    fitness: float  # fraction of scan points with a target point within fitness_distance_m
    inlier_rmse_m: float  # RMS distance of those correspondences [m]
    trusted: bool  # fitness >= trust_min_fitness and inlier_rmse_m <= trust_max_inlier_rmse_m
    voxel_m: float
    fitness_distance_m: float
    method: str
    candidates: list = field(default_factory=list)  # (fitness, rmse) of each global candidate
    timings: dict = field(default_factory=dict)  # stage -> wall time [s]


@dataclass
class PreparedTarget:
    """Target surface samples reused across registrations (same mesh, same config)."""

    vertices: np.ndarray
    faces: np.ndarray
    voxel_m: float
    fine_voxel_m: float
    coarse: o3d.geometry.PointCloud  # voxel_m samples with outward normals
    fine: o3d.geometry.PointCloud  # fine_voxel_m samples with outward normals
    features: reg.Feature
    surface: TargetSurface  # exact point-to-triangle distances for fitness / RMSE
    finer: dict = field(default_factory=dict, repr=False)  # voxel step -> PreparedTarget (small scans)

    def at_voxel(self, voxel_m: float, config: RegistrationConfig) -> PreparedTarget:
        """This target prepared at a finer voxel (rounded down to a 2^(1/4) step, cached)."""
        step = int(np.floor(4.0 * np.log2(voxel_m)))
        if step not in self.finer:
            cfg = replace(config, voxel_m=float(2.0 ** (step / 4.0)), fine_voxel_m=0.0)
            self.finer[step] = prepare_target(self.vertices, self.faces, cfg)
        return self.finer[step]


def _auto_voxels(vertices: np.ndarray, config: RegistrationConfig) -> tuple[float, float]:
    diag = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    voxel = config.voxel_m or diag / config.voxel_divisions
    fine = config.fine_voxel_m or voxel / 4.0
    return voxel, fine


def _cloud(points: np.ndarray, normals: np.ndarray | None = None) -> o3d.geometry.PointCloud:
    c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))
    if normals is not None:
        c.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals, dtype=np.float64))
    return c


def _surface_samples(vertices, faces, spacing_m: float, rng: np.random.Generator):
    """Stratified surface samples about ``spacing_m`` apart, with the triangles' normals.

    Each triangle gets ``floor(area / spacing^2 + U)`` uniform samples (expected count
    proportional to area), then a voxel grid of ``spacing_m`` keeps one per cell.
    """
    tri = vertices[faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    cross = np.cross(e1, e2)
    area2 = np.linalg.norm(cross, axis=1)
    normal = cross / np.maximum(area2, 1e-300)[:, None]
    expected = 0.5 * area2 / spacing_m**2 * 2.0  # oversample 2x before voxel thinning
    if expected.sum() > 3e7:
        raise ValueError(
            f"target: a {spacing_m * 1e3:.3g} mm sampling of {0.5 * area2.sum():.3g} m^2 would need"
            f" {expected.sum():.3g} points; use a larger voxel_m"
        )
    count = np.floor(expected + rng.random(len(faces))).astype(np.int64)
    idx = np.repeat(np.arange(len(faces)), count)
    a, b = rng.random((2, len(idx)))
    flip = a + b > 1.0
    a[flip], b[flip] = 1.0 - a[flip], 1.0 - b[flip]
    pts = tri[idx, 0] + a[:, None] * e1[idx] + b[:, None] * e2[idx]
    pts = np.concatenate([pts, vertices])
    nrm = np.concatenate([normal[idx], _vertex_normals(vertices, faces, normal, area2)])
    cloud = _cloud(pts, nrm).voxel_down_sample(spacing_m)
    n = np.asarray(cloud.normals)
    cloud.normals = o3d.utility.Vector3dVector(n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None])
    return cloud


def _vertex_normals(vertices, faces, face_normal, weight):
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], face_normal * weight[:, None])
    return vn / np.maximum(np.linalg.norm(vn, axis=1), 1e-300)[:, None]


def _fpfh(cloud: o3d.geometry.PointCloud, voxel: float, config: RegistrationConfig) -> reg.Feature:
    # open3d's generated stub drops the default of ``indices`` (all points)
    return reg.compute_fpfh_feature(  # type: ignore[call-arg]
        cloud,
        o3d.geometry.KDTreeSearchParamHybrid(radius=config.feature_radius_factor * voxel, max_nn=config.feature_max_nn),
    )


def _orient_outward(cloud: o3d.geometry.PointCloud, voxel: float, config: RegistrationConfig) -> None:
    """Estimate normals and point them away from the cloud's centroid.

    Scans carry no normals, and FPFH depends on their sign; "away from the centroid" is
    the outward side for a body-like (star-shaped) surface, also for a one-sided scan
    whose centroid lies behind its surface.
    """
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=config.normal_radius_factor * voxel, max_nn=30))
    p = np.asarray(cloud.points)
    n = np.asarray(cloud.normals)
    sign = np.sign(np.einsum("ij,ij->i", n, p - p.mean(axis=0)))
    sign[sign == 0] = 1.0
    cloud.normals = o3d.utility.Vector3dVector(n * sign[:, None])


def prepare_target(vertices, faces, config: RegistrationConfig | None = None) -> PreparedTarget:
    """Sample, downsample and describe (FPFH) a target mesh once for many registrations."""
    config = config or RegistrationConfig()
    v, f = check_mesh(vertices, faces)
    voxel, fine = _auto_voxels(v, config)
    rng = np.random.default_rng(config.seed)
    fine_cloud = _surface_samples(v, f, fine, rng)
    coarse = fine_cloud.voxel_down_sample(voxel)
    # Voxel averaging shortens normals where they disagree; renormalise before FPFH.
    n = np.asarray(coarse.normals)
    coarse.normals = o3d.utility.Vector3dVector(n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None])
    return PreparedTarget(v, f, voxel, fine, coarse, fine_cloud, _fpfh(coarse, voxel, config), TargetSurface(v, f))


def _kernel(config: RegistrationConfig, k: float):
    if config.robust_kernel == "tukey":
        return reg.TukeyLoss(k=k)
    if config.robust_kernel == "huber":
        return reg.HuberLoss(k=k)
    return None


def _icp(source, target, distance, init, config, iterations):
    kernel = _kernel(config, distance)
    est = reg.TransformationEstimationPointToPlane(kernel) if kernel else reg.TransformationEstimationPointToPlane()
    return reg.registration_icp(
        source,
        target,
        distance,
        init,
        est,
        reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=iterations),
    )


def _check_scan_voxels(cloud: o3d.geometry.PointCloud, voxel_m: float) -> None:
    """Refuse a scan whose cloud, downsampled at voxel_m, has fewer than 4 points."""
    if len(cloud.points) < 4:
        raise ValueError(
            f"scan: only {len(cloud.points)} voxel(s) of {voxel_m * 1e3:.3g} mm; too small or too sparse to register"
        )


def register(
    scan_points,
    target_vertices=None,
    target_faces=None,
    config: RegistrationConfig | None = None,
    *,
    target: PreparedTarget | None = None,
    init: np.ndarray | None = None,
    skip_global: bool = False,
    check: bool = True,
) -> Registration:
    """Align ``scan_points`` (N, 3) [m] onto the target mesh; returns a :class:`Registration`.

    Give either ``target_vertices``/``target_faces`` or a ``target`` from
    :func:`prepare_target`. ``init`` (4x4) is an initial scan -> target guess (identity
    if None); with ``skip_global`` only the robust ICP from ``init`` runs. ``check=False``
    skips the input checks (for callers that already ran :func:`check_points`).
    """
    config = config or RegistrationConfig()
    t0 = time.perf_counter()
    timings = {}
    scan = check_points(scan_points, "scan") if check else np.asarray(scan_points, dtype=np.float64)
    if target is None:
        if target_vertices is None or target_faces is None:
            raise ValueError("register needs target_vertices and target_faces, or a prepared target")
        target = prepare_target(target_vertices, target_faces, config)
    if config.voxel_m == 0.0:
        # The automatic voxel follows the smaller of scan and target: a shoulder scan
        # against a whole-body target needs the shoulder's detail, not the body's.
        want = float(np.linalg.norm(scan.max(axis=0) - scan.min(axis=0))) / config.voxel_divisions
        want = max(want, target.voxel_m / 8.0)  # a speck of a scan must not blow up the target sampling
        if want < 0.5 * target.voxel_m:
            _check_scan_voxels(_cloud(scan).voxel_down_sample(want), want)  # before resampling the target
            target = target.at_voxel(want, config)
    timings["prepare_target"] = time.perf_counter() - t0
    init = np.eye(4) if init is None else _check_transform(init)
    voxel, fine = target.voxel_m, target.fine_voxel_m
    rng = np.random.default_rng(config.seed)

    t = time.perf_counter()
    full = _cloud(scan)
    fine_scan = full.voxel_down_sample(fine)
    coarse_scan = fine_scan.voxel_down_sample(voxel)
    _check_scan_voxels(coarse_scan, voxel)
    _orient_outward(coarse_scan, voxel, config)
    fine_scan = _thin(fine_scan, config.max_fine_points, rng)
    timings["prepare_scan"] = time.perf_counter() - t

    # Each candidate gets a short robust ICP at the coarse scale, then a score: fitness
    # to the target's triangles at the final ICP distance (then -RMSE). The initial pose is the first candidate; a
    # candidate scoring >= early_accept_fitness ends the global search early.
    coarse_distance = config.icp_scales[0] * voxel
    score_distance = config.icp_scales[-1] * voxel
    scored = []
    select_s = 0.0
    coarse_points = np.asarray(coarse_scan.points)

    def score(candidate, refine=True):
        nonlocal select_s
        ts = time.perf_counter()
        T = candidate
        if refine:
            r = _icp(coarse_scan, target.coarse, coarse_distance, candidate, config, config.icp_iterations)
            T = np.asarray(r.transformation)
        fitness, rmse = _fitness(coarse_points, T, target.surface, score_distance)
        scored.append((fitness, -rmse, T))
        select_s += time.perf_counter() - ts
        return fitness >= config.early_accept_fitness

    # An initial pose with few points near the target is not worth an ICP: score it as is.
    init_near = _fitness(coarse_points, init, target.surface, coarse_distance)[0] >= 0.5
    accepted = score(init, refine=init_near or skip_global) and not skip_global and config.accept_good_init
    if not skip_global and not accepted:
        t = time.perf_counter()
        scan_features = _fpfh(coarse_scan, voxel, config)
        timings["features"] = time.perf_counter() - t
        t = time.perf_counter()
        select_before = select_s
        dist = config.ransac_distance_factor * voxel
        for k in range(config.global_restarts):
            o3d.utility.random.seed(config.seed + k)
            # open3d warns on stdout (few mutual correspondences: outliers, partial scans), and
            # stdout is the CLI's JSON channel; the fitness scored below says whether it worked
            with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
                result = reg.registration_ransac_based_on_feature_matching(
                    coarse_scan,
                    target.coarse,
                    scan_features,
                    target.features,
                    True,
                    dist,
                    reg.TransformationEstimationPointToPoint(False),
                    3,
                    [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
                    reg.RANSACConvergenceCriteria(config.ransac_max_iterations, config.ransac_confidence),
                )
            if score(np.asarray(result.transformation)):
                break
        timings["global"] = time.perf_counter() - t - (select_s - select_before)
    timings["select"] = select_s
    best = max(range(len(scored)), key=lambda i: scored[i][:2])
    transform = scored[best][2]

    t = time.perf_counter()
    for scale in config.icp_scales[1:]:
        distance = scale * voxel
        r = _icp(fine_scan, target.fine, distance, transform, config, config.icp_iterations)
        transform = np.asarray(r.transformation)
    timings["refine"] = time.perf_counter() - t

    fit_dist = config.fitness_distance_m or config.icp_scales[-1] * voxel
    fitness, rmse = _fitness(np.asarray(fine_scan.points), transform, target.surface, fit_dist)
    timings["total"] = time.perf_counter() - t0
    return Registration(
        transform=transform,
        fitness=fitness,
        inlier_rmse_m=rmse,
        trusted=_trusted(fitness, rmse, config),
        voxel_m=voxel,
        fitness_distance_m=fit_dist,
        method="icp" if skip_global or len(scored) == 1 else "fpfh_ransac+robust_icp",
        candidates=[(float(s[0]), float(-s[1])) for s in scored],
        timings=timings,
    )


def plain_icp(
    scan_points,
    target_vertices,
    target_faces,
    config: RegistrationConfig | None = None,
    *,
    target: PreparedTarget | None = None,
    init: np.ndarray | None = None,
    max_correspondence_m: float | None = None,
    iterations: int = 50,
) -> Registration:
    """Plain open3d point-to-plane ICP from ``init`` (identity): the textbook baseline.

    Same fine-voxel clouds (same ``max_fine_points`` subset) and fitness definition as
    :func:`register`, no global stage,
    no robust kernel, one scale with ``max_correspondence_m`` (default: the coarsest
    ICP scale of ``config``).
    """
    config = config or RegistrationConfig()
    t0 = time.perf_counter()
    scan = check_points(scan_points, "scan")
    target = target or prepare_target(target_vertices, target_faces, config)
    init = np.eye(4) if init is None else _check_transform(init)
    rng = np.random.default_rng(config.seed)
    fine_scan = _thin(_cloud(scan).voxel_down_sample(target.fine_voxel_m), config.max_fine_points, rng)
    distance = max_correspondence_m or config.icp_scales[0] * target.voxel_m
    r = reg.registration_icp(
        fine_scan,
        target.fine,
        distance,
        init,
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=iterations),
    )
    fit_dist = config.fitness_distance_m or config.icp_scales[-1] * target.voxel_m
    transform = np.asarray(r.transformation)
    fitness, rmse = _fitness(np.asarray(fine_scan.points), transform, target.surface, fit_dist)
    return Registration(
        transform=transform,
        fitness=fitness,
        inlier_rmse_m=rmse,
        trusted=_trusted(fitness, rmse, config),
        voxel_m=target.voxel_m,
        fitness_distance_m=fit_dist,
        method="plain_icp",
        timings={"total": time.perf_counter() - t0},
    )


def _thin(cloud: o3d.geometry.PointCloud, n: int, rng: np.random.Generator) -> o3d.geometry.PointCloud:
    """Random subset of at most ``n`` points (ICP cost is linear in the point count)."""
    if len(cloud.points) <= n:
        return cloud
    return cloud.select_by_index(np.sort(rng.choice(len(cloud.points), n, replace=False)).tolist())


def _fitness(points, transform, surface: TargetSurface, distance_m: float) -> tuple[float, float]:
    """Fraction of points within ``distance_m`` of the surface after ``transform``, and
    the RMS distance of those inliers [m] (0 when there are none)."""
    d = surface.closest(transform_points(transform, points))["distance"]
    inl = d <= distance_m
    return float(inl.mean()), float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else 0.0


def _trusted(fitness: float, rmse: float, config: RegistrationConfig) -> bool:
    return bool(fitness >= config.trust_min_fitness and 0.0 < rmse <= config.trust_max_inlier_rmse_m)


def _check_transform(T) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"initial transform must be a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError("initial transform is not a rigid motion (rotation part not orthonormal)")
    return T


def rigid_transform(rotation, translation_m) -> np.ndarray:
    """4x4 homogeneous matrix from a 3x3 rotation and a translation [m]."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = translation_m
    return T


def transform_points(T, points) -> np.ndarray:
    """``R p + t`` for each row of ``points`` (N, 3).

    Written as three broadcast multiply-adds rather than a BLAS matmul: for (N, 3) x
    (3, 3) that is as fast single-threaded and does not wake BLAS threads that fight
    for the two shared cores.
    """
    T = np.asarray(T, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    R = T[:3, :3]
    return p[:, 0:1] * R[:, 0] + p[:, 1:2] * R[:, 1] + p[:, 2:3] * R[:, 2] + T[:3, 3]


def pose_error(estimate, truth, centre_m=None) -> tuple[float, float]:
    """Rotation angle [rad] and translation [m] of ``estimate @ inv(truth)``.

    The translation is measured at ``centre_m`` (default the origin): the distance
    between where the two transforms put that point, so that it does not depend on how
    far the body is from the frame origin.
    """
    D = np.asarray(estimate, dtype=float) @ np.linalg.inv(np.asarray(truth, dtype=float))
    angle = float(np.arccos(np.clip((np.trace(D[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
    c = np.zeros(3) if centre_m is None else np.asarray(centre_m, dtype=float)
    return angle, float(np.linalg.norm(D[:3, :3] @ c + D[:3, 3] - c))


__all__ = [
    "RegistrationConfig",
    "Registration",
    "PreparedTarget",
    "prepare_target",
    "register",
    "plain_icp",
    "rigid_transform",
    "transform_points",
    "pose_error",
]
