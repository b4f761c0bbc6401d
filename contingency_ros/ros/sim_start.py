"""When sim_node starts its episodes (``readiness.StartGate``'s rules) and what it says about
it: the planner's usable policies from /planner/policies, the graph snapshot the gate reads
(from the endpoints of the node's own view of the graph, passed in as functions of a topic),
the polls, their log lines, and the reply to a /sim/start call. A plain class; ``SimStart``
starts a ``SimSession`` when the gate opens."""

from __future__ import annotations

from collections.abc import Callable, Iterator

from contingency_msgs.msg import PlannerPolicies

from . import topics
from .convert import MessageError, parse_planner_policies
from .readiness import (
    GraphSnapshot,
    PlannerPoliciesError,
    StartGate,
    node_matches,
    usable_policies,
)
from .sim_parameters import SimParameters
from .sim_session import Log, Output, Problem, SimSession

GATE_POLL_S = 0.05                  # before the start: how often the graph is looked at

Endpoints = Callable[[str], set[tuple[str, str]]]   # topic -> {(node namespace, node name)}


def sim_topics(params: SimParameters) -> list[str]:
    """The topics the sim publishes per decision."""
    out = [topics.CLOCK, topics.SCENE, topics.OBSERVATION, topics.EGO_ODOM, topics.TF,
           topics.EPISODE]
    if params.ground_truth:
        out.append(topics.GROUND_TRUTH)
    if params.marker_period_s > 0.0:
        out.append(topics.MARKERS)
    return out


def startup_line(params: SimParameters) -> str:
    """The node's first log line: mode, seed, episodes and how they start."""
    start = (f"autostart with {params.min_usable_policies} usable policies"
             if params.autostart else f"waiting for {topics.SIM_START}")
    if params.wait_for_recorder:
        start += f", once {params.wait_for_recorder} records"
    return (f"{params.mode} mode, seed {params.seed}, episodes "
            f"{params.episodes or 'unlimited'}, {start}")


class SimStart:
    """The start of ``session``'s episodes: ``poll`` while ``due``, until it starts them."""

    def __init__(self, session: SimSession) -> None:
        params = session.params
        self.session = session
        self.recorder = params.wait_for_recorder
        self.gate = StartGate(params.autostart, params.min_usable_policies,
                              params.wait_for_recorder, sim_topics(params),
                              params.wait_for_recorder_topics)
        self.planner_usable: tuple[str, ...] | None = None   # latest /planner/policies
        self.next_poll = 0.0
        self.logged_wait = ""

    def on_planner_policies(self, msg: PlannerPolicies) -> Problem | None:
        """The planner's latched policy list: the problem if it is malformed (the previous
        list holds)."""
        try:
            self.planner_usable = usable_policies(parse_planner_policies(msg))
        except (MessageError, PlannerPoliciesError) as exc:
            return Problem("bad_planner_policies", str(exc))
        return None

    def due(self, now: float) -> bool:
        """Whether to poll at wall time ``now``: not started, and the poll period has passed."""
        return not self.session.started and now >= self.next_poll

    def snapshot(self, planner_connected: bool, policies_listed: bool,
                 subscribers: Endpoints, publishers: Endpoints) -> GraphSnapshot:
        """What the start depends on: ``planner_connected`` (a /planner/command publisher and a
        /sim/scene reader matched), ``policies_listed`` (a /planner/policies publisher in the
        graph: else no usable list counts), and the nodes at each topic's endpoints."""
        usable = self.planner_usable if policies_listed else None
        observing: set[str] = set()
        if usable:
            readers = subscribers(topics.OBSERVATION)
            observing = {name for name in usable
                         if publishers(topics.policy_topic(name, "action")) & readers}
        recorded = {t for t in self.gate.recorder_topics(usable)
                    if any(node_matches(self.recorder, ns, name)
                           for ns, name in subscribers(t))}
        return GraphSnapshot(planner_connected, usable, frozenset(observing),
                             frozenset(recorded))

    def poll(self, now: float, snapshot: Callable[[], GraphSnapshot]) -> Iterator[Output]:
        """One poll at wall time ``now`` (``snapshot`` is taken only when the gate reads the
        graph): the episodes' start and first outputs if the gate opens, else a log line when
        what it waits for changes."""
        self.next_poll = now + GATE_POLL_S
        snap = (snapshot() if self.gate.needs_graph
                else GraphSnapshot(planner_connected=False, usable=None))
        if self.gate.poll(now, snap):
            listed = ", ".join(self.planner_usable or ()) or "none"
            yield Log(f"starting the episodes (the planner lists usable policies: {listed})")
            yield from self.session.start(now)
        elif self.gate.waiting_for != self.logged_wait:
            self.logged_wait = self.gate.waiting_for
            yield Log(f"waiting for {self.gate.waiting_for}")

    def request(self) -> bool:
        """A /sim/start call: False if the episodes already run, else the request is noted
        (``poll`` next)."""
        if self.session.started:
            return False
        self.gate.request()
        return True

    def reply(self, requested: bool) -> tuple[bool, str]:
        """The /sim/start response (success, message) after ``request`` and its poll."""
        if not requested:
            return False, "episodes are already running"
        mode = self.session.params.mode
        return True, (f"started ({mode})" if self.session.started else
                      f"start requested; waiting for {self.gate.waiting_for}")
