"""The sim's episode loop (``contingency_ros.ros.sim_session.SimSession``) over the packaged
world, driven by hand with a fake wall clock, without ROS: what each decision publishes and in
which order, /clock and marker throttling, the lockstep and realtime fallbacks, commands, and
episode ends whose numbers match an offline rollout of the same actions."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pytest

from contingency_msgs.msg import EpisodeEvent
from contingency_ros.episodes import episode_initial_state
from contingency_ros.ros import topics
from contingency_ros.ros.convert import command_msg, parse_observation, time_ns
from contingency_ros.ros.sim_parameters import SimParameters
from contingency_ros.ros.sim_session import (
    ON_DEMAND_TOPICS,
    SIM_TIME_START_NS,
    Log,
    Output,
    Problem,
    Publish,
    SimSession,
)
from contingency_ros.ros.sim_timing import TICK_SLEEP_S
from contingency_ros.ros.topics import Label
from contingency_ros.scenario import load_scenario
from contingency_ros.scripted import SafeFallbackPolicy
from contingency_ros.worlds import make_world

DT_NS = 500_000_000                 # the packaged scenario's decision period
DECISION = [topics.SCENE, topics.OBSERVATION, topics.GROUND_TRUTH, topics.CLOCK,
            topics.EGO_ODOM, topics.TF, topics.MARKERS]


def session(**overrides: object) -> SimSession:
    scenario = load_scenario(None)
    params = SimParameters(**overrides)  # type: ignore[arg-type]
    return SimSession(make_world(params.world, scenario), scenario, scenario, params)


def run(outputs: Iterable[Output]) -> list[Output]:
    return list(outputs)


def published(outputs: list[Output]) -> list[str]:
    return [o.topic for o in outputs if isinstance(o, Publish)]


def message(outputs: list[Output], topic: str) -> object:
    (msg,) = [o.msg for o in outputs if isinstance(o, Publish) and o.topic == topic]
    return msg


def test_odometry_tf_and_markers_are_built_only_while_listened_to() -> None:
    s = session(seed=3)
    listening: set[str] = set()
    asked: list[str] = []

    def listened(topic: str) -> bool:
        asked.append(topic)
        return topic in listening

    s.listened = listened
    out = run(s.start(10.0))
    assert published(out) == [topics.EPISODE, *[t for t in DECISION
                                                if t not in ON_DEMAND_TOPICS], topics.TF_STATIC]
    assert set(asked) == set(ON_DEMAND_TOPICS)
    s.published(10.0)
    listening.add(topics.TF)
    label = s.label
    assert label is not None
    assert s.on_command(command_msg(label, s.sim_ns, 0.0), 10.01) is None
    out = run(s.advance(10.01))
    assert topics.TF in published(out)
    assert topics.EGO_ODOM not in published(out) and topics.MARKERS not in published(out)


def test_start_publishes_the_episode_start_then_decision_0_scene_first() -> None:
    s = session(seed=3)
    out = run(s.start(10.0))
    assert published(out) == [topics.EPISODE, *DECISION, topics.TF_STATIC]
    start = message(out, topics.EPISODE)
    assert isinstance(start, EpisodeEvent)
    assert (start.event, start.episode, start.seed, start.mode, start.sim_time_s) == (
        "start", 0, 3, "lockstep", 1.0)
    assert s.started and not s.done and s.label == Label(0, 0)
    assert s.sim_ns == SIM_TIME_START_NS
    label, obs = parse_observation(message(out, topics.OBSERVATION),  # type: ignore[arg-type]
                                   s.perception.codec.size)
    assert label == Label(0, 0) and obs.size == s.perception.codec.size
    truth = message(out, topics.GROUND_TRUTH)
    assert (truth.seed, truth.episode, truth.decision) == (3, 0, 0)  # type: ignore[attr-defined]
    assert time_ns(truth.header.stamp) == SIM_TIME_START_NS  # type: ignore[attr-defined]


def test_ground_truth_and_markers_are_left_out_when_off() -> None:
    out = run(session(ground_truth=False, marker_period_s=0.0).start(0.0))
    assert published(out) == [topics.EPISODE, topics.SCENE, topics.OBSERVATION, topics.CLOCK,
                              topics.EGO_ODOM, topics.TF, topics.TF_STATIC]


def test_warm_up_leaves_the_session_as_it_was() -> None:
    s = session()
    assert len(s.warm_up()) == 9
    assert (s.started, s.state, s.episode, s.sim_ns) == (False, None, -1, SIM_TIME_START_NS)
    assert run(s.advance(0.0)) == [] and s.wake_at(0.0) == float("inf")


def test_lockstep_steps_on_the_awaited_command() -> None:
    s = session()
    run(s.start(0.0))
    s.published(0.0)
    assert run(s.advance(0.5)) == []                       # nothing awaited has come
    assert s.wake_at(0.5) == 1.0                            # the deadline
    accel = float(s.sim.accelerations_mps2[4])
    assert s.on_command(command_msg(Label(0, 0), SIM_TIME_START_NS, accel), 0.5) is None
    assert s.wake_at(0.5) == 0.5                            # step at once
    out = run(s.advance(0.5))
    assert topics.SCENE in published(out)
    assert s.label == Label(0, 1) and s.applied_accel == accel
    assert s.sim_ns == SIM_TIME_START_NS + DT_NS and s.decisions_total == 1
    assert s.fallback_decisions == 0


def test_refused_commands_are_problems() -> None:
    s = session()
    run(s.start(0.0))
    bad = s.on_command(command_msg(Label(0, 0), 1, 0.3), 0.0)
    assert bad is not None and bad.kind == "bad_command" and "0.3" in bad.text
    other = s.on_command(command_msg(Label(0, 7), 1, 0.0), 0.0)
    assert other is not None and other.kind == "unexpected_command"


def test_lockstep_fallback_after_the_command_timeout() -> None:
    s = session(command_timeout_s=0.25)
    run(s.start(0.0))
    s.published(2.0)
    assert run(s.advance(2.2)) == []
    out = run(s.advance(2.25))
    assert out[0] == Problem("command_timeout",
                             "no command for e0/d0 within 0.25 s: fallback applied")
    assert s.fallback_decisions == 1 and s.label == Label(0, 1)
    assert s.applied_accel == float(s.sim.accelerations_mps2[SafeFallbackPolicy(s.sim)(
        s.sim.observation(episode_initial_state(s.sim, 0, 0, 0.5)))[0]])


def test_clock_is_throttled_to_its_rate_and_markers_to_their_period() -> None:
    s = session(clock_max_rate_hz=10.0, marker_period_s=0.2, command_timeout_s=0.001)
    clocks, markers = [], []
    for k, now in enumerate((0.0, 0.05, 0.1, 0.15, 0.2, 0.25)):
        out = run(s.start(now) if k == 0 else s.advance(now))
        s.published(now - 0.001)
        clocks.append(topics.CLOCK in published(out))
        markers.append(topics.MARKERS in published(out))
    assert clocks == [True, False, True, False, True, False]
    assert markers == [True, False, False, False, True, False]
    unthrottled = session(clock_max_rate_hz=0.0, command_timeout_s=0.001)
    counts = [published(run(unthrottled.start(0.0))).count(topics.CLOCK)]
    for k in range(3):
        unthrottled.published(float(k))
        counts.append(published(run(unthrottled.advance(k + 1.0))).count(topics.CLOCK))
    assert counts == [1, 1, 1, 1]


def drive(s: SimSession, actions: list[int]) -> list[Output]:
    """Command each decision with the next action until the session is done."""
    out: list[Output] = run(s.start(0.0))
    stamp = SIM_TIME_START_NS
    while not s.done:
        assert s.label is not None
        accel = float(s.sim.accelerations_mps2[actions[s.decisions_total]])
        assert s.on_command(command_msg(s.label, stamp, accel), 0.0) is None
        stamp += 1
        out += run(s.advance(0.0))
    return out


def offline(seed: int, episode: int, actions: list[int]) -> tuple[str, int, float, int]:
    """Outcome, decisions, score and actions used of the same actions on a fresh simulator."""
    s = session()
    state = episode_initial_state(s.sim, seed, episode, 0.5)
    for n, a in enumerate(actions, 1):
        out = s.sim.step(state, np.array([a]))
        if out.terminated[0] or out.truncated[0]:
            outcome = ("collision" if out.collided[0] else "success" if out.success[0]
                       else "timeout")
            return outcome, int(state.decision_index[0]), float(state.score[0]), n
    raise AssertionError("the actions did not end the episode")


@pytest.mark.parametrize("action", [0, 5])
def test_episode_ends_match_an_offline_rollout(action: int) -> None:
    actions = [action] * 200
    s = session(seed=11, episodes=2, marker_period_s=0.0, clock_max_rate_hz=0.0)
    out = drive(s, actions)
    ends = [o.msg for o in out if isinstance(o, Publish) and o.topic == topics.EPISODE
            and o.msg.event == "end"]
    logs = [o.text for o in out if isinstance(o, Log)]
    assert [e.episode for e in ends] == [0, 1]
    used = 0
    for k, end in enumerate(ends):
        outcome, decisions, score, n = offline(11, k, actions)
        used += n
        assert (end.outcome, end.steps, end.late_commands, end.fallback_decisions) == (
            outcome, decisions, 0, 0)
        assert end.score == pytest.approx(score, abs=1e-9)
        assert logs[k] == f"episode {k}: {outcome} after {decisions} decisions, score {score:.2f}"
        assert time_ns(end.header.stamp) == SIM_TIME_START_NS + used * DT_NS
    assert s.done and s.state is None and s.episodes_done == 2 and s.decisions_total == used
    assert s.wake_at(0.0) == float("inf") and run(s.advance(1e9)) == []
    # Each end is followed by /clock first (the end's stamp), then the next start.
    episode_events = [i for i, o in enumerate(out) if isinstance(o, Publish)
                      and o.topic == topics.EPISODE]
    first_end = episode_events[1]
    assert isinstance(out[first_end - 1], Publish) and out[first_end - 1].topic == topics.CLOCK


def test_realtime_ticks_apply_the_command_the_held_one_or_the_fallback() -> None:
    s = session(mode="realtime", realtime_rate_hz=10.0, command_timeout_s=0.15)
    run(s.start(100.0))
    s.published(100.0)
    assert s.wake_at(100.0) == pytest.approx(100.1 - TICK_SLEEP_S)
    assert s.tick_pause_s(100.05) == 0.0 and run(s.advance(100.05)) == []   # not due
    assert s.tick_pause_s(100.099) == pytest.approx(0.001)
    # No command in the episode yet: the fallback.
    out = run(s.advance(100.1))
    assert out[0] == Problem("command_timeout", "no command for e0/d0 and none in the last "
                             "0.15 s: fallback applied")
    assert s.fallback_decisions == 1
    # Decision 1's command comes: it applies at the tick.
    accel = float(s.sim.accelerations_mps2[3])
    assert s.on_command(command_msg(Label(0, 1), 1, accel), 100.15) is None
    run(s.advance(100.2))
    assert s.applied_accel == accel and s.fallback_decisions == 1
    # None for decision 2: decision 1's holds (a late command), within the timeout.
    run(s.advance(100.3))
    assert s.late_commands == 1 and s.applied_accel == accel and s.fallback_decisions == 1
    # None for 0.15 s: the fallback again.
    out = run(s.advance(100.4))
    assert isinstance(out[0], Problem) and s.fallback_decisions == 2
    assert s.label == Label(0, 4) and s.sim_ns == SIM_TIME_START_NS + 4 * DT_NS
