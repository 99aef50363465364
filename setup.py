"""ament_python package `mannequin` (src layout).

Node executables install into lib/mannequin (what `ros2 run mannequin <node>` looks for);
config/ and launch_scripts/ install under share/mannequin.
"""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "mannequin"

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

setup(
    name=PACKAGE,
    version="0.1.0",
    package_dir={"": "src"},
    packages=find_packages("src", exclude=["mannequin_interfaces*"]),
    package_data={"mannequin": ["data/*.npz", "data/*.json", "data/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        (
            "share/" + PACKAGE + "/config",
            glob("config/*.yaml") + glob("config/*.npz") + glob("config/*.urdf") + glob("config/*.rviz"),
        ),
        ("share/" + PACKAGE + "/launch_scripts", glob("launch_scripts/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="mannequin developers",
    maintainer_email="dev@mannequin.invalid",
    description="Control stack of a shape-changing robotic mannequin shoulder.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"{n} = mannequin.nodes.{n}:main" for n in NODES]
        + [
            "mannequin = mannequin.cli.main:main",
            "mannequin_launch = mannequin.launching:main",
        ],
    },
)
