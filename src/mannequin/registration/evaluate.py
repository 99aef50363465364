"""One call from a raw scan to a trustworthy shape error: align, then measure.

Registration runs on voxel-downsampled clouds (speed; ``RegistrationConfig.voxel_m`` is
the fidelity knob), the error metrics on the *full* aligned scan (every point counts).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .align import PreparedTarget, Registration, RegistrationConfig, prepare_target, register, transform_points
from .io import check_points
from .metrics import REGION_NAMES, ErrorMetrics, save_heatmap, surface_errors


@dataclass
class Evaluation:
    """Registration plus error metrics of the aligned scan."""

    registration: Registration
    metrics: ErrorMetrics
    aligned_points: np.ndarray = field(repr=False)  # (N, 3) scan in the target frame [m]
    heatmap_path: str = ""
    time_s: float = 0.0  # wall time of the whole evaluation [s]
    timings: dict = field(default_factory=dict)

    @property
    def transform(self) -> np.ndarray:
        return self.registration.transform


def evaluate(
    scan_points,
    target_vertices=None,
    target_faces=None,
    target_region=None,
    *,
    config: RegistrationConfig | None = None,
    target: PreparedTarget | None = None,
    skip_global: bool = False,
    init: np.ndarray | None = None,
    heatmap_path: str | None = None,
    region_names=REGION_NAMES,
    workers: int = 2,
) -> Evaluation:
    """Align ``scan_points`` (N, 3) [m] to the target mesh and measure the error.

    ``target_region``: per target vertex, region names or codes into ``region_names``.
    ``target`` (from :func:`prepare_target`) replaces vertices/faces and skips the target
    preparation for repeated evaluations against the same mesh. ``skip_global`` trusts
    ``init`` (identity by default) and runs only the robust ICP. ``heatmap_path``: write
    a Fig. 7-like PNG there (not counted in ``timings['metrics']``).
    """
    t0 = time.perf_counter()
    scan = check_points(scan_points, "scan")
    if target is None:
        if target_vertices is None or target_faces is None:
            raise ValueError("evaluate needs target_vertices and target_faces, or a prepared target")
        target = prepare_target(target_vertices, target_faces, config)
    t_prep = time.perf_counter() - t0
    registration = register(scan, config=config, target=target, init=init, skip_global=skip_global, check=False)
    t = time.perf_counter()
    aligned = transform_points(registration.transform, scan)
    metrics = surface_errors(
        aligned,
        target_region=target_region,
        surface=target.surface,
        region_names=region_names,
        workers=workers,
        check=False,
    )
    timings = {"prepare_target": t_prep, "register": registration.timings["total"]}
    timings["metrics"] = time.perf_counter() - t
    evaluation = Evaluation(
        registration=registration,
        metrics=metrics,
        aligned_points=aligned,
        timings=timings,
    )
    if heatmap_path:
        t = time.perf_counter()
        write_heatmap(evaluation, heatmap_path)
        timings["heatmap"] = time.perf_counter() - t
    evaluation.time_s = time.perf_counter() - t0
    return evaluation


def write_heatmap(evaluation: Evaluation, path, vmax_m: float | None = None) -> str:
    """Fig. 7-like PNG of an evaluation's scan -> target errors; sets ``heatmap_path``."""
    m = evaluation.metrics
    evaluation.heatmap_path = save_heatmap(
        path,
        evaluation.aligned_points,
        m.distance_m,
        normals=m.normal,
        vmax_m=vmax_m,
        title=f"scan -> target: p95 {m.scan_to_target.p95_m * 1e3:.2f} mm, max {m.scan_to_target.max_m * 1e3:.2f} mm",
    )
    return evaluation.heatmap_path
