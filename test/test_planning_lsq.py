"""Planner numbers on the physics predictor's stand-in scene (27 patches, 29 joints).

Targets are made by the predictor itself from known joint positions, so the exact answer is
known: a reachable target must be recovered (joint positions and ~0 predicted error), an
unreachable one must give a plan inside every limit.
"""

import re
from dataclasses import replace

import numpy as np
import pytest

from mannequin.geometry.skin import vertex_normals
from mannequin.physics.predictor import Predictor
from mannequin.planning import (
    LsqOptions,
    ShapeModel,
    bar_patches,
    from_predictor,
    per_patch_commands,
    plan,
    plan_lsq,
    plan_per_patch,
    polish,
    skin_error,
    target_from_mesh,
)
from mannequin.planning.planner import _Correspondences, _Poser, moved_target
from mannequin.registration.metrics import TargetSurface

FAST = LsqOptions(bar_candidates=("vented",))


@pytest.fixture(scope="module")
def model():
    # Coarse mesh (945 skin vertices) keeps the module fast; 'laplacian' (ASAP-rotated) is the
    # nonlinear predictor the plan is refined with, the plain Laplacian is the linear response.
    return from_predictor(Predictor.from_params({"scene": "shoulder_like", "resolution_m": 0.02}), fidelity="laplacian")


def _q(model, seed):
    rng = np.random.default_rng(seed)
    a = 27
    return np.r_[rng.uniform(0.002, 0.018, a), rng.uniform(0.005, 0.065, model.n_joints - a)]


def _target(model, q):
    return target_from_mesh(model.predict(q, np.zeros(len(model.bar_names))), model.faces, "synthetic")


def test_model_matches_the_predictor_layout(model):
    assert model.n_joints == 29 and model.joint_names[0] == "patch_01" and model.joint_names[-1] == "platform_right"
    np.testing.assert_allclose(model.lower_m, [0.0] * 27 + [0.0] * 2)
    np.testing.assert_allclose(model.upper_m, [0.020] * 27 + [0.070] * 2)
    assert bar_patches(model).tolist() == list(range(27))  # one bar per patch, from the scene's cells
    # the linear response is exact for the plain Laplacian: b + A q matches a finite difference
    q = _q(model, 0)
    pred = model.meta["predictor"]
    x = pred.solver.laplacian_surface(q, rotate=False)
    np.testing.assert_allclose(model.linear(q), x, atol=1e-9)


@pytest.mark.parametrize("seed", [1, 2])
def test_reachable_target_is_recovered_with_near_zero_error(model, seed):
    q_true = _q(model, seed)
    target = _target(model, q_true)
    # target pose fixed: the exact answer is found
    exact = plan_lsq(model, target, LsqOptions(bar_candidates=("vented",), align_rounds=0))
    assert np.max(np.abs(exact.joint_positions_m - q_true)) < 1e-4
    assert exact.predicted.p95_m < 2e-5
    # pose free (default): the rigid alignment may trade a few hundredths of a millimetre
    p = plan_lsq(model, target, FAST)
    assert np.max(np.abs(p.joint_positions_m - q_true)) < 5e-4  # < 0.5 mm on 20 mm strokes
    assert p.predicted.p95_m < 1e-4 and p.predicted.max_m < 3e-4
    assert p.predicted.mean_m <= p.predicted.p95_m <= p.predicted.max_m
    np.testing.assert_allclose(p.target_to_robot[:3, :3], np.eye(3), atol=2e-3)  # barely moved


def test_the_robust_pose_ignores_a_part_the_skin_cannot_reach_as_the_evaluator_does(model):
    """A skin that is the target moved rigidly, except a 15 mm bump on 10% of it (a part the
    robot cannot reach): least squares tilts the pose towards the bump, the robust pose (the
    scan evaluator's registration) recovers the rigid motion, so the plan is judged where its
    scan will be."""
    from scipy.spatial.transform import Rotation

    target = _target(model, _q(model, 3))
    T_true = np.eye(4)
    T_true[:3, :3] = Rotation.from_rotvec([0.02, -0.03, 0.01]).as_matrix()
    T_true[:3, 3] = [0.004, -0.003, 0.005]
    skin = moved_target(target, T_true).vertices
    n = vertex_normals(skin, model.faces)
    bump = skin[:, 1] > np.quantile(skin[:, 1], 0.9)
    skin[bump] += 0.015 * n[bump]
    errors = {}
    for how in ("least_squares", "robust"):
        _, T = _Poser(target, replace(FAST, align_pose=how))(target, np.eye(4), skin)
        moved = target.vertices @ T[:3, :3].T + T[:3, 3]
        truth = target.vertices @ T_true[:3, :3].T + T_true[:3, 3]
        errors[how] = float(np.abs(moved - truth).max())
    assert errors["robust"] < 5e-4 and errors["least_squares"] > 10 * errors["robust"], errors


def test_refinement_corrects_the_linearisation_error(model):
    """Without refinement the plan is optimal for the plain Laplacian only; the defect
    correction against the nonlinear predictor must cut the predicted error a lot."""
    target = _target(model, _q(model, 3))
    coarse = plan_lsq(model, target, LsqOptions(bar_candidates=("vented",), refine_iterations=0, align_rounds=0))
    fine = plan_lsq(model, target, LsqOptions(bar_candidates=("vented",), align_rounds=0))
    assert coarse.predicted.p95_m > 5 * fine.predicted.p95_m
    # 3 refine predictions + the per-patch seed; the polish and the per-bar search add their
    # trials (none without a refine)
    assert coarse.predictions == 1 + 1 and "0 polish steps" in coarse.message and coarse.bar_search == {}
    assert (
        plan_lsq(
            model, target, LsqOptions(bar_candidates=("vented",), align_rounds=0, polish_steps=0, bar_search="uniform")
        ).predictions
        == 3 + 1
    )
    assert fine.predictions >= 3 + 1


def test_unreachable_target_gives_a_plan_inside_every_limit(model):
    q_far = np.r_[np.full(27, 0.035), np.full(2, 0.10)]  # beyond 20 mm strokes and 70 mm platforms
    target = target_from_mesh(model.linear(q_far), model.faces, "beyond limits")
    p = plan_lsq(model, target, FAST)
    q = p.joint_positions_m
    assert np.all(q >= model.lower_m) and np.all(q <= model.upper_m)
    model.check_joints(q)
    # pushing everything outward beyond the range: most strokes saturate at the top
    assert np.mean(q[:27] > 0.0195) > 0.5
    assert p.predicted.max_m > 0.005  # and the plan says it cannot get there


def test_lsq_predicts_lower_error_than_the_papers_per_patch_method(model):
    for seed in (4, 5):
        target = _target(model, _q(model, seed))
        ours, paper = plan(model, target, "lsq", FAST), plan(model, target, "per_patch")
        assert ours.predicted.p95_m < paper.predicted.p95_m
        assert ours.predicted.mean_m < paper.predicted.mean_m


def test_per_patch_stroke_is_the_centroid_offset_along_the_push_direction(model):
    """Eq. 11: one actuator (neck, no platform) pushed 10 mm; the skin over it moves with it,
    so d = (q_bar - p_bar) . t recovers 10 mm there and ~0 elsewhere."""
    q = np.zeros(model.n_joints)
    neck = int(np.flatnonzero(model.platform_of_actuator < 0)[0])
    q[neck] = 0.010
    d = per_patch_commands(model, target_from_mesh(model.linear(q), model.faces, "one patch"))
    assert d[neck] == pytest.approx(0.010, abs=1.5e-3)
    others = np.delete(d[:27], neck)
    assert np.max(others) < 2e-3


def test_linear_only_model_plans_without_a_predictor(model):
    lin = ShapeModel(
        model.joint_names, model.bar_names, model.lower_m, model.upper_m, model.A, model.b, model.faces, predict=None
    )
    q_true = _q(model, 6)
    p = plan_lsq(lin, target_from_mesh(lin.linear(q_true), lin.faces, "linear"), FAST)
    assert p.fidelity == "linear" and "no predictor" in p.message
    assert np.max(np.abs(p.joint_positions_m - q_true)) < 1e-4


def test_bar_candidates_choose_the_lower_predicted_error(model):
    """Every uniform bar configuration is planned; the reported one has the lowest p95."""
    p = plan_lsq(model, _target(model, _q(model, 7)), LsqOptions(bar_candidates=("vented", "jammed")))
    labels = {k: v for k, v in p.candidates if "per-patch" not in k}
    assert set(labels) == {"vented", "jammed"} and len(p.candidates) == 4  # + the per-patch seed of each
    # the polish starts from the best candidate and keeps only steps that lower the p95
    assert p.predicted.p95_m <= min(v for _, v in p.candidates)
    unpolished = plan_lsq(
        model, _target(model, _q(model, 7)), LsqOptions(bar_candidates=("vented", "jammed"), polish_steps=0)
    )
    assert unpolished.predicted.p95_m == pytest.approx(min(v for _, v in unpolished.candidates))


def test_polish_improves_on_the_per_patch_plan_where_it_is_not_optimal(model):
    """A reachable target made from known joints, pose fixed: the per-patch rule (eq. 11, one
    centroid per patch, blind to the skin coupling neighbouring patches) misses it by
    millimetres, so descent steps exist. With the lsq's own solve switched off
    (icp_iterations=0: its candidate is the rest skin) the per-patch plan is the best
    candidate and is kept as is without the polish (a tie with plan_per_patch). The polish
    must predict strictly lower; and as Gauss-Newton on a zero-residual problem converges,
    it must get close to the known joints."""
    q_true = _q(model, 10)
    target = _target(model, q_true)
    paper = plan_per_patch(model, target, align=False)
    assert paper.predicted.p95_m > 1e-3  # the per-patch plan is not optimal here
    o = LsqOptions(bar_candidates=("vented",), icp_iterations=0, align_rounds=0)
    kept = plan_lsq(model, target, replace(o, polish_steps=0))
    assert "per-patch plan predicted lower: kept" in kept.message
    assert kept.predicted.p95_m == paper.predicted.p95_m
    ours = plan_lsq(model, target, o)
    assert ours.predicted.p95_m < paper.predicted.p95_m
    assert ours.predicted.p95_m < 0.01 * paper.predicted.p95_m
    assert np.max(np.abs(ours.joint_positions_m - q_true)) < 2e-4  # < 0.2 mm on 20 mm strokes
    model.check_joints(ours.joint_positions_m)


def test_polish_never_raises_the_predicted_p95_and_refuses_a_linear_model(model):
    """Every step is accepted only if the p95 drops: from any start (here the rest skin and
    the per-patch plan) the polished p95 is at most the start's; a model without a predictor
    has nothing to polish with."""
    target = _target(model, _q(model, 11))
    corr = _Correspondences(target)
    p = np.zeros(len(model.bar_names))
    o = LsqOptions(polish_steps=1, polish_coordinate_steps_m=())
    for q0 in (np.zeros(model.n_joints), per_patch_commands(model, target)):
        e0 = skin_error(model.predict(q0, p), corr.surface, model.region)
        q, x, e, n, steps = polish(model, q0, p, corr, o)
        assert e.p95_m <= e0.p95_m and steps in (0, 1) and n >= 1
        assert (steps == 1) == (e.p95_m < e0.p95_m)
        np.testing.assert_allclose(x, model.predict(q, p))  # the returned skin is the plan's prediction
    lin = ShapeModel(
        model.joint_names, model.bar_names, model.lower_m, model.upper_m, model.A, model.b, model.faces, predict=None
    )
    with pytest.raises(ValueError, match="needs a predictor"):
        polish(lin, np.zeros(model.n_joints), p, corr)


def test_skin_error_regions_partition_the_vertices(model):
    x = model.b
    region = np.where(np.arange(len(x)) % 2 == 0, "chest", "back")
    # the skin offset 1 mm along its normals: every vertex is ~1 mm from it
    surface = TargetSurface(model.b + 0.001 * vertex_normals(model.b, model.faces), model.faces)
    e = skin_error(x, surface, region)
    assert set(e.regions) == {"chest", "back"}
    assert e.regions["chest"].count + e.regions["back"].count == len(x)
    assert e.mean_m == pytest.approx(0.001, rel=0.05)


def test_unknown_method_and_bad_joints_are_refused(model):
    target = _target(model, _q(model, 8))
    with pytest.raises(ValueError, match="unknown planning method"):
        plan(model, target, "magic")
    with pytest.raises(ValueError, match="outside the limits: patch_01"):
        model.check_joints(np.r_[0.03, np.zeros(28)])


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("icp_iterations", -1, "icp_iterations must be an integer >= 0"),
        ("polish_steps", 1.5, "polish_steps must be an integer"),
        ("huber_m", 0.0, "huber_m must be > 0"),
        ("regularisation", float("nan"), "regularisation must be finite"),
        ("bar_candidates", ("half",), "subset of vented, jammed"),
        ("bar_search", "exhaustive", "unknown bar_search 'exhaustive'"),
        ("bar_search_rank", "max", "unknown bar_search_rank"),
        ("bar_search_pressure_pa", 1000.0, "vacuum"),
        ("align_pose", "ransac", "unknown align_pose 'ransac'"),
    ],
)
def test_options_out_of_range_are_refused_by_name(field, value, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        LsqOptions(**{field: value})


def _with_tangent(model, h=1e-4):
    """The stand-in's nonlinear (ASAP-rotated) prediction as the 'shell', with its Jacobian by
    one-sided differences: a tangent whose linearisation is exact to O(h)."""

    def tangent(q, p, jacobian=True):
        x = model.predict(q, p)
        if not jacobian:
            return x, None
        cols = []
        for j in range(model.n_joints):
            s = h if q[j] + h <= model.upper_m[j] else -h
            dq = np.zeros(model.n_joints)
            dq[j] = s
            cols.append((model.predict(q + dq, p) - x) / s)
        return x, np.stack(cols, axis=-1)

    return replace(model, tangent=tangent, tangent_fidelity="asap")


def test_shell_steps_reach_a_reachable_target_with_the_tangent_and_keep_only_what_lowers_the_p95(model):
    """Step 5 is Gauss-Newton with the model's own Jacobian: from the per-patch plan (millimetres
    off) a reachable target made from known joints is reached in a few steps (p95 < 1% of the
    start's, joints within 0.2 mm), inside the limits, each kept step lowering the p95. A
    tangent with no equilibrium at any trial leaves the start as it is and says why."""
    from mannequin.planning.planner import refine_on_shell

    m = _with_tangent(model)
    q_true = _q(model, 12)
    target = _target(model, q_true)
    corr = _Correspondences(target)
    p = np.zeros(len(model.bar_names))
    q0 = per_patch_commands(model, target)
    o = LsqOptions(shell_steps=8, shell_step_m=0.01)
    r = refine_on_shell(m, q0, p, corr, o)
    assert r.p95_start_m > 1e-3 and r.accepted >= 1
    assert r.error.p95_m < 0.01 * r.p95_start_m
    assert np.max(np.abs(r.q - q_true)) < 2e-4
    model.check_joints(r.q)
    np.testing.assert_allclose(r.skin_m, model.predict(r.q, p))

    calls = []

    def no_equilibrium(q, pp, jacobian=True):
        calls.append(1)
        if len(calls) > 1:
            raise RuntimeError("predictor (asap) did not reach an equilibrium: test")
        return m.tangent(q, pp, jacobian)

    stuck = refine_on_shell(replace(m, tangent=no_equilibrium), q0, p, corr, replace(o, shell_steps=2))
    assert stuck.accepted == 0 and np.array_equal(stuck.q, model.clip(q0))
    assert stuck.failures and "did not reach an equilibrium" in stuck.failures[0]
    with pytest.raises(ValueError, match="tangent"):
        refine_on_shell(model, q0, p, corr, o)


def test_a_plan_with_shell_steps_reports_the_shells_level_and_error(model):
    """plan_lsq with ``shell_steps``: the plan's prediction is the tangent's level, lower than
    the plan without them (a plan of the linear response alone leaves descent), and the message
    says what the steps bought."""
    m = _with_tangent(model)
    target = _target(model, _q(model, 13))
    # no defect correction: the plan is the linear response's, millimetres off the nonlinear skin
    o = replace(FAST, polish_steps=0, bar_search="uniform", per_patch_candidate=False, refine_iterations=0)
    base = plan_lsq(m, target, o)
    refined = plan_lsq(m, target, replace(o, shell_steps=2))
    assert base.fidelity == "laplacian" and refined.fidelity == "asap"
    assert refined.predicted.p95_m < 0.5 * base.predicted.p95_m
    assert "refined on the shell (asap)" in refined.message
    assert refined.stage_times_s["shell"] > 0
    np.testing.assert_allclose(
        refined.skin_vertices_m, model.predict(refined.joint_positions_m, refined.bar_pressure_pa)
    )
