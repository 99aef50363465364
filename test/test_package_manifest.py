"""package.xml for the robot PC's `rosdep install --from-paths . --ignore-src`: every dependency
is a rosdep key with a rule on Ubuntu noble or a ROS package released in Jazzy (test data read
from ros/rosdistro: test/data/rosdep_keys.yaml), and every third-party module that src/ and
launch_scripts/ import is installed by a declared key, or by pip from requirements.txt where
rosdistro has no key."""

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
KEYS = yaml.safe_load((Path(__file__).parent / "data" / "rosdep_keys.yaml").read_text())
DEPEND_TAGS = ("depend", "build_depend", "exec_depend", "test_depend", "buildtool_depend", "build_export_depend")


def _declared():
    root = ET.parse(REPO / "package.xml").getroot()
    return {tag: [e.text.strip() for e in root.findall(tag)] for tag in DEPEND_TAGS}


def _imports(paths):
    """Top-level module names imported (absolute imports) by the Python files under ``paths``."""
    found = {}
    for base in paths:
        for p in sorted(base.rglob("*.py")) if base.is_dir() else [base]:
            for node in ast.walk(ast.parse(p.read_text(), str(p))):
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                for n in names:
                    found.setdefault(n.split(".")[0], str(p.relative_to(REPO)))
    return found


def _third_party(found):
    return {m: p for m, p in found.items() if m not in sys.stdlib_module_names and m != "mannequin"}


def test_every_dependency_is_a_known_rosdep_key_or_ros_package():
    known = set(KEYS["rosdep"]) | set(KEYS["ros_packages"]) | set(KEYS["workspace"])
    declared = _declared()
    unknown = {tag: [k for k in keys if k not in known] for tag, keys in declared.items()}
    assert not any(unknown.values()), (
        f"package.xml keys not in rosdistro {KEYS['rosdistro_commit'][:10]} (test/data/rosdep_keys.yaml): {unknown}"
    )
    assert sum(map(len, declared.values())) == len({k for keys in declared.values() for k in keys})  # no repeats


def test_every_third_party_import_is_declared():
    exec_keys = set(_declared()["exec_depend"])
    used = _third_party(_imports([REPO / "src" / "mannequin", REPO / "launch_scripts"]))
    requirements = {
        re.split(r"[=<>;\s\[]", line, maxsplit=1)[0].lower()
        for line in (REPO / "requirements.txt").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    }
    problems = []
    for module, where in sorted(used.items()):
        if module in KEYS["imports"]:
            if KEYS["imports"][module] not in exec_keys:
                problems.append(f"{module} ({where}): key {KEYS['imports'][module]} is not an exec_depend")
        elif module in KEYS["pip_only"]:
            if KEYS["pip_only"][module].lower() not in requirements:
                problems.append(
                    f"{module} ({where}): no rosdep key, and {KEYS['pip_only'][module]} not in requirements.txt"
                )
        else:
            problems.append(f"{module} ({where}): not in test/data/rosdep_keys.yaml (imports or pip_only)")
    assert not problems, "\n".join(problems)
    # and nothing declared that the code does not import (a stale key would install for nothing)
    runtime_keys = {KEYS["imports"][m] for m in used if m in KEYS["imports"]}
    assert exec_keys == runtime_keys, (sorted(exec_keys - runtime_keys), sorted(runtime_keys - exec_keys))


def test_the_import_scan_finds_what_the_package_imports():
    # the scan is not vacuous: it finds the modules this very package is known to import
    used = _third_party(_imports([REPO / "src" / "mannequin", REPO / "launch_scripts"]))
    assert {"numpy", "rclpy", "open3d", "launch_ros", "cobs", "distributed"} <= set(used)
    assert "os" not in used and "mannequin" not in used


def _names(requirements_file: str) -> set[str]:
    """Distribution names (lower case) a requirements file lists."""
    return {
        re.split(r"[=<>;\s\[]", line, maxsplit=1)[0].lower()
        for line in (REPO / requirements_file).read_text().splitlines()
        if line.strip() and not line.startswith("#")
    }


def test_the_robot_pc_venv_gets_what_rosdep_skips_and_nothing_apt_provides():
    """scripts/setup.sh's robot-PC route: rosdep skips package.xml's pip keys and .venv gets them
    (and the imports rosdistro has no key for) from requirements-robot.txt; the Python packages
    apt installs (APT_PYTHON) are never pip-installed there."""
    import importlib.metadata

    setup_sh = (REPO / "scripts" / "setup.sh").read_text()
    apt_python = {n.lower() for n in re.search(r'^APT_PYTHON="([^"]*)"', setup_sh, re.M).group(1).split()}
    robot = _names("requirements-robot.txt")
    keys = {k for tag in DEPEND_TAGS for k in _declared()[tag]}
    for key in sorted(k for k in keys if k.endswith("-pip")):
        name = KEYS["rosdep"][key].removeprefix("pip:").lower()
        assert name in robot or f"{name}-cpu" in robot, (key, name)
    assert {d.lower() for d in KEYS["pip_only"].values()} <= robot
    assert not robot & apt_python, robot & apt_python
    # every apt key of a Python import is a distribution setup.sh pins as apt's
    distributions = importlib.metadata.packages_distributions()
    for module, key in KEYS["imports"].items():
        if key.startswith("python3-") and not key.endswith("-pip"):
            assert {d.lower() for d in distributions[module]} & apt_python, (module, key)
