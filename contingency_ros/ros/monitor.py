"""An observer of a running stack: episode events, planner decisions, the planner's policy set,
diagnostics and the ground truth (each episode's mu), collected per episode. Used by
``contingency-stack``, the bench and the tests; an evaluation tool, so it may read the truth.
"""

from __future__ import annotations

import itertools
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger

from contingency_msgs.msg import EpisodeEvent, GroundTruth, PlannerDecision, PlannerPolicies

from . import qos, topics
from .convert import MessageError, parse_decision, parse_episode_event, parse_planner_policies
from .diagnostics import CALLBACK_EXCEPTION


@dataclass
class EpisodeRecord:
    """One episode as the stack saw it: the sim's start and end events and the planner's
    decisions (in decision order)."""

    episode: int
    seed: int | None = None
    mu: list[int] | None = None
    end: dict[str, Any] | None = None
    chosen: dict[int, str] = field(default_factory=dict)      # decision index -> policy name
    sources: Counter[str] = field(default_factory=Counter)
    end_received_s: float | None = None     # monotonic time the end event arrived

    @property
    def complete(self) -> bool:
        """Ended, and every decision's message has arrived."""
        return self.end is not None and len(self.chosen) >= int(self.end["steps"])

    def ready(self, now_s: float, grace_s: float) -> bool:
        """Ended, and complete or ``grace_s`` past its end event (decision messages travel on
        another topic and may arrive after the sim's end event; a lost one is not waited for
        forever)."""
        if self.end is None:
            return False
        received = self.end_received_s if self.end_received_s is not None else now_s
        return self.complete or now_s - received >= grace_s

    @property
    def chosen_sequence(self) -> list[str]:
        return [self.chosen[k] for k in sorted(self.chosen)]

    @property
    def policy_switches(self) -> int:
        return sum(1 for a, b in itertools.pairwise(self.chosen_sequence) if a != b)

    def as_dict(self) -> dict[str, Any]:
        end = self.end or {}
        return {"episode": self.episode, "seed": self.seed, "mu": self.mu,
                "outcome": end.get("outcome"), "steps": end.get("steps"),
                "score": end.get("score"), "late_commands": end.get("late_commands"),
                "fallback_decisions": end.get("fallback_decisions"),
                "policy_switches": self.policy_switches, "chosen": self.chosen_sequence,
                "sources": dict(self.sources)}


class StackMonitor(Node):
    def __init__(self, context: Context | None = None, name: str = "contingency_stack_monitor",
                 keep_decisions: int = 0) -> None:
        super().__init__(name, context=context)
        self.episodes: dict[int, EpisodeRecord] = {}
        self.policies: dict[str, Any] | None = None         # latest /planner/policies
        self.policy_history: list[tuple[float, dict[str, Any]]] = []
        self.decisions: deque[tuple[float, dict[str, Any]]] = deque(maxlen=keep_decisions or 1)
        self.keep_decisions = keep_decisions
        self.decision_count = 0
        self.malformed = 0          # messages on the watched topics that did not parse
        self.diagnostics: deque[tuple[float, Any]] = deque(maxlen=5000)
        # Every unexpected exception a node reported (kept apart: never dropped for room).
        self.exceptions: list[tuple[float, Any]] = []
        self.create_subscription(EpisodeEvent, topics.EPISODE, self._on_episode, qos.EPISODE)
        self.create_subscription(PlannerDecision, topics.DECISION, self._on_decision,
                                 qos.DECISION)
        self.create_subscription(GroundTruth, topics.GROUND_TRUTH, self._on_truth,
                                 qos.GROUND_TRUTH)
        self.create_subscription(PlannerPolicies, topics.PLANNER_POLICIES, self._on_policies,
                                 qos.LATCHED)
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics,
                                 qos.DIAGNOSTICS)
        self.start_client = self.create_client(Trigger, topics.SIM_START)
        self.executor_ = EventsExecutor(context=self.context)
        self.executor_.add_node(self)

    def record(self, episode: int) -> EpisodeRecord:
        if episode not in self.episodes:
            self.episodes[episode] = EpisodeRecord(episode)
        return self.episodes[episode]

    def take_ready(self, taken: set[int], grace_s: float) -> list[EpisodeRecord]:
        """The ended episodes not in ``taken`` whose last decisions are in
        (``EpisodeRecord.ready`` with ``grace_s``), in episode order, stopping at the first
        ended one that is not ready yet; they are added to ``taken``."""
        out: list[EpisodeRecord] = []
        for k in sorted(self.episodes):
            rec = self.episodes[k]
            if k in taken or rec.end is None:
                continue
            if not rec.ready(time.monotonic(), grace_s):
                break
            taken.add(k)
            out.append(rec)
        return out

    def _on_episode(self, msg: EpisodeEvent) -> None:
        try:
            event = parse_episode_event(msg)
        except MessageError:
            self.malformed += 1
            return
        rec = self.record(int(event["episode"]))
        if event["event"] == "start":
            rec.seed = event.get("seed")
        elif event["event"] == "end":
            rec.end = event
            rec.end_received_s = time.monotonic()

    def _on_truth(self, msg: GroundTruth) -> None:
        rec = self.record(int(msg.episode))
        if rec.mu is None:
            rec.mu = [int(t.behaviour) for t in msg.targets]

    def _on_decision(self, msg: PlannerDecision) -> None:
        try:
            d = parse_decision(msg)
            episode, decision = int(d["episode"]), int(d["decision"])
        except (MessageError, KeyError, TypeError, ValueError):
            self.malformed += 1
            return
        self.decision_count += 1
        if self.keep_decisions:
            self.decisions.append((time.monotonic(), d))
        rec = self.record(episode)
        rec.chosen[decision] = str(d.get("chosen"))
        rec.sources[str(d.get("source"))] += 1

    def _on_policies(self, msg: PlannerPolicies) -> None:
        try:
            self.policies = parse_planner_policies(msg)
        except MessageError:
            self.malformed += 1
            return
        self.policy_history.append((time.monotonic(), self.policies))

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        for status in msg.status:
            self.diagnostics.append((now, status))
            if status.name.endswith(": " + CALLBACK_EXCEPTION):
                self.exceptions.append((now, status))

    def exception_counts(self) -> dict[str, int]:
        """``"<node>: <callback>"`` -> unexpected exceptions the node reported in it (each
        report carries its running count per callback)."""
        out: dict[str, int] = {}
        for _, status in self.exceptions:
            values = {kv.key: kv.value for kv in status.values}
            key = f"{status.name.rsplit(': ', 1)[0]}: {values.get('callback', '?')}"
            try:
                count = int(values.get("count", 1))
            except ValueError:
                count = 1
            out[key] = max(out.get(key, 0), count)
        return out

    def exception_report(self) -> str:
        """The unexpected exceptions reported, one line each ("" if none)."""
        return "\n".join(f"{status.name}: {status.message}" for _, status in self.exceptions)

    # ------------------------------------------------------------------------- waiting
    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while rclpy.ok(context=self.context):
            left = end - time.monotonic()
            if left <= 0:
                return
            self.executor_.spin_once(timeout_sec=min(left, 0.1))

    def spin_until(self, done: Callable[[], bool], timeout_s: float,
                   check: Callable[[], None] | None = None) -> bool:
        """Spin until ``done()`` (True) or ``timeout_s`` passes (False); ``check`` runs on each
        wake-up and may raise (e.g. a node died)."""
        end = time.monotonic() + timeout_s
        while rclpy.ok(context=self.context):
            if done():
                return True
            if check is not None:
                check()
            left = end - time.monotonic()
            if left <= 0:
                return False
            self.executor_.spin_once(timeout_sec=min(left, 0.05))
        return False

    def usable_policies(self) -> list[str]:
        return list((self.policies or {}).get("usable", []))

    def problems(self, kind: str, since: float = 0.0) -> list[Any]:
        """Diagnostics statuses named ``"<node>: <kind>"`` received after ``since``."""
        return [s for t, s in self.diagnostics if t >= since and s.name.endswith(": " + kind)]

    def call_start(self, timeout_s: float = 10.0) -> tuple[bool, str]:
        """Ask the sim to start its episodes (std_srvs/Trigger on /sim/start)."""
        if not self.spin_until(self.start_client.service_is_ready, timeout_s):
            return False, f"{topics.SIM_START} not available after {timeout_s:g} s"
        future = self.start_client.call_async(Trigger.Request())
        if not self.spin_until(future.done, timeout_s):
            return False, f"{topics.SIM_START} did not answer within {timeout_s:g} s"
        result = future.result()
        assert result is not None
        return bool(result.success), str(result.message)

    def close(self) -> None:
        self.executor_.shutdown()
        self.destroy_node()
