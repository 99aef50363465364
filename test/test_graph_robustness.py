"""The graph keeps running: bad requests against every service and action of a live graph
(every node a real process with real rclpy), each followed by a good request that succeeds,
and every node still alive after each test; request-named output paths; concurrent callers
all answered (result or busy); reply loss on the actuator board.

One graph serves the module (start-up dominates): mock_hardware (fast emulator, scanner on
the skin at the laplacian level), the three drivers, the predictor and the commander's model
on the paper's square sample (cheap), the evaluator and the recorder.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from conftest import InProcessGraph, ProcessLauncher

from mannequin.cli.graph import fresh_domain
from mannequin.client import DISCOVERY_SETTLE_S
from mannequin.hardware.config import default_config_path, merge
from mannequin.nodes import service_qos

FAST = {
    "emulator": {
        "actuator": {"speed_m_s": 0.1, "accel_m_s2": 5.0},
        "stepper": {"speed_m_s": 0.2, "accel_m_s2": 5.0, "initial_position_m": 0.004},
        "pneumatic": {"bar_tau_s": 0.08, "vent_tau_s": 0.05, "pump_tau_s": 0.05},
    },
    # two developers' test sessions share the cores: patient replies, as the mock graph uses
    "serial": {"timeout_s": 0.2, "retries": 3, "backoff_initial_s": 0.05, "backoff_max_s": 0.2},
}
PREDICT_QUEUE, EVALUATE_QUEUE = 4, 3
STRESS_S = float(os.environ.get("MANNEQUIN_STRESS_S", "20"))  # the full run: 60
#: a good prediction on the square sample (one patch; the platforms left out are at rest)
PRED = {"joint_names": ["patch_01"], "joint_positions": [0.01]}


class Graph:
    """The node processes, a client-side rclpy graph, the directories they write into."""

    def __init__(self, root: Path) -> None:
        import rclpy
        from rclpy.context import Context

        self.root = root
        self.results, self.outside = root / "results", root / "outside"
        self.outside.mkdir()
        hw = merge(yaml.safe_load(default_config_path().read_text()), FAST)
        self.hw = root / "hardware.yaml"
        self.hw.write_text(yaml.safe_dump(hw))
        dev = str(root / "dev")
        self.procs = ProcessLauncher(root)
        hwp = ["-p", f"config_file:={self.hw}", "-p", f"device_dir:={dev}"]
        self.mock = self.procs.start(
            "mock_hardware",
            "--ros-args",
            *hwp,
            "-p",
            f"results_dir:={self.results / 'scanner'}",
            "-p",
            "simulated_robot.fidelity:=laplacian",
            "-p",
            "scanner.queue_depth:=2",
        )
        self.procs.wait_until(lambda: (root / "dev" / "pneumatics").exists(), 30.0, "mock ptys", [self.mock])
        self.drivers = [
            self.procs.start(n, "--ros-args", *hwp, "-p", "autostart:=true")
            for n in ("actuator_driver", "stepper_driver", "jamming_controller")
        ]
        self.predictor = self.procs.start(
            "deformation_predictor",
            "--ros-args",
            "-p",
            "scene:=square",
            "-p",
            "model:=tet",
            "-p",
            "resolution_m:=0.01",
            "-p",
            "reference_resolution_m:=0.01",
            "-p",
            f"queue_depth:={PREDICT_QUEUE}",
        )
        self.evaluator = self.procs.start(
            "scan_evaluator",
            "--ros-args",
            "-p",
            f"results_dir:={self.results / 'evaluator'}",
            "-p",
            f"queue_depth:={EVALUATE_QUEUE}",
        )
        self.recorder = self.procs.start(
            "trial_recorder", "--ros-args", "-p", f"bag_root:={root / 'bags'}", "-p", "flush_period_s:=0.5"
        )
        self.commander = self.procs.start(
            "shape_commander",
            "--ros-args",
            "-p",
            "model.scene:=square",
            "-p",
            "model.resolution_m:=0.01",
            "-p",
            "planner.bar_candidates:=[vented]",
            "-p",
            "planner.refine_iterations:=0",
            "-p",
            "planner.polish_steps:=0",
            "-p",
            "planner.per_patch_candidate:=false",
            "-p",
            "planner.align_rounds:=1",
            "-p",
            "server_wait_s:=2.0",
            "-p",
            "settle_s:=0.1",
            "-p",
            f"trial_root:={root / 'trials'}",
        )
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.client = InProcessGraph(self.ctx)
        self.node = self.client.node("robustness_client")
        self._clients = {}

    # ------------------------------------------------------------------ calls
    def srv(self, name: str, srv_type, timeout_s: float = 60.0):
        if name not in self._clients:
            c = self.node.create_client(srv_type, name, qos_profile=service_qos())
            self.procs.wait_until(lambda: c.service_is_ready(), timeout_s, f"service {name}")
            time.sleep(DISCOVERY_SETTLE_S)
            self._clients[name] = c
        return self._clients[name]

    def call(self, name: str, srv_type, wait_s: float = 120.0, **fields):
        return self.client.wait_for(self.srv(name, srv_type).call_async(srv_type.Request(**fields)), wait_s)

    def action(self, name: str, action_type, goal, timeout_s: float = 60.0):
        """(accepted, result) of one goal."""
        from mannequin.nodes.action_client import ActionClient

        key = ("action", name)
        if key not in self._clients:
            c = ActionClient(self.node, action_type, name)
            self.procs.wait_until(lambda: c.server_is_ready(), 60.0, f"action {name}")
            self._clients[key] = c
        gh = self.client.wait_for(self._clients[key].send_goal_async(goal), 10.0)
        if not gh.accepted:
            return False, None
        return True, self.client.wait_for(gh.get_result_async(), timeout_s).result

    def set_param(self, node: str, name: str, value) -> None:
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        r = self.call(
            f"/{node}/set_parameters", SetParameters, parameters=[Parameter(name, value=value).to_parameter_msg()]
        )
        assert r.results[0].successful, r.results[0].reason

    def all_procs(self):
        return [self.mock, *self.drivers, self.predictor, self.evaluator, self.recorder, self.commander]

    def check_alive(self) -> None:
        for p in self.all_procs():
            p.check_alive()

    def close(self) -> None:
        import rclpy

        self.client.close()
        rclpy.try_shutdown(context=self.ctx)
        self.procs.stop_all()


@pytest.fixture(scope="module")
def g(tmp_path_factory):
    saved = os.environ.get("ROS_DOMAIN_ID")
    os.environ["ROS_DOMAIN_ID"] = fresh_domain()
    graph = Graph(tmp_path_factory.mktemp("robust"))
    try:
        yield graph
    finally:
        graph.close()
        if saved is None:
            os.environ.pop("ROS_DOMAIN_ID", None)
        else:
            os.environ["ROS_DOMAIN_ID"] = saved


@pytest.fixture(autouse=True)
def every_node_survives(g):
    yield
    time.sleep(0.3)
    g.check_alive()
    for p in g.all_procs():
        log = p.log()
        assert "a callback raised" not in log and "deque mutated" not in log, f"{p.name}:\n{log[-3000:]}"


@pytest.fixture(scope="module")
def files(g):
    """A target mesh and a scan of it (the evaluator's synthetic body) as input files."""
    from mannequin.registration.io import save_points_ply
    from mannequin.registration.synthetic import shoulder_like_mesh
    from mannequin.simulation.scanner import ScannerConfig, simulate_scan

    v, f, _ = shoulder_like_mesh(16)
    target = g.root / "inputs" / "target.ply"
    target.parent.mkdir()
    trimesh.Trimesh(v, f, process=False).export(target)
    scan = simulate_scan(v, f, ScannerConfig(spacing_m=0.004, seed=3), random_pose_on=False)
    return str(target), save_points_ply(g.root / "inputs" / "scan.ply", scan.points), scan.points


def _outside_untouched(g):
    assert sorted(p.name for p in g.outside.rglob("*")) == [], list(g.outside.rglob("*"))
    assert not list(g.root.glob("x.*")) and not list(g.root.parent.glob("x.*"))


def _bad_names(g, leaf: str, ext: str) -> list[tuple[str, str]]:
    """(request-named path, word the refusal names) for every path rule."""
    return [
        (f"../../x{ext}", "'..'"),
        (f"sub/../../x{ext}", "'..'"),
        (str(g.outside / f"x{ext}"), "absolute"),
        (f"~/x{ext}", "absolute"),
        (f"escape/x{ext}", "symlink"),
        (f"{leaf}_dir{ext}", "directory"),
        ("sub/", "directory"),
        ("x.exe", "extension"),
        ("noext", "extension"),
    ]


# ---------------------------------------------------------------------------- output paths
def test_capture_save_path_outside_the_results_dir_is_refused(g):
    from mannequin_interfaces.srv import CaptureScan

    root = g.results / "scanner"
    root.mkdir(parents=True, exist_ok=True)
    (root / "escape").symlink_to(g.outside, target_is_directory=True)
    (root / "scan_dir.ply").mkdir()
    for name, word in _bad_names(g, "scan", ".ply"):
        r = g.call("/scanner/capture", CaptureScan, spacing_m=0.004, save_path=name)
        assert not r.success and "save_path" in r.message and word in r.message, (name, r.message)
        assert r.path == "" and r.cloud.width == 0
    _outside_untouched(g)
    r = g.call("/scanner/capture", CaptureScan, spacing_m=0.004, save_path="trial_1/scan.ply")
    assert r.success, r.message
    assert r.path == str((root / "trial_1" / "scan.ply").resolve()) and os.path.getsize(r.path) > 1000
    assert r.cloud.width > 100


def test_evaluate_heatmap_path_outside_the_results_dir_is_refused(g, files):
    from mannequin_interfaces.srv import EvaluateScan

    target, scan, _ = files
    root = g.results / "evaluator"
    root.mkdir(parents=True, exist_ok=True)
    (root / "escape").symlink_to(g.outside, target_is_directory=True)
    (root / "heat_dir.png").mkdir()
    for name, word in _bad_names(g, "heat", ".png"):
        t0 = time.monotonic()
        r = g.call("/scan/evaluate", EvaluateScan, scan_path=scan, target_path=target, heatmap_path=name)
        assert not r.success and "heatmap_path" in r.message and word in r.message, (name, r.message)
        assert time.monotonic() - t0 < 5.0  # refused before the registration runs
    _outside_untouched(g)
    r = g.call("/scan/evaluate", EvaluateScan, scan_path=scan, target_path=target, heatmap_path="t1/heat.png")
    assert r.success, r.message
    assert r.heatmap_path == str((root / "t1" / "heat.png").resolve()) and os.path.getsize(r.heatmap_path) > 1000


# ---------------------------------------------------------------------------- bad inputs
def test_predict_bad_requests_then_a_good_one(g):
    from mannequin_interfaces.srv import PredictDeformation as P

    for fields, word in [
        ({"bar_names": ["bar_1", "bar_1"], "bar_pressure_pa": [-40000.0, -80000.0]}, "more than once"),
        ({"tolerance_m": 1e-12}, "min_tolerance_m"),
        ({"tolerance_m": float("nan")}, "tolerance_m"),
        ({"joint_names": ["patch_01"], "joint_positions": [float("nan")]}, "finite"),
        ({"joint_names": ["patch_01"], "joint_positions": [0.5]}, "patch_01"),
        ({"joint_names": ["patch_01", "patch_01"], "joint_positions": [0.0, 0.0]}, "more than once"),
        ({"fidelity": "exact"}, "unknown fidelity"),
        ({"bar_pressure_pa": [1e9]}, "bar"),
    ]:
        t0 = time.monotonic()
        r = g.call("/deformation/predict", P, **{**PRED, **fields})
        assert not r.success and word in r.message, (fields, r.message)
        assert time.monotonic() - t0 < 10.0
    r = g.call("/deformation/predict", P, fidelity="laplacian", **PRED)
    assert r.success, r.message
    assert len(r.skin.vertices) > 0 and r.max_displacement_m > 1e-3


def test_capture_bad_requests_then_a_good_one(g):
    from mannequin_interfaces.srv import CaptureScan

    for fields, word in [
        ({"noise_m": 1000.0}, "noise_m"),
        ({"spacing_m": 10.0}, "spacing_m"),
        ({"spacing_m": 1e-9}, "spacing_m"),
        ({"spacing_m": float("inf")}, "spacing_m"),
        ({"noise_m": float("nan")}, "noise_m"),
    ]:
        r = g.call("/scanner/capture", CaptureScan, **fields)
        assert not r.success and word in r.message and r.cloud.width == 0, (fields, r.message)
    r = g.call("/scanner/capture", CaptureScan, spacing_m=0.004, noise_m=0.0002)
    assert r.success and r.cloud.width > 100, r.message


def test_evaluate_bad_requests_then_a_good_one(g, files):
    from mannequin.registration.io import pointcloud2_from_points
    from mannequin_interfaces.srv import EvaluateScan

    target, scan, points = files
    for fields, word in [
        ({"target_path": target}, "empty"),  # 0-point scan
        ({"scan": pointcloud2_from_points(points[:1]), "target_path": target}, "point"),
        ({"scan": pointcloud2_from_points(points * 1000.0), "target_path": target}, "millimetres"),
        ({"scan_path": str(g.root / "missing.ply"), "target_path": target}, "no such file"),
        ({"scan_path": scan, "target_path": str(g.root / "missing.ply")}, "no such file"),
        ({"scan_path": scan, "target_path": scan + ".txt"}, "no such file"),
    ]:
        r = g.call("/scan/evaluate", EvaluateScan, **fields)
        assert not r.success and word in r.message, (fields, r.message)
    r = g.call("/scan/evaluate", EvaluateScan, scan_path=scan, target_path=target)
    assert r.success and r.p95_m < 1e-3, r.message


def test_jamming_bad_requests_then_a_good_one(g):
    from mannequin_interfaces.srv import SetJamming

    g.procs.wait_until(
        lambda: g.call("/jamming/set", SetJamming, pressure_pa=[0.0]).success, 30.0, "jamming_controller active"
    )
    from mannequin.hardware.config import load_config

    names = load_config(g.hw)["boards"]["pneumatics"]["bars"][:2]
    for fields, word in [
        ({"bar_names": [names[0], names[0]], "pressure_pa": [-80000.0]}, "more than once"),
        ({"bar_names": names, "pressure_pa": [-80000.0], "wait": True, "timeout_s": 1e9}, "timeout_s"),
        ({"bar_names": names, "pressure_pa": [-80000.0], "wait": True, "timeout_s": float("nan")}, "timeout_s"),
        ({"bar_names": ["no_such_bar"], "pressure_pa": [-80000.0]}, "unknown"),
        ({"bar_names": names, "pressure_pa": [-1e7]}, "outside"),
        ({"bar_names": names, "pressure_pa": [float("nan")]}, "non-finite"),
    ]:
        r = g.call("/jamming/set", SetJamming, **fields)
        assert not r.success and word in r.message, (fields, r.message)
    r = g.call("/jamming/set", SetJamming, bar_names=names, pressure_pa=[-40000.0], wait=True, timeout_s=5.0)
    assert r.success and all(0 <= t < 5 for t in r.settle_time_s), r.message
    assert g.call("/jamming/set", SetJamming, pressure_pa=[0.0], wait=True, timeout_s=5.0).success


def _move(g, positions, names=(), timeout_s=5.0, tolerance_m=0.0):
    from mannequin_interfaces.action import MoveActuators

    goal = MoveActuators.Goal(
        joint_names=list(names), positions=[float(v) for v in positions], tolerance_m=tolerance_m, timeout_s=timeout_s
    )
    return g.action("/actuators/move", MoveActuators, goal, timeout_s + 30.0)


def _wait_active(g):
    from mannequin_interfaces.action import MoveActuators

    def active():
        ok, r = _move(g, [0.0] * 27)
        return ok and r.outcome != MoveActuators.Result.REJECTED

    g.procs.wait_until(active, 40.0, "actuator_driver active")


def test_move_bad_goals_then_a_good_one(g):
    from mannequin_interfaces.action import MoveActuators as M

    _wait_active(g)
    for goal, word in [
        (([float("nan")] * 27,), "non-finite"),
        (([0.5] * 27,), "outside"),
        (([0.01, 0.01], ["patch_01", "patch_01"]), "duplicate"),
        (([0.01], ["patch_99"]), "unknown"),
        (([0.01] * 3,), "positions"),
    ]:
        ok, r = _move(g, *goal)
        assert ok and not r.success and r.outcome == M.Result.REJECTED and word in r.message, (goal, r.message)
    ok, r = _move(g, [0.01] * 27, timeout_s=5.0, tolerance_m=float("inf"))
    assert ok and not r.success and r.outcome == M.Result.REJECTED and "tolerance_m" in r.message
    ok, r = _move(g, np.linspace(0.002, 0.012, 27))
    assert ok and r.success and r.outcome == M.Result.REACHED and r.max_error_m <= 3e-4, r.message


def test_recorder_bad_requests_then_good_ones(g):
    from std_srvs.srv import Trigger

    r = g.call("/recorder/stop", Trigger)
    assert not r.success and "not recording" in r.message
    r = g.call("/recorder/start", Trigger)
    assert r.success and r.message.startswith(str(g.root / "bags")), r.message
    again = g.call("/recorder/start", Trigger)
    assert not again.success and "already recording" in again.message
    stop = g.call("/recorder/stop", Trigger)
    assert stop.success and stop.message == r.message and os.path.isdir(r.message)


def test_plan_and_imitate_bad_requests_then_a_good_plan(g):
    from mannequin_interfaces.action import ImitateBody
    from mannequin_interfaces.srv import PlanImitation

    for fields, word in [
        (
            {"measurement_names": ["shoulder_width", "shoulder_width"], "measurement_values": [0.35, 0.40]},
            "more than once",
        ),
        ({"measurement_names": ["shoulder_width"] * 1000, "measurement_values": [0.35] * 1000}, "more than once"),
        ({"measurement_names": ["shoulder_width"], "measurement_values": [0.35, 0.4]}, "values"),
        ({"target_path": str(g.root / "missing.ply")}, "missing.ply"),
        ({}, "no target"),
    ]:
        t0 = time.monotonic()
        r = g.call("/plan", PlanImitation, wait_s=180.0, **fields)
        assert not r.success and word in r.message, (fields, r.message)
        assert time.monotonic() - t0 < 60.0
    for goal, word in [
        (
            ImitateBody.Goal(
                measurement_names=["shoulder_width"], measurement_values=[0.35], tolerance_m=1e-12, skip_scan=True
            ),
            "tolerance_m",
        ),
        (
            ImitateBody.Goal(
                measurement_names=["neck_circumference"] * 2, measurement_values=[0.33, 0.34], skip_scan=True
            ),
            "more than once",
        ),
    ]:
        ok, r = g.action("/imitate", ImitateBody, goal, 180.0)
        assert ok and not r.success and r.failed_stage == "plan" and word in r.message, r.message
        assert "nothing moved" in r.message
    from mannequin.planning import robot_model

    model = robot_model({"scene": "square", "resolution_m": 0.01}, fidelity="laplacian")  # the commander's
    target = g.root / "inputs" / "square_target.ply"
    trimesh.Trimesh(
        model.predict(np.array([0.012, 0.0, 0.0]), np.zeros(len(model.bar_names))), model.faces, process=False
    ).export(target)
    # per_patch: the lsq method's bounds are empty for the square's fixed platforms (it refuses)
    r = g.call("/plan", PlanImitation, wait_s=240.0, target_path=str(target), method="per_patch")
    assert r.success and r.joint_names[0] == "patch_01", r.message
    assert 0.002 < r.joint_positions[0] <= 0.020, list(r.joint_positions)  # the patch pushed out


# ---------------------------------------------------------------------------- concurrency
def test_concurrent_predictions_and_evaluations_are_all_answered(g, files):
    """40 predictions and 15 evaluations at once: each gets a result or an immediate busy."""
    from mannequin_interfaces.srv import EvaluateScan, PredictDeformation

    target, scan, _ = files
    pred = g.srv("/deformation/predict", PredictDeformation)
    ev = g.srv("/scan/evaluate", EvaluateScan)
    t0 = time.monotonic()
    futures = [("predict", pred.call_async(PredictDeformation.Request(fidelity="fem_pass", **PRED))) for _ in range(40)]
    futures += [
        ("evaluate", ev.call_async(EvaluateScan.Request(scan_path=scan, target_path=target))) for _ in range(15)
    ]
    answered_at = {}
    deadline = t0 + 120.0
    while len(answered_at) < len(futures) and time.monotonic() < deadline:
        for k, (_, f) in enumerate(futures):
            if k not in answered_at and f.done():
                answered_at[k] = time.monotonic() - t0
        time.sleep(0.01)
    missing = [k for k in range(len(futures)) if k not in answered_at]
    assert not missing, f"{len(missing)} requests never answered"
    counts = {}
    for k, (kind, f) in enumerate(futures):
        r = f.result()
        outcome = "ok" if r.success else ("busy" if r.message.startswith("busy") else r.message)
        counts[(kind, outcome)] = counts.get((kind, outcome), 0) + 1
        if outcome == "busy":
            assert answered_at[k] < 5.0, (kind, answered_at[k])  # refused at once, not after the queue
    assert set(o for _, o in counts) <= {"ok", "busy"}, counts
    # one runs and the queue's depth waits: at least that many results, the rest busy
    assert counts.get(("predict", "ok"), 0) >= 1 + PREDICT_QUEUE, counts
    assert counts.get(("evaluate", "ok"), 0) >= 1 + EVALUATE_QUEUE, counts
    assert counts.get(("predict", "busy"), 0) >= 1 and counts.get(("evaluate", "busy"), 0) >= 1, counts
    print(f"\n55 concurrent requests answered in {max(answered_at.values()):.2f} s: {counts}")
    # and the services serve normally afterwards
    assert g.call("/deformation/predict", PredictDeformation, fidelity="laplacian", **PRED).success


# ---------------------------------------------------------------------------- reply loss
def test_reply_loss_every_goal_ends_truthfully_and_motion_stops(g):
    from sensor_msgs.msg import JointState

    from mannequin_interfaces.action import MoveActuators as M

    _wait_active(g)
    states = []
    g.node.create_subscription(JointState, "/actuators/joint_states", states.append, 10)
    rng = np.random.default_rng(5)
    outcomes = {}
    g.set_param("mock_hardware", "actuators_a.drop_prob", 0.5)
    g.set_param("mock_hardware", "actuators_b.drop_prob", 0.5)
    try:
        t_end = time.monotonic() + STRESS_S
        last = None
        while time.monotonic() < t_end:
            target = rng.uniform(0.0, 0.02, 27)
            ok, r = _move(g, target, timeout_s=1.5)
            assert ok
            name = {
                M.Result.REACHED: "reached",
                M.Result.TIMEOUT: "timeout",
                M.Result.FAULT: "fault",
                M.Result.REJECTED: "rejected",
                M.Result.CANCELED: "canceled",
            }[r.outcome]
            outcomes[name] = outcomes.get(name, 0) + 1
            assert r.success == (r.outcome == M.Result.REACHED), r
            assert r.message, r  # never the empty result of a crashed goal
            assert r.outcome != M.Result.REACHED or r.max_error_m <= 3e-4, r
            if r.outcome == M.Result.REJECTED:  # the driver refused while the board was away
                assert "rejected" in r.message
            last = (r, target)
    finally:
        g.set_param("mock_hardware", "actuators_a.drop_prob", 0.0)
        g.set_param("mock_hardware", "actuators_b.drop_prob", 0.0)
    print(f"\nreply loss 0.5 for {STRESS_S:g} s: {outcomes}")
    assert sum(outcomes.values()) >= 3
    # the rods are at rest once the last goal ended: no motion continues after a failure
    time.sleep(1.0)
    n = len(states)
    time.sleep(0.6)
    a, b = np.array(states[n - 1].position), np.array(states[-1].position)
    assert np.max(np.abs(b - a)) < 1e-4, np.max(np.abs(b - a))
    r, _ = last
    assert r.success or r.message.startswith(("fault", "timeout", "rejected")), r.message
    log = g.drivers[0].log()
    assert "Traceback" not in log and "deque mutated" not in log, log[-3000:]
    ok, r = _move(g, np.full(27, 0.005))  # and moves again on a new command
    assert ok and r.success, r.message
