"""QoS profiles of every topic of the stack (docs/runtime.md has the table)."""

from __future__ import annotations

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

# Offered by a policy node's action publisher; the planner requests a longer lease (offered must
# not exceed requested), and the requested lease is what sets the detection time after SIGKILL
# (measured: the requested lease, to the millisecond). rmw_fastrtps announces liveliness every
# 2/3 of the offered lease, so a short offer leaves several announcements per requested lease:
# a starved machine must lose all of them to drop a live policy.
POLICY_LIVELINESS_OFFERED_S = 0.25
POLICY_LIVELINESS_REQUESTED_S = 0.75


def _reliable(depth: int, latched: bool = False) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


# Per-decision data: reliable, so that lockstep never loses a step.
STATE = _reliable(10)
# Sim time: depth 1 (only the newest matters); reliable is compatible with the best-effort
# subscription rclpy's TimeSource makes.
CLOCK = _reliable(1)
MARKERS = _reliable(1)
# tf2's own broadcasters' profiles: /tf reliable volatile [100], /tf_static reliable and
# transient_local [1] (one message holding every fixed transform).
TF = _reliable(100)
TF_STATIC = _reliable(1, latched=True)
# Episode events: a late joiner (planner, recorder, stack) gets the recent history.
EPISODE = _reliable(50, latched=True)
# Policy advertisement: description and weights are latched, one sample each.
LATCHED = _reliable(1, latched=True)
DECISION = _reliable(50)
# The hidden truth, per decision: latched so that a late recorder gets the current one.
GROUND_TRUTH = _reliable(10, latched=True)
DIAGNOSTICS = _reliable(50)


def action_publisher(lease_s: float = POLICY_LIVELINESS_OFFERED_S) -> QoSProfile:
    """A policy node's action publisher: AUTOMATIC liveliness, so a SIGKILLed node is noticed
    after the subscriber's lease instead of Fast DDS's 20 s participant lease."""
    q = _reliable(10)
    q.liveliness = LivelinessPolicy.AUTOMATIC
    q.liveliness_lease_duration = Duration(seconds=lease_s)
    return q


def action_subscription(lease_s: float = POLICY_LIVELINESS_REQUESTED_S) -> QoSProfile:
    q = _reliable(10)
    q.liveliness = LivelinessPolicy.AUTOMATIC
    q.liveliness_lease_duration = Duration(seconds=lease_s)
    return q
