"""The committed robot description validates; corrupted descriptions fail with clear errors;
the design pipeline runs end to end on a small population."""

import copy
import pathlib
import shutil

import numpy as np
import pytest
import yaml

from mannequin.geometry import robot as RB


@pytest.fixture(scope="module")
def robot():
    return RB.load_robot()


def test_committed_description_validates(robot):
    assert robot.joint_names == RB.JOINT_NAMES and len(robot.joint_names) == 29
    assert len(robot.actuators) == 27 and len(robot.steppers) == 2 and len(robot.bars) == 54
    np.testing.assert_array_equal(robot.lower_limits, 0.0)
    np.testing.assert_allclose(robot.upper_limits[:27], 0.020)
    np.testing.assert_allclose(robot.upper_limits[27:], 0.069)
    assert np.all(robot.rest_positions >= robot.lower_limits) and np.all(robot.rest_positions <= robot.upper_limits)
    for a in robot.actuators:
        assert np.linalg.norm(a.direction) == pytest.approx(1.0, abs=1e-5)
        # the housing is behind the rod end along the push direction, by its length + the rest stroke
        assert (a.rod_end_m - a.mount_point_m) @ a.direction == pytest.approx(0.040 + a.rest_stroke_m, abs=2e-6)
        assert abs(a.housing_height_axis @ a.direction) < 1e-5 and isinstance(a.buildable, bool)
    left = [a for a in robot.actuators if a.platform == "platform_left"]
    assert all(a.rod_end_m[1] > 0 for a in left)
    for b in robot.bars:
        # bars lie in the patch's tangent plane, centred at the rod end
        assert abs(b.direction @ b.normal) < 1e-5
        a = robot.actuators[int(b.patch[-2:]) - 1]
        np.testing.assert_allclose(b.centre_m, a.rod_end_m)
    np.testing.assert_allclose(robot.steppers[0].axis, [0, 1, 0])
    np.testing.assert_allclose(robot.steppers[1].axis, [0, -1, 0])


def test_mirror_symmetric_layout(robot):
    # the population is left/right symmetric and so is the segmentation (patches.mirror_labels):
    # each left actuator has a right twin with the mirrored patch centroid and push direction
    M = np.array([1.0, -1.0, 1.0])
    left = [a for a in robot.actuators if a.platform == "platform_left"]
    right = [a for a in robot.actuators if a.platform == "platform_right"]
    cen = {a.name: np.asarray(robot.raw["actuators"][i]["patch_centroid_m"]) for i, a in enumerate(robot.actuators)}
    for a in left:
        b = min(right, key=lambda b: np.linalg.norm(cen[b.name] * M - cen[a.name]))
        np.testing.assert_allclose(cen[b.name] * M, cen[a.name], atol=1e-5)  # 10 um: the average body
        # itself is symmetric to 4 um, the rigid alignment of the population to ~1e-5
        np.testing.assert_allclose(np.asarray(b.direction) * M, a.direction, atol=1e-4)
        assert b.rest_stroke_m == a.rest_stroke_m


def _write(tmp_path, raw):
    data = pathlib.Path(RB.__file__).resolve().parent.parent / "data" / raw["skin"]["patch_data"]
    shutil.copy(data, tmp_path / data.name)
    p = tmp_path / "robot.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda r: r["actuators"].pop(), "27 actuators"),
        (lambda r: r["joints"].pop(), "29 joints"),
        (lambda r: r["actuators"][3].__setitem__("stroke_max_m", 0.05), "stroke limits"),
        (lambda r: r["actuators"][3].__setitem__("direction", [1.0, 1.0, 0.0]), "unit vector"),
        (lambda r: r["actuators"][3].__setitem__("mount_point_m", [0.0, float("nan"), 0.0]), "finite"),
        (lambda r: r["actuators"][0].__setitem__("platform", "floor"), "platform"),
        (lambda r: r["steppers"][0].__setitem__("travel_max_m", -0.01), "travel"),
        (lambda r: r["jamming_bars"].pop(), "two jamming bars"),
        (lambda r: r.__setitem__("frame", "world"), "mannequin_base"),
        # the housing fields (design.placement)
        (lambda r: r["actuators"][5].pop("skin_clearance_m"), "patch_06: missing 'skin_clearance_m'"),
        (lambda r: r["actuators"][5].pop("buildable"), "patch_06: missing 'buildable'"),
        (
            lambda r: r["actuators"][5].__setitem__("housing_clearance_m", float("nan")),
            "housing_clearance_m must be finite",
        ),
        (lambda r: r["actuators"][5].__setitem__("skin_clearance_m", "far"), "skin_clearance_m must be a number"),
        (lambda r: r["actuators"][5].__setitem__("housing_height_axis", r["actuators"][5]["direction"]), "orthogonal"),
        (lambda r: r["actuators"][5].__setitem__("housing_height_axis", [0.0, float("nan"), 1.0]), "finite"),
        (lambda r: r["actuators"][5].__setitem__("nearest_housing", "patch_06"), "nearest_housing"),
        (lambda r: r["actuators"][5].__setitem__("buildable", "yes"), "true or false"),
        (lambda r: r["actuators"][5].update(buildable=False, buildable_reason=""), "must say why"),
    ],
)
def test_corrupted_descriptions_fail_clearly(robot, tmp_path, mutate, message):
    raw = copy.deepcopy(robot.raw)
    mutate(raw)
    with pytest.raises(ValueError, match=message):
        RB.load_robot(_write(tmp_path, raw), check_skin=False)


def test_missing_description(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        RB.load_robot(tmp_path / "none.yaml")


def test_design_pipeline_small_population(tmp_path):
    from mannequin.design import cli

    out = tmp_path / "robot.yaml"
    rc = cli.main(
        [
            "--population",
            "6",
            "--seed",
            "3",
            "--out",
            str(out),
            "--patch-data",
            str(tmp_path / "robot_patches.npz"),
            "--figures",
            str(tmp_path / "fig"),
            "--calibration-out",
            str(tmp_path / "calibration.npz"),
            "--workers",
            "1",
        ]
    )
    assert rc == 0
    desc = RB.load_robot(out, check_skin=False)
    assert desc.raw["population"]["size"] == 6
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == [
        "actuator_directions.png",
        "measurement_histograms.png",
        "patch_layout.png",
    ]
