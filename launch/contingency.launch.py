"""Launch the contingency stack:

    ros2 launch contingency_ros contingency.launch.py [params_file:=...] [mode:=realtime]
        [seed:=3] [planner_seed:=7] [world:=sumo] [episodes:=20] [record:=true] [bag_dir:=bags]
        [view:=true] [view_port:=8765] [activate:=false]

Starts the nodes ``contingency-stack`` starts, from the same params file (default
``share/contingency_ros/config/stack.yaml``): sim_node, one policy_node per section that holds a
``checkpoint`` (pi_star, pi1_rbinit and pi2_rbinit; config/paper_pair.yaml: pi_star and
pi1_rbinit), planner_node, with record:=true recorder_node, with view:=true viewer_node (the stack
live in Foxglove on ws://localhost:8765, docs/view.md), and stack_summary, which waits until the
graph is up (every policy mirrored by the planner, the recorder subscribed), starts the episodes
through /sim/start and prints one line per episode and the summary, as ``contingency-stack`` does.
sim_node, the policy nodes and planner_node are managed (lifecycle) nodes started with
``activate_on_start:=false``: stack_summary configures and activates them first (the sim, the
policies, the planner); activate:=false leaves them unconfigured, for ``ros2 lifecycle set``
(stack_summary prints the commands and starts the episodes once they are up). With episodes:=N the
sim exits after the N-th episode and launch then stops every node; episodes:=0 runs until Ctrl-C.

Every launch argument wins over the params file. launch_ros puts a Node's ``parameters`` after
its ``ros_arguments`` on the command line, and a ``parameters=[{...}]`` dict becomes a ``/**``
section, which loses to the file's node section whatever the order; so each node gets
``--ros-args --params-file <file> -p <node>:<name>:=<value>``, as ``contingency-stack`` passes
them: the file first, then node-qualified values, the later of which wins.
"""
# ruff: noqa: I001  (ruff takes the source tree's launch/ folder for the ROS `launch` package)

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ament_index_python.packages import get_package_share_directory
from launch import Action, LaunchContext, LaunchDescription  # type: ignore[attr-defined,unused-ignore]
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    LogInfo,
    OpaqueFunction,
    RegisterEventHandler,
    TimerAction,
)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from contingency_ros.cli.stack import MANAGED, StackError, managed_nodes, read_config, stack_nodes
from contingency_ros.ros.processes import ros_value

PACKAGE = "contingency_ros"
FINISH_TIMEOUT_S = 5.0    # after the sim or stack_summary exits: how long the other may take
TRUE = ("true", "1", "yes", "on")
FALSE = ("false", "0", "no", "off", "")


def _arg(context: LaunchContext, name: str) -> str:
    return str(LaunchConfiguration(name).perform(context)).strip()


def _int_arg(context: LaunchContext, name: str, default: int | None = None) -> int:
    text = _arg(context, name)
    if not text and default is not None:
        return default
    try:
        value = int(text)
    except ValueError:
        raise RuntimeError(f"launch argument {name}:={text!r}: expected an integer") from None
    if value < 0:
        raise RuntimeError(f"launch argument {name}:={value}: must be >= 0")
    return value


def _bool_arg(context: LaunchContext, name: str) -> bool:
    text = _arg(context, name).lower()
    if text not in TRUE + FALSE:
        raise RuntimeError(f"launch argument {name}:={text!r}: expected true or false")
    return text in TRUE


def _ros_arguments(node_name: str, params_file: str, overrides: dict[str, Any]) -> list[str]:
    args = ["--params-file", params_file]
    for key, value in overrides.items():
        args += ["-p", f"{node_name}:{key}:={ros_value(value)}"]
    return args


class _StopWhenDone:
    """Ends the launch once the stack is done: when the sim (after its last episode,
    ``exit_when_done``) and stack_summary (after printing it) have both exited, or
    ``FINISH_TIMEOUT_S`` after the first of them did; at once when either fails (the others
    then get SIGINT, and SIGTERM and SIGKILL after launch's sigterm_timeout / sigkill_timeout).
    Waiting for both means that neither is sent SIGINT while it finishes by itself."""

    def __init__(self, *processes: Node) -> None:
        self.running = list(processes)

    def handlers(self) -> list[Action]:
        return [RegisterEventHandler(OnProcessExit(target_action=p, on_exit=self.on_exit))
                for p in self.running]

    def on_exit(self, event: Any, context: LaunchContext) -> list[Action] | None:
        if context.is_shutdown:
            return None
        self.running = [p for p in self.running if p is not event.action]
        name, code = event.action.name, event.returncode
        if code != 0:
            # Raised, launch stops every process and `ros2 launch` exits 1 (a Shutdown event
            # would exit 0, as if the run had been fine).
            raise RuntimeError(f"{name} exited with code {code}: stopping the stack")
        if not self.running:
            why = "the episodes are done"
        else:
            why = (f"{name} exited, {', '.join(p.name for p in self.running)} did not "
                   f"within {FINISH_TIMEOUT_S:g} s")
            return [TimerAction(period=FINISH_TIMEOUT_S, actions=[
                LogInfo(msg=f"{why}: stopping the stack"), EmitEvent(event=Shutdown(reason=why))])]
        return [LogInfo(msg=f"{why}: stopping the stack"), EmitEvent(event=Shutdown(reason=why))]


def _stack(context: LaunchContext) -> list[Action]:
    params_file = os.path.abspath(_arg(context, "params_file"))
    mode = _arg(context, "mode")
    world = _arg(context, "world")
    seed = _int_arg(context, "seed")
    planner_seed = _int_arg(context, "planner_seed", default=seed)
    episodes = _int_arg(context, "episodes")
    record = _bool_arg(context, "record")
    bag_dir = os.path.abspath(_arg(context, "bag_dir") or "bags")
    view = _bool_arg(context, "view")
    view_port = _arg(context, "view_port")
    activate = _bool_arg(context, "activate")
    try:
        specs = stack_nodes(read_config(Path(params_file)), record, view=view)
    except StackError as exc:
        raise RuntimeError(f"params_file:={params_file}: {exc}") from None
    n_policies = sum(spec.executable == "policy_node" for spec in specs)
    overrides: dict[str, dict[str, Any]] = {
        # As contingency-stack: autostart off, stack_summary starts the episodes once the graph
        # is up, so that none begins before the planner has its policies or before
        # stack_summary and, when recording, the recorder listen (the sim itself also holds
        # the start until the recorder has subscribed).
        "sim_node": {"mode": mode, "seed": seed, "episodes": episodes,
                     **({"world": world} if world else {}),
                     "exit_when_done": episodes > 0, "autostart": False,
                     "min_usable_policies": n_policies,
                     **({"wait_for_recorder": "recorder_node"} if record else {})},
        "planner_node": {"seed": planner_seed},
        "recorder_node": {"output_dir": bag_dir},
        "viewer_node": {"port": _int_arg(context, "view_port")} if view_port else {},
    }
    actions: list[Action] = []
    policies: list[str] = []
    sim: Node | None = None
    for spec in specs:
        values = {**overrides.get(spec.executable, {}),
                  **({"activate_on_start": False} if spec.executable in MANAGED else {})}
        node = Node(package=PACKAGE, executable=spec.executable, name=spec.name,
                    output="screen",
                    ros_arguments=_ros_arguments(spec.name, params_file, values))
        actions.append(node)
        if spec.executable == "sim_node":
            sim = node
        elif spec.executable == "policy_node":
            policies.append(str(spec.params["policy_name"]))
    assert sim is not None
    summary = Node(package=PACKAGE, executable="stack_summary", name="stack_summary",
                   output="screen", output_format="{line}",
                   arguments=["--episodes", str(episodes), "--policies", ",".join(policies),
                              "--start", *(["--record"] if record else []),
                              "--managed", ",".join(managed_nodes(specs)),
                              *([] if activate else ["--no-activate"])])
    actions += [summary, *_StopWhenDone(sim, summary).handlers()]
    return actions


def generate_launch_description() -> LaunchDescription:
    share = get_package_share_directory(PACKAGE)
    return LaunchDescription([
        DeclareLaunchArgument("params_file",
                              default_value=os.path.join(share, "config", "stack.yaml"),
                              description="ROS params file of every node"),
        DeclareLaunchArgument("mode", default_value="lockstep",
                              description="sim mode: lockstep | realtime"),
        DeclareLaunchArgument("seed", default_value="0", description="run seed S"),
        DeclareLaunchArgument("world", default_value="",
                              description="the world sim_node drives in: packaged or sumo "
                                          "(default: the params file's)"),
        DeclareLaunchArgument("planner_seed", default_value="",
                              description="seed of the planner's sampling (default: seed)"),
        DeclareLaunchArgument("episodes", default_value="0",
                              description="episodes to run, then stop every node "
                                          "(0 = until Ctrl-C)"),
        DeclareLaunchArgument("record", default_value="false",
                              description="start recorder_node: one MCAP bag per episode"),
        DeclareLaunchArgument("bag_dir", default_value="bags",
                              description="where the recorder writes (relative to the "
                                          "working directory)"),
        DeclareLaunchArgument("view", default_value="false",
                              description="start viewer_node: the stack live in Foxglove "
                                          "(needs foxglove-sdk)"),
        DeclareLaunchArgument("view_port", default_value="",
                              description="viewer_node's WebSocket port (default: its port "
                                          "parameter, 8765)"),
        DeclareLaunchArgument("activate", default_value="true",
                              description="configure and activate the managed nodes (sim, "
                                          "policies, planner); false: leave them unconfigured "
                                          "for ros2 lifecycle set"),
        OpaqueFunction(function=_stack),
    ])
