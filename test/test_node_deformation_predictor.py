"""deformation_predictor node in-process: service answers, marker, bad requests, keeps serving."""

import math

import pytest
from rclpy.parameter import Parameter
from visualization_msgs.msg import Marker

from mannequin_interfaces.srv import PredictDeformation

SQUARE = [
    Parameter("scene", value="square"),
    Parameter("resolution_m", value=0.01),
    Parameter("reference_resolution_m", value=0.01),
]


@pytest.fixture()
def predictor_node(graph):
    from mannequin.nodes.deformation_predictor import DeformationPredictorNode

    node = graph.add(DeformationPredictorNode(context=graph.context, parameter_overrides=SQUARE))
    client_node = graph.node("predict_client")
    client = client_node.create_client(PredictDeformation, "/deformation/predict")
    assert client.wait_for_service(timeout_sec=10.0)
    markers = []
    client_node.create_subscription(Marker, "/deformation/skin", markers.append, 1)
    return graph, node, client, markers


def test_prediction_with_marker(predictor_node):
    graph, node, client, markers = predictor_node
    res = graph.call(
        client,
        joint_positions=[0.02, 0.0, 0.0],
        bar_names=["bar_x"],
        bar_pressure_pa=[-40000.0],
        fidelity="laplacian",
        publish_marker=True,
    )
    assert res.success, res.message
    assert res.fidelity_used == "laplacian"
    assert math.isclose(res.max_displacement_m, 0.02, abs_tol=2e-3)
    assert len(res.skin.vertices) == node.predictor.scene.surface_nodes.size
    assert len(res.skin.triangles) == node.predictor.scene.surface_faces.shape[0]
    assert len(res.stage_names) == len(res.stage_times_s) >= 1
    import time

    deadline = time.monotonic() + 5.0
    while not markers and time.monotonic() < deadline:
        time.sleep(0.02)
    assert markers, "no marker on /deformation/skin"
    m = markers[-1]
    assert m.type == Marker.TRIANGLE_LIST and m.header.frame_id == "mannequin_base"
    assert len(m.points) == 3 * len(res.skin.triangles)


def test_tolerance_picks_level_and_coupled_reports_iterations(predictor_node):
    graph, node, client, _ = predictor_node
    res = graph.call(client, joint_positions=[0.01, 0.0, 0.0], tolerance_m=1.0)
    assert res.success and res.fidelity_used == "laplacian"
    res = graph.call(client, joint_positions=[0.01, 0.0, 0.0], fidelity="fem_pass")
    assert res.success, res.message
    # the pass is at most fem_pass_newton_iterations (config 5) Newton iterations of the shell solve
    assert res.fidelity_used == "fem_pass" and 1 <= res.iterations <= 5 and "shell" in res.stage_names
    assert "shell pass" in res.message


@pytest.mark.parametrize(
    "fields, word",
    [
        ({"joint_positions": [0.01, 0.0]}, "expected 3 joint positions"),
        ({"joint_positions": [float("nan"), 0.0, 0.0]}, "finite"),
        ({"joint_positions": [0.03, 0.0, 0.0]}, "stroke outside"),
        ({"joint_positions": [0.01, 0.0, 0.0], "bar_names": ["bar_x"], "bar_pressure_pa": [-1e5]}, "outside"),
        ({"joint_positions": [0.01, 0.0, 0.0], "bar_names": ["nope"], "bar_pressure_pa": [-1e3]}, "unknown bar"),
        ({"joint_positions": [0.01, 0.0, 0.0], "fidelity": "best"}, "unknown fidelity"),
        ({"joint_positions": [0.01, 0.0, 0.0], "tolerance_m": -1.0}, "tolerance_m"),
    ],
)
def test_bad_requests_answered_and_node_keeps_serving(predictor_node, fields, word):
    graph, node, client, _ = predictor_node
    res = graph.call(client, **fields)
    assert not res.success
    assert word in res.message
    ok = graph.call(client, joint_positions=[0.005, 0.0, 0.0], fidelity="laplacian")
    assert ok.success, ok.message


def test_parameters_declared_with_descriptions(predictor_node):
    _, node, _, _ = predictor_node
    from mannequin.nodes.deformation_predictor import _DESCRIPTIONS

    for name in _DESCRIPTIONS:
        assert node.has_parameter(name)
        d = node.describe_parameter(name)
        assert d.description
    assert node.get_parameter("scene").value == "square"
    # runtime-tunable parameter changes reach the predictor; structural ones are read-only
    assert node.set_parameters([Parameter("default_tolerance_m", value=0.5)])[0].successful
    assert node.predictor.params["default_tolerance_m"] == 0.5
    assert not node.set_parameters([Parameter("resolution_m", value=0.005)])[0].successful
    assert not node.set_parameters([Parameter("coupling_tolerance_m", value=-1.0)])[0].successful


@pytest.mark.parametrize("name", ["newton_max_iter", "cold_start_max_iter", "fem_pass_newton_iterations"])
def test_an_iteration_limit_below_one_is_refused_and_the_node_keeps_serving(predictor_node, name):
    """A limit of 0 would stop every solve before its first iteration: refused with the reason,
    the predictor keeps its value, and the next request is answered."""
    graph, node, client, _ = predictor_node
    before = node.predictor.params[name]
    (res,) = node.set_parameters([Parameter(name, value=0)])
    assert not res.successful and name in res.reason and ">= 1" in res.reason
    assert node.predictor.params[name] == before
    ok = graph.call(client, joint_positions=[0.005, 0.0, 0.0], fidelity="laplacian")
    assert ok.success, ok.message


@pytest.fixture()
def predict_action(graph):
    """The node on the square, continuing along the load path in 0.5 mm steps (many Newton
    iterations between two cached shapes), and a /deformation/predict_skin client."""
    from mannequin.nodes.action_client import ActionClient
    from mannequin.nodes.deformation_predictor import DeformationPredictorNode
    from mannequin_interfaces.action import PredictSkin

    params = [*SQUARE, Parameter("step_max_m", value=0.0005), Parameter("warm_start_max_m", value=0.05)]
    node = graph.add(DeformationPredictorNode(context=graph.context, parameter_overrides=params))
    client = ActionClient(graph.node("predict_skin_client"), PredictSkin, "/deformation/predict_skin")
    assert client.wait_for_server(timeout_sec=10.0)

    def send(**fields):
        feedback = []
        goal = PredictSkin.Goal(**{"fidelity": "coupled", **fields})
        gh = graph.wait_for(client.send_goal_async(goal, feedback_callback=lambda m: feedback.append(m.feedback)), 10)
        assert gh.accepted
        return gh, feedback

    return graph, node, send


def test_predict_action_reports_newton_iterations_and_answers_as_the_service(predict_action):
    from action_msgs.msg import GoalStatus

    graph, node, send = predict_action
    gh, feedback = send(joint_positions=[0.02, 0.0, 0.0])
    wrapped = graph.wait_for(gh.get_result_async(), 120)
    assert wrapped.status == GoalStatus.STATUS_SUCCEEDED
    r = wrapped.result
    assert r.success and r.converged and r.fidelity_used == "coupled", r.message
    assert math.isclose(r.max_displacement_m, 0.02, abs_tol=2e-3)
    its = [f.iterations for f in feedback]
    assert its and its == sorted(its) and its[-1] <= r.iterations
    gh, _ = send(joint_positions=[0.01, 0.0, 0.0], fidelity="best")
    bad = graph.wait_for(gh.get_result_async(), 30)
    assert bad.status == GoalStatus.STATUS_ABORTED and "unknown fidelity" in bad.result.message


def test_predict_action_cancelled_between_newton_iterations(predict_action):

    from action_msgs.msg import GoalStatus

    graph, node, send = predict_action
    first = graph.wait_for(send(joint_positions=[0.0, 0.0, 0.0])[0].get_result_async(), 120).result
    assert first.success, first.message  # cached: the next goal continues from it in 0.5 mm steps
    gh, feedback = send(joint_positions=[0.02, 0.0, 0.0])
    wrapped, took_s = graph.cancel_when(gh, lambda: feedback)  # the solve is among its iterations
    assert wrapped.status == GoalStatus.STATUS_CANCELED, wrapped.result.message
    assert took_s < 1.0 and "cancelled after" in wrapped.result.message
    # the node keeps serving, and the cancelled solve left no hook behind
    again = graph.wait_for(send(joint_positions=[0.01, 0.0, 0.0])[0].get_result_async(), 120).result
    assert again.success and again.converged, again.message
