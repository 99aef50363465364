"""Load and validate the robot description ``config/robot.yaml`` (written by ``mannequin design``)."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

N_PATCHES = 27
N_JOINTS = 29
#: The joints in canonical order (DESIGN.md section 3): the 27 actuator rods, then the two
#: platform steppers. Every module that names joints imports these.
PATCH_NAMES = tuple(f"patch_{i:02d}" for i in range(1, N_PATCHES + 1))
STEPPER_NAMES = ("platform_left", "platform_right")
JOINT_NAMES = PATCH_NAMES + STEPPER_NAMES
PLATFORMS = ("platform_left", "platform_right", "neck")


@dataclasses.dataclass(frozen=True)
class Actuator:
    name: str
    patch: int
    platform: str
    mount_point_m: np.ndarray
    rod_end_m: np.ndarray
    direction: np.ndarray
    stroke_min_m: float
    stroke_max_m: float
    rest_stroke_m: float
    max_thrust_n: float
    region: str = ""
    # the housing (mannequin.design.placement): its 10 mm axis, orthogonal to ``direction``;
    # clearances (m) to the inner patch surface and to the nearest other housing/rod
    # (negative: overlap); ``buildable`` false with the reason
    housing_height_axis: np.ndarray | None = None
    skin_clearance_m: float = float("nan")
    housing_clearance_m: float = float("nan")
    nearest_housing: str = ""
    buildable: bool = True
    buildable_reason: str = ""


@dataclasses.dataclass(frozen=True)
class Stepper:
    name: str
    axis: np.ndarray
    travel_min_m: float
    travel_max_m: float
    rest_m: float
    actuators: tuple


@dataclasses.dataclass(frozen=True)
class JammingBar:
    name: str
    patch: str
    direction: np.ndarray
    length_m: float
    width_m: float
    layers: int
    centre_m: np.ndarray | None = None  # bar centre (the actuator's rod end), metres
    normal: np.ndarray | None = None  # patch normal: the bar lies in the plane normal to it


@dataclasses.dataclass(frozen=True)
class RobotDescription:
    """The validated robot description (SI units, frame mannequin_base)."""

    path: pathlib.Path
    frame: str
    joint_names: tuple
    actuators: tuple
    steppers: tuple
    bars: tuple
    skin_thickness_m: float
    gap_width_m: float
    patch_data_path: pathlib.Path
    average_vertices_m: np.ndarray
    design_faces: np.ndarray
    face_patch: np.ndarray
    raw: dict

    @property
    def lower_limits(self) -> np.ndarray:
        """(29,) joint lower limits in JOINT_NAMES order (metres)."""
        return np.array([a.stroke_min_m for a in self.actuators] + [s.travel_min_m for s in self.steppers])

    @property
    def upper_limits(self) -> np.ndarray:
        return np.array([a.stroke_max_m for a in self.actuators] + [s.travel_max_m for s in self.steppers])

    @property
    def rest_positions(self) -> np.ndarray:
        """(29,) joint positions at which the robot has its rest (unstressed, average) skin."""
        return np.array([a.rest_stroke_m for a in self.actuators] + [s.rest_m for s in self.steppers])

    def skin_patch(self, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """Patch (0..26, -1 gap) of every vertex of a surface near the design skin."""
        from mannequin.geometry.skin import transfer_patches

        return transfer_patches(
            vertices, faces, self.average_vertices_m, self.design_faces, self.face_patch, self.gap_width_m
        )


def _err(path, msg):
    return ValueError(f"{path}: {msg}")


def _vec3(path, where, v, unit=False):
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise _err(path, f"{where} must be 3 finite numbers, got {v!r}")
    if unit and abs(np.linalg.norm(a) - 1.0) > 1e-4:
        raise _err(path, f"{where} must be a unit vector, |v| = {np.linalg.norm(a):.6f}")
    return a


def _housing(path, name, a, direction) -> dict:
    """The housing fields of an actuator entry, validated (written by ``mannequin design``)."""
    for key in (
        "housing_height_axis",
        "skin_clearance_m",
        "housing_clearance_m",
        "nearest_housing",
        "buildable",
        "buildable_reason",
    ):
        if key not in a:
            raise _err(path, f"{name}: missing {key!r} (regenerate the description with `mannequin design`)")
    h = _vec3(path, f"{name}.housing_height_axis", a["housing_height_axis"], unit=True)
    if abs(h @ direction) > 1e-4:
        raise _err(path, f"{name}: housing_height_axis must be orthogonal to direction, dot = {h @ direction:.6f}")
    out = {"housing_height_axis": h}
    for key in ("skin_clearance_m", "housing_clearance_m"):
        try:
            x = float(a[key])
        except (TypeError, ValueError):
            raise _err(path, f"{name}: {key} must be a number (metres), got {a[key]!r}") from None
        if not np.isfinite(x):
            raise _err(path, f"{name}: {key} must be finite, got {x}")
        out[key] = x
    if a["nearest_housing"] not in PATCH_NAMES or a["nearest_housing"] == name:
        raise _err(path, f"{name}: nearest_housing must name another actuator, got {a['nearest_housing']!r}")
    if not isinstance(a["buildable"], bool):
        raise _err(path, f"{name}: buildable must be true or false, got {a['buildable']!r}")
    reason = a["buildable_reason"]
    if not isinstance(reason, str) or (not a["buildable"] and not reason.strip()):
        raise _err(path, f"{name}: buildable is false, so buildable_reason must say why")
    return {**out, "nearest_housing": a["nearest_housing"], "buildable": a["buildable"], "buildable_reason": reason}


def _resolve_patch_data(path: pathlib.Path, name: str) -> pathlib.Path:
    p = pathlib.Path(name)
    if p.is_absolute():
        return p
    for base in (path.parent, pathlib.Path(__file__).resolve().parent.parent / "data"):
        if (base / p).exists():
            return base / p
    raise _err(path, f"patch data {name!r} not found next to the description nor in mannequin/data")


def load_robot(path=None, check_skin: bool = True) -> RobotDescription:
    """Load ``path`` (default: ``$MANNEQUIN_ROBOT_YAML`` or ``robot.yaml`` in ``mannequin.config.config_dir()``)
    and validate it; ``ValueError`` names any problem.

    Checks: 27 actuators ``patch_01..patch_27`` and 2 steppers (29 joints, in
    that order), finite mount points, unit directions, limits ``0 <= min <
    max`` (strokes <= 20 mm), rest inside the limits, platform names, the
    housing fields (height axis orthogonal to the direction, finite clearances,
    ``buildable`` with a reason when false), two bars per patch with positive sizes, the companion patch data (every
    patch
    0..26 present on the design skin), and, with ``check_skin``, every vertex
    of the standard skin on a patch or in a gap.
    """
    import os

    import yaml

    from mannequin.config import config_dir

    path = pathlib.Path(path or os.environ.get("MANNEQUIN_ROBOT_YAML") or config_dir() / "robot.yaml")
    if not path.exists():
        raise ValueError(f"robot description {path} does not exist: run `mannequin design`")
    raw = yaml.safe_load(path.read_text())
    if not isinstance(raw, dict):
        raise _err(path, "not a YAML mapping")
    for key in ("frame", "joints", "actuators", "steppers", "jamming_bars", "skin"):
        if key not in raw:
            raise _err(path, f"missing key {key!r}")
    if raw["frame"] != "mannequin_base":
        raise _err(path, f"frame must be 'mannequin_base', got {raw['frame']!r}")
    joints = tuple(raw["joints"])
    if len(joints) != N_JOINTS:
        raise _err(path, f"expected {N_JOINTS} joints, got {len(joints)}")
    if joints != JOINT_NAMES:
        raise _err(path, f"joint names must be {JOINT_NAMES[0]}..{PATCH_NAMES[-1]}, {STEPPER_NAMES}")
    acts_raw = raw["actuators"]
    if len(acts_raw) != N_PATCHES:
        raise _err(path, f"expected {N_PATCHES} actuators (patches), got {len(acts_raw)}")
    actuators = []
    for i, a in enumerate(acts_raw):
        name = a.get("name")
        if name != PATCH_NAMES[i]:
            raise _err(path, f"actuator {i} must be named {PATCH_NAMES[i]}, got {name!r}")
        if a.get("platform") not in PLATFORMS:
            raise _err(path, f"{name}: platform must be one of {PLATFORMS}, got {a.get('platform')!r}")
        lo, hi, rest = float(a["stroke_min_m"]), float(a["stroke_max_m"]), float(a["rest_stroke_m"])
        if not (0.0 <= lo < hi <= 0.020 + 1e-12):
            raise _err(path, f"{name}: stroke limits must satisfy 0 <= min < max <= 0.020 m, got {lo}, {hi}")
        if not (lo <= rest <= hi):
            raise _err(path, f"{name}: rest stroke {rest} outside [{lo}, {hi}]")
        if float(a["max_thrust_n"]) <= 0:
            raise _err(path, f"{name}: max_thrust_n must be positive")
        if int(a["patch"]) != i:
            raise _err(path, f"{name}: patch index must be {i}")
        direction = _vec3(path, f"{name}.direction", a["direction"], unit=True)
        actuators.append(
            Actuator(
                name=name,
                patch=i,
                platform=a["platform"],
                mount_point_m=_vec3(path, f"{name}.mount_point_m", a["mount_point_m"]),
                rod_end_m=_vec3(path, f"{name}.rod_end_m", a["rod_end_m"]),
                direction=direction,
                stroke_min_m=lo,
                stroke_max_m=hi,
                rest_stroke_m=rest,
                max_thrust_n=float(a["max_thrust_n"]),
                region=str(a.get("region", "")),
                **_housing(path, name, a, direction),
            )
        )
    counts = {p: sum(a.platform == p for a in actuators) for p in PLATFORMS}
    if counts != {"platform_left": 12, "platform_right": 12, "neck": 3}:
        raise _err(path, f"expected 12 + 12 actuators on the platforms and 3 on the neck, got {counts}")
    steppers = []
    if len(raw["steppers"]) != 2:
        raise _err(path, f"expected 2 steppers, got {len(raw['steppers'])}")
    for s, name in zip(raw["steppers"], STEPPER_NAMES):
        if s.get("name") != name:
            raise _err(path, f"stepper must be named {name}, got {s.get('name')!r}")
        lo, hi, rest = float(s["travel_min_m"]), float(s["travel_max_m"]), float(s.get("rest_m", 0.0))
        if not (0.0 <= lo < hi) or hi > 0.2:
            raise _err(path, f"{name}: travel limits must satisfy 0 <= min < max <= 0.2 m, got {lo}, {hi}")
        if not (lo <= rest <= hi):
            raise _err(path, f"{name}: rest {rest} outside the travel")
        steppers.append(
            Stepper(
                name=name,
                axis=_vec3(path, f"{name}.axis", s["axis"], unit=True),
                travel_min_m=lo,
                travel_max_m=hi,
                rest_m=rest,
                actuators=tuple(s.get("actuators", ())),
            )
        )
    bars = []
    for b in raw["jamming_bars"]:
        if b.get("patch") not in PATCH_NAMES:
            raise _err(path, f"bar {b.get('name')!r}: unknown patch {b.get('patch')!r}")
        if float(b["length_m"]) <= 0 or float(b["width_m"]) <= 0 or int(b["layers"]) < 1:
            raise _err(path, f"bar {b.get('name')!r}: length, width and layers must be positive")
        bars.append(
            JammingBar(
                name=b["name"],
                patch=b["patch"],
                direction=_vec3(path, f"bar {b['name']}.direction", b["direction"], unit=True),
                length_m=float(b["length_m"]),
                width_m=float(b["width_m"]),
                layers=int(b["layers"]),
                centre_m=_vec3(path, f"bar {b['name']}.centre_m", b["centre_m"]) if "centre_m" in b else None,
                normal=_vec3(path, f"bar {b['name']}.normal", b["normal"], unit=True) if "normal" in b else None,
            )
        )
    per_patch = {p: sum(b.patch == p for b in bars) for p in PATCH_NAMES}
    if any(v != 2 for v in per_patch.values()):
        raise _err(path, "every patch needs exactly two jamming bars")
    skin = raw["skin"]
    npz = _resolve_patch_data(path, skin["patch_data"])
    d = np.load(npz)
    avg, faces, fpatch = d["average_vertices_m"], d["design_faces"].astype(np.int64), d["face_patch"].astype(np.int64)
    if fpatch.shape != (len(faces),) or fpatch.min() < 0 or fpatch.max() >= N_PATCHES:
        raise _err(path, f"{npz}: face_patch must give a patch 0..26 for each of the {len(faces)} faces")
    missing = sorted(set(range(N_PATCHES)) - set(np.unique(fpatch).tolist()))
    if missing:
        raise _err(path, f"{npz}: patches {missing} have no faces")
    desc = RobotDescription(
        path=path,
        frame=raw["frame"],
        joint_names=joints,
        actuators=tuple(actuators),
        steppers=tuple(steppers),
        bars=tuple(bars),
        skin_thickness_m=float(skin["thickness_m"]),
        gap_width_m=float(skin["gap_width_m"]),
        patch_data_path=npz,
        average_vertices_m=avg,
        design_faces=faces,
        face_patch=fpatch,
        raw=raw,
    )
    if check_skin:
        from mannequin.geometry.skin import surface_at

        surf = surface_at("standard")
        patch = desc.skin_patch(np.asarray(surf.vertices), np.asarray(surf.faces))
        bad = np.flatnonzero((patch < -1) | (patch >= N_PATCHES))
        if len(bad):
            raise _err(path, f"{len(bad)} skin vertices have no patch and are not in a gap")
        absent = sorted(set(range(N_PATCHES)) - set(np.unique(patch[patch >= 0]).tolist()))
        if absent:
            raise _err(path, f"patches {absent} cover no vertex of the standard skin")
    return desc
