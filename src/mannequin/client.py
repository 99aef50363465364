"""Operator client of the mannequin graph, in the spirit of nav2_simple_commander's BasicNavigator.

    from mannequin.client import Mannequin

    with Mannequin() as robot:
        plan = robot.plan("body.ply")                       # PlanResult
        trial = robot.imitate("body.ply", record=True)      # ImitationResult (blocking)
        handle = robot.imitate("body.ply", wait=False)      # ImitationHandle
        while not handle.done():
            print(handle.feedback)
        handle.cancel()

Every call is a client of the graph's services and actions (the same ones an operator's own
script would use). The client owns an rclpy context and a node spun on a background thread, so
blocking calls simply wait on futures.

Errors: a service/action that is not on the graph, or that does not answer in time, raises
:class:`GraphUnavailable`; a request refused by the graph comes back as a result with
``success=False`` and the graph's ``message``; malformed arguments raise ``ValueError`` before
anything is sent. All values are SI (metres, radians, pascals, seconds).
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import os
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mannequin.geometry.robot import JOINT_NAMES, PATCH_NAMES
from mannequin.nodes.conversions import mesh_from_msg

#: A client sees a server (its request writer matched the server's reader) before the server's
#: reader has matched the writer; a request written in between is lost (volatile QoS, as
#: rmw_fastrtps' service discovery does). A new client waits this long once before its first call.
DISCOVERY_SETTLE_S = 0.5

#: The graph's entry points: name -> (kind, type string).
GRAPH_API = {
    "/plan": ("service", "mannequin_interfaces/srv/PlanImitation"),
    "/plan_body": ("action", "mannequin_interfaces/action/PlanBody"),
    "/imitate": ("action", "mannequin_interfaces/action/ImitateBody"),
    "/estop": ("service", "std_srvs/srv/Trigger"),
    "/deformation/predict": ("service", "mannequin_interfaces/srv/PredictDeformation"),
    "/deformation/predict_skin": ("action", "mannequin_interfaces/action/PredictSkin"),
    "/scan/evaluate": ("service", "mannequin_interfaces/srv/EvaluateScan"),
    "/scanner/capture": ("service", "mannequin_interfaces/srv/CaptureScan"),
    "/jamming/set": ("service", "mannequin_interfaces/srv/SetJamming"),
    "/actuators/move": ("action", "mannequin_interfaces/action/MoveActuators"),
    "/platforms/move": ("action", "mannequin_interfaces/action/MoveActuators"),
    "/recorder/start": ("service", ""),
    "/recorder/stop": ("service", ""),
}


class MannequinError(RuntimeError):
    """Base class of the client's errors."""


class GraphUnavailable(MannequinError):
    """A service or action is not on the graph, or did not answer in time."""


# ----------------------------------------------------------------------------- results


@dataclass
class RegionErrorResult:
    """Shape error of one body region [m] (RegionError.msg)."""

    region: str
    point_count: int
    mean_m: float
    rms_m: float
    p95_m: float
    max_m: float

    @classmethod
    def from_msg(cls, m) -> RegionErrorResult:
        return cls(m.region, int(m.point_count), float(m.mean_m), float(m.rms_m), float(m.p95_m), float(m.max_m))


def _regions(msgs) -> list[RegionErrorResult]:
    return [RegionErrorResult.from_msg(m) for m in msgs]


@dataclass
class RoundResult:
    """One scan round of a trial (ImitationRound.msg): round 1 is the plan (open loop)."""

    round: int
    joint_positions: list[float]  # commanded [m], in the result's joint_names order
    bar_pressure_pa: list[float]
    predicted_p95_m: float  # round 1: the plan's; later: the closed loop's (area-weighted skin -> target)
    achieved_mean_m: float
    achieved_p95_m: float
    achieved_max_m: float
    achieved_hausdorff_m: float
    achieved_regions: list[RegionErrorResult]
    measured_fraction: float  # of the skin vertices the scan measured
    time_s: float  # the round's wall time (motion, settle, scan, evaluation, correction)
    scan_path: str

    @classmethod
    def from_msg(cls, m) -> RoundResult:
        return cls(
            int(m.round),
            [float(v) for v in m.joint_positions],
            [float(v) for v in m.bar_pressure_pa],
            float(m.predicted_p95_m),
            float(m.achieved_mean_m),
            float(m.achieved_p95_m),
            float(m.achieved_max_m),
            float(m.achieved_hausdorff_m),
            _regions(m.achieved_regions),
            float(m.measured_fraction),
            float(m.time_s),
            m.scan_path,
        )


@dataclass
class _Result:
    success: bool
    message: str

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def __bool__(self) -> bool:  # `if robot.plan(...):` reads naturally
        return bool(self.success)


@dataclass
class PlanResult(_Result):
    joint_names: list[str] = field(default_factory=list)
    joint_positions: list[float] = field(default_factory=list)  # [m]
    bar_names: list[str] = field(default_factory=list)
    bar_pressure_pa: list[float] = field(default_factory=list)  # [Pa]
    predicted_mean_m: float = math.nan
    predicted_p95_m: float = math.nan
    predicted_max_m: float = math.nan
    predicted_regions: list[RegionErrorResult] = field(default_factory=list)
    planning_time_s: float = math.nan

    @classmethod
    def from_msg(cls, r) -> PlanResult:
        return cls(
            bool(r.success),
            r.message,
            list(r.joint_names),
            [float(v) for v in r.joint_positions],
            list(r.bar_names),
            [float(v) for v in r.bar_pressure_pa],
            float(r.predicted_mean_m),
            float(r.predicted_p95_m),
            float(r.predicted_max_m),
            _regions(r.predicted_regions),
            float(r.planning_time_s),
        )


@dataclass
class ImitationResult(_Result):
    failed_stage: str = ""
    joint_names: list[str] = field(default_factory=list)
    joint_positions: list[float] = field(default_factory=list)
    bar_names: list[str] = field(default_factory=list)
    bar_pressure_pa: list[float] = field(default_factory=list)
    planned_mean_m: float = math.nan
    planned_p95_m: float = math.nan
    planned_max_m: float = math.nan
    planned_regions: list[RegionErrorResult] = field(default_factory=list)
    planned_scan_mean_m: float = math.nan  # the predicted skin evaluated as a scan is (achieved_*'s measure)
    planned_scan_p95_m: float = math.nan
    planned_scan_max_m: float = math.nan
    achieved_mean_m: float = math.nan
    achieved_p95_m: float = math.nan
    achieved_max_m: float = math.nan
    achieved_hausdorff_m: float = math.nan
    achieved_regions: list[RegionErrorResult] = field(default_factory=list)
    bag_path: str = ""
    stage_names: list[str] = field(default_factory=list)
    stage_times_s: list[float] = field(default_factory=list)
    canceled: bool = False
    rounds: list[RoundResult] = field(default_factory=list)  # every scanned round; achieved_* = the best's
    best_round: int = 0  # the round the robot was left at (1-based; 0 = none scanned)
    loop_message: str = ""  # why the closed loop stopped

    @classmethod
    def from_msg(cls, r, canceled: bool = False) -> ImitationResult:
        out = cls._from_msg(r, canceled)
        out.rounds = [RoundResult.from_msg(m) for m in r.rounds]
        out.best_round, out.loop_message = int(r.best_round), r.loop_message
        if "evaluate" not in out.stage_names or not out.success:  # not measured: no numbers, not zeros
            out.achieved_mean_m = out.achieved_p95_m = out.achieved_max_m = out.achieved_hausdorff_m = math.nan
        if "plan" not in out.stage_names or not out.joint_names:
            out.planned_mean_m = out.planned_p95_m = out.planned_max_m = math.nan
        return out

    @classmethod
    def _from_msg(cls, r, canceled: bool = False) -> ImitationResult:
        return cls(
            bool(r.success),
            r.message,
            r.failed_stage,
            list(r.joint_names),
            [float(v) for v in r.joint_positions],
            list(r.bar_names),
            [float(v) for v in r.bar_pressure_pa],
            float(r.planned_mean_m),
            float(r.planned_p95_m),
            float(r.planned_max_m),
            _regions(r.planned_regions),
            float(r.planned_scan_mean_m),
            float(r.planned_scan_p95_m),
            float(r.planned_scan_max_m),
            float(r.achieved_mean_m),
            float(r.achieved_p95_m),
            float(r.achieved_max_m),
            float(r.achieved_hausdorff_m),
            _regions(r.achieved_regions),
            r.bag_path,
            list(r.stage_names),
            [float(v) for v in r.stage_times_s],
            canceled,
        )


@dataclass
class PredictionResult(_Result):
    fidelity_used: str = ""
    expected_error_m: float = math.nan
    iterations: int = 0
    residual: float = math.nan
    converged: bool = False
    stage_names: list[str] = field(default_factory=list)
    stage_times_s: list[float] = field(default_factory=list)
    max_displacement_m: float = math.nan
    skin_vertices_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    skin_faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.int64), repr=False)

    @classmethod
    def from_msg(cls, r) -> PredictionResult:
        v, f = mesh_from_msg(r.skin)
        return cls(
            bool(r.success),
            r.message,
            r.fidelity_used,
            float(r.expected_error_m),
            int(r.iterations),
            float(r.residual),
            bool(r.converged),
            list(r.stage_names),
            [float(t) for t in r.stage_times_s],
            float(r.max_displacement_m),
            v,
            f,
        )

    def to_dict(self) -> dict:
        d = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("skin_vertices_m", "skin_faces")}
        d["skin_vertex_count"] = int(len(self.skin_vertices_m))
        d["skin_face_count"] = int(len(self.skin_faces))
        return d


@dataclass
class EvaluationResult(_Result):
    trusted: bool = False
    fitness: float = math.nan
    inlier_rmse_m: float = math.nan
    hausdorff_m: float = math.nan
    scan_to_target_max_m: float = math.nan
    target_to_scan_max_m: float = math.nan
    mean_m: float = math.nan
    rms_m: float = math.nan
    p95_m: float = math.nan
    regions: list[RegionErrorResult] = field(default_factory=list)
    heatmap_path: str = ""
    time_s: float = math.nan

    @classmethod
    def from_msg(cls, r) -> EvaluationResult:
        return cls(
            bool(r.success),
            r.message,
            bool(r.trusted),
            float(r.fitness),
            float(r.inlier_rmse_m),
            float(r.hausdorff_m),
            float(r.scan_to_target_max_m),
            float(r.target_to_scan_max_m),
            float(r.mean_m),
            float(r.rms_m),
            float(r.p95_m),
            _regions(r.regions),
            r.heatmap_path,
            float(r.time_s),
        )


@dataclass
class ServiceCallResult(_Result):
    """Answer of a service without a dedicated result type (Trigger, recorder)."""

    service: str = ""
    fields: dict = field(default_factory=dict)  # every other response field


@dataclass
class Status:
    """What is on the graph now. ``available`` maps GRAPH_API names to presence."""

    nodes: list[str]
    available: dict[str, bool]
    joint_positions: dict[str, float]  # [m], from /actuators/joint_states and /platforms/joint_states
    jamming: dict[str, dict]  # bar -> {pressure_pa, setpoint_pa, jammed, settled}
    diagnostics: list[dict]  # {name, level, message}

    @property
    def success(self) -> bool:
        return bool(self.nodes)

    @property
    def message(self) -> str:
        missing = [k for k, v in self.available.items() if not v]
        return f"{len(self.nodes)} nodes; missing: {', '.join(missing) or 'none'}"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class ImitationFeedback:
    stage: str
    stage_index: int
    stage_count: int
    progress: float
    detail: str
    stamp_s: float  # time.monotonic() when received
    round: int = 0  # scan round (1 = the plan, open loop; 0 before motion)
    max_rounds: int = 0
    best_p95_m: float = math.nan  # lowest achieved p95 so far [m]


# ----------------------------------------------------------------------------- helpers


def split_measurements(measurements: Mapping[str, float] | None) -> tuple[list[str], list[float]]:
    """Names and values (SI) of a measurement mapping; unknown names / non-finite -> ValueError."""
    if not measurements:
        return [], []
    from mannequin.geometry.measure import MEASUREMENT_NAMES  # those /plan and /imitate understand

    names, values = [], []
    for k, v in measurements.items():
        if k not in MEASUREMENT_NAMES:
            raise ValueError(f"unknown measurement {k!r}; known: {', '.join(MEASUREMENT_NAMES)}")
        v = float(v)
        if not math.isfinite(v):
            raise ValueError(f"measurement {k!r} is not finite ({v})")
        names.append(k)
        values.append(v)
    return names, values


def _target_path(target, tmpdir: list) -> str:
    """A file path for ``target``: a path as is, or a trimesh mesh written to a temporary PLY."""
    if target is None:
        return ""
    if isinstance(target, (str, os.PathLike)):
        p = Path(target).expanduser()
        if not p.is_file():
            raise ValueError(f"target file {p} does not exist")
        return str(p.resolve())
    if hasattr(target, "vertices") and hasattr(target, "faces") and hasattr(target, "export"):
        d = tempfile.mkdtemp(prefix="mannequin_target_")
        tmpdir.append(d)
        path = os.path.join(d, "target.ply")
        target.export(path)
        return path
    raise ValueError(f"target must be a mesh file path or a trimesh.Trimesh, got {type(target).__name__}")


def _target_args(target, measurements, tmpdir: list) -> tuple[str, list[str], list[float]]:
    if (target is None) == (not measurements):
        raise ValueError("give exactly one of a target mesh or body measurements")
    if isinstance(target, Mapping):  # imitate({"shoulder_width": 0.4}) reads naturally too
        target, measurements = None, target
    names, values = split_measurements(measurements)
    return _target_path(target, tmpdir), names, values


def _import_type(type_string: str):
    """The Python class of a ROS type string such as ``std_srvs/srv/Trigger``."""
    pkg, kind, name = type_string.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


# ----------------------------------------------------------------------------- handle


class ImitationHandle:
    """A running /imitate goal: ``done()``, ``result()``, ``cancel()``, ``feedback``."""

    def __init__(self, client: Mannequin, goal_handle, feedback_callback=None) -> None:
        self._client = client
        self._goal = goal_handle
        self._result_future = goal_handle.get_result_async()
        self.feedback: ImitationFeedback | None = None
        self.feedback_history: list[ImitationFeedback] = []
        self._callback = feedback_callback
        self._cancel_requested = False

    def _on_feedback(self, msg) -> None:
        f = msg.feedback
        fb = ImitationFeedback(
            f.stage,
            int(f.stage_index),
            int(f.stage_count),
            float(f.progress),
            f.detail,
            time.monotonic(),
            int(f.round),
            int(f.max_rounds),
            float(f.best_p95_m),
        )
        self.feedback = fb
        self.feedback_history.append(fb)
        if self._callback is not None:
            self._callback(fb)

    def done(self) -> bool:
        return self._result_future.done()

    def result(self, timeout_s: float | None = None) -> ImitationResult:
        """Wait for the result (``timeout_s`` None = forever); GraphUnavailable on timeout."""
        self._client._wait(self._result_future, timeout_s, "/imitate result")
        from action_msgs.msg import GoalStatus

        wrapped = self._result_future.result()
        canceled = wrapped.status == GoalStatus.STATUS_CANCELED
        return ImitationResult.from_msg(wrapped.result, canceled=canceled)

    def cancel(self, timeout_s: float = 30.0) -> bool:
        """Ask the commander to cancel (it stops the drivers); True if the cancel was accepted."""
        self._cancel_requested = True
        fut = self._goal.cancel_goal_async()
        self._client._wait(fut, timeout_s, "/imitate cancel")
        return len(fut.result().goals_canceling) > 0


# ----------------------------------------------------------------------------- client


class Mannequin:
    """Operator client of the mannequin graph (see module docstring).

    ``timeout_s`` bounds waiting for a server to appear and for short services; long calls
    (plan, predict, evaluate, imitate) take their own ``timeout_s`` argument.
    """

    def __init__(self, node_name: str = "mannequin_client", *, timeout_s: float = 10.0, namespace: str = "") -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import MultiThreadedExecutor

        self.timeout_s = float(timeout_s)
        self._context = Context()
        rclpy.init(context=self._context)
        self._node = rclpy.create_node(f"{node_name}_{os.getpid()}", namespace=namespace, context=self._context)
        self._executor = MultiThreadedExecutor(num_threads=4, context=self._context)
        self._executor.add_node(self._node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name="mannequin_client_spin", daemon=True)
        self._thread.start()
        self._clients: dict[str, Any] = {}
        self._settled: set[str] = set()  # services whose first call waited DISCOVERY_SETTLE_S
        self._tmpdirs: list[str] = []

    # -- plumbing

    def _spin(self) -> None:
        while not self._stop.is_set() and self._context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - the context went down while closing
                if self._stop.is_set() or not self._context.ok():
                    return
                raise

    @property
    def node(self):
        """The client's rclpy node (for extra subscriptions in operator scripts)."""
        return self._node

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self._thread.join(timeout=5)
        from mannequin.nodes import stop_executor

        try:
            stop_executor(self._executor, timeout_s=2.0)
            self._node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self._context)

    def __enter__(self) -> Mannequin:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _wait(self, future, timeout_s: float | None, what: str):
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not future.done():
            if deadline is not None and time.monotonic() > deadline:
                raise GraphUnavailable(f"{what}: no answer after {timeout_s:.1f} s")
            time.sleep(0.005)
        return future.result()

    def _service(self, name: str, srv_type, wait_s: float | None = None):
        from mannequin.nodes import service_qos

        key = f"srv:{name}"
        client = self._clients.get(key)
        if client is None:
            client = self._node.create_client(srv_type, name, qos_profile=service_qos())
            self._clients[key] = client
        wait = self.timeout_s if wait_s is None else wait_s
        if not client.wait_for_service(timeout_sec=wait):
            raise GraphUnavailable(f"service {name} is not available (waited {wait:.1f} s): is the graph running?")
        if key not in self._settled:
            time.sleep(DISCOVERY_SETTLE_S)
            self._settled.add(key)
        return client

    def _action(self, name: str, action_type, wait_s: float | None = None):
        from mannequin.nodes.action_client import ActionClient

        key = f"act:{name}"
        client = self._clients.get(key)
        if client is None:
            client = ActionClient(self._node, action_type, name)
            self._clients[key] = client
        wait = self.timeout_s if wait_s is None else wait_s
        if not client.wait_for_server(timeout_sec=wait):
            raise GraphUnavailable(f"action {name} is not available (waited {wait:.1f} s): is the graph running?")
        return client

    def _call(self, name: str, srv_type, request, timeout_s: float | None):
        client = self._service(name, srv_type)
        return self._wait(client.call_async(request), timeout_s, f"service {name}")

    def wait_until_ready(self, names: Sequence[str] = ("/plan", "/imitate", "/estop"), timeout_s: float = 30.0) -> None:
        """Block until every named service/action of GRAPH_API is up; GraphUnavailable otherwise."""
        deadline = time.monotonic() + timeout_s
        missing = list(names)
        while missing and time.monotonic() < deadline:
            present = self._present()
            missing = [n for n in names if not present.get(n, False)]
            if missing:
                time.sleep(0.2)
        if missing:
            raise GraphUnavailable(f"not on the graph after {timeout_s:.1f} s: {', '.join(missing)}")

    def _present(self) -> dict[str, bool]:
        # Servers only: the graph-wide service list also names services that merely have a
        # client (a client creates the request topic), which is not "available".
        services = set()
        for name, ns in self._node.get_node_names_and_namespaces():
            try:
                services.update(n for n, _ in self._node.get_service_names_and_types_by_node(name, ns))
            except Exception:  # noqa: BLE001 - the node left between the two calls
                continue
        out = {}
        for name, (kind, _) in GRAPH_API.items():
            probe = f"{name}/_action/send_goal" if kind == "action" else name
            out[name] = probe in services
        return out

    # -- the operator API

    def plan(
        self,
        target=None,
        measurements: Mapping[str, float] | None = None,
        *,
        method: str = "lsq",
        timeout_s: float = 120.0,
        feedback_callback: Callable[[int, float], None] | None = None,
    ) -> PlanResult:
        """Plan strokes, platform positions and jamming for a target mesh file or measurements
        (action /plan_body: nothing moves). ``feedback_callback(predictions, elapsed_s)`` follows
        the plan; Ctrl-C or the timeout cancels it on the commander too."""
        from mannequin_interfaces.action import PlanBody

        path, names, values = _target_args(target, measurements, self._tmpdirs)
        if method not in ("lsq", "per_patch", ""):
            raise ValueError(f"method must be 'lsq' or 'per_patch', got {method!r}")
        client = self._action("/plan_body", PlanBody)

        def on_feedback(msg):
            if feedback_callback is not None:
                feedback_callback(int(msg.feedback.predictions), float(msg.feedback.elapsed_s))

        goal = PlanBody.Goal(target_path=path, measurement_names=names, measurement_values=values, method=method)
        handle = self._wait(client.send_goal_async(goal, feedback_callback=on_feedback), 60.0, "/plan_body goal")
        if not handle.accepted:
            return PlanResult.from_msg(PlanBody.Result(success=False, message="the commander rejected the plan"))
        result = handle.get_result_async()
        try:
            return PlanResult.from_msg(self._wait(result, timeout_s, "/plan_body").result)
        except KeyboardInterrupt:  # the plan must not go on without its caller
            handle.cancel_goal_async()
            raise
        except GraphUnavailable as exc:
            self._wait(handle.cancel_goal_async(), 5.0, "/plan_body cancel")
            ended = self._wait(result, 5.0, "/plan_body cancel").result
            raise GraphUnavailable(f"{exc}; the commander stopped the plan: {ended.message}") from None

    def imitate(
        self,
        target=None,
        measurements: Mapping[str, float] | None = None,
        *,
        record: bool = False,
        skip_scan: bool = False,
        tolerance_m: float = 0.0,
        rounds: int = 0,
        p95_tolerance_m: float = 0.0,
        wait: bool = True,
        feedback_callback: Callable[[ImitationFeedback], None] | None = None,
        timeout_s: float | None = 600.0,
    ):
        """Run /imitate. ``wait=True``: block and return an ImitationResult; else an ImitationHandle.

        ``tolerance_m``: accuracy asked of the predictor (0 = its default); ``rounds``: scan
        rounds at most, the plan's (open loop) included (0 = the commander's ``loop.max_rounds``,
        1 = open loop); ``p95_tolerance_m``: the closed loop stops once an achieved p95 is at or
        below this (0 = ``loop.tolerance_m``)."""
        from mannequin_interfaces.action import ImitateBody

        path, names, values = _target_args(target, measurements, self._tmpdirs)
        if not (math.isfinite(tolerance_m) and tolerance_m >= 0):
            raise ValueError(f"tolerance_m must be >= 0, got {tolerance_m}")
        if not (math.isfinite(p95_tolerance_m) and p95_tolerance_m >= 0):
            raise ValueError(f"p95_tolerance_m must be >= 0, got {p95_tolerance_m}")
        if int(rounds) != rounds or not 0 <= rounds <= 100:
            raise ValueError(f"rounds must be an integer in 0..100 (0 = the commander's default), got {rounds}")
        client = self._action("/imitate", ImitateBody)
        goal = ImitateBody.Goal(
            target_path=path,
            measurement_names=names,
            measurement_values=values,
            tolerance_m=float(tolerance_m),
            record=bool(record),
            skip_scan=bool(skip_scan),
            max_rounds=int(rounds),
            p95_tolerance_m=float(p95_tolerance_m),
        )
        holder: dict[str, ImitationHandle] = {}
        early: list = []

        def on_feedback(msg):
            h = holder.get("h")
            if h is None:
                early.append(msg)
            else:
                h._on_feedback(msg)

        send = client.send_goal_async(goal, feedback_callback=on_feedback)
        # the acceptance needs the commander's executor: on a busy machine it can lag far behind
        # the discovery of the server, so it gets at least a minute
        goal_handle = self._wait(send, max(self.timeout_s, 60.0), "/imitate goal")
        if not goal_handle.accepted:
            return ImitationResult(
                False, "the commander rejected the goal (is another trial running?)", failed_stage="accept"
            )
        handle = ImitationHandle(self, goal_handle, feedback_callback)
        holder["h"] = handle
        for m in early:
            handle._on_feedback(m)
        if not wait:
            return handle
        try:
            return handle.result(timeout_s)
        except KeyboardInterrupt:  # Ctrl-C of an operator script must stop the robot
            handle.cancel()
            raise

    def predict(
        self,
        joint_positions: Mapping[str, float] | Sequence[float] | None = None,
        *,
        bar_pressure_pa: Mapping[str, float] | None = None,
        fidelity: str = "",
        tolerance_m: float = 0.0,
        publish_marker: bool = False,
        timeout_s: float = 300.0,
    ) -> PredictionResult:
        """Predict the skin for joint positions (name -> m, or 29 values in JOINT_NAMES order)."""
        from mannequin_interfaces.srv import PredictDeformation

        if joint_positions is None:
            names, values = list(PATCH_NAMES), [0.0] * len(PATCH_NAMES)
        elif isinstance(joint_positions, Mapping):
            names, values = list(joint_positions), [float(v) for v in joint_positions.values()]
        else:
            values = [float(v) for v in joint_positions]
            if len(values) not in (len(PATCH_NAMES), len(JOINT_NAMES)):
                raise ValueError(f"give 27 strokes or 29 joint positions, got {len(values)} values")
            names = list(JOINT_NAMES[: len(values)])
        if not all(math.isfinite(v) for v in values):
            raise ValueError("joint positions must be finite")
        bars = dict(bar_pressure_pa or {})
        req = PredictDeformation.Request(
            joint_names=names,
            joint_positions=values,
            bar_names=list(bars),
            bar_pressure_pa=[float(v) for v in bars.values()],
            tolerance_m=float(tolerance_m),
            fidelity=fidelity,
            publish_marker=bool(publish_marker),
        )
        return PredictionResult.from_msg(self._call("/deformation/predict", PredictDeformation, req, timeout_s))

    def evaluate(
        self, scan, target, *, skip_global: bool = False, heatmap_path: str = "", timeout_s: float = 120.0
    ) -> EvaluationResult:
        """Align a scan file to a target mesh file (/scan/evaluate) and measure the error.
        ``heatmap_path``: a file name relative to the evaluator's results directory (its
        parameter ``results_dir``); the result's ``heatmap_path`` is where it was written."""
        from mannequin_interfaces.srv import EvaluateScan

        scan_p, target_p = Path(scan).expanduser(), Path(target).expanduser()
        for what, p in (("scan", scan_p), ("target", target_p)):
            if not p.is_file():
                raise ValueError(f"{what} file {p} does not exist")
        req = EvaluateScan.Request(
            scan_path=str(scan_p.resolve()),
            target_path=str(target_p.resolve()),
            skip_global=bool(skip_global),
            heatmap_path=str(heatmap_path),
        )
        return EvaluationResult.from_msg(self._call("/scan/evaluate", EvaluateScan, req, timeout_s))

    def capture(
        self,
        save_path: str = "",
        *,
        random_pose: bool = False,
        spacing_m: float = 0.0,
        noise_m: float = -1.0,
        timeout_s: float = 60.0,
    ) -> ServiceCallResult:
        """Take a scan with /scanner/capture; ``save_path`` is relative to the scanner's results
        directory, ``fields['path']`` is the PLY written (if asked)."""
        from mannequin_interfaces.srv import CaptureScan

        req = CaptureScan.Request(
            spacing_m=float(spacing_m), noise_m=float(noise_m), random_pose=bool(random_pose), save_path=str(save_path)
        )
        r = self._call("/scanner/capture", CaptureScan, req, timeout_s)
        return ServiceCallResult(
            bool(r.success),
            r.message,
            "/scanner/capture",
            {"path": r.path, "point_count": int(r.cloud.width * r.cloud.height)},
        )

    def _ensure_monitor(self) -> None:
        """Subscriptions to the state topics, created once and kept (destroying subscriptions
        while the executor thread waits on them is a known source of lost callbacks)."""
        if getattr(self, "_monitor", None) is not None:
            return
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
        from sensor_msgs.msg import JointState

        from mannequin_interfaces.msg import JammingState

        self._mon_lock = threading.Lock()
        self._mon = {"joints": {}, "jamming": {}, "diags": {}}

        def on_joints(msg):
            with self._mon_lock:
                self._mon["joints"].update({n: float(p) for n, p in zip(msg.name, msg.position)})

        def on_jamming(msg):
            def at(seq, i, default):
                return seq[i] if i < len(seq) else default

            with self._mon_lock:
                for i, b in enumerate(msg.bar_names):
                    self._mon["jamming"][b] = {
                        "pressure_pa": float(at(msg.pressure_pa, i, math.nan)),
                        "setpoint_pa": float(at(msg.setpoint_pa, i, math.nan)),
                        "jammed": bool(at(msg.jammed, i, False)),
                        "settled": bool(at(msg.settled, i, False)),
                    }

        def on_diag(msg):
            with self._mon_lock:
                for st in msg.status:
                    lvl = st.level if isinstance(st.level, int) else int.from_bytes(st.level, "little")
                    self._mon["diags"][st.name] = {"name": st.name, "level": lvl, "message": st.message}

        group = MutuallyExclusiveCallbackGroup()  # state callbacks never take every executor thread
        self._monitor = [
            self._node.create_subscription(JointState, "/actuators/joint_states", on_joints, 10, callback_group=group),
            self._node.create_subscription(JointState, "/platforms/joint_states", on_joints, 10, callback_group=group),
            self._node.create_subscription(JammingState, "/jamming/state", on_jamming, 10, callback_group=group),
            self._node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50, callback_group=group),
        ]

    def status(self, listen_s: float = 1.5) -> Status:
        """Nodes, which API entry points exist, and the joint states, jamming state and
        diagnostics received during the last ``listen_s`` seconds (fresh values only)."""
        self._ensure_monitor()
        with self._mon_lock:
            for v in self._mon.values():
                v.clear()
        me = self._node.get_name()
        t0 = time.monotonic()
        nodes: list[str] = []
        # listen listen_s, then on until discovery settles: the node set unchanged for 1.5 s and
        # holding every node mannequin_launch reports running (its /diagnostics statuses); while
        # nothing is discovered keep looking up to timeout_s
        from mannequin.launching import PROCESS_STATUS_PREFIX

        changed = t0
        while True:
            time.sleep(0.1)
            now_nodes = sorted(n for n in self._node.get_node_names() if n != me and not n.startswith("_"))
            now = time.monotonic()
            if now_nodes != nodes:
                nodes, changed = now_nodes, now
            elapsed = now - t0
            if elapsed >= max(listen_s, self.timeout_s):
                break
            with self._mon_lock:
                running = {
                    d["name"][len(PROCESS_STATUS_PREFIX) :]
                    for d in self._mon["diags"].values()
                    if d["name"].startswith(PROCESS_STATUS_PREFIX) and d["level"] == 0
                }
            if elapsed >= listen_s and nodes and now - changed >= 1.5 and running <= set(nodes):
                break
        present = self._present()
        with self._mon_lock:
            return Status(
                nodes,
                present,
                dict(sorted(self._mon["joints"].items())),
                dict(self._mon["jamming"]),
                list(self._mon["diags"].values()),
            )

    def estop(self, timeout_s: float = 10.0) -> ServiceCallResult:
        """Stop everything: /estop on the commander; if it is absent, every driver's stop service."""
        from std_srvs.srv import Trigger

        try:
            r = self._call("/estop", Trigger, Trigger.Request(), timeout_s)
            return ServiceCallResult(bool(r.success), r.message, "/estop")
        except GraphUnavailable as exc:
            first_error = str(exc)
        # Fallback: the drivers' own stop services (an operator must be able to stop the robot
        # even when the commander is down).
        answered, failures = [], []
        for name, type_string in self._driver_stop_services():
            try:
                srv_type = _import_type(type_string)
                r = self._call(name, srv_type, srv_type.Request(), timeout_s)
                (answered if getattr(r, "success", True) else failures).append(f"{name}: {getattr(r, 'message', '')}")
            except Exception as exc:  # noqa: BLE001 - report every driver
                failures.append(f"{name}: {exc}")
        if not answered and not failures:
            raise GraphUnavailable(f"{first_error}; and no driver stop service is on the graph")
        msg = f"/estop unavailable, stopped drivers directly: {'; '.join(answered) or 'none'}"
        if failures:
            msg += f"; FAILED: {'; '.join(failures)}"
        return ServiceCallResult(not failures, msg, "drivers")

    def _driver_stop_services(self) -> list[tuple[str, str]]:
        out = []
        for name, types in self._node.get_service_names_and_types():
            if name.endswith("/stop") and not name.startswith("/recorder") and types:
                out.append((name, types[0]))
        return sorted(out)

    def _generic(self, service: str, timeout_s: float, **values) -> ServiceCallResult:
        """Call a service whose type is looked up on the graph, filling the request fields it has."""
        deadline = time.monotonic() + self.timeout_s
        type_string = ""
        while time.monotonic() < deadline and not type_string:
            for n, types in self._node.get_service_names_and_types():
                if n == service and types:
                    type_string = types[0]
            if not type_string:
                time.sleep(0.1)
        if not type_string:
            raise GraphUnavailable(f"service {service} is not available (waited {self.timeout_s:.1f} s)")
        srv_type = _import_type(type_string)
        req = srv_type.Request()
        fields = req.get_fields_and_field_types()
        for k, v in values.items():
            if k in fields and v is not None:
                setattr(req, k, v)
        r = self._call(service, srv_type, req, timeout_s)
        extra = {}
        for k in r.get_fields_and_field_types():
            if k in ("success", "message"):
                continue
            v = getattr(r, k)
            extra[k] = v if isinstance(v, (str, int, float, bool)) else str(v)
        return ServiceCallResult(bool(getattr(r, "success", True)), getattr(r, "message", ""), service, extra)

    def record_start(self, timeout_s: float = 10.0) -> ServiceCallResult:
        """Start a recording (/recorder/start, std_srvs/Trigger: the recorder names the bag
        ``<bag_prefix>_<UTC time>`` under its ``bag_root``); ``message`` is the bag path."""
        return self._generic("/recorder/start", timeout_s)

    def record_stop(self, timeout_s: float = 30.0) -> ServiceCallResult:
        """Stop the recording (/recorder/stop)."""
        return self._generic("/recorder/stop", timeout_s)
