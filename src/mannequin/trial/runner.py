"""One trial, without ROS: plan, check the plan, then rounds of platforms -> actuators ->
(jamming, when the bar pressures change) -> settle -> scan -> evaluate -> correct, until the
closed loop (:mod:`mannequin.planning.closed_loop`) stops; the robot is left at the best
round's commands.

What a stage asks of the robot (the drivers' moves, the jamming controller, the scanner, the
evaluator, the recorder) goes through a :class:`TrialPort`: shape_commander implements it over
ROS, the tests in plain Python. The runner owns the rest: the order of the stages, the
rounds, the progress the feedback reports, which failures stop motion, and the result.

Failure rules: a bad request or target fails in the plan stage, before anything moves; a
failing stage after the plan ends the trial with that stage and stops motion; cancel stops
motion and ends CANCELED; an error of the closed loop's own computation ends the loop (the
best round so far stays), never the trial; any other exception is a bug that still stops the
robot and answers.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from mannequin.planning.model import PlanCancelled

STAGES = ("plan", "predict", "platforms", "actuators", "jamming", "settle", "scan", "evaluate")
LOOP_STAGE = "correct"  # after evaluate, when the trial has more than one round
ROUND_STAGES = ("platforms", "actuators", "jamming", "settle", "scan", "evaluate", LOOP_STAGE)
#: stages that end before anything has moved: a failure there stops nothing
STILL_STAGES = ("record", "plan", "predict")


class StageFailed(Exception):
    """A stage could not be done; ``stage`` names it, the message says why."""

    def __init__(self, stage: str, message: str):
        super().__init__(message)
        self.stage = stage


class Canceled(Exception):
    """The trial was canceled during the stage the exception names."""


@dataclass(frozen=True)
class TrialRequest:
    """What an operator asks of a trial (the ImitateBody goal); lengths in m."""

    target_path: str = ""  # body mesh file; used when non-empty
    measurement_names: tuple[str, ...] = ()
    measurement_values: tuple[float, ...] = ()
    tolerance_m: float = 0.0  # accuracy asked of the plan check; 0 = default
    max_rounds: int = 0  # scan rounds at most (the plan's included); 0 = settings' default, 1 = open loop
    p95_tolerance_m: float = 0.0  # the loop stops at or below this achieved p95; 0 = the loop's default
    skip_scan: bool = False  # stop after settle
    record: bool = False  # wrap the trial in a recording


@dataclass(frozen=True)
class TrialSettings:
    """The commander's settings a trial reads (shape_commander parameters of the same names)."""

    trial_root: str = "~/mannequin_trials/commander"  # a directory per trial under it
    settle_s: float = 0.5  # wait after motion before scanning [s]
    min_tolerance_m: float = 0.001  # smallest request tolerance_m accepted (0 = default) [m]
    scan_spacing_m: float = 0.002  # sample spacing of the planned skin evaluated as a scan [m]
    loop_params: dict = field(default_factory=dict)  # the loop.* parameters (LoopOptions.from_params)

    @property
    def max_rounds(self) -> int:
        """Rounds when the request gives 0: ``loop.max_rounds`` (LoopOptions' default without it)."""
        from mannequin.planning.closed_loop import LoopOptions

        return int(self.loop_params.get("loop.max_rounds", LoopOptions.max_rounds))


@dataclass
class Scan:
    """A captured scan: its file and its points [m] in the scanner's frame."""

    path: str
    points_m: np.ndarray


@dataclass
class Evaluation:
    """A scan registered onto the target and its distances [m]; ``regions``: one dict per
    region (region, point_count, mean_m, rms_m, p95_m, max_m)."""

    mean_m: float
    p95_m: float
    max_m: float
    hausdorff_m: float
    scan_to_target: np.ndarray  # 4x4 rigid transform, scan frame -> target frame
    regions: list = field(default_factory=list)


@dataclass
class Round:
    """One scanned round: the commands it ran and what the scan measured."""

    round: int  # 1-based; 1 = the plan (open loop)
    joint_positions_m: np.ndarray
    bar_pressure_pa: np.ndarray
    evaluation: Evaluation
    scan_path: str
    predicted_p95_m: float = float("nan")  # p95 predicted for these commands before moving
    measured_fraction: float = float("nan")  # skin vertices the scan measured (0..1)
    time_s: float = float("nan")  # wall time of the round [s]

    def to_dict(self) -> dict:
        e = self.evaluation
        return {
            "round": int(self.round),
            "joint_positions": [float(v) for v in self.joint_positions_m],
            "bar_pressure_pa": [float(v) for v in self.bar_pressure_pa],
            "predicted_p95_m": float(self.predicted_p95_m),
            "achieved_mean_m": float(e.mean_m),
            "achieved_p95_m": float(e.p95_m),
            "achieved_max_m": float(e.max_m),
            "achieved_hausdorff_m": float(e.hausdorff_m),
            "achieved_regions": list(e.regions),
            "measured_fraction": float(self.measured_fraction),
            "time_s": float(self.time_s),
            "scan_path": self.scan_path,
        }


@dataclass
class Feedback:
    """Progress of a running trial (the ImitateBody feedback)."""

    stage: str
    stage_index: int  # 1-based
    stage_count: int
    progress: float  # 0..1, never back
    detail: str
    round: int  # 0 before motion
    max_rounds: int
    best_p95_m: float  # NaN before the first evaluation


@dataclass
class TrialResult:
    """How a trial ended. ``status``: succeed | canceled | abort (the action's end)."""

    success: bool = False
    message: str = ""
    failed_stage: str = ""
    status: str = "abort"
    plan: Any = None  # planning.Plan
    planned: Any = None  # planning.PredictedError of the plan: the graph's check, else the planner's own
    planned_by: str = ""
    #: the planned skin sampled every scan_spacing_m and evaluated as a scan is: the measure
    #: of the rounds' achieved errors (None when the trial does not scan)
    planned_scan: Evaluation | None = None
    rounds: list[Round] = field(default_factory=list)
    best_round: int = 0  # round the robot was left at; 0 = nothing scanned
    loop_message: str = ""
    stage_names: list[str] = field(default_factory=list)
    stage_times_s: list[float] = field(default_factory=list)
    bag_path: str = ""
    trial_dir: str = ""
    target_path: str = ""  # the target as saved for the evaluator
    range_warning: str = ""  # "; WARNING: ..." for a target outside the imitable ranges

    @property
    def best(self) -> Round | None:
        return next((r for r in self.rounds if r.round == self.best_round), None)

    @property
    def joint_positions_m(self) -> np.ndarray:
        """The commands the robot was left at: the best round's, else the plan's."""
        if self.best is not None:
            return np.asarray(self.best.joint_positions_m, float)
        return np.asarray(self.plan.joint_positions_m if self.plan is not None else [], float)

    def to_dict(self) -> dict:
        """The JSON of /trial/result (lengths in m)."""
        plan, best, planned = self.plan, self.best, self.planned
        out: dict[str, Any] = {
            "success": self.success,
            "message": self.message,
            "failed_stage": self.failed_stage,
            "joint_names": list(plan.joint_names) if plan is not None else [],
            "bar_names": list(plan.bar_names) if plan is not None else [],
        }
        for stat in ("mean", "p95", "max"):
            out[f"planned_{stat}_m"] = float(getattr(planned.stats, f"{stat}_m")) if planned is not None else 0.0
        for key in ("mean_m", "p95_m", "max_m"):
            out[f"planned_scan_{key}"] = float(getattr(self.planned_scan, key)) if self.planned_scan else math.nan
        for key in ("mean_m", "p95_m", "max_m", "hausdorff_m"):
            out[f"achieved_{key}"] = float(getattr(best.evaluation, key)) if best is not None else 0.0
        out.update(
            bag_path=self.bag_path,
            stage_names=list(self.stage_names),
            joint_positions=[float(v) for v in self.joint_positions_m],
            bar_pressure_pa=[float(v) for v in plan.bar_pressure_pa] if plan is not None else [],
            stage_times_s=[float(t) for t in self.stage_times_s],
            status=self.status,
            trial_dir=self.trial_dir,
            planned_regions=region_dicts(planned) if planned is not None else [],
            achieved_regions=list(best.evaluation.regions) if best is not None else [],
            rounds=[r.to_dict() for r in self.rounds],
            best_round=int(self.best_round),
            loop_message=self.loop_message,
        )
        return out


def region_dicts(predicted) -> list[dict]:
    """One dict per region ('all' first) of a planning.PredictedError."""
    items = [("all", predicted.stats)] + list(predicted.regions.items())
    return [
        {
            "region": name,
            "point_count": int(s.count),
            "mean_m": float(s.mean_m),
            "rms_m": float(s.rms_m),
            "p95_m": float(s.p95_m),
            "max_m": float(s.max_m),
        }
        for name, s in items
    ]


class TrialPort(Protocol):
    """The robot as a trial sees it. Every call that waits raises :class:`Canceled` on cancel
    and :class:`StageFailed` (naming the stage) on an e-stop, a timeout or a refusal."""

    def cancel_requested(self) -> bool: ...

    def estopped(self) -> bool: ...

    def feedback(self, fb: Feedback) -> None: ...

    def start_recording(self) -> str:
        """Start the recorder; the bag's path."""
        ...

    def stop_recording(self) -> str:
        """Stop the recorder (after the result reached it); the bag's path."""
        ...

    def make_target(self, request: TrialRequest) -> Any:
        """A planning.Target; ValueError naming what is wrong with the request."""
        ...

    def make_plan(self, target, should_stop: Callable[[], bool]) -> Any:
        """planning.Plan of ``target``; PlanCancelled once ``should_stop`` is True."""
        ...

    def check_plan(self, plan, target, tolerance_m: float) -> tuple[str, tuple | None]:
        """(detail, (PredictedError, planned_by, (skin vertices (n, 3) [m], faces (F, 3))) or
        None) from an independent prediction (its mesh need not be the planner's)."""
        ...

    def move(self, which: str, names: list[str], positions_m: np.ndarray) -> None:
        """Move ``which`` (platforms | actuators) and wait until reached."""
        ...

    def set_jamming(self, bar_names: list[str], pressure_pa: np.ndarray) -> None: ...

    def capture_scan(self, save_name: str) -> Scan:
        """A scan saved as ``save_name`` (relative to the scanner's results directory)."""
        ...

    def evaluate(self, scan_path: str, target_path: str, heatmap_name: str, points_m=None) -> Evaluation:
        """The scan file ``scan_path`` (or, when it is empty, the points ``points_m`` (N, 3) [m])
        registered onto the target file and measured."""
        ...

    def stop_motion(self) -> str:
        """Stop the drivers (not the jamming); what each said."""
        ...

    def closed_loop(self, plan, target, options) -> Any:
        """A planning.closed_loop.ClosedLoop for the plan."""
        ...

    def publish(self, topic: str, data: dict) -> None:
        """``data`` on /trial/<topic> (metadata | round | result) for the recorder."""
        ...

    def log_error(self, text: str) -> None: ...


def skin_samples(vertices_m, faces, spacing_m: float) -> np.ndarray:
    """(N, 3) [m] points uniform on the skin's triangles, one per ``spacing_m``^2 as the scanner
    samples (noise-free, every face seen, a fixed seed): the planned skin as a perfect scan."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices_m, float), np.asarray(faces), process=False)
    points, _ = trimesh.sample.sample_surface(mesh, max(4, int(mesh.area / spacing_m**2)), seed=0)
    return np.asarray(points)


def range_warning(target) -> str:
    """``; WARNING: ...`` naming the measurements of a target outside the imitable ranges, or ''."""
    w = getattr(target, "warnings", None)
    return f"; WARNING: outside this robot's imitable ranges: {'; '.join(w)}" if w else ""


class TrialRunner:
    """Runs trials through a :class:`TrialPort` with :class:`TrialSettings`."""

    def __init__(self, port: TrialPort, settings: TrialSettings) -> None:
        self.port = port
        self.settings = settings

    # ------------------------------------------------------------------ helpers
    def check_cancel(self, stage: str) -> None:
        if self.port.cancel_requested():
            raise Canceled(stage)
        if self.port.estopped():
            raise StageFailed(stage, "emergency stop")

    def loop_options(self, request: TrialRequest, max_rounds: int):
        """LoopOptions of the settings with the request's max_rounds / p95_tolerance_m;
        StageFailed ("plan") for a bad tolerance (nothing has moved)."""
        from mannequin.planning.closed_loop import LoopOptions

        tol = float(request.p95_tolerance_m)
        if not (math.isfinite(tol) and tol >= 0.0):
            raise StageFailed(
                "plan", f"p95_tolerance_m {tol:g} m refused: give 0 (config default) or a finite value >= 0"
            )
        params = dict(self.settings.loop_params)
        params["loop.max_rounds"] = max(1, int(max_rounds))
        if tol > 0:
            params["loop.tolerance_m"] = tol
        try:
            return LoopOptions.from_params(params)
        except ValueError as exc:
            raise StageFailed("plan", f"closed-loop parameters refused: {exc}") from None

    def _correct(self, loop, rd: Round, scan: Scan):
        """The loop's observation of a round (scan registered onto the target) and its next
        proposal; a failure of the loop's own computation ends the loop."""
        from mannequin.planning.closed_loop import Proposal

        try:
            E = np.asarray(rd.evaluation.scan_to_target, float)
            points = np.asarray(scan.points_m, float) @ E[:3, :3].T + E[:3, 3]
            obs = loop.observe(np.asarray(rd.joint_positions_m), points, float(rd.evaluation.p95_m))
            rd.measured_fraction = float(obs.measured_fraction)
            if rd.round > 1:
                rd.predicted_p95_m = float(obs.predicted_p95_m)
            return loop.propose()
        except Exception as exc:  # noqa: BLE001 - the loop is an improvement, never a reason to fail
            self.port.log_error(f"closed loop failed in round {rd.round}: {exc!r}")
            return Proposal(
                None,
                loop.pressure,
                float("nan"),
                f"closed loop stopped in round {rd.round}: {type(exc).__name__}: {exc}",
            )

    # ------------------------------------------------------------------ the trial
    def run(self, request: TrialRequest) -> TrialResult:
        """The whole trial; never raises (every end is a TrialResult)."""
        port, st = self.port, self.settings
        res = TrialResult()
        stages = [s for s in STAGES if not (request.skip_scan and s in ("scan", "evaluate"))]
        max_rounds = 1 if request.skip_scan else int(request.max_rounds or st.max_rounds)
        if max_rounds > 1:
            stages.append(LOOP_STAGE)
        ran: list = []  # [stage, start, duration or None] in the order run (rounds repeat stages)
        cur_round, best_p95, last_progress = 0, float("nan"), 0.0
        stage = "plan"
        trial_dir = Path(st.trial_root).expanduser() / time.strftime("trial_%Y%m%dT%H%M%S")
        res.trial_dir = str(trial_dir)
        recording = False

        def feedback(stage_name: str, detail: str, frac: float = 0.0) -> None:
            nonlocal last_progress
            k = stages.index(stage_name)
            # round r of R takes the r-th share of the progress (the plan and predict: round 1's),
            # never back (the move back to the best round after the last one)
            share = (max(cur_round, 1) - 1 + (k + frac) / len(stages)) / max(max_rounds, 1)
            last_progress = max(last_progress, share)
            port.feedback(
                Feedback(stage_name, k + 1, len(stages), float(last_progress), detail, cur_round, max_rounds, best_p95)
            )

        def begin(stage_name: str, detail: str) -> None:
            nonlocal stage
            stage = stage_name
            ran.append([stage_name, time.perf_counter(), None])
            feedback(stage_name, detail)

        def end(stage_name: str) -> None:
            entry = next(e for e in reversed(ran) if e[0] == stage_name)
            entry[2] = time.perf_counter() - entry[1]

        def move_joints(q: np.ndarray, names: list[str], note: str = "") -> None:
            """Stages platforms then actuators: the joints ``names`` to ``q`` [m]."""
            plat = [i for i, n in enumerate(names) if n.startswith("platform_")]
            act = [i for i, n in enumerate(names) if not n.startswith("platform_")]
            begin("platforms", note + ", ".join(f"{names[i]} {q[i] * 1e3:.1f} mm" for i in plat))
            port.move("platforms", [names[i] for i in plat], q[plat])
            end("platforms")
            begin("actuators", f"{note}{len(act)} strokes, max {q[act].max() * 1e3:.1f} mm")
            port.move("actuators", [names[i] for i in act], q[act])
            end("actuators")

        target = None
        try:
            if request.record:
                res.bag_path = port.start_recording()
                recording = True
            # -- plan: nothing has moved yet; a bad request or target ends the trial here
            begin("plan", "target -> commands")
            tol = float(request.tolerance_m)
            if not (tol == 0.0 or st.min_tolerance_m <= tol < float("inf")):
                raise StageFailed(
                    "plan",
                    f"tolerance_m {tol:g} m refused: give 0 (default) or a finite value >= {st.min_tolerance_m:g} m",
                )
            loop_opts = self.loop_options(request, max_rounds)
            try:
                target = port.make_target(request)
                res.range_warning = range_warning(target)
                plan = port.make_plan(target, lambda: port.cancel_requested() or port.estopped())
            except ValueError as exc:
                raise StageFailed("plan", f"target refused: {exc}") from None
            except PlanCancelled:
                self.check_cancel("plan")  # Canceled, or StageFailed on an e-stop
                raise
            res.plan, res.planned = plan, plan.predicted
            res.planned_by = f"the planner's {plan.fidelity} model"
            trial_dir.mkdir(parents=True, exist_ok=True)
            res.target_path = str(trial_dir / "target.ply")
            import trimesh

            trimesh.Trimesh(target.vertices, target.faces, process=False).export(res.target_path)
            port.publish(
                "metadata",
                {
                    "target": {
                        "source": target.source,
                        "measurements": target.measurements,
                        "body_params": target.body_params,
                        "saved": res.target_path,
                    },
                    "plan": plan.to_dict(),
                    "record": bool(request.record),
                },
            )
            end("plan")
            self.check_cancel("plan")
            # -- predict: an independent prediction checks the plan; its error is the planned one
            begin("predict", f"planned p95 {plan.predicted.p95_m * 1e3:.2f} mm")
            detail, checked = port.check_plan(plan, target, tol)
            skin = (plan.skin_vertices_m, plan.skin_faces)
            if checked is not None:
                res.planned, res.planned_by, skin = checked
            if not request.skip_scan:
                # the planned skin measured as the scans will be (registered, every sample counts)
                feedback("predict", f"{detail}; evaluating the planned skin as a scan", 0.5)
                samples = skin_samples(*skin, st.scan_spacing_m)
                try:
                    res.planned_scan = port.evaluate(
                        "", res.target_path, f"{trial_dir.name}/heatmap_planned.png", samples
                    )
                except StageFailed as exc:  # nothing has moved: the predict stage fails
                    raise StageFailed("predict", f"the planned skin evaluated as a scan: {exc}") from None
                detail += f"; the planned skin as a scan: p95 {res.planned_scan.p95_m * 1e3:.2f} mm"
            feedback("predict", detail, 1.0)
            end("predict")
            # -- rounds: round 1 runs the plan (open loop), each later one a correction from the scans
            names = list(plan.joint_names)
            q = np.asarray(plan.joint_positions_m, float)
            pressure = np.asarray(plan.bar_pressure_pa, float)
            loop = None if max_rounds <= 1 else port.closed_loop(plan, target, loop_opts)
            res.loop_message = "open loop: no scan" if request.skip_scan else "open loop: max_rounds 1"
            jammed_at = None  # the bar pressures last set
            while True:
                cur_round += 1
                t_round = time.perf_counter()
                note = "" if cur_round == 1 else f"round {cur_round}: "
                move_joints(q, names, note)
                if jammed_at is None or not np.array_equal(pressure, jammed_at):
                    begin("jamming", f"{note}{int(np.sum(pressure < 0))} bars jammed")
                    port.set_jamming(list(plan.bar_names), pressure)
                    jammed_at = pressure.copy()
                    end("jamming")
                begin("settle", f"{note}{st.settle_s:.1f} s")
                deadline = time.monotonic() + float(st.settle_s)
                while time.monotonic() < deadline:
                    self.check_cancel("settle")
                    time.sleep(0.02)
                end("settle")
                if request.skip_scan:
                    break
                suffix = "" if cur_round == 1 else f"_round{cur_round}"
                begin("scan", f"{note}capturing")
                # the scanner and the evaluator write into their own results directories
                scan = port.capture_scan(f"{trial_dir.name}/scan{suffix}.ply")
                end("scan")
                begin("evaluate", f"{note}{len(scan.points_m)} points")
                ev = port.evaluate(scan.path, res.target_path, f"{trial_dir.name}/heatmap{suffix}.png")
                end("evaluate")
                rd = Round(cur_round, q.copy(), pressure.copy(), ev, scan.path)
                if cur_round == 1:
                    rd.predicted_p95_m = float(res.planned.p95_m)  # the planned row
                res.rounds.append(rd)
                best_p95 = float(ev.p95_m) if math.isnan(best_p95) else min(best_p95, float(ev.p95_m))
                proposal = None
                if loop is not None:
                    begin(
                        LOOP_STAGE,
                        f"round {cur_round}: achieved p95 {ev.p95_m * 1e3:.2f} mm, best {best_p95 * 1e3:.2f} mm",
                    )
                    proposal = self._correct(loop, rd, scan)
                    self.check_cancel(LOOP_STAGE)
                    feedback(LOOP_STAGE, proposal.reason, 1.0)
                    end(LOOP_STAGE)
                    res.loop_message = proposal.reason
                rd.time_s = time.perf_counter() - t_round
                port.publish("round", rd.to_dict())
                if proposal is None or proposal.stop:
                    break
                q = np.asarray(proposal.joint_positions_m, float)
                pressure = np.asarray(proposal.bar_pressure_pa, float)
            if res.rounds:  # the robot stays at the best round's commands
                best = min(res.rounds, key=lambda x: x.evaluation.p95_m)
                res.best_round = best.round
                if best.round != res.rounds[-1].round:
                    move_joints(best.joint_positions_m, names, f"back to round {best.round} (the best): ")
            res.success, res.status = True, "succeed"
            achieved_mm = res.best.evaluation.p95_m * 1e3 if res.best is not None else float("nan")
            res.message = (
                f"imitated: planned p95 {res.planned.p95_m * 1e3:.2f} mm ({res.planned_by}"
                + ("" if res.planned_scan is None else f"; {res.planned_scan.p95_m * 1e3:.2f} mm as a scan")
                + ")"
                + ("" if request.skip_scan else f", achieved p95 {achieved_mm:.2f} mm")
                + res.range_warning
            )
            if len(res.rounds) > 1:
                res.message += (
                    f"; closed loop: {len(res.rounds)} rounds, achieved p95 "
                    f"{res.rounds[0].evaluation.p95_m * 1e3:.2f} mm open loop -> "
                    f"{achieved_mm:.2f} mm (round {res.best_round}): {res.loop_message}"
                )
        except Canceled as exc:
            res.success, res.failed_stage, res.status = False, str(exc), "canceled"
            res.message = f"canceled during {exc}; motion stopped ({port.stop_motion()})"
        except StageFailed as exc:
            moved = stage not in STILL_STAGES
            res.success, res.failed_stage, res.status = False, exc.stage, "abort"
            res.message = f"{exc.stage} failed: {exc}" + (
                f"; motion stopped ({port.stop_motion()})" if moved else "; nothing moved"
            )
        except Exception as exc:  # noqa: BLE001 - a bug must still stop the robot and answer
            port.log_error(f"trial crashed in {stage}: {exc!r}")
            res.success, res.failed_stage, res.status = False, stage, "abort"
            res.message = (
                f"internal error in {stage}: {type(exc).__name__}: {exc}; motion stopped ({port.stop_motion()})"
            )
        now = time.perf_counter()
        res.stage_names = [s for s, _, _ in ran]  # the failed / canceled stage counts until now
        res.stage_times_s = [float(now - t if d is None else d) for _, t, d in ran]
        port.publish("result", res.to_dict())
        if recording:
            try:
                res.bag_path = port.stop_recording() or res.bag_path
            except StageFailed as exc:
                res.message += f"; recorder stop failed: {exc}"
        return res
