"""Topic and service names of the stack, their message types, and the decision label that ties
messages together.

Every message about decision j of episode k carries the label ``"e<k>/d<j>"``: the
observation's ``layout.dim[0].label``, the command's ``header.frame_id``; the scene, the ground
truth, the policies' actions and the planner's decisions (contingency_msgs) carry it as their
``episode`` and ``decision`` fields (actions and decisions in ``header.frame_id`` too). Labels
order as (episode, decision).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

CLOCK = "/clock"
SCENE = "/sim/scene"
OBSERVATION = "/sim/observation"
EGO_ODOM = "/sim/ego_odom"
MARKERS = "/sim/markers"
TF = "/tf"                          # the moving frames: map -> ego, map -> target_<id>
TF_STATIC = "/tf_static"            # the fixed ones: map -> conflict_point (tf_frames.py)
EPISODE = "/sim/episode"
GROUND_TRUTH = "/sim/ground_truth"  # the hidden truth: recorder and evaluation only
SIM_START = "/sim/start"            # std_srvs/Trigger: start the episodes (autostart false)
COMMAND = "/planner/command"
DECISION = "/planner/decision"
PLANNER_POLICIES = "/planner/policies"
DIAGNOSTICS = "/diagnostics"

# Message types (``pkg/msg/Type``) of the topics above and of /policy/<name>/<leaf>.
TOPIC_TYPES = {
    CLOCK: "rosgraph_msgs/msg/Clock",
    SCENE: "contingency_msgs/msg/PerceivedScene",
    OBSERVATION: "std_msgs/msg/Float32MultiArray",
    EGO_ODOM: "nav_msgs/msg/Odometry",
    MARKERS: "visualization_msgs/msg/MarkerArray",
    TF: "tf2_msgs/msg/TFMessage",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
    EPISODE: "contingency_msgs/msg/EpisodeEvent",
    GROUND_TRUTH: "contingency_msgs/msg/GroundTruth",
    COMMAND: "geometry_msgs/msg/AccelStamped",
    DECISION: "contingency_msgs/msg/PlannerDecision",
    PLANNER_POLICIES: "contingency_msgs/msg/PlannerPolicies",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
}
POLICY_TYPES = {
    "action": "contingency_msgs/msg/PolicyAction",
    "description": "contingency_msgs/msg/PolicyDescription",
    "weights": "std_msgs/msg/UInt8MultiArray",
}
DESCRIPTION_TYPE = POLICY_TYPES["description"]

POLICY_PREFIX = "/policy/"
POLICY_LEAVES = ("action", "description", "weights")
POLICY_NAME_PATTERN = r"[A-Za-z][A-Za-z0-9_]{0,62}"
_POLICY_NAME = re.compile(rf"^{POLICY_NAME_PATTERN}$")
_POLICY_TOPIC = re.compile(rf"^/policy/({POLICY_NAME_PATTERN})/(action|description|weights)$")
_LABEL = re.compile(r"^e(\d{1,9})/d(\d{1,9})$")

MAP_FRAME = "map"
EGO_FRAME = "ego"


def valid_policy_name(name: str) -> bool:
    """A policy name is one ROS topic token: a letter, then letters, digits or underscores."""
    return bool(_POLICY_NAME.match(name))


def policy_topic(name: str, leaf: str) -> str:
    """``/policy/<name>/<leaf>`` for leaf in action, description, weights."""
    if leaf not in POLICY_LEAVES:
        raise ValueError(f"policy topic leaf must be one of {POLICY_LEAVES}, got {leaf!r}")
    if not valid_policy_name(name):
        raise ValueError(f"policy name {name!r} is not a valid topic token "
                         f"(pattern {POLICY_NAME_PATTERN})")
    return f"{POLICY_PREFIX}{name}/{leaf}"


def parse_policy_topic(topic: str) -> tuple[str, str] | None:
    """(name, leaf) of a ``/policy/<name>/<leaf>`` topic, None for any other topic."""
    m = _POLICY_TOPIC.match(topic)
    return (m.group(1), m.group(2)) if m else None


class LabelError(ValueError):
    """A decision label is not of the form ``e<episode>/d<decision>``."""


@dataclass(frozen=True, order=True)
class Label:
    episode: int
    decision: int

    def __str__(self) -> str:
        return f"e{self.episode}/d{self.decision}"

    @classmethod
    def parse(cls, text: str) -> Label:
        m = _LABEL.match(text)
        if m is None:
            shown = text if len(text) <= 40 else text[:40] + "..."
            raise LabelError(f"label {shown!r} is not of the form e<episode>/d<decision>")
        return cls(int(m.group(1)), int(m.group(2)))
