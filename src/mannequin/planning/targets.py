"""Target bodies for the planner: a mesh file (metres, frame mannequin_base) or body measurements.

Everything here runs *before* anything moves, and refuses a bad target with a ValueError that
names the problem: a missing or empty file, NaN vertices, a mesh in millimetres (extent above
a few metres), a mesh that is not where the robot is (not in mannequin_base), measurements
with unknown names, non-finite values, or values outside the robot's imitable ranges.

The imitable ranges the checks use are THIS robot's, derived from its rest skin, joint limits
and predicted shapes (``config/imitable_ranges.yaml``, written by ``mannequin coverage
--derive``: :func:`mannequin.planning.coverage.derive_ranges`); the paper's Table I
(``TABLE_I_RANGES``, the paper's robot) is kept beside them for comparison and stands in only
where no derived file exists. ``imitable_ranges.<name>`` in config/shape_commander.yaml
overrides one range. A mesh target outside the ranges is planned all the same, with a
warning that names the measurements and by how much (:func:`range_warnings`).

Measurements become a body through the body model (``mannequin.geometry.body.BodyModel``):
the phenotype parameters are fitted so that the garment measurements of the model body
(``mannequin.geometry.measure.measure_all``) match the asked ones, by Gauss-Newton on a
finite-difference Jacobian with box-bounded steps (scipy.optimize.lsq_linear), residuals
scaled by the width of each imitable range so millimetres and radians weigh alike.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

#: Table I of the paper: the paper's robot's imitable ranges [m] (slope [rad]), for comparison.
TABLE_I_RANGES = {
    "neck_circumference": (0.310, 0.420),
    "chest_circumference": (0.810, 1.040),
    "shoulder_width": (0.320, 0.460),
    "shoulder_thickness": (0.190, 0.230),
    "arm_circumference": (0.285, 0.350),
    "shoulder_slope": (0.0, math.radians(35.0)),
}

#: Body-model parameters fitted to measurements, with their bounds.
FIT_PARAMS = {
    "gender": (0.0, 1.0),
    "weight": (0.0, 1.0),
    "muscle": (0.0, 1.0),
    "shoulder_dist": (-1.0, 1.0),
    "neck_circ": (-1.0, 1.0),
    "upperarm_circ": (-1.0, 1.0),
    "bust_circ": (-1.0, 1.0),
    "torso_depth": (-1.0, 1.0),
    "torso_vshape": (-1.0, 1.0),
    "deltoid": (-1.0, 1.0),
}


@dataclass
class Target:
    """A target surface (vertices [m], faces) in mannequin_base, and where it came from."""

    vertices: np.ndarray
    faces: np.ndarray
    source: str
    measurements: dict = field(default_factory=dict)  # asked measurements, when made from them
    body_params: dict = field(default_factory=dict)  # body-model parameters, when known
    fitted_measurements: dict = field(default_factory=dict)  # measurements of the fitted body
    fit_error_rel: float = float("nan")  # worst |m - m*| / range width of the fitted body
    measured: dict = field(default_factory=dict)  # measurements of a mesh target (measure_target)
    warnings: list = field(default_factory=list)  # outside the imitable ranges, by how much (measure_target)


DERIVED_RANGES_FILE = "imitable_ranges.yaml"


def derived_ranges() -> dict[str, tuple[float, float]] | None:
    """This robot's derived ranges (config/imitable_ranges.yaml), None when the file is absent."""
    import yaml

    from mannequin.config import config_dir

    path = config_dir() / DERIVED_RANGES_FILE
    if not path.is_file():
        return None
    doc = yaml.safe_load(path.read_text()) or {}
    got = doc.get("imitable_ranges") or {}
    missing = [k for k in TABLE_I_RANGES if k not in got]
    if missing:
        raise ValueError(f"{path}: imitable_ranges lacks {missing}; regenerate it with `mannequin coverage --derive`")
    return {k: (float(got[k][0]), float(got[k][1])) for k in TABLE_I_RANGES}


def ranges_source() -> str:
    """Which ranges :func:`imitable_ranges` returns, in words."""
    return (
        "this robot's derived ranges (config/imitable_ranges.yaml)"
        if derived_ranges() is not None
        else "the paper's Table I (no config/imitable_ranges.yaml: run `mannequin coverage --derive`)"
    )


def imitable_ranges() -> dict[str, tuple[float, float]]:
    """The ranges the checks use: this robot's derived ones (:func:`derived_ranges`), Table I
    where none were derived, each overridden by ``imitable_ranges.<name>`` in
    config/shape_commander.yaml when set there."""
    out = dict(derived_ranges() or TABLE_I_RANGES)
    try:
        from mannequin.config import node_parameters

        params = node_parameters("shape_commander.yaml", "shape_commander")
    except (FileNotFoundError, ValueError):
        return out
    for k in TABLE_I_RANGES:
        v = params.get(f"imitable_ranges.{k}", (params.get("imitable_ranges") or {}).get(k))
        if v is not None:
            lo, hi = (float(x) for x in v)
            out[k] = (lo, hi)
    return out


def check_measurements(measurements: Mapping[str, float], ranges=None) -> dict[str, float]:
    """Validated measurements (SI); ValueError for unknown names, NaN, or outside the ranges."""
    ranges = ranges or imitable_ranges()
    if not measurements:
        raise ValueError("no measurements given")
    out = {}
    problems = []
    for k, v in measurements.items():
        if k not in ranges:
            raise ValueError(f"unknown measurement {k!r}; known: {', '.join(ranges)}")
        v = float(v)
        if not math.isfinite(v):
            raise ValueError(f"measurement {k} is not finite ({v})")
        lo, hi = ranges[k]
        if not lo - 1e-12 <= v <= hi + 1e-12:
            unit, s = _unit(k)
            problems.append(f"{k} = {v * s:.1f} {unit} outside the imitable range [{lo * s:.1f}, {hi * s:.1f}] {unit}")
        out[k] = v
    if problems:
        hint = (
            " (lengths are in metres: 0.40, not 400)" if any(out[k] > 10 for k in out if k != "shoulder_slope") else ""
        )
        raise ValueError("target out of the robot's range: " + "; ".join(problems) + hint)
    return out


def _unit(k: str) -> tuple[str, float]:
    return ("deg", 180 / math.pi) if k == "shoulder_slope" else ("mm", 1e3)


def out_of_range(measurements: Mapping[str, float], ranges=None) -> dict[str, float]:
    """Signed distance [m | rad] outside its range of each measurement that is outside
    (negative: below the lower end, positive: above the upper end)."""
    ranges = ranges or imitable_ranges()
    out = {}
    for k, v in measurements.items():
        if k not in ranges or not math.isfinite(v):
            continue
        lo, hi = ranges[k]
        if v < lo:
            out[k] = v - lo
        elif v > hi:
            out[k] = v - hi
    return out


def range_warnings(measurements: Mapping[str, float], ranges=None) -> list[str]:
    """One sentence per measurement outside the imitable ranges: which, its value, by how much."""
    ranges = ranges or imitable_ranges()
    out = []
    for k, d in out_of_range(measurements, ranges).items():
        unit, s = _unit(k)
        lo, hi = ranges[k]
        out.append(
            f"{k} {measurements[k] * s:.1f} {unit} is {abs(d) * s:.1f} {unit} "
            f"{'below' if d < 0 else 'above'} the imitable range [{lo * s:.1f}, {hi * s:.1f}] {unit}"
        )
    return out


def measure_target(target: Target, ranges=None, skin_rest_m=None) -> list[str]:
    """Measure a mesh target and return its out-of-range warnings; sets ``target.measured``
    and ``target.warnings``. A body mesh (e.g. from ``mannequin fit-scan``) is measured as it
    is; a mesh in the robot skin's topology (``skin_rest_m``: the skin at the rest pose,
    :func:`mannequin.planning.coverage.rest_skin`, same vertex count and order) is carried
    onto the average body first
    (:func:`mannequin.planning.coverage.skin_on_body`), as the derived ranges were measured.
    A mesh that cannot be measured gets a warning saying so (the ranges were not checked)."""
    from mannequin.geometry.measure import measure_all

    try:
        if skin_rest_m is not None and len(skin_rest_m) == len(target.vertices):
            from mannequin.geometry.skin import average_body

            from .coverage import skin_on_body

            body = average_body()
            v = skin_on_body(
                np.asarray(skin_rest_m),
                np.asarray(target.vertices),
                np.asarray(target.faces),
                np.asarray(body.vertices),
            )
            target.measured = measure_all((v, np.asarray(body.faces)))
        else:
            target.measured = measure_all((target.vertices, target.faces))
    except ValueError as exc:
        target.warnings = [f"target not measured ({exc}): its imitable ranges were not checked"]
        return target.warnings
    target.warnings = range_warnings(target.measured, ranges)
    return target.warnings


def check_target_mesh(vertices, faces, name: str = "target", max_extent_m: float = 3.0):
    """(V, F) validated: non-empty, finite, triangles in range, extent of a body in metres."""
    from mannequin.registration.io import check_mesh

    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces)
    if v.size == 0 or f.size == 0:
        raise ValueError(f"{name}: empty mesh ({len(v)} vertices, {len(f)} faces)")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: {int((~np.isfinite(v)).any(axis=1).sum())} vertices are NaN or infinite")
    extent = float(np.ptp(v, axis=0).max())
    if extent > max_extent_m:
        unit = "millimetres" if extent > 300 else "centimetres"
        raise ValueError(
            f"{name}: extent {extent:.1f} is too large for a body in metres (max {max_extent_m} m);"
            f" it looks like {unit}: scale it to metres"
        )
    return check_mesh(v, f, name=name, max_extent_m=max_extent_m)


def check_near_robot(target: Target, skin_rest_m: np.ndarray, max_median_m: float = 0.08) -> float:
    """Median distance [m] from the robot's rest skin to the target; ValueError when the target
    is not where the robot is (another frame, wrong units, another body part)."""
    from mannequin.registration.metrics import TargetSurface

    d = TargetSurface(target.vertices, target.faces).closest(skin_rest_m)["distance"]
    med = float(np.median(d))
    if med > max_median_m:
        raise ValueError(
            f"{target.source}: the target is not where the robot is: median distance "
            f"{med * 1e3:.0f} mm from the robot's skin (limit {max_median_m * 1e3:.0f} mm);"
            " give it in metres in the mannequin_base frame (z up, x forward)"
        )
    return med


def load_target(path) -> Target:
    """A Target from a mesh file (PLY/OBJ/STL) in metres; ValueError naming any problem."""
    from pathlib import Path

    from mannequin.registration.io import load_mesh

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"target file {p} does not exist")
    try:
        v, f = load_mesh(p, check=False)
    except ValueError as exc:
        msg = str(exc)
        if "no triangles" in msg or "empty" in msg.lower():
            raise ValueError(f"{p}: empty mesh (no triangles)") from None
        raise
    v, f = check_target_mesh(v, f, name=str(p))
    return Target(v, f, str(p))


def target_from_mesh(vertices, faces, source: str = "mesh", body_params=None) -> Target:
    v, f = check_target_mesh(vertices, faces, name=source)
    return Target(v, f, source, body_params=dict(body_params or {}))


# ----------------------------------------------------------------------------- measurements -> body


@functools.lru_cache(maxsize=1)
def _body_model():
    from mannequin.geometry.body import BodyModel

    return BodyModel()


def _measure(params: dict) -> dict[str, float]:
    from mannequin.geometry.measure import measure_all

    return measure_all(_body_model().body(params))


def _vector(m: Mapping[str, float], names) -> np.ndarray:
    return np.array([m[k] for k in names], float)


@functools.lru_cache(maxsize=1)
def _default_jacobian(step: float = 0.1):
    """Measurements at the default body and their finite-difference Jacobian over FIT_PARAMS."""
    from mannequin.geometry.body import DEFAULTS

    base = {k: DEFAULTS[k] for k in FIT_PARAMS}
    names = tuple(TABLE_I_RANGES)
    m0 = _vector(_measure(base), names)
    cols = []
    for k, (_lo, hi) in FIT_PARAMS.items():
        h = step if base[k] + step <= hi else -step
        m = _vector(_measure({**base, k: base[k] + h}), names)
        cols.append((m - m0) / h)
    return base, names, m0, np.stack(cols, axis=1)


def body_from_measurements(
    measurements: Mapping[str, float], *, iterations: int = 5, tolerance_rel: float = 0.02, ranges=None
) -> Target:
    """Fit the body model to measurements (after checking them against the imitable ranges).

    Minimises sum_k ((m_k(theta) - m*_k) / w_k)^2 + eps ||theta - theta_0||^2 over the
    parameters theta in FIT_PARAMS (box bounds), w_k the width of range k; measurements
    not given are left free. Gauss-Newton with the Jacobian at the default body updated by
    Broyden's rank-one rule (each measurement of a body costs ~0.5 s).
    """
    from scipy.optimize import lsq_linear

    ranges = ranges or imitable_ranges()
    asked = check_measurements(measurements, ranges)
    base, names, m0, J = _default_jacobian()
    sel = np.array([k in asked for k in names])
    w = np.array([ranges[k][1] - ranges[k][0] for k in names])
    goal = np.array([asked.get(k, np.nan) for k in names])
    keys = list(FIT_PARAMS)
    lo = np.array([FIT_PARAMS[k][0] for k in keys])
    hi = np.array([FIT_PARAMS[k][1] for k in keys])
    theta = np.array([base[k] for k in keys])
    theta0 = theta.copy()
    m = m0.copy()
    eps = 1e-2  # keeps the under-determined fit near the average body
    best = (np.inf, theta.copy(), m.copy())
    for _ in range(iterations + 1):
        r = (m - goal) / w
        err = float(np.max(np.abs(r[sel]))) if sel.any() else 0.0
        if err < best[0]:
            best = (err, theta.copy(), m.copy())
        if err <= tolerance_rel:
            break
        Js = J[sel] / w[sel, None]
        M = np.vstack([Js, math.sqrt(eps) * np.eye(len(keys))])
        rhs = np.r_[-r[sel] + Js @ theta, math.sqrt(eps) * theta0]
        new = lsq_linear(M, rhs, bounds=(lo, hi)).x
        step = new - theta
        if np.linalg.norm(step) < 1e-6:
            break
        m_new = _vector(_measure(dict(zip(keys, new))), names)
        # Broyden update of the Jacobian along the step taken
        J = J + np.outer((m_new - m) - J @ step, step) / float(step @ step)
        theta, m = new, m_new
    err, theta, m = best
    params = dict(zip(keys, (float(t) for t in theta)))
    mesh = _body_model().body(params)
    fitted = dict(zip(names, (float(x) for x in m)))
    return Target(
        np.asarray(mesh.vertices),
        np.asarray(mesh.faces),
        "measurements",
        measurements=asked,
        body_params=params,
        fitted_measurements=fitted,
        fit_error_rel=err,
    )
