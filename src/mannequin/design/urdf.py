"""The robot's URDF, generated from the robot description (``config/robot.yaml``), and the
transforms of its joints (ROS-free: the standard library's ``xml.etree`` and numpy/scipy).

Kinematic tree (REP 103 / 105: metres, radians, x forward, y left, z up; root ``mannequin_base``):

* ``platform_left`` / ``platform_right``: prismatic joints ``mannequin_base`` ->
  ``<platform>_link`` along the stepper's axis, limits its travel. The link frame coincides with
  ``mannequin_base`` at travel 0, so the description's points (given at travel 0) are points of
  the link frame.
* per actuator, a fixed joint ``<patch>_housing_joint`` from its platform's link (the neck
  actuators: ``mannequin_base``) to ``<patch>_housing``: origin at the housing's base
  (``mount_point_m``), z along the push ``direction``, x along ``housing_height_axis``; a box
  visual of the housing's size.
* ``patch_01`` .. ``patch_27``: prismatic joints ``<patch>_housing`` -> ``<patch>_rod`` along
  z, origin the retracted rod end (``actuator_length_m`` in front of the housing's base),
  limits the stroke limits; the rod frame is the rod end, so at the rest stroke it is the
  description's ``rod_end_m``. A cylinder visual of the rod behind it.
* ``<scanner>_joint``: fixed, ``mannequin_base`` -> the scanner's frame (the frame of its
  clouds), at its pose in hardware.yaml's ``scanner`` section (:func:`mannequin.hardware.config.scanner_frame`;
  frame ``scanner`` at ``mannequin_base`` without a hardware configuration).

Limits: stroke / travel [m] from the description; effort [N] the actuator's ``max_thrust_n``
and the platforms' axial force limit; velocity [m/s] the rods' and platforms' speeds. The
force limit and speeds are hardware.yaml's (``limits.platform_force_max_n``,
``emulator.actuator.speed_m_s``, ``emulator.stepper.speed_m_s``) when a hardware
configuration is given, else :data:`DEFAULT_DYNAMICS`.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from mannequin.geometry.robot import JOINT_NAMES, STEPPER_NAMES
from mannequin.hardware.config import scanner_frame

BASE_LINK = "mannequin_base"
URDF_NAME = "mannequin.urdf"
ROBOT_NAME = "mannequin"


@dataclasses.dataclass(frozen=True)
class JointDynamics:
    """URDF effort / velocity limits that the robot description does not hold (SI units)."""

    rod_velocity_m_s: float = 0.010  # rod speed (hardware.yaml emulator.actuator.speed_m_s)
    platform_velocity_m_s: float = 0.020  # platform speed (hardware.yaml emulator.stepper.speed_m_s)
    platform_effort_n: float = 400.0  # axial force limit (hardware.yaml limits.platform_force_max_n)


DEFAULT_DYNAMICS = JointDynamics()
PLATFORM_DISC_M = (0.03, 0.005)  # radius, thickness of a platform's visual disc [m]
COLOURS = {"housing": (0.35, 0.35, 0.38, 1.0), "rod": (0.8, 0.8, 0.82, 1.0), "platform": (0.2, 0.35, 0.7, 1.0)}


def dynamics_from_hardware(cfg: Mapping | None) -> JointDynamics:
    """The joint dynamics of a hardware configuration (hardware.yaml as a dict); the defaults
    for what it does not name, or for ``None``."""
    if not cfg:
        return DEFAULT_DYNAMICS
    emulator = cfg.get("emulator", {})
    d = DEFAULT_DYNAMICS
    return JointDynamics(
        rod_velocity_m_s=float(emulator.get("actuator", {}).get("speed_m_s", d.rod_velocity_m_s)),
        platform_velocity_m_s=float(emulator.get("stepper", {}).get("speed_m_s", d.platform_velocity_m_s)),
        platform_effort_n=float(cfg.get("limits", {}).get("platform_force_max_n", d.platform_effort_n)),
    )


# ----------------------------------------------------------------------------- writing


def _num(x: float) -> str:
    """A number as URDF text (9 significant digits, no '-0')."""
    x = float(x)
    return f"{0.0 if x == 0 else x:.9g}"


def _vec(v: Iterable[float]) -> str:
    return " ".join(_num(x) for x in v)


def actuator_geometry(robot) -> tuple[float, float, float, float]:
    """(housing length along the push, width, height, rod radius) [m]: the description's
    ``assumptions`` (``actuator_size_m``, ``actuator_length_m``, ``rod_diameter_m``), else the
    design's (:mod:`mannequin.design.placement`)."""
    a = robot.raw.get("assumptions") or {}
    if "actuator_size_m" in a and "rod_diameter_m" in a:
        size, rod = a["actuator_size_m"], a["rod_diameter_m"]
    else:
        from mannequin.design.placement import ACTUATOR_SIZE_M as size
        from mannequin.design.placement import ROD_DIAMETER_M as rod
    length, width, height = (float(x) for x in size)
    return float(a.get("actuator_length_m", length)), width, height, 0.5 * float(rod)


def housing_rotation(direction, height_axis) -> np.ndarray:
    """(3, 3) rotation of a housing frame in its parent: columns x = ``height_axis``,
    y = z x x, z = ``direction`` (both unit, orthogonal)."""
    z = np.asarray(direction, float)
    x = np.asarray(height_axis, float)
    x = x - (x @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def rpy_of(R: np.ndarray) -> np.ndarray:
    """URDF roll, pitch, yaw [rad] (fixed axes x, y, z) of a rotation matrix."""
    return Rotation.from_matrix(R).as_euler("xyz")


def _origin(parent: ET.Element, xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> None:
    ET.SubElement(parent, "origin", xyz=_vec(xyz), rpy=_vec(rpy))


def _link(
    robot: ET.Element,
    name: str,
    shape: tuple | None = None,
    xyz=(0.0, 0.0, 0.0),
    rpy=(0.0, 0.0, 0.0),
    material: str = "",
) -> None:
    """A link; ``shape`` ``("box", (sx, sy, sz))`` or ``("cylinder", (radius, length))`` [m]
    gives it a visual at ``xyz`` / ``rpy``."""
    link = ET.SubElement(robot, "link", name=name)
    if shape is None:
        return
    visual = ET.SubElement(link, "visual")
    _origin(visual, xyz, rpy)
    geometry = ET.SubElement(visual, "geometry")
    kind, size = shape
    if kind == "box":
        ET.SubElement(geometry, "box", size=_vec(size))
    else:
        ET.SubElement(geometry, "cylinder", radius=_num(size[0]), length=_num(size[1]))
    if material:
        ET.SubElement(visual, "material", name=material)


def _joint(
    robot: ET.Element,
    name: str,
    kind: str,
    parent: str,
    child: str,
    xyz,
    rpy=(0.0, 0.0, 0.0),
    axis=None,
    limits: tuple | None = None,
) -> None:
    """A joint; ``limits`` = (lower, upper, effort, velocity) for a prismatic one."""
    joint = ET.SubElement(robot, "joint", name=name, type=kind)
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    _origin(joint, xyz, rpy)
    if axis is not None:
        ET.SubElement(joint, "axis", xyz=_vec(axis))
    if limits is not None:
        lower, upper, effort, velocity = limits
        ET.SubElement(
            joint, "limit", lower=_num(lower), upper=_num(upper), effort=_num(effort), velocity=_num(velocity)
        )


def robot_urdf(robot, hardware: Mapping | None = None) -> str:
    """The URDF (XML text) of a robot description (:class:`mannequin.geometry.robot.RobotDescription`,
    from ``load_robot``); ``hardware``: hardware.yaml as a dict, for the limits the description
    does not hold (see :func:`dynamics_from_hardware`)."""
    names = tuple(a.name for a in robot.actuators) + tuple(s.name for s in robot.steppers)
    if names != JOINT_NAMES:
        raise ValueError(f"the description's joints must be {JOINT_NAMES[0]}..{JOINT_NAMES[-1]}, got {names}")
    dyn = dynamics_from_hardware(hardware)
    length, width, height, rod_radius = actuator_geometry(robot)

    root = ET.Element("robot", name=ROBOT_NAME)
    root.append(
        ET.Comment(
            f" generated from {pathlib.Path(robot.path).name} by mannequin.design.urdf: "
            "regenerate with `mannequin urdf`, do not edit "
        )
    )
    for material, rgba in COLOURS.items():
        ET.SubElement(ET.SubElement(root, "material", name=material), "color", rgba=_vec(rgba))
    _link(root, BASE_LINK)
    for s in robot.steppers:
        mounts = [a.mount_point_m for a in robot.actuators if a.platform == s.name]
        centre = np.mean(mounts, axis=0) if mounts else np.zeros(3)
        rpy = rpy_of(housing_rotation(s.axis, _orthogonal(s.axis)))
        _link(root, f"{s.name}_link", ("cylinder", PLATFORM_DISC_M), xyz=centre, rpy=rpy, material="platform")
        _joint(
            root,
            s.name,
            "prismatic",
            BASE_LINK,
            f"{s.name}_link",
            (0.0, 0.0, 0.0),
            axis=s.axis,
            limits=(s.travel_min_m, s.travel_max_m, dyn.platform_effort_n, dyn.platform_velocity_m_s),
        )
    for a in robot.actuators:
        parent = f"{a.platform}_link" if a.platform in STEPPER_NAMES else BASE_LINK
        housing, rod = f"{a.name}_housing", f"{a.name}_rod"
        rpy = rpy_of(housing_rotation(a.direction, a.housing_height_axis))
        _link(root, housing, ("box", (height, width, length)), xyz=(0.0, 0.0, 0.5 * length), material="housing")
        _joint(root, f"{housing}_joint", "fixed", parent, housing, a.mount_point_m, rpy)
        stroke = a.stroke_max_m - a.stroke_min_m
        _link(root, rod, ("cylinder", (rod_radius, stroke)), xyz=(0.0, 0.0, -0.5 * stroke), material="rod")
        _joint(
            root,
            a.name,
            "prismatic",
            housing,
            rod,
            (0.0, 0.0, length),
            axis=(0.0, 0.0, 1.0),
            limits=(a.stroke_min_m, a.stroke_max_m, a.max_thrust_n, dyn.rod_velocity_m_s),
        )
    scanner, xyz, rpy = scanner_frame(hardware or {})
    _link(root, scanner)
    _joint(root, f"{scanner}_joint", "fixed", BASE_LINK, scanner, xyz, rpy)
    ET.indent(root, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _orthogonal(v) -> np.ndarray:
    """A unit vector orthogonal to unit vector ``v``."""
    v = np.asarray(v, float)
    helper = np.array([0.0, 0.0, 1.0]) if abs(v[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    w = np.cross(v, helper)
    return w / np.linalg.norm(w)


def urdf_from_config(robot_yaml=None, hardware_yaml=None) -> tuple[str, pathlib.Path]:
    """(URDF, description path) of ``robot_yaml`` (default: the configured robot.yaml, see
    ``load_robot``), with the dynamics of ``hardware_yaml`` (default: hardware.yaml beside it,
    when it exists)."""
    from mannequin.geometry.robot import load_robot
    from mannequin.hardware.config import load_config

    robot = load_robot(robot_yaml, check_skin=False)
    hw_path = pathlib.Path(hardware_yaml) if hardware_yaml else robot.path.parent / "hardware.yaml"
    hardware = load_config(hw_path, robot.path) if hw_path.is_file() else None
    return robot_urdf(robot, hardware), robot.path


def write_urdf(robot_yaml=None, out=None) -> pathlib.Path:
    """Write the URDF of ``robot_yaml`` to ``out`` (default: ``mannequin.urdf`` beside the
    description); returns the path written."""
    text, robot_path = urdf_from_config(robot_yaml)
    path = pathlib.Path(out) if out else robot_path.with_name(URDF_NAME)
    path.write_text(text)
    return path


# ----------------------------------------------------------------------------- reading, transforms


@dataclasses.dataclass(frozen=True)
class UrdfJoint:
    """A URDF joint: type, parent and child links, origin (xyz [m], rpy [rad]), unit axis, limits [m or rad]."""

    name: str
    type: str
    parent: str
    child: str
    xyz: tuple
    rpy: tuple
    axis: tuple = (1.0, 0.0, 0.0)
    lower: float = -math.inf
    upper: float = math.inf


@dataclasses.dataclass(frozen=True)
class Transform:
    """The pose of frame ``child`` in frame ``parent``: translation [m], rotation quaternion (x, y, z, w)."""

    parent: str
    child: str
    translation: tuple
    rotation_xyzw: tuple

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous matrix: points of ``child`` to ``parent``."""
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(self.rotation_xyzw).as_matrix()
        T[:3, 3] = self.translation
        return T


MOVING_TYPES = ("prismatic", "revolute", "continuous")


def _floats(text: str | None, default: Sequence[float]) -> tuple:
    return tuple(float(x) for x in text.split()) if text else tuple(default)


def urdf_joints(urdf: str) -> list[UrdfJoint]:
    """The joints of a URDF (XML text), in document order; ``ValueError`` for a joint type
    other than fixed, prismatic, revolute and continuous, or a zero axis."""
    joints = []
    for j in ET.fromstring(urdf).iter("joint"):
        kind = j.get("type")
        if kind not in ("fixed",) + MOVING_TYPES:
            raise ValueError(f"joint {j.get('name')!r}: type {kind!r} not supported")
        origin, axis, limit = j.find("origin"), j.find("axis"), j.find("limit")
        a = np.array(_floats(axis.get("xyz") if axis is not None else None, (1.0, 0.0, 0.0)))
        if not np.linalg.norm(a) > 0:
            raise ValueError(f"joint {j.get('name')!r}: zero axis")
        lower = float(limit.get("lower", 0.0)) if limit is not None and kind != "continuous" else -math.inf
        upper = float(limit.get("upper", 0.0)) if limit is not None and kind != "continuous" else math.inf
        joints.append(
            UrdfJoint(
                name=j.get("name"),
                type=kind,
                parent=j.find("parent").get("link"),
                child=j.find("child").get("link"),
                xyz=_floats(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0)),
                rpy=_floats(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0)),
                axis=tuple(a / np.linalg.norm(a)),
                lower=lower,
                upper=upper,
            )
        )
    return joints


def joint_transform(joint: UrdfJoint, position: float = 0.0) -> Transform:
    """The child link's pose in the parent link at joint ``position`` [m for prismatic, rad
    for revolute / continuous; ignored for fixed]: origin, then the motion about / along the
    axis in the origin's frame."""
    R0 = Rotation.from_euler("xyz", joint.rpy)
    t = np.asarray(joint.xyz, float)
    axis = np.asarray(joint.axis, float)
    if joint.type == "prismatic":
        t = t + R0.apply(axis * float(position))
        R = R0
    elif joint.type in ("revolute", "continuous"):
        R = R0 * Rotation.from_rotvec(axis * float(position))
    else:
        R = R0
    return Transform(joint.parent, joint.child, tuple(float(x) for x in t), tuple(float(x) for x in R.as_quat()))


def fixed_transforms(joints: Sequence[UrdfJoint]) -> list[Transform]:
    """The transforms of the fixed joints (what /tf_static carries)."""
    return [joint_transform(j) for j in joints if j.type == "fixed"]


def moving_transforms(joints: Sequence[UrdfJoint], positions: Mapping[str, float]) -> list[Transform]:
    """The transforms of the moving joints named in ``positions`` (joint name -> position);
    moving joints without a position and unknown names are left out."""
    return [joint_transform(j, positions[j.name]) for j in joints if j.type in MOVING_TYPES and j.name in positions]


def static_transform(parent: str, child: str, xyz: Sequence[float], rpy: Sequence[float]) -> Transform:
    """A fixed transform from a translation [m] and URDF roll, pitch, yaw [rad]."""
    return joint_transform(UrdfJoint("", "fixed", parent, child, tuple(xyz), tuple(rpy)))


def link_poses(joints: Sequence[UrdfJoint], positions: Mapping[str, float], root: str = BASE_LINK) -> dict:
    """(4, 4) pose in ``root`` of every link reachable from it, at ``positions`` (joint name ->
    position; a moving joint not named is at 0)."""
    children: dict[str, list[UrdfJoint]] = {}
    for j in joints:
        children.setdefault(j.parent, []).append(j)
    poses = {root: np.eye(4)}
    stack = [root]
    while stack:
        link = stack.pop()
        for j in children.get(link, ()):
            poses[j.child] = poses[link] @ joint_transform(j, positions.get(j.name, 0.0)).matrix()
            stack.append(j.child)
    return poses
