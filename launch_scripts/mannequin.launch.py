"""ros2 launch file of the mannequin node graph (robot PC with ROS 2 Jazzy installed).

    ros2 launch mannequin mannequin.launch.py hardware:=robot  # the robot (config/hardware.robot.yaml's devices)
    ros2 launch mannequin mannequin.launch.py mock:=true       # emulated boards and scanner

Parameter files come from ``share/mannequin/config`` (``config:=DIR`` overrides). The same
graph is listed in ``config/graph.yaml``, which ``mannequin_launch`` (the project's launcher
for machines without ``ros2 launch``) reads; test/test_launching.py keeps the two equal.
Every node but mock_hardware respawns (at most 3 times, 1 s later), as graph.yaml says.
The lifecycle drivers configure and activate themselves (``autostart: true``, retrying
until their devices answer), so no lifecycle manager is needed and mock_hardware may come
up after them.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node

PACKAGE = "mannequin"


def _params(config_dir, *files, **overrides):
    """Existing parameter files of ``config_dir`` (a missing one: built-in defaults), then overrides."""
    found = [os.path.join(config_dir, f) for f in files if os.path.isfile(os.path.join(config_dir, f))]
    return found + ([overrides] if overrides else [])


def _graph(context, *args, **kwargs):
    config_dir = LaunchConfiguration("config").perform(context)
    mock = IfCondition(LaunchConfiguration("mock"))
    hardware = LaunchConfiguration("hardware").perform(context)
    return [
        LogInfo(msg=f"mannequin: parameters from {config_dir}"),
        Node(
            package=PACKAGE,
            executable="mock_hardware",
            name="mock_hardware",
            output="screen",
            parameters=_params(config_dir, "mock_hardware.yaml"),
            condition=mock,
        ),
        LifecycleNode(
            package=PACKAGE,
            executable="actuator_driver",
            name="actuator_driver",
            namespace="",
            output="screen",
            respawn=True,
            respawn_delay=1.0,
            respawn_max_retries=3,
            parameters=_params(config_dir, "actuator_driver.yaml", autostart=True, hardware_profile=hardware),
        ),
        LifecycleNode(
            package=PACKAGE,
            executable="stepper_driver",
            name="stepper_driver",
            namespace="",
            output="screen",
            respawn=True,
            respawn_delay=1.0,
            respawn_max_retries=3,
            parameters=_params(config_dir, "stepper_driver.yaml", autostart=True, hardware_profile=hardware),
        ),
        Node(
            package=PACKAGE,
            executable="state_publisher",
            name="state_publisher",
            output="screen",
            respawn=True,
            respawn_delay=1.0,
            respawn_max_retries=3,
            parameters=_params(config_dir, "state_publisher.yaml"),
        ),
        LifecycleNode(
            package=PACKAGE,
            executable="jamming_controller",
            name="jamming_controller",
            namespace="",
            output="screen",
            respawn=True,
            respawn_delay=1.0,
            respawn_max_retries=3,
            parameters=_params(config_dir, "jamming_controller.yaml", autostart=True, hardware_profile=hardware),
        ),
        Node(
            package=PACKAGE,
            executable="deformation_predictor",
            name="deformation_predictor",
            output="screen",
            respawn=True,
            respawn_delay=1.0,
            respawn_max_retries=3,
            parameters=_params(config_dir, "deformation_predictor.yaml"),
        ),
        Node(
            package=PACKAGE,
            executable="scan_evaluator",
            name="scan_evaluator",
            output="screen",
            respawn=True,
            respawn_delay=1.0,
            respawn_max_retries=3,
            parameters=_params(config_dir, "scan_evaluator.yaml"),
        ),
        Node(
            package=PACKAGE,
            executable="shape_commander",
            name="shape_commander",
            output="screen",
            respawn=True,
            respawn_delay=1.0,
            respawn_max_retries=3,
            parameters=_params(config_dir, "shape_commander.yaml"),
        ),
        Node(
            package=PACKAGE,
            executable="trial_recorder",
            name="trial_recorder",
            output="screen",
            respawn=True,
            respawn_delay=1.0,
            respawn_max_retries=3,
            parameters=_params(config_dir, "trial_recorder.yaml"),
        ),
    ]


def generate_launch_description():
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "hardware",
                default_value="",
                description="drivers' hardware profile: config/hardware.<name>.yaml over hardware.yaml "
                "(robot: the robot PC's serial devices)",
            ),
            DeclareLaunchArgument(
                "mock", default_value="false", description="also start mock_hardware (emulated boards and scanner)"
            ),
            DeclareLaunchArgument(
                "config",
                default_value=os.path.join(get_package_share_directory(PACKAGE), "config"),
                description="directory of the node parameter files",
            ),
            # Nodes that read config files themselves (robot.yaml, hardware.yaml) read the same dir.
            SetEnvironmentVariable("MANNEQUIN_CONFIG_DIR", LaunchConfiguration("config")),
            OpaqueFunction(function=_graph),
        ]
    )
