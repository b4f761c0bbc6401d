"""What sim_node's lifecycle transitions make: its parameters declared (at construction, in
every state), the publishers that ``configure`` creates for the parameters it loaded, and the
graph snapshot its start reads while active."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from nav_msgs.msg import Odometry
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float32MultiArray
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import MarkerArray

from contingency_msgs.msg import EpisodeEvent, GroundTruth, PerceivedScene

from . import qos, topics
from .readiness import GraphSnapshot
from .runtime import ParameterError, declare, describe
from .sim_parameters import SIM_PARAMETERS, SimParameters
from .sim_start import SimStart


def declare_sim_parameters(node: Node, raise_error: bool) -> str:
    """Declare every sim parameter on ``node``; a refused value raises ParameterError with
    ``raise_error``, else the first refusal's text is returned ('' if none: configure fails
    with it)."""
    error = ""
    for spec in SIM_PARAMETERS:
        descriptor = describe(spec.text, read_only=spec.read_only,
                              float_range=spec.float_range, int_range=spec.int_range,
                              choices=spec.choices)
        try:
            if spec.string_array:
                node.declare_parameter(spec.name, Parameter.Type.STRING_ARRAY, descriptor)
            else:
                declare(node, spec.name, spec.default, descriptor, choices=spec.choices)
        except ParameterError as exc:
            if raise_error:
                raise
            error = error or str(exc)
    return error


def sim_parameters(node: Node) -> SimParameters:
    """The values the node's sim parameters have now."""
    values: dict[str, Any] = {}
    for spec in SIM_PARAMETERS:
        try:
            values[spec.name] = node.get_parameter(spec.name).value
        except ParameterUninitializedException:     # a string array left unset
            values[spec.name] = None
    return SimParameters.from_values(values)


def create_sim_publishers(node: Node, params: SimParameters) -> dict[str, Any]:
    """Topic -> publisher of every topic the sim publishes with ``params``."""
    types: list[tuple[str, Any, Any]] = [(topics.CLOCK, Clock, qos.CLOCK),
                                         (topics.SCENE, PerceivedScene, qos.STATE)]
    if params.ground_truth:
        types.append((topics.GROUND_TRUTH, GroundTruth, qos.GROUND_TRUTH))
    types += [(topics.OBSERVATION, Float32MultiArray, qos.STATE),
              (topics.EGO_ODOM, Odometry, qos.STATE),
              (topics.MARKERS, MarkerArray, qos.MARKERS),
              (topics.TF, TFMessage, qos.TF), (topics.TF_STATIC, TFMessage, qos.TF_STATIC),
              (topics.EPISODE, EpisodeEvent, qos.EPISODE)]
    return {topic: node.create_publisher(msg_type, topic, profile)
            for topic, msg_type, profile in types}


def graph_snapshot(node: Node, starter: SimStart, sub_command: Subscription,
                   pub_scene: Publisher) -> GraphSnapshot:
    """What the start depends on, from ``node``'s view of the graph."""
    def nodes(infos: Iterable[Any]) -> set[tuple[str, str]]:
        return {(i.node_namespace, i.node_name) for i in infos}

    return starter.snapshot(
        sub_command.get_publisher_count() > 0 and pub_scene.get_subscription_count() > 0,
        node.count_publishers(topics.PLANNER_POLICIES) > 0,
        lambda t: nodes(node.get_subscriptions_info_by_topic(t)),
        lambda t: nodes(node.get_publishers_info_by_topic(t)))
