"""`mannequin imitate --scan` as an operator runs it (a subprocess): a customer's full-body scan
in millimetres with Z up, in the scanner's own pose, is fitted (fit-scan) and imitated on the
mock graph with the closed loop; the same scan read as metres is refused before anything
connects or moves."""

import json
import os
import subprocess

import numpy as np
import pytest
import trimesh
from conftest import executable


@pytest.fixture(scope="module")
def customer_scan(tmp_path_factory):
    """A population body (seed 7) closed into a whole body (fitting.fullbody: head, lower
    body, forearms), 0.3 mm noise along the normals, turned 30 degrees about z and shifted
    (the scanner's frame), written in millimetres with Z up."""
    from scipy.spatial.transform import Rotation

    from mannequin.fitting.fullbody import full_body, to_scan_frame
    from mannequin.geometry.body import BodyModel, sample_population
    from mannequin.geometry.skin import vertex_normals

    sex, params = sample_population(2, seed=7)[1]
    body = BodyModel().body(params)
    v, f = full_body(np.asarray(body.vertices), np.asarray(body.faces))
    v = v + np.random.default_rng(0).normal(0.0, 3e-4, len(v))[:, None] * vertex_normals(v, f)
    v = v @ Rotation.from_euler("z", 30, degrees=True).as_matrix().T + np.array([0.3, -0.2, 0.9])
    path = tmp_path_factory.mktemp("customer") / "customer_mm.ply"
    trimesh.Trimesh(to_scan_frame(v, units="mm", up="z"), f, process=False).export(path)
    return path


def _mannequin(args, env=None, timeout=900):
    return subprocess.run(
        [executable("mannequin"), *args], capture_output=True, text=True, timeout=timeout, env=env or dict(os.environ)
    )


def test_a_scan_in_millimetres_read_as_metres_is_refused_before_connecting(customer_scan, tmp_path):
    env = dict(os.environ, ROS_DOMAIN_ID="0")  # no graph is needed: the refusal comes first
    r = _mannequin(["imitate", "--scan", str(customer_scan), "--timeout", "1"], env, timeout=300)
    assert r.returncode == 2, r.stderr
    assert "millimetres" in r.stderr and "--units mm" in r.stderr
    assert "graph unreachable" not in r.stderr
    r = _mannequin(["imitate", "--target", str(customer_scan), "--units", "mm"], env, timeout=120)
    assert r.returncode == 2 and "go with --scan" in r.stderr


@pytest.fixture(scope="module")
def mock_graph(tmp_path_factory):
    """The mock graph (every node a process) in its own domain; the simulated robot at the
    Laplacian level (cheap; the test is about the command's path, not the physics)."""
    from test_imitate_integration import start_mock_graph

    root = tmp_path_factory.mktemp("graph")
    nodes = (
        "mock_hardware",
        "actuator_driver",
        "stepper_driver",
        "jamming_controller",
        "shape_commander",
        "scan_evaluator",
    )
    g, _, env = start_mock_graph(
        root,
        nodes,
        {"planner.bar_candidates": ["vented"], "planner.align_rounds": 1, "planner.shell_steps": 0, "settle_s": 0.2},
        ready_timeout_s=200.0,
    )
    try:
        yield g, env, root
    finally:
        g.stop()


def test_imitate_scan_fits_then_runs_the_closed_loop_trial(customer_scan, mock_graph):
    g, env, root = mock_graph
    fitted = root / "fitted.ply"
    r = _mannequin(
        [
            "imitate",
            "--scan",
            str(customer_scan),
            "--units",
            "mm",
            "--up",
            "z",
            "--fitted",
            str(fitted),
            "--rounds",
            "2",
            "--tolerance",
            "0.5mm",
            "--json",
            "--timeout",
            "60",
        ],
        env,
    )
    assert r.returncode == 0, r.stderr[-3000:] + "\n" + g.log()[-3000:]
    out = json.loads(r.stdout)
    fit = out["fit"]
    assert fit["trusted"] and fit["fitted_path"] == str(fitted) and fitted.is_file()
    assert out["success"], out["message"]
    rounds = out["rounds"]
    assert len(rounds) == 1 or "closed loop" in out["message"]
    assert 1 <= len(rounds) <= 2 and [x["round"] for x in rounds] == list(range(1, len(rounds) + 1))
    assert out["best_round"] == 1 + int(np.argmin([x["achieved_p95_m"] for x in rounds]))
    assert out["achieved_p95_m"] == min(x["achieved_p95_m"] for x in rounds)
    # the fitted body is the target: the plan's error is that of a body on the robot (cm, not m)
    assert 0 <= out["planned_p95_m"] < 0.05 and 0 < out["achieved_p95_m"] < 0.05
    assert "fit-scan: trusted" in r.stderr and "[" in r.stderr  # the fit's line, then the trial's progress
