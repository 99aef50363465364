"""Where the package's configuration lives, and loading it.

On a robot PC the config files are installed under ``share/mannequin/config`` (found via the
ament index); in a source checkout (editable install) they are the repository's ``config/``.
``MANNEQUIN_CONFIG_DIR`` overrides both, for tests and experiments.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml

_REPO_CONFIG = Path(__file__).resolve().parents[2] / "config"


def config_dir() -> Path:
    """Directory holding ``robot.yaml`` and the node parameter files."""
    override = os.environ.get("MANNEQUIN_CONFIG_DIR")
    if override:
        return Path(override)
    if _REPO_CONFIG.is_dir():
        return _REPO_CONFIG
    try:  # installed by colcon: share/mannequin/config
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("mannequin")) / "config"
    except Exception as exc:  # noqa: BLE001 - any lookup failure means "not installed"
        raise FileNotFoundError("mannequin config directory not found: set MANNEQUIN_CONFIG_DIR") from exc


def config_path(name: str) -> Path:
    """Path of config file ``name`` (e.g. ``"robot.yaml"``); raises if it does not exist."""
    path = config_dir() / name
    if not path.exists():
        raise FileNotFoundError(f"config file {path} does not exist")
    return path


def load_yaml(name: str) -> dict[str, Any]:
    """Load config file ``name`` as a dict; ValueError naming the file if it is not YAML or not
    a mapping."""
    path = config_path(name)
    with open(path, encoding="utf-8") as fh:
        try:
            data = yaml.safe_load(fh)
        except yaml.YAMLError as exc:
            raise ValueError(f"config file {path} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"config file {path} must hold a mapping, got {type(data).__name__}")
    return data


def node_parameters(file_name: str, node_name: str, missing_ok: bool = False) -> dict[str, Any]:
    """The ``ros__parameters`` of ``node_name`` in a ROS 2 parameter YAML file (``missing_ok``:
    {} when the file does not exist, as for a node started without its file)."""
    if missing_ok and not (config_dir() / file_name).exists():
        return {}
    data = load_yaml(file_name)
    section = data.get(node_name) or data.get("/**") or {}
    return dict(section.get("ros__parameters", {}))
