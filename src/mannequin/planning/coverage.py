"""Coverage: which bodies of the population the robot can imitate (the paper's Table I).

Two criteria:

* ``dimension``: a body is covered in dimension k when its measurement m_k lies inside the
  robot's imitable range [lo_k, hi_k] (config ``imitable_ranges``, the paper's Table I); the
  coverage of k is the covered fraction, per sex, and "all" is the fraction covered in every
  dimension at once. This is how the paper states 50% (men) / 70% (women) for shoulder width.
* ``planned`` (when the predictor runs on the shoulder skin): a body is imitable when the
  plan, inside every limit, predicts a 95th-percentile skin error <= ``tolerance_m``.

Bodies come from ``mannequin.geometry.body.sample_population`` (seeded, both sexes) and are
measured with ``mannequin.geometry.measure.measure_all`` (~0.5 s a body).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .targets import imitable_ranges

#: The paper's coverage claims (Table I): dimension -> (men, women).
PAPER_COVERAGE = {
    "chest_circumference": (0.60, 0.80),
    "shoulder_width": (0.50, 0.70),
    "shoulder_thickness": (0.55, 0.70),
}
DIMENSIONS = ("neck_circumference", "chest_circumference", "shoulder_width", "shoulder_thickness",
              "arm_circumference", "shoulder_slope")


@dataclass
class Coverage:
    """Measurements of the sampled population and the coverage fractions."""

    sexes: list  # (N,)
    measurements: dict  # dimension -> (N,) values [m | rad], NaN where the measurement failed
    ranges: dict  # dimension -> (lo, hi)
    covered: dict = field(default_factory=dict)  # dimension -> (N,) bool
    planned_p95_m: np.ndarray | None = None  # (N,) when the planned criterion ran
    tolerance_m: float = math.nan
    failed: int = 0  # bodies whose measurement failed
    time_s: float = 0.0
    note: str = ""

    def fraction(self, dimension: str, sex: str) -> float:
        sel = np.asarray(self.sexes) == sex
        c = self.covered[dimension][sel]
        return float(c.mean()) if c.size else math.nan

    def stats(self, dimension: str, sex: str) -> tuple[float, float]:
        sel = np.asarray(self.sexes) == sex
        v = self.measurements[dimension][sel]
        v = v[np.isfinite(v)]
        return (float(v.mean()), float(v.std(ddof=1))) if v.size > 1 else (math.nan, math.nan)

    def to_dict(self) -> dict:
        return {"tolerance_m": self.tolerance_m, "failed": self.failed, "time_s": self.time_s, "note": self.note,
                "bodies": {"male": int(np.sum(np.asarray(self.sexes) == "male")),
                           "female": int(np.sum(np.asarray(self.sexes) == "female"))},
                "coverage": {k: {"male": self.fraction(k, "male"), "female": self.fraction(k, "female"),
                                 "range": list(self.ranges.get(k, (None, None))),
                                 "paper": list(PAPER_COVERAGE.get(k, (None, None)))} for k in self.covered}}


def population_measurements(n_per_sex: int, seed: int = 0):
    """(sexes (2n,), params list, meshes list, measurements dict of (2n,) arrays, failures)."""
    from mannequin.geometry.body import BodyModel, sample_population
    from mannequin.geometry.measure import measure_all

    if n_per_sex < 1:
        raise ValueError(f"bodies per sex must be >= 1, got {n_per_sex}")
    pop = sample_population(2 * int(n_per_sex), seed=seed)
    model = BodyModel()
    meas = {k: np.full(len(pop), np.nan) for k in DIMENSIONS}
    meshes, failed = [], 0
    for i, (_, params) in enumerate(pop):
        mesh = model.body(params)
        meshes.append(mesh)
        try:
            m = measure_all(mesh)
        except ValueError:
            failed += 1
            continue
        for k in DIMENSIONS:
            meas[k][i] = m[k]
    return [s for s, _ in pop], [p for _, p in pop], meshes, meas, failed


def dimension_coverage(sexes, measurements: dict, ranges: dict | None = None) -> dict:
    """dimension -> (N,) bool inside the range (NaN = not covered), plus 'all' (every dimension)."""
    ranges = ranges or imitable_ranges()
    covered = {}
    for k, v in measurements.items():
        lo, hi = ranges[k]
        covered[k] = np.isfinite(v) & (v >= lo) & (v <= hi)
    covered["all"] = np.logical_and.reduce([covered[k] for k in measurements])
    return covered


def coverage(n_per_sex: int = 50, seed: int = 0, model=None, tolerance_m: float = 0.005, log=None) -> Coverage:
    """Coverage of ``2 n_per_sex`` population bodies; ``model`` (a ShapeModel of the shoulder
    skin) adds the planned criterion."""
    t0 = time.perf_counter()
    sexes, params, meshes, meas, failed = population_measurements(n_per_sex, seed)
    ranges = imitable_ranges()
    cov = Coverage(sexes, meas, ranges, dimension_coverage(sexes, meas, ranges), failed=failed,
                   tolerance_m=float(tolerance_m))
    if model is not None:
        from .planner import LsqOptions, plan_lsq
        from .targets import target_from_mesh

        p95 = np.full(len(meshes), np.nan)
        for i, mesh in enumerate(meshes):
            try:
                pl = plan_lsq(model, target_from_mesh(mesh.vertices, mesh.faces, f"body {i}"),
                              LsqOptions(bar_candidates=("vented",), refine_iterations=1))
                p95[i] = pl.predicted.p95_m
            except ValueError as exc:
                if log:
                    log(f"body {i}: {exc}")
        cov.planned_p95_m = p95
        cov.covered["planned"] = np.isfinite(p95) & (p95 <= tolerance_m)
    cov.time_s = time.perf_counter() - t0
    return cov
