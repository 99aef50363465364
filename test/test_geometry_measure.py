"""Measurements: analytic shapes (cylinder, ellipse, slope), the body model, bad inputs."""

import numpy as np
import pytest
import trimesh

from mannequin.geometry import measure as M
from mannequin.geometry.body import BodyModel


def ramanujan(a, b):
    """Ramanujan's second approximation of the ellipse perimeter (rel. error ~1e-10 here)."""
    h = ((a - b) / (a + b)) ** 2
    return np.pi * (a + b) * (1 + 3 * h / (10 + np.sqrt(4 - 3 * h)))


@pytest.fixture(scope="module")
def model():
    return BodyModel()


@pytest.fixture(scope="module")
def base_body(model):
    return model.body({"gender": 0.5})


_BASE = {}


def _base_measurements(body):
    if "m" not in _BASE:
        _BASE["m"] = M.measure_all(body)
    return _BASE["m"]


def test_cylinder_girth():
    r = 0.06
    cyl = trimesh.creation.cylinder(radius=r, height=0.3, sections=512)
    loops = M.plane_section(cyl.vertices, cyl.faces, (0, 0, 0.0123), (0, 0, 1))
    assert len(loops) == 1 and loops[0].closed
    assert M.tape_length(loops[0].points, (0, 0, 1)) == pytest.approx(2 * np.pi * r, rel=5e-3)
    # tilted plane through a cylinder: an ellipse with semi-axes r and r / cos(t)
    t = np.radians(25.0)
    n = (np.sin(t), 0.0, np.cos(t))
    lp = M.plane_section(cyl.vertices, cyl.faces, (0, 0, 0), n)[0]
    assert M.tape_length(lp.points, n) == pytest.approx(ramanujan(r, r / np.cos(t)), rel=5e-3)


def test_ellipse_girth_ramanujan():
    a, b = 0.16, 0.09
    cyl = trimesh.creation.cylinder(radius=1.0, height=0.3, sections=512)
    cyl.apply_scale((a, b, 1.0))
    lp = M.plane_section(cyl.vertices, cyl.faces, (0, 0, 0.05), (0, 0, 1))[0]
    assert M.tape_length(lp.points, (0, 0, 1)) == pytest.approx(ramanujan(a, b), rel=5e-3)


def test_tape_bridges_concavity():
    # a "bust" cross-section: two bumps; the tape is the hull, longer than the straight parts
    # and shorter than the loop's own length
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    rad = 0.15 * (1 + 0.15 * np.cos(2 * th) ** 8)
    p = np.stack([rad * np.cos(th), rad * np.sin(th), np.zeros_like(th)], 1)
    hull = M.tape_length(p, (0, 0, 1))
    loop = np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1).sum()
    assert 2 * np.pi * 0.15 < hull < loop


def test_open_section_detected():
    cyl = trimesh.creation.cylinder(radius=0.05, height=0.2, sections=64)
    keep = cyl.triangles_center[:, 0] < 0.03  # cut a slot: sections become open arcs
    open_mesh = trimesh.Trimesh(cyl.vertices, cyl.faces[keep], process=False)
    loops = M.plane_section(open_mesh.vertices, open_mesh.faces, (0, 0, 0.0), (0, 0, 1))
    assert loops and not any(lp.closed for lp in loops)


@pytest.mark.parametrize("slope_deg", [0.0, 12.0, 20.0, 35.0])
def test_known_shoulder_slope(slope_deg):
    # profile: neck flare to the side neck point at y=0.07, straight shoulder line to the
    # acromion at y=0.19, then the arm dropping at 55 deg
    y = np.linspace(0.05, 0.30, 200)
    s = np.tan(np.radians(slope_deg))
    z_snp = 0.30
    z = np.where(y < 0.07, z_snp + 1.5 * (0.07 - y), z_snp - s * (y - 0.07))
    z_acr = z_snp - s * 0.12
    z = np.where(y > 0.19, z_acr - np.tan(np.radians(55)) * (y - 0.19), z)
    b1, z1, b2, z2 = M.fit_shoulder_profile(y, z)
    assert b2 == pytest.approx(0.19, abs=5e-4)
    assert np.degrees(np.arctan2(z1 - z2, b2 - b1)) == pytest.approx(slope_deg, abs=0.1)


def test_sheared_body_changes_slope_exactly(base_body):
    # z' = z - k |y| adds k to the tangent of every profile segment (the 3-segment model
    # contains all linear functions of y, so the hinge fit is shear-equivariant); the
    # coronal plane follows the neck centre, which the shear moves a little: 10 %
    k = 0.15
    m0 = M.measure_all(base_body)
    sheared = base_body.copy()
    sheared.vertices[:, 2] -= k * np.abs(sheared.vertices[:, 1])
    m1 = M.measure_all(sheared)
    assert np.tan(m1["shoulder_slope"]) - np.tan(m0["shoulder_slope"]) == pytest.approx(k, rel=0.1)
    assert m1["shoulder_width"] == pytest.approx(m0["shoulder_width"], rel=0.03)


def test_body_measurements_plausible(base_body):
    m = _base_measurements(base_body)
    assert set(m) == set(M.MEASUREMENT_NAMES)
    assert 0.3 < m["shoulder_width"] < 0.6
    assert 0.0 < m["shoulder_slope"] < np.radians(40)
    assert 0.15 < m["shoulder_thickness"] < 0.3
    assert 0.28 < m["neck_circumference"] < 0.5
    assert 0.2 < m["arm_circumference"] < 0.4
    assert 0.7 < m["chest_circumference"] < 1.2
    # rigid motion invariance (translation, and the mirror y -> -y swaps left/right)
    moved = base_body.copy()
    moved.apply_translation((0.1, -0.05, 0.7))
    m2 = M.measure_all(moved)
    for key in m:
        assert m2[key] == pytest.approx(m[key], rel=1e-6, abs=1e-9)


@pytest.mark.parametrize(
    "target, measurement",
    [
        ("shoulder_dist", "shoulder_width"),
        ("neck_circ", "neck_circumference"),
        ("upperarm_circ", "arm_circumference"),
        ("bust_circ", "chest_circumference"),
        ("torso_depth", "shoulder_thickness"),
        ("shoulder_slope", "shoulder_slope"),
    ],
)
def test_measure_targets_move_their_measurement_monotonically(model, base_body, target, measurement):
    lo, hi = (M.measure_all(model.body({"gender": 0.5, target: s}))[measurement] for s in (-0.8, 0.8))
    values = [lo, _base_measurements(base_body)[measurement], hi]
    assert np.all(np.diff(values) > 0), values


def test_measure_file_roundtrip(tmp_path, base_body):
    path = tmp_path / "scan.ply"
    base_body.export(path)
    assert M.chest_circumference(path) == pytest.approx(M.chest_circumference(base_body), rel=1e-6)


def _bad_meshes(body):
    v, f = body.vertices.copy(), body.faces.copy()
    nan = v.copy()
    nan[5] = np.nan
    rot = trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0))
    lying = body.copy()
    lying.apply_transform(rot)
    upside = body.copy()
    upside.apply_transform(trimesh.transformations.rotation_matrix(np.pi, (1, 0, 0)))
    nonmanifold = (v, np.vstack([f, f[:1], f[:1, ::-1]]))
    return {
        "empty": ((np.zeros((0, 3)), np.zeros((0, 3), int)), "empty"),
        "nan": ((nan, f), "NaN"),
        "millimetres": ((v * 1000.0, f), "millimetres"),
        "lying": (lying, "up axis"),
        "upside_down": (upside, "upside down"),
        "non_manifold": (nonmanifold, "non-manifold"),
        "missing_file": ("/nonexistent/scan.ply", "does not exist"),
    }


@pytest.mark.parametrize(
    "case", ["empty", "nan", "millimetres", "lying", "upside_down", "non_manifold", "missing_file"]
)
def test_bad_inputs_raise_clear_errors(base_body, case):
    mesh, word = _bad_meshes(base_body)[case]
    with pytest.raises(ValueError, match=word):
        M.measure_all(mesh)


def test_no_armpit_error():
    # a plain cylinder has no arms: the landmark search says so
    cyl = trimesh.creation.cylinder(radius=0.1, height=0.5, sections=64)
    cyl.apply_scale((0.8, 1.0, 1.0))
    with pytest.raises(ValueError, match="armpit"):
        M.measure_all(cyl)


def _circle(r, z, n=64):
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return M.Loop(points=np.stack([r * np.cos(t), r * np.sin(t), np.full(n, z)], axis=1), closed=True)


def test_a_failed_neck_section_is_left_out_and_reported():
    # a neck narrowing smoothly to the top (girth 2 pi r), and one section that caught only a
    # piece of the girth (a third of the radius): it is no neck, it is left out and named
    up = np.array([0.0, 0.0, 1.0])
    radii = [0.055, 0.0545, 0.054, 0.018, 0.0535, 0.0545, 0.056]
    loops = [(up, _circle(r, 0.30 - 0.003 * i), 2 * r) for i, r in enumerate(radii)]
    notes = []
    g = M.neck_girths(loops, notes)
    assert len(g) == 6 and min(g) == pytest.approx(2 * np.pi * 0.0535, rel=2e-3)
    assert len(notes) == 1 and "failed section" in notes[0] and "113" in notes[0]  # 2 pi 18 mm


def test_an_implausible_measurement_is_reported_not_returned(base_body):
    # the body shrunk to 40 % across (neck ~140 mm, the failed neck of a real fit): no
    # adult measures that, so measure_all says which measurement failed instead of a number
    v = np.asarray(base_body.vertices) * [0.4, 0.4, 1.0]
    with pytest.raises(M.MeasurementError, match="neck_circumference .* no adult's"):
        M.measure_all((v, np.asarray(base_body.faces)))
    assert M.check_plausible({"neck_circumference": 0.139}) and not M.check_plausible({"neck_circumference": 0.34})
