"""Per-bar jamming search of the planner on a synthetic robot whose bars change the skin in a
known way.

The synthetic skin is a 0.2 m square grid in the xy-plane (z up) cut into 4 patches
(quadrants: patch 1 at low x and y, 2 at high x, 3 at high y, 4 at both high), each pushed along z by one actuator (x
= b + A q, exactly linear) and carrying two
bars, ``patch_0k_a`` and ``patch_0k_b``. A jammed bar (pressure at or below -40 kPa, linear in
between) adds a fixed shape to its patch's vertices: bar a a cosine ripple along x, bar b one
along y, each of zero mean over the patch, so no stroke reproduces it. The planner's linear
response knows nothing of the bars: only ``predict`` does, as with the physics predictor.
"""

import json
from dataclasses import replace

import numpy as np
import pytest

from mannequin.planning import LsqOptions, ShapeModel, bar_patches, plan_lsq, search_bars, target_from_mesh
from mannequin.planning.planner import _Correspondences, mirror_bars, patch_residuals, skin_error

N = 21  # grid vertices per side
SIZE = 0.2  # [m]
FULL_JAM = -40e3  # [Pa]
RIPPLE = 0.003  # amplitude of a jammed bar's shape [m]
OPTS = LsqOptions(bar_candidates=("vented",), align_rounds=0, per_patch_candidate=False, polish_steps=0)


class Robot:
    """The synthetic robot: geometry, bar shapes, and a prediction counter."""

    def __init__(self, amplitude=RIPPLE, amplitudes=None, centred=False):
        u = np.linspace(0.0, SIZE, N)
        X, Y = np.meshgrid(u, u, indexing="ij")
        self.rest = np.c_[X.ravel(), Y.ravel(), np.zeros(N * N)]
        idx = np.arange(N * N).reshape(N, N)
        a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        self.faces = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
        half = SIZE / 2 + 1e-9
        self.patch = (self.rest[:, 0] > half).astype(int) + 2 * (self.rest[:, 1] > half).astype(int)
        self.joint_names = tuple(f"patch_{k + 1:02d}" for k in range(4))
        self.bar_names = tuple(f"patch_{k + 1:02d}_{s}" for k in range(4) for s in "ab")
        A = np.zeros((N * N, 3, 4))
        A[np.arange(N * N), 2, self.patch] = 1.0  # each actuator lifts its patch along z
        self.A = A
        self.shapes = np.zeros((len(self.bar_names), N * N, 3))
        for k in range(4):
            sel = self.patch == k
            for j, axis in enumerate((0, 1)):
                t = self.rest[sel, axis]
                t = (t - t.min()) / (t.max() - t.min())
                ripple = np.cos(2 * np.pi * t)
                amp = (amplitudes or {}).get(self.bar_names[2 * k + j], amplitude)
                self.shapes[2 * k + j, sel, 2] = amp * (ripple - ripple.mean())
        if centred:  # the square across the plane y = 0: patches 1 and 3, 2 and 4 are mirror images
            self.rest[:, 1] -= SIZE / 2
        self.calls = 0

    def predict(self, q, pressure):
        self.calls += 1
        s = np.clip(np.asarray(pressure, float) / FULL_JAM, 0.0, 1.0)
        return self.rest + self.A @ np.asarray(q, float) + np.tensordot(s, self.shapes, axes=1)

    def model(self) -> ShapeModel:
        return ShapeModel(
            self.joint_names,
            self.bar_names,
            np.zeros(4),
            np.full(4, 0.02),
            self.A,
            self.rest,
            self.faces,
            predict=self.predict,
            fidelity="synthetic",
            patch_of_vertex=self.patch,
        )

    def target(self, q, jammed=()):
        p = np.zeros(len(self.bar_names))
        for name in jammed:
            p[self.bar_names.index(name)] = -80e3
        return target_from_mesh(self.predict(q, p), self.faces, f"synthetic, jammed {list(jammed)}")


Q = np.array([0.004, 0.010, 0.007, 0.013])  # strokes of the targets [m]


def test_bars_map_to_their_patches_and_their_mirror_bars():
    robot = Robot()
    assert bar_patches(robot.model()).tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    assert mirror_bars(robot.model()).tolist() == [-1] * 8  # all at y > 0: no mirror images
    # across y = 0: patch_01 <-> patch_03, patch_02 <-> patch_04, bar a <-> a, b <-> b
    assert mirror_bars(Robot(centred=True).model()).tolist() == [4, 5, 6, 7, 0, 1, 2, 3]


def test_a_symmetric_target_gets_a_mirror_pair_of_bars_in_one_step():
    """Two mirror patches equally off: one side alone barely moves the p95 (see the test
    below), the pair fixes it; without mirror pairs the search keeps nothing."""
    robot = Robot(centred=True)
    model = robot.model()
    target = robot.target(Q, ["patch_01_a", "patch_03_a"])
    p = plan_lsq(model, target, OPTS)
    assert p.bars_jammed == ["patch_01_a", "patch_03_a"] and p.predicted.p95_m < 1e-5
    (step,) = p.bar_steps
    assert step["bars"] == ["patch_01_a", "patch_03_a"] and step["patches"] == [0, 2]
    assert step["bar"] == "patch_01_a + patch_03_a" and step["gain_m"] > 1e-3
    assert "per-bar search jammed 2 bars: patch_01_a + patch_03_a" in p.message
    single = plan_lsq(model, target, replace(OPTS, bar_search_mirror=False))
    assert single.bars_jammed == [] and single.predicted.p95_m > 1e-3


def test_a_target_that_needs_one_bar_jammed_gets_exactly_that_bar():
    robot = Robot()
    model = robot.model()
    target = robot.target(Q, ["patch_03_b"])
    vented = plan_lsq(model, target, replace(OPTS, bar_search="uniform"))
    assert vented.predicted.p95_m > 1e-3  # the ripple: no stroke reproduces it
    robot.calls = 0
    p = plan_lsq(model, target, OPTS)
    assert p.bars_jammed == ["patch_03_b"]
    assert p.bar_pressure_pa[robot.bar_names.index("patch_03_b")] == -80e3
    assert np.count_nonzero(p.bar_pressure_pa) == 1
    assert p.predicted.p95_m < 1e-5  # jammed and re-solved: the exact answer
    np.testing.assert_allclose(p.joint_positions_m, Q, atol=1e-6)
    (step,) = p.bar_steps
    assert step["bar"] == "patch_03_b" and step["patch"] == 2
    assert step["p95_before_m"] == pytest.approx(vented.predicted.p95_m)
    assert step["p95_after_m"] == pytest.approx(p.predicted.p95_m)
    assert step["gain_m"] == pytest.approx(vented.predicted.p95_m - p.predicted.p95_m, rel=1e-6)
    s = p.bar_search
    assert s["p95_start_m"] == pytest.approx(vented.predicted.p95_m) and s["p95_end_m"] == p.predicted.p95_m
    # the worst patch is patch 3 (index 2): its two bars are tried first, in round 1
    assert [t["bar"] for t in s["tried"] if t["round"] == 1][:2] == ["patch_03_a", "patch_03_b"]
    assert s["predictions"] <= OPTS.bar_search_budget and robot.calls == p.predictions
    assert "patch_03_b" in p.message and "per-bar search jammed 1 bar" in p.message
    d = json.loads(json.dumps(p.to_dict()))
    assert d["bars_jammed"] == ["patch_03_b"] and d["bar_steps"][0]["bar"] == "patch_03_b"


def test_a_target_no_bar_helps_is_planned_all_vented():
    robot = Robot()
    model = robot.model()
    p = plan_lsq(model, robot.target(Q), OPTS)
    assert p.bars_jammed == [] and not np.any(p.bar_pressure_pa)
    assert p.bar_steps == [] and p.predicted.p95_m < 1e-5
    s = p.bar_search
    assert s["rounds"] == 1 and len(s["tried"]) == 2 * min(4, OPTS.bar_search_patches)  # the worst patches' bars
    assert all(t["p95_m"] > p.predicted.p95_m + 1e-4 for t in s["tried"])  # every bar made it worse
    assert "lowers the p95 by more than" in s["stop"] and "jammed 0 bars" in p.message


def test_two_bars_are_jammed_one_at_a_time_each_with_its_gain():
    """Two patches off, one by twice the other: the p95 (the top 5% of the vertices, all on the
    worse patch) first drops by jamming that patch's bar, then the other's."""
    robot = Robot(amplitudes={"patch_04_b": RIPPLE / 2})
    model = robot.model()
    target = robot.target(Q, ["patch_01_a", "patch_04_b"])
    p = plan_lsq(model, target, OPTS)
    assert p.bars_jammed == ["patch_01_a", "patch_04_b"]
    first, second = p.bar_steps
    assert [first["bar"], second["bar"]] == ["patch_01_a", "patch_04_b"]
    assert first["p95_after_m"] == pytest.approx(second["p95_before_m"])
    assert first["gain_m"] > 1e-3 and second["gain_m"] > 1e-3
    assert p.predicted.p95_m < 1e-5


def test_two_patches_equally_off_need_both_bars_and_greedy_p95_sees_neither():
    """The limit of scoring by the p95: with two patches (half the skin) equally off, one bar
    alone leaves the p95 where it was, so the greedy search keeps neither."""
    robot = Robot()
    p = plan_lsq(robot.model(), robot.target(Q, ["patch_01_a", "patch_04_b"]), OPTS)
    assert p.bars_jammed == [] and p.predicted.p95_m > 1e-3


def test_a_gain_below_the_threshold_keeps_the_bar_vented():
    min_gain = OPTS.bar_search_min_gain_m
    robot = Robot(amplitude=0.5 * min_gain)  # jamming moves the skin by about half the threshold
    model = robot.model()
    target = robot.target(Q, ["patch_02_a"])
    kept = plan_lsq(model, target, replace(OPTS, bar_search_min_gain_m=1e-9))
    assert kept.bars_jammed == ["patch_02_a"] and 0 < kept.bar_steps[0]["gain_m"] < min_gain
    refused = plan_lsq(model, target, OPTS)
    assert refused.bars_jammed == [] and refused.bar_search["rounds"] == 1


def test_bar_search_respects_its_prediction_budget_and_patch_count():
    robot = Robot()
    model = robot.model()
    robot = Robot(amplitudes={"patch_04_b": RIPPLE / 2})
    model = robot.model()
    target = robot.target(Q, ["patch_01_a", "patch_04_b"])
    corr = _Correspondences(target)
    p0 = np.zeros(len(robot.bar_names))
    # resolve 1: 1 control + 2 per bar; a budget of 4 tries the control and one bar only
    o = replace(OPTS, bar_search_budget=4, bar_search_patches=1)
    robot.calls = 0
    found = search_bars(model, Q, p0, corr, o)
    assert found.predictions == robot.calls <= 4
    assert found.summary["stop"].startswith("prediction budget")
    assert len(found.summary["tried"]) == 1
    # the patches are ranked by their residual: with one patch per round, its two bars only
    o = replace(OPTS, bar_search_patches=1)
    found = search_bars(model, Q, p0, corr, o)
    res = patch_residuals(model, skin_error(robot.predict(Q, p0), corr.surface).distance_m)
    worst = int(np.nanargmax(res))
    assert {t["patch"] for t in found.summary["tried"] if t["round"] == 1} == {worst}
    assert sorted(s["bar"] for s in found.steps) == ["patch_01_a", "patch_04_b"]


def test_uniform_mode_is_the_old_planner_and_jamming_blind_models_are_reported():
    robot = Robot()
    model = robot.model()
    target = robot.target(Q, ["patch_03_b"])
    uniform = plan_lsq(model, target, replace(OPTS, bar_search="uniform", bar_candidates=("vented", "jammed")))
    assert uniform.bar_search == {} and uniform.bar_steps == []
    assert {k for k, _ in uniform.candidates} == {"vented", "jammed"}
    assert uniform.bars_jammed in ([], list(robot.bar_names))
    with pytest.raises(ValueError, match="unknown bar_search"):
        plan_lsq(model, target, replace(OPTS, bar_search="exhaustive"))
    # a model whose prediction ignores the bars (the Laplacian level): nothing jammed, and said why
    blind = robot.model()
    blind.predict = lambda q, p: robot.rest + robot.A @ np.asarray(q, float)
    p = plan_lsq(blind, target, OPTS)
    assert p.bars_jammed == [] and "jamming does not change the synthetic prediction" in p.bar_search["stop"]


def test_bars_are_measured_against_the_joints_re_solved_without_a_bar():
    """From joints 1 mm off an all-vented target's answer, re-solving them alone removes the
    error: no bar is credited with that, and the re-solved joints are the result."""
    robot = Robot()
    model = robot.model()
    corr = _Correspondences(robot.target(Q))
    found = search_bars(model, Q + 0.001, np.zeros(len(robot.bar_names)), corr, OPTS)
    assert found.steps == [] and not np.any(found.pressure_pa)
    s = found.summary
    assert s["p95_start_m"] > 5e-4 and s["p95_start_resolved_m"] < 1e-5 and s["p95_end_m"] < 1e-5
    assert "re-solved without a new bar kept" in s["stop"]
    np.testing.assert_allclose(found.q, Q, atol=1e-6)


def test_predictions_without_an_equilibrium_are_skipped_not_planned_on():
    """ShapeModel.predict raises RuntimeError where the predictor reaches no equilibrium: a bar
    whose prediction fails is recorded as failed and passed over; a plan none of whose
    candidates has a prediction is refused with the reason."""
    robot = Robot()
    model = robot.model()
    bad = robot.bar_names.index("patch_03_a")

    def predict(q, p):
        if p[bad] < 0:
            raise RuntimeError("predictor (synthetic) did not reach an equilibrium: folded hinge")
        return robot.predict(q, p)

    model.predict = predict
    p = plan_lsq(model, robot.target(Q, ["patch_03_b"]), OPTS)
    assert p.bars_jammed == ["patch_03_b"]
    (failed,) = [c for c in p.bar_search["tried"] if "failed" in c]
    assert failed["bar"] == "patch_03_a" and "folded hinge" in failed["failed"]
    assert json.loads(json.dumps(p.to_dict()))["bar_search"]["tried"]

    def never(q, p):
        raise RuntimeError("predictor (synthetic) did not reach an equilibrium: start folds a hinge")

    model.predict = never
    with pytest.raises(RuntimeError, match="no candidate plan reached an equilibrium.*start folds a hinge"):
        plan_lsq(model, robot.target(Q), OPTS)


def test_a_watched_model_plans_the_same_and_stops_at_the_prediction_asked():
    from mannequin.planning import PlanCancelled, watched

    robot = Robot()
    model = robot.model()
    target = robot.target(Q, ["patch_03_b"])
    plain = plan_lsq(model, target, OPTS)
    seen = []
    same = plan_lsq(watched(model, lambda: False, seen.append), target, OPTS)
    np.testing.assert_array_equal(same.joint_positions_m, plain.joint_positions_m)
    assert same.bars_jammed == plain.bars_jammed and seen == list(range(1, plain.predictions + 1))
    # asked to stop after its 3rd prediction: the 4th is never made
    robot.calls, count = 0, []
    with pytest.raises(PlanCancelled, match="cancelled after 3 predictions"):
        plan_lsq(watched(model, lambda: len(count) >= 3, count.append), target, OPTS)
    assert robot.calls == 3 and count == [1, 2, 3]


def test_on_a_laplacian_plan_the_bars_are_searched_on_the_shell():
    """The planner refines at a level blind to the bars (the Laplacian: here the linear skin);
    with shell steps on, the per-bar search runs on the shell (``ShapeModel.tangent``: the
    synthetic robot with its bars, Jacobian exact), finds the one bar the target needs and
    the plan reports the shell's level. Without shell steps the blind level jams nothing."""
    robot = Robot()
    blind = replace(robot.model(), predict=lambda q, p: robot.rest + robot.A @ np.asarray(q, float))
    blind = replace(blind, fidelity="laplacian")

    def tangent(q, p, jacobian=True):
        return robot.predict(q, p), (robot.A if jacobian else None)

    model = replace(blind, tangent=tangent, tangent_fidelity="shell")
    target = robot.target(Q, ["patch_03_b"])
    o = replace(OPTS, shell_steps=2)
    p = plan_lsq(model, target, o)
    assert p.fidelity == "shell" and p.bars_jammed == ["patch_03_b"]
    assert p.predicted.p95_m < 1e-5
    np.testing.assert_allclose(p.joint_positions_m, Q, atol=1e-6)
    assert "on the shell, per-bar search jammed 1 bar" in p.message
    assert p.bar_steps[0]["bar"] == "patch_03_b"
    plain = plan_lsq(blind, target, OPTS)
    assert plain.fidelity == "laplacian" and plain.bars_jammed == []


def test_a_shell_that_reaches_no_equilibrium_leaves_the_plan_as_it_was_and_says_so():
    """Step 5's failures: no shell state at the plan keeps the Laplacian plan, searches no bar
    and says both; no state for the jammed plan keeps the bar search's plan (its bar and its
    shell-predicted error) and says it was not refined again."""
    robot = Robot()
    blind = replace(
        robot.model(), predict=lambda q, p: robot.rest + robot.A @ np.asarray(q, float), fidelity="laplacian"
    )
    target = robot.target(Q, ["patch_03_b"])
    o = replace(OPTS, shell_steps=2)

    def never(q, p, jacobian=True):
        raise RuntimeError("predictor (shell) did not reach an equilibrium: test")

    p = plan_lsq(replace(blind, tangent=never, tangent_fidelity="shell"), target, o)
    assert p.fidelity == "laplacian" and p.bars_jammed == []
    assert "not refined on the shell (shell, bars not searched): predictor (shell) did not reach" in p.message

    def vented_only(q, p, jacobian=True):
        if jacobian and np.any(np.asarray(p) < 0):
            raise RuntimeError("predictor (shell) did not reach an equilibrium: jammed")
        return robot.predict(q, p), (robot.A if jacobian else None)

    p = plan_lsq(replace(blind, tangent=vented_only, tangent_fidelity="shell"), target, o)
    assert p.fidelity == "shell" and p.bars_jammed == ["patch_03_b"]
    assert "the jammed plan not refined again: predictor (shell) did not reach an equilibrium: jammed" in p.message
    np.testing.assert_allclose(p.skin_vertices_m, robot.predict(p.joint_positions_m, p.bar_pressure_pa))
    assert p.predicted.p95_m < 1e-5  # the search's own re-solve already reached the target
