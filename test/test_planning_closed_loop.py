"""The closed loop (mannequin.planning.closed_loop) without ROS: measuring the skin from a scan,
Broyden's update, the stop rules, and the loop against a deliberately mis-modelled simulated
robot (the planner's model with every actuator mount 2 mm off along its push direction and
tilted by 2 degrees), scanned and evaluated as on the mock hardware."""

import math

import numpy as np
import pytest

from mannequin.planning.closed_loop import (
    ClosedLoop,
    LoopOptions,
    Observation,
    measure_skin,
    run,
    weighted_percentile,
)
from mannequin.planning.targets import Target

# ----------------------------------------------------------------------------- small synthetic pieces


def _sphere(n_sub=3, r=0.1):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=n_sub, radius=r)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_measure_skin_recovers_a_normal_offset_and_leaves_holes_unmeasured():
    """A sphere of 100 mm scanned 3 mm outside its belief (r = 103 mm): every vertex the scan
    covers measures 3 mm along its normal, to 0.15 mm (the plane through 8 points of a cloud
    spaced ~2.6 mm on a 103 mm sphere lies up to ~0.1 mm inside it); vertices under a hole
    stay at the belief, unmeasured."""
    import trimesh

    v, f = _sphere()
    truth = trimesh.creation.icosphere(subdivisions=5, radius=0.103)
    scan, _ = trimesh.sample.sample_surface_even(truth, 20000, seed=1)
    hole = np.array([0.0, 0.0, 0.103])
    scan = scan[np.linalg.norm(scan - hole, axis=1) > 0.03]
    skin, ok, d = measure_skin(v, f, scan, LoopOptions())
    under_hole = np.linalg.norm(v / 0.1 * 0.103 - hole, axis=1) < 0.02
    assert ok[~under_hole].mean() > 0.97 and not ok[under_hole].any()
    np.testing.assert_allclose(np.abs(d[ok]), 0.003, atol=1.5e-4)
    np.testing.assert_allclose(np.linalg.norm(skin[ok], axis=1), 0.103, atol=1.5e-4)
    np.testing.assert_array_equal(skin[~ok], v[~ok])


def test_weighted_percentile_follows_the_weights():
    v = np.arange(1.0, 101.0)
    assert weighted_percentile(v, np.ones(100), 95.0) == 95.0
    w = np.ones(100)
    w[-1] = 100.0  # the largest value holds half the weight
    assert weighted_percentile(v, w, 95.0) == 100.0 and weighted_percentile(v, w, 40.0) == 80.0


def test_loop_options_check_and_read_node_parameters():
    o = LoopOptions.from_params(
        {"loop.max_rounds": 3, "loop.tolerance_m": 0.002, "loop.jacobian": "fem_pass", "planner.icp_iterations": 9}
    )
    assert (o.max_rounds, o.tolerance_m, o.jacobian) == (3, 0.002, "fem_pass")
    for bad in (
        {"max_rounds": 0},
        {"max_step_m": 0.0},
        {"gain": 1.5},
        {"jacobian": "fem"},
        {"jacobian": "tangent", "jacobian_fidelity": "laplacian"},
        {"correct_on": "points"},
        {"tolerance_m": math.nan},
        {"patience": 0},
    ):
        with pytest.raises(ValueError):
            LoopOptions(**bad)


def test_tangent_jacobian_moves_every_rod_with_its_joint_and_is_what_the_loop_corrects_with(model):
    """``jacobian: tangent``: the shell linearised at the plan's state. The rods are held, so
    column j moves actuator i's rod nodes by exactly ``scene.joint_matrix()[i, :, j]`` and the
    clamped border by nothing; the loop's first correction is solved with it."""
    q = np.r_[np.full(27, 0.008), 0.02, 0.03]
    pl = _plan_at(model, q)
    target = Target(pl.skin_vertices_m, model.faces, "own skin")
    loop = ClosedLoop(model, pl, target, LoopOptions(jacobian="tangent", max_rounds=2, tolerance_m=0.0))
    loop.observe(q, _dense_scan(pl.skin_vertices_m, model.faces), 0.005)
    pred = model.meta["predictor"]
    expect, prediction = pred.tangent_response(q, pl.bar_pressure_pa, fidelity="fem_pass")
    loop.propose()
    assert loop.jacobian_source == "shell tangent (fem_pass)"
    np.testing.assert_allclose(loop.A, expect.reshape(model.A.shape))
    sc = pred.solver.scene
    jm = sc.joint_matrix()
    for i, rods in enumerate(sc.rod_nodes):
        np.testing.assert_allclose(loop.A[rods], np.broadcast_to(jm[i], (len(rods), *jm[i].shape)), atol=1e-9)
    np.testing.assert_allclose(loop.A[np.asarray(sc.fixed_nodes)], 0.0, atol=1e-12)
    # the patches bend: off the rods the shell's response is not the Laplacian's
    assert np.abs(loop.A - model.A).max() > 0.1 * np.abs(model.A).max()


def test_tangent_jacobian_without_a_shell_keeps_the_linear_response_and_says_why(model):
    from dataclasses import replace

    bare = replace(model, meta={})
    q = np.r_[np.full(27, 0.008), 0.02, 0.03]
    pl = _plan_at(bare, q)
    loop = ClosedLoop(bare, pl, Target(pl.skin_vertices_m, bare.faces, "own"), LoopOptions(jacobian="tangent"))
    loop.observe(q, _dense_scan(pl.skin_vertices_m, bare.faces), 0.005)
    loop.propose()
    np.testing.assert_array_equal(loop.A, bare.A)
    assert loop.jacobian_source.startswith("linear response (no shell tangent: ")


def test_the_scan_points_correction_solves_on_a_model_of_those_points(model, monkeypatch):
    """correct_on scan: the bounded least squares runs on a model whose rows are the scan's points
    (A and b), with no skin faces, regions or patches left over from the skin's vertices."""
    from mannequin.planning import planner

    q = np.r_[np.full(27, 0.008), 0.02, 0.03]
    pl = _plan_at(model, q)
    scan = _dense_scan(pl.skin_vertices_m, model.faces)
    seen, solve = [], planner.solve_linear

    def spy(local, *args, **kwargs):
        seen.append(local)
        return solve(local, *args, **kwargs)

    monkeypatch.setattr(planner, "solve_linear", spy)
    loop = ClosedLoop(
        model, pl, Target(pl.skin_vertices_m + 0.002, model.faces, "own, 2 mm off"), LoopOptions(jacobian="linear")
    )
    loop.observe(q, scan, 0.005)
    loop.propose()
    assert seen
    for local in seen:
        assert local.A.shape[0] == len(local.b) != model.n_vertices
        assert len(local.faces) == 0 and local.region is None and local.patch_of_vertex is None


def test_a_tangent_that_is_not_finite_keeps_the_linear_response_and_says_why(model, monkeypatch):
    """A shell tangent with a NaN (a singular stiffness at the plan's state) is not used: the
    loop corrects with the linear response, names why, and its next commands are finite."""
    q = np.r_[np.full(27, 0.008), 0.02, 0.03]
    pl = _plan_at(model, q)
    pred = model.meta["predictor"]

    def broken(joint_positions_m, bar_pressure_pa=None, fidelity="coupled", follow=False):
        from types import SimpleNamespace

        A = np.ones((model.A.size // model.A.shape[-1], model.A.shape[-1]))
        A[0, 0] = np.nan
        return A, SimpleNamespace(converged=True, skin_vertices=pl.skin_vertices_m, reason="")

    monkeypatch.setattr(pred, "tangent_response", broken)
    loop = ClosedLoop(model, pl, Target(pl.skin_vertices_m, model.faces, "own"), LoopOptions(jacobian="tangent"))
    loop.observe(q, _dense_scan(pl.skin_vertices_m, model.faces), 0.005)
    proposal = loop.propose()
    np.testing.assert_array_equal(loop.A, model.A)
    assert loop.jacobian_source == "linear response (no shell tangent: the shell tangent (fem_pass) is not finite)"
    assert proposal.joint_positions_m is None or np.all(np.isfinite(proposal.joint_positions_m))


# ----------------------------------------------------------------------------- a linear robot


class _LinearRobot:
    """A robot whose skin is exactly x = b + A_true q (A_true: the model's A with every
    column scaled by 0.7 and joint 0's also by 0.5), seen by a dense noise-free scan."""

    def __init__(self, model):
        self.model = model
        self.A = model.A * 0.7
        self.A[:, :, 0] *= 0.5

    def skin(self, q):
        return self.model.b + self.A @ q


@pytest.fixture(scope="module")
def model():
    from mannequin.planning import robot_model

    return robot_model(fidelity="laplacian")


def _plan_at(model, q):
    """A Plan-like object: commands q, the model's linear skin, the identity target pose."""
    from types import SimpleNamespace

    from mannequin.planning import skin_error
    from mannequin.registration.metrics import TargetSurface

    x = model.linear(q)
    return SimpleNamespace(
        joint_positions_m=q,
        bar_pressure_pa=np.zeros(len(model.bar_names)),
        skin_vertices_m=x,
        target_to_robot=np.eye(4),
        predicted=skin_error(x, TargetSurface(x, model.faces)),
    )


def _dense_scan(x, faces, n=60000, seed=0):
    import trimesh

    pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(x, faces, process=False), n, seed=seed)
    return np.asarray(pts)


def test_broyden_update_meets_the_secant_equation_on_measured_vertices(model):
    """After two rounds on a linear robot, the corrected Jacobian maps the step taken onto the
    measured change of the skin (Broyden's secant condition) on the vertices measured in both
    rounds; the change along the normals is what a scan can measure, so that is compared."""
    from mannequin.geometry.skin import vertex_normals
    from mannequin.planning import target_from_mesh

    robot = _LinearRobot(model)
    q0 = model.clip(np.full(model.n_joints, 0.008))
    target = target_from_mesh(model.linear(model.clip(q0 + 0.003)), model.faces, "target")
    loop = ClosedLoop(
        model,
        _plan_at(model, q0),
        target,
        LoopOptions(max_rounds=3, tolerance_m=0.0, align_rounds=0, jacobian="linear"),
    )
    r1 = loop.observe(q0, _dense_scan(robot.skin(q0), model.faces), 0.01)
    prop = loop.propose()
    assert not prop.stop, prop.reason
    q1 = prop.joint_positions_m
    assert np.all(q1 >= model.lower_m) and np.all(q1 <= model.upper_m)
    assert np.max(np.abs(q1 - q0)) <= loop.options.max_step_m + 1e-12
    r2 = loop.observe(q1, _dense_scan(robot.skin(q1), model.faces, seed=1), 0.005)
    assert r2.jacobian_change > 0 and r1.jacobian_change == 0
    m1, m2 = loop.measurements
    rows = m1.measured & m2.measured
    dq = q1 - q0
    secant = (loop.A @ dq) - (m2.skin_m - m1.skin_m)
    assert rows.mean() > 0.8 and np.abs(secant[rows]).max() < 1e-12
    n = vertex_normals(m2.skin_m, model.faces)
    # and the corrected Jacobian is closer to the true one along the step than the model's; not
    # equal to it: each scan is registered onto the belief (ICP), which takes the rigid part of
    # the difference between the rounds' skins away (the model's error along the step: ~0.3 of it)
    true = np.einsum("ij,ij->i", n, robot.A @ dq)
    before = np.einsum("ij,ij->i", n, model.A @ dq)
    after = np.einsum("ij,ij->i", n, loop.A @ dq)
    assert np.sqrt(np.mean((after - true)[rows] ** 2)) < 0.75 * np.sqrt(np.mean((before - true)[rows] ** 2))


def test_stop_rules_keep_the_best_round(model):
    """Patience: two rounds in a row without an improvement of min_improvement_m (0.3 mm) end
    the loop; the best round is the lowest p95 (round 2, lower by less than the threshold), and
    each correction starts from it; a round within the tolerance ends the loop at once."""
    from mannequin.planning import target_from_mesh

    robot = _LinearRobot(model)
    q0 = model.clip(np.full(model.n_joints, 0.008))
    target = target_from_mesh(model.linear(model.clip(q0 + 0.003)), model.faces, "target")
    p95 = iter([0.010, 0.0099, 0.0101, 0.0095])
    seen = []

    def trial(q, p):
        seen.append(q.copy())
        return Observation(_dense_scan(robot.skin(q), model.faces, seed=len(seen)), next(p95))

    loop, why = run(
        model, _plan_at(model, q0), target, trial, LoopOptions(max_rounds=6, tolerance_m=0.0, jacobian="linear")
    )
    assert [r.achieved_p95_m for r in loop.rounds] == [0.010, 0.0099, 0.0101]
    assert loop.best.index == 2 and "2 round(s) in a row" in why
    assert loop.radius_m == pytest.approx(LoopOptions().max_step_m / 4)  # halved after each failure
    # round 3 starts from round 2's commands (the best then), within half the first radius
    assert np.max(np.abs(seen[2] - seen[1])) <= LoopOptions().max_step_m / 2 + 1e-12
    assert np.max(np.abs(seen[1] - seen[0])) > LoopOptions().max_step_m / 2
    p95 = iter([0.003])
    loop, why = run(
        model, _plan_at(model, q0), target, trial, LoopOptions(max_rounds=6, tolerance_m=0.004, jacobian="linear")
    )
    assert len(loop.rounds) == 1 and "within the tolerance" in why


# ----------------------------------------------------------------------------- a mis-modelled robot


@pytest.fixture(scope="module")
def mis_modelled(model):
    """(robot, trial factory): the planner's model with every actuator mount 2 mm off along its
    push direction (random sign) and tilted by 2 degrees; scanned at 2 mm spacing with 0.1 mm
    noise, holes and a random pose, and evaluated by the product's registration."""
    from mannequin.config import node_parameters
    from mannequin.simulation.robot import Perturbation, SimulatedSkin

    params = node_parameters("deformation_predictor.yaml", "deformation_predictor")
    robot = SimulatedSkin(
        params,
        Perturbation(
            push_dir_sigma_rad=np.deg2rad(2.0), backlash_m=0.0, lambda_over_mu_scale=1.0, seed=3, mount_offset_m=0.002
        ),
        fidelity="laplacian",
    )
    return robot


def _trial(model, robot, target, log):
    from mannequin.registration import evaluate
    from mannequin.simulation.scanner import ScannerConfig, simulate_scan

    def trial(q, p):
        log.append(q.copy())
        v, f, _ = robot.skin(dict(zip(model.joint_names, q)), dict(zip(model.bar_names, p)))
        scan = simulate_scan(v, f, ScannerConfig(spacing_m=0.002, seed=len(log)))
        ev = evaluate(scan.points, target.vertices, target.faces)
        return Observation(ev.aligned_points, ev.metrics.scan_to_target.p95_m)

    return trial


@pytest.mark.parametrize("correct_on", ["scan", "vertices"])
def test_loop_cuts_the_error_of_a_mis_modelled_robot(model, mis_modelled, correct_on):
    """Target: the model's own skin at commands Q (planned p95 ~0). The mis-modelled robot
    misses it by its mount errors in the open loop (round 1); the loop must cut the achieved
    p95 by at least 30 %, with every round inside the joint limits and the trust region, and
    the kept round never worse than the first."""
    from mannequin.planning import LsqOptions, plan, target_from_mesh

    Q = np.r_[np.linspace(0.004, 0.016, 27), 0.015, 0.025]
    target = target_from_mesh(model.predict(Q, np.zeros(len(model.bar_names))), model.faces, "reachable")
    lsq = LsqOptions(bar_candidates=("vented",), align_rounds=1)
    pl = plan(model, target, "lsq", lsq)
    assert pl.predicted.p95_m < 1e-4
    log = []
    loop, why = run(
        model,
        pl,
        target,
        _trial(model, mis_modelled, target, log),
        # the robot is the Laplacian model mis-mounted: its Jacobian is the linear response
        LoopOptions(max_rounds=4, tolerance_m=0.0, correct_on=correct_on, jacobian="linear"),
        lsq,
    )
    open_loop, best = loop.rounds[0].achieved_p95_m, loop.best.achieved_p95_m
    print(
        f"open loop {open_loop * 1e3:.2f} mm -> best {best * 1e3:.2f} mm (round {loop.best.index}) "
        f"in {len(loop.rounds)} rounds: {why}"
    )
    assert open_loop > 1e-3  # the mount errors show: the model alone is not the robot
    assert best <= 0.7 * open_loop
    assert best <= min(r.achieved_p95_m for r in loop.rounds)
    for k, q in enumerate(log):
        assert np.all(q >= model.lower_m - 1e-12) and np.all(q <= model.upper_m + 1e-12), k
        if k:
            assert np.max(np.abs(q - log[k - 1])) <= 2 * LoopOptions().max_step_m + 1e-12
    np.testing.assert_array_equal(loop.rounds[0].joint_positions_m, pl.joint_positions_m)
    assert all(r.measured_fraction > 0.8 for r in loop.rounds)
