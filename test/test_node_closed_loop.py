"""The closed loop in shape_commander, in-process: fake drivers (they record every call), a
scanner node that scans a deliberately mis-modelled simulated robot at the drivers' positions
(every actuator mount 2 mm off along its push direction and tilted by 2 degrees, Laplacian
skin), and the real scan_evaluator. Rounds, their feedback and messages, the best round kept,
and cancel / estop in a later round stopping all motion."""

import json
import time

import numpy as np
import pytest
import trimesh
from conftest import wait_for_service
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String
from std_srvs.srv import Trigger
from test_node_shape_commander import FakeDrivers, _imitate

from mannequin.nodes.scan_evaluator import ScanEvaluatorNode
from mannequin.nodes.shape_commander import ShapeCommander
from mannequin.trial import LOOP_STAGE
from mannequin_interfaces.action import ImitateBody
from mannequin_interfaces.srv import CaptureScan

Q = np.r_[np.linspace(0.004, 0.016, 27), 0.015, 0.025]


class SlowFakeDrivers(FakeDrivers):
    """FakeDrivers whose moves from the ``slow_from``-th on (1-based, both drivers counted)
    take ``slow_s``: long enough to cancel or stop them in a later round."""

    def __init__(self, context, slow_from=10**9, slow_s=5.0):
        super().__init__(context, move_s=0.1)
        self.slow_from, self.slow_s = slow_from, slow_s
        self.moves = 0

    def _mover(self, prefix):
        inner = super()._mover(prefix)

        def execute(goal_handle):
            self.moves += 1
            self.move_s = self.slow_s if self.moves >= self.slow_from else 0.1
            return inner(goal_handle)

        return execute


class MisModelledScanner(Node):
    """/scanner/capture: the simulated robot's skin at the fake drivers' positions, scanned at
    the request's spacing with a random pose, saved under ``results_dir``."""

    def __init__(self, context, drivers, robot, joint_names, results_dir):
        super().__init__("mis_modelled_scanner", context=context)
        self.drivers, self.robot, self.joint_names, self.results_dir = drivers, robot, joint_names, results_dir
        self.count = 0
        self.create_service(CaptureScan, "/scanner/capture", self._capture, callback_group=ReentrantCallbackGroup())

    def _capture(self, request, response):
        from mannequin.registration.io import pointcloud2_from_points, save_points_ply
        from mannequin.simulation.scanner import ScannerConfig, simulate_scan

        self.count += 1
        q = {n: float(self.drivers.positions.get(n, 0.0)) for n in self.joint_names}
        v, f, _ = self.robot.skin(q, {})
        scan = simulate_scan(
            v,
            f,
            ScannerConfig(seed=self.count).for_request(request.spacing_m, request.noise_m),
            random_pose_on=request.random_pose,
        )
        path = self.results_dir / request.save_path
        path.parent.mkdir(parents=True, exist_ok=True)
        response.path = save_points_ply(path, scan.points)
        response.cloud = pointcloud2_from_points(scan.points, frame_id="scanner")
        response.success, response.message = True, f"{len(scan.points)} points"
        return response


@pytest.fixture(scope="module")
def robot():
    from mannequin.config import node_parameters
    from mannequin.simulation.robot import Perturbation, SimulatedSkin

    params = node_parameters("deformation_predictor.yaml", "deformation_predictor")
    return SimulatedSkin(
        params,
        Perturbation(
            push_dir_sigma_rad=np.deg2rad(2.0), backlash_m=0.0, lambda_over_mu_scale=1.0, seed=3, mount_offset_m=0.002
        ),
        fidelity="laplacian",
    )


@pytest.fixture()
def trial_graph(graph, tmp_path, robot):
    """(commander, drivers factory, target path): commander + evaluator + scanner in one graph."""
    commander = ShapeCommander(
        context=graph.context,
        parameter_overrides=[
            Parameter("planner.bar_candidates", value=["vented"]),
            Parameter("planner.align_rounds", value=1),
            Parameter("planner.shell_steps", value=0),
            Parameter("server_wait_s", value=2.0),
            Parameter("settle_s", value=0.05),
            Parameter("loop.max_rounds", value=3),
            Parameter("loop.tolerance_m", value=0.0),
            Parameter("loop.jacobian", value="linear"),  # the robot is the Laplacian: the linear response
            Parameter("trial_root", value=str(tmp_path / "trials")),
        ],
    )
    graph.add(commander)
    graph.add(
        ScanEvaluatorNode(
            context=graph.context, parameter_overrides=[Parameter("results_dir", value=str(tmp_path / "results"))]
        )
    )
    model = commander.model(timeout_s=120)
    target = tmp_path / "target.ply"
    trimesh.Trimesh(model.predict(Q, np.zeros(len(model.bar_names))), model.faces, process=False).export(target)

    def drivers(**kw):
        d = graph.add(SlowFakeDrivers(graph.context, **kw))
        graph.add(MisModelledScanner(graph.context, d, robot, model.joint_names, tmp_path / "results"))
        return d

    return commander, drivers, target


def test_the_loop_runs_rounds_and_keeps_the_best(graph, trial_graph):
    """Round 1 runs the plan; later rounds cut the achieved p95 of the mis-modelled robot by at
    least 30 %; every round is inside the joint limits, in the feedback, in the result and on
    /trial/round; the robot is left at the best round's commands."""
    commander, make_drivers, target = trial_graph
    drivers = make_drivers()
    model = commander.model()
    published = []
    graph.node("round_listener").create_subscription(String, "/trial/round", lambda m: published.append(m.data), 10)
    fb = []
    gh = _imitate(graph, ImitateBody.Goal(target_path=str(target)), lambda m: fb.append(m.feedback))
    res = graph.wait_for(gh.get_result_async(), 400).result
    assert res.success, res.message
    rounds = list(res.rounds)
    p95 = [r.achieved_p95_m for r in rounds]
    print(
        f"rounds: {[f'{v * 1e3:.2f}' for v in p95]} mm, best {res.best_round}: {res.loop_message}; "
        f"times {[round(r.time_s, 1) for r in rounds]} s"
    )
    assert 2 <= len(rounds) <= 3 and [r.round for r in rounds] == list(range(1, len(rounds) + 1))
    assert res.best_round == int(np.argmin(p95)) + 1 and res.achieved_p95_m == min(p95)
    assert res.achieved_p95_m <= 0.7 * p95[0]
    assert "closed loop" in res.message and res.loop_message
    np.testing.assert_allclose(rounds[0].joint_positions, Q, atol=3e-4)  # round 1 is the plan
    for r in rounds:
        q = np.array(r.joint_positions)
        assert np.all(q >= model.lower_m - 1e-12) and np.all(q <= model.upper_m + 1e-12), r.round
        assert 0.8 < r.measured_fraction <= 1.0 and r.time_s > 0
        assert r.achieved_mean_m <= r.achieved_p95_m <= r.achieved_max_m
    assert rounds[0].predicted_p95_m == pytest.approx(res.planned_p95_m)
    np.testing.assert_allclose(res.joint_positions, rounds[res.best_round - 1].joint_positions)
    moved = np.array([drivers.positions[n] for n in res.joint_names])
    np.testing.assert_allclose(moved, res.joint_positions)  # left at the best round
    # stages: one correct stage per round, jamming set once (the bars never change)
    names = list(res.stage_names)
    assert names.count(LOOP_STAGE) == len(rounds) and names.count("evaluate") == len(rounds)
    assert [n for n in drivers.names() if n == "/jamming/set"] == ["/jamming/set"]
    assert len(res.stage_times_s) == len(names)
    # feedback: every round, the best p95 never rising, progress never falling
    assert {f.round for f in fb if f.round} == set(range(1, len(rounds) + 1))
    best = [f.best_p95_m for f in fb if f.best_p95_m == f.best_p95_m]
    assert best and all(b <= a for a, b in zip(best, best[1:])) and best[-1] == pytest.approx(min(p95))
    prog = [f.progress for f in fb]
    assert all(b >= a - 1e-9 for a, b in zip(prog, prog[1:])) and prog[-1] <= 1.0
    deadline = time.monotonic() + 5
    while len(published) < len(rounds) and time.monotonic() < deadline:
        time.sleep(0.05)
    got = [json.loads(m) for m in published]
    assert [g["round"] for g in got] == [r.round for r in rounds]
    assert [g["achieved_p95_m"] for g in got] == p95


@pytest.mark.parametrize("how,slow_from,stage", [("cancel", 3, "platforms"), ("estop", 4, "actuators")])
def test_cancel_and_estop_in_a_later_round_stop_all_motion(graph, trial_graph, how, slow_from, stage):
    """Round 1 moves twice (platforms, actuators); the move ``slow_from`` is round 2's
    ``stage``, slow enough to interrupt: cancel ends the goal CANCELED, estop ABORTED, both
    with the drivers' move canceled and their stop services called (estop: jamming too)."""
    from action_msgs.msg import GoalStatus

    commander, make_drivers, target = trial_graph
    drivers = make_drivers(slow_from=slow_from)
    fb = []
    gh = _imitate(graph, ImitateBody.Goal(target_path=str(target)), lambda m: fb.append(m.feedback))
    deadline = time.monotonic() + 300
    while drivers.moves < slow_from:
        assert time.monotonic() < deadline, "round 2 never moved"
        time.sleep(0.02)
    time.sleep(0.3)
    assert any(f.round == 2 and f.stage == stage for f in fb)
    if how == "cancel":
        graph.wait_for(gh.cancel_goal_async(), 10)
    else:
        client = wait_for_service(graph.node("estop_client"), Trigger, "/estop")
        assert graph.wait_for(client.call_async(Trigger.Request()), 20).success
    wrapped = graph.wait_for(gh.get_result_async(), 60)
    res = wrapped.result
    assert wrapped.status == (GoalStatus.STATUS_CANCELED if how == "cancel" else GoalStatus.STATUS_ABORTED)
    assert not res.success and res.failed_stage == stage
    assert ("canceled" if how == "cancel" else "emergency stop") in res.message
    assert len(res.rounds) == 1  # round 1 was scanned; round 2 never got to its scan
    names = drivers.names()
    assert f"/{stage}/move canceled" in names
    assert {"/actuators/stop", "/platforms/stop"} <= set(names)
    assert ("/jamming/stop" in names) == (how == "estop")
    n_moves = drivers.moves
    time.sleep(0.5)
    assert drivers.moves == n_moves  # nothing moves after the stop
