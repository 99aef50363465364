"""Parametric upper-body model (MakeHuman CC0 targets, numpy only) and a population sampler.

The data file ``mannequin/data/upper_body.npz`` is made by
``scripts/derive_body_data.py`` from the ``anny`` wheel: the HM08 base mesh
restricted to the robot's region (neck, shoulders, chest, back, upper arms),
in metres, REP 103 axes (x forward, y left, z up), and the morph-target deltas
restricted to the same vertices.

Blending follows anny (``anny.models.phenotype.phenotype_blendshape_weights``):
every phenotype value ``v`` is turned into piecewise-linear interpolation
coefficients over its anchors (``gender``: male 0, female 1; ``age``:
young 2/3, old 1 in anny's scale; ``muscle``/``weight``: min 0, average 0.5,
max 1; ``height``: min 0, max 1; ``proportions``: ideal 0, uncommon 1;
race values normalised to sum 1), and a macro target made of components
``(c_1, ..., c_k)`` gets the weight ``prod_i coeff(c_i)``.  Vertices are

    x = x_base + sum_k w_k(params) D_k + sum_j (max(s_j, 0) D_j^+ + max(-s_j, 0) D_j^-)

with local targets ``s_j`` in [-1, 1] (MakeHuman's ``decr|incr`` modifiers;
``shoulder_slope`` is a synthetic one, see ``scripts/derive_body_data.py``).
Only adult ages are derived (anny age in [2/3, 1], i.e. 25 to 90 years on
MakeHuman's age scale); younger ages raise ``ValueError``.

The output frame is ``mannequin_base``: the centroid of the torso's lower cut
loop is the origin, so bodies of different stature stand on the same base.
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib
from collections.abc import Mapping

import numpy as np
import trimesh

DATA_PATH = pathlib.Path(__file__).resolve().parent.parent / "data" / "upper_body.npz"

MACRO_PARAMS = ("gender", "age", "muscle", "weight", "height", "proportions")
RACE_PARAMS = ("african", "asian", "caucasian")
LOCAL_PARAMS = (
    "shoulder_dist",
    "neck_circ",
    "upperarm_circ",
    "bust_circ",
    "frontchest_dist",
    "torso_depth",
    "torso_vshape",
    "pectoral",
    "dorsi",
    "deltoid",
    "neck_height",
    "shoulder_slope",
)
ALL_PARAMS = MACRO_PARAMS + RACE_PARAMS + LOCAL_PARAMS
DEFAULTS = {
    **{k: 0.5 for k in MACRO_PARAMS},
    "age": 2.0 / 3.0,
    **{k: 1.0 / 3.0 for k in RACE_PARAMS},
    **{k: 0.0 for k in LOCAL_PARAMS},
}

_ANCHORS = {
    "gender": (("male", "female"), (0.0, 1.0)),
    "age": (("young", "old"), (2.0 / 3.0, 1.0)),
    "muscle": (("minmuscle", "averagemuscle", "maxmuscle"), (0.0, 0.5, 1.0)),
    "weight": (("minweight", "averageweight", "maxweight"), (0.0, 0.5, 1.0)),
    "height": (("minheight", "maxheight"), (0.0, 1.0)),
    "proportions": (("idealproportions", "uncommonproportions"), (0.0, 1.0)),
}


def age_from_years(years) -> np.ndarray:
    """anny age parameter of an adult age in years (MakeHuman: young = 25 y, old = 90 y).

    Ages below 25 years map to 'young' (the child targets are not derived)."""
    years = np.asarray(years, dtype=float)
    return 2.0 / 3.0 + np.clip(years - 25.0, 0.0, 65.0) / 65.0 / 3.0


def interpolation_coefficients(value: np.ndarray, anchors) -> np.ndarray:
    """(B, n) hat-function coefficients of ``value`` (B,) on increasing ``anchors`` (n,), clamped."""
    a = np.asarray(anchors, dtype=float)
    v = np.clip(np.asarray(value, dtype=float), a[0], a[-1])
    idx = np.clip(np.searchsorted(a, v, side="left"), 1, len(a) - 1)
    alpha = (v - a[idx - 1]) / (a[idx] - a[idx - 1])
    out = np.zeros((len(v), len(a)))
    rows = np.arange(len(v))
    out[rows, idx - 1] = 1.0 - alpha
    out[rows, idx] = alpha
    return out


@dataclasses.dataclass(frozen=True)
class BodyData:
    """Arrays of the derived upper-body model (see module docstring)."""

    vertices_m: np.ndarray  # (n, 3) base mesh
    faces: np.ndarray  # (m, 3)
    macro_labels: tuple  # (K,) "block-comp-comp-..."
    macro_deltas_m: np.ndarray  # (K, n, 3)
    local_deltas_m: np.ndarray  # (L, 2, n, 3) decr / incr
    landmark_vertices_m: np.ndarray  # (2, 3) head top, sole
    landmark_macro_deltas_m: np.ndarray  # (K, 2, 3)
    landmark_local_deltas_m: np.ndarray  # (L, 2, 2, 3)
    dominant_bone: np.ndarray  # (n,) index into bone_names
    bone_names: tuple
    bottom_loop: np.ndarray  # vertex indices of the torso's lower cut loop
    source_index: np.ndarray  # (n,) vertex index in MakeHuman's base.obj


@functools.lru_cache(maxsize=4)
def load_body_data(path: str | None = None) -> BodyData:
    """Load and de-quantise ``upper_body.npz`` (cached)."""
    p = pathlib.Path(path) if path else DATA_PATH
    if not p.exists():
        raise FileNotFoundError(f"{p} missing: run scripts/derive_body_data.py")
    d = np.load(p)
    if tuple(d["local_names"]) != LOCAL_PARAMS:
        raise ValueError(f"{p}: local targets {tuple(d['local_names'])} != {LOCAL_PARAMS}")
    faces = d["faces"].astype(np.int64)
    mesh = trimesh.Trimesh(d["vertices_m"], faces, process=False)
    loops = [np.asarray(e.points) for e in mesh.outline().entities]
    bottom = min(loops, key=lambda pts: mesh.vertices[pts, 2].mean())
    return BodyData(
        vertices_m=d["vertices_m"],
        faces=faces,
        macro_labels=tuple(str(s) for s in d["macro_labels"]),
        macro_deltas_m=d["macro_deltas_q"] * d["macro_scale_m"][:, None, None],
        local_deltas_m=d["local_deltas_q"] * d["local_scale_m"][:, :, None, None],
        landmark_vertices_m=d["landmark_vertices_m"],
        landmark_macro_deltas_m=d["landmark_macro_deltas_m"],
        landmark_local_deltas_m=d["landmark_local_deltas_m"],
        dominant_bone=d["dominant_bone"].astype(np.int64),
        bone_names=tuple(str(s) for s in d["bone_names"]),
        bottom_loop=np.unique(bottom),
        source_index=d["source_index"].astype(np.int64),
    )


def _as_batch(params) -> dict[str, np.ndarray]:
    """Dict of (B,) arrays with defaults filled in; unknown names / NaN / ranges -> ValueError."""
    if isinstance(params, Mapping):
        params = [params]
    params = list(params)
    if not params:
        raise ValueError("no body parameters given")
    for p in params:
        unknown = set(p) - set(ALL_PARAMS)
        if unknown:
            raise ValueError(f"unknown body parameters {sorted(unknown)}; known: {ALL_PARAMS}")
    out = {k: np.array([float(p.get(k, DEFAULTS[k])) for p in params]) for k in ALL_PARAMS}
    for k, v in out.items():
        if not np.all(np.isfinite(v)):
            raise ValueError(f"body parameter {k!r} is not finite: {v}")
    for k in MACRO_PARAMS + RACE_PARAMS:
        if np.any((out[k] < 0.0) | (out[k] > 1.0)):
            raise ValueError(f"body parameter {k!r} must be in [0, 1], got {out[k]}")
    if np.any(out["age"] < 2.0 / 3.0 - 1e-12):
        raise ValueError("age below 2/3 (25 years) is not derived: adult bodies only (use age_from_years)")
    for k in LOCAL_PARAMS:
        if np.any(np.abs(out[k]) > 1.0):
            raise ValueError(f"local target {k!r} must be in [-1, 1], got {out[k]}")
    return out


def macro_weights(params, labels: tuple) -> np.ndarray:
    """(B, K) macro-target weights ``prod_i coeff(component_i)`` (anny's blending)."""
    b = _as_batch(params)
    coeff = {}
    for name, (variations, anchors) in _ANCHORS.items():
        c = interpolation_coefficients(b[name], anchors)
        coeff.update({var: c[:, i] for i, var in enumerate(variations)})
    race = np.stack([b[r] for r in RACE_PARAMS], axis=1)
    total = race.sum(axis=1, keepdims=True)
    race = np.where(total > 0, race / np.where(total > 0, total, 1.0), 1.0 / 3.0)
    coeff.update({r: race[:, i] for i, r in enumerate(RACE_PARAMS)})
    n = len(b["gender"])
    w = np.ones((n, len(labels)))
    for k, label in enumerate(labels):
        for comp in label.split("-")[1:]:
            w[:, k] *= coeff[comp]
    return w


def local_weights(params) -> np.ndarray:
    """(B, L, 2) weights of the decr / incr local targets: (max(-s, 0), max(s, 0))."""
    b = _as_batch(params)
    s = np.stack([b[k] for k in LOCAL_PARAMS], axis=1)
    return np.stack([np.maximum(-s, 0.0), np.maximum(s, 0.0)], axis=2)


class BodyModel:
    """Upper-body shapes from phenotype parameters, in metres, frame ``mannequin_base``.

    ``params`` is a mapping with any of ``ALL_PARAMS`` (missing ones take
    ``DEFAULTS``): macro phenotypes in [0, 1] (anny's conventions, see the module
    docstring) and local targets in [-1, 1].
    """

    def __init__(self, path: str | None = None):
        self.data = load_body_data(path)
        d = self.data
        self._macro = d.macro_deltas_m.reshape(len(d.macro_labels), -1)
        self._local = d.local_deltas_m.reshape(len(LOCAL_PARAMS) * 2, -1)
        self.faces = d.faces

    @property
    def n_vertices(self) -> int:
        return len(self.data.vertices_m)

    def vertices(self, params) -> np.ndarray:
        """(B, n, 3) vertices (or (n, 3) for a single mapping), origin at the lower loop centroid."""
        single = isinstance(params, Mapping)
        wm = macro_weights(params, self.data.macro_labels)
        wl = local_weights(params).reshape(len(wm), -1)
        x = self.data.vertices_m.reshape(1, -1) + wm @ self._macro + wl @ self._local
        x = x.reshape(len(wm), -1, 3)
        x -= x[:, self.data.bottom_loop].mean(axis=1, keepdims=True)
        return x[0] if single else x

    def body(self, params) -> trimesh.Trimesh:
        """Triangle mesh of one body (metres, REP 103, mannequin_base)."""
        if not isinstance(params, Mapping):
            raise ValueError("body() takes one parameter mapping; use vertices() for a batch")
        return trimesh.Trimesh(self.vertices(params), self.faces, process=False)

    def stature_m(self, params) -> np.ndarray:
        """Stature (head-top to sole height) in metres, (B,) or scalar, from two landmark vertices."""
        single = isinstance(params, Mapping)
        d = self.data
        wm = macro_weights(params, d.macro_labels)
        wl = local_weights(params)
        lm = (
            d.landmark_vertices_m[None]
            + np.einsum("bk,kpc->bpc", wm, d.landmark_macro_deltas_m)
            + np.einsum("bls,lspc->bpc", wl, d.landmark_local_deltas_m)
        )
        h = lm[:, 0, 2] - lm[:, 1, 2]
        return float(h[0]) if single else h


# --------------------------------------------------------------------------- population
SEXES = ("male", "female")

# Published anthropometry of Chinese adults, (mean, SD) in metres.
# Source: GB/T 10000-1988 (GB 10000-88) "Human dimensions of Chinese adults"
# (47 items, men 18-60 y, women 18-55 y, percentiles P1 P5 P10 P50 P90 P95 P99:
# scope as in the standard's text, e.g. the copy at m.mydoc123.com/p-162025.html
# and the record at bzxz.net/bzxz/51785.html), percentile tables: mean = P50,
# SD = (P95 - P5) / 3.29 (normal assumption).  Items: stature (身高), chest girth
# (胸围), maximum shoulder breadth (最大肩宽: our shoulder_width is the
# shoulder-line/arm corner breadth, closer to it than to the biacromial 肩宽),
# chest depth (胸厚: our shoulder_thickness).
# Checked against secondary sources:
# * CONFIRMED men's stature 1543 1583 1604 1678 1754 1775 1814 mm (P1..P99):
#   "人体尺度参数" lecture slides quoting the men's table (doczj.com/doc/3e12694236.html;
#   also weight 44 48 50 59 71 75 83 kg, not used here); P50 1678 mm for men
#   18-60 also in an ergonomics lecture (hezhiquan.com/docs/view/662c3385fe444f7fb958e0aa31ed2f11_3.html).
#   Hence men (1.678, (1.775 - 1.583) / 3.29 = 0.058).  Consistent with the
#   standard's regional mean statures quoted at 360docs.net/doc/8c13969307.html
#   (men 1647..1693 mm, women 1546..1586 mm over the six regions).
# * NOT CONFIRMED (no table found; the values are not traced to a source):
#   women's stature; chest girth, maximum shoulder breadth and chest depth of
#   both sexes (the women's chest-girth SD 0.062 is the one SD that looks off
#   the (P95 - P5) / 3.29 pattern of the others: check it first).
# Neck girth: GB/T 1335.1/.2-2008 garment sizes, men 170/88A 36.8 cm, women
# 160/84A 33.4 cm (NOT CONFIRMED: the garment tables were not found; GB 10000-1988
# has no neck girth); the SD (1.8 / 1.6 cm) is ASSUMED from the size steps.
# Upper-arm girth: no Chinese national table at hand; 28 +- 2.5 cm (men) and
# 26 +- 2.5 cm (women) are ASSUMED values of the same order as ANSUR II
# relaxed biceps girth scaled to the smaller Chinese body size.
# Shoulder slope: 20 +- 4.5 deg (men) and 20.5 +- 4.5 deg (women) are ASSUMED
# (the order of garment-anthropometry studies of Chinese adults, and the
# paper's average robot: 20 deg); it is driven by the synthetic
# ``shoulder_slope`` target.
ANTHROPOMETRY = {
    "male": {
        "stature": (1.678, 0.058),
        "chest_circumference": (0.867, 0.054),
        "shoulder_width": (0.431, 0.022),
        "shoulder_thickness": (0.212, 0.018),
        "neck_circumference": (0.368, 0.018),
        "arm_circumference": (0.280, 0.025),
        "shoulder_slope": (0.349, 0.079),
    },
    "female": {
        "stature": (1.570, 0.053),
        "chest_circumference": (0.825, 0.062),
        "shoulder_width": (0.397, 0.023),
        "shoulder_thickness": (0.199, 0.021),
        "neck_circumference": (0.334, 0.016),
        "arm_circumference": (0.260, 0.025),
        "shoulder_slope": (0.358, 0.079),
    },
}
CALIBRATED = (
    "stature",
    "chest_circumference",
    "shoulder_width",
    "shoulder_thickness",
    "neck_circumference",
    "arm_circumference",
    "shoulder_slope",
)
# ASSUMED correlations between the calibrated items (same order): stature is
# moderately correlated with breadths, girths strongly with each other.
CORRELATION = np.array(
    [
        [1.00, 0.30, 0.45, 0.25, 0.30, 0.20, 0.00],
        [0.30, 1.00, 0.55, 0.70, 0.70, 0.70, 0.00],
        [0.45, 0.55, 1.00, 0.35, 0.45, 0.45, -0.10],
        [0.25, 0.70, 0.35, 1.00, 0.55, 0.55, 0.00],
        [0.30, 0.70, 0.45, 0.55, 1.00, 0.60, 0.00],
        [0.20, 0.70, 0.45, 0.55, 0.60, 1.00, 0.00],
        [0.00, 0.00, -0.10, 0.00, 0.00, 0.00, 1.00],
    ]
)
CONTROLS = (
    "height",
    "shoulder_dist",
    "bust_circ",
    "torso_depth",
    "neck_circ",
    "upperarm_circ",
    "deltoid",
    "shoulder_slope",
)
"""Parameters solved per body; height is linear in stature, the local targets are
linear on each side of 0 (decr / incr), so each gets two one-sided slopes."""
NUISANCE = {"muscle": (0.3, 0.7), "weight": (0.35, 0.65), "proportions": (0.3, 0.7)}
"""Parameters drawn uniformly per body (shape variety beyond the calibrated items)."""
AGE_RANGE_YEARS = {"male": (18.0, 60.0), "female": (18.0, 55.0)}
FD_STEP = 0.5
RIDGE = 0.02
PILOT_BODIES = 16
PILOT_SEED = 20260
STATURE_WEIGHT = 5.0
"""Stature is matched more tightly than the other items (it is what the height parameter
is for; without it the solver trades stature for girths the local targets cannot reach)."""


def reference_params(sex: str) -> dict:
    """Reference phenotype of a sex: gender 0 (male) / 1 (female), 35 years, Asian, averages."""
    if sex not in SEXES:
        raise ValueError(f"sex must be one of {SEXES}, got {sex!r}")
    return {
        "gender": 0.0 if sex == "male" else 1.0,
        "age": float(age_from_years(35.0)),
        "african": 0.0,
        "asian": 1.0,
        "caucasian": 0.0,
    }


CALIBRATION_PATH = DATA_PATH.parent / "population_calibration.npz"


def calibration_key() -> str:
    """Hash of what the calibration depends on: the body data, measure.py, the controls."""
    import hashlib

    from mannequin.geometry import measure

    h = hashlib.sha256()
    h.update(DATA_PATH.read_bytes())
    h.update(pathlib.Path(measure.__file__).read_bytes())
    h.update(
        repr(
            (
                CONTROLS,
                CALIBRATED,
                FD_STEP,
                RIDGE,
                STATURE_WEIGHT,
                PILOT_BODIES,
                PILOT_SEED,
                NUISANCE,
                AGE_RANGE_YEARS,
                ANTHROPOMETRY,
                CORRELATION.tolist(),
            )
        ).encode()
    )
    return h.hexdigest()


def save_population_calibration(path=CALIBRATION_PATH) -> pathlib.Path:
    """Store both sexes' calibration with its key (``mannequin design`` calls this), so other
    processes skip the ~26 measurements; a stale file (other key) is ignored."""
    arrays = {"key": np.array(calibration_key())}
    for sex in SEXES:
        p0, m0, jp, jn = population_calibration(sex)
        arrays[f"{sex}_height"] = np.array(p0["height"])
        arrays[f"{sex}_m0"], arrays[f"{sex}_jpos"], arrays[f"{sex}_jneg"] = m0, jp, jn
    np.savez(path, **arrays)
    return pathlib.Path(path)


@functools.lru_cache(maxsize=2)
def population_calibration(sex: str) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """Piecewise-linear measurement model of a sex around its reference body.

    Returns ``(p0, m0, Jpos, Jneg)``: reference parameters (height solved to the
    mean stature), calibrated measurements ``m0`` (CALIBRATED order) and the
    one-sided secant slopes ``dm/dp`` of every control for increasing and
    decreasing values (step FD_STEP, or to the bound), shape (7, len(CONTROLS)).
    The nuisance parameters' effects are part of the population spread and are
    not modelled.  ``m0`` is then corrected by the mean linearisation error of
    ``PILOT_BODIES`` pilot bodies.  Read from ``CALIBRATION_PATH`` when its key matches.
    """
    from mannequin.geometry.measure import measure_all

    p0 = reference_params(sex)
    if CALIBRATION_PATH.exists():
        c = np.load(CALIBRATION_PATH)
        if str(c["key"]) == calibration_key():
            p0["height"] = float(c[f"{sex}_height"])
            return p0, c[f"{sex}_m0"], c[f"{sex}_jpos"], c[f"{sex}_jneg"]
    model = BodyModel()
    s0, s1 = model.stature_m({**p0, "height": 0.0}), model.stature_m({**p0, "height": 1.0})
    p0["height"] = float(np.clip((ANTHROPOMETRY[sex]["stature"][0] - s0) / (s1 - s0), 0.05, 0.95))

    def meas(p):
        r = measure_all(model.body(p))
        return np.array([model.stature_m(p)] + [r[k] for k in CALIBRATED[1:]])

    m0 = meas(p0)
    jp = np.zeros((len(CALIBRATED), len(CONTROLS)))
    jn = np.zeros_like(jp)
    for j, c in enumerate(CONTROLS):
        x = p0.get(c, DEFAULTS[c])
        lo, hi = (0.0, 1.0) if c == "height" else (-1.0, 1.0)
        b, a = min(hi, x + FD_STEP), max(lo, x - FD_STEP)
        jp[:, j] = (meas({**p0, c: b}) - m0) / (b - x)
        jn[:, j] = (m0 - meas({**p0, c: a})) / (x - a)
    # pilot bodies: the linearisation's mean error over the population is removed from m0
    # (a secant correction; without it e.g. women's chest girth came out ~4 cm low)
    rng = np.random.default_rng(PILOT_SEED)
    mean = np.array([ANTHROPOMETRY[sex][k][0] for k in CALIBRATED])
    sd = np.array([ANTHROPOMETRY[sex][k][1] for k in CALIBRATED])
    chol = np.linalg.cholesky(CORRELATION)
    resid = []
    for _ in range(PILOT_BODIES):
        target = mean + sd * (chol @ rng.standard_normal(len(CALIBRATED)))
        p = _solve_controls(p0, m0, jp, jn, target, sd)
        p.update({k: float(rng.uniform(*r)) for k, r in NUISANCE.items()})
        p["age"] = float(age_from_years(rng.uniform(*AGE_RANGE_YEARS[sex])))
        x0 = np.array([p0.get(c, DEFAULTS[c]) for c in CONTROLS])
        dx = np.array([p[c] for c in CONTROLS]) - x0
        pred = m0 + jp @ np.maximum(dx, 0.0) + jn @ np.minimum(dx, 0.0)
        try:
            resid.append(meas(p) - pred)
        except ValueError:
            continue
    if resid:
        m0 = m0 + np.mean(resid, axis=0)
    return p0, m0, jp, jn


def _solve_controls(p0, m0, jp, jn, target, sd) -> dict:
    """Parameters (p0 with CONTROLS solved) whose linearised measurements match ``target``."""
    from scipy.optimize import lsq_linear

    nc = len(CONTROLS)
    x0 = np.array([p0.get(c, DEFAULTS[c]) for c in CONTROLS])
    hi_c = 1.0 - x0
    lo_c = np.where(np.array(CONTROLS) == "height", 0.0, -1.0) - x0
    wgt = np.ones(len(CALIBRATED))
    wgt[CALIBRATED.index("stature")] = STATURE_WEIGHT
    A = np.vstack([np.hstack([jp, jn]) * (wgt / sd)[:, None], RIDGE * np.eye(2 * nc)])
    rhs = np.concatenate([(target - m0) * wgt / sd, np.zeros(2 * nc)])
    lb = np.concatenate([np.zeros(nc), lo_c])
    ub = np.concatenate([hi_c, np.zeros(nc)])
    sol = lsq_linear(A, rhs, bounds=(lb, ub)).x
    dx = sol[:nc] + sol[nc:]
    params = dict(p0)
    params.update({c: float(v) for c, v in zip(CONTROLS, np.clip(x0 + dx, x0 + lo_c, x0 + hi_c))})
    return params


def sample_population(n: int, seed: int = 0, sexes=SEXES) -> list[tuple[str, dict]]:
    """``n`` adult bodies ``(sex, params)``, alternating the given sexes, reproducible by ``seed``.

    For each body, target values of ``CALIBRATED`` are drawn from a normal
    distribution with the ``ANTHROPOMETRY`` means/SDs and the ASSUMED
    ``CORRELATION``; age is uniform in ``AGE_RANGE_YEARS``; the ``NUISANCE``
    parameters are uniform.  The ``CONTROLS`` are then solved by bounded least
    squares on the piecewise-linear model of ``population_calibration``
    (each control split into its increasing and decreasing part, residuals
    scaled by the SDs, stature weighted by ``STATURE_WEIGHT``, a small ridge ``RIDGE``).  The model is linearised, so
    the population's measured statistics match the published ones only
    approximately (the design report prints both).
    """

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"population size must be a positive integer, got {n!r}")
    for s_ in sexes:
        if s_ not in SEXES:
            raise ValueError(f"sex must be one of {SEXES}, got {s_!r}")
    rng = np.random.default_rng(seed)
    chol = np.linalg.cholesky(CORRELATION)
    out = []
    for i in range(int(n)):
        sex = sexes[i % len(sexes)]
        p0, m0, jp, jn = population_calibration(sex)
        mean = np.array([ANTHROPOMETRY[sex][k][0] for k in CALIBRATED])
        sd = np.array([ANTHROPOMETRY[sex][k][1] for k in CALIBRATED])
        target = mean + sd * (chol @ rng.standard_normal(len(CALIBRATED)))
        years = rng.uniform(*AGE_RANGE_YEARS[sex])
        nuisance = {k: float(rng.uniform(*r)) for k, r in NUISANCE.items()}
        params = _solve_controls(p0, m0, jp, jn, target, sd)
        params.update(nuisance)
        params["age"] = float(age_from_years(years))
        out.append((sex, params))
    return out
