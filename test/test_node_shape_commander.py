"""shape_commander in-process against fake drivers (a test double that records every call):
/plan numbers, refusals before motion, stage order and feedback, cancel -> stop calls, /estop."""

import re
import time

import numpy as np
import pytest
import trimesh
from action_msgs.msg import GoalStatus
from conftest import wait_for_service
from rclpy.action import ActionServer, CancelResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from mannequin.nodes.action_client import ActionClient
from mannequin.nodes.shape_commander import ShapeCommander
from mannequin.trial import STAGES
from mannequin_interfaces.action import ImitateBody, MoveActuators, PlanBody
from mannequin_interfaces.srv import PlanImitation, SetJamming


class FakeDrivers(Node):
    """/actuators/move, /platforms/move (take ``move_s`` seconds, cancelable), the drivers'
    stop services and /jamming/set; records what the commander asked for."""

    def __init__(self, context, move_s=0.2):
        super().__init__("fake_drivers", context=context)
        self.move_s = move_s
        self.calls = []
        self.positions = {}
        cb = ReentrantCallbackGroup()
        for prefix in ("/actuators", "/platforms"):
            ActionServer(
                self,
                MoveActuators,
                f"{prefix}/move",
                execute_callback=self._mover(prefix),
                cancel_callback=lambda _: CancelResponse.ACCEPT,
                callback_group=cb,
            )
            self.create_service(Trigger, f"{prefix}/stop", self._stopper(prefix), callback_group=cb)
        self.create_service(Trigger, "/jamming/stop", self._stopper("/jamming"), callback_group=cb)
        self.create_service(SetJamming, "/jamming/set", self._jam, callback_group=cb)

    def _mover(self, prefix):
        def execute(goal_handle):
            g = goal_handle.request
            self.calls.append((f"{prefix}/move", list(g.joint_names), list(g.positions)))
            t_end = time.monotonic() + self.move_s
            res = MoveActuators.Result(joint_names=list(g.joint_names))
            while time.monotonic() < t_end:
                if goal_handle.is_cancel_requested:
                    self.calls.append((f"{prefix}/move canceled",))
                    goal_handle.canceled()
                    res.outcome, res.message = MoveActuators.Result.CANCELED, "canceled"
                    return res
                time.sleep(0.01)
            self.positions.update(zip(g.joint_names, g.positions))
            goal_handle.succeed()
            res.success, res.outcome, res.message = True, MoveActuators.Result.REACHED, "reached"
            res.final_positions = list(g.positions)
            return res

        return execute

    def _stopper(self, prefix):
        def stop(request, response):
            self.calls.append((f"{prefix}/stop",))
            response.success, response.message = True, "stopped"
            return response

        return stop

    def _jam(self, request, response):
        self.calls.append(("/jamming/set", list(request.bar_names), list(request.pressure_pa)))
        response.success, response.message = True, "set"
        response.bar_names = list(request.bar_names)
        response.settle_time_s = [0.0] * len(request.bar_names)
        return response

    def names(self):
        return [c[0] for c in self.calls]


@pytest.fixture()
def commander(graph, tmp_path):
    node = ShapeCommander(
        context=graph.context,
        parameter_overrides=[
            Parameter("model.resolution_m", value=0.02),
            Parameter("planner.bar_candidates", value=["vented"]),
            Parameter("planner.shell_steps", value=0),
            Parameter("server_wait_s", value=1.0),
            Parameter("settle_s", value=0.1),
            Parameter("trial_root", value=str(tmp_path / "trials")),
        ],
    )
    graph.add(node)
    node.model(timeout_s=60)
    return node


def _target_file(node, tmp_path, q):
    m = node.model()
    x = m.predict(q, np.zeros(len(m.bar_names)))
    path = tmp_path / "target.ply"
    trimesh.Trimesh(x, m.faces, process=False).export(path)
    return path


Q = np.r_[np.linspace(0.003, 0.017, 27), 0.02, 0.04]


def test_plan_service_recovers_a_reachable_target(graph, commander, tmp_path):
    path = _target_file(commander, tmp_path, Q)
    client = wait_for_service(graph.node("plan_client"), PlanImitation, "/plan")
    r = graph.wait_for(client.call_async(PlanImitation.Request(target_path=str(path))), 60)
    assert r.success, r.message
    assert list(r.joint_names) == [f"patch_{i:02d}" for i in range(1, 28)] + ["platform_left", "platform_right"]
    assert np.max(np.abs(np.array(r.joint_positions) - Q)) < 3e-4
    assert r.predicted_p95_m < 2e-4 and r.predicted_regions[0].region == "all"  # ~0: 0.1 mm from the free pose
    assert r.predicted_regions[0].point_count == commander.model().n_vertices
    paper = graph.wait_for(client.call_async(PlanImitation.Request(target_path=str(path), method="per_patch")), 60)
    assert paper.success and paper.predicted_p95_m > r.predicted_p95_m


@pytest.mark.parametrize(
    "kind,match", [("mm", "millimetres"), ("measure", "outside the imitable range"), ("none", "no target")]
)
def test_plan_refuses_bad_targets(graph, commander, tmp_path, kind, match):
    req = PlanImitation.Request()
    if kind == "mm":
        path = _target_file(commander, tmp_path, Q)
        m = trimesh.load(path)
        m.apply_scale(1000.0)
        m.export(path)
        req.target_path = str(path)
    elif kind == "measure":
        req.measurement_names, req.measurement_values = ["shoulder_width"], [0.6]
    client = wait_for_service(graph.node("plan_client"), PlanImitation, "/plan")
    r = graph.wait_for(client.call_async(req), 30)
    assert not r.success and match in r.message


def _imitate(graph, goal, feedback=None):
    from rclpy.action import get_action_server_names_and_types_by_node

    # One CI run did not see /imitate in 90 s although the server was up in this very
    # process (same context, so no network discovery involved). A second client, new DDS
    # endpoints, tells a missed local match (it then succeeds, and the log says so) from a
    # missing server (it fails too); both print what the graph holds.
    for attempt, wait_s in enumerate((30, 60)):
        node = graph.node(f"imitate_client_{attempt}")
        client = ActionClient(node, ImitateBody, "/imitate")
        if client.wait_for_server(timeout_sec=wait_s):
            break
        seen = {
            n: get_action_server_names_and_types_by_node(node, n, ns) for n, ns in node.get_node_names_and_namespaces()
        }
        print(f"/imitate not ready for client {attempt} after {wait_s} s; action servers by node: {seen}")
    else:
        pytest.fail("/imitate not discovered by two clients in 90 s (see the output above)")
    gh = graph.wait_for(client.send_goal_async(goal, feedback_callback=feedback), 10)
    assert gh.accepted
    return gh


def test_imitate_runs_the_stages_in_order_and_moves_to_the_plan(graph, commander, tmp_path):
    drivers = graph.add(FakeDrivers(graph.context))
    path = _target_file(commander, tmp_path, Q)
    fb = []
    gh = _imitate(graph, ImitateBody.Goal(target_path=str(path), skip_scan=True), lambda m: fb.append(m.feedback))
    res = graph.wait_for(gh.get_result_async(), 60).result
    assert res.success, res.message
    expected = [s for s in STAGES if s not in ("scan", "evaluate")]
    assert list(res.stage_names) == expected and len(res.stage_times_s) == len(expected)
    assert [f.stage for f in fb if f.progress == int(f.progress) or True][0] == "plan"
    assert sorted({f.stage for f in fb}, key=expected.index) == expected
    assert all(f.stage_count == len(expected) for f in fb)
    # platforms before actuators before jamming, with the planned values
    order = [n for n in drivers.names() if n in ("/platforms/move", "/actuators/move", "/jamming/set")]
    assert order == ["/platforms/move", "/actuators/move", "/jamming/set"]
    moved = np.array([drivers.positions[n] for n in res.joint_names])
    np.testing.assert_allclose(moved, res.joint_positions)
    assert np.max(np.abs(moved - Q)) < 3e-4
    assert res.planned_p95_m < 2e-4 and "/actuators/stop" not in drivers.names()


def test_bad_target_fails_in_plan_and_nothing_moves(graph, commander, tmp_path):
    drivers = graph.add(FakeDrivers(graph.context))
    gh = _imitate(graph, ImitateBody.Goal(measurement_names=["neck_circumference"], measurement_values=[0.5]))
    res = graph.wait_for(gh.get_result_async(), 30).result
    assert not res.success and res.failed_stage == "plan"
    assert "outside the imitable range" in res.message and "nothing moved" in res.message
    assert drivers.calls == []


def test_cancel_during_motion_stops_the_drivers(graph, commander, tmp_path):
    drivers = graph.add(FakeDrivers(graph.context, move_s=5.0))
    path = _target_file(commander, tmp_path, Q)
    gh = _imitate(graph, ImitateBody.Goal(target_path=str(path), skip_scan=True))
    deadline = time.monotonic() + 120  # plan + predict first (slower on a loaded machine)
    while "/platforms/move" not in drivers.names():
        assert time.monotonic() < deadline
        time.sleep(0.02)
    graph.wait_for(gh.cancel_goal_async(), 10)
    wrapped = graph.wait_for(gh.get_result_async(), 30)
    from action_msgs.msg import GoalStatus

    assert wrapped.status == GoalStatus.STATUS_CANCELED
    res = wrapped.result
    assert res.failed_stage == "platforms" and "canceled" in res.message
    names = drivers.names()
    assert "/actuators/stop" in names and "/platforms/stop" in names
    assert "/platforms/move canceled" in names and "/actuators/move" not in names


def _plan_body(graph, path, feedback):
    client = ActionClient(graph.node("plan_body_client"), PlanBody, "/plan_body")
    assert client.wait_for_server(timeout_sec=30)
    gh = graph.wait_for(
        client.send_goal_async(
            PlanBody.Goal(target_path=str(path)), feedback_callback=lambda m: feedback.append(m.feedback)
        ),
        30,
    )
    assert gh.accepted
    return gh


def test_plan_action_reports_its_predictions_and_returns_the_plan(graph, commander, tmp_path):
    path = _target_file(commander, tmp_path, Q)
    feedback = []
    wrapped = graph.wait_for(_plan_body(graph, path, feedback).get_result_async(), 120)
    assert wrapped.status == GoalStatus.STATUS_SUCCEEDED
    r = wrapped.result
    assert r.success and np.max(np.abs(np.array(r.joint_positions) - Q)) < 3e-4, r.message
    counts = [f.predictions for f in feedback]
    assert counts and counts[0] >= 1 and counts == sorted(counts)
    assert all(f.elapsed_s <= r.planning_time_s for f in feedback)


def test_plan_action_aborts_a_bad_target_with_the_reason_and_serves_on(graph, commander, tmp_path):
    feedback = []
    bad = graph.wait_for(_plan_body(graph, tmp_path / "missing.ply", feedback).get_result_async(), 60)
    assert bad.status == GoalStatus.STATUS_ABORTED and not bad.result.success
    assert bad.result.message.startswith("refused:") and "missing.ply" in bad.result.message
    assert feedback == []  # refused before any prediction
    good = graph.wait_for(_plan_body(graph, _target_file(commander, tmp_path, Q), []).get_result_async(), 120)
    assert good.status == GoalStatus.STATUS_SUCCEEDED and good.result.success, good.result.message


def test_plan_action_cancelled_mid_plan_ends_at_once_and_nothing_moves(graph, commander, tmp_path):
    drivers = graph.add(FakeDrivers(graph.context))
    path = _target_file(commander, tmp_path, Q)
    feedback = []
    gh = _plan_body(graph, path, feedback)
    wrapped, took_s = graph.cancel_when(gh, lambda: feedback)  # the plan is among its skin predictions
    assert wrapped.status == GoalStatus.STATUS_CANCELED
    assert took_s < 1.0, took_s  # taken between two predictions (ms each at the Laplacian level)
    assert not wrapped.result.success and "cancelled after" in wrapped.result.message
    assert "nothing moved" in wrapped.result.message and drivers.calls == []
    # the commander serves the next plan
    r = graph.wait_for(_plan_body(graph, path, []).get_result_async(), 120).result
    assert r.success, r.message


def test_imitate_cancelled_while_planning_ends_in_the_plan_stage(graph, commander, tmp_path):
    drivers = graph.add(FakeDrivers(graph.context))
    path = _target_file(commander, tmp_path, Q)
    stages = []
    gh = _imitate(graph, ImitateBody.Goal(target_path=str(path), skip_scan=True), lambda m: stages.append(m.feedback))
    wrapped, _ = graph.cancel_when(gh, lambda: any(f.stage == "plan" for f in stages))
    assert wrapped.status == GoalStatus.STATUS_CANCELED
    assert wrapped.result.failed_stage == "plan" and not any(c[0].endswith("/move") for c in drivers.calls)


def test_missing_driver_fails_that_stage_clearly(graph, commander, tmp_path):
    path = _target_file(commander, tmp_path, Q)
    gh = _imitate(graph, ImitateBody.Goal(target_path=str(path), skip_scan=True))
    res = graph.wait_for(gh.get_result_async(), 60).result
    assert not res.success and res.failed_stage == "platforms"
    # absent, or (a stale discovery entry of an earlier test's fake) not answering
    assert re.search(r"/platforms/move (is not available|did not answer)", res.message), res.message


def test_a_driver_the_launcher_reported_down_fails_its_stage_without_waiting(graph, commander, tmp_path):
    """The launcher's /diagnostics says stepper_driver exited (as test_dead_node kills it) while
    the ROS graph still lists its /platforms/move (a killed process's entries outlive it for the
    DDS lease): the platforms stage names it at once instead of waiting ``server_wait_s``."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    from mannequin.launching import PROCESS_STATUS_PREFIX

    stale = graph.add(Node("stepper_driver", context=graph.context))  # the dead process's graph entries
    ActionServer(stale, MoveActuators, "/platforms/move", execute_callback=lambda gh: time.sleep(600))
    commander.set_parameters([Parameter("server_wait_s", value=120.0)])
    report = graph.node("launcher_report").create_publisher(DiagnosticArray, "/diagnostics", 10)
    status = DiagnosticStatus(
        level=DiagnosticStatus.ERROR,
        name=PROCESS_STATUS_PREFIX + "stepper_driver",
        hardware_id="stepper_driver",
        message="exited with code -9 (respawn off); not running",
    )
    deadline = time.monotonic() + 10.0
    while "stepper_driver" not in commander._down_nodes and time.monotonic() < deadline:
        report.publish(DiagnosticArray(status=[status]))
        time.sleep(0.1)
    path = _target_file(commander, tmp_path, Q)
    seen = []
    gh = _imitate(
        graph,
        ImitateBody.Goal(target_path=str(path), skip_scan=True),
        lambda m: seen.append((time.monotonic(), m.feedback.stage)),
    )
    res = graph.wait_for(gh.get_result_async(), 100).result
    started = min(t for t, stage in seen if stage == "platforms")
    assert time.monotonic() - started < 5.0  # not server_wait_s
    assert not res.success and res.failed_stage == "platforms"
    assert "/platforms/move has no server: stepper_driver exited with code -9" in res.message, res.message


def test_estop_calls_every_driver_stop(graph, commander):
    drivers = graph.add(FakeDrivers(graph.context))
    client = wait_for_service(graph.node("estop_client"), Trigger, "/estop")
    r = graph.wait_for(client.call_async(Trigger.Request()), 20)
    assert r.success, r.message
    assert {"/actuators/stop", "/platforms/stop", "/jamming/stop"} <= set(drivers.names())


def test_a_body_outside_the_imitable_ranges_is_planned_with_a_warning(graph, commander, tmp_path):
    # a fitted body (body-model topology, mannequin_base) with arms far bigger than this
    # robot's range: planned all the same, and the answer names the measurement, by how much,
    # against the ranges the checks use (this robot's derived ones), and which model
    # predicted the error
    from mannequin.geometry.body import BodyModel
    from mannequin.planning.targets import Target, imitable_ranges, measure_target

    body = BodyModel().body({"upperarm_circ": 1.0, "deltoid": 1.0, "muscle": 0.9})
    path = tmp_path / "big_arms.ply"
    body.export(path)
    t = Target(np.asarray(body.vertices), np.asarray(body.faces), str(path))
    expected = measure_target(t, imitable_ranges())
    assert any(w.startswith("arm_circumference") and "above the imitable range" in w for w in expected), expected
    client = wait_for_service(graph.node("plan_client"), PlanImitation, "/plan")
    r = graph.wait_for(client.call_async(PlanImitation.Request(target_path=str(path))), 120)
    assert r.success, r.message
    assert "WARNING: outside this robot's imitable ranges" in r.message and all(w in r.message for w in expected)
    assert f"error predicted by the planner's {commander.model().fidelity} model" in r.message


def test_parameters_set_at_run_time_take_effect_and_bad_ones_are_refused(graph, commander, tmp_path):
    # as `ros2 param set` does: the node's own SetParameters service
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(graph.node("param_client"), "shape_commander")
    assert client.wait_for_services(timeout_sec=20)

    def set_(name, value):
        return graph.wait_for(client.set_parameters([Parameter(name, value=value)]), 20).results[0]

    path = _target_file(commander, tmp_path, Q)
    plan = wait_for_service(graph.node("plan_client_2"), PlanImitation, "/plan")
    lsq = graph.wait_for(plan.call_async(PlanImitation.Request(target_path=str(path))), 60)
    r = set_("planner.method", "per_patch")
    assert r.successful and commander.p["planner.method"] == "per_patch"
    paper = graph.wait_for(plan.call_async(PlanImitation.Request(target_path=str(path))), 60)
    assert paper.success and paper.predicted_p95_m > lsq.predicted_p95_m  # the paper's plan, as asked
    refused = {
        "planner.method": "newton",
        "planner.bar_search": "exhaustive",
        "loop.gain": 2.0,
        "actuators_timeout_s": -1.0,
        "settle_s": -0.1,  # below its descriptor range [0, 3600]
        "server_wait_s": 0.0,  # in its range, but not > 0
        "planner.huber_m": 0.0,
    }
    for name, value in refused.items():
        r = set_(name, value)
        assert not r.successful and name.split(".")[-1] in r.reason, (name, r.reason)
    # the waits and lengths carry their range (ros2 param describe)
    (rng,) = commander.describe_parameter("actuators_timeout_s").floating_point_range
    assert (rng.from_value, rng.to_value) == (0.0, 3600.0)
    r = set_("model.resolution_m", 0.01)  # the model is built once, at start-up
    assert not r.successful and "read-only" in r.reason
    assert commander.p["planner.method"] == "per_patch" and commander.p["loop.gain"] != 2.0
    assert commander.p["model.resolution_m"] == 0.02
    r = set_("settle_s", 0.3)
    assert r.successful and commander.p["settle_s"] == 0.3
