"""``shape_commander``: orchestrates a trial. No algorithm lives here: the trial's stages, rounds
and result are :class:`mannequin.trial.TrialRunner`'s, the plans :mod:`mannequin.planning`'s; the
node serves them over ROS (:class:`GraphPort`: the drivers, scanner, evaluator and recorder).

Interfaces:

* action ``/imitate`` (mannequin_interfaces/ImitateBody): stages
  plan -> predict -> platforms -> actuators -> jamming -> settle -> scan -> evaluate,
  feedback at each stage. Then the closed loop (``loop.*`` parameters, the goal's
  ``max_rounds`` / ``p95_tolerance_m``; logic in :mod:`mannequin.planning.closed_loop`):
  stage ``correct`` turns the registered scan into corrected commands, and the round
  platforms -> actuators -> (jamming, only if the bar pressures change) -> settle -> scan
  -> evaluate runs again, until the loop stops; the robot is left at the best round's
  commands (moved back if a later round was worse). Feedback carries the round and the
  best achieved p95 so far; the result every round's commands and errors, and each round
  is published on ``/trial/round`` (std_msgs/String JSON) for the bag. Cancel stops motion
  (``/actuators/stop``, ``/platforms/stop``) and ends the goal CANCELED (in the plan stage:
  between two skin predictions); a failing stage ends it with ``failed_stage`` and the reason.
  A bad target is refused in the plan stage, before anything moves.
* srv ``/plan`` (PlanImitation): the plan and its predicted error, nothing moves.
* action ``/plan_body`` (PlanBody): the same plan with feedback (skin predictions so far) and
  cancel, taken between two predictions; nothing moves.
* srv ``/estop`` (std_srvs/Trigger): aborts a running trial and calls every driver's stop
  (actuators, platforms, jamming: pump off, bars vented).
* pub ``/trial/metadata`` (std_msgs/String JSON: target, plan) at the start of a trial and
  ``/trial/result`` (std_msgs/String JSON: the result) at its end; the trial_recorder
  records both. With ``record=true`` the trial is wrapped in /recorder/start and
  /recorder/stop and the result carries the bag path.

The robot model (physics predictor + linear response) is built in the background at start;
/plan and /imitate wait for it.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

from mannequin.guards import AdmissionGate, answer_errors, require_unique
from mannequin.launching import PROCESS_STATUS_PREFIX
from mannequin.nodes import declare_parameter, run_node, service_qos, throttled
from mannequin.nodes.action_client import ActionClient
from mannequin.planning.model import PlanCancelled
from mannequin.trial import (
    Canceled,
    Evaluation,
    Round,
    Scan,
    StageFailed,
    TrialRequest,
    TrialResult,
    TrialRunner,
    TrialSettings,
)
from mannequin.trial.runner import range_warning as _range_warning
from mannequin.trial.runner import region_dicts
from mannequin_interfaces.action import ImitateBody, MoveActuators, PlanBody
from mannequin_interfaces.msg import ImitationRound, RegionError
from mannequin_interfaces.srv import CaptureScan, EvaluateScan, PlanImitation, PredictDeformation, SetJamming

NODE_NAME = "shape_commander"
#: the commander's waits, timeouts and lengths [s, m] that must be > 0, and their upper bound
POSITIVE = {
    **dict.fromkeys(
        (
            "server_wait_s",
            "platforms_timeout_s",
            "actuators_timeout_s",
            "jamming_timeout_s",
            "scan_timeout_s",
            "evaluate_timeout_s",
            "predict_timeout_s",
        ),
        3600.0,
    ),
    "planner.max_median_distance_m": 1.0,
    "scan.spacing_m": 0.05,
}
#: those that may be 0, and their upper bound
NON_NEGATIVE = {"settle_s": 3600.0, "recorder_flush_wait_s": 3600.0, "move_tolerance_m": 0.01, "min_tolerance_m": 0.1}
#: ranges [from, to] in their descriptors
RANGES = {name: (0.0, hi) for name, hi in {**POSITIVE, **NON_NEGATIVE}.items()}


def _file_defaults() -> dict:
    """shape_commander.yaml's parameters ({} without the file); a malformed file is a
    start-up error (ValueError naming it), not the built-in defaults in silence."""
    from mannequin.config import node_parameters

    return node_parameters("shape_commander.yaml", NODE_NAME, missing_ok=True)


def fill_plan(msg, pl, prefix: str) -> None:
    """Copy a planning.Plan's commands and predicted error into a PlanImitation response
    (``prefix`` "predicted") or an ImitateBody result ("planned")."""
    msg.joint_names = list(pl.joint_names)
    msg.joint_positions = [float(v) for v in pl.joint_positions_m]
    msg.bar_names = list(pl.bar_names)
    msg.bar_pressure_pa = [float(v) for v in pl.bar_pressure_pa]
    for stat in ("mean", "p95", "max"):
        setattr(msg, f"{prefix}_{stat}_m", float(getattr(pl.predicted, f"{stat}_m")))
    setattr(msg, f"{prefix}_regions", region_msgs(pl.predicted))


def region_msgs(predicted) -> list:
    """RegionError messages ('all' first) of a planning.PredictedError or registration metrics."""
    return [RegionError(**d) for d in region_dicts(predicted)]


class ShapeCommander(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        d = _file_defaults()
        self.p = {}

        def declare(name, default, description, read_only=False):
            value = d.get(name, default)
            if isinstance(default, float):
                value = float(value)
            self.p[name] = declare_parameter(self, name, value, description, read_only, RANGES.get(name))

        declare("planner.method", "lsq", "lsq | per_patch")
        declare("planner.refine_fidelity", "laplacian", "predictor level refining a plan", read_only=True)
        declare(
            "planner.shell_fidelity",
            "fem_pass",
            "shell level whose state the shell steps linearise: fem_pass | coupled | reference",
            read_only=True,
        )
        declare("planner.icp_iterations", 6, "correspondence updates of the linear solve")
        declare("planner.refine_iterations", 2, "defect-correction rounds with the predictor")
        declare("planner.point_to_point_weight", 0.0, "beta of the point-to-point term")
        declare("planner.regularisation", 1e-9, "lambda of the least-motion term")
        declare("planner.huber_m", 1.0, "Huber threshold of the residual weights [m]")
        declare("planner.bar_candidates", ["vented", "jammed"], "uniform bar configurations tried")
        declare("planner.align_rounds", 3, "rigid target-to-skin alignments (0 = target pose fixed)")
        declare("planner.align_pose", "least_squares", "least_squares: ICP of all vertices | robust: as scans register")
        declare("planner.per_patch_candidate", True, "also try the paper's per-patch plan")
        declare("planner.polish_steps", 4, "Gauss-Newton polish steps on the best candidate (each ~25 predictions)")
        declare(
            "planner.bar_search",
            "greedy",
            "greedy: jam bars one at a time from the all-vented plan | uniform: the bar_candidates only",
        )
        declare("planner.bar_search_patches", 6, "worst patches (by residual) whose bars a search round tries")
        declare(
            "planner.bar_search_budget", 40, "predictions the per-bar search may use (a candidate 2, a round 1 more)"
        )
        declare("planner.bar_search_min_gain_m", 5e-5, "a bar is kept only if it lowers the predicted p95 by more [m]")
        declare("planner.bar_search_pressure_pa", -80000.0, "gauge pressure of a bar the search jams [Pa]")
        declare("planner.bar_search_resolve", 1, "joint re-solves per candidate bar (0: same joints)")
        declare("planner.bar_search_rank", "p95", "patch residual that ranks patches: p95 | mean")
        declare("planner.bar_search_mirror", True, "jam a bar together with its mirror bar (y -> -y)")
        declare(
            "planner.shell_steps", 6, "Gauss-Newton steps on the shell after the plan, then its bar search (0: none)"
        )
        declare("planner.shell_step_m", 0.005, "trust region per joint of a shell step [m]")
        declare(
            "predict.fidelity", "", "fidelity asked of /deformation/predict in the predict stage ('' = by tolerance)"
        )
        declare("planner.max_median_distance_m", 0.08, "refuse targets farther from the robot [m]")
        declare("model.scene", "", "predictor scene ('' = deformation_predictor.yaml)", read_only=True)
        declare("model.resolution_m", 0.0, "predictor mesh size [m] (0 = deformation_predictor.yaml)", read_only=True)
        for k, (lo, hi) in _ranges_default().items():
            declare(
                f"imitable_ranges.{k}",
                [lo, hi],
                f"imitable range of {k} [m or rad] (default: this robot's, "
                "config/imitable_ranges.yaml; the paper's Table I without it)",
            )
        declare("server_wait_s", 5.0, "wait for a server to appear [s]")
        declare("platforms_timeout_s", 30.0, "platform move timeout [s]")
        declare("actuators_timeout_s", 20.0, "actuator move timeout [s]")
        declare("jamming_timeout_s", 10.0, "jamming settle timeout [s]")
        declare("settle_s", 0.5, "wait after motion before scanning [s]")
        declare("scan_timeout_s", 60.0, "scan timeout [s]")
        declare("evaluate_timeout_s", 120.0, "evaluation timeout [s]")
        declare("predict_timeout_s", 120.0, "prediction service timeout [s]")
        declare("move_tolerance_m", 0.0, "move tolerance [m] (0 = driver default)")
        declare("scan.spacing_m", 0.002, "scan spacing [m]")
        declare("scan.noise_m", -1.0, "scan noise [m] (<0 default)")
        declare("scan.random_pose", True, "random scanner pose")
        declare("trial_root", "~/mannequin_trials/commander", "trial files directory")
        declare("recorder_flush_wait_s", 0.5, "wait before /recorder/stop [s]")
        from mannequin.planning.closed_loop import OPTION_HELP, LoopOptions

        for name, description in OPTION_HELP.items():
            declare(f"loop.{name}", getattr(LoopOptions, name), f"closed loop: {description}")
        declare("min_tolerance_m", 0.001, "smallest ImitateBody.tolerance_m accepted (0 = default) [m]")
        declare(
            "plan_queue_depth",
            2,
            "/plan requests waiting while one plans; more are answered busy at once",
            read_only=True,
        )
        self.check_parameters(self.p)  # a bad configuration stops the node at start-up, naming the value
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self._plan_gate = AdmissionGate("/plan", 1, int(self.p["plan_queue_depth"]), 600.0)
        self.executor_threads = self._plan_gate.threads_needed + 6  # + /imitate, /estop, clients, parameters

        self._cb = ReentrantCallbackGroup()
        self._model = None
        self._model_error = ""
        self._model_ready = threading.Event()
        threading.Thread(target=self._build_model, name="shape_commander_model", daemon=True).start()

        self._busy = threading.Lock()
        self._estop = threading.Event()
        self._active_move = None  # goal handle of the running driver move
        self._trial_pubs = {
            t: self.create_publisher(String, f"/trial/{t}", 10) for t in ("metadata", "round", "result")
        }
        self.create_service(
            PlanImitation,
            "/plan",
            answer_errors(self._on_plan, self.get_logger(), "/plan"),
            qos_profile=service_qos(self._plan_gate),
            callback_group=self._cb,
        )
        self.create_service(
            Trigger, "/estop", answer_errors(self._on_estop, self.get_logger(), "/estop"), callback_group=self._cb
        )
        self._plan_action = ActionServer(
            self,
            PlanBody,
            "/plan_body",
            execute_callback=self._execute_plan,
            cancel_callback=lambda _: CancelResponse.ACCEPT,
            callback_group=self._cb,
        )
        self._imitate = ActionServer(
            self,
            ImitateBody,
            "/imitate",
            execute_callback=self._execute,
            goal_callback=self._on_goal,
            cancel_callback=lambda _: CancelResponse.ACCEPT,
            callback_group=self._cb,
        )
        self._moves = {
            "platforms": ActionClient(self, MoveActuators, "/platforms/move", callback_group=self._cb),
            "actuators": ActionClient(self, MoveActuators, "/actuators/move", callback_group=self._cb),
        }
        self._srv = {}
        for name, t in (
            ("/actuators/stop", Trigger),
            ("/platforms/stop", Trigger),
            ("/jamming/stop", Trigger),
            ("/jamming/set", SetJamming),
            ("/scanner/capture", CaptureScan),
            ("/scan/evaluate", EvaluateScan),
            ("/deformation/predict", PredictDeformation),
            ("/recorder/start", Trigger),
            ("/recorder/stop", Trigger),
        ):
            self._srv[name] = self.create_client(t, name, qos_profile=service_qos(), callback_group=self._cb)
        # node processes the launcher reports: those down now, node -> (its message, the
        # services and actions it served), and every death (monotonic time, node, message,
        # served); a stage waiting on a server that is down or died during the wait ends at once
        self._down_nodes: dict[str, tuple[str, set]] = {}
        self._deaths: deque = deque(maxlen=100)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 50, callback_group=self._cb)
        self.get_logger().info("shape_commander up: /plan, /imitate, /estop (building the robot model)")

    # ------------------------------------------------------------------ model

    def _build_model(self) -> None:
        from mannequin.planning import robot_model

        t = time.perf_counter()
        params = {}
        if self.p["model.scene"]:
            params["scene"] = self.p["model.scene"]
        if self.p["model.resolution_m"] > 0:
            params["resolution_m"] = self.p["model.resolution_m"]
        try:
            self._model = robot_model(
                params, fidelity=self.p["planner.refine_fidelity"], tangent_fidelity=self.p["planner.shell_fidelity"]
            )
            self.get_logger().info(
                f"robot model ready ({self._model.n_vertices} skin vertices, {time.perf_counter() - t:.1f} s)"
            )
        except Exception as exc:  # noqa: BLE001 - reported to every request
            self._model_error = f"robot model unavailable: {type(exc).__name__}: {exc}"
            self.get_logger().error(self._model_error)
        finally:
            self._model_ready.set()

    def model(self, timeout_s: float = 120.0):
        if not self._model_ready.wait(timeout_s):
            raise StageFailed("plan", f"robot model not ready after {timeout_s:.0f} s")
        if self._model is None:
            raise StageFailed("plan", self._model_error)
        return self._model

    # ------------------------------------------------------------------ parameters

    @staticmethod
    def check_parameters(p: dict) -> None:
        """ValueError naming the first of the parameter values ``p`` that is out of range: the
        planner's and the closed loop's options are built from them, the rest checked here."""
        from mannequin.planning.model import SHELL_LEVELS

        if p["planner.method"] not in ("lsq", "per_patch"):
            raise ValueError(f"planner.method must be lsq | per_patch, got {p['planner.method']!r}")
        for name, levels in (
            ("planner.refine_fidelity", ("laplacian", *SHELL_LEVELS)),
            ("planner.shell_fidelity", SHELL_LEVELS),
        ):
            if p[name] not in levels:
                raise ValueError(f"{name} must be one of {' | '.join(levels)}, got {p[name]!r}")
        ShapeCommander._options_from(p)
        ShapeCommander._loop_options_from(p)
        # the descriptor ranges [0, upper] (RANGES) hold already: rclpy applies them at start and
        # before this check on every set; what they let through is 0 where a value must be > 0
        for name in POSITIVE:
            if not p[name] > 0:
                raise ValueError(f"{name} must be > 0, got {p[name]!r}")

    def _on_set_parameters(self, params):
        """Accept a change (``ros2 param set``) only if the values it gives are all in range."""
        from rcl_interfaces.msg import SetParametersResult

        candidate = {**self.p, **{q.name: q.value for q in params if q.name in self.p}}
        try:
            self.check_parameters(candidate)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _on_parameters_set(self, params) -> None:
        """The accepted values take effect from the next plan, trial or stage that reads them."""
        for q in params:
            if q.name in self.p:
                self.p[q.name] = q.value

    def _options(self):
        return self._options_from(self.p)

    @staticmethod
    def _loop_options_from(p: dict):
        from mannequin.planning.closed_loop import LoopOptions

        return LoopOptions.from_params({k: v for k, v in p.items() if k.startswith("loop.")})

    @staticmethod
    def _options_from(p: dict):
        from mannequin.planning import LsqOptions

        return LsqOptions(
            icp_iterations=int(p["planner.icp_iterations"]),
            refine_iterations=int(p["planner.refine_iterations"]),
            point_to_point_weight=float(p["planner.point_to_point_weight"]),
            regularisation=float(p["planner.regularisation"]),
            huber_m=float(p["planner.huber_m"]),
            bar_candidates=tuple(p["planner.bar_candidates"]),
            align_rounds=int(p["planner.align_rounds"]),
            align_pose=str(p["planner.align_pose"]),
            per_patch_candidate=bool(p["planner.per_patch_candidate"]),
            polish_steps=int(p["planner.polish_steps"]),
            bar_search=str(p["planner.bar_search"]),
            bar_search_patches=int(p["planner.bar_search_patches"]),
            bar_search_budget=int(p["planner.bar_search_budget"]),
            bar_search_min_gain_m=float(p["planner.bar_search_min_gain_m"]),
            bar_search_pressure_pa=float(p["planner.bar_search_pressure_pa"]),
            bar_search_resolve=int(p["planner.bar_search_resolve"]),
            bar_search_rank=str(p["planner.bar_search_rank"]),
            bar_search_mirror=bool(p["planner.bar_search_mirror"]),
            shell_steps=int(p["planner.shell_steps"]),
            shell_step_m=float(p["planner.shell_step_m"]),
        )

    def _ranges(self) -> dict:
        return {k: tuple(self.get_parameter(f"imitable_ranges.{k}").value) for k in _table_i()}

    def make_target(self, target_path: str, names, values):
        """A planning Target from a file or measurements; ValueError naming the problem."""
        from mannequin.planning import body_from_measurements, load_target

        names, values = require_unique(names, "measurement_names"), list(values)
        if target_path:
            if names:
                raise ValueError("give a target file or measurements, not both")
            from mannequin.planning.coverage import rest_skin
            from mannequin.planning.targets import measure_target

            target = load_target(os.path.expanduser(target_path))
            measure_target(target, self._ranges(), rest_skin(self.model()))  # out of range: planned, with a warning
            return target
        if not names:
            raise ValueError("no target: give target_path or measurement_names/measurement_values")
        if len(names) != len(values):
            raise ValueError(f"{len(names)} measurement names for {len(values)} values")
        return body_from_measurements(dict(zip(names, values)), ranges=self._ranges())

    def make_plan(self, target, method: str = "", should_stop=None, on_prediction=None):
        """The plan of ``target``; with ``should_stop`` (a callable) it is asked before every
        skin prediction and True stops the plan (planning.PlanCancelled)."""
        from mannequin.planning import check_near_robot, plan, watched

        model = self.model()
        check_near_robot(target, model.b, float(self.p["planner.max_median_distance_m"]))
        if should_stop is not None:
            model = watched(model, should_stop, on_prediction)
        return plan(model, target, method or self.p["planner.method"], self._options())

    # ------------------------------------------------------------------ /plan

    def _on_plan(self, request, response):
        t = time.perf_counter()
        try:
            target = self.make_target(request.target_path, request.measurement_names, request.measurement_values)
            with self._plan_gate.slot():
                pl = self.make_plan(target, request.method)
        except (ValueError, StageFailed, RuntimeError) as exc:
            response.success, response.message = False, f"refused: {exc}"
            response.planning_time_s = time.perf_counter() - t
            return response
        response.success = True
        response.message = f"{pl.message}; error predicted by the planner's {pl.fidelity} model" + _range_warning(
            target
        )
        fill_plan(response, pl, "predicted")
        response.planning_time_s = time.perf_counter() - t
        return response

    # ------------------------------------------------------------------ /plan_body

    def _execute_plan(self, goal_handle):
        """/plan_body: the /plan service's work as an action, feedback after every skin
        prediction (at most 5 a second) and cancel between two predictions."""
        t0 = time.perf_counter()
        g = goal_handle.request
        res = PlanBody.Result()
        on_prediction = throttled(
            lambda n: goal_handle.publish_feedback(
                PlanBody.Feedback(predictions=n, elapsed_s=time.perf_counter() - t0, detail=f"{n} skin predictions")
            )
        )

        try:
            target = self.make_target(g.target_path, g.measurement_names, g.measurement_values)
            with self._plan_gate.slot():
                pl = self.make_plan(target, g.method, lambda: goal_handle.is_cancel_requested, on_prediction)
        except PlanCancelled as exc:
            goal_handle.canceled()
            res.success, res.message = False, f"{exc} ({time.perf_counter() - t0:.2f} s); nothing moved"
            res.planning_time_s = time.perf_counter() - t0
            return res
        except (ValueError, StageFailed, RuntimeError) as exc:
            goal_handle.abort()
            res.success, res.message = False, f"refused: {exc}"
            res.planning_time_s = time.perf_counter() - t0
            return res
        goal_handle.succeed()
        res.success = True
        res.message = f"{pl.message}; error predicted by the planner's {pl.fidelity} model" + _range_warning(target)
        fill_plan(res, pl, "predicted")
        res.planning_time_s = time.perf_counter() - t0
        return res

    # ------------------------------------------------------------------ /estop

    def stop_all(self, include_jamming: bool) -> tuple[bool, str]:
        """Call the drivers' stop services (all of them, even when one fails)."""
        self._estop.set() if include_jamming else None
        mv = self._active_move
        if mv is not None:
            mv.cancel_goal_async()
        names = ["/actuators/stop", "/platforms/stop"] + (["/jamming/stop"] if include_jamming else [])
        futures, report, ok = {}, [], True
        for n in names:
            c = self._srv[n]
            down = self._lost_server(n, since=math.inf)
            if down:
                ok = False
                report.append(f"{n}: not available ({down})")
            elif c.service_is_ready() or c.wait_for_service(timeout_sec=1.0):
                futures[n] = c.call_async(Trigger.Request())
            else:
                ok = False
                report.append(f"{n}: not available")
        deadline = time.monotonic() + 5.0
        for n, f in futures.items():
            while not f.done() and time.monotonic() < deadline:
                time.sleep(0.01)
            if not f.done():
                ok = False
                report.append(f"{n}: no answer")
            else:
                r = f.result()
                ok &= bool(r.success)
                report.append(f"{n}: {r.message}")
        return ok, "; ".join(report)

    def _on_estop(self, request, response):
        ok, msg = self.stop_all(include_jamming=True)
        self.get_logger().warn(f"ESTOP: {msg}")
        response.success, response.message = ok, msg
        return response

    # ------------------------------------------------------------------ /imitate

    def _on_goal(self, goal):
        if self._busy.locked():
            self.get_logger().warn("rejecting /imitate goal: a trial is running")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    # ------------------------------------------------------------------ dead nodes

    def _served_by(self, node: str) -> set:
        """Service and action names the ROS graph lists for ``node`` (empty when it is gone)."""
        from rclpy.action import get_action_server_names_and_types_by_node

        names: set = set()
        for query in (
            self.get_service_names_and_types_by_node,
            lambda n, ns: get_action_server_names_and_types_by_node(self, n, ns),
        ):
            try:
                names |= {n for n, _ in query(node, "/")}
            except Exception:  # noqa: BLE001 - rclpy raises when the graph no longer has the node
                pass
        return names

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if not st.name.startswith(PROCESS_STATUS_PREFIX):
                continue
            node = st.hardware_id
            if st.level == DiagnosticStatus.OK:
                self._down_nodes.pop(node, None)
            elif node not in self._down_nodes:
                # a killed process's entries stay in the graph for its DDS lease: read them now
                served = self._served_by(node)
                self._down_nodes[node] = (st.message, served)
                self._deaths.append((time.monotonic(), node, st.message, served))
                self.get_logger().warn(f"{node} {st.message} (reported by the launcher)")

    def _lost_server(self, server: str | None, since: float) -> str | None:
        """Why the node serving ``server`` (a service or action name) is down or died after
        ``since`` (monotonic time; a respawned node no longer holds what it was asked), else None."""
        if server is None:
            return None
        for node, (message, served) in list(self._down_nodes.items()):
            if server in served:
                return f"{node} {message}"
        for t, node, message, served in list(self._deaths):
            if t >= since and server in served:
                return f"{node} {message}"
        return None

    def _wait(self, future, timeout_s: float, stage: str, goal_handle, server: str | None = None):
        """The result of ``future``; StageFailed on cancel, e-stop, timeout or when the node
        serving ``server`` has died (the launcher's /diagnostics)."""
        since = time.monotonic()
        deadline = since + timeout_s
        while not future.done():
            if goal_handle is not None and goal_handle.is_cancel_requested:
                raise Canceled(stage)
            if self._estop.is_set():
                raise StageFailed(stage, "emergency stop")
            lost = self._lost_server(server, since)
            if lost:
                raise StageFailed(stage, f"{server} has no server: {lost}")
            if time.monotonic() > deadline:
                raise StageFailed(stage, f"no answer after {timeout_s:.1f} s")
            time.sleep(0.01)
        return future.result()

    def _known_down(self, name: str, stage: str) -> None:
        """StageFailed at once when the launcher has reported the node serving ``name`` down
        (no wait for a server that is known to be gone)."""
        down = self._lost_server(name, time.monotonic())
        if down:
            raise StageFailed(stage, f"{name} has no server: {down}")

    def _call(self, name: str, request, timeout_s: float, stage: str, goal_handle):
        c = self._srv[name]
        self._known_down(name, stage)
        if not c.wait_for_service(timeout_sec=float(self.p["server_wait_s"])):
            raise StageFailed(stage, f"service {name} is not available")
        return self._wait(c.call_async(request), timeout_s, stage, goal_handle, server=name)

    def _move(self, which: str, names, positions, timeout_s: float, goal_handle):
        client = self._moves[which]
        self._known_down(f"/{which}/move", which)
        if not client.wait_for_server(timeout_sec=float(self.p["server_wait_s"])):
            raise StageFailed(which, f"action /{which}/move is not available (is the {which} driver running?)")
        goal = MoveActuators.Goal(
            joint_names=list(names),
            positions=[float(v) for v in positions],
            tolerance_m=float(self.p["move_tolerance_m"]),
            timeout_s=float(timeout_s),
        )
        try:
            gh = self._wait(
                client.send_goal_async(goal),
                float(self.p["server_wait_s"]) + 5.0,
                which,
                goal_handle,
                server=f"/{which}/move",
            )
        except StageFailed as exc:
            raise StageFailed(
                which, f"action /{which}/move did not answer the goal ({exc}): is the driver down?"
            ) from exc
        if not gh.accepted:
            raise StageFailed(which, f"/{which}/move rejected the goal")
        self._active_move = gh
        try:
            wrapped = self._wait(gh.get_result_async(), timeout_s + 5.0, which, goal_handle, server=f"/{which}/move")
        except (Canceled, StageFailed):
            gh.cancel_goal_async()  # the driver's goal ends too (the stop services follow)
            raise
        finally:
            self._active_move = None
        r = wrapped.result
        if not r.success:
            raise StageFailed(which, f"/{which}/move: {r.message} (max error {r.max_error_m * 1e3:.2f} mm)")
        return r

    def _execute(self, goal_handle):
        with self._busy:
            self._estop.clear()
            g = goal_handle.request
            request = TrialRequest(
                target_path=g.target_path,
                measurement_names=tuple(g.measurement_names),
                measurement_values=tuple(g.measurement_values),
                tolerance_m=float(g.tolerance_m),
                max_rounds=int(g.max_rounds),
                p95_tolerance_m=float(g.p95_tolerance_m),
                skip_scan=bool(g.skip_scan),
                record=bool(g.record),
            )
            settings = TrialSettings(
                trial_root=str(self.p["trial_root"]),
                settle_s=float(self.p["settle_s"]),
                min_tolerance_m=float(self.p["min_tolerance_m"]),
                # 0 (the scanner's own default) samples the planned skin at the settings' default
                scan_spacing_m=float(self.p["scan.spacing_m"]) or TrialSettings.scan_spacing_m,
                loop_params={k: v for k, v in self.p.items() if k.startswith("loop.")},
            )
            res = TrialRunner(GraphPort(self, goal_handle), settings).run(request)
            getattr(goal_handle, res.status)()
            self.get_logger().info(f"trial {res.status}: {res.message}")
            return result_msg(res)

    def _set_jamming(self, bar_names, pressure_pa, goal_handle) -> None:
        bars, pressures = list(bar_names), [float(v) for v in pressure_pa]
        if pressures and np.ptp(pressures) == 0.0:
            # one pressure for every bar: say so (empty names = every bar), which holds
            # whatever bar naming the jamming controller uses
            bars, pressures = [], [pressures[0]]
        r = self._call(
            "/jamming/set",
            SetJamming.Request(
                bar_names=bars, pressure_pa=pressures, wait=True, timeout_s=float(self.p["jamming_timeout_s"])
            ),
            float(self.p["jamming_timeout_s"]) + 5.0,
            "jamming",
            goal_handle,
        )
        if not r.success:
            raise StageFailed("jamming", f"/jamming/set: {r.message}")

    def _predict_stage(self, plan_obj, target, tolerance_m: float, goal_handle) -> tuple:
        """Ask /deformation/predict for the planned commands (marker for RViz); a missing
        service is reported, not fatal: the plan already carries the planner's prediction.
        Returns ``(detail, checked)``: ``checked`` = (PredictedError of the graph predictor's
        skin against the target, which model that was, that skin (vertices [m], faces)) or None."""
        c = self._srv["/deformation/predict"]
        if not c.wait_for_service(timeout_sec=min(1.0, float(self.p["server_wait_s"]))):
            return "no /deformation/predict on the graph: using the planner's prediction", None
        req = PredictDeformation.Request(
            joint_names=list(plan_obj.joint_names),
            joint_positions=[float(v) for v in plan_obj.joint_positions_m],
            bar_names=list(plan_obj.bar_names),
            bar_pressure_pa=[float(v) for v in plan_obj.bar_pressure_pa],
            tolerance_m=float(tolerance_m),
            fidelity=str(self.p["predict.fidelity"]),
            publish_marker=True,
        )
        r = self._wait(
            c.call_async(req), float(self.p["predict_timeout_s"]), "predict", goal_handle, server="/deformation/predict"
        )
        if not r.success:
            raise StageFailed("predict", f"/deformation/predict refused the plan: {r.message}")
        detail = f"graph predictor ({r.fidelity_used}, converged {r.converged})"
        checked = None
        if r.skin.vertices and r.skin.triangles:
            from mannequin.nodes.conversions import mesh_from_msg
            from mannequin.planning import skin_error
            from mannequin.planning.planner import moved_target
            from mannequin.registration.metrics import TargetSurface

            v, f = mesh_from_msg(r.skin)
            posed = moved_target(target, plan_obj.target_to_robot)  # the pose the target was planned in
            model = self.model()
            region = model.region if model.region is not None and len(model.region) == len(v) else None
            e = skin_error(v, TargetSurface(posed.vertices, posed.faces), region)
            checked = (
                e,
                f"checked by the graph's predictor at {r.fidelity_used}; the planner's "
                f"{plan_obj.fidelity} model predicted p95 {plan_obj.predicted.p95_m * 1e3:.2f} mm",
                (v, f),
            )
            e = e.stats
            detail += (
                f": skin -> target mean {e.mean_m * 1e3:.2f} mm, p95 {e.p95_m * 1e3:.2f} mm, "
                f"max {e.max_m * 1e3:.2f} mm (planner {plan_obj.fidelity}: p95 "
                f"{plan_obj.predicted.p95_m * 1e3:.2f} mm)"
            )
        self.get_logger().info(f"predict stage: {detail}")
        return detail, checked


def _transform_matrix(tf) -> np.ndarray:
    """4x4 of a geometry_msgs/Transform."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    q = tf.rotation
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = [tf.translation.x, tf.translation.y, tf.translation.z]
    return T


class GraphPort:
    """The trial's :class:`~mannequin.trial.TrialPort` over this node's clients, for one
    /imitate goal: every wait ends on the goal's cancel, an e-stop, its timeout or the death of
    the node that serves it."""

    def __init__(self, node: ShapeCommander, goal_handle) -> None:
        self.node, self.goal_handle = node, goal_handle

    def cancel_requested(self) -> bool:
        return bool(self.goal_handle.is_cancel_requested)

    def estopped(self) -> bool:
        return self.node._estop.is_set()

    def feedback(self, fb) -> None:
        self.goal_handle.publish_feedback(
            ImitateBody.Feedback(
                stage=fb.stage,
                stage_index=fb.stage_index,
                stage_count=fb.stage_count,
                progress=float(fb.progress),
                detail=fb.detail,
                round=int(fb.round),
                max_rounds=int(fb.max_rounds),
                best_p95_m=float(fb.best_p95_m),
            )
        )

    def start_recording(self) -> str:
        r = self.node._call("/recorder/start", Trigger.Request(), 10.0, "record", self.goal_handle)
        if not r.success:
            raise StageFailed("record", f"/recorder/start: {r.message}")
        return r.message

    def stop_recording(self) -> str:
        time.sleep(float(self.node.p["recorder_flush_wait_s"]))  # let /trial/result reach the recorder
        r = self.node._call("/recorder/stop", Trigger.Request(), 15.0, "record", None)
        if not r.success:
            raise StageFailed("record", r.message)
        return r.message

    def make_target(self, request: TrialRequest):
        return self.node.make_target(request.target_path, request.measurement_names, request.measurement_values)

    def make_plan(self, target, should_stop):
        return self.node.make_plan(target, should_stop=should_stop)

    def check_plan(self, plan, target, tolerance_m: float) -> tuple:
        return self.node._predict_stage(plan, target, tolerance_m, self.goal_handle)

    def move(self, which: str, names, positions_m) -> None:
        timeout_s = float(self.node.p[f"{which}_timeout_s"])
        self.node._move(which, names, positions_m, timeout_s, self.goal_handle)

    def set_jamming(self, bar_names, pressure_pa) -> None:
        self.node._set_jamming(bar_names, pressure_pa, self.goal_handle)

    def capture_scan(self, save_name: str) -> Scan:
        from mannequin.registration.io import points_from_pointcloud2

        p = self.node.p
        r = self.node._call(
            "/scanner/capture",
            CaptureScan.Request(
                spacing_m=float(p["scan.spacing_m"]),
                noise_m=float(p["scan.noise_m"]),
                random_pose=bool(p["scan.random_pose"]),
                save_path=save_name,
            ),
            float(p["scan_timeout_s"]),
            "scan",
            self.goal_handle,
        )
        if not r.success or not r.path:
            raise StageFailed("scan", f"/scanner/capture: {r.message or 'no scan file written'}")
        return Scan(r.path, points_from_pointcloud2(r.cloud))

    def evaluate(self, scan_path: str, target_path: str, heatmap_name: str, points_m=None) -> Evaluation:
        req = EvaluateScan.Request(scan_path=scan_path, target_path=target_path, heatmap_path=heatmap_name)
        if points_m is not None:
            from mannequin.registration.io import pointcloud2_from_points

            req.scan = pointcloud2_from_points(points_m)
        ev = self.node._call(
            "/scan/evaluate",
            req,
            float(self.node.p["evaluate_timeout_s"]),
            "evaluate",
            self.goal_handle,
        )
        if not ev.success:
            raise StageFailed("evaluate", f"/scan/evaluate: {ev.message}")
        return Evaluation(
            mean_m=float(ev.mean_m),
            p95_m=float(ev.p95_m),
            max_m=float(ev.scan_to_target_max_m),
            hausdorff_m=float(ev.hausdorff_m),
            scan_to_target=_transform_matrix(ev.scan_to_target),
            regions=[_region_dict(r) for r in ev.regions],
        )

    def stop_motion(self) -> str:
        return self.node.stop_all(include_jamming=False)[1]

    def closed_loop(self, plan, target, options):
        from mannequin.planning.closed_loop import ClosedLoop

        return ClosedLoop(self.node.model(), plan, target, options, self.node._options())

    def publish(self, topic: str, data: dict) -> None:
        self.node._trial_pubs[topic].publish(String(data=json.dumps(data, default=_json_default)))

    def log_error(self, text: str) -> None:
        self.node.get_logger().error(text)


def result_msg(res: TrialResult) -> ImitateBody.Result:
    """The ImitateBody result of a trial."""
    msg = ImitateBody.Result(success=bool(res.success), message=res.message, failed_stage=res.failed_stage)
    if res.plan is not None:
        fill_plan(msg, res.plan, "planned")
    if res.planned is not None:  # the graph's check of the plan, when there was one
        for stat in ("mean", "p95", "max"):
            setattr(msg, f"planned_{stat}_m", float(getattr(res.planned.stats, f"{stat}_m")))
        msg.planned_regions = region_msgs(res.planned)
    scanned = res.planned_scan
    for stat in ("mean", "p95", "max"):
        setattr(msg, f"planned_scan_{stat}_m", float(getattr(scanned, f"{stat}_m")) if scanned else math.nan)
    msg.rounds = [_round_msg(r) for r in res.rounds]
    best = res.best
    if best is not None:
        msg.best_round = int(best.round)
        msg.joint_positions = [float(v) for v in best.joint_positions_m]
        e = best.evaluation
        msg.achieved_mean_m, msg.achieved_p95_m = float(e.mean_m), float(e.p95_m)
        msg.achieved_max_m, msg.achieved_hausdorff_m = float(e.max_m), float(e.hausdorff_m)
        msg.achieved_regions = [RegionError(**d) for d in e.regions]
    msg.bag_path, msg.loop_message = res.bag_path, res.loop_message
    msg.stage_names, msg.stage_times_s = list(res.stage_names), [float(t) for t in res.stage_times_s]
    return msg


def _round_msg(r: Round) -> ImitationRound:
    d = r.to_dict()  # the message's fields, regions as dicts
    return ImitationRound(**{**d, "achieved_regions": [RegionError(**x) for x in d["achieved_regions"]]})


def _region_dict(r) -> dict:
    return {
        "region": r.region,
        "point_count": int(r.point_count),
        "mean_m": r.mean_m,
        "rms_m": r.rms_m,
        "p95_m": r.p95_m,
        "max_m": r.max_m,
    }


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _ranges_default() -> dict:
    """This robot's derived imitable ranges (config/imitable_ranges.yaml), Table I without them."""
    from mannequin.planning.targets import TABLE_I_RANGES, derived_ranges

    return derived_ranges() or TABLE_I_RANGES


def _table_i() -> dict:
    from mannequin.planning.targets import TABLE_I_RANGES

    return TABLE_I_RANGES


def main(args=None) -> int:
    return run_node(ShapeCommander, args, num_threads=6)


if __name__ == "__main__":
    raise SystemExit(main())
