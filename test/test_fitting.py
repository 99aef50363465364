"""Scan -> body-model topology (mannequin.fitting.scan): derivatives, recovery of a known
population body from a simulated hand-held scan, the non-rigid refinement, the CLI, bad input."""

import json

import numpy as np
import pytest

from mannequin.cli.main import main
from mannequin.fitting import scan as F
from mannequin.geometry import body as B
from mannequin.geometry.measure import measure_all
from mannequin.geometry.skin import vertex_normals
from mannequin.registration import pose_error
from mannequin.registration.io import save_points_ply
from mannequin.simulation.scanner import ScannerConfig, simulate_scan

NOISE_M = 0.0005
SCANNER = ScannerConfig(spacing_m=0.003, noise_m=NOISE_M, hole_count=6, hole_radius_m=(0.01, 0.03), seed=5)


@pytest.fixture(scope="module")
def model():
    return B.BodyModel()


@pytest.fixture(scope="module")
def truth(model):
    sex, params = B.sample_population(4, seed=5)[3]
    return params, model.vertices(params)


def scan_of(vertices, faces, seed=1, outlier_fraction=0.02):
    """Simulated hand-held scan (random pose, noise, holes) plus uniform outliers around it."""
    s = simulate_scan(vertices, faces, SCANNER)
    rng = np.random.default_rng(seed)
    lo, hi = s.points.min(axis=0) - 0.05, s.points.max(axis=0) + 0.05
    out = rng.uniform(lo, hi, (int(outlier_fraction * len(s.points)), 3))
    return np.concatenate([s.points, out]), s.pose


def test_vertex_derivatives_match_the_model(model, truth):
    # analytic local-target deltas and one-sided macro differences against central
    # differences of BodyModel.vertices (the blend is linear between anchors)
    params, _ = truth
    theta = np.array([params.get(k, B.DEFAULTS[k]) for k in F.FIT_PARAMS])
    fixed = {k: v for k, v in params.items() if k not in F.FIT_PARAMS}
    prob = F._ParametricProblem(model, model.vertices(params)[:10], fixed, theta)
    d = prob._vertex_derivatives(theta)
    for k in range(len(theta)):
        h = 1e-5 if theta[k] + 1e-5 <= prob.hi[k] else -1e-5
        t = theta.copy()
        t[k] += h
        fd = (model.vertices(prob.params(t)) - model.vertices(prob.params(theta))) / h
        np.testing.assert_allclose(d[k], fd, atol=1e-6 * np.abs(fd).max() + 1e-12, err_msg=F.FIT_PARAMS[k])


def test_residual_and_jacobian(model, truth):
    params, v = truth
    faces = model.faces
    rng = np.random.default_rng(2)
    # points on the surface, moved 2 mm along the normals of their triangles' vertices
    tri = faces[rng.integers(0, len(faces), 300)]
    w = rng.dirichlet(np.ones(3), 300)
    on = np.einsum("ib,ibc->ic", w, v[tri])
    nrm = np.einsum("ib,ibc->ic", w, vertex_normals(v, faces)[tri])
    theta = np.array([params.get(k, B.DEFAULTS[k]) for k in F.FIT_PARAMS])
    fixed = {k: val for k, val in params.items() if k not in F.FIT_PARAMS}
    prob = F._ParametricProblem(model, on, fixed, theta)
    x = np.r_[theta, np.zeros(6)]
    # the true body, no pose change: the residuals of points on the surface vanish
    np.testing.assert_allclose(prob.fun(x)[:300], 0.0, atol=1e-6)
    prob = F._ParametricProblem(model, on + 0.002 * nrm / np.linalg.norm(nrm, axis=1, keepdims=True), fixed, theta)
    r = prob.fun(x)[:300]
    assert np.median(r) == pytest.approx(0.002, abs=2e-4)  # signed: outside is positive
    # Jacobian against finite differences of the residual (closest points recomputed; the
    # step 1e-4 is above the float32 noise of the closest-point queries; one-sided at a bound)
    J = prob.jac(x)
    lo, hi = np.r_[prob.lo, np.full(6, -np.inf)], np.r_[prob.hi, np.full(6, np.inf)]
    for k in [0, 3, 4, 6, 9] + list(range(len(theta), len(x))):
        h = 1e-4
        xp, xm = x.copy(), x.copy()
        xp[k] = min(x[k] + h, hi[k])
        xm[k] = max(x[k] - h, lo[k])
        fd = (prob.fun(xp) - prob.fun(xm)) / (xp[k] - xm[k])
        # a few points switch triangles within the step (edges): compare the bulk
        err = np.abs(fd - J[:, k])
        assert np.percentile(err, 90) <= 1e-2 * np.abs(fd).max(), F.FIT_PARAMS[k] if k < len(theta) else k


# --------------------------------------------------------------------------- a known body, via the CLI
@pytest.fixture(scope="module")
def cli_fit(model, truth, tmp_path_factory):
    params, v = truth
    points, pose = scan_of(v, model.faces)
    root = tmp_path_factory.mktemp("fit")
    scan_path = save_points_ply(root / "scan.ply", points)
    out = root / "fitted.ply"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["fit-scan", str(scan_path), "--out", str(out), "--json"])
    import trimesh

    fitted = trimesh.load(out, process=False)
    return rc, json.loads(buf.getvalue()), np.asarray(fitted.vertices), np.asarray(fitted.faces), pose


def test_cli_fit_recovers_the_body(model, truth, cli_fit):
    rc, doc, vf, ff, pose = cli_fit
    _, v = truth
    assert rc == 0 and doc["trusted"], doc["message"]
    np.testing.assert_array_equal(ff, model.faces)  # the body model's topology, vertex for vertex
    e = np.linalg.norm(vf - v, axis=1)
    # the truth is in the model's span and ~30k points with 0.5 mm noise constrain it: the
    # fit is far below the noise on average; the worst vertices are where holes and the cuts
    # leave the surface to the model (sliding along the surface is not seen by the data)
    assert e.mean() < 0.5e-3 and e.max() < 2.0e-3, (e.mean(), e.max())
    # scan -> mannequin_base: the inverse of the scanner's random pose, to the fit's accuracy
    angle, shift = pose_error(np.array(doc["transform"]), np.linalg.inv(pose), v.mean(axis=0))
    assert angle < 2e-3 and shift < 1e-3
    # residuals: |N(0, 0.5 mm)| has mean 0.8 sigma = 0.4 mm and p95 1.96 sigma = 0.98 mm;
    # the 2 % outliers (and the few within 5 mm of the skin) are not used
    res = doc["residuals"]
    assert 0.3e-3 < res["mean_m"] < 0.5e-3 and res["p95_m"] < 1.2e-3
    assert 0.9 < doc["inlier_fraction"] < 0.99


def test_cli_fit_measures_like_the_truth(model, truth, cli_fit):
    # measure_all's landmarks are discrete (axilla level in 1 cm steps, profile bins, a
    # three-segment shoulder fit), so a sub-millimetre change can move a measurement by
    # several mm; the tolerance is that resolution, measured here on the truth perturbed
    # by the fit's own RMS vertex error, plus 1 mm (1 deg for the slope)
    _, v = truth
    _, _, vf, _, _ = cli_fit
    faces = model.faces
    m_true, m_fit = measure_all((v, faces)), measure_all((vf, faces))
    rms = float(np.sqrt(np.mean(np.sum((vf - v) ** 2, axis=1)) / 3.0))
    rng = np.random.default_rng(0)
    jitter = {k: 0.0 for k in m_true}
    for _ in range(4):
        m = measure_all((v + rng.normal(0.0, rms, v.shape), faces))
        jitter = {k: max(jitter[k], abs(m[k] - m_true[k])) for k in m_true}
    for k in m_true:
        tol = (np.radians(1.0) if k == "shoulder_slope" else 1e-3) + 2.0 * jitter[k]
        assert abs(m_fit[k] - m_true[k]) <= tol, (k, m_fit[k] - m_true[k], tol)
    # the depth and the arm girth have no such landmark steps: within 1 mm outright
    for k in ("shoulder_thickness", "arm_circumference"):
        assert abs(m_fit[k] - m_true[k]) < 1e-3, k


# --------------------------------------------------------------------------- beyond the model's span
def test_refinement_follows_the_scan_beyond_the_model(model, truth):
    # an 8 mm bump (Gaussian, sigma 2.5 cm) on the left chest is no shape the model can make
    params, v0 = truth
    faces = model.faces
    front = v0[np.argmax(v0[:, 0])]
    c = v0[np.argmin(np.linalg.norm(v0 - (front + [0.0, 0.06, 0.0]), axis=1))]
    g = 0.008 * np.exp(-np.sum((v0 - c) ** 2, axis=1) / (2 * 0.025**2))
    v = v0 + g[:, None] * vertex_normals(v0, faces)
    points, _ = scan_of(v, faces, seed=3)
    r = F.fit_scan(points, model=model)
    assert r.trusted, r.message
    bump = g > 0.004
    e_par = np.linalg.norm(r.parametric_vertices_m - v, axis=1)
    e_ref = np.linalg.norm(r.vertices_m - v, axis=1)
    assert e_par[bump].max() > 5e-3  # the model cannot follow the bump ...
    assert e_ref[bump].max() < 3e-3  # ... the refined template can
    assert e_ref[~bump].mean() < e_par[~bump].mean() + 0.2e-3  # and keeps the rest
    assert r.residuals.p95_m < r.parametric_residuals.p95_m + 0.1e-3
    assert r.residuals.max_m < r.parametric_residuals.max_m


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "points, words",
    [
        (np.empty((0, 3)), "empty"),
        (np.full((500, 3), np.nan), "NaN"),
        (np.random.default_rng(0).normal(0.0, 0.1, (100, 3)), "at least 200"),
        (np.random.default_rng(0).normal(0.0, 0.1, (5000, 2)), r"\(N, 3\)"),
        (np.random.default_rng(0).normal(0.0, 300.0, (5000, 3)), "millimetres"),
        (np.random.default_rng(0).normal(0.0, 0.01, (5000, 3)), "too small for an upper body"),
    ],
)
def test_bad_scans(points, words):
    with pytest.raises(ValueError, match=words):
        F.fit_scan(points)


def test_bad_config_and_init(model):
    with pytest.raises(ValueError, match="loss"):
        F.FitConfig(loss="l2")
    with pytest.raises(ValueError, match="voxel_m"):
        F.FitConfig(voxel_m=0.0)
    for bad in ({"max_points": 10}, {"rounds": 0}, {"max_nfev": 0}, {"start_cells": ()}):
        with pytest.raises(ValueError, match="max_points >="):
            F.FitConfig(**bad)
    for bad in ({"refine_iterations": -1}, {"refine_weight": 0.0}, {"refine_min_points": 0.0}):
        with pytest.raises(ValueError, match="refine_iterations >= 0"):
            F.FitConfig(**bad)
    v = model.vertices({})
    with pytest.raises(ValueError, match="4x4"):
        F.fit_scan(v, init=np.eye(3), model=model)


def test_cli_bad_input(model, tmp_path, capsys):
    v = model.vertices({})
    mm = save_points_ply(tmp_path / "scan_mm.ply", v * 1000.0)  # the same body in millimetres
    assert main(["fit-scan", str(mm), "--out", str(tmp_path / "x.ply")]) == 2
    err = capsys.readouterr().err
    assert "mannequin fit-scan" in err and "millimetres" in err
    assert main(["fit-scan", str(tmp_path / "missing.ply")]) == 2
    assert "no such file" in capsys.readouterr().err


# --------------------------------------------------------------------------- a whole-body mesh, in millimetres
@pytest.fixture(scope="module")
def full_body_scan(model, truth, tmp_path_factory):
    """The truth as a coarse whole-body scan export: head, lower body and forearms closed
    around it (fitting.fullbody), ~16k vertices, 0.3 mm noise on the vertices, millimetres, Z up."""
    from mannequin.fitting.fullbody import full_body, to_scan_frame

    _, v = truth
    fv, ff = full_body(v, model.faces)
    fv = fv + np.random.default_rng(0).normal(0.0, 0.0003, len(fv))[:, None] * vertex_normals(fv, ff)
    import trimesh

    path = tmp_path_factory.mktemp("full") / "customer_mm.ply"
    trimesh.Trimesh(to_scan_frame(fv, units="mm", up="z"), ff, process=False).export(path)
    return path, len(fv)


@pytest.fixture(scope="module")
def full_body_fits(full_body_scan, tmp_path_factory):
    """(exit code, JSON, fitted vertices) of `mannequin fit-scan --units mm`, and a second
    run of the same file through the API."""
    import contextlib
    import io

    import trimesh

    path, _ = full_body_scan
    out = tmp_path_factory.mktemp("full_fit") / "fitted.ply"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["fit-scan", str(path), "--units", "mm", "--out", str(out), "--json"])
    second = F.fit_scan_file(path, units="mm")
    return rc, json.loads(buf.getvalue()), np.asarray(trimesh.load(out, process=False).vertices), second


def test_a_coarse_full_body_mesh_fits_within_1mm_on_the_imitated_region(model, truth, full_body_scan, full_body_fits):
    from mannequin.registration.metrics import TargetSurface

    params, v = truth
    _, n_vertices = full_body_scan
    rc, doc, vf, _ = full_body_fits
    assert 13000 < n_vertices < 18000  # a coarse export: vertices ~1-1.5 cm apart on the body
    assert rc == 0 and doc["trusted"], doc["message"]
    # the faces were sampled by area (2.5 mm), and the result says so
    scan = doc["scan"]
    assert scan["kind"] == "mesh" and scan["vertices"] == n_vertices and scan["units"] == "mm"
    assert scan["points"] > 10 * n_vertices and "sampled on the" in doc["message"]
    # the fitted mesh against the true surface, on the region the robot imitates (the
    # model's region: the head, legs and forearms of the scan are left out, not fitted)
    d = TargetSurface(v, model.faces).closest(vf)["distance"]
    assert np.percentile(d, 95) < 1e-3, np.percentile(d, 95)
    assert doc["region_residuals"]["p95_m"] < 1e-3 and doc["region_coverage"] > 0.95
    # sex from the fitted gender (the truth is on the female side of 0.5)
    assert params["gender"] >= 0.5 and doc["sex"] == "female" and doc["params"]["gender"] >= 0.5


def test_two_fit_scan_runs_on_the_same_scan_agree(full_body_fits):
    _, doc, _, second = full_body_fits
    for k in F.FIT_PARAMS:
        assert second.params[k] == pytest.approx(doc["params"][k], abs=1e-6), k
    np.testing.assert_allclose(second.transform, doc["transform"], atol=1e-6)
    assert second.trusted == doc["trusted"] and second.sex == doc["sex"] and second.template == doc["template"]
    assert second.region_residuals.p95_m == pytest.approx(doc["region_residuals"]["p95_m"], abs=1e-6)


def test_trust_is_judged_on_the_imitated_region(model, truth, full_body_scan):
    # the flag against the truth (a good fit) and against fits made wrong on purpose, on
    # the same whole-body scan: the body moved by 5 mm, another population body; the
    # head, legs and forearms (beyond the model's boundary) do not count either way
    from mannequin.registration.io import load_mesh

    _, v = truth
    path, _ = full_body_scan
    sv, sf = load_mesh(path, check=False)
    points = F.sample_mesh_surface(sv * 1e-3, sf, 0.0025)
    cfg = F.FitConfig()
    good = F.judge_region(v, model.faces, points, cfg)
    assert good[2] and good[0].p95_m < 1e-3 and good[1] > 0.99, good[3]
    assert good[0].count < 0.6 * len(points)  # most of a whole-body scan is not the region
    moved = F.judge_region(v + [0.005, 0.0, 0.0], model.faces, points, cfg)
    assert not moved[2] and moved[0].p95_m > 4e-3 and "imitated region" in moved[3]
    other = model.vertices(B.sample_population(12, seed=5)[1][1])
    other = other - other.mean(axis=0) + v.mean(axis=0)
    wrong = F.judge_region(other, model.faces, points, cfg)
    assert not wrong[2] and wrong[0].p95_m > cfg.trust_max_p95_m


def test_sex_follows_the_fitted_gender():
    assert F.sex_of({"gender": 0.82}) == "female" and F.sex_of({"gender": 0.49}) == "male"
    assert F.sex_of({"gender": 0.5}) == "female"


def test_units_and_up_axis_of_a_scan_file():
    from mannequin.fitting.fullbody import to_scan_frame

    p = np.random.default_rng(0).normal(size=(10, 3))
    for units in ("m", "mm"):
        for up in ("z", "y"):
            T = F.scan_to_base(units, up)
            np.testing.assert_allclose(to_scan_frame(p, units=units, up=up) @ T[:3, :3].T, p, atol=1e-12)
    # Y up: the file's y is the body's z (up), its x the body's y (left), its z the body's x (forward)
    np.testing.assert_allclose(F.scan_to_base("m", "y")[:3, :3] @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    assert np.linalg.det(F.scan_to_base("m", "y")[:3, :3]) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="units"):
        F.scan_to_base("cm", "z")
    with pytest.raises(ValueError, match="up"):
        F.scan_to_base("m", "x")


def test_cli_bad_units_are_refused_with_the_option_to_use(model, tmp_path, capsys):
    import trimesh

    v = model.vertices({})
    trimesh.Trimesh(v * 1000.0, model.faces, process=False).export(tmp_path / "mm.ply")
    assert main(["fit-scan", str(tmp_path / "mm.ply")]) == 2
    assert "--units mm" in capsys.readouterr().err
    trimesh.Trimesh(v, model.faces, process=False).export(tmp_path / "m.ply")
    assert main(["fit-scan", str(tmp_path / "m.ply"), "--units", "mm"]) == 2
    assert "--units m" in capsys.readouterr().err
