"""ros2 launch file of the mannequin node graph (robot PC with ROS 2 Jazzy installed).

    ros2 launch mannequin mannequin.launch.py hardware:=robot  # the robot (config/hardware.robot.yaml's devices)
    ros2 launch mannequin mannequin.launch.py mock:=true       # emulated boards and scanner

The nodes, their parameter files, overrides and respawn policy are config/graph.yaml's, the
file ``mannequin_launch`` (the project's launcher for machines without ``ros2 launch``) reads
too (``mannequin.launching.launch_node_arguments``). Parameter files come from
``share/mannequin/config`` (``config:=DIR`` overrides). The lifecycle drivers configure and
activate themselves (``autostart: true``, retrying until their devices answer), so no
lifecycle manager is needed and mock_hardware may come up after them.
"""

import os
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node

from mannequin.launching import GRAPH_FILE, launch_node_arguments, parse_graph

PACKAGE = "mannequin"


def _graph(context, *args, **kwargs):
    import yaml

    config = Path(LaunchConfiguration("config").perform(context))
    hardware = LaunchConfiguration("hardware").perform(context)
    specs, _ = parse_graph(yaml.safe_load((config / GRAPH_FILE).read_text()))
    actions = [LogInfo(msg=f"mannequin: {len(specs)} nodes of {config / GRAPH_FILE}")]
    for spec in specs:
        kw = launch_node_arguments(spec, config, hardware)
        if spec.mock_only:
            kw["condition"] = IfCondition(LaunchConfiguration("mock"))
        actions.append((LifecycleNode if spec.ready_lifecycle else Node)(**kw))
    return actions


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
                description="directory of graph.yaml and the node parameter files",
            ),
            # Nodes that read config files themselves (robot.yaml, hardware.yaml) read the same dir.
            SetEnvironmentVariable("MANNEQUIN_CONFIG_DIR", LaunchConfiguration("config")),
            OpaqueFunction(function=_graph),
        ]
    )
