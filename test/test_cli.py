"""The operator command ``mannequin`` as subprocesses against a running mock graph: JSON
output, tables, progress on stderr, and the exit codes (0 ok, 1 refused by the graph,
2 usage, 3 graph unreachable)."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import trimesh
from conftest import executable
from test_imitate_integration import start_mock_graph

NODES = (
    "mock_hardware",
    "actuator_driver",
    "stepper_driver",
    "jamming_controller",
    "shape_commander",
    "trial_recorder",
    "scan_evaluator",
)
Q = np.r_[np.linspace(0.002, 0.012, 27), 0.01, 0.02]


@pytest.fixture(scope="module")
def cli_graph(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    g, cfg, env = start_mock_graph(
        root,
        NODES,
        {"model.resolution_m": 0.02, "planner.bar_candidates": ["vented"], "planner.shell_steps": 0, "settle_s": 0.1},
    )
    try:
        yield root, env
    finally:
        g.stop()


def run(env, *args, timeout=180):
    p = subprocess.run([executable("mannequin"), *args], env=env, capture_output=True, text=True, timeout=timeout)
    return p.returncode, p.stdout, p.stderr


@pytest.fixture(scope="module")
def target(cli_graph):
    root, env = cli_graph
    os.environ["MANNEQUIN_CONFIG_DIR"] = env["MANNEQUIN_CONFIG_DIR"]
    try:
        from mannequin.planning import robot_model

        model = robot_model({"resolution_m": 0.02}, fidelity="laplacian")
    finally:
        os.environ.pop("MANNEQUIN_CONFIG_DIR", None)
    x = model.predict(Q, np.zeros(len(model.bar_names)))
    path = root / "target.ply"
    trimesh.Trimesh(x, model.faces, process=False).export(path)
    return path, model


def test_status_lists_the_graph(cli_graph):
    root, env = cli_graph
    rc, out, err = run(env, "status", "--json", "--listen", "3")
    assert rc == 0, err
    s = json.loads(out)
    # every node the launcher reports running is listed (status waits for their discovery)
    assert set(NODES) | {"mannequin_launch"} <= set(s["nodes"]), s["nodes"]
    assert s["available"]["/imitate"] and s["available"]["/plan"] and not s["available"]["/deformation/predict"]
    assert len(s["joint_positions"]) == 29 and len(s["jamming"]) > 0
    rc, out, err = run(env, "status", "--listen", "6")  # discovery of every node can take seconds under load
    assert rc == 0 and "entry point" in out and "platform_left" in out


def test_plan_json_and_table(cli_graph, target):
    root, env = cli_graph
    path, _ = target
    rc, out, err = run(env, "plan", "--target", str(path), "--json")
    assert rc == 0, err
    p = json.loads(out)
    assert p["success"] and np.max(np.abs(np.array(p["joint_positions"]) - Q)) < 3e-4
    assert p["predicted_p95_m"] < 2e-4
    rc, out, err = run(env, "plan", "--target", str(path), "--method", "per_patch")
    assert rc == 0 and "predicted error" in out and "patch_27" in out


def test_plan_refused_by_the_graph_exits_1(cli_graph):
    root, env = cli_graph
    rc, out, err = run(env, "plan", "--measurements", "shoulder_width=600mm")
    assert rc == 1 and "outside the imitable range" in out


def test_imitate_shows_progress_and_exits_0(cli_graph, target):
    root, env = cli_graph
    path, _ = target
    rc, out, err = run(env, "imitate", "--target", str(path), "--skip-scan", "--json")
    assert rc == 0, out + err
    r = json.loads(out)
    assert r["success"] and r["stage_names"][0] == "plan" and r["achieved_p95_m"] is None  # not scanned
    assert "[1/6] plan" in err and "actuators" in err  # progress on stderr, JSON alone on stdout


def test_evaluate_a_scan_file(cli_graph, target):
    from mannequin.simulation.scanner import ScannerConfig, simulate_scan

    root, env = cli_graph
    path, model = target
    scan = simulate_scan(
        model.predict(Q, np.zeros(len(model.bar_names))), model.faces, ScannerConfig(spacing_m=0.003, seed=2)
    )
    trimesh.PointCloud(scan.points).export(root / "scan.ply")
    rc, out, err = run(env, "evaluate", "--scan", str(root / "scan.ply"), "--target", str(path), "--json")
    assert rc == 0, err
    ev = json.loads(out)
    assert ev["success"] and ev["p95_m"] < 1e-3  # the scan of the target itself: noise-level error
    rc, out, err = run(env, "evaluate", "--scan", str(root / "missing.ply"), "--target", str(path))
    assert rc == 2 and "does not exist" in err


def test_record_start_stop_and_estop(cli_graph):
    root, env = cli_graph
    rc, out, err = run(env, "record", "start", "--json")
    assert rc == 0, err
    bag = json.loads(out)["message"]
    assert bag.startswith(str(root / "bags"))
    rc, out, err = run(env, "record", "start")
    assert rc == 1 and "already recording" in out
    rc, out, err = run(env, "record", "stop", "--json")
    assert rc == 0 and json.loads(out)["message"] == bag and os.path.isdir(bag)
    rc, out, err = run(env, "estop")
    assert rc == 0 and "/actuators/stop" in out and "/jamming/stop" in out


def test_service_missing_from_the_graph_exits_3(cli_graph):
    root, env = cli_graph
    rc, out, err = run(env, "--timeout", "2", "predict", "--strokes", ",".join(["5mm"] * 27))
    assert rc == 3 and "/deformation/predict is not available" in err


def test_no_graph_exits_3(cli_graph):
    root, env = cli_graph
    lonely = dict(env, ROS_DOMAIN_ID="231" if env["ROS_DOMAIN_ID"] != "231" else "232")
    rc, out, err = run(lonely, "--timeout", "1", "status", "--listen", "0.5")
    assert rc == 3 and "no mannequin node" in err


@pytest.mark.parametrize(
    "args,match",
    [
        (("imitate",), "one of the arguments --target --measurements --scan is required"),
        (("plan", "--measurements", "shoulder_width"), "expected name=value"),
        (("plan", "--measurements", "shoulder_width=4furlongs"), "unknown unit"),
        (("predict", "--strokes", "1,2,3"), "27 or 29 values"),
    ],
)
def test_usage_errors_exit_2(cli_graph, args, match):
    root, env = cli_graph
    rc, out, err = run(env, "--timeout", "2", *args)
    assert rc == 2 and match in err


def test_design_delegates_to_the_design_tool():
    p = subprocess.run([executable("mannequin"), "design", "--help"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "usage: mannequin design" in p.stdout and "--population" in p.stdout


def test_the_operator_api_follows_a_plan_and_its_timeout_cancels_it(cli_graph, target):
    # an operator's script (a process of its own, as on the robot PC): a plan that outlives its
    # timeout is cancelled on the commander too (the error says so), the next plan is served,
    # and its feedback counts the skin predictions
    root, env = cli_graph
    path, _ = target
    script = textwrap.dedent(
        """
        import json, sys
        from mannequin.client import GraphUnavailable, Mannequin
        seen = []
        with Mannequin() as m:
            try:
                m.plan(sys.argv[1], timeout_s=0.5)
                timed_out = ""
            except GraphUnavailable as exc:
                timed_out = str(exc)
            r = m.plan(sys.argv[1], feedback_callback=lambda n, t: seen.append(n))
        print(json.dumps({"timed_out": timed_out, "ok": r.success, "message": r.message, "seen": seen}))
        """
    )
    p = subprocess.run([sys.executable, "-c", script, str(path)], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert "no answer after 0.5 s" in out["timed_out"] and "cancelled after" in out["timed_out"], out
    assert out["ok"], out
    assert out["seen"] and out["seen"] == sorted(out["seen"]) and out["seen"][0] >= 1


def test_the_client_takes_the_body_measurements_by_name():
    from mannequin.client import split_measurements
    from mannequin.geometry.measure import MEASUREMENT_NAMES

    names, values = split_measurements({n: 0.1 for n in MEASUREMENT_NAMES})
    assert names == list(MEASUREMENT_NAMES) and values == [0.1] * len(MEASUREMENT_NAMES)
    with pytest.raises(ValueError, match="unknown measurement 'hip_width'"):
        split_measurements({"hip_width": 0.3})
    with pytest.raises(ValueError, match="finite"):
        split_measurements({"shoulder_width": float("nan")})
