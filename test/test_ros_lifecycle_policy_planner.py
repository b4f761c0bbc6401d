"""The planner drops a policy the moment its node leaves the active state, through real
processes over DDS: a lockstep stack (sim, pi_star, pi1, planner; hundreds of decisions a
second), pi1 deactivated with a lifecycle_msgs/ChangeState call while episodes run, then
activated again.

The planner republishes /planner/policies (``wall_time_s``: its wall clock) from the callback of
pi1's transition event, so that listing's time is when pi1 stopped being usable there. A
decision's scene arrived at the planner ``latency_ms`` before its command went out, and the
decision is published right after the command: its DDS source timestamp (the planner's wall
clock) minus its latency is the scene's arrival, to well under a millisecond. A decision whose
scene arrived after the event must not plan with pi1; every decision must have its command
(the sim, lockstep, applies its fallback after ``command_timeout_s`` without one, and counts
those decisions in its episode events).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from geometry_msgs.msg import AccelStamped
from lifecycle_msgs.msg import Transition
from rclpy.qos import QoSProfile, ReliabilityPolicy

from contingency_msgs.msg import PlannerDecision, PlannerPolicies
from contingency_ros.ros import managed, qos, topics
from contingency_ros.ros.convert import parse_planner_policies
from contingency_ros.ros.message_info import source_timestamp_ns, subscribe_with_info
from contingency_testing.stack import NodeSet, Probe, write_checkpoints

DOMAIN = 147
WINDOW_S = 3.0      # decisions collected after the transition


def test_planner_drops_a_deactivated_policy_at_its_transition(tmp_path: Path) -> None:
    models = write_checkpoints(tmp_path / "models", [("pi_star", "optimal", 0),
                                                     ("pi1", "contingency", 1)])
    nodes = NodeSet(DOMAIN, tmp_path / "logs")
    probe = Probe(DOMAIN)
    m = probe.monitor
    decisions: list[dict[str, Any]] = []      # label, arrival (wall s), policies, source
    commands: set[str] = set()
    listings: list[dict[str, Any]] = []

    def on_decision(msg: PlannerDecision, info: dict[str, Any]) -> None:
        sent_s = source_timestamp_ns(info, time.time_ns()) / 1e9
        decisions.append({"label": msg.header.frame_id,
                          "arrival": sent_s - float(msg.latency_ms) / 1e3,
                          "policies": [str(p.name) for p in msg.policies],
                          "source": str(msg.source)})

    # Deep queues: the test process must not lose a decision or a command while it is busy.
    deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    subscribe_with_info(m, PlannerDecision, topics.DECISION, on_decision, deep)
    m.create_subscription(AccelStamped, topics.COMMAND,
                          lambda c: commands.add(c.header.frame_id), deep)
    m.create_subscription(PlannerPolicies, topics.PLANNER_POLICIES,
                          lambda p: listings.append(parse_planner_policies(p)), qos.LATCHED)

    def check() -> None:
        for p in nodes.procs:
            if p.poll() is not None and not p.stopping:
                raise AssertionError(f"{p.name} died ({p.poll()}):\n{nodes.logs()}")

    def wait(done: Any, timeout_s: float = 30.0) -> bool:
        return probe.wait(done, timeout_s, check)

    def change(transition: int) -> bool:
        return managed.change_state(m, "/policy_pi1", transition, lambda d: wait(d, 15.0))

    def pi1(listing: dict[str, Any]) -> dict[str, Any]:
        return next((p for p in listing["policies"] if p["name"] == "pi1"), {})

    try:
        nodes.start("sim_node", "sim_node", {"seed": 4, "command_timeout_s": 2.0,
                                             "min_usable_policies": 2})
        nodes.start("planner_node", "planner_node",
                    {"policies": ["pi_star:optimal", "pi1:contingency"]})
        for name, role in (("pi_star", "optimal"), ("pi1", "contingency")):
            nodes.start("policy_node", f"policy_{name}", {
                "policy_name": name, "role": role, "checkpoint": str(models / name)})
        assert wait(lambda: m.usable_policies() == ["pi_star", "pi1"]
                    and sum("pi1" in d["policies"] for d in decisions) > 50, 90.0), \
            nodes.logs()

        since, since_wall, seen = time.monotonic(), time.time(), len(listings)
        assert change(Transition.TRANSITION_DEACTIVATE)
        done_wall = time.time()

        def dropped_listings() -> list[dict[str, Any]]:
            # Listings from before the request may show pi1 inactive at start-up too.
            return [li for li in listings[seen:] if pi1(li).get("state") == "inactive"
                    and li["wall_time_s"] >= since_wall]

        assert wait(lambda: dropped_listings() != []), (m.policies, nodes.logs())
        dropped = dropped_listings()[0]
        event_wall = dropped["wall_time_s"]
        assert dropped["usable"] == ["pi_star"]
        assert "active -> deactivating" in pi1(dropped)["reason"], pi1(dropped)
        m.spin_for(WINDOW_S)
        after = [d for d in decisions if d["arrival"] > event_wall]
        late = [d["label"] for d in after if "pi1" in d["policies"]]
        before = [d for d in decisions if d["arrival"] <= event_wall]
        timeouts = len(m.problems("command_timeout", since))
        windowed = len(decisions)

        assert change(Transition.TRANSITION_ACTIVATE)
        again = time.monotonic()
        assert wait(lambda: m.usable_policies() == ["pi_star", "pi1"]), (m.policies,
                                                                          nodes.logs())
        n = len(decisions)
        assert wait(lambda: sum("pi1" in d["policies"] for d in decisions[n:]) >= 20), \
            nodes.logs()
        timeouts += len(m.problems("command_timeout", again))
        # The sim's own count: decisions its fallback drove for want of a command.
        fallback = sum(int(r.end["fallback_decisions"]) for r in m.episodes.values()
                       if r.end is not None and (r.end_received_s or 0.0) >= since)
        # What this process saw: a reliable keep-last writer may overwrite a command before a
        # busy test process took it, so a label missing here is reported, not counted.
        unseen = [d["label"] for d in decisions[:windowed] if d["label"] not in commands]
    finally:
        probe.close()
        nodes.stop()
        assert not [p.name for p in nodes.procs if p.running]

    print(f"\npi1 deactivated: the planner listed it inactive {event_wall - done_wall:+.4f} s "
          f"after the ChangeState response reached the test; {len(after)} decisions in the "
          f"{WINDOW_S:g} s after the event")
    print(f"decisions planned with the deactivated policy after its transition: {len(late)}")
    print(f"decisions without a command: {fallback} driven by the sim's fallback, {timeouts} "
          f"sim command timeouts ({len(unseen)} commands this process did not receive: "
          f"{unseen[:5]})")
    assert len(after) >= 100, len(after)
    assert any("pi1" in d["policies"] for d in before)
    assert late == [], late[:10]
    assert fallback == 0 and timeouts == 0, (fallback, timeouts)
