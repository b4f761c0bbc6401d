"""When sim_node starts its episodes (``contingency_ros.ros.sim_start.SimStart``) over the
packaged world, without ROS: the graph snapshot from the endpoints of each topic, the polls and
their log lines, a /sim/start call and its reply, the per-decision topics and the start-up
line."""

from __future__ import annotations

from contingency_ros.ros import topics
from contingency_ros.ros.convert import planner_policies_msg
from contingency_ros.ros.readiness import GraphSnapshot
from contingency_ros.ros.sim_parameters import SimParameters
from contingency_ros.ros.sim_session import Log, Problem, Publish, SimSession
from contingency_ros.ros.sim_start import GATE_POLL_S, SimStart, sim_topics, startup_line
from contingency_ros.scenario import load_scenario
from contingency_ros.worlds import make_world

POLICY = ("/", "policy_pi_star")
RECORDER = ("/", "recorder_node")


def starter(**overrides: object) -> SimStart:
    scenario = load_scenario(None)
    params = SimParameters(**overrides)  # type: ignore[arg-type]
    return SimStart(SimSession(make_world("packaged", scenario), scenario, scenario, params))


def listing(*usable: str) -> dict[str, object]:
    return {"usable": list(usable), "policies": [], "wall_time_s": 1.0}


def graph(readers: dict[str, set[tuple[str, str]]],
          writers: dict[str, set[tuple[str, str]]]) -> tuple:
    return (lambda t: readers.get(t, set())), (lambda t: writers.get(t, set()))


def test_snapshot_reads_which_usable_policies_observe_and_what_the_recorder_reads() -> None:
    s = starter(wait_for_recorder="recorder_node", marker_period_s=0.0)
    assert s.on_planner_policies(planner_policies_msg(listing("pi_star", "pi1"))) is None
    assert s.planner_usable == ("pi_star", "pi1")
    readers = {topics.OBSERVATION: {POLICY}, topics.SCENE: {RECORDER},
               topics.CLOCK: {RECORDER, ("/other", "recorder_node")}}
    writers = {topics.policy_topic("pi_star", "action"): {POLICY},
               topics.policy_topic("pi1", "action"): {("/", "policy_pi1")}}
    snap = s.snapshot(True, True, *graph(readers, writers))
    assert snap == GraphSnapshot(True, ("pi_star", "pi1"), frozenset({"pi_star"}),
                                 frozenset({topics.SCENE, topics.CLOCK}))
    # No /planner/policies publisher in the graph: its last list does not count.
    assert s.snapshot(True, False, *graph(readers, writers)).usable is None


def test_malformed_planner_policies_are_a_problem_and_the_previous_list_holds() -> None:
    s = starter()
    s.on_planner_policies(planner_policies_msg(listing("pi_star")))
    problem = s.on_planner_policies(planner_policies_msg(listing("no such/name")))
    assert isinstance(problem, Problem) and problem.kind == "bad_planner_policies"
    assert s.planner_usable == ("pi_star",)


def test_autostart_polls_log_each_new_wait_once_then_start_the_episodes() -> None:
    s = starter()
    no_planner = GraphSnapshot(planner_connected=False, usable=None)
    first = list(s.poll(0.0, lambda: no_planner))
    assert len(first) == 1 and isinstance(first[0], Log)
    assert first[0].text.startswith("waiting for ") and s.gate.waiting_for in first[0].text
    assert not s.due(GATE_POLL_S - 1e-6) and s.due(GATE_POLL_S)
    assert list(s.poll(GATE_POLL_S, lambda: no_planner)) == []      # the same wait: no line
    s.on_planner_policies(planner_policies_msg(listing("pi_star")))
    ready = GraphSnapshot(True, ("pi_star",), frozenset({"pi_star"}))
    out = list(s.poll(0.2, lambda: ready))
    assert out[0] == Log("starting the episodes (the planner lists usable policies: pi_star)")
    assert [o.topic for o in out[1:3] if isinstance(o, Publish)] == [topics.EPISODE,
                                                                     topics.SCENE]
    assert s.session.started and not s.due(10.0)
    assert s.request() is False
    assert s.reply(False) == (False, "episodes are already running")


def test_a_start_call_starts_at_once_without_autostart() -> None:
    s = starter(autostart=False)
    calls: list[int] = []

    def snapshot() -> GraphSnapshot:
        calls.append(1)
        return GraphSnapshot(planner_connected=False, usable=None)

    out = list(s.poll(0.0, snapshot))           # before the call, the graph is not read
    assert calls == [] and out == [Log("waiting for a call of /sim/start (autostart is false)")]
    assert s.request() is True
    out = list(s.poll(0.01, snapshot))
    assert calls == [1] and s.session.started
    assert out[0] == Log("starting the episodes (the planner lists usable policies: none)")
    assert s.reply(True) == (True, "started (lockstep)")


def test_a_start_call_waits_for_the_recorder() -> None:
    s = starter(autostart=False, wait_for_recorder="recorder_node", mode="realtime")
    assert s.request() is True
    list(s.poll(0.0, lambda: GraphSnapshot(planner_connected=False, usable=None)))
    assert not s.session.started
    requested, message = s.reply(True)
    assert requested and message == f"start requested; waiting for {s.gate.waiting_for}"
    assert "recorder_node" in message


def test_per_decision_topics_and_the_startup_line() -> None:
    assert sim_topics(SimParameters()) == [
        topics.CLOCK, topics.SCENE, topics.OBSERVATION, topics.EGO_ODOM, topics.TF,
        topics.EPISODE, topics.GROUND_TRUTH, topics.MARKERS]
    assert sim_topics(SimParameters(ground_truth=False, marker_period_s=0.0)) == [
        topics.CLOCK, topics.SCENE, topics.OBSERVATION, topics.EGO_ODOM, topics.TF,
        topics.EPISODE]
    assert startup_line(SimParameters()) == (
        "lockstep mode, seed 0, episodes unlimited, autostart with 1 usable policies")
    assert startup_line(SimParameters(mode="realtime", seed=4, episodes=3, autostart=False,
                                      wait_for_recorder="recorder_node")) == (
        "realtime mode, seed 4, episodes 3, waiting for /sim/start, once recorder_node records")
