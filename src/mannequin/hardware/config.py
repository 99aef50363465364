"""Loading ``config/hardware.yaml``: board layout, device paths, limits, emulator parameters.

Pure Python (no ROS). Device paths may contain ``{user}``, replaced by the login name so
several users on one machine do not share ptys.
"""

from __future__ import annotations

import copy
import getpass
import os
from pathlib import Path

import yaml

from mannequin.geometry.robot import PATCH_NAMES

BOARD_TYPES = ("actuator", "stepper", "pneumatic")
#: the top-level sections of hardware.yaml; each driver node's own settings are its parameter file
SECTIONS = ("limits", "boards", "scanner", "serial", "emulator")
#: frame of the scanner's clouds when hardware.yaml has no ``scanner.frame_id``
SCANNER_FRAME = "scanner"


def default_config_path() -> Path:
    """``hardware.yaml`` in the package config directory (``$MANNEQUIN_CONFIG_DIR``, the
    source checkout's config/, or the installed share/mannequin/config)."""
    from mannequin.config import config_dir

    return config_dir() / "hardware.yaml"


def profiles() -> list[str]:
    """Names of the hardware profiles in the config directory (``hardware.<name>.yaml``)."""
    return sorted(
        p.name[len("hardware.") : -len(".yaml")] for p in default_config_path().parent.glob("hardware.*.yaml")
    )


def profile_path(profile: str) -> Path:
    """``hardware.<profile>.yaml`` beside hardware.yaml; ValueError naming the profiles there."""
    path = default_config_path().parent / f"hardware.{profile}.yaml"
    if not path.is_file():
        raise ValueError(f"hardware profile {profile!r} not found ({path}); profiles: {profiles() or 'none'}")
    return path


def _user() -> str:
    try:
        return getpass.getuser()
    except Exception:  # no passwd entry (containers): uid is unique enough
        return str(os.getuid())


def expand_path(path: str) -> str:
    """``{user}`` -> login name, ``~`` -> home."""
    return os.path.expanduser(str(path).replace("{user}", _user()))


def bar_names_from_robot(robot_yaml: Path) -> list[str] | None:
    """Jamming bar names listed in config/robot.yaml, if that file lists them.

    Accepted forms: a top-level ``jamming_bars`` / ``bars`` list of names (or of dicts
    with ``name``), or ``patches`` entries carrying a ``bars`` list. None if absent.
    """
    if not robot_yaml.is_file():
        return None
    data = yaml.safe_load(robot_yaml.read_text()) or {}
    if not isinstance(data, dict):
        return None

    def names(items):
        out = []
        for it in items or []:
            if isinstance(it, str):
                out.append(it)
            elif isinstance(it, dict) and "name" in it:
                out.append(str(it["name"]))
        return out

    for key in ("jamming_bars", "bars"):
        if key in data:
            got = names(data[key] if not isinstance(data[key], dict) else data[key].get("names"))
            if got:
                return got
    patches = data.get("patches")
    if isinstance(patches, list):
        got = [b for p in patches if isinstance(p, dict) for b in names(p.get("bars"))]
        if got:
            return got
    return None


def platform_limits_from_robot(robot_yaml: Path) -> tuple[float, float] | None:
    """``(min, max)`` platform travel [m] of config/robot.yaml's steppers (the innermost of
    their ``travel_min_m`` / ``travel_max_m``), or None when the file lists no steppers.

    The robot description is the one source of the platform limit: the planner and the
    predictor take it from there (``RobotDescription.upper_limits``), so the drivers and
    the emulator must too."""
    if not robot_yaml.is_file():
        return None
    data = yaml.safe_load(robot_yaml.read_text()) or {}
    steppers = data.get("steppers") if isinstance(data, dict) else None
    if not isinstance(steppers, list) or not steppers:
        return None
    try:
        lo = max(float(s["travel_min_m"]) for s in steppers)
        hi = min(float(s["travel_max_m"]) for s in steppers)
    except (KeyError, TypeError, ValueError):
        return None
    return lo, hi


def derive_bar_names(bars_per_patch) -> list[str]:
    """``patch_NN_<suffix>`` for every patch and suffix: 27 x len(bars_per_patch) names."""
    return [f"{p}_{s}" for p in PATCH_NAMES for s in bars_per_patch]


def validate(cfg: dict) -> dict:
    """Check the layout: known sections and board types, unique joints, all 27 actuators."""
    unknown = sorted(set(cfg) - set(SECTIONS))
    if unknown:
        raise ValueError(
            f"hardware config: unknown section(s) {', '.join(unknown)} (sections: {', '.join(SECTIONS)}); "
            "a driver's settings go in its parameter file, e.g. config/actuator_driver.yaml"
        )
    boards = cfg.get("boards")
    if not isinstance(boards, dict) or not boards:
        raise ValueError("hardware config: 'boards' must be a non-empty mapping")
    seen: dict[str, str] = {}
    for name, b in boards.items():
        if b.get("type") not in BOARD_TYPES:
            raise ValueError(f"hardware config: board {name!r} has unknown type {b.get('type')!r}")
        if "device" not in b:
            raise ValueError(f"hardware config: board {name!r} has no 'device'")
        chans = b["joints"] if b["type"] != "pneumatic" else b["bars"]
        if len(chans) > 255:
            raise ValueError(f"hardware config: board {name!r} has more than 255 channels")
        for j in chans:
            if j in seen:
                raise ValueError(f"hardware config: channel {j!r} on both {seen[j]!r} and {name!r}")
            seen[j] = name
    acts = [j for b in boards.values() if b["type"] == "actuator" for j in b["joints"]]
    if sorted(acts) != list(PATCH_NAMES):
        raise ValueError("hardware config: actuator boards must cover patch_01..patch_27 exactly once")
    return cfg


def load_config(
    path: str | os.PathLike | None = None,
    robot_yaml: str | os.PathLike | None = None,
    overrides: dict | None = None,
    profile: str | None = None,
) -> dict:
    """Read hardware.yaml, expand device paths, fill pneumatic bar names, validate.

    ``profile`` (e.g. ``robot``): ``hardware.<profile>.yaml`` of the config directory is merged
    over the file first (the robot PC's serial devices); None or "": the file alone.

    The platform limits are robot.yaml's stepper travel when that file lists steppers
    (:func:`platform_limits_from_robot`; hardware.yaml's own values only stand in where it
    does not), unless ``overrides`` set them.

    ``overrides`` is merged recursively (dicts) on top of the file, e.g. tests making
    the emulator faster: ``{"emulator": {"actuator": {"speed_m_s": 0.05}}}``.
    """
    path = Path(path) if path else default_config_path()
    if not path.is_file():
        raise ValueError(f"hardware config file not found: {path}")
    cfg = yaml.safe_load(path.read_text()) or {}
    if profile:
        cfg = merge(cfg, yaml.safe_load(profile_path(profile).read_text()) or {})
    if overrides:
        cfg = merge(cfg, overrides)
    robot = Path(robot_yaml) if robot_yaml else path.parent / "robot.yaml"
    travel = platform_limits_from_robot(robot)
    if travel is not None and not (overrides or {}).get("limits", {}).keys() & {"platform_min_m", "platform_max_m"}:
        cfg.setdefault("limits", {})
        cfg["limits"]["platform_min_m"], cfg["limits"]["platform_max_m"] = travel
    for b in cfg.get("boards", {}).values():
        b["device"] = expand_path(b.get("device", ""))
        b.setdefault("baud", 115200)
        if b.get("type") == "pneumatic" and not b.get("bars"):
            b["bars"] = bar_names_from_robot(robot) or derive_bar_names(b.get("bars_per_patch", ["a", "b"]))
    return validate(cfg)


def merge(base: dict, over: dict) -> dict:
    """Recursive dict merge; ``over`` wins. Returns a new dict."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def scanner_frame(cfg: dict) -> tuple[str, list[float], list[float]]:
    """(frame id, xyz [m], roll-pitch-yaw [rad]) of the 3D scanner: the frame of its clouds
    and that frame's pose in mannequin_base (hardware.yaml ``scanner``; the defaults where it
    says nothing: frame ``scanner`` at mannequin_base)."""
    sc = cfg.get("scanner") or {}
    frame = str(sc.get("frame_id", SCANNER_FRAME))
    xyz = [float(x) for x in sc.get("pose_xyz_m", (0.0, 0.0, 0.0))]
    rpy = [float(x) for x in sc.get("pose_rpy_rad", (0.0, 0.0, 0.0))]
    if not frame or len(xyz) != 3 or len(rpy) != 3:
        raise ValueError(
            f"hardware config: scanner needs a frame_id and 3 numbers in pose_xyz_m and pose_rpy_rad, got {sc!r}"
        )
    return frame, xyz, rpy


def boards_of_type(cfg: dict, board_type: str) -> dict:
    """``{name: board_cfg}`` of one type, in config order."""
    if board_type not in BOARD_TYPES:
        raise ValueError(f"unknown board type {board_type!r}")
    return {n: b for n, b in cfg["boards"].items() if b["type"] == board_type}
