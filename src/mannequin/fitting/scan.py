"""A user's scan in the body model's topology: rigid alignment, parameter fit, non-rigid refinement.

The design (``mannequin.design.pipeline``) and the imitation targets need vertex
correspondence with :class:`mannequin.geometry.body.BodyModel`.  :func:`fit_scan`
turns a scan (an ``(N, 3)`` point cloud in metres, any pose; or a PLY/OBJ/STL file
through :func:`fit_scan_file`) into a mesh of the model's topology, in metres and in
the model's frame ``mannequin_base``, in three steps:

0. **Input** (:func:`fit_scan_file`): the file's units (m | mm) and up axis (z | y)
   are applied first (:func:`scan_to_base`); a mesh file is sampled on its faces by
   area, ``mesh_spacing_m`` apart (:func:`sample_mesh_surface`), so a coarse export
   (vertices centimetres apart) is as dense as a scan and every part of the surface
   weighs by its area.  The result says what was fitted (``FitResult.scan``).
1. **Rigid alignment** with :func:`mannequin.registration.register` (FPFH + RANSAC,
   then robust ICP) of the scan onto the reference body of each sex.  Both
   registrations are screened by a short parameter fit (step 2) and the lower robust
   cost chooses the template: fit quality, not registration fitness (a whole-body
   scan registers about as well onto either sex's upper body).  The input checks are
   those of :mod:`mannequin.registration.io` (empty, NaN/inf, degenerate, a bounding
   box over 5 m = millimetres), plus a lower size bound here (an upper body spans at
   least ``MIN_SCAN_EXTENT_M``).
2. **Parameter fit**: ``scipy.optimize.least_squares`` (trust-region reflective,
   bounds: macro phenotypes in [0, 1], age in [2/3, 1], local targets in [-1, 1],
   pose free) over
   ``theta`` = the phenotype parameters (``FIT_PARAMS``: gender, age, muscle,
   weight, height, proportions and the 12 measure targets of ``LOCAL_PARAMS``) and
   a rigid pose ``(omega, t)`` (rotation vector about the points' centroid ``c``,
   translation) of the aligned scan points ``q_i``::

       min  sum_i rho( n_i . (R(omega)(q_i - c) + c + t - s_i(theta)) )
            + sum_k (PRIOR_M (theta_k - theta0_k))^2

   ``s_i`` is the closest point of the model surface ``X(theta)`` to the moved
   point, ``n_i`` the normal of its triangle (the residual is the signed
   point-to-surface distance), ``rho`` a robust loss (Cauchy, scale
   ``loss_scale_m``: redescending, so outliers inside the body do not pull the
   surface in; holes only remove residuals).  The Jacobian is analytic in the pose
   and uses the model's vertex derivatives ``dX/dtheta`` (one-sided differences of
   the macro blend, exact between its anchors; the local targets' deltas) at
   fixed closest-point barycentrics.  Scan points whose closest point lies on the
   model's open boundary (neck, arm and torso cuts) belong to parts the model does
   not have (head, forearms, hips) and are left out.  The pose is solved first
   alone (with the local targets free from a poor pose, they absorb its error: a
   local minimum), then everything, ``rounds`` times with the boundary trimming
   renewed.  The macro blend has kinks (muscle and weight anchors at 0.5) that the
   solver rarely crosses the right way, so there is one start in each cell of
   ``start_cells`` (muscle, weight), each screened by a short solve
   (``screen_nfev``); the lowest robust cost of the same points is solved to the end.
3. **Non-rigid refinement** (optional, ``refine_iterations`` > 0): the template
   vertices ``x`` move off the model's span, regularised by the uniform Laplacian
   ``L`` of the template (:func:`mannequin.physics.laplacian.uniform_laplacian`)::

       min_x ||L x - L x_fit||^2 + w^2 sum_i c_i ||x_i - y_i||^2,
       (L^T L + w^2 C) x = L^T L x_fit + w^2 C y,

   with ``y_i = x_i + o_i n_i``: the vertex moved along its normal by ``o_i``, the
   mean signed point-to-surface distance of the scan points whose closest points
   lie on its triangles (barycentric and Cauchy weights, :func:`surface_offsets`:
   unbiased where mesh and scan agree), ``c_i`` = 1 where enough scan points are
   (holes keep the fitted shape).  Repeated ``refine_iterations`` times (the
   normals and correspondences move); the topology never changes.

:class:`FitResult` holds the fitted mesh, the parameters, the sex (from the fitted
gender), the scan -> model transform and the residuals: mean / p95 / max
point-to-surface distance [m] of the inliers (the fitted subset of scan points, less
those beyond the model's boundary and those farther than ``outlier_distance_m`` from
the final mesh) to the final mesh and to the model at the fitted parameters.

**Trust** is judged on the region the robot imitates (:func:`judge_region`): every
scan point whose closest point on the fitted mesh is inside the model's region counts,
with no outlier cut (a fit off by centimetres on the torso must show), and the fitted
region must be covered by the scan.  Calibration (``trust_max_p95_m`` 3 mm,
``trust_min_coverage`` 0.85), measured on a whole-body scan (a coarse 16k-vertex mesh with
0.3 mm noise, sampled at 2.5 mm): the true body has a region p95 of 0.43 mm and 100 %
coverage (the fits of the tests: 0.4-1.2 mm), eleven other population bodies put where
it is 8-37 mm (coverage 0.18-0.98), the true body moved by 2 / 5 / 10 mm 2.2 / 5.1 /
10.0 mm: the threshold lets the noise through and flags a fit 5 mm off.

Repeatable: the subsets are drawn with ``seed``, the registration's RANSAC runs are
seeded and the least-squares solves are deterministic, so two runs on the same scan
give the same parameters and flag.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import trimesh
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from mannequin.geometry.body import (
    DEFAULTS,
    LOCAL_PARAMS,
    MACRO_PARAMS,
    SEXES,
    BodyModel,
    reference_params,
)
from mannequin.geometry.skin import boundary_edges
from mannequin.registration.metrics import ErrorStats

FIT_PARAMS = MACRO_PARAMS + LOCAL_PARAMS
"""Phenotype and measure-target parameters fitted (race stays at the reference, Asian:
the three race weights are normalised to sum 1, one of them would be redundant)."""
MIN_SCAN_EXTENT_M = 0.15
"""An upper-body scan spans more than this (bounding-box diagonal); less means wrong units."""
MIN_SCAN_POINTS = 200
PRIOR_M = 1e-4
"""Prior residual per unit parameter change [m]: a unit change of a local target moves the
surface by ~1 cm over thousands of points, so this only acts where the data say nothing."""
FD_STEP = 1e-3


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Parameters of :func:`fit_scan`; lengths in metres."""

    voxel_m: float = 0.004  # scan voxel grid before fitting (evenly spread points)
    max_points: int = 2000  # scan points in the parameter fit (random subset of the voxels)
    loss: str = "cauchy"  # scipy least_squares loss: linear | soft_l1 | huber | cauchy | arctan
    loss_scale_m: float = 0.002  # residual where the robust loss stops being quadratic (Cauchy: logarithmic)
    rounds: int = 2  # boundary trimming + least-squares solves
    start_cells: tuple = ((0.35, 0.35), (0.65, 0.65), (0.35, 0.65), (0.65, 0.35))  # (muscle, weight) starts
    screen_nfev: int = 15  # function evaluations per solve when screening the starts
    max_nfev: int = 40  # function evaluations per least-squares solve
    ftol: float = 1e-6  # least_squares: relative cost change that ends a solve
    xtol: float = 1e-6  # least_squares: relative step that ends a solve
    boundary_tol_m: float = 1e-4  # a closest point this near the open boundary is "on" it
    refine_iterations: int = 4  # non-rigid refinement steps; 0 = parametric fit only
    refine_weight: float = 1.0  # w: data against Laplacian (both in metres per vertex)
    refine_min_points: float = 2.0  # barycentric weight of scan points a vertex needs for a target (holes)
    refine_max_offset_m: float = 0.02  # larger offsets are outliers, not shape
    outlier_distance_m: float = 0.005  # scan points farther from the fitted mesh are outliers (not in residuals)
    trust_max_p95_m: float = 0.003  # trusted when the imitated region's p95 residual is below this ...
    trust_min_coverage: float = 0.85  # ... and this fraction of the fitted region's area has scan points near it
    coverage_distance_m: float = 0.01  # a fitted vertex is covered when a scan point lies this near
    mesh_spacing_m: float = 0.0025  # a mesh scan is sampled on its faces at this spacing (by area)
    seed: int = 0

    def __post_init__(self):
        for name in (
            "voxel_m",
            "loss_scale_m",
            "refine_max_offset_m",
            "trust_max_p95_m",
            "outlier_distance_m",
            "boundary_tol_m",
            "coverage_distance_m",
            "mesh_spacing_m",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"FitConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.max_points < MIN_SCAN_POINTS or self.rounds < 1 or self.max_nfev < 1 or not self.start_cells:
            raise ValueError(
                f"FitConfig: max_points >= {MIN_SCAN_POINTS}, rounds >= 1, max_nfev >= 1, start_cells "
                "not empty required"
            )
        if self.refine_iterations < 0 or self.refine_weight <= 0 or not self.refine_min_points > 0:
            raise ValueError("FitConfig: refine_iterations >= 0, refine_weight > 0, refine_min_points > 0 required")
        if self.loss not in ("linear", "soft_l1", "huber", "cauchy", "arctan"):
            raise ValueError(f"FitConfig.loss must be a scipy least_squares loss, got {self.loss!r}")


@dataclasses.dataclass
class FitResult:
    """A scan fitted by :func:`fit_scan` (metres, frame ``mannequin_base``, model topology)."""

    vertices_m: np.ndarray  # (n, 3) final mesh (refined if refinement ran)
    faces: np.ndarray  # (m, 3) the body model's faces
    parametric_vertices_m: np.ndarray  # (n, 3) the model at the fitted parameters
    params: dict  # fitted body parameters (BodyModel mapping)
    sex: str  # from the fitted gender: female when gender >= 0.5 (the model's female anchor is 1)
    template: str  # the sex whose reference body the winning registration and start used
    transform: np.ndarray  # (4, 4) scan frame (as given: units, up axis) -> mannequin_base [m]
    residuals: ErrorStats  # point-to-surface distances of the used scan points [m], final mesh
    parametric_residuals: ErrorStats  # the same for the model at the fitted parameters
    region_residuals: ErrorStats  # distances of every scan point in the imitated region (no outlier cut) [m]
    region_coverage: float  # fraction of the fitted region's area with a scan point within coverage_distance_m
    inlier_fraction: float  # scan points used (not beyond the model's boundary, not outliers)
    registration_fitness: float
    trusted: bool  # judged on the imitated region: region p95 and coverage (FitConfig.trust_*)
    message: str
    scan: dict = dataclasses.field(default_factory=dict)  # what was fitted: kind, counts, sampling, units, up
    candidates: list = dataclasses.field(default_factory=list)  # (template, muscle, weight, robust cost) screened

    def mesh(self) -> trimesh.Trimesh:
        return trimesh.Trimesh(self.vertices_m, self.faces, process=False)

    def to_dict(self) -> dict:
        """Plain data (no vertex arrays) for JSON output."""
        return {
            "params": dict(self.params),
            "sex": self.sex,
            "template": self.template,
            "transform": np.asarray(self.transform).tolist(),
            "residuals": dataclasses.asdict(self.residuals),
            "parametric_residuals": dataclasses.asdict(self.parametric_residuals),
            "region_residuals": dataclasses.asdict(self.region_residuals),
            "region_coverage": self.region_coverage,
            "inlier_fraction": self.inlier_fraction,
            "registration_fitness": self.registration_fitness,
            "trusted": self.trusted,
            "message": self.message,
            "scan": dict(self.scan),
            "candidates": [list(c) for c in self.candidates],
            "vertex_count": int(len(self.vertices_m)),
            "face_count": int(len(self.faces)),
        }


def sex_of(params: dict) -> str:
    """The sex of fitted body parameters: the model's gender runs from male (0) to female (1)."""
    return "female" if float(params.get("gender", DEFAULTS["gender"])) >= 0.5 else "male"


# --------------------------------------------------------------------------- input
def check_scan(points) -> np.ndarray:
    """The registration module's checks plus a body-size check; returns (N, 3) float64 [m]."""
    from mannequin.registration.io import check_points

    p = check_points(points, "scan", min_points=MIN_SCAN_POINTS, allow_planar=False)
    extent = float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))
    if extent < MIN_SCAN_EXTENT_M:
        raise ValueError(
            f"scan: bounding-box diagonal {extent:.4g} m is below {MIN_SCAN_EXTENT_M} m, too small "
            "for an upper body; is it an upper body, and are its units the ones given?"
        )
    return p


UNITS = {"m": 1.0, "mm": 1e-3}
UP_AXES = ("z", "y")


def scan_to_base(units: str = "m", up: str = "z") -> np.ndarray:
    """4x4 linear map from a scan's frame to metres, z up: ``units`` (m | mm) scale it,
    ``up`` y rotates a Y-up export (x right, y up, z forward, as MakeHuman and many
    scanner tools write) onto REP 103 (x forward, y left, z up): ``(x, y, z) -> (z, x, y)``.
    The rotation about the new up axis is left to the registration."""
    if units not in UNITS:
        raise ValueError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
    if up not in UP_AXES:
        raise ValueError(f"up must be one of {', '.join(UP_AXES)}, got {up!r}")
    R = np.eye(3) if up == "z" else np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    T = np.eye(4)
    T[:3, :3] = UNITS[units] * R
    return T


def sample_mesh_surface(vertices, faces, spacing_m: float, seed: int = 0) -> np.ndarray:
    """Points on a mesh's faces, one per ``spacing_m**2`` of area on average (a face gets
    ``floor(area / spacing^2 + u)`` uniform samples, ``u`` uniform, seeded), plus the
    vertices themselves: a coarse mesh becomes a scan as dense as a scanner's, so every
    part of the surface weighs by its area, not by how finely it was triangulated."""
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    rng = np.random.default_rng(seed)
    tri = v[f]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    expected = area.sum() / spacing_m**2
    if expected > 5e6:
        raise ValueError(
            f"scan mesh: {area.sum():.3g} m^2 sampled at {spacing_m * 1e3:g} mm would be "
            f"{expected:.3g} points; is it in metres (or give its units)?"
        )
    count = np.floor(area / spacing_m**2 + rng.random(len(f))).astype(np.int64)
    idx = np.repeat(np.arange(len(f)), count)
    a, b = rng.random((2, len(idx)))
    flip = a + b > 1.0
    a[flip], b[flip] = 1.0 - a[flip], 1.0 - b[flip]
    return np.concatenate([tri[idx, 0] + a[:, None] * e1[idx] + b[:, None] * e2[idx], v])


def load_scan(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray | None]:
    """``(points or vertices (N, 3), faces (M, 3) or None)`` of a scan file, unscaled: a
    PLY/OBJ/STL/OFF mesh keeps its faces (so it can be sampled by area), a PLY/PCD/XYZ
    cloud has none."""
    from mannequin.registration.io import load_mesh, load_points

    suffix = os.path.splitext(os.fspath(path))[1].lower()
    if suffix in (".ply", ".obj", ".stl", ".off"):
        try:
            v, f = load_mesh(path, check=False)
            return v, f
        except ValueError as exc:
            if "no triangles" not in str(exc) and suffix != ".ply":
                raise
    return load_points(path, check=False), None


def _subsample(points: np.ndarray, voxel_m: float, n: int, rng) -> np.ndarray:
    """Voxel-grid representatives (one point per occupied ``voxel_m`` cell), at most ``n`` of them."""
    keys = np.floor((points - points.min(axis=0)) / voxel_m).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    sel = np.sort(first)
    if len(sel) > n:
        sel = np.sort(rng.choice(sel, n, replace=False))
    return points[sel]


# --------------------------------------------------------------------------- 1. rigid
def align_scan(scan: np.ndarray, model: BodyModel, config: FitConfig) -> list[tuple[np.ndarray, str, float]]:
    """Register the scan onto each sex's reference body: ``[(transform, sex, fitness)]``, best first."""
    from mannequin.registration import RegistrationConfig, register

    out = []
    for sex in SEXES:  # (register keeps open3d's RANSAC warnings off stdout, the CLI's JSON channel)
        template = model.vertices(reference_params(sex))
        r = register(scan, template, model.faces, RegistrationConfig(seed=config.seed), check=False)
        # open3d's multi-threaded sums make the transform repeatable to ~1e-15 only, and the
        # fit's stopping rules can grow that to 1e-6 (a parameter at its bound barely moves
        # the cost); rounded to 1e-9 (m, and rotation entries) every run starts the same
        out.append((r.fitness, -r.inlier_rmse_m, np.round(r.transform, 9), sex))
    out.sort(key=lambda c: c[:2], reverse=True)
    return [(T, sex, float(f)) for f, _, T, sex in out]


# --------------------------------------------------------------------------- 2. parameters
def _bounds():
    lo = np.array([2.0 / 3.0 if k == "age" else (0.0 if k in MACRO_PARAMS else -1.0) for k in FIT_PARAMS])
    return lo, np.ones(len(FIT_PARAMS))


class _ParametricProblem:
    """Residuals and Jacobian of the parameter + pose fit (see the module docstring)."""

    def __init__(self, model: BodyModel, points: np.ndarray, fixed: dict, theta0: np.ndarray):
        self.model, self.q, self.fixed, self.theta0 = model, points, fixed, theta0
        self.c = points.mean(axis=0)
        self.lo, self.hi = _bounds()
        self.keep = np.ones(len(points), dtype=bool)
        self._cache_x = None

    def params(self, theta) -> dict:
        return {**self.fixed, **{k: float(v) for k, v in zip(FIT_PARAMS, np.clip(theta, self.lo, self.hi))}}

    def moved(self, x) -> np.ndarray:
        R = Rotation.from_rotvec(x[-6:-3]).as_matrix()
        return (self.q - self.c) @ R.T + self.c + x[-3:]

    def _closest(self, x):
        if self._cache_x is not None and np.array_equal(x, self._cache_x):
            return self._cache
        from mannequin.registration.metrics import TargetSurface

        verts = self.model.vertices(self.params(x[:-6]))
        p = self.moved(x)
        c = TargetSurface(verts, self.model.faces).closest(p)
        tri = self.model.faces[c["triangle"]]
        bary = trimesh.triangles.points_to_barycentric(verts[tri], c["points"])
        self._cache_x, self._cache = x.copy(), (verts, p, c, tri, bary)
        return self._cache

    def on_boundary(self, x, tol_m: float) -> np.ndarray:
        verts, _, _, tri, bary = self._closest(x)
        return beyond_boundary(verts, self.model.faces, tri, bary, tol_m)

    def fun(self, x) -> np.ndarray:
        _, p, c, _, _ = self._closest(x)
        r = np.einsum("ij,ij->i", c["normal"], p - c["points"])
        return np.concatenate([np.where(self.keep, r, 0.0), PRIOR_M * (x[:-6] - self.theta0)])

    def jac(self, x) -> np.ndarray:
        _, p, c, tri, bary = self._closest(x)
        n = c["normal"]
        nt = len(FIT_PARAMS)
        J = np.zeros((len(p) + nt, nt + 6))
        # surface: d s_i / d theta_k = sum_b bary_ib dX_k[tri_ib]
        dX = self._vertex_derivatives(x[:-6])  # (nt, V, 3)
        ds = np.einsum("ib,kibc->kic", bary, dX[:, tri])  # (nt, M, 3)
        J[: len(p), :nt] = -np.einsum("ic,kic->ik", n, ds)
        # pose: d/d omega of R(omega) v at omega = [dR/domega_j v]; central differences (3 x 2 cheap rotations)
        v = self.q - self.c
        w = x[-6:-3]
        h = 1e-6
        for j in range(3):
            e = np.zeros(3)
            e[j] = h
            Rp, Rm = (Rotation.from_rotvec(w + s * e).as_matrix() for s in (1.0, -1.0))
            J[: len(p), nt + j] = np.einsum("ic,ic->i", n, v @ ((Rp - Rm) / (2 * h)).T)
        J[: len(p), nt + 3 :] = n
        J[: len(p)] *= self.keep[:, None]
        J[len(p) :, :nt] = PRIOR_M * np.eye(nt)
        return J

    def _vertex_derivatives(self, theta) -> np.ndarray:
        """(nt, V, 3) vertex derivatives: one-sided finite differences of the macro blend
        (steps stay inside the bounds; exact between anchors) and, for a local target
        ``s``, its delta ``D+`` (``s >= 0``) or ``-D-`` (``s < 0``), both less their
        bottom-loop mean (the frame origin moves with the body)."""
        theta = np.clip(theta, self.lo, self.hi)
        nm = len(MACRO_PARAMS)
        step = np.where(theta[:nm] + FD_STEP <= self.hi[:nm], FD_STEP, -FD_STEP)
        probes = [self.params(theta + step[k] * np.eye(len(theta))[k]) for k in range(nm)]
        X = self.model.vertices([self.params(theta)] + probes)
        d_local = self.model.data.local_deltas_m  # (L, 2, V, 3): decr, incr
        s = theta[nm:]
        dl = np.where((s >= 0.0)[:, None, None], d_local[:, 1], -d_local[:, 0])
        dl = dl - dl[:, self.model.data.bottom_loop].mean(axis=1, keepdims=True)
        return np.concatenate([(X[1:] - X[0]) / step[:, None, None], dl])


def beyond_boundary(verts, faces, tri, bary, tol_m: float) -> np.ndarray:
    """Mask of closest points (corners ``tri`` (N, 3), barycentrics ``bary``) that lie on
    an open-boundary edge or vertex of the mesh: the scan point is beyond the model's region.
    (A triangle that touches the boundary at one corner only has no boundary edge, yet a
    closest point at that corner is on the boundary.)"""
    edges = boundary_edges(faces)
    on_border = np.zeros(len(verts), dtype=bool)
    on_border[edges.ravel()] = True
    out = np.zeros(len(tri), dtype=bool)
    area = trimesh.triangles.area(verts[tri])
    point = np.einsum("ik,ikc->ic", bary, verts[tri])
    for k in range(3):  # the edge opposite corner k; distance from it = bary_k * height
        a, b = tri[:, (k + 1) % 3], tri[:, (k + 2) % 3]
        height = 2.0 * area / np.maximum(np.linalg.norm(verts[a] - verts[b], axis=1), 1e-12)
        near = bary[:, k] * height < tol_m
        out |= near & _rows_in(np.sort(np.stack([a, b], axis=1), axis=1), edges)
        out |= on_border[tri[:, k]] & (np.linalg.norm(point - verts[tri[:, k]], axis=1) < tol_m)
    return out


def _rows_in(rows: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Mask of the (N, 2) integer ``rows`` that occur in the (K, 2) ``table``."""
    if len(table) == 0:
        return np.zeros(len(rows), dtype=bool)
    base = int(max(rows.max(), table.max())) + 1
    return np.isin(rows[:, 0] * base + rows[:, 1], table[:, 0] * base + table[:, 1])


@dataclasses.dataclass
class _Fit:
    """One parameter fit: the body parameters, the pose after the alignment, the points
    kept (not beyond the boundary), the solver's vector and the robust cost of all points."""

    start: dict
    params: dict
    pose: np.ndarray
    keep: np.ndarray
    x: np.ndarray
    cost: float


def fit_parameters(
    model: BodyModel,
    points: np.ndarray,
    start: dict,
    config: FitConfig,
    *,
    x0: np.ndarray | None = None,
    rounds: int | None = None,
    max_nfev: int | None = None,
) -> _Fit:
    """Least-squares fit of ``FIT_PARAMS`` and a pose to ``points`` (already roughly aligned).

    From ``start`` (pose first, then everything ``rounds`` times), or continued from a
    previous fit's ``x0`` (everything only).  The returned ``cost`` is the Cauchy cost
    ``sum min(log(1 + (d / loss_scale_m)^2), cap)`` of all points' distances ``d``, ``cap``
    that of ``outlier_distance_m``, which is also what a point beyond the model's boundary
    costs: fits of the same points compare, whatever pose or template they came from (a
    pose that puts more of the scan beyond the boundary gains nothing by it)."""
    theta0 = np.array([start.get(k, DEFAULTS[k]) for k in FIT_PARAMS])
    fixed = {k: v for k, v in start.items() if k not in FIT_PARAMS}
    prob = _ParametricProblem(model, points, fixed, theta0)
    lo = np.concatenate([prob.lo, np.full(6, -np.inf)])
    hi = np.concatenate([prob.hi, np.full(6, np.inf)])
    nfev = max_nfev or config.max_nfev

    def solve(x, active):
        def full(a):
            xf = x.copy()
            xf[active] = a
            return xf

        sol = least_squares(
            lambda a: prob.fun(full(a)),
            x[active],
            jac=lambda a: prob.jac(full(a))[:, active],
            bounds=(lo[active], hi[active]),
            loss=config.loss,
            f_scale=config.loss_scale_m,
            x_scale="jac",
            max_nfev=nfev,
            method="trf",
            ftol=config.ftol,
            xtol=config.xtol,
        )
        return full(sol.x)

    # the pose first: fitting the local targets from a poor pose lets them absorb the pose
    # error (a local minimum); a macro-only stage in between is worse (the macros then
    # stand in for the local targets and cross the hat functions' kinks at 0.5)
    everything = np.ones(len(FIT_PARAMS) + 6, dtype=bool)
    stages = [everything] * (rounds or config.rounds)
    if x0 is None:
        x = np.concatenate([theta0, np.zeros(6)])
        stages = [~np.r_[everything[:-6], np.zeros(6, dtype=bool)]] + stages
    else:
        x = np.asarray(x0, dtype=float).copy()
    for active in stages:
        prob.keep = ~prob.on_boundary(x, config.boundary_tol_m)
        x = solve(x, active)
    prob.keep = ~prob.on_boundary(x, config.boundary_tol_m)
    R = Rotation.from_rotvec(x[-6:-3]).as_matrix()
    pose = np.eye(4)
    pose[:3, :3] = R
    pose[:3, 3] = prob.c + x[-3:] - R @ prob.c
    params = prob.params(x[:-6])
    d = _distances(model.vertices(params), model.faces, prob.moved(x))
    cap = np.log1p((config.outlier_distance_m / config.loss_scale_m) ** 2)
    rho = np.minimum(np.log1p((d / config.loss_scale_m) ** 2), cap)
    cost = float(np.sum(np.where(prob.keep, rho, cap)))
    return _Fit(start, params, pose, prob.keep, x, cost)


# --------------------------------------------------------------------------- 3. refinement
def surface_offsets(vertices, faces, points, config: FitConfig):
    """Per-vertex mean signed distance of the scan points to the mesh, and where it is known.

    Each point's signed distance ``d_j = n . (p_j - s_j)`` to its closest surface point
    ``s_j`` is shared among that triangle's corners by the barycentric weights ``b_j``:
    ``o_i = sum_j b_ji d_j / sum_j b_ji``.  Unbiased where mesh and scan agree (a distance
    to the vertex's tangent plane would be biased inwards by the curvature).  Points
    beyond the boundary or farther than ``refine_max_offset_m`` are left out; a vertex
    whose weight sum is below ``refine_min_points`` (a hole) gets no offset.
    """
    from mannequin.registration.metrics import TargetSurface

    c = TargetSurface(vertices, faces).closest(points)
    tri = faces[c["triangle"]]
    bary = trimesh.triangles.points_to_barycentric(vertices[tri], c["points"])
    d = c["signed"]
    use = (np.abs(d) <= config.refine_max_offset_m) & ~beyond_boundary(
        vertices, faces, tri, bary, config.boundary_tol_m
    )
    n = len(vertices)
    robust = 1.0 / (1.0 + (d / config.loss_scale_m) ** 2)  # Cauchy weights, as the parameter fit's loss
    count, wsum, dsum = np.zeros(n), np.zeros(n), np.zeros(n)
    for k in range(3):
        t, b = tri[use, k], bary[use, k]
        count += np.bincount(t, weights=b, minlength=n)
        wsum += np.bincount(t, weights=b * robust[use], minlength=n)
        dsum += np.bincount(t, weights=b * robust[use] * d[use], minlength=n)
    known = count >= config.refine_min_points
    return np.where(known, dsum / np.maximum(wsum, 1e-300), 0.0), known


def refine_vertices(vertices, faces, points, config: FitConfig) -> np.ndarray:
    """Laplacian-regularised non-rigid refinement of ``vertices`` towards ``points`` (see module docstring)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from mannequin.geometry.skin import face_incidence, vertex_normals
    from mannequin.physics.laplacian import edges_from_cells, uniform_laplacian

    x0 = np.asarray(vertices, dtype=float)
    L = uniform_laplacian(len(x0), edges_from_cells(faces))
    LtL = (L.T @ L).tocsc()
    rhs0 = LtL @ x0
    w2 = config.refine_weight**2
    x = x0.copy()
    incidence = face_incidence(faces, len(x0))
    for _ in range(config.refine_iterations):
        offset, known = surface_offsets(x, faces, points, config)
        target = x + offset[:, None] * vertex_normals(x, faces, incidence)
        C = sp.diags(known * w2)
        solve = spla.factorized((LtL + C).tocsc())
        rhs = rhs0 + C @ target
        x = np.stack([solve(rhs[:, k]) for k in range(3)], axis=1)
    return x


# --------------------------------------------------------------------------- entry points
def _distances(vertices, faces, points) -> np.ndarray:
    from mannequin.registration.metrics import TargetSurface

    return TargetSurface(vertices, faces).closest(points)["distance"]


def judge_region(vertices, faces, points, config: FitConfig) -> tuple[ErrorStats, float, bool, str]:
    """How well a mesh of the model's topology fits scan ``points`` on the imitated region.

    The robot imitates the model's region (neck, shoulders, chest, back, upper arms), so
    the scan points whose closest point on ``(vertices, faces)`` lies beyond its open
    boundary (head, forearms, hips: parts the robot does not have) do not count, and no
    other point is dropped: a fit that is off by centimetres shows in the p95 instead of
    being cut away as outliers. Coverage is the other direction: the fraction of the
    mesh's area (vertex areas) within ``coverage_distance_m`` of a scan point, so a mesh
    that went where the scan has no data (a wrong pose, a partial scan) shows too.
    Returns ``(region distance stats, coverage, trusted, reason)``.
    """
    from scipy.spatial import cKDTree

    from mannequin.registration.metrics import TargetSurface

    v = np.asarray(vertices, dtype=float)
    c = TargetSurface(v, faces).closest(points)
    tri = faces[c["triangle"]]
    bary = trimesh.triangles.points_to_barycentric(v[tri], c["points"])
    inside = ~beyond_boundary(v, faces, tri, bary, config.boundary_tol_m)
    stats = ErrorStats.of(c["distance"][inside])
    near, _ = cKDTree(np.asarray(points, dtype=float)).query(v, distance_upper_bound=config.coverage_distance_m)
    area = np.zeros(len(v))
    face_area = trimesh.triangles.area(v[faces])
    for k in range(3):
        area += np.bincount(faces[:, k], weights=face_area / 3.0, minlength=len(v))
    coverage = float(area[np.isfinite(near)].sum() / area.sum())
    reasons = []
    if not stats.count or not stats.p95_m <= config.trust_max_p95_m:
        reasons.append(
            f"p95 {stats.p95_m * 1e3:.2f} mm on the imitated region is above "
            f"{config.trust_max_p95_m * 1e3:g} mm: the fitted body is not the scanned one there"
        )
    if coverage < config.trust_min_coverage:
        reasons.append(
            f"only {coverage:.0%} of the imitated region has scan points within "
            f"{config.coverage_distance_m * 1e3:g} mm (at least {config.trust_min_coverage:.0%} needed): "
            "the scan misses that part of the body, or the fit is not where the scan is"
        )
    return stats, coverage, not reasons, "; ".join(reasons)


def fit_scan(
    points,
    config: FitConfig | None = None,
    *,
    model: BodyModel | None = None,
    init: np.ndarray | None = None,
    start: dict | None = None,
    scan_info: dict | None = None,
) -> FitResult:
    """Fit the body model to a scan ``points`` (N, 3) [m] in any pose; see the module docstring.

    ``init`` (4x4, scan -> ``mannequin_base``) skips the global registration (the scan is
    already roughly aligned, e.g. a scan of the robot in its own frame); ``start`` gives
    the first parameters (default: the reference body of each registered template with
    gender 0.5, so that the fit is free to go either way). Without ``init`` the scan is
    registered onto both sexes' reference bodies and every start of both is screened:
    the template is chosen by the robust cost of the fit, not by the registration alone.
    Every step is seeded (``config.seed``) or deterministic, so two runs on the same
    scan agree. ``scan_info`` (what the points are: counts, sampling, units) is kept in
    the result.
    """
    config = config or FitConfig()
    model = model or BodyModel()
    scan = check_scan(points)
    rng = np.random.default_rng(config.seed)
    if init is None:
        aligned = align_scan(scan, model, config)
    else:
        T0 = np.asarray(init, dtype=float)
        if T0.shape != (4, 4) or not np.all(np.isfinite(T0)):
            raise ValueError(f"init must be a finite 4x4 transform, got shape {T0.shape}")
        aligned = [(T0, sex_of(start or {"gender": 0.0}), float("nan"))]
    from mannequin.registration import transform_points

    dense_s = _subsample(scan, config.voxel_m / 2.0, 20 * config.max_points, rng)
    sub_s = _subsample(dense_s, config.voxel_m, config.max_points, rng)
    # the template: each registration (one per sex's reference body) is screened by a short
    # fit from the first start, and the lower robust cost of the same scan points wins; then
    # one start in each other cell of the muscle x weight hat functions (kinks at 0.5): the
    # blend is multilinear inside a cell and the fit rarely crosses a kink the right way, so
    # each start is screened briefly and the lowest cost is fitted to the end
    screened = []

    def screen(T0, template, fitness, cell):
        sub = transform_points(T0, sub_s)
        f = fit_parameters(model, sub, cell, config, rounds=1, max_nfev=config.screen_nfev)
        screened.append((f.cost, len(screened), f, T0, template, fitness, sub))

    def cells(template):
        base = dict(start) if start else {**reference_params(template), "gender": 0.5}
        return [base] if start else [{**base, "muscle": m, "weight": w} for m, w in config.start_cells]

    for T0, template, fitness in aligned:
        screen(T0, template, fitness, cells(template)[0])
    _, _, _, T0, template, fitness, _ = min(screened, key=lambda c: c[:2])
    for cell in cells(template)[1:]:
        screen(T0, template, fitness, cell)
    cost, _, first, T0, template, fitness, sub = min(screened, key=lambda c: c[:2])
    candidates = [
        (t, c.start.get("muscle", DEFAULTS["muscle"]), c.start.get("weight", DEFAULTS["weight"]), k)
        for k, _, c, _, t, _, _ in screened
    ]
    final = fit_parameters(model, sub, first.start, config, x0=first.x)
    params, pose, keep = final.params, final.pose, final.keep
    T = pose @ T0
    sub_m = transform_points(pose, sub)
    dense_m = transform_points(T, dense_s)
    xp = model.vertices(params)
    d_par = _distances(xp, model.faces, sub_m)
    x = xp
    if config.refine_iterations:
        near = _distances(xp, model.faces, dense_m) <= config.refine_max_offset_m
        x = refine_vertices(xp, model.faces, dense_m[near], config)
    d = _distances(x, model.faces, sub_m)
    # inliers: not beyond the model's boundary and within outlier_distance_m of the final
    # mesh; both meshes' residuals are over this same set
    used = keep & (d <= config.outlier_distance_m)
    res, res_par = ErrorStats.of(d[used]), ErrorStats.of(d_par[used])
    inliers = float(used.mean())
    region, coverage, trusted, why = judge_region(x, model.faces, dense_m, config)
    sex = sex_of(params)
    info = dict(scan_info or {"kind": "points", "points": int(len(scan))})
    what = (
        f"{info['points']} points sampled on the {info['faces']} faces of a {info['vertices']}-vertex mesh "
        f"({info['spacing_m'] * 1e3:g} mm)"
        if info.get("kind") == "mesh"
        else f"{len(scan)} scan points"
    )
    message = (
        f"fitted {what}, {sex} (gender {params['gender']:.2f}, {template} template): imitated region p95 "
        f"{region.p95_m * 1e3:.2f} mm over {region.count} points, {coverage:.0%} covered"
        + ("" if trusted else f"; NOT trusted: {why}")
    )
    return FitResult(
        vertices_m=x,
        faces=model.faces,
        parametric_vertices_m=xp,
        params=params,
        sex=sex,
        template=template,
        transform=T,
        residuals=res,
        parametric_residuals=res_par,
        region_residuals=region,
        region_coverage=coverage,
        inlier_fraction=inliers,
        registration_fitness=float(fitness),
        trusted=trusted,
        message=message,
        scan=info,
        candidates=candidates,
    )


def fit_scan_file(
    path: str | os.PathLike, config: FitConfig | None = None, *, units: str = "m", up: str = "z", **kwargs
) -> FitResult:
    """:func:`fit_scan` of a scan file: a PLY/PCD/XYZ cloud, or a PLY/OBJ/STL/OFF mesh whose
    faces are sampled by area every ``config.mesh_spacing_m`` (:func:`sample_mesh_surface`).
    ``units`` (m | mm) and ``up`` (z | y) say how the file is written (:func:`scan_to_base`);
    the result's transform maps the file's own coordinates to ``mannequin_base``."""
    config = config or FitConfig()
    S = scan_to_base(units, up)
    v, f = load_scan(path)
    v = np.asarray(v, dtype=float) @ S[:3, :3].T
    info = {"kind": "points", "points": int(len(v)), "units": units, "up": up}
    if f is not None and len(f):
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{path}: mesh vertices contain NaN or inf")
        if units == "m" and float(np.ptp(v, axis=0).max()) > 5.0:
            raise ValueError(
                f"{path}: extent {float(np.ptp(v, axis=0).max()):.1f} m is too large for a body in "
                "metres: it looks like millimetres (give --units mm)"
            )
        pts = sample_mesh_surface(v, f, config.mesh_spacing_m, config.seed)
        info = {
            "kind": "mesh",
            "vertices": int(len(v)),
            "faces": int(len(f)),
            "points": int(len(pts)),
            "spacing_m": config.mesh_spacing_m,
            "units": units,
            "up": up,
        }
        v = pts
    r = fit_scan(v, config, scan_info=info, **kwargs)  # fit_scan checks the points (check_scan)
    r.transform = r.transform @ S
    return r
