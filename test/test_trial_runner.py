"""The ROS-free trial runner against a port in plain Python: the order of the stages, the
rounds of the closed loop and the best round kept, which failures stop motion, cancel, the
recorder, and the result's JSON. The same runner under ROS: test_node_shape_commander and
test_node_closed_loop."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from mannequin.planning.closed_loop import Proposal
from mannequin.planning.model import PlanCancelled
from mannequin.planning.planner import PredictedError
from mannequin.registration.metrics import ErrorStats
from mannequin.trial import (
    LOOP_STAGE,
    STAGES,
    Canceled,
    Evaluation,
    Scan,
    StageFailed,
    TrialRequest,
    TrialRunner,
    TrialSettings,
)

JOINTS = ["platform_left", "platform_right", "patch_01", "patch_02", "patch_03"]
BARS = ["patch_01_a", "patch_01_b"]


def _error(p95_m: float) -> PredictedError:
    d = np.full(20, p95_m)
    return PredictedError(stats=ErrorStats.of(d), regions={"chest": ErrorStats.of(d[:5])}, distance_m=d)


class _Plan:
    joint_names = JOINTS
    joint_positions_m = np.array([0.010, 0.011, 0.004, 0.005, 0.006])
    bar_names = BARS
    bar_pressure_pa = np.array([0.0, -80000.0])
    predicted = _error(0.009)
    fidelity = "laplacian"
    skin_vertices_m = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]], float)
    skin_faces = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])

    def to_dict(self):
        return {"joint_positions_m": self.joint_positions_m.tolist()}


class _Loop:
    """A closed loop that proposes ``steps`` (joint vectors; None = stop) in turn."""

    def __init__(self, steps, fail_in_observe=False):
        self.steps, self.fail = list(steps), fail_in_observe
        self.pressure = _Plan.bar_pressure_pa
        self.observed = []

    def observe(self, q, points, p95_m):
        if self.fail:
            raise np.linalg.LinAlgError("singular tangent")
        self.observed.append((q.copy(), points.copy(), p95_m))
        return SimpleNamespace(measured_fraction=0.8, predicted_p95_m=0.006)

    def propose(self):
        q = self.steps.pop(0)
        reason = "stop: no gain" if q is None else "corrected"
        return Proposal(None if q is None else np.asarray(q), self.pressure, 0.006, reason)


class Port:
    """A TrialPort in plain Python: records every call; ``p95_mm`` is the evaluation of each
    round in turn; ``fail`` maps a method name to the exception it raises."""

    def __init__(self, p95_mm=(10.0,), loop=None, fail=None, checked=None, cancel_after=None, estop_after=None):
        self.p95_mm, self.loop, self.fail, self.checked = list(p95_mm), loop, dict(fail or {}), checked
        self.cancel_after, self.estop_after = cancel_after, estop_after  # after this many moves
        self.calls, self.published, self.feedbacks, self.errors = [], [], [], []
        self.moves = []

    def _maybe_fail(self, name):
        if name in self.fail:
            raise self.fail[name]

    def cancel_requested(self):
        return self.cancel_after is not None and len(self.moves) >= self.cancel_after

    def estopped(self):
        return self.estop_after is not None and len(self.moves) >= self.estop_after

    def feedback(self, fb):
        self.feedbacks.append(fb)

    def start_recording(self):
        self.calls.append("start_recording")
        self._maybe_fail("start_recording")
        return "/bags/trial_1"

    def stop_recording(self):
        self.calls.append("stop_recording")
        self._maybe_fail("stop_recording")
        return "/bags/trial_1"

    def make_target(self, request):
        self.calls.append("make_target")
        self._maybe_fail("make_target")
        v = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]], float)
        f = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
        return SimpleNamespace(vertices=v, faces=f, source="measurements", measurements={}, body_params={}, warnings=[])

    def make_plan(self, target, should_stop):
        self.calls.append("make_plan")
        self._maybe_fail("make_plan")
        if should_stop():  # the planner asks before every skin prediction
            raise PlanCancelled("plan cancelled after 0 skin predictions")
        return _Plan()

    def check_plan(self, plan, target, tolerance_m):
        self.calls.append("check_plan")
        return "checked", self.checked

    def move(self, which, names, positions_m):
        self.calls.append(f"move_{which}")
        self._maybe_fail(f"move_{which}")
        self.moves.append((which, list(names), np.asarray(positions_m, float).copy()))

    def set_jamming(self, bar_names, pressure_pa):
        self.calls.append("set_jamming")
        self._maybe_fail("set_jamming")

    def capture_scan(self, save_name):
        self.calls.append("capture_scan")
        self._maybe_fail("capture_scan")
        return Scan(f"/scans/{save_name}", np.zeros((7, 3)))

    def evaluate(self, scan_path, target_path, heatmap_name, points_m=None):
        if points_m is not None:  # the planned skin as a scan
            self.calls.append("evaluate_planned")
            self._maybe_fail("evaluate_planned")
            self.planned_points = np.asarray(points_m)
            return Evaluation(0.004, 0.0095, 0.02, 0.025, np.eye(4), [{"region": "all", "p95_m": 0.0095}])
        self.calls.append("evaluate")
        self._maybe_fail("evaluate")
        p95 = self.p95_mm.pop(0) * 1e-3
        T = np.eye(4)
        T[:3, 3] = [0.001, 0.0, 0.0]
        return Evaluation(p95 / 2, p95, 2 * p95, 2.5 * p95, T, [{"region": "all", "p95_m": p95}])

    def stop_motion(self):
        self.calls.append("stop_motion")
        return "actuators stopped; platforms stopped"

    def closed_loop(self, plan, target, options):
        self.calls.append("closed_loop")
        self.options = options
        return self.loop

    def publish(self, topic, data):
        json.dumps(data)  # what the node publishes must be JSON
        self.published.append(topic)

    def log_error(self, text):
        self.errors.append(text)


def _run(port, tmp_path, settle_s=0.0, max_rounds=1, **request):
    settings = TrialSettings(trial_root=str(tmp_path), settle_s=settle_s, loop_params={"loop.max_rounds": max_rounds})
    return TrialRunner(port, settings).run(TrialRequest(**request))


def test_open_loop_runs_every_stage_in_order_platforms_before_actuators(tmp_path):
    port = Port(p95_mm=[10.0])
    res = _run(port, tmp_path)
    assert res.success and res.status == "succeed", res.message
    assert res.stage_names == list(STAGES) and len(res.stage_times_s) == len(STAGES)
    assert [m[0] for m in port.moves] == ["platforms", "actuators"]
    assert port.moves[0][1] == JOINTS[:2] and port.moves[1][1] == JOINTS[2:]
    np.testing.assert_array_equal(np.concatenate([m[2] for m in port.moves]), _Plan.joint_positions_m)
    assert res.best_round == 1 and len(res.rounds) == 1
    assert res.rounds[0].predicted_p95_m == pytest.approx(0.009)  # the planned row
    planned = "planned p95 9.00 mm (the planner's laplacian model; 9.50 mm as a scan)"
    assert f"{planned}, achieved p95 10.00 mm" in res.message
    assert port.published == ["metadata", "round", "result"]
    assert "stop_motion" not in port.calls
    d = res.to_dict()
    assert d["achieved_p95_m"] == pytest.approx(0.010) and d["planned_p95_m"] == pytest.approx(0.009)
    assert d["joint_names"] == JOINTS and d["status"] == "succeed"
    assert [r["region"] for r in d["planned_regions"]] == ["all", "chest"]
    assert (tmp_path / res.trial_dir.split("/")[-1] / "target.ply").is_file()
    progress = [fb.progress for fb in port.feedbacks]
    assert progress == sorted(progress) and 0.0 <= progress[0] and progress[-1] <= 1.0


def test_the_graph_check_of_the_plan_is_the_planned_error(tmp_path):
    skin = (_Plan.skin_vertices_m + 0.001, _Plan.skin_faces)
    port = Port(checked=(_error(0.012), "checked by the graph's predictor at fem_pass", skin))
    res = _run(port, tmp_path)
    assert res.rounds[0].predicted_p95_m == pytest.approx(0.012)
    assert res.to_dict()["planned_p95_m"] == pytest.approx(0.012)
    assert "planned p95 12.00 mm (checked by the graph's predictor at fem_pass; 9.50 mm as a scan)" in res.message


def test_the_planned_skin_is_evaluated_as_a_scan_before_anything_moves(tmp_path):
    """The checked skin, sampled every scan_spacing_m on its own triangles (the graph
    predictor's mesh need not be the planner's), goes to the evaluator before the first move;
    the result carries it beside the vertex figure. A trial that does not scan does not evaluate
    it; an evaluator that refuses it fails the predict stage, nothing moved."""
    # an octahedron 50 mm up: six vertices, eight faces, none of them the plan's tetrahedron's
    octa = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float) * 0.05
    octa += [0.0, 0.0, 0.05]
    faces = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    port = Port(checked=(_error(0.012), "checked", (octa, faces)))
    res = _run(port, tmp_path)
    assert res.success, res.message
    assert port.calls.index("evaluate_planned") < port.calls.index("move_platforms")
    pts = port.planned_points
    from mannequin.registration.metrics import TargetSurface

    assert len(pts) > 1000 and TargetSurface(octa, faces).closest(pts)["distance"].max() < 1e-7
    # about one point per spacing^2 of the surface's area (2 mm: the settings' default)
    area = 8 * np.sqrt(3) / 4 * (0.05 * np.sqrt(2)) ** 2
    assert abs(len(pts) - area / 0.002**2) <= 1
    d = res.to_dict()
    assert d["planned_scan_p95_m"] == pytest.approx(0.0095) and d["planned_p95_m"] == pytest.approx(0.012)
    assert "(checked; 9.50 mm as a scan)" in res.message
    skipped = Port()
    assert _run(skipped, tmp_path, skip_scan=True).planned_scan is None and "evaluate_planned" not in skipped.calls
    refused = Port(fail={"evaluate_planned": StageFailed("evaluate", "/scan/evaluate: busy")})
    res = _run(refused, tmp_path)
    assert not res.success and res.failed_stage == "predict" and "busy" in res.message
    assert refused.moves == [] and "stop_motion" not in refused.calls


def test_closed_loop_rounds_keep_the_best_and_move_back_to_it(tmp_path):
    q2 = _Plan.joint_positions_m + 0.001
    q3 = _Plan.joint_positions_m + 0.002
    loop = _Loop([q2, q3, None])
    port = Port(p95_mm=[10.0, 7.0, 8.0], loop=loop)
    res = _run(port, tmp_path, max_rounds=3)
    assert res.success, res.message
    assert [r.round for r in res.rounds] == [1, 2, 3] and res.best_round == 2
    np.testing.assert_allclose(res.rounds[1].joint_positions_m, q2)
    np.testing.assert_allclose(res.rounds[2].joint_positions_m, q3)
    np.testing.assert_allclose(res.joint_positions_m, q2)  # left at the best round
    # the last two moves are the move back to round 2's commands
    np.testing.assert_allclose(np.concatenate([m[2] for m in port.moves[-2:]]), q2)
    assert len(port.moves) == 2 * 4  # 3 rounds + the move back
    assert port.calls.count("set_jamming") == 1  # the pressures never changed
    assert res.stage_names.count(LOOP_STAGE) == 3
    assert "10.00 mm open loop -> 7.00 mm (round 2): stop: no gain" in res.message
    assert res.rounds[1].predicted_p95_m == pytest.approx(0.006)  # the loop's prediction
    assert res.rounds[0].measured_fraction == pytest.approx(0.8)
    # the scan reaches the loop in the target's frame (the evaluation's transform applied)
    np.testing.assert_allclose(loop.observed[0][1], np.tile([0.001, 0.0, 0.0], (7, 1)))
    assert port.options.max_rounds == 3
    assert [fb.round for fb in port.feedbacks if fb.stage == LOOP_STAGE][-1] == 3
    best = [fb.best_p95_m for fb in port.feedbacks if fb.stage == LOOP_STAGE]
    assert best[-1] == pytest.approx(0.007)
    progress = [fb.progress for fb in port.feedbacks]
    assert progress == sorted(progress) and progress[-1] <= 1.0
    assert port.published.count("round") == 3


def test_an_error_of_the_loop_ends_the_loop_not_the_trial(tmp_path):
    port = Port(p95_mm=[10.0], loop=_Loop([], fail_in_observe=True))
    res = _run(port, tmp_path, max_rounds=3)
    assert res.success and len(res.rounds) == 1 and res.best_round == 1
    assert res.loop_message.startswith("closed loop stopped in round 1: LinAlgError")
    assert port.errors and "singular tangent" in port.errors[0]


@pytest.mark.parametrize(
    "request_kw, fail, match",
    [
        ({"tolerance_m": 1e-12}, {}, "tolerance_m 1e-12 m refused"),
        ({"tolerance_m": float("nan")}, {}, "tolerance_m nan m refused"),
        ({"p95_tolerance_m": -1.0}, {}, "p95_tolerance_m -1 m refused"),
        ({}, {"make_target": ValueError("no target: give target_path")}, "target refused: no target"),
        ({}, {"make_plan": StageFailed("plan", "robot model not ready")}, "robot model not ready"),
    ],
)
def test_a_bad_request_fails_in_the_plan_stage_and_moves_nothing(tmp_path, request_kw, fail, match):
    port = Port(fail=fail)
    res = _run(port, tmp_path, **request_kw)
    assert not res.success and res.status == "abort" and res.failed_stage == "plan"
    assert match in res.message and res.message.endswith("nothing moved")
    assert port.moves == [] and "stop_motion" not in port.calls
    assert port.published[-1] == "result"


@pytest.mark.parametrize("failing", ["move_actuators", "set_jamming", "capture_scan", "evaluate"])
def test_a_stage_that_fails_after_motion_stops_motion(tmp_path, failing):
    stage = {"move_actuators": "actuators", "set_jamming": "jamming", "capture_scan": "scan"}.get(failing, failing)
    port = Port(fail={failing: StageFailed(stage, "no answer after 5.0 s")})
    res = _run(port, tmp_path)
    assert not res.success and res.failed_stage == stage and res.status == "abort"
    assert f"{stage} failed: no answer after 5.0 s; motion stopped (actuators stopped" in res.message
    assert port.calls[-1] == "stop_motion" and res.stage_names[-1] == stage


def test_cancel_during_settle_stops_motion_and_ends_canceled(tmp_path):
    port = Port(cancel_after=2)  # after the platforms and the actuators moved
    res = _run(port, tmp_path, settle_s=5.0)
    assert res.status == "canceled" and res.failed_stage == "settle"
    assert res.message.startswith("canceled during settle; motion stopped")
    assert "capture_scan" not in port.calls and port.calls[-1] == "stop_motion"
    assert res.stage_times_s[-1] < 1.0  # the settle wait ends at the cancel


def test_an_estop_fails_the_stage_it_interrupts(tmp_path):
    port = Port(estop_after=2)
    res = _run(port, tmp_path, settle_s=5.0)
    assert res.status == "abort" and res.failed_stage == "settle" and "emergency stop" in res.message
    assert port.calls[-1] == "stop_motion"


def test_cancel_raised_by_a_wait_of_the_port(tmp_path):
    port = Port(fail={"move_platforms": Canceled("platforms")})
    res = _run(port, tmp_path)
    assert res.status == "canceled" and res.failed_stage == "platforms" and port.calls[-1] == "stop_motion"


def test_a_bug_in_a_stage_still_stops_the_robot_and_answers(tmp_path):
    port = Port(fail={"set_jamming": ZeroDivisionError("bug")})
    res = _run(port, tmp_path)
    assert res.status == "abort" and res.failed_stage == "jamming"
    assert res.message.startswith("internal error in jamming: ZeroDivisionError: bug; motion stopped")
    assert port.errors and port.calls[-1] == "stop_motion"


def test_a_recorded_trial_is_wrapped_in_the_recording(tmp_path):
    port = Port()
    res = _run(port, tmp_path, record=True)
    assert res.success and res.bag_path == "/bags/trial_1"
    assert port.calls[0] == "start_recording" and port.calls[-1] == "stop_recording"
    assert port.published[-1] == "result"  # before the recorder stops

    port = Port(fail={"stop_recording": StageFailed("record", "not recording")})
    res = _run(port, tmp_path, record=True)
    assert res.success and res.message.endswith("; recorder stop failed: not recording")

    port = Port(fail={"start_recording": StageFailed("record", "/recorder/start: disk full")})
    res = _run(port, tmp_path, record=True)
    assert res.failed_stage == "record" and res.message.endswith("nothing moved")
    assert "make_target" not in port.calls and "stop_recording" not in port.calls


def test_skip_scan_stops_after_settle(tmp_path):
    port = Port()
    res = _run(port, tmp_path, skip_scan=True, max_rounds=3)
    assert res.success and res.rounds == [] and res.best_round == 0
    assert res.stage_names == [s for s in STAGES if s not in ("scan", "evaluate")]
    assert "achieved" not in res.message and res.loop_message == "open loop: no scan"
    np.testing.assert_array_equal(res.joint_positions_m, _Plan.joint_positions_m)
    assert "closed_loop" not in port.calls


@pytest.mark.parametrize("stop", ["cancel", "estop"])
def test_a_plan_stopped_while_planning_ends_in_the_plan_stage(tmp_path, stop):
    """The planner's should_stop is the goal's cancel or the e-stop: a cancel ends CANCELED, an
    e-stop fails the plan stage; nothing has moved either way."""
    port = Port(cancel_after=0) if stop == "cancel" else Port(estop_after=0)
    res = _run(port, tmp_path)
    assert res.failed_stage == "plan" and port.moves == [] and "check_plan" not in port.calls
    if stop == "cancel":
        assert res.status == "canceled" and res.message.startswith("canceled during plan")
    else:
        assert res.status == "abort" and "plan failed: emergency stop; nothing moved" in res.message
