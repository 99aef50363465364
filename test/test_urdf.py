"""The URDF generated from config/robot.yaml (mannequin.design.urdf), read back by ROS's own
parser (urdf_parser_py), its joint transforms, `mannequin urdf`, and the RViz config."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml
from conftest import REPO
from scipy.spatial.transform import Rotation
from urdf_parser_py.urdf import URDF

from mannequin.client import JOINT_NAMES
from mannequin.design.urdf import (
    BASE_LINK,
    UrdfJoint,
    fixed_transforms,
    joint_transform,
    link_poses,
    moving_transforms,
    robot_urdf,
    static_transform,
    urdf_from_config,
    urdf_joints,
)
from mannequin.geometry.robot import load_robot
from mannequin.hardware.config import default_config_path, load_config

CONFIG = REPO / "config"


@pytest.fixture(scope="module")
def robot():
    return load_robot(CONFIG / "robot.yaml", check_skin=False)


@pytest.fixture(scope="module")
def hardware():
    return load_config(default_config_path())


@pytest.fixture(scope="module")
def text(robot, hardware):
    return robot_urdf(robot, hardware)


@pytest.fixture(scope="module")
def parsed(text):
    return URDF.from_xml_string(text)


def test_parses_with_27_rods_and_2_platforms_as_prismatic_joints_with_the_config_limits(robot, hardware, parsed):
    prismatic = {j.name: j for j in parsed.joints if j.type == "prismatic"}
    assert sorted(prismatic) == sorted(JOINT_NAMES) and len(prismatic) == 27 + 2
    assert parsed.get_root() == BASE_LINK
    for a in robot.actuators:
        j = prismatic[a.name]
        assert (j.limit.lower, j.limit.upper) == pytest.approx((a.stroke_min_m, a.stroke_max_m), abs=1e-12)
        assert j.limit.effort == pytest.approx(a.max_thrust_n)
        assert j.limit.velocity == pytest.approx(hardware["emulator"]["actuator"]["speed_m_s"])
        assert j.parent == f"{a.name}_housing" and j.axis == [0.0, 0.0, 1.0]
        housing = parsed.joint_map[f"{a.name}_housing_joint"]
        assert housing.type == "fixed"
        assert housing.parent == (f"{a.platform}_link" if a.platform != "neck" else BASE_LINK)
        visual = parsed.link_map[j.child].visual
        assert type(visual.geometry).__name__ == "Cylinder" and visual.geometry.length > 0
    for s in robot.steppers:
        j = prismatic[s.name]
        assert j.parent == BASE_LINK and j.axis == pytest.approx(list(s.axis))
        assert (j.limit.lower, j.limit.upper) == pytest.approx((s.travel_min_m, s.travel_max_m), abs=1e-12)
        assert j.limit.effort == pytest.approx(hardware["limits"]["platform_force_max_n"])
        assert j.limit.velocity == pytest.approx(hardware["emulator"]["stepper"]["speed_m_s"])
    assert parsed.joint_map["scanner_joint"].parent == BASE_LINK
    assert len([j for j in parsed.joints if j.type == "fixed"]) == 27 + 1


def test_rod_frames_sit_at_the_config_rod_ends_and_move_along_the_push_direction(robot, text):
    joints = urdf_joints(text)
    rest = dict(zip(JOINT_NAMES, robot.rest_positions))
    poses = link_poses(joints, rest)
    for a in robot.actuators:
        np.testing.assert_allclose(poses[f"{a.name}_rod"][:3, 3], a.rod_end_m, atol=2e-6)
        np.testing.assert_allclose(poses[f"{a.name}_rod"][:3, 2], a.direction, atol=1e-6)  # z along the push
    moved = link_poses(joints, {**rest, "patch_05": rest["patch_05"] + 0.004, "platform_right": 0.03})
    a5 = robot.actuators[4]
    np.testing.assert_allclose(
        moved["patch_05_rod"][:3, 3] - poses["patch_05_rod"][:3, 3], 0.004 * a5.direction, atol=1e-8
    )  # the description's 6-digit unit vectors
    right = robot.steppers[1]
    for a in robot.actuators:
        shift = moved[f"{a.name}_rod"][:3, 3] - poses[f"{a.name}_rod"][:3, 3]
        expected = (
            0.03 * right.axis
            if a.platform == right.name
            else (0.004 * a.direction if a.name == "patch_05" else np.zeros(3))
        )
        np.testing.assert_allclose(shift, expected, atol=1e-8, err_msg=a.name)


def test_joint_transforms_match_scipy():
    rpy = (0.3, -0.2, 1.1)
    R0 = Rotation.from_euler("xyz", rpy)
    pris = UrdfJoint("p", "prismatic", "a", "b", (0.1, 0.2, 0.3), rpy, (0.0, 0.6, 0.8))
    t = joint_transform(pris, 0.05)
    np.testing.assert_allclose(t.translation, np.array([0.1, 0.2, 0.3]) + R0.apply([0.0, 0.03, 0.04]), atol=1e-12)
    assert abs(abs(np.dot(t.rotation_xyzw, R0.as_quat())) - 1) < 1e-12
    rev = UrdfJoint("r", "revolute", "a", "b", (0.0, 0.0, 0.0), rpy, (0.0, 0.0, 1.0))
    q = Rotation.from_quat(joint_transform(rev, 0.7).rotation_xyzw)
    np.testing.assert_allclose(q.as_matrix(), (R0 * Rotation.from_euler("z", 0.7)).as_matrix(), atol=1e-12)
    fixed = UrdfJoint("f", "fixed", "a", "c", (1.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert fixed_transforms([pris, rev, fixed]) == [joint_transform(fixed)]
    assert [t.child for t in moving_transforms([pris, rev, fixed], {"r": 0.1, "f": 2.0, "nosuch": 1.0})] == ["b"]
    s = static_transform("mannequin_base", "scanner", (0.0, 0.0, 1.0), (0.0, 0.0, np.pi / 2))
    np.testing.assert_allclose(s.matrix()[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert (s.parent, s.child, s.translation) == ("mannequin_base", "scanner", (0.0, 0.0, 1.0))


def test_scanner_frame_and_pose_come_from_the_hardware_config(robot):
    hw = {"scanner": {"frame_id": "artec", "pose_xyz_m": [0.5, 0.0, 0.2], "pose_rpy_rad": [0.0, 0.0, 3.0]}}
    joints = {j.name: j for j in urdf_joints(robot_urdf(robot, hw))}
    j = joints["artec_joint"]
    assert (j.type, j.parent, j.child, j.xyz) == ("fixed", BASE_LINK, "artec", (0.5, 0.0, 0.2))
    assert j.rpy == pytest.approx((0.0, 0.0, 3.0))
    no_hw = {j.name: j for j in urdf_joints(robot_urdf(robot))}
    assert no_hw["scanner_joint"].xyz == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="scanner"):
        robot_urdf(robot, {"scanner": {"pose_xyz_m": [0.0, 0.0]}})


def test_housing_and_rod_sizes_from_the_description_else_the_design_constants(robot, text):
    from mannequin.design.placement import ACTUATOR_SIZE_M, ROD_DIAMETER_M

    housing = URDF.from_xml_string(text).link_map["patch_01_housing"].visual.geometry.size
    assert housing == pytest.approx([robot.raw["assumptions"]["actuator_size_m"][i] for i in (2, 1, 0)])
    bare = dataclasses.replace(robot, raw={k: v for k, v in robot.raw.items() if k != "assumptions"})
    links = URDF.from_xml_string(robot_urdf(bare)).link_map
    assert links["patch_01_housing"].visual.geometry.size == pytest.approx(list(ACTUATOR_SIZE_M[::-1]))
    assert links["patch_01_rod"].visual.geometry.radius == pytest.approx(ROD_DIAMETER_M / 2)


def test_bad_descriptions_and_joints_are_refused(robot):
    with pytest.raises(ValueError, match="joints must be"):
        robot_urdf(dataclasses.replace(robot, actuators=robot.actuators[::-1]))
    with pytest.raises(ValueError, match="not supported"):
        urdf_joints('<robot name="r"><joint name="j" type="planar"><parent link="a"/><child link="b"/></joint></robot>')
    with pytest.raises(ValueError, match="zero axis"):
        urdf_joints(
            '<robot name="r"><joint name="j" type="prismatic"><parent link="a"/><child link="b"/>'
            '<axis xyz="0 0 0"/></joint></robot>'
        )


def test_committed_urdf_is_the_generated_one_and_mannequin_urdf_writes_it(tmp_path, capsys):
    from mannequin.cli.main import main

    generated, _ = urdf_from_config(CONFIG / "robot.yaml")
    assert (CONFIG / "mannequin.urdf").read_text() == generated, "regenerate it: mannequin urdf"
    out = tmp_path / "m.urdf"
    assert main(["urdf", "--out", str(out), "--robot", str(CONFIG / "robot.yaml")]) == 0
    assert out.read_text() == generated
    capsys.readouterr()
    assert main(["urdf", "--out", "-", "--robot", str(CONFIG / "robot.yaml")]) == 0
    assert capsys.readouterr().out == generated
    assert main(["urdf", "--robot", str(tmp_path / "missing.yaml")]) == 2


def test_rviz_config_shows_robot_tf_skin_scan_and_error_cloud():
    cfg = yaml.safe_load((CONFIG / "mannequin.rviz").read_text())
    manager = cfg["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == BASE_LINK
    displays = {
        d["Class"].split("/")[-1] + ":" + (d.get("Topic") or d.get("Description Topic") or {}).get("Value", ""): d
        for d in manager["Displays"]
    }
    for key in (
        "RobotModel:/robot_description",
        "TF:",
        "Marker:/deformation/skin",
        "PointCloud2:/scanner/cloud",
        "PointCloud2:/scan/error_cloud",
    ):
        assert key in displays, key
        assert displays[key]["Class"].startswith("rviz_default_plugins/") and displays[key]["Value"] is True
    for key, d in displays.items():
        if ":/" in key:  # latched topics: a late RViz gets the last message
            topic = d.get("Topic") or d["Description Topic"]
            assert topic["Durability Policy"] == "Transient Local", key
