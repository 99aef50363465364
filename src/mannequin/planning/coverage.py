"""Coverage: which bodies of the population the robot can imitate (the paper's Table I).

Two criteria:

* ``dimension``: a body is covered in dimension k when its measurement m_k lies inside the
  robot's imitable range [lo_k, hi_k] (config ``imitable_ranges``, the paper's Table I); the
  coverage of k is the covered fraction, per sex, and "all" is the fraction covered in every
  dimension at once. This is how the paper states 50% (men) / 70% (women) for shoulder width.
* ``planned`` (when the predictor runs on the shoulder skin): a body is imitable when the
  plan, inside every limit, predicts a 95th-percentile skin error <= ``tolerance_m``.

Bodies come from ``mannequin.geometry.body.sample_population`` (seeded, both sexes) and are
measured with ``mannequin.geometry.measure.measure_all`` (~0.5 s a body), one task a body
(:func:`measure_body`, run by :func:`mannequin.sweep.run_per_body`: in process or on Dask
workers); a body that cannot be measured (or planned) is a failure of that body only.

**Derived ranges** (:func:`derive_ranges`, ``mannequin coverage --derive``): the paper's
Table I describes the paper's robot; this robot has its own rest skin, joint limits and
patches, so its ranges are measured on it: the skin predicted by the robot model (the
planner's, at ``laplacian`` by default: the level the planner refines its plans with, so
the ranges are what the planner itself can reach) at the rest pose, at every joint's lower
and upper limit, with each region's actuators (and the platforms) at their upper limit
alone, at seeded random corners of the joint box and at random points inside it; each predicted skin is carried onto
the average
body's mesh (:func:`skin_on_body`) and measured, and a dimension's range is the smallest to
the largest value measured. The result is written to ``config/imitable_ranges.yaml``;
:func:`mannequin.planning.targets.imitable_ranges` (the checks: measurement targets,
the planner's out-of-range warning, the dimension coverage) reads it, Table I stays beside
it for comparison.
"""

from __future__ import annotations

import functools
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
DIMENSIONS = (
    "neck_circumference",
    "chest_circumference",
    "shoulder_width",
    "shoulder_thickness",
    "arm_circumference",
    "shoulder_slope",
)


@dataclass
class Coverage:
    """Measurements of the sampled population and the coverage fractions."""

    sexes: list  # (N,)
    measurements: dict  # dimension -> (N,) values [m | rad], NaN where the measurement failed
    ranges: dict  # dimension -> (lo, hi)
    covered: dict = field(default_factory=dict)  # dimension -> (N,) bool
    planned_p95_m: np.ndarray | None = None  # (N,) when the planned criterion ran
    tolerance_m: float = math.nan
    failed: int = 0  # bodies whose measurement (or plan) failed
    failures: list = field(default_factory=list)  # (body index, message) of each failed body
    body_time_s: np.ndarray | None = None  # (N,) wall time of each body's task where it ran [s]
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
        return {
            "tolerance_m": self.tolerance_m,
            "failed": self.failed,
            "time_s": self.time_s,
            "note": self.note,
            "failures": [{"body": i, "sex": self.sexes[i], "error": e} for i, e in self.failures],
            "bodies": {
                "male": int(np.sum(np.asarray(self.sexes) == "male")),
                "female": int(np.sum(np.asarray(self.sexes) == "female")),
            },
            "coverage": {
                k: {
                    "male": self.fraction(k, "male"),
                    "female": self.fraction(k, "female"),
                    "range": list(self.ranges.get(k, (None, None))),
                    "paper": list(PAPER_COVERAGE.get(k, (None, None))),
                }
                for k in self.covered
            },
        }


@functools.lru_cache(maxsize=1)
def _body_model():
    """The body model, built once per process (a sweep's worker keeps it for its bodies)."""
    from mannequin.geometry.body import BodyModel

    return BodyModel()


def measure_body(params: dict, planned: str | None = None) -> dict:
    """One population body: ``{"measurements": dimension -> value [m | rad], "p95_m": the
    predicted 95th-percentile skin error of its plan [m] (NaN without ``planned``)}``.

    ``planned``: the fidelity of the shoulder-skin robot model that plans the body (the
    ``planned`` criterion; the model is built once per process). Raises ValueError when the
    body cannot be measured or planned (the message says which)."""
    from mannequin.geometry.measure import measure_all

    mesh = _body_model().body(params)
    try:
        m = measure_all(mesh)
    except ValueError as exc:
        raise ValueError(f"not measurable: {exc}") from exc
    out = {"measurements": {k: float(m[k]) for k in DIMENSIONS}, "p95_m": math.nan}
    if planned is not None:
        from .model import cached_robot_model
        from .planner import LsqOptions, plan_lsq
        from .targets import target_from_mesh

        try:
            pl = plan_lsq(
                cached_robot_model("skin", planned),
                target_from_mesh(mesh.vertices, mesh.faces, "body"),
                LsqOptions(bar_candidates=("vented",), refine_iterations=1),
            )
        except ValueError as exc:
            raise ValueError(f"not planned: {exc}") from exc
        out["p95_m"] = float(pl.predicted.p95_m)
    return out


def dimension_coverage(sexes, measurements: dict, ranges: dict | None = None) -> dict:
    """dimension -> (N,) bool inside the range (NaN = not covered), plus 'all' (every dimension)."""
    ranges = ranges or imitable_ranges()
    covered = {}
    for k, v in measurements.items():
        lo, hi = ranges[k]
        covered[k] = np.isfinite(v) & (v >= lo) & (v <= hi)
    covered["all"] = np.logical_and.reduce([covered[k] for k in measurements])
    return covered


def coverage(
    n_per_sex: int = 50,
    seed: int = 0,
    planned: str | None = None,
    tolerance_m: float = 0.005,
    *,
    population: list | None = None,
    workers: int | None = 1,
    scheduler: str | None = None,
    progress: bool = False,
) -> Coverage:
    """Coverage of ``2 n_per_sex`` seeded population bodies (or of ``population``, a list of
    ``(sex, params)``). ``planned``: also plan every body on the shoulder skin with the robot
    model at this fidelity (the planned criterion). The bodies are measured (and planned) by
    :func:`mannequin.sweep.run_per_body` (``workers``, ``scheduler``, ``progress`` as there);
    a body that fails has NaN measurements, is covered nowhere and is listed in ``failures``."""
    from mannequin.sweep import failures, run_per_body

    t0 = time.perf_counter()
    if population is None:
        from mannequin.geometry.body import sample_population

        if n_per_sex < 1:
            raise ValueError(f"bodies per sex must be >= 1, got {n_per_sex}")
        population = sample_population(2 * int(n_per_sex), seed=seed)
    results = run_per_body(
        functools.partial(measure_body, planned=planned),
        [p for _, p in population],
        workers=workers,
        scheduler=scheduler,
        progress=progress,
        label="coverage",
    )
    sexes = [s for s, _ in population]
    meas = {k: np.array([r.value["measurements"][k] if r.ok else math.nan for r in results]) for k in DIMENSIONS}
    ranges = imitable_ranges()
    failed = failures(results)
    cov = Coverage(
        sexes,
        meas,
        ranges,
        dimension_coverage(sexes, meas, ranges),
        failed=len(failed),
        failures=failed,
        tolerance_m=float(tolerance_m),
        body_time_s=np.array([r.time_s for r in results]),
    )
    if planned is not None:
        p95 = np.array([r.value["p95_m"] if r.ok else math.nan for r in results])
        cov.planned_p95_m = p95
        cov.covered["planned"] = np.isfinite(p95) & (p95 <= tolerance_m)
    cov.time_s = time.perf_counter() - t0
    return cov


# ----------------------------------------------------------------------------- derived ranges


def skin_on_body(skin_rest: np.ndarray, skin_now: np.ndarray, skin_faces: np.ndarray, body_rest: np.ndarray):
    """The average body's vertices moved as the skin moved: each body vertex follows the
    point of the rest skin closest to it (same triangle, same barycentrics on the deformed
    skin) and keeps its offset from it. Where the skin does not reach (its cuts), the body
    moves with the nearest skin edge."""
    import trimesh

    from mannequin.registration.metrics import TargetSurface

    c = TargetSurface(skin_rest, skin_faces).closest(body_rest)
    tri = skin_faces[c["triangle"]]
    bary = trimesh.triangles.points_to_barycentric(skin_rest[tri], c["points"])
    moved = np.einsum("ik,ikc->ic", bary, skin_now[tri])
    return moved + (body_rest - c["points"])


def rest_pose(model) -> np.ndarray:
    """The robot's rest joint positions (config/robot.yaml) in ``model``'s joint order."""
    from mannequin.geometry.robot import load_robot

    robot = load_robot()
    rest_of = dict(zip([a.name for a in robot.actuators] + [s.name for s in robot.steppers], robot.rest_positions))
    return np.array([rest_of[n] for n in model.joint_names])


def rest_skin(model) -> np.ndarray:
    """The skin ``model`` predicts at the rest pose: the shape that is the average body (its
    linear response's ``b`` is the skin at zero strokes, not at rest). Cached in ``model.meta``."""
    if "rest_skin" not in model.meta:
        model.meta["rest_skin"] = np.asarray(model.predict(rest_pose(model), np.zeros(len(model.bar_names))))
    return model.meta["rest_skin"]


def range_samples(
    lower: np.ndarray, upper: np.ndarray, groups: dict, rest: np.ndarray, corners: int, seed: int = 0, inside: int = 0
) -> list[tuple[str, np.ndarray]]:
    """Named joint vectors of :func:`derive_ranges`: rest, all lower, all upper, each group
    alone at its upper limit (``groups``: name -> joint indices), ``corners`` random corners
    and ``inside`` uniform random points of the joint box (a measurement is not monotonic in
    the joints: its landmarks move, so its extremes need not lie at a corner)."""
    out = [("rest", np.clip(rest, lower, upper)), ("lower", lower.copy()), ("upper", upper.copy())]
    for name, idx in groups.items():
        q = lower.copy()
        q[idx] = upper[idx]
        out.append((f"{name} up", q))
    rng = np.random.default_rng(seed)
    for k in range(corners):
        out.append((f"corner {k}", np.where(rng.random(len(lower)) < 0.5, lower, upper)))
    for k in range(inside):
        out.append((f"inside {k}", lower + rng.random(len(lower)) * (upper - lower)))
    return out


@dataclass
class DerivedRanges:
    """Imitable ranges measured on this robot (see the module docstring)."""

    ranges: dict  # dimension -> (lo, hi) [m | rad]
    rest: dict  # the rest pose's measurements
    samples: int
    measured: int
    fidelity: str
    notes: list = field(default_factory=list)
    time_s: float = 0.0

    def to_yaml(self) -> str:
        import yaml

        from .targets import TABLE_I_RANGES

        head = (
            "# Imitable ranges of THIS robot, derived by `mannequin coverage --derive`\n"
            "# (mannequin.planning.coverage.derive_ranges): the skin predicted at the rest pose, at the joint\n"
            "# limits, with each region's actuators at their upper limit, at random corners of the joint box and\n"
            "# at random points inside it,\n"
            "# carried onto the average body and measured; a range is the smallest to the largest value measured.\n"
            "# The checks (measurement targets, the planner's out-of-range warning, coverage) use these ranges;\n"
            "# table_i is the paper's Table I (its robot), kept for comparison. Metres; shoulder_slope radians.\n"
            "# Regenerate after `mannequin design` or a change of the predictor.\n"
        )
        doc = {
            "derived_by": "mannequin coverage --derive",
            "fidelity": self.fidelity,
            "samples": self.samples,
            "measured": self.measured,
            "imitable_ranges": {k: [round(float(lo), 6), round(float(hi), 6)] for k, (lo, hi) in self.ranges.items()},
            "rest_measurements": {k: round(float(v), 6) for k, v in self.rest.items()},
            "table_i": {k: [round(float(lo), 6), round(float(hi), 6)] for k, (lo, hi) in TABLE_I_RANGES.items()},
            "notes": list(self.notes),
        }
        return head + yaml.safe_dump(doc, sort_keys=False, width=110, default_flow_style=None)


def derive_ranges(
    model=None, *, fidelity: str = "laplacian", corners: int = 16, inside: int = 32, seed: int = 0, log=None
) -> DerivedRanges:
    """This robot's imitable ranges (see the module docstring); ``model`` a ShapeModel of
    the shoulder skin (default: the planner's robot model at ``fidelity``)."""
    import trimesh

    from mannequin.geometry.measure import measure_all
    from mannequin.geometry.robot import load_robot
    from mannequin.geometry.skin import average_body

    from .model import robot_model

    t0 = time.perf_counter()
    model = model or robot_model({"scene": "skin"}, fidelity=fidelity)
    robot = load_robot()
    names = list(model.joint_names)
    groups: dict = {}
    for a in robot.actuators:
        groups.setdefault(a.region or "other", []).append(names.index(a.name))
    groups["platforms"] = [names.index(s.name) for s in robot.steppers]
    rest_q = rest_pose(model)
    body = average_body()
    body_rest, body_faces = np.asarray(body.vertices), np.asarray(body.faces)
    bars = np.zeros(len(model.bar_names))
    skin_rest = rest_skin(model)
    values: dict[str, list[float]] = {k: [] for k in DIMENSIONS}
    rest, notes, measured = {}, [], 0
    samples = range_samples(np.asarray(model.lower_m), np.asarray(model.upper_m), groups, rest_q, corners, seed, inside)
    for name, q in samples:
        x = skin_on_body(skin_rest, model.predict(q, bars), model.faces, body_rest)
        try:
            m = measure_all(trimesh.Trimesh(x, body_faces, process=False))
        except ValueError as exc:
            notes.append(f"{name}: not measured ({exc})")
            continue
        measured += 1
        if name == "rest":
            rest = m
        for k in DIMENSIONS:
            values[k].append(m[k])
        if log:
            log(
                f"{name}: "
                + ", ".join(f"{k} {m[k] * (180 / math.pi if k == 'shoulder_slope' else 1e3):.1f}" for k in DIMENSIONS)
            )
    if not measured:
        raise ValueError("no predicted skin could be measured: " + "; ".join(notes))
    ranges = {k: (float(min(v)), float(max(v))) for k, v in values.items()}
    return DerivedRanges(ranges, rest, len(samples), measured, fidelity, notes, time.perf_counter() - t0)
