"""/scanner/capture on mock_hardware: the simulated robot's skin scanned as the scanner would."""

import numpy as np
import pytest
from conftest import wait_for_service
from rclpy.parameter import Parameter
from scipy.spatial.transform import Rotation


@pytest.fixture()
def mock(graph, tmp_path):
    from mannequin.nodes.mock_hardware import MockHardwareNode

    node = graph.add(
        MockHardwareNode(
            context=graph.context,
            parameter_overrides=[
                Parameter("device_dir", value=str(tmp_path / "dev")),
                Parameter("results_dir", value=str(tmp_path / "results")),
                Parameter("simulated_robot.fidelity", value="laplacian"),  # cheap level: this tests the wiring
            ],
        )
    )
    from mannequin_interfaces.srv import CaptureScan

    client = wait_for_service(graph.node("scan_client"), CaptureScan, "/scanner/capture")
    return node, client


def _capture(graph, client, **fields):
    from mannequin_interfaces.srv import CaptureScan

    return graph.wait_for(client.call_async(CaptureScan.Request(**fields)), timeout_s=240)


def test_scan_lies_on_the_simulated_skin_and_pose_is_reported(graph, mock, tmp_path):
    from mannequin.registration.io import load_points, points_from_pointcloud2
    from mannequin.registration.metrics import surface_errors

    node, client = mock
    r = _capture(graph, client, spacing_m=0.003, noise_m=0.0, random_pose=False, save_path="scan.ply")
    assert r.success, r.message
    assert r.path == str((tmp_path / "results" / "scan.ply").resolve())
    pts = points_from_pointcloud2(r.cloud)
    assert len(pts) > 500
    np.testing.assert_allclose(load_points(r.path), pts, atol=1e-6)  # file == message
    state = node.robot_state()
    v, f, _ = node._sim_skin.skin({**state["actuators"], **state["platforms"]}, state["bars"])
    err = surface_errors(pts, v, f)
    assert err.scan_to_target.max_m < 1e-5  # noise 0: on the skin

    r2 = _capture(graph, client, spacing_m=0.003, noise_m=0.0, random_pose=True)
    assert r2.success, r2.message
    q = r2.scanner_pose.rotation
    R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    t = np.array([r2.scanner_pose.translation.x, r2.scanner_pose.translation.y, r2.scanner_pose.translation.z])
    assert np.linalg.norm(t) > 1e-3  # really moved
    back = (points_from_pointcloud2(r2.cloud) - t) @ R  # undo scan = R p + t
    assert surface_errors(back, v, f).scan_to_target.max_m < 1e-4  # float32 cloud


def test_simulated_robot_is_not_the_planner_model(graph, mock):
    """The perturbations (mount tilt, backlash) move the skin away from the unperturbed model."""
    from mannequin.config import node_parameters
    from mannequin.simulation.robot import Perturbation, SimulatedSkin

    node, client = mock
    assert _capture(graph, client, spacing_m=0.004).success  # builds the simulated robot
    joints = {j: 0.01 for j in node._sim_skin.joint_names}
    params = node_parameters("deformation_predictor.yaml", "deformation_predictor")  # the node's model
    exact = SimulatedSkin(params, Perturbation(0.0, 0.0, 1.0), fidelity="laplacian")
    v_sim, _, _ = node._sim_skin.skin(joints, {})
    v_model, _, _ = exact.skin(joints, {})
    gap = np.linalg.norm(v_sim - v_model, axis=1).max()
    assert 1e-4 < gap < 5e-3, gap  # visible, but a small robot-vs-model difference


def test_bad_capture_request_is_refused_and_node_keeps_serving(graph, mock):
    _, client = mock
    r = _capture(graph, client, spacing_m=-0.001)
    assert not r.success and "spacing_m" in r.message
    r = _capture(graph, client, spacing_m=float("nan"))
    assert not r.success
    r = _capture(graph, client, spacing_m=0.004, noise_m=0.0001)
    assert r.success, r.message


def test_tilt_directions_tilts_by_exactly_the_drawn_angle():
    from mannequin.simulation.robot import tilt_directions

    rng = np.random.default_rng(1)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    out = tilt_directions(d, 0.05, np.random.default_rng(2))
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-12)
    angle = np.arccos(np.clip((out * d).sum(1), -1, 1))
    # tilts |N(0, s)|: mean |angle| = s * sqrt(2/pi) (standard error ~0.0013 for 500 draws)
    assert abs(angle.mean() - 0.05 * np.sqrt(2 / np.pi)) < 0.005
    assert np.allclose(tilt_directions(d, 0.0, rng), d)


@pytest.mark.parametrize(
    "override, words",
    [
        (Parameter("simulated_robot.fidelity", value="bogus"), ("failed to build", "bogus")),
        (Parameter("scanner.enabled", value=False), ("disabled",)),
    ],
)
def test_capture_without_a_simulated_robot_says_why_and_keeps_serving(graph, tmp_path, override, words):
    from mannequin.nodes.mock_hardware import MockHardwareNode
    from mannequin_interfaces.srv import CaptureScan

    graph.add(
        MockHardwareNode(
            context=graph.context,
            parameter_overrides=[
                Parameter("device_dir", value=str(tmp_path / "dev")),
                Parameter("results_dir", value=str(tmp_path / "results")),
                override,
            ],
        )
    )
    client = wait_for_service(graph.node("scan_client"), CaptureScan, "/scanner/capture")
    for _ in range(2):  # the second request is answered the same way: nothing hangs or crashes
        r = _capture(graph, client, spacing_m=0.004)
        assert not r.success and all(w in r.message for w in words), r.message


def test_a_platform_at_its_limit_is_scanned_and_one_beyond_the_tolerance_is_refused():
    # robot.yaml's travel is the one platform limit (planner, drivers, simulated robot); a
    # plan at the limit lands within the stepper's positioning tolerance of it, over it too
    # (the 0.06901 / 0.06919 m of a real trial), and backlash adds to it: the scan takes
    # the robot as at its end stop. Farther out is a fault and is refused by name.
    from mannequin.config import node_parameters
    from mannequin.geometry.robot import load_robot
    from mannequin.hardware.config import load_config
    from mannequin.simulation.robot import Perturbation, SimulatedSkin, driver_tolerances

    top = load_robot().upper_limits
    assert load_config()["limits"]["platform_max_m"] == pytest.approx(top[27:].min())
    sim = SimulatedSkin(
        node_parameters("deformation_predictor.yaml", "deformation_predictor"),
        Perturbation(backlash_m=2e-4),
        fidelity="laplacian",
    )
    np.testing.assert_allclose(sim.upper_m, top)
    tol = driver_tolerances()[1]
    assert 1e-5 <= tol < 1e-3  # at least one 10 um step, below a millimetre
    joints = {j: 0.01 for j in sim.joint_names}
    joints.update(platform_left=top[27] + 1.9e-4, platform_right=top[28] + 1e-5)
    q = sim.true_joint_positions(joints)
    assert np.all(q <= top + 1e-15) and np.all(q[27:] >= top[27:] - 2e-4 - 1e-12)
    v, f, pred = sim.skin(joints, {})
    assert len(v) and np.all(np.isfinite(v))
    joints["platform_right"] = top[28] + tol + 1e-4
    with pytest.raises(ValueError, match="platform_right"):
        sim.true_joint_positions(joints)
