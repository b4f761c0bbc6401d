"""Launch the contingency stack with a full ROS 2 install:

    ros2 launch contingency_ros contingency.launch.py [params_file:=...] [mode:=realtime]
        [seed:=3] [episodes:=20] [record:=true] [bag_dir:=bags]

Starts sim_node, one policy_node per section of the params file that holds a ``checkpoint``
(pi_star and pi1 in config/stack.yaml), planner_node and, with record:=true, recorder_node, all
with the same params file that ``contingency-stack`` uses. Launch arguments override the file.
"""
# ruff: noqa: I001  (ruff takes the source tree's launch/ folder for the ROS `launch` package)

from __future__ import annotations

import os

import yaml
from ament_index_python.packages import get_package_share_directory
from launch import LaunchContext, LaunchDescription  # type: ignore[attr-defined,unused-ignore]
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "contingency_ros"


def _nodes(context: LaunchContext) -> list[Node]:
    params_file = LaunchConfiguration("params_file").perform(context)
    with open(params_file) as f:
        sections = {str(k).lstrip("/"): (v or {}).get("ros__parameters", {})
                    for k, v in (yaml.safe_load(f) or {}).items()}
    # Node-qualified -p: a parameters dict would be a "/**" value, which loses to the file's
    # sim_node section whatever the order.
    sim_overrides = [arg for key in ("mode", "seed", "episodes") for arg in (
        "-p", f"sim_node:{key}:={LaunchConfiguration(key).perform(context)}")]
    nodes = [Node(package=PACKAGE, executable="sim_node", name="sim_node", output="screen",
                  parameters=[params_file], ros_arguments=sim_overrides)]
    for name, params in sections.items():
        if name != "**" and "checkpoint" in params:
            nodes.append(Node(package=PACKAGE, executable="policy_node", name=name,
                              output="screen", parameters=[params_file]))
    planner_seed = LaunchConfiguration("planner_seed").perform(context) or \
        LaunchConfiguration("seed").perform(context)
    nodes.append(Node(package=PACKAGE, executable="planner_node", name="planner_node",
                      output="screen", parameters=[params_file],
                      ros_arguments=["-p", f"planner_node:seed:={planner_seed}"]))
    if LaunchConfiguration("record").perform(context).lower() in ("true", "1", "yes"):
        bag_dir = LaunchConfiguration("bag_dir").perform(context)
        nodes.append(Node(package=PACKAGE, executable="recorder_node", name="recorder_node",
                          output="screen", parameters=[params_file],
                          ros_arguments=["-p", f"recorder_node:output_dir:={bag_dir}"]))
    return nodes


def generate_launch_description() -> LaunchDescription:
    share = get_package_share_directory(PACKAGE)
    return LaunchDescription([
        DeclareLaunchArgument("params_file",
                              default_value=os.path.join(share, "config", "stack.yaml"),
                              description="ROS params file of every node"),
        DeclareLaunchArgument("mode", default_value="lockstep",
                              description="sim mode: lockstep | realtime"),
        DeclareLaunchArgument("seed", default_value="0", description="run seed S"),
        DeclareLaunchArgument("planner_seed", default_value="",
                              description="seed of the planner's sampling (default: seed)"),
        DeclareLaunchArgument("episodes", default_value="0",
                              description="episodes to run (0 = forever)"),
        DeclareLaunchArgument("record", default_value="false",
                              description="start recorder_node"),
        DeclareLaunchArgument("bag_dir", default_value="bags",
                              description="where the recorder writes"),
        OpaqueFunction(function=_nodes),
    ])
