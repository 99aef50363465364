"""The inverse problem: target surface -> 27 strokes, 2 platform positions, jamming pressures.

Error measure (what the plan is judged by, and what the scan is judged by later): the
distance of every predicted skin vertex x_i to the target surface S, d_i = dist(x_i, S),
summarised as mean, 95th percentile, max, and the same per body region.

``lsq`` (the product's method):

1. Linearise. The skin is x = b + e + A q with A, b the predictor's linear response and
   e a defect term (0 at first). Closest target points c_i with unit normals n_i are the
   current correspondences; the point-to-plane residual n_i . (x_i - c_i) is linear in q.
2. Solve the box-bounded, weighted least-squares problem (scipy.optimize.lsq_linear)

       min_q  sum_i w_i [ (n_i . (b_i + e_i + A_i q - c_i))^2 + beta |b_i + e_i + A_i q - c_i|^2 ]
              + lambda sum_j ((q_j - q_ref_j) / range_j)^2,      lower <= q <= upper

   w_i = skin vertex area x Huber weight of the current residual (outlier regions do not
   dominate), beta a small point-to-point term that keeps the tangential drift bounded,
   lambda a small Tikhonov term that picks the least-motion plan among equivalent ones.
   Re-find correspondences and repeat (ICP-style) until q stops changing.
3. Refine with the FEM predictor: x_fem = f(q, p), e = x_fem - (b + A q) (defect
   correction: the linear response supplies the Jacobian, the FEM the residual), and
   solve again; keep the best plan by its FEM-predicted error. Every bar configuration in
   ``bar_candidates`` (e.g. all vented, all jammed) is planned this way; the one with the
   lowest predicted p95 error wins; so does the paper's per-patch plan if it predicts lower
   (``per_patch_candidate``).
4. Polish the winner, whichever it is: a few Gauss-Newton steps on the response linearised
   at its q (defect e = x_fem(q) - (b + A q), correspondences of its predicted skin, its
   target pose), each an IRLS L_p fit of step 2 for every p in ``polish_powers`` (p > 2
   leans on the worst vertices, which the p95 counts), tried at ``polish_fractions`` of the
   step; the trial with the lowest predicted p95 is kept only if it is below the current
   one. Where no such step helps (the p95 is not smooth, and the linear response is only
   approximate near the limits), one sweep of single-joint moves +-h (h in
   ``polish_coordinate_steps_m``, the next h only if the previous found nothing) is tried
   once; if it helps, Gauss-Newton resumes, else polishing stops. "Lower" means by more
   than ``polish_min_drop_m`` (rounding noise is no improvement). Least squares minimises
   the mean square, not the p95: the L_p fits and the acceptance test on the very metric the plan reports make the
   plan no
   worse than any candidate and, where a descent step exists, strictly better.

5. On the shell (``shell_steps`` > 0, a model with ``ShapeModel.tangent``): steps 1-4 refine
   with the Laplacian's Jacobian, which neither bends the patches nor feels the bars; the
   shell's predicted error of such a plan is millimetres above what it could be. A few
   Gauss-Newton steps with the shell's own tangent at its state (:func:`refine_on_shell`,
   trust region ``shell_step_m`` per joint) bring the plan onto the shell, and the plan reports
   the shell's predicted error at ``ShapeModel.tangent_fidelity``: the number the robot's
   scan is then held to. Where steps 1-4 refine at the Laplacian level, which does not see the
   bars, the per-bar search below runs on the shell after these steps instead, and a plan
   that jams bars gets the steps again.

Per-bar jamming (``bar_search`` 'greedy', the default; 'uniform' stops at step 4): from the
polished all-vented plan, :func:`search_bars` jams bars a few at a time. Each round ranks the
patches by their residual (p95 or mean skin -> target distance over the patch's vertices,
``bar_search_rank``), takes the ``bar_search_patches`` worst ones that still have vented
bars, and scores each of their bars by the predicted p95 of the plan with that bar jammed (at
``bar_search_pressure_pa``), re-solved ``bar_search_resolve`` times by the defect correction
of step 3 (target pose fixed). With ``bar_search_mirror`` a bar is jammed together with its
mirror bar on the other side (:func:`mirror_bars`): robot and bodies are nearly symmetric, so
the worst patches come in mirror pairs, and one side alone barely moves the p95. The same
re-solve without a new bar (the "control") is scored too, so a bar is credited only with what
jamming adds beyond moving the joints again (where no bar is kept and the control predicts
lower, the control is the result). The best candidate is kept if it lowers the predicted p95
below both the current plan and the control by more than ``bar_search_min_gain_m``. One that
did not may be tried again in a later round (the p95 is not additive: a bar whose patch is
outside the worst 5% buys nothing until the worse patches are fixed). Rounds repeat while a
candidate is kept and ``bar_search_budget`` predictions remain; the result is polished again
(step 4) when a bar was jammed. A uniform configuration other than all vented in
``bar_candidates`` (e.g. all jammed) still replaces the result if it predicts lower. The plan
lists each kept bar (or pair) with the p95 before and after it (``bar_steps``).

Target pose: after a first solve the target is moved rigidly onto the planned skin (ICP)
and the joints are solved again, ``align_rounds`` times: a garment fits a shape, the scan is
registered to the target anyway, so only the shape difference is the robot's job. The plan
reports the pose (``target_to_robot``). ``align_pose`` says how the target is moved: by
point-to-point least squares over every skin vertex, or (``robust``) as the scan evaluator will
register the robot's scan, whose robust kernel fits the parts that match and leaves a part the
robot cannot reach out of the pose; the plan is then judged in the pose its scan will be.

``per_patch`` (the paper's method, eq. 11, for comparison): each patch's stroke is
d_i = (q_bar_i - p_bar_i) . t_i, with p_bar_i the centroid of the skin over patch i at rest
and q_bar_i the centroid of its closest target points, t_i the actuator's push direction
(the design's mean direction, eq. 10); each platform moves by the mean lateral offset of
the skin it carries (the paper does not say how it sets the platforms: our assumption).
Bars are vented. Clipped to the limits.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import trimesh
from scipy.optimize import lsq_linear

from mannequin.geometry.skin import vertex_normals
from mannequin.registration.metrics import ErrorStats, TargetSurface

from .model import ShapeModel
from .targets import Target, check_near_robot

REGION_ORDER = ("neck", "shoulder", "chest", "back", "upper_arm")
ALIGN_POSES = ("least_squares", "robust")


@dataclass
class PredictedError:
    """Skin -> target distances [m] of a predicted skin, overall and per region."""

    stats: ErrorStats
    regions: dict  # region -> ErrorStats
    distance_m: np.ndarray = field(repr=False)

    @property
    def mean_m(self) -> float:
        return self.stats.mean_m

    @property
    def p95_m(self) -> float:
        return self.stats.p95_m

    @property
    def max_m(self) -> float:
        return self.stats.max_m

    @property
    def rms_m(self) -> float:
        return self.stats.rms_m

    def to_dict(self) -> dict:
        return {
            "mean_m": self.mean_m,
            "rms_m": self.rms_m,
            "p95_m": self.p95_m,
            "max_m": self.max_m,
            "regions": {k: vars(v) for k, v in self.regions.items()},
        }


def skin_error(skin_m, surface: TargetSurface, region=None) -> PredictedError:
    """Distances of skin vertices (n, 3) [m] to the target surface, per region label (n,)."""
    d = surface.closest(skin_m)["distance"]
    regions = {}
    if region is not None:
        region = np.asarray(region)
        names = [r for r in REGION_ORDER if np.any(region == r)]
        names += sorted(set(region.tolist()) - set(names))
        for r in names:
            regions[r] = ErrorStats.of(d[region == r])
    return PredictedError(ErrorStats.of(d), regions, d)


@dataclass
class Plan:
    """Commands for the robot and the error they are predicted to give."""

    method: str
    joint_names: list
    joint_positions_m: np.ndarray
    bar_names: list
    bar_pressure_pa: np.ndarray
    predicted: PredictedError
    fidelity: str  # level of the prediction ``predicted`` is computed on
    skin_vertices_m: np.ndarray = field(repr=False)
    skin_faces: np.ndarray = field(repr=False)
    linear_predicted: PredictedError | None = None  # error of the linear model at the same q
    planning_time_s: float = 0.0
    stage_times_s: dict = field(default_factory=dict)
    predictions: int = 0  # predictor (FEM) calls
    message: str = ""
    candidates: list = field(
        default_factory=list
    )  # (label, p95_m) of the bar configurations tried (NaN: no equilibrium)
    target_to_robot: np.ndarray = field(default_factory=lambda: np.eye(4))  # 4x4 pose the target was planned in
    # per-bar search, one dict per kept bar (or mirror pair) in the order kept: bar (label), bars
    # (names), patch / patches (indices), pressure_pa,
    # p95_before_m (the plan before it), p95_resolved_m (joints re-solved, no new bar),
    # p95_after_m (with the bar jammed and the joints re-solved), gain_m = min(before, resolved) - after
    bar_steps: list = field(default_factory=list)
    bar_search: dict = field(default_factory=dict)  # the search's summary (see search_bars); {} when not run

    @property
    def bars_jammed(self) -> list:
        """Names of the bars the plan puts under vacuum (pressure below 0 Pa)."""
        return [n for n, p in zip(self.bar_names, np.asarray(self.bar_pressure_pa, float)) if p < 0.0]

    def to_dict(self) -> dict:
        return {
            "method": self.method,
            "fidelity": self.fidelity,
            "message": self.message,
            "joint_names": list(self.joint_names),
            "joint_positions_m": self.joint_positions_m.tolist(),
            "bar_names": list(self.bar_names),
            "bar_pressure_pa": self.bar_pressure_pa.tolist(),
            "predicted": self.predicted.to_dict(),
            "linear_predicted": None if self.linear_predicted is None else self.linear_predicted.to_dict(),
            "planning_time_s": self.planning_time_s,
            "stage_times_s": dict(self.stage_times_s),
            "predictions": self.predictions,
            "candidates": list(self.candidates),
            "target_to_robot": np.asarray(self.target_to_robot).tolist(),
            "bars_jammed": self.bars_jammed,
            "bar_steps": [dict(b) for b in self.bar_steps],
            "bar_search": dict(self.bar_search),
        }


@dataclass
class LsqOptions:
    """Parameters of the lsq planner (config/shape_commander.yaml ``planner.*``)."""

    icp_iterations: int = 6
    refine_iterations: int = 2
    point_to_point_weight: float = 0.0  # beta (closest points are biased on bumps: off by default)
    regularisation: float = 1e-9  # lambda, relative to the total (unit) skin weight: a tie-breaker only
    huber_m: float = 1.0  # residuals above this get weight huber / |r| (1 m: plain least squares, best p95 here)
    step_tol_m: float = 1e-6  # stop the ICP loop when max |dq| is below this
    bar_candidates: tuple = ("vented", "jammed")  # uniform bar configurations tried
    per_patch_candidate: bool = True  # also predict the paper's per-patch plan; keep whichever is better
    power: float = 2.0  # L_p of the residuals by IRLS (2 = least squares)
    align_rounds: int = 3  # alignments of the target to the planned skin, each followed by a solve (0: pose fixed)
    align_iterations: int = 10  # ICP iterations of one alignment
    align_pose: str = "least_squares"  # least_squares: Kabsch ICP of every vertex | robust: as a scan is registered
    polish_steps: int = 4  # Gauss-Newton steps on the chosen plan (step 4), each kept only if its p95 drops;
    # none when refine_iterations = 0 (that asks for no predictor refine at all)
    polish_powers: tuple = (2.0, 4.0, 8.0)  # L_p objectives of one step: 2 the mean, larger lean on the tail
    polish_fractions: tuple = (1.0, 0.5, 0.25, 0.1)  # fractions of each solved step tried (a cheap line search)
    polish_coordinate_steps_m: tuple = (1e-3, 3e-4)  # one-joint moves tried once where no Gauss-Newton step helps
    polish_min_drop_m: float = 1e-8  # a p95 drop smaller than this is rounding, not an improvement
    bar_search: str = "greedy"  # greedy: per-bar jamming from the all-vented plan | uniform: bar_candidates only
    bar_search_patches: int = 6  # worst patches (by residual) whose bars are tried in a round (mirror pairs: ~3 pairs)
    bar_search_budget: int = 40  # predictions the per-bar search may use in all (a candidate 2, a round's control 1)
    bar_search_min_gain_m: float = 5e-5  # a bar is kept only if it lowers the predicted p95 by more than this [m]
    bar_search_pressure_pa: float = -80000.0  # gauge pressure of a jammed bar [Pa] (clipped to the model's range)
    bar_search_resolve: int = 1  # defect-corrected joint re-solves per candidate (0: re-predicted at the same joints)
    bar_search_rank: str = "p95"  # residual of a patch that ranks it: p95 | mean of its vertices' distances
    bar_search_mirror: bool = True  # a candidate jams a bar together with its mirror bar (other side, y -> -y)
    shell_steps: int = 0  # Gauss-Newton steps on the shell (step 5, ShapeModel.tangent); 0: none
    shell_step_m: float = 0.005  # trust region per joint of a shell step [m], halved after one that did not help

    def __post_init__(self):
        """ValueError naming the first option out of its range (the node checks a parameter
        change by building the options it would give)."""
        counts = {
            "icp_iterations": 0,
            "refine_iterations": 0,
            "align_rounds": 0,
            "align_iterations": 1,
            "polish_steps": 0,
            "bar_search_patches": 1,
            "bar_search_budget": 0,
            "bar_search_resolve": 0,
            "shell_steps": 0,
        }
        for name, least in counts.items():
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {v!r}")
        for name in (
            "point_to_point_weight",
            "regularisation",
            "step_tol_m",
            "polish_min_drop_m",
            "bar_search_min_gain_m",
            "shell_step_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if not (math.isfinite(self.huber_m) and self.huber_m > 0):
            raise ValueError(f"huber_m must be > 0, got {self.huber_m!r}")
        if not (math.isfinite(self.power) and self.power >= 1):
            raise ValueError(f"power must be >= 1, got {self.power!r}")
        if not self.bar_candidates or set(self.bar_candidates) - {"vented", "jammed"}:
            raise ValueError(
                f"bar_candidates must be a non-empty subset of vented, jammed, got {list(self.bar_candidates)}"
            )
        if self.bar_search not in BAR_SEARCHES:
            raise ValueError(f"unknown bar_search {self.bar_search!r}: expected one of {BAR_SEARCHES}")
        if self.align_pose not in ALIGN_POSES:
            raise ValueError(f"unknown align_pose {self.align_pose!r}: expected one of {ALIGN_POSES}")
        if self.bar_search_rank not in ("p95", "mean"):
            raise ValueError(f"unknown bar_search_rank {self.bar_search_rank!r}: expected 'p95' or 'mean'")
        if not (math.isfinite(self.bar_search_pressure_pa) and self.bar_search_pressure_pa < 0):
            raise ValueError(
                f"bar_search_pressure_pa must be a vacuum (< 0 Pa gauge), got {self.bar_search_pressure_pa!r}"
            )


def _face_normals(v, f) -> np.ndarray:
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def vertex_areas(v, f) -> np.ndarray:
    """Lumped (1/3 of adjacent triangle area) vertex areas [m^2]."""
    a = trimesh.triangles.area(v[f])
    out = np.zeros(len(v))
    np.add.at(out, f.ravel(), np.repeat(a / 3.0, 3))
    return out


class _Correspondences:
    """Closest points and normals on a target surface (built once per target)."""

    def __init__(self, target: Target):
        self.surface = TargetSurface(target.vertices, target.faces)
        self.normals = _face_normals(self.surface.vertices, self.surface.faces)

    def __call__(self, x):
        c = self.surface.closest(x)
        return c["points"], self.normals[c["triangle"]], c["distance"]


def align_target(target: Target, skin_m, iterations: int = 10) -> tuple[Target, np.ndarray]:
    """Rigidly move the target onto the skin (point-to-point ICP, Kabsch per step, eq. 6-7 of
    ``mannequin.design.kinematics.rigid_fit``); returns (moved target, 4x4 target -> robot).

    The pose of a target is free: a garment fits a shape, and the evaluation registers the
    scan to the target anyway; only the shape difference is the robot's job."""
    from mannequin.design.kinematics import rigid_fit

    T = np.eye(4)
    v = np.asarray(target.vertices, float)
    skin_m = np.asarray(skin_m, float)
    for _ in range(int(iterations)):
        c = TargetSurface(v, target.faces).closest(skin_m)["points"]
        R, t = rigid_fit(c, skin_m)
        v = v @ R.T + t
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = R, t
        T = step @ T
        if np.linalg.norm(t) < 1e-6 and np.abs(R - np.eye(3)).max() < 1e-7:
            break
    return replace(target, vertices=v), T


def moved_target(target: Target, T) -> Target:
    """The target moved rigidly by the 4x4 ``T`` (target -> robot)."""
    from mannequin.registration.align import transform_points

    return replace(target, vertices=transform_points(T, target.vertices))


class _Poser:
    """The target's pose onto a skin, by ``LsqOptions.align_pose``: ``least_squares`` moves it
    by point-to-point ICP (:func:`align_target`); ``robust`` registers the skin's vertices onto
    the target as the scan evaluator registers a scan (``registration.register`` from the
    current pose: robust point-to-plane ICP, no global search, the default RegistrationConfig),
    so the plan is judged in the pose its scan will be."""

    def __init__(self, target: Target, options: LsqOptions):
        self.target, self.o = target, options
        self._prepared: Any = None  # registration.PreparedTarget of the target, built on first use

    def __call__(self, moved: Target, T, skin_m) -> tuple[Target, np.ndarray]:
        """(target moved onto the skin, its 4x4 target -> robot) from ``moved`` (at pose T)."""
        if self.o.align_pose == "least_squares":
            tg, T2 = align_target(moved, skin_m, self.o.align_iterations)
            return tg, T2 @ T
        from mannequin.registration import prepare_target, register

        if self._prepared is None:
            self._prepared = prepare_target(self.target.vertices, self.target.faces)
        skin_to_target = register(skin_m, target=self._prepared, init=np.linalg.inv(T), skip_global=True).transform
        T = np.linalg.inv(skin_to_target)
        return moved_target(self.target, T), T


def solve_linear(
    model: ShapeModel,
    corr: _Correspondences,
    *,
    defect_m=None,
    q_init=None,
    options: LsqOptions | None = None,
    q_ref=None,
    weights=None,
) -> tuple[np.ndarray, int]:
    """The ICP-style bounded least-squares loop of step 2; returns (q, iterations).
    weights (n,): each point's share of the fit (default: the skin vertices' areas)."""
    o = options or LsqOptions()
    A, b = model.A, model.b + (0.0 if defect_m is None else np.asarray(defect_m, float))
    n, J = len(b), model.n_joints
    lo, hi = model.lower_m, model.upper_m
    span = np.where(hi > lo, hi - lo, 1.0)
    q = model.clip(np.zeros(J) if q_init is None else q_init)
    q_ref = model.clip(np.zeros(J) if q_ref is None else q_ref)
    area = vertex_areas(model.b, model.faces) if weights is None else np.asarray(weights, float)
    area = area / area.sum()
    it = 0
    for it in range(1, o.icp_iterations + 1):  # noqa: B007 (the count is read after the loop)
        x = b + A @ q
        c, nrm, _ = corr(x)
        r_plane = np.einsum("ij,ij->i", nrm, x - c)
        w = area * np.minimum(1.0, o.huber_m / np.maximum(np.abs(r_plane), 1e-12))
        if o.power != 2.0:  # IRLS toward an L_p fit: p > 2 leans on the worst vertices (p95, max)
            ar = np.abs(r_plane) + 1e-4
            w = w * (ar / np.sqrt(np.average(ar**2, weights=area))) ** (o.power - 2.0)
        sw = np.sqrt(w)
        rows_plane = sw[:, None] * np.einsum("ij,ijk->ik", nrm, A)  # (n, J)
        rhs_plane = sw * np.einsum("ij,ij->i", nrm, c - b)
        blocks, rhs_blocks = [rows_plane], [rhs_plane]
        if o.point_to_point_weight > 0:
            sb = math.sqrt(o.point_to_point_weight)
            blocks.append(((sb * sw)[:, None, None] * A).reshape(3 * n, J))
            rhs_blocks.append(((sb * sw)[:, None] * (c - b)).ravel())
        sl = math.sqrt(o.regularisation)
        M = np.vstack(blocks + [sl * np.diag(1.0 / span)])
        rhs = np.concatenate(rhs_blocks + [sl * q_ref / span])
        Rm, y = _reduce(M, rhs)
        q_new = lsq_linear(Rm, y, bounds=(lo, hi), method="bvls").x
        q_new = model.clip(q_new)  # bvls can leave bounds by rounding
        step = float(np.max(np.abs(q_new - q)))
        q = q_new
        if step < o.step_tol_m:
            break
    return q, it


def _reduce(M, rhs):
    """(R, y) with ||M q - rhs||^2 = ||R q - y||^2 + const, R (J, J) upper triangular.

    R from the Cholesky factor of the Gram matrix M^T M (J = 29: one small GEMM, far cheaper
    than a QR of the (n + J) x J stack on a busy machine), y = R^-T M^T rhs; the Tikhonov
    rows keep M^T M positive definite. Falls back to a thin QR if Cholesky fails."""
    import scipy.linalg as sl

    try:
        R = sl.cholesky(M.T @ M, lower=False)
        return R, sl.solve_triangular(R, M.T @ rhs, trans="T", lower=False)
    except np.linalg.LinAlgError:
        Q, R = np.linalg.qr(M)
        return R, Q.T @ rhs


def _try_predict(model: ShapeModel, q, pressure_pa) -> tuple[np.ndarray | None, str]:
    """(skin (n, 3) [m], "") of ``model.predict``, or (None, reason) where the predictor reached
    no equilibrium there (it raises RuntimeError): such a trial is skipped, not planned on."""
    if model.predict is None:
        return None, "the model has no predictor"
    try:
        return model.predict(q, pressure_pa), ""
    except RuntimeError as exc:
        return None, str(exc)


def polish(
    model: ShapeModel,
    q,
    pressure_pa,
    corr: _Correspondences,
    options: LsqOptions | None = None,
    x=None,
    err: PredictedError | None = None,
) -> tuple[np.ndarray, np.ndarray, PredictedError, int, int]:
    """Step 4: bounded Gauss-Newton steps from joints q (J,) [m] at bar pressures (B,) [Pa]
    against the target surface of ``corr`` (its pose fixed), kept only while the predicted
    p95 skin -> target distance drops.

    One step: e = x_fem(q) - (b + A q), then for each p in ``polish_powers`` one IRLS L_p
    solve of :func:`solve_linear` from q, giving q_p; trials q + t (q_p - q), t in
    ``polish_fractions`` (inside the box: it is convex), each predicted with x_fem. The trial
    with the lowest p95 replaces q if it is lower by more than ``polish_min_drop_m``; if none is, one sweep of single-
    joint moves q +- h e_j (once per call) is tried the same way. ``x``, ``err``: the prediction at
    q and its error, when already known. Returns (q, x, err, predictions, accepted steps)."""
    o = options or LsqOptions()
    if model.predict is None:
        raise ValueError("polish needs a predictor (ShapeModel.predict)")
    q = model.clip(q)
    n = 0
    if x is None:
        x = model.predict(q, pressure_pa)
        n += 1
    if err is None:
        err = skin_error(x, corr.surface, model.region)
    accepted = 0
    swept = False
    tol = float(o.polish_min_drop_m)

    def better(best):
        return best is not None and best[2].p95_m < err.p95_m - tol

    def trial(q_t, best):
        nonlocal n
        x_t, _ = _try_predict(model, q_t, pressure_pa)
        n += 1
        if x_t is None:  # no equilibrium there: not a trial
            return best
        e_t = skin_error(x_t, corr.surface, model.region)
        return (q_t, x_t, e_t) if best is None or e_t.p95_m < best[2].p95_m else best

    for _ in range(max(0, int(o.polish_steps))):
        defect = x - model.linear(q)
        best = None
        for pw in o.polish_powers:
            q_p, _ = solve_linear(
                model, corr, defect_m=defect, q_init=q, options=replace(o, icp_iterations=1, power=float(pw))
            )
            for t in o.polish_fractions:
                q_t = model.clip(q + float(t) * (q_p - q))
                if np.max(np.abs(q_t - q)) >= o.step_tol_m:
                    best = trial(q_t, best)
        if not better(best) and not swept:
            swept = True  # derivative-free fallback on the reported metric itself
            for h in o.polish_coordinate_steps_m:
                for j in range(model.n_joints):
                    for s in (float(h), -float(h)):
                        q_t = q.copy()
                        q_t[j] += s
                        q_t = model.clip(q_t)
                        if abs(q_t[j] - q[j]) >= o.step_tol_m:
                            best = trial(q_t, best)
                if better(best):
                    break
        if best is None or not better(best):
            break
        q, x, err = best
        accepted += 1
    return q, x, err, n, accepted


@dataclass
class ShellRefine:
    """Result of :func:`refine_on_shell`: the plan on the shell."""

    q: np.ndarray
    skin_m: np.ndarray
    error: PredictedError
    p95_start_m: float  # the shell's predicted p95 at the joints it started from
    predictions: int  # shell solves (each with its tangent)
    accepted: int  # steps kept
    failures: list = field(default_factory=list)  # reasons of trials that reached no equilibrium


def refine_on_shell(model: ShapeModel, q, pressure_pa, corr: _Correspondences, options: LsqOptions) -> ShellRefine:
    """Step 5: Gauss-Newton on the shell (``model.tangent``) from joints q (J,) [m] at fixed
    bar pressures, against the target surface of ``corr`` (its pose fixed).

    Step k: the shell's state x_k at q_k (at ``model.tangent_fidelity``) and its tangent
    A_k = dx/dq there; the model
    x(q) = x_k + A_k (q - q_k) replaces the Laplacian's in the bounded least squares of step 2
    (no defect term: the linearisation is the shell's own), solved for every L_p in
    ``polish_powers`` inside the joint limits and a trust region of ``shell_step_m`` per joint
    around q_k. Each solution is solved on the shell (coupled and reference continue from the
    nearest state reached before: the path the robot follows); the lowest predicted p95 is kept if it is
    lower than the current one by more than ``polish_min_drop_m``, else the trust region is
    halved. ``shell_steps`` steps at most; a trust region below ``step_tol_m`` ends it.

    Unlike polish (step 4), whose Jacobian is the Laplacian's and whose residual the shell
    corrects, the shell's own Jacobian bends the patches and feels the jammed bars: a few
    steps reach what the defect correction approaches over many."""
    tangent = model.tangent
    if tangent is None:
        raise ValueError("refine_on_shell needs the shell's tangent (ShapeModel.tangent)")
    o = options
    q = model.clip(q)
    x, A = tangent(q, pressure_pa)
    err = skin_error(x, corr.surface, model.region)
    out = ShellRefine(q, x, err, err.p95_m, 1, 0)
    radius = float(o.shell_step_m)
    for _ in range(int(o.shell_steps)):
        if radius < o.step_tol_m:
            break
        lin = replace(
            model,
            A=A,
            b=x - A @ q,
            lower_m=np.maximum(model.lower_m, q - radius),
            upper_m=np.minimum(model.upper_m, q + radius),
            predict=None,
            tangent=None,
        )
        best = None
        for pw in o.polish_powers:
            q_p, _ = solve_linear(lin, corr, q_init=q, q_ref=q, options=replace(o, power=float(pw)))
            q_p = model.clip(q_p)
            if np.max(np.abs(q_p - q)) < o.step_tol_m or (best is not None and np.array_equal(q_p, best[0])):
                continue
            try:
                x_t, A_t = tangent(q_p, pressure_pa)
            except RuntimeError as exc:  # no equilibrium there: not a trial
                out.failures.append(str(exc))
                continue
            finally:
                out.predictions += 1
            e_t = skin_error(x_t, corr.surface, model.region)
            if best is None or e_t.p95_m < best[3].p95_m:
                best = (q_p, x_t, A_t, e_t)
        if best is None or best[3].p95_m >= err.p95_m - o.polish_min_drop_m:
            radius *= 0.5
            continue
        q, x, A, err = best
        out.accepted += 1
    out.q, out.skin_m, out.error = q, x, err
    return out


BAR_SEARCHES = ("greedy", "uniform")
_BAR_PATCH = re.compile(r"^patch_(\d+)_")


def bar_patches(model: ShapeModel) -> np.ndarray:
    """Patch index (as in ``ShapeModel.patch_of_vertex``) of every bar, -1 when unknown.

    ``ShapeModel.bar_patch`` when the model has it (from the physics scene), else by name: a bar
    ``patch_NN_x`` belongs to the patch of joint ``patch_NN`` (its index in ``joint_names``:
    patches and actuators share their numbering), else to patch NN - 1."""
    if model.bar_patch is not None:
        return np.asarray(model.bar_patch, int).reshape(len(model.bar_names))
    joints = {n: i for i, n in enumerate(model.joint_names)}
    out = np.full(len(model.bar_names), -1, int)
    for k, name in enumerate(model.bar_names):
        m = _BAR_PATCH.match(str(name))
        if m:
            out[k] = joints.get(f"patch_{m.group(1)}", int(m.group(1)) - 1)
    return out


MIRROR_TOL_M = 0.01  # a patch's mirrored centroid must lie this close to another patch's centroid [m]


def mirror_bars(model: ShapeModel, tol_m: float = MIRROR_TOL_M) -> np.ndarray:
    """Index of every bar's mirror bar across the robot's sagittal plane y = 0 (mannequin_base:
    x forward, y left, z up), -1 for none. Patches mirror when the rest-skin centroid of one,
    y negated, lies within ``tol_m`` [m] of the other's (a patch on the midline mirrors itself:
    its bars get -1); their bars pair by the name's suffix after ``patch_NN`` (else by order)."""
    out = np.full(len(model.bar_names), -1, int)
    if model.patch_of_vertex is None:
        return out
    patch = np.asarray(model.patch_of_vertex)
    bar_patch = bar_patches(model)
    ids = [k for k in np.unique(bar_patch[bar_patch >= 0]) if np.any(patch == k)]
    if len(ids) < 2:
        return out
    cent = np.array([model.b[patch == k].mean(axis=0) for k in ids])
    mirrored = cent * np.array([1.0, -1.0, 1.0])
    dist = np.linalg.norm(mirrored[:, None, :] - cent[None, :, :], axis=2)
    partner = {}
    for i, k in enumerate(ids):
        j = int(np.argmin(dist[i]))
        if dist[i, j] <= tol_m and j != i and int(np.argmin(dist[j])) == i:
            partner[int(k)] = int(ids[j])

    def suffix(b):
        m = _BAR_PATCH.match(str(model.bar_names[b]))
        return str(model.bar_names[b])[m.end() :] if m else None

    for k, j in partner.items():
        mine, theirs = np.flatnonzero(bar_patch == k), np.flatnonzero(bar_patch == j)
        if len(mine) != len(theirs):
            continue
        by_suffix = {suffix(b): b for b in theirs}
        if all(suffix(b) is not None for b in mine) and set(by_suffix) == {suffix(b) for b in mine}:
            pairs = [(b, by_suffix[suffix(b)]) for b in mine]
        else:
            pairs = list(zip(mine, theirs))
        for b, c in pairs:
            out[b] = c
    return out


def patch_residuals(model: ShapeModel, distance_m, rank: str = "p95") -> np.ndarray:
    """Residual [m] of every patch (p95 or mean of its vertices' skin -> target distances
    ``distance_m`` (n,)); NaN for a patch without vertices. Length: highest patch index + 1."""
    if rank not in ("p95", "mean"):
        raise ValueError(f"unknown bar_search_rank {rank!r}: expected 'p95' or 'mean'")
    patch = np.asarray(model.patch_of_vertex)
    d = np.asarray(distance_m, float)
    out = np.full(int(max(patch.max(initial=-1), bar_patches(model).max(initial=-1))) + 1, np.nan)
    for k in range(len(out)):
        sel = patch == k
        if sel.any():
            out[k] = float(np.percentile(d[sel], 95) if rank == "p95" else d[sel].mean())
    return out


@dataclass
class BarSearch:
    """Result of :func:`search_bars`: the plan it ends at and what it spent."""

    q: np.ndarray  # (J,) [m]
    pressure_pa: np.ndarray  # (B,) [Pa]
    skin_m: np.ndarray  # (n, 3) [m] prediction at (q, pressure_pa)
    error: PredictedError
    predictions: int
    steps: list  # Plan.bar_steps
    summary: dict  # Plan.bar_search


def search_bars(
    model: ShapeModel,
    q,
    pressure_pa,
    corr: _Correspondences,
    options: LsqOptions | None = None,
    x=None,
    err: PredictedError | None = None,
) -> BarSearch:
    """Greedy per-bar jamming from joints q (J,) [m] and bar pressures (B,) [Pa] (usually all
    vented) against the target surface of ``corr`` (its pose fixed); see the module docstring.

    A candidate costs 1 + ``bar_search_resolve`` predictions (the bar jammed at q, then each
    re-solve), the control of a round ``bar_search_resolve``. ``x``, ``err``: the prediction at
    (q, pressure_pa) and its error, when known. The summary (``BarSearch.summary``) holds
    p95_start_m (the plan searched from), p95_start_resolved_m (the lower of it and its
    re-solve without a new bar: what the bars are measured against), p95_end_m [m],
    predictions, rounds, the stop reason and every candidate tried (bar, bars, patch(es), round,
    p95_m). Where no bar is kept but the re-solve without one predicts lower, the result is that
    re-solve (bars unchanged)."""
    o = options or LsqOptions()
    if model.predict is None:
        raise ValueError("search_bars needs a predictor (ShapeModel.predict)")
    if model.patch_of_vertex is None:
        raise ValueError("search_bars needs the skin's patch labels (ShapeModel.patch_of_vertex)")
    q = model.clip(q)
    p = model.check_pressures(pressure_pa).copy()
    jam = float(np.clip(o.bar_search_pressure_pa, model.pressure_min_pa, model.pressure_max_pa))
    if jam >= 0.0:
        raise ValueError(f"bar_search_pressure_pa {o.bar_search_pressure_pa} Pa jams nothing: give a vacuum (< 0)")
    n = 0
    if x is None:
        x = model.predict(q, p)
        n += 1
    if err is None:
        err = skin_error(x, corr.surface, model.region)
    budget = max(0, int(o.bar_search_budget))
    resolve = max(0, int(o.bar_search_resolve))
    min_gain = float(o.bar_search_min_gain_m)
    solve_o = replace(o, power=2.0)
    bar_patch = bar_patches(model)
    mirror = mirror_bars(model) if o.bar_search_mirror else np.full(len(p), -1, int)
    steps, tried, failed = [], [], set()
    start_p95 = start_resolved_p95 = err.p95_m
    rounds, stop, any_change, failure = 0, "", False, ""

    def describe(group):
        names = [str(model.bar_names[b]) for b in group]
        return {
            "bar": " + ".join(names),
            "bars": names,
            "patch": int(bar_patch[group[0]]),
            "patches": [int(bar_patch[b]) for b in group],
        }

    def score(p_c, q0, x0=None):
        """(err, q, x) of the lowest p95 for pressures p_c from joints q0: predicted at q0
        (unless x0, the prediction there, is given; then q0 itself is not a result), then
        re-solved ``resolve`` times by defect correction. None if nothing was predicted."""
        nonlocal n, any_change, failure
        if x0 is None:
            x0, why = _try_predict(model, q0, p_c)
            n += 1
            if x0 is None:
                failure = why
                return None
            any_change = any_change or not np.array_equal(x0, x)
            best = (skin_error(x0, corr.surface, model.region), q0, x0)
        else:
            best = None
        q_k, x_k = q0, x0
        for _ in range(resolve):
            q_n, _ = solve_linear(model, corr, defect_m=x_k - model.linear(q_k), q_init=q_k, options=solve_o)
            if np.max(np.abs(q_n - q_k)) < o.step_tol_m:
                break
            x_n, why = _try_predict(model, q_n, p_c)
            n += 1
            if x_n is None:
                failure = why
                break
            e_n = skin_error(x_n, corr.surface, model.region)
            if best is None or e_n.p95_m < best[0].p95_m:
                best = (e_n, q_n, x_n)
            q_k, x_k = q_n, x_n
        return best

    while True:
        free = [b for b in range(len(p)) if p[b] > jam and bar_patch[b] >= 0]
        if not free:
            stop = "every bar jammed" if np.any(bar_patch >= 0) else "no bar belongs to a known patch"
            break
        res = patch_residuals(model, err.distance_m, o.bar_search_rank)
        with_bars = sorted({int(bar_patch[b]) for b in free if np.isfinite(res[bar_patch[b]])}, key=lambda k: -res[k])
        worst = with_bars[: max(1, int(o.bar_search_patches))]
        cands = []  # groups of bars jammed together: a bar, with its mirror bar where it has a free one
        for b in (b for k in worst for b in free if bar_patch[b] == k):
            group = (b,) if mirror[b] < 0 or mirror[b] not in free else tuple(sorted((b, int(mirror[b]))))
            if group not in cands and group not in failed:
                cands.append(group)
        cost = 1 + resolve
        if budget - n < cost:
            stop = f"prediction budget ({budget}) used"
            break
        rounds += 1
        control = score(p, q, x) if resolve > 0 and budget - n >= resolve + cost else None
        ref_p95 = err.p95_m if control is None else min(err.p95_m, control[0].p95_m)
        resolved_p95 = err.p95_m if control is None else control[0].p95_m
        best = None
        cut = False
        for group in cands:
            if budget - n < cost:
                cut = True
                break
            p_c = p.copy()
            p_c[list(group)] = jam
            scored = score(p_c, q)
            if scored is None:  # no equilibrium with this bar jammed: recorded, not tried again
                failed.add(group)
                tried.append({**describe(group), "round": rounds, "p95_m": float("nan"), "failed": failure})
                continue
            e_c, q_c, x_c = scored
            tried.append({**describe(group), "round": rounds, "p95_m": float(e_c.p95_m)})
            if ref_p95 - e_c.p95_m > min_gain and (best is None or e_c.p95_m < best[1].p95_m):
                best = (group, e_c, q_c, x_c)
        if rounds == 1:
            start_resolved_p95 = resolved_p95
        if best is None:
            this_round = [c for c in tried if c["round"] == rounds]
            if cut:
                stop = f"prediction budget ({budget}) used"
            elif this_round and all("failed" in c for c in this_round):
                stop = f"no prediction with a bar jammed reached an equilibrium: {failure}"
            elif any_change or not this_round:
                stop = f"no bar of the {len(worst)} worst patches lowers the p95 by more than {min_gain * 1e3:.2g} mm"
            else:
                stop = f"jamming does not change the {model.fidelity} prediction"
            if control is not None and control[0].p95_m < err.p95_m - o.polish_min_drop_m:
                err, q, x = control  # the joints re-solved without a new bar predict lower: keep them
                stop += "; the joints re-solved without a new bar kept"
            break
        group, e_c, q_c, x_c = best
        steps.append(
            {
                **describe(group),
                "pressure_pa": jam,
                "p95_before_m": float(err.p95_m),
                "p95_resolved_m": float(resolved_p95),
                "p95_after_m": float(e_c.p95_m),
                "gain_m": float(ref_p95 - e_c.p95_m),
            }
        )
        p[list(group)] = jam
        q, x, err = q_c, x_c, e_c
    summary = {
        "mode": "greedy",
        "p95_start_m": float(start_p95),
        "p95_start_resolved_m": float(min(start_p95, start_resolved_p95)),
        "p95_end_m": float(err.p95_m),
        "predictions": n,
        "budget": budget,
        "rounds": rounds,
        "stop": stop,
        "patches_per_round": int(o.bar_search_patches),
        "min_gain_m": min_gain,
        "tried": tried,
    }
    return BarSearch(q, p, x, err, n, steps, summary)


def bar_search_note(steps: list, summary: dict) -> str:
    """One line for a plan's message: the bars kept and what each bought [mm]."""
    if not summary:
        return ""
    kept = ", ".join(
        f"{s['bar']} (p95 {s['p95_before_m'] * 1e3:.2f} -> {s['p95_after_m'] * 1e3:.2f} mm)" for s in steps
    )
    count = sum(len(st.get("bars", [st["bar"]])) for st in steps)
    head = f"per-bar search jammed {count} bar{'s' if count != 1 else ''}"
    return (
        f"{head}{': ' + kept if kept else ''} ({summary['predictions']} predictions, "
        f"{summary['rounds']} round{'s' if summary['rounds'] != 1 else ''}; {summary['stop']})"
    )


def _uniform_bars(model: ShapeModel, label: str) -> np.ndarray:
    nb = len(model.bar_names)
    if label == "vented":
        return np.zeros(nb)
    if label == "jammed":
        return np.full(nb, model.pressure_min_pa)
    raise ValueError(f"unknown bar candidate {label!r}: expected 'vented' or 'jammed'")


def plan_lsq(model: ShapeModel, target: Target, options: LsqOptions | None = None, check_frame: bool = True) -> Plan:
    """Plan by bounded least squares on the linear response, refined with the predictor."""
    o = options or LsqOptions()
    t0 = time.perf_counter()
    if check_frame:
        check_near_robot(target, model.b)
    times = {}
    corr0 = _Correspondences(target)
    poser = _Poser(target, o)
    times["prepare"] = time.perf_counter() - t0
    t = time.perf_counter()
    q_lin, iters = solve_linear(model, corr0, options=o)
    times["linear"] = time.perf_counter() - t
    if model.predict is None:
        # align to the *planned* skin, never the rest skin: a reachable target in place stays
        # put (aligning to the rest skin would absorb part of the deformation into a rigid motion)
        tg, corr, T = target, corr0, np.eye(4)
        for _ in range(max(0, o.align_rounds)):
            tg, T = poser(tg, T, model.linear(q_lin))
            corr = _Correspondences(tg)
            q_lin, it2 = solve_linear(model, corr, q_init=q_lin, options=o)
            iters += it2
        lin_err = skin_error(model.linear(q_lin), corr.surface, model.region)
        return Plan(
            "lsq",
            list(model.joint_names),
            q_lin,
            list(model.bar_names),
            np.zeros(len(model.bar_names)),
            lin_err,
            "linear",
            model.linear(q_lin),
            model.faces,
            lin_err,
            time.perf_counter() - t0,
            times,
            0,
            f"linear model only ({iters} ICP iterations): no predictor to refine with",
            [],
            T,
        )
    best = None
    failures = []  # reasons of the predictions that reached no equilibrium
    by_label = {}  # label -> best state (err, q, x, T, corr, p, description) of that bar configuration
    predictions = 0
    candidates = []
    t = time.perf_counter()
    rounds = max(o.refine_iterations, o.align_rounds)
    for label in o.bar_candidates:
        p = _uniform_bars(model, label)
        q, tg, corr, T = q_lin.copy(), target, corr0, np.eye(4)
        cand_best = None
        for r in range(rounds + 1):
            x, why = _try_predict(model, q, p)
            predictions += 1
            if x is None:  # no equilibrium at these joints: the candidate keeps its best so far
                failures.append(why)
                break
            err = skin_error(x, corr.surface, model.region)
            if cand_best is None or err.p95_m < cand_best[0].p95_m:
                cand_best = (err, q.copy(), x, T, corr)
            if r == rounds:
                break
            if r < o.align_rounds:  # the target onto the predicted skin of this plan (pose is free)
                tg, T = poser(tg, T, x)
                corr = _Correspondences(tg)
            defect = x - model.linear(q) if r < o.refine_iterations else None
            q, _ = solve_linear(model, corr, defect_m=defect, q_init=q, options=o)
        if cand_best is None:
            candidates.append((f"{label} (no equilibrium)", float("nan")))
            state = None
        else:
            candidates.append((label, float(cand_best[0].p95_m)))
            state = (*cand_best, p, label)
        if o.per_patch_candidate and model.patch_of_vertex is not None and model.push_dir is not None:
            tg_pp, T_pp = poser(target, np.eye(4), model.b) if o.align_rounds else (target, np.eye(4))
            q_pp = per_patch_commands(model, tg_pp)
            x, why = _try_predict(model, q_pp, p)
            predictions += 1
            if x is None:
                failures.append(why)
                candidates.append((f"{label}, per-patch seed (no equilibrium)", float("nan")))
            else:
                corr_pp = _Correspondences(tg_pp)
                err = skin_error(x, corr_pp.surface, model.region)
                candidates.append((f"{label}, per-patch seed", float(err.p95_m)))
                if state is None or err.p95_m < state[0].p95_m:
                    state = (err, q_pp, x, T_pp, corr_pp, p, f"{label} (the per-patch plan predicted lower: kept)")
        if state is None:
            continue
        by_label[label] = state
        if best is None or state[0].p95_m < best[0].p95_m:
            best = state
    if best is None:
        raise RuntimeError(
            f"no candidate plan reached an equilibrium of the {model.fidelity} predictor: "
            + (failures[-1] if failures else "no bar candidates")
        )
    times["refine"] = time.perf_counter() - t
    t = time.perf_counter()
    steps = 0
    bar_steps, bar_summary, note = [], {}, ""
    search = o.bar_search == "greedy" and o.refine_iterations > 0 and "vented" in by_label
    if o.bar_search == "greedy" and o.refine_iterations > 0 and not search:
        note = "; per-bar search not run: it starts from all vented, which bar_candidates does not include"
    on_shell = o.shell_steps > 0 and model.tangent is not None
    # the Laplacian does not see the bars: with the shell steps on, the per-bar search runs on the shell
    bars_on_shell = search and on_shell and model.fidelity == "laplacian"
    if bars_on_shell:
        search, best = False, by_label["vented"]

    def polished(state):
        nonlocal predictions, steps
        err, q, x, T, corr, p, label = state
        q, x, err, n_pol, k = polish(model, q, p, corr, o, x=x, err=err)
        predictions += n_pol
        steps += k
        return (err, q, x, T, corr, p, label)

    if search:
        # the polished all-vented plan, then bars jammed one at a time, then polished again
        err, q, x, T, corr, p, label = polished(by_label["vented"])
        times["polish"] = time.perf_counter() - t
        t = time.perf_counter()
        found = search_bars(model, q, p, corr, o, x=x, err=err)
        times["bar_search"] = time.perf_counter() - t
        t = time.perf_counter()
        predictions += found.predictions
        bar_steps, bar_summary = found.steps, found.summary
        state = (
            found.error,
            found.q,
            found.skin_m,
            T,
            corr,
            found.pressure_pa,
            f"{label}, then per bar" if found.steps else label,
        )
        if found.steps:
            state = polished(state)
            bar_summary["p95_polished_m"] = float(state[0].p95_m)
        note = "; " + bar_search_note(bar_steps, bar_summary)
        others = [v for k, v in by_label.items() if k != "vented"]
        other = min(others, key=lambda v: v[0].p95_m) if others else None
        if other is not None and other[0].p95_m < state[0].p95_m:
            other = polished(other)
            if other[0].p95_m < state[0].p95_m:
                note += f"; uniform {other[6]} predicted lower than the per-bar plan: kept"
                state, bar_steps = other, []
        err, q, x, T, corr, p, label = state
        times["polish"] = times.get("polish", 0.0) + time.perf_counter() - t
    else:
        if o.refine_iterations > 0:  # refine_iterations = 0: no predictor refine at all, so no polish either
            best = polished(best)
        err, q, x, T, corr, p, label = best
        times["polish"] = time.perf_counter() - t
    fidelity = model.fidelity
    if on_shell:
        t = time.perf_counter()
        try:
            sh = refine_on_shell(model, q, p, corr, o)
        except RuntimeError as exc:  # no shell equilibrium at the plan: the plan stands as it is
            unsearched = ", bars not searched" if bars_on_shell else ""
            note += f"; not refined on the shell ({model.tangent_fidelity}{unsearched}): {exc}"
        else:
            q, x, err, fidelity = sh.q, sh.skin_m, sh.error, model.tangent_fidelity
            predictions += sh.predictions
            note += (
                f"; refined on the shell ({fidelity}): p95 {sh.p95_start_m * 1e3:.2f} -> {err.p95_m * 1e3:.2f} mm, "
                f"{sh.accepted} of {o.shell_steps} steps kept, {sh.predictions} shell solves"
            )
            times["shell"] = time.perf_counter() - t
            tangent = model.tangent
            if bars_on_shell and tangent is not None:
                t = time.perf_counter()
                shell = replace(
                    model,
                    predict=lambda qq, pp: tangent(qq, pp, jacobian=False)[0],
                    fidelity=fidelity,
                    tangent=None,
                )
                found = search_bars(shell, q, p, corr, o, x=x, err=err)
                predictions += found.predictions
                bar_steps, bar_summary = found.steps, found.summary
                q, p, x, err = found.q, found.pressure_pa, found.skin_m, found.error
                times["bar_search"] = time.perf_counter() - t
                t = time.perf_counter()
                if found.steps:
                    label += ", then per bar on the shell"
                    try:
                        again = refine_on_shell(model, q, p, corr, o)
                    except RuntimeError as exc:
                        note += f"; the jammed plan not refined again: {exc}"
                    else:
                        q, x, err = again.q, again.skin_m, again.error
                        predictions += again.predictions
                        bar_summary["p95_polished_m"] = float(err.p95_m)
                note += "; on the shell, " + bar_search_note(bar_steps, bar_summary)
                times["shell"] += time.perf_counter() - t
    lin_at_q = skin_error(model.linear(q), corr.surface, model.region)
    msg = (
        f"bounded least squares ({iters} ICP iterations), refined with {model.fidelity} "
        f"({predictions} predictions); bars {label}; {steps} polish steps kept{note}"
    )
    return Plan(
        "lsq",
        list(model.joint_names),
        q,
        list(model.bar_names),
        p,
        err,
        fidelity,
        x,
        model.faces,
        lin_at_q,
        time.perf_counter() - t0,
        times,
        predictions,
        msg,
        candidates,
        T,
        list(bar_steps),
        dict(bar_summary),
    )


def normal_pairs(surface: TargetSurface, x, normals, max_m: float = 0.05) -> np.ndarray:
    """Paired target points of x (n, 3): the nearest hit of the line x + s n on the target
    (|s| <= max_m, "normal shooting"), else the closest point. Closest points alone under-
    estimate a bump's height (the nearest point lies on its flank); the paper's eq. 6-11
    assume paired points."""
    import open3d as o3d

    o = (np.asarray(x, float) - surface.origin).astype(np.float32)
    n = np.asarray(normals, np.float32)
    rays = np.vstack([np.hstack([o, n]), np.hstack([o, -n])])
    t = surface.scene.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy().reshape(2, -1)
    s = np.where(t[0] <= t[1], t[0], -t[1])
    hit = np.abs(s) <= max_m
    out = surface.closest(x)["points"]
    out[hit] = x[hit] + s[hit, None] * normals[hit]
    return out


def per_patch_commands(model: ShapeModel, target: Target) -> np.ndarray:
    """Joint positions (J,) [m] by the paper's per-patch rule (eq. 11) plus mean platform shifts."""
    if model.patch_of_vertex is None or model.push_dir is None:
        raise ValueError("per_patch needs the skin's patch labels and the actuators' push directions")
    surface = TargetSurface(target.vertices, target.faces)
    x0 = model.linear(np.zeros(model.n_joints))
    nrm = vertex_normals(x0, model.faces)
    c = normal_pairs(surface, x0, nrm)
    patch = np.asarray(model.patch_of_vertex)
    a = len(model.push_dir)
    q = np.zeros(model.n_joints)
    plat = np.asarray(model.platform_of_actuator) if model.platform_of_actuator is not None else -np.ones(a, int)
    shift = np.zeros((a, 3))
    platform_dir = model.platform_dir if model.platform_dir is not None else np.zeros((0, 3))
    for k, e in enumerate(platform_dir):
        on = np.isin(patch, np.flatnonzero(plat == k))
        if on.any():
            q[a + k] = float(np.mean((c[on] - x0[on]) @ e))
    q = model.clip(q)
    for k, e in enumerate(platform_dir):
        shift[plat == k] = q[a + k] * e
    x_shift = x0 + np.where(patch[:, None] >= 0, shift[np.maximum(patch, 0)], 0.0)
    c = normal_pairs(surface, x_shift, nrm)  # re-pair after the platforms moved
    for i in range(a):
        sel = patch == i
        if not sel.any():
            continue
        p_bar = x_shift[sel].mean(axis=0)
        q_bar = c[sel].mean(axis=0)
        q[i] = float((q_bar - p_bar) @ model.push_dir[i])  # eq. 11
    return model.clip(q)


def plan_per_patch(model: ShapeModel, target: Target, check_frame: bool = True, align: bool = True) -> Plan:
    """The paper's per-patch plan (eq. 11), predicted with the same predictor as ``lsq``."""
    t0 = time.perf_counter()
    if check_frame:
        check_near_robot(target, model.b)
    target, T = align_target(target, model.b) if align else (target, np.eye(4))
    q = per_patch_commands(model, target)
    p = np.zeros(len(model.bar_names))
    surface = TargetSurface(target.vertices, target.faces)
    lin = skin_error(model.linear(q), surface, model.region)
    if model.predict is None:
        x, err, fid, n = model.linear(q), lin, "linear", 0
    else:
        x = model.predict(q, p)
        err, fid, n = skin_error(x, surface, model.region), model.fidelity, 1
    return Plan(
        "per_patch",
        list(model.joint_names),
        q,
        list(model.bar_names),
        p,
        err,
        fid,
        x,
        model.faces,
        lin,
        time.perf_counter() - t0,
        {},
        n,
        "per-patch centroid strokes (paper eq. 11), bars vented",
        [],
        T,
    )


def plan(model: ShapeModel, target: Target, method: str = "lsq", options: LsqOptions | None = None) -> Plan:
    """Plan with ``method`` 'lsq' (default) or 'per_patch'."""
    if method in ("", "lsq"):
        return plan_lsq(model, target, options)
    if method == "per_patch":
        return plan_per_patch(model, target, align=(options or LsqOptions()).align_rounds > 0)
    raise ValueError(f"unknown planning method {method!r}: expected 'lsq' or 'per_patch'")
