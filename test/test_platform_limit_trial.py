"""A plan with both platforms at their limit runs the whole mock trial, plan to evaluation.

robot.yaml is the one source of the platform limit: the planner's model, the drivers (the
hardware config) and the simulated robot behind the scanner agree on it. The steppers land
within their positioning tolerance of it, over it too (0.06919 / 0.06901 m on a 0.069 m
limit in a real trial), and the scan takes the robot as at its end stop instead of
refusing it. The simulated robot runs at the Laplacian level here: what is tested is where
the limit is checked, not the physics (its reference level takes minutes a scan on a busy
machine).
"""
import json
import os
import subprocess

import numpy as np
import pytest
import trimesh

from conftest import executable
from test_imitate_integration import COMMANDER, NODES, start_mock_graph


def test_a_plan_with_both_platforms_at_their_limit_runs_the_whole_trial(tmp_path):
    from mannequin.geometry.robot import load_robot
    from mannequin.hardware.config import load_config
    from mannequin.planning import robot_model

    top = load_robot().upper_limits[27:]
    assert load_config()["limits"]["platform_max_m"] == pytest.approx(top.min())
    g, cfg, env = start_mock_graph(tmp_path, NODES, COMMANDER, mock={"simulated_robot.fidelity": "laplacian"})
    try:
        os.environ["MANNEQUIN_CONFIG_DIR"] = str(cfg)
        try:
            model = robot_model({"resolution_m": 0.02}, fidelity="laplacian")  # the commander's model
        finally:
            os.environ.pop("MANNEQUIN_CONFIG_DIR", None)
        np.testing.assert_allclose(model.upper_m[27:], top)
        q = np.r_[np.linspace(0.004, 0.016, 27), top]
        x = model.predict(q, np.zeros(len(model.bar_names)))
        target = tmp_path / "wide.ply"
        trimesh.Trimesh(x, model.faces, process=False).export(target)
        p = subprocess.run([executable("mannequin"), "imitate", "--target", str(target), "--rounds", "1", "--json",
                            "--call-timeout", "600"], env=env, capture_output=True, text=True, timeout=700)
        assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:] + g.log()[-3000:]
        r = json.loads(p.stdout)
    finally:
        g.stop()
    assert r["success"] and r["stage_names"][-2:] == ["scan", "evaluate"], r["message"]
    np.testing.assert_allclose(r["joint_positions"][27:], top, atol=3e-4)  # planned at the limit
    assert 0 < r["achieved_mean_m"] <= r["achieved_p95_m"] < np.inf  # scanned and evaluated
    assert "scan refused" not in g.log()
