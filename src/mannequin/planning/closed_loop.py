"""Imitate until the scan agrees: command corrections from the registered scan (ROS-free).

The open-loop trial moves the robot to the plan, scans it and evaluates the scan against the
target; the scan then shows how far the real robot is from the planner's model. The closed
loop uses it. One round k (k = 1 is the plan):

1. **Scan into the robot frame.** The evaluation registered the scan onto the target
   (points ``aligned`` in the target's frame). The plan placed the target in the robot
   frame by ``target_to_robot`` (T). ``T aligned`` is rigidly moved onto the loop's belief
   of the skin (ICP, closest points on the belief mesh, trimmed): R. The scan is then
   ``R T aligned`` in the robot frame, and the target as the evaluation saw it is at ``R T``.
2. **Measure the skin.** The belief b_k (n, 3) is the skin the loop expects at the
   commands q_k: the plan's prediction in round 1, the last measured skin moved by the
   Jacobian afterwards (b_k = s_{k-1} + A (q_k - q_{k-1})). Each vertex's measured position
   is s_i = b_i + d_i n_i, d_i where the line b_i + t n_i meets the plane fitted to the
   scan's ``measure_neighbours`` nearest points (a vertex is measured when that point lies
   within ``measure_max_offset_m`` of b_i and has a scan point within
   ``measure_max_gap_m``; elsewhere, holes and unseen skin, s_i = b_i).
3. **Correct the Jacobian** (round k >= 2, Broyden's rank-one update): with
   dq = q_k - q_{k-1}, ds = s_k - s_{k-1} on the vertices measured in both rounds,
   A <- A + (ds - A dq) dq^T / (dq^T dq). Round 1 starts from ``jacobian``: the predictor's
   linear response (``ShapeModel.A``), the shell's tangent at the state it predicts for the
   plan (``Predictor.tangent_response``: the patches bend, jammed bars stiffen them), or
   finite differences of a fidelity level. Steps shorter than ``broyden_min_step_m`` update nothing
   (the scan's noise would dominate).
4. **Stop or solve.** Stop when the achieved p95 is at or below ``tolerance_m``, when the
   last round lowered the best achieved p95 by less than ``min_improvement_m``, or after
   ``max_rounds``. Otherwise solve the planner's bounded least squares
   (:func:`mannequin.planning.planner.solve_linear`) on a linearisation against the target
   at ``R T``: with ``correct_on: scan`` of the scan's own points (``correction_points`` of
   them), each riding on the measured skin's triangle it lies on, P(q) = P + A_P (q - q_k)
   with A_P the barycentric blend of the triangle's rows of A, equal weights (the scan samples
   the skin by area, and its p95 is the evaluation's measure); with ``vertices`` of the
   measured skin vertices, x(q) = s_k + A (q - q_k), area-weighted (the planner's measure;
   vertices moved along the belief's normals sample the skin unevenly where it slid
   sideways, so their p95 reads low); inside the joint limits and a
   trust region of ``max_step_m`` per joint around q_k, with the least-motion term centred
   on q_k; then ``align_rounds`` times align the target onto the corrected skin and solve
   again (the target's pose is free, as in the planner). When the predicted p95 of the
   correction is not lower than the measured one by ``min_improvement_m`` the loop stops.

The linearisation starts from the best round so far (kept: "never worse than round 1"),
and the bar pressures stay those of the plan in every round: the planner chose them for the
target, and the scan's residual says nothing about which bars to jam.

Error measures: the achieved p95 is the evaluation's (scan -> target after registration);
a round's predicted p95 is over ``correct_on``'s points against the target at ``R T`` (the
plan's, round 1, over the skin vertices: the planner's measure); ``measured_p95_m`` over the
measured skin vertices.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mannequin.design.kinematics import rigid_fit

from .model import ShapeModel, shell_tangent
from .targets import Target

# scipy / open3d (planner, registration) are imported where used: the node reads LoopOptions
# at start-up without them


#: first Jacobians: the predictor's linear response, the shell's tangent at the plan, or finite
#: differences of a fidelity level at the plan
JACOBIANS = ("linear", "tangent", "laplacian", "fem_pass", "coupled", "reference")


@dataclass(frozen=True)
class LoopOptions:
    """Parameters of the closed loop (SI units); defaults in config/shape_commander.yaml ``loop.*``."""

    max_rounds: int = 4  # scan rounds at most, the plan's (open loop) included; 1 = open loop
    tolerance_m: float = 0.004  # stop once an achieved p95 is at or below this
    min_improvement_m: float = 3e-4  # a round improves when it lowers the best achieved p95 by at least this
    patience: int = 2  # stop after this many rounds in a row that did not improve
    max_step_m: float = (
        0.005  # trust region: per-joint change of a correction (halved after a round that did not improve)
    )
    jacobian: str = "tangent"  # first Jacobian: linear response, shell tangent, or finite differences at a level
    jacobian_fidelity: str = "fem_pass"  # shell level whose state the ``tangent`` Jacobian linearises
    jacobian_step_m: float = 1e-3  # finite-difference step of a ``jacobian`` fidelity level
    damping: float = 1e-9  # least-motion weight of the correction solve (LsqOptions.regularisation, centred on q_k)
    gain: float = 1.0  # fraction of the solved correction sent
    broyden: bool = True  # correct the Jacobian from each round's measured (dq, ds)
    broyden_min_step_m: float = 2e-4  # shorter steps (max |dq|) leave the Jacobian as it is
    powers: tuple = (2.0, 4.0, 8.0)  # L_p fits solved for a correction; the lowest predicted p95 is sent
    correct_on: str = "scan"  # the points a correction fits: "scan" (the scan's own points) | "vertices"
    correction_points: int = 6000  # scan points a "scan" correction fits (random subset)
    align_rounds: int = 1  # target-onto-corrected-skin alignments after the first solve
    align_iterations: int = 5
    scan_align_iterations: int = 15  # ICP iterations of the scan onto the belief
    scan_align_points: int = 6000  # scan points used by that ICP (random subset)
    measure_neighbours: int = 8  # scan points of the local plane at a vertex
    measure_max_offset_m: float = 0.02  # larger belief -> scan offsets are not measurements
    measure_max_gap_m: float = 0.004  # a measured point needs a scan point within this
    seed: int = 0

    def __post_init__(self):
        if int(self.max_rounds) < 1:
            raise ValueError(f"max_rounds must be >= 1, got {self.max_rounds}")
        for name in ("tolerance_m", "min_improvement_m", "broyden_min_step_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if int(self.patience) < 1:
            raise ValueError(f"patience must be >= 1, got {self.patience}")
        if not (math.isfinite(self.gain) and 0 < self.gain <= 1):
            raise ValueError(f"gain must be in (0, 1], got {self.gain}")
        if self.jacobian not in JACOBIANS:
            raise ValueError(f"jacobian must be one of {JACOBIANS}, got {self.jacobian!r}")
        if self.jacobian_fidelity not in ("fem_pass", "coupled", "reference"):
            raise ValueError(
                f"jacobian_fidelity must be fem_pass, coupled or reference, got {self.jacobian_fidelity!r}"
            )
        for name in ("max_step_m", "measure_max_offset_m", "measure_max_gap_m", "jacobian_step_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if not self.powers or any(not (math.isfinite(p) and p >= 2.0) for p in self.powers):
            raise ValueError(f"powers must be a non-empty tuple of numbers >= 2, got {self.powers}")
        if self.correct_on not in ("scan", "vertices"):
            raise ValueError(f"correct_on must be 'scan' or 'vertices', got {self.correct_on!r}")
        if self.measure_neighbours < 3 or self.scan_align_points < 3 or self.correction_points < 3:
            raise ValueError("measure_neighbours, scan_align_points and correction_points must be >= 3")
        if self.align_rounds < 0 or self.align_iterations < 0 or self.scan_align_iterations < 0:
            raise ValueError("align_rounds, align_iterations and scan_align_iterations must be >= 0")

    @classmethod
    def from_params(cls, params: dict, prefix: str = "loop.") -> LoopOptions:
        """Options from flat node parameters (``loop.max_rounds`` ...); unknown keys ignored."""
        names = {f.name: f.type for f in cls.__dataclass_fields__.values()}
        kw: dict[str, Any] = {}
        for k, v in params.items():
            if k.startswith(prefix) and k[len(prefix) :] in names:
                name = k[len(prefix) :]
                default = getattr(cls, name)
                kw[name] = type(default)(v) if isinstance(default, (bool, int, float, tuple)) else v
        return cls(**kw)


#: LoopOptions fields a node exposes as parameters (``loop.<name>``), with their descriptions.
OPTION_HELP = {
    "max_rounds": "scan rounds at most, the plan's (open loop) included; 1 = open loop",
    "tolerance_m": "the loop stops once an achieved p95 is at or below this [m]",
    "min_improvement_m": "a round improves when it lowers the best achieved p95 by at least this [m]",
    "patience": "stop after this many rounds in a row that did not improve",
    "max_step_m": "trust region: per-joint change of a correction [m] (halved after a round that did not improve)",
    "jacobian": "first Jacobian: 'linear' (the predictor's linear response), 'tangent' (the shell linearised at "
    "the plan's predicted state: bending and jammed bars seen) or a fidelity level (finite differences at the plan, "
    "one prediction per joint)",
    "jacobian_fidelity": "shell level whose state the 'tangent' Jacobian linearises: fem_pass | coupled | reference",
    "damping": "least-motion weight of the correction solve (centred on the best round's commands)",
    "gain": "fraction of the solved correction sent (0..1]",
    "broyden": "correct the Jacobian from each round's measured (dq, ds)",
    "correct_on": "the points a correction fits: 'scan' (the scan's own points, moved with the skin: the "
    "evaluation's measure) | 'vertices' (the measured skin vertices: the planner's)",
    "measure_max_offset_m": "a skin vertex farther than this from the scan is not measured [m]",
    "measure_max_gap_m": "a measured skin point needs a scan point within this [m]",
}


@dataclass
class Measurement:
    """The skin measured by one scan, in the robot frame."""

    skin_m: np.ndarray  # (n, 3) measured positions (the belief where not measured)
    measured: np.ndarray  # (n,) bool
    offset_m: np.ndarray  # (n,) signed belief -> scan distance along the normal (0 where not measured)
    scan_to_belief: np.ndarray  # (4, 4) R: T-moved scan -> robot frame
    scan_residual_m: float  # median distance of the ICP's kept scan points to the belief after R
    scan_points_m: np.ndarray  # (M, 3) the scan in the robot frame (``correction_points`` at most)

    @property
    def fraction(self) -> float:
        return float(np.mean(self.measured)) if self.measured.size else 0.0


@dataclass
class Round:
    """One round: commands, what was predicted for them, what the scan showed."""

    index: int  # 1-based; 1 = the plan
    joint_positions_m: np.ndarray
    bar_pressure_pa: np.ndarray
    predicted_p95_m: float  # skin vertices -> target, predicted before moving
    achieved_p95_m: float  # the evaluation's (scan -> target)
    measured_p95_m: float = math.nan  # measured skin vertices -> target (the predicted one's measure)
    measured_fraction: float = 0.0
    jacobian_change: float = 0.0  # ||A_new - A_old||_F / ||A_old||_F of this round's Broyden update
    step_m: float = 0.0  # max |q_k - q_{k-1}| [m]
    time_s: float = 0.0  # wall time of the loop's own work in this round (measure, update, solve) [s]
    info: dict = field(default_factory=dict)  # the caller's (evaluation details, scan path, ...)

    def to_dict(self) -> dict:
        return {
            "round": self.index,
            "joint_positions_m": self.joint_positions_m.tolist(),
            "bar_pressure_pa": self.bar_pressure_pa.tolist(),
            "predicted_p95_m": self.predicted_p95_m,
            "achieved_p95_m": self.achieved_p95_m,
            "measured_p95_m": self.measured_p95_m,
            "measured_fraction": self.measured_fraction,
            "jacobian_change": self.jacobian_change,
            "step_m": self.step_m,
            "loop_time_s": self.time_s,
        }


@dataclass
class Proposal:
    """What to do after a round: the next commands, or stop (``joint_positions_m`` None)."""

    joint_positions_m: np.ndarray | None
    bar_pressure_pa: np.ndarray
    predicted_p95_m: float
    reason: str

    @property
    def stop(self) -> bool:
        return self.joint_positions_m is None


def align_points(
    points, surface, iterations: int = 15, max_points: int = 6000, seed: int = 0
) -> tuple[np.ndarray, float]:
    """Rigid transform (4, 4) moving ``points`` (N, 3) onto ``surface`` by ICP (closest points,
    pairs beyond 2.5 x the median distance dropped), and the median distance after it [m]."""
    pts = np.asarray(points, float)
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(seed).choice(len(pts), max_points, replace=False)]
    T = np.eye(4)
    cur = pts
    for _ in range(int(iterations)):
        c = surface.closest(cur)
        keep = c["distance"] <= 2.5 * max(np.median(c["distance"]), 1e-5)
        if keep.sum() < 3:
            break
        R, t = rigid_fit(cur[keep], c["points"][keep])
        cur = cur @ R.T + t
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = R, t
        T = step @ T
        if np.linalg.norm(t) < 1e-7 and np.abs(R - np.eye(3)).max() < 1e-8:
            break
    return T, float(np.median(surface.closest(cur)["distance"])) if len(cur) else math.nan


def transform(T, points) -> np.ndarray:
    T = np.asarray(T, float)
    return np.asarray(points, float) @ T[:3, :3].T + T[:3, 3]


def measure_skin(
    belief_m, faces, scan_m, options: LoopOptions | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(skin (n, 3), measured (n,), offset (n,)): the skin vertices ``belief_m`` moved along
    their normals onto the scan ``scan_m`` (M, 3), both in the robot frame [m].

    At each vertex b with unit normal n: the plane through the centroid of the nearest
    ``measure_neighbours`` scan points, normal = their covariance's least eigenvector, meets
    the line b + t n at t; measured when |t| <= ``measure_max_offset_m``, the line is not
    nearly parallel to the plane, and a scan point lies within ``measure_max_gap_m`` of
    b + t n (so holes and unseen skin are not extrapolated)."""
    from scipy.spatial import cKDTree

    from mannequin.geometry.skin import vertex_normals

    o = options or LoopOptions()
    b = np.asarray(belief_m, float)
    scan = np.asarray(scan_m, float)
    n = vertex_normals(b, faces)
    tree = cKDTree(scan)
    k = min(int(o.measure_neighbours), len(scan))
    _, idx = tree.query(b, k=k)
    P = scan[idx.reshape(len(b), k)]  # (n, k, 3)
    c = P.mean(axis=1)
    C = np.einsum("nki,nkj->nij", P - c[:, None], P - c[:, None])
    _, vec = np.linalg.eigh(C)
    m = vec[:, :, 0]  # least-variance direction: the plane normal
    mn = np.einsum("ij,ij->i", m, n)
    ok = np.abs(mn) > 0.5  # within 60 degrees of the vertex normal
    t = np.where(ok, np.einsum("ij,ij->i", m, c - b) / np.where(ok, mn, 1.0), 0.0)
    ok &= np.abs(t) <= o.measure_max_offset_m
    foot = b + t[:, None] * n
    gap, _ = tree.query(foot, k=1)
    ok &= gap <= o.measure_max_gap_m
    t = np.where(ok, t, 0.0)
    return b + t[:, None] * n, ok, t


class ClosedLoop:
    """The closed loop's state across rounds (see the module docstring).

    ``model``: the planner's ShapeModel (its A starts the Jacobian, its limits bound every
    command); ``plan``: the open-loop plan (round 1's commands, predicted skin and target
    pose); ``target``: the target as planned (its own frame; the evaluation's frame).

    Use: ``observe(q, aligned_scan, achieved_p95)`` after each round's scan and evaluation,
    then ``propose()`` for the next commands (or the reason to stop); ``best`` is the round
    to leave the robot at.
    """

    def __init__(self, model: ShapeModel, plan, target: Target, options: LoopOptions | None = None, lsq=None) -> None:
        from .planner import LsqOptions, vertex_areas

        self.model = model
        self.options = options or LoopOptions()
        self.lsq = lsq or LsqOptions()
        self.target = target
        self.target_to_robot = np.asarray(plan.target_to_robot, float)
        self.pressure = np.asarray(plan.bar_pressure_pa, float).copy()
        self.A = np.array(model.A, float, copy=True)  # (n, 3, J)
        self.jacobian_source = "linear response"
        self.area = vertex_areas(model.b, model.faces)
        q0 = model.check_joints(plan.joint_positions_m)
        x0 = np.asarray(plan.skin_vertices_m, float)
        self._pending = (q0, x0, self._p95(x0, self._posed(self.target_to_robot).vertices))
        self.radius_m = float(self.options.max_step_m)
        self.rounds: list[Round] = []
        self.measurements: list[Measurement] = []
        self._targets: list[Target] = []  # the target at R T of each round
        self._failures = 0  # rounds in a row that did not improve

    # -- state
    @property
    def best(self) -> Round | None:
        """The round with the lowest achieved p95 (the first of equals)."""
        return min(self.rounds, key=lambda r: r.achieved_p95_m) if self.rounds else None

    @property
    def pending_joint_positions_m(self) -> np.ndarray:
        """The commands the next observation is expected for."""
        return self._pending[0].copy()

    def _posed(self, T) -> Target:
        return Target(transform(T, self.target.vertices), self.target.faces, self.target.source)

    def _p95(self, skin, target_vertices) -> float:
        """Area-weighted 95th percentile of the skin -> target distances (a scan samples by area)."""
        from mannequin.registration.metrics import TargetSurface

        d = TargetSurface(target_vertices, self.target.faces).closest(skin)["distance"]
        return weighted_percentile(d, self.area, 95.0)

    # -- one round
    def observe(self, joint_positions_m, aligned_scan_m, achieved_p95_m: float, info: dict | None = None) -> Round:
        """Record a round: the commands it ran, the scan registered onto the target (target
        frame) and the evaluation's p95. Returns the Round."""
        from mannequin.registration.metrics import TargetSurface

        t0 = time.perf_counter()
        o = self.options
        q = self.model.check_joints(joint_positions_m)
        if not math.isfinite(achieved_p95_m):
            raise ValueError(f"achieved p95 must be finite, got {achieved_p95_m}")
        q_exp, belief, predicted = self._pending
        if self.rounds and np.max(np.abs(q - q_exp)) > 1e-9:
            # other commands than proposed (the caller's choice): expect them from the best
            # round's measurement with the current Jacobian
            belief, predicted = self._belief_at(q), math.nan
        scan = transform(self.target_to_robot, aligned_scan_m)
        R, resid = align_points(
            scan, TargetSurface(belief, self.model.faces), o.scan_align_iterations, o.scan_align_points, o.seed
        )
        scan_r = transform(R, scan)
        skin, ok, d = measure_skin(belief, self.model.faces, scan_r, o)
        if len(scan_r) > o.correction_points:
            pick = np.random.default_rng(o.seed).choice(len(scan_r), o.correction_points, replace=False)
            scan_r = scan_r[pick]
        meas = Measurement(skin, ok, d, R, resid, scan_r)
        posed = self._posed(R @ self.target_to_robot)
        change, step = 0.0, 0.0
        if self.rounds:
            prev, pm = self.rounds[-1], self.measurements[-1]
            dq = q - prev.joint_positions_m
            step = float(np.max(np.abs(dq)))
            if o.broyden and step >= o.broyden_min_step_m:
                change = self._broyden(dq, skin - pm.skin_m, ok & pm.measured)
        r = Round(
            len(self.rounds) + 1,
            q.copy(),
            self.pressure.copy(),
            float(predicted),
            float(achieved_p95_m),
            self._p95(skin, posed.vertices),
            meas.fraction,
            change,
            step,
            0.0,
            dict(info or {}),
        )
        before = self.best
        self.rounds.append(r)
        self.measurements.append(meas)
        self._targets.append(posed)
        if before is not None:
            if before.achieved_p95_m - r.achieved_p95_m >= o.min_improvement_m:
                self._failures = 0
            else:
                self._failures += 1
                self.radius_m *= 0.5  # the model was wrong over that step: a shorter one next
        r.time_s = time.perf_counter() - t0
        return r

    def _broyden(self, dq, ds, rows) -> float:
        """Rank-one correction of A along dq from the measured ds on ``rows``; relative change."""
        J = self.model.n_joints
        A = self.A.reshape(-1, J)
        y = (ds - (self.A @ dq)) * rows[:, None]  # (n, 3): the part of ds the Jacobian missed
        dA = np.outer(y.ravel(), dq) / float(dq @ dq)
        norm = float(np.linalg.norm(A))
        A += dA
        self.A = A.reshape(self.A.shape)
        return float(np.linalg.norm(dA)) / norm if norm > 0 else math.inf

    def _best_index(self) -> int:
        best = self.best
        if best is None:
            raise RuntimeError("no round observed yet")
        return self.rounds.index(best)

    def _base(self) -> tuple[np.ndarray, np.ndarray, Target]:
        """(q, measured skin, posed target) of the best round: where corrections start from."""
        k = self._best_index()
        return self.rounds[k].joint_positions_m, self.measurements[k].skin_m, self._targets[k]

    def _belief_at(self, q) -> np.ndarray:
        q0, s0, _ = self._base()
        return s0 + self.A @ (np.asarray(q, float) - q0)

    def _predictor(self):
        pred = (self.model.meta or {}).get("predictor")
        if pred is None:
            raise ValueError("this Jacobian needs the model's predictor (planning.from_predictor)")
        return pred

    def tangent_jacobian(self, fidelity: str = "fem_pass", q=None) -> np.ndarray:
        """(n, 3, J) Jacobian of the shell at the state it reaches at ``fidelity`` for q (default:
        the plan's commands) and the plan's pressures: ``Predictor.tangent_response`` (one
        prediction, one factorisation, J solves)."""
        q = self.rounds[0].joint_positions_m if q is None else np.asarray(q, float)
        return shell_tangent(self._predictor(), q, self.pressure, fidelity)[1]

    def finite_difference_jacobian(self, fidelity: str, q=None) -> np.ndarray:
        """(n, 3, J) Jacobian of the model's predictor at ``fidelity`` by one-sided differences
        of ``jacobian_step_m`` at q (default: the plan's commands); J + 1 predictions."""
        m = self.model
        pred = self._predictor()
        q = self.rounds[0].joint_positions_m if q is None else np.asarray(q, float)
        h = float(self.options.jacobian_step_m)

        def skin(qq):
            x = pred.predict(qq, self.pressure, fidelity=fidelity).skin_vertices
            if not np.all(np.isfinite(x)):
                raise RuntimeError(f"predictor ({fidelity}) returned non-finite positions")
            return np.asarray(x, float)

        x0 = skin(q)
        cols = []
        for j in range(m.n_joints):
            s = h if q[j] + h <= m.upper_m[j] else -h
            qj = q.copy()
            qj[j] += s
            cols.append((skin(qj) - x0) / s)
        return np.stack(cols, axis=-1)

    def propose(self) -> Proposal:
        """The next round's commands, or the reason to stop (after at least one observation)."""
        best = self.best
        if best is None:
            raise RuntimeError("propose() before any observe(): run the plan's round first")
        t0 = time.perf_counter()
        o = self.options
        last = self.rounds[-1]
        p = self.pressure.copy()
        tail = f"best is round {best.index}, achieved p95 {best.achieved_p95_m * 1e3:.2f} mm"
        if best.achieved_p95_m <= o.tolerance_m:
            return Proposal(
                None, p, math.nan, f"achieved p95 within the tolerance {o.tolerance_m * 1e3:.2f} mm: " + tail
            )
        if self._failures >= o.patience:
            return Proposal(
                None,
                p,
                math.nan,
                f"{self._failures} round(s) in a row lowered the best achieved p95 "
                f"by less than {o.min_improvement_m * 1e3:.2f} mm: " + tail,
            )
        if len(self.rounds) >= o.max_rounds:
            return Proposal(None, p, math.nan, f"max_rounds {o.max_rounds} reached: " + tail)
        if len(self.rounds) == 1 and o.jacobian == "tangent":
            try:
                self.A = self.tangent_jacobian(o.jacobian_fidelity)
                self.jacobian_source = f"shell tangent ({o.jacobian_fidelity})"
            except (ValueError, RuntimeError, FloatingPointError) as exc:
                # not the shell model, or a tangent that is not finite or not solvable: the
                # linear response stays
                self.jacobian_source = f"linear response (no shell tangent: {exc})"
        elif len(self.rounds) == 1 and o.jacobian != "linear":
            self.A = self.finite_difference_jacobian(o.jacobian)
            self.jacobian_source = f"finite differences ({o.jacobian})"
        q_next, x_next, pred, now = self._solve()
        last.time_s += time.perf_counter() - t0
        if pred >= now - o.min_improvement_m:
            return Proposal(
                None,
                p,
                pred,
                f"the corrected model predicts p95 {pred * 1e3:.2f} mm, not "
                f"{o.min_improvement_m * 1e3:.2f} mm below the measured "
                f"{now * 1e3:.2f} mm: " + tail,
            )
        self._pending = (q_next, x_next, pred)
        return Proposal(
            q_next,
            p,
            pred,
            f"round {len(self.rounds) + 1}: correction of round {best.index} by "
            f"{np.max(np.abs(q_next - best.joint_positions_m)) * 1e3:.2f} mm at most "
            f"(trust region {self.radius_m * 1e3:.2f} mm), predicted p95 "
            f"{pred * 1e3:.2f} mm",
        )

    def _solve(self) -> tuple[np.ndarray, np.ndarray, float, float]:
        """The bounded least-squares correction from the best round: (q, predicted skin,
        predicted p95, the measured p95 it starts from), the p95s over ``correct_on``'s points."""
        from mannequin.registration.metrics import TargetSurface

        from .planner import _Correspondences, align_target, solve_linear

        o, m = self.options, self.model
        q0, s0, tg = self._base()
        lo = np.maximum(m.lower_m, q0 - self.radius_m)
        hi = np.minimum(m.upper_m, q0 + self.radius_m)
        if o.correct_on == "scan":
            # the scan's points ride on the measured skin's triangles: P(q) = P + A_P (q - q0)
            P = self.measurements[self._best_index()].scan_points_m
            c = TargetSurface(s0, m.faces).closest(P)
            A_pts = np.einsum("mk,mkij->mij", c["barycentric"], self.A[m.faces[c["triangle"]]])
            # a model of the scan's points, not of the skin: no faces, regions or patches of its own
            local = replace(
                m,
                A=A_pts,
                b=P - A_pts @ q0,
                lower_m=lo,
                upper_m=hi,
                faces=np.zeros((0, 3), np.int64),
                region=None,
                patch_of_vertex=None,
                meta={},
            )
            weights, defect = np.ones(len(P)), None
        else:
            P, A_pts = s0, self.A
            local = replace(m, A=self.A, lower_m=lo, upper_m=hi)
            weights, defect = None, s0 - m.b - self.A @ q0  # local.b + defect + A q = s0 + A (q - q0)

        def p95(points, corr) -> float:
            d = corr.surface.closest(points)["distance"]
            return float(np.percentile(d, 95.0)) if weights is not None else weighted_percentile(d, self.area, 95.0)

        corr0 = _Correspondences(tg)  # the best round's target: every power's first solve
        now = p95(P, corr0)
        best = None
        for power in o.powers:  # L_p fits (IRLS, as the planner's polish): p > 2 leans on the tail the p95 counts
            lsq = replace(self.lsq, power=float(power), regularisation=float(o.damping))
            t, corr, q = tg, corr0, q0
            for k in range(int(o.align_rounds) + 1):
                if k:
                    t, _ = align_target(t, P + A_pts @ (q - q0), o.align_iterations)
                    corr = _Correspondences(t)
                q, _ = solve_linear(local, corr, defect_m=defect, q_init=q, options=lsq, q_ref=q0, weights=weights)
            q = m.check_joints(m.clip(q0 + float(o.gain) * (q - q0)))
            pred = p95(P + A_pts @ (q - q0), corr)
            if best is None or pred < best[2]:
                best = (q, s0 + self.A @ (q - q0), pred)
        if best is None:
            raise ValueError("LoopOptions.powers is empty: no correction to propose")
        return (*best, now)


def weighted_percentile(values, weights, percent: float) -> float:
    """Percentile of ``values`` with ``weights`` (the value below which ``percent`` of the weight lies)."""
    v, w = np.asarray(values, float), np.asarray(weights, float)
    if v.size == 0:
        return math.nan
    order = np.argsort(v)
    cw = np.cumsum(w[order])
    if cw[-1] <= 0:
        return float(np.percentile(v, percent))
    return float(v[order][min(np.searchsorted(cw, percent / 100.0 * cw[-1]), v.size - 1)])


@dataclass
class Observation:
    """A round's scan, registered onto the target, and the evaluation's numbers."""

    aligned_scan_m: np.ndarray  # (N, 3) scan points in the target's frame
    achieved_p95_m: float
    info: dict = field(default_factory=dict)


def run(
    model: ShapeModel,
    plan,
    target: Target,
    trial: Callable[[np.ndarray, np.ndarray], Observation],
    options: LoopOptions | None = None,
    lsq=None,
) -> tuple[ClosedLoop, str]:
    """Drive the loop with ``trial(q, pressures) -> Observation`` (move, settle, scan,
    evaluate); returns the loop (its rounds, its best) and why it stopped."""
    loop = ClosedLoop(model, plan, target, options, lsq)
    q, p = loop.pending_joint_positions_m, loop.pressure
    while True:
        obs = trial(q, p)
        loop.observe(q, obs.aligned_scan_m, obs.achieved_p95_m, obs.info)
        prop = loop.propose()
        if prop.stop or prop.joint_positions_m is None:
            return loop, prop.reason
        q, p = prop.joint_positions_m, prop.bar_pressure_pa
