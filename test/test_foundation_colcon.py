"""mannequin builds with colcon over the colcon-built interfaces, as on a robot PC, and installs
what `ros2 run` needs."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
NODES = [
    "mock_hardware",
    "actuator_driver",
    "stepper_driver",
    "state_publisher",
    "jamming_controller",
    "deformation_predictor",
    "scan_evaluator",
    "shape_commander",
    "trial_recorder",
]


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory):
    work = tmp_path_factory.mktemp("colcon")
    venv = Path(sys.executable).parent.parent
    env = dict(
        os.environ,
        AMENT_PREFIX_PATH=str(venv),
        CMAKE_PREFIX_PATH=str(venv),
        PATH=f"{venv / 'bin'}:{os.environ['PATH']}",
    )
    # mannequin_interfaces is built with colcon by scripts/setup.sh into the venv (the prefix
    # here); this builds mannequin on top of it, as on a robot PC after the interfaces
    cmd = [
        str(venv / "bin" / "colcon"),
        "--log-base",
        str(work / "log"),
        "build",
        "--base-paths",
        str(REPO),
        "--packages-select",
        "mannequin",
        "--build-base",
        str(work / "build"),
        "--install-base",
        str(work / "install"),
        "--event-handlers",
        "console_direct-",
        "console_cohesion-",
        "--cmake-args",
        f"-DPython3_EXECUTABLE={sys.executable}",
        "-DBUILD_TESTING=OFF",
    ]
    proc = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout}\n{proc.stderr}"
    assert "1 package finished" in proc.stdout, proc.stdout
    return work / "install"


def test_node_executables_installed_where_ros2_run_looks(colcon_install):
    lib = colcon_install / "mannequin" / "lib" / "mannequin"
    for exe in NODES + ["mannequin"]:
        assert (lib / exe).is_file(), f"{exe} missing in {lib}"
        assert os.access(lib / exe, os.X_OK)


def test_ament_index_and_share(colcon_install):
    share = colcon_install / "mannequin" / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "mannequin").is_file()
    assert (share / "mannequin" / "package.xml").is_file()
    assert any((share / "mannequin" / "config").glob("*.yaml"))
    for name in ("mannequin.urdf", "mannequin.rviz"):  # for robot_state_publisher and rviz2 -d
        assert (share / "mannequin" / "config" / name).is_file(), name
    iface = Path(sys.executable).parent.parent / "share"  # setup.sh's colcon install
    assert (iface / "ament_index" / "resource_index" / "packages" / "mannequin_interfaces").is_file()
    assert (iface / "mannequin_interfaces" / "srv" / "PredictDeformation.srv").is_file()
