"""Bad targets are refused before anything moves, with a message naming the problem; good
measurements become a body whose measurements match them."""

import math

import numpy as np
import pytest
import trimesh

from mannequin.planning import (
    TABLE_I_RANGES,
    body_from_measurements,
    check_measurements,
    check_near_robot,
    load_target,
    target_from_mesh,
)


@pytest.fixture()
def body_file(tmp_path):
    from mannequin.geometry.body import BodyModel

    mesh = BodyModel().body({})
    path = tmp_path / "body.ply"
    mesh.export(path)
    return path, mesh


def test_good_file_loads_in_metres(body_file):
    path, mesh = body_file
    t = load_target(path)
    assert t.vertices.shape == mesh.vertices.shape
    assert 0.2 < np.ptp(t.vertices, axis=0).max() < 1.5  # an upper body in metres


def test_empty_mesh_file_is_refused(tmp_path):
    path = tmp_path / "empty.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
        "property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with pytest.raises(ValueError, match="empty|no triangles"):
        load_target(path)


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_target(tmp_path / "nope.ply")


def test_millimetres_are_refused(body_file, tmp_path):
    _, mesh = body_file
    mm = mesh.copy()
    mm.apply_scale(1000.0)
    path = tmp_path / "mm.ply"
    mm.export(path)
    with pytest.raises(ValueError, match="millimetres"):
        load_target(path)


def test_nan_vertices_are_refused(body_file):
    _, mesh = body_file
    v = np.array(mesh.vertices)
    v[5] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        target_from_mesh(v, mesh.faces)


def test_target_away_from_the_robot_is_refused(body_file):
    _, mesh = body_file
    t = target_from_mesh(np.asarray(mesh.vertices) + [1.0, 0.0, 0.0], mesh.faces, "moved")
    with pytest.raises(ValueError, match="not where the robot is"):
        check_near_robot(t, np.asarray(mesh.vertices))
    # the same body in place is accepted, with ~0 median distance
    assert check_near_robot(target_from_mesh(mesh.vertices, mesh.faces), np.asarray(mesh.vertices)) < 1e-6


@pytest.mark.parametrize(
    "name,value,match",
    [
        ("shoulder_width", 0.50, r"shoulder_width = 500.0 mm outside the imitable range \[320.0, 460.0\] mm"),
        ("neck_circumference", 0.30, "neck_circumference = 300.0 mm outside"),
        ("shoulder_slope", math.radians(40), "shoulder_slope = 40.0 deg outside"),
        ("shoulder_width", 400.0, "metres: 0.40, not 400"),
        ("shoulder_width", float("nan"), "not finite"),
        ("hip_width", 0.3, "unknown measurement 'hip_width'"),
    ],
)
def test_bad_measurements_are_refused(name, value, match):
    with pytest.raises(ValueError, match=match):
        check_measurements({name: value}, TABLE_I_RANGES)


def test_table_i_edges_are_accepted():
    edges = {k: lo for k, (lo, hi) in TABLE_I_RANGES.items()}
    assert check_measurements(edges, TABLE_I_RANGES) == edges
    assert check_measurements({k: hi for k, (lo, hi) in TABLE_I_RANGES.items()}, TABLE_I_RANGES)


def test_measurements_become_a_body_that_measures_like_them():
    """Shoulder width and neck girth are the model's best-controlled measurements: the fitted
    body must reproduce them within 2 % of the Table I range width (2.8 mm, 2.2 mm)."""
    from mannequin.geometry.measure import measure_all

    asked = {"shoulder_width": 0.40, "neck_circumference": 0.36}
    t = body_from_measurements(asked, ranges=TABLE_I_RANGES)
    got = measure_all(trimesh.Trimesh(t.vertices, t.faces, process=False))
    for k, v in asked.items():
        lo, hi = TABLE_I_RANGES[k]
        assert abs(got[k] - v) <= 0.02 * (hi - lo), (k, got[k], v)
        assert got[k] == pytest.approx(t.fitted_measurements[k], abs=1e-9)
    assert t.fit_error_rel <= 0.02 and set(t.body_params) >= {"gender", "shoulder_dist"}


def test_out_of_range_measurements_never_reach_the_body_model():
    with pytest.raises(ValueError, match="outside the imitable range"):
        body_from_measurements({"shoulder_width": 0.30})


def test_range_warnings_say_which_measurement_and_by_how_much():
    from mannequin.planning.targets import out_of_range, range_warnings

    ranges = {"shoulder_width": (0.40, 0.55), "shoulder_slope": (0.2, 0.5), "neck_circumference": (0.30, 0.40)}
    m = {"shoulder_width": 0.38, "shoulder_slope": 0.6, "neck_circumference": 0.35}
    d = out_of_range(m, ranges)
    assert d == pytest.approx({"shoulder_width": -0.02, "shoulder_slope": 0.1})
    w = range_warnings(m, ranges)
    assert w[0] == "shoulder_width 380.0 mm is 20.0 mm below the imitable range [400.0, 550.0] mm"
    assert w[1].startswith("shoulder_slope 34.4 deg is 5.7 deg above") and len(w) == 2


def test_the_checks_use_this_robots_derived_ranges_beside_table_i():
    # config/imitable_ranges.yaml (mannequin coverage --derive) holds this robot's ranges;
    # its rest skin lies inside them, and they are not the paper's robot's: the rest skin's
    # arm (255 mm) is below Table I's 285 mm floor
    import yaml

    from mannequin.config import config_dir
    from mannequin.planning.targets import TABLE_I_RANGES, derived_ranges, imitable_ranges, ranges_source

    derived = derived_ranges()
    assert derived is not None and imitable_ranges() == derived and "derived" in ranges_source()
    doc = yaml.safe_load((config_dir() / "imitable_ranges.yaml").read_text())
    rest = doc["rest_measurements"]
    for k, (lo, hi) in derived.items():
        assert lo <= rest[k] + 1e-9 and rest[k] <= hi + 1e-9 and lo < hi, k
    assert rest["arm_circumference"] < TABLE_I_RANGES["arm_circumference"][0] and derived != TABLE_I_RANGES
    for k, v in TABLE_I_RANGES.items():
        assert doc["table_i"][k] == pytest.approx(list(v), abs=1e-6), k
