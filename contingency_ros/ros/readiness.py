"""When the sim starts its episodes: readiness read from the ROS graph, as a plain class (no
rclpy) that takes the time as an argument. The sim node takes a ``GraphSnapshot`` of what it
sees and asks ``StartGate.poll`` whether to start; a unit test drives it with a fake clock.

Two conditions, each on the graph, never on a sleep:

- **policies** (``autostart`` only): a planner is connected (a ``/planner/command`` publisher
  and a ``/sim/scene`` subscription matched by the sim), its latched ``/planner/policies``
  lists at least ``min_usable_policies`` usable policies, and that many of them have a node
  subscribed to ``/sim/observation`` (so their actions answer decision 0). An explicit
  ``/sim/start`` call skips this condition: a user may start a planner with no policy
  deliberately (its fallback then drives);
- **recorder** (``wait_for_recorder`` set, whatever starts the episodes): the recorder node
  subscribes to every per-decision topic (``recorder_topics``: the sim's own topics,
  ``/planner/command``, ``/planner/decision`` and the action topic of every policy the planner
  lists as usable), and has done so for ``settle_s``. The sim sees the recorder's subscriptions
  in its own view of the graph; the planner and the policy nodes match them on their own
  discovery, a few milliseconds apart: the settle time covers that, so that decision 0 of every
  topic reaches the first bag.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from . import topics

RECORDER_SETTLE_S = 0.25


class PlannerPoliciesError(ValueError):
    """A /planner/policies payload is malformed."""


def usable_policies(payload: Mapping[str, Any]) -> tuple[str, ...]:
    """The ``usable`` list of a /planner/policies payload, validated."""
    usable = payload.get("usable")
    if not isinstance(usable, list) or not all(
            isinstance(n, str) and topics.valid_policy_name(n) for n in usable):
        raise PlannerPoliciesError(f"planner policies: 'usable' is {usable!r}, expected a list "
                                   "of policy names")
    return tuple(usable)


def node_matches(wanted: str, namespace: str, name: str) -> bool:
    """Whether a graph endpoint's node is ``wanted``: a plain name matches in any namespace, a
    name starting with ``/`` only the fully qualified one."""
    if wanted.startswith("/"):
        return wanted == (namespace.rstrip("/") + "/" + name)
    return wanted == name


@dataclass(frozen=True)
class GraphSnapshot:
    """What the sim sees in the graph at one instant."""

    planner_connected: bool              # /planner/command publisher and /sim/scene reader
    usable: tuple[str, ...] | None       # the planner's usable policies (None: none heard)
    observing: frozenset[str] = frozenset()   # of ``usable``: whose node reads /sim/observation
    recorded: frozenset[str] = frozenset()    # topics the recorder node subscribes to


class StartGate:
    """Decides when the episodes start; ``poll`` until it returns True, once."""

    def __init__(self, autostart: bool, min_usable_policies: int, recorder_node: str,
                 sim_topics: Sequence[str], recorder_topics: Sequence[str] = (),
                 settle_s: float = RECORDER_SETTLE_S) -> None:
        if min_usable_policies < 0:
            raise ValueError(f"min_usable_policies must be >= 0, got {min_usable_policies}")
        self.autostart = autostart
        self.min_usable_policies = min_usable_policies
        self.recorder_node = recorder_node
        self.sim_topics = tuple(sim_topics)
        self.explicit_topics = tuple(recorder_topics)
        self.settle_s = settle_s
        self.requested = False
        self.started = False
        self.waiting_for = ""
        self._recorded_since: float | None = None

    @property
    def wants_recorder(self) -> bool:
        return bool(self.recorder_node)

    def recorder_topics(self, usable: Iterable[str] | None) -> list[str]:
        """The topics the recorder must subscribe to before the first episode."""
        if not self.wants_recorder:
            return []
        if self.explicit_topics:
            return list(self.explicit_topics)
        return [*self.sim_topics, topics.COMMAND, topics.DECISION,
                *(topics.policy_topic(n, "action") for n in (usable or ()))]

    @property
    def needs_graph(self) -> bool:
        """False while only a /sim/start call can start the episodes: no need to look."""
        return self.autostart or self.requested

    def request(self) -> None:
        """A /sim/start call: start without waiting for policies (the recorder, when asked for,
        is still waited for)."""
        self.requested = True

    def poll(self, now: float, snap: GraphSnapshot) -> bool:
        """True when the episodes are to start now (then never again)."""
        if self.started:
            return False
        policies = self._policies_wait(snap)
        recorder = self._recorder_wait(now, snap)
        self.waiting_for = "; ".join(w for w in (policies, recorder) if w)
        if self.waiting_for:
            return False
        self.started = True
        return True

    def _policies_wait(self, snap: GraphSnapshot) -> str:
        if self.requested:
            return ""
        if not self.autostart:
            return f"a call of {topics.SIM_START} (autostart is false)"
        if not snap.planner_connected:
            return (f"a planner ({topics.COMMAND} publisher, {topics.SCENE} subscriber)")
        n = self.min_usable_policies
        if n == 0:
            return ""
        if snap.usable is None:
            return f"the planner's {topics.PLANNER_POLICIES}"
        ready = [p for p in snap.usable if p in snap.observing]
        if len(ready) >= n:
            return ""
        if len(snap.usable) < n:
            listed = ", ".join(snap.usable) or "none"
            return f"{n} usable policies (the planner lists {len(snap.usable)}: {listed})"
        missing = ", ".join(p for p in snap.usable if p not in snap.observing)
        return f"the nodes of {missing} to subscribe to {topics.OBSERVATION}"

    def _recorder_wait(self, now: float, snap: GraphSnapshot) -> str:
        if not self.wants_recorder:
            return ""
        missing = [t for t in self.recorder_topics(snap.usable) if t not in snap.recorded]
        if missing:
            self._recorded_since = None
            return f"{self.recorder_node} to subscribe to {', '.join(missing)}"
        if self._recorded_since is None:
            self._recorded_since = now
        if now < self._recorded_since + self.settle_s:
            return f"{self.recorder_node}'s subscriptions to settle ({self.settle_s:g} s)"
        return ""

    def next_check(self, now: float) -> float:
        """When polling again can change the answer by time alone (the settle time)."""
        if self._recorded_since is None:
            return math.inf
        return self._recorded_since + self.settle_s
