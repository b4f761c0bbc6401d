"""The sim's episode loop as a plain class (no rclpy): episodes, decisions and steps of one
world, and what each of them publishes. ``SimSession`` takes the wall time and the commands as
arguments and yields its outputs in order (``Publish``: a message for a topic, ``Log``: an
info line, ``Problem``: a /diagnostics problem); ``sim_node`` hands each to its publisher,
logger or diagnostics as it comes, so the scene and the observation of a decision go out before
the rest of it is built (they start the planner and the policies: the critical path of
lockstep). The command and tick rules are ``sim_timing``'s.

- **Episodes**: episode k starts from ``episode_initial_state(sim, seed, k, p_aggressive)``,
  senses with ``perception_rng(seed, k)``, and ends at the world's termination or truncation
  (``collision``, ``success`` or ``timeout`` on /sim/episode, with its late commands and
  fallback decisions); after ``episodes`` of them (0: never) the session is done.
- **Decisions**: /sim/scene, /sim/observation, /sim/ground_truth (when enabled), /clock, the
  ego's odometry, /tf (the ``ego`` and ``target_<id>`` frames in ``map``: ``tf_frames``),
  and /sim/markers at most every ``marker_period_s`` of wall time (0: none);
  /clock at each decision and each episode end, at most ``clock_max_rate_hz`` per wall second
  (0: no limit). Each step advances sim time by the decision period, from
  ``SIM_TIME_START_NS``. Every message of a decision is stamped with the scene's stamp.
- **Fixed frames**: /tf_static (latched) at each episode's start, after its first decision.
- **The fallback** (``SafeFallbackPolicy`` on the true state, a /diagnostics
  ``command_timeout``) drives a lockstep decision whose command has not come within
  ``command_timeout_s`` of ``published``, and a realtime tick with no command to apply.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import AccelStamped

from ..episodes import episode_initial_state, perception_rng
from ..observation import ObservationCodec
from ..perception import Perception
from ..scenario import Scenario
from ..scripted import SafeFallbackPolicy
from ..simulator import SimState, Simulator
from ..worlds import World
from . import topics
from .convert import (
    MarkerBuilder,
    MessageError,
    SceneCodec,
    clock_msg,
    episode_end_msg,
    episode_start_msg,
    ground_truth_msg,
    observation_msg,
    odom_msg,
    parse_command,
    time_ns,
)
from .effects import Log, Problem
from .sim_parameters import SimParameters
from .sim_timing import CommandGate, RealtimeTicker
from .topics import Label

SIM_TIME_START_NS = 1_000_000_000   # sim time starts at 1 s: a zero stamp reads as "unset"


def open_session(params: SimParameters, first_episode: int = 0,
                 sim_ns: int = SIM_TIME_START_NS) -> SimSession:
    """The session ``params`` ask for: the model and world scenarios loaded and checked, the
    world built (SUMO starts here for ``world: sumo``); ParameterError names the parameter.
    ``first_episode`` and ``sim_ns``: where a previous session of the node left off
    (``SimSession.carry``), so that labels and sim time keep increasing for the planner and
    the policies, which drop a label older than one they have seen."""
    from ..worlds import WorldError, make_world
    from .runtime import ParameterError, scenario_parameter, world_scenario_parameter

    model = scenario_parameter(params.scenario)
    scenario = world_scenario_parameter(params.world_scenario, params.world_overrides,
                                        params.scenario)
    try:
        world = make_world(params.world, scenario)
    except WorldError as exc:
        raise ParameterError(f"parameter 'world' = {params.world!r}: {exc}") from None
    try:
        session = SimSession(world, model, scenario, params)
    except BaseException:
        world.close()
        raise
    session.first_episode, session.sim_ns = first_episode, sim_ns
    return session


@dataclass(frozen=True)
class Publish:
    """``msg`` for ``topic``."""

    topic: str
    msg: Any


Output = Publish | Log | Problem

ON_DEMAND_TOPICS = (topics.EGO_ODOM, topics.TF, topics.MARKERS)
"""Per-decision topics that only viewers and recorders read: each decision's message is built
and published only while ``SimSession.listened`` says some node subscribes (volatile topics: a
subscriber that joins later gets the next one, as it would anyway)."""


def _every_topic(topic: str) -> bool:
    return True


class SimSession:
    """The episodes of one world, driven by the wall time and the commands that arrive.

    ``world`` is built from the world scenario ``scenario``; ``model`` is the scenario the
    planner and the policies use (the observation encoding published). Methods that return an
    iterator change the session as it is consumed: iterate each to its end. ``listened(topic)``
    (default: every topic) says whether some node subscribes to one of ``ON_DEMAND_TOPICS``
    now; the node sets it from its publishers' subscription counts.
    """

    def __init__(self, world: World, model: Scenario, scenario: Scenario,
                 params: SimParameters) -> None:
        self.world = world
        self.sim = world.sim
        self.params = params
        self.listened: Callable[[str], bool] = _every_topic
        self.lockstep = params.mode == "lockstep"
        self.p_aggressive = (scenario.traffic.p_aggressive if params.p_aggressive < 0.0
                             else params.p_aggressive)
        self.dt_ns = round(scenario.timing.decision_dt_s * 1e9)
        period_s = 1.0 / (params.realtime_rate_hz or 1.0 / scenario.timing.decision_dt_s)
        self.perception = Perception(self.sim, ObservationCodec.from_simulator(Simulator(model)))
        self.codec = SceneCodec(scenario.ego.max_speed_mps)
        self.markers = MarkerBuilder(self.sim)
        self.frames = self.markers.frames
        self.fallback = SafeFallbackPolicy(self.sim)
        self.commands = CommandGate(lockstep=self.lockstep)
        self.ticker = RealtimeTicker(period_s)

        self.sim_ns = SIM_TIME_START_NS
        self.first_episode = 0
        self.started = False
        self.done = False
        self.episode = -1
        self.state: SimState | None = None        # None: no episode running
        self.applied_accel = 0.0
        self.fallback_decisions = 0               # this episode's
        self.decisions_total = 0
        self.episodes_done = 0
        self.next_marker = 0.0
        self.next_clock = 0.0
        self.perception_rng: np.random.Generator | None = None
        self._deadline_pending = False            # a decision went out: ``published`` arms it

    @property
    def label(self) -> Label | None:
        """The decision awaiting its command."""
        return self.commands.label

    @property
    def late_commands(self) -> int:
        return self.commands.late_commands

    def warm_up(self) -> list[Any]:
        """One step of a fresh episode-0 state, and one message of each type published, for the
        node to serialise: the first step, observation and serialisation each cost tens of ms,
        paid then rather than in the first decision (a late first realtime tick otherwise).
        The session itself is unchanged."""
        seed = self.params.seed
        state = episode_initial_state(self.sim, seed, 0, self.p_aggressive)
        scene = self.perception.sense(state, perception_rng(seed, 0), 0)
        messages = [self.codec.message(scene, 0),
                    ground_truth_msg(state, seed, 0, scene.target_id, 0),
                    observation_msg(self.perception.observation(scene)[0], Label(0, 0)),
                    clock_msg(0), odom_msg(self.sim.path, 0.0, 0.0, 0),
                    self.markers.message(state, 0), self.frames.message(state, 0),
                    episode_start_msg(0, 0, self.params.mode, 0),
                    AccelStamped()]
        self.sim.step(state, np.array([0]))
        return messages

    # ------------------------------------------------------------------------ the loop
    def start(self, now: float) -> Iterator[Output]:
        """The episodes start at wall time ``now``: episode ``first_episode`` (0 unless the
        session goes on from a previous one) and its first decision."""
        self.started = True
        self.ticker.start(now)
        return self._begin_episode(self.first_episode, now)

    def carry(self) -> tuple[int, int]:
        """Where a next session goes on from this one: its first episode (the one after the
        last begun) and its sim time."""
        first = self.episode + 1 if self.started else self.first_episode
        return first, self.sim_ns

    def wake_at(self, now: float) -> float:
        """The wall time by which the loop must call ``advance`` (inf: no episode running)."""
        if self.state is None:
            return math.inf
        if self.lockstep:
            return now if self.commands.command is not None else self.commands.deadline
        return self.ticker.wake_at()

    def tick_pause_s(self, now: float) -> float:
        """Realtime, with the next tick due: the wall seconds left to it, for the node to sleep
        before ``advance`` (a plain sleep is more precise than the executor's timed wait);
        else 0."""
        if self.lockstep or self.state is None or not self.ticker.due(now):
            return 0.0
        return self.ticker.sleep_s(now)

    def advance(self, now: float) -> Iterator[Output]:
        """The loop at wall time ``now``: lockstep steps on the awaited command, or on the
        fallback once its deadline has passed; realtime takes the tick once it is due."""
        if self.state is None:
            return
        timeout_s = self.params.command_timeout_s
        if self.lockstep:
            if self.commands.command is not None:
                yield from self._step(self.commands.command, now)
            elif self.commands.lockstep_timed_out(now):
                self.fallback_decisions += 1
                yield Problem("command_timeout", f"no command for {self.label} within "
                              f"{timeout_s:g} s: fallback applied")
                yield from self._step(self._fallback_action(), now)
            return
        if not self.ticker.due(now):
            return
        self.ticker.tick(now)
        action = self.commands.realtime_action(now, timeout_s)
        if action is None:
            self.fallback_decisions += 1
            yield Problem("command_timeout", f"no command for {self.label} and none in the "
                          f"last {timeout_s:g} s: fallback applied")
            action = self._fallback_action()
        yield from self._step(action, now)

    def resume(self, now: float) -> None:
        """The loop goes on at wall time ``now`` after a pause (the node inactive): the awaited
        command's lockstep deadline and the realtime ticks count from now."""
        if self.state is None:
            return
        self.ticker.start(now)
        if self.lockstep and self.commands.command is None:
            self.commands.set_deadline(now, self.params.command_timeout_s)

    def published(self, now: float) -> None:
        """The outputs so far are out at wall time ``now``: a decision among them awaits its
        command from now (the lockstep deadline)."""
        if self._deadline_pending:
            self._deadline_pending = False
            self.commands.set_deadline(now, self.params.command_timeout_s)

    def on_command(self, msg: AccelStamped, now: float) -> Problem | None:
        """A /planner/command arrived at wall time ``now``: the problem if it is not taken."""
        try:
            label, action = parse_command(msg, self.sim.accelerations_mps2)
        except MessageError as exc:
            return Problem("bad_command", str(exc))
        refused = self.commands.on_command(label, action, time_ns(msg.header.stamp), now)
        return None if refused is None else Problem(refused.kind, refused.text)

    # ------------------------------------------------------------------ episodes, steps
    def _begin_episode(self, k: int, now: float) -> Iterator[Output]:
        seed = self.params.seed
        self.episode = k
        self.state = self.world.reset(
            episode_initial_state(self.sim, seed, k, self.p_aggressive), seed, k)
        self.perception_rng = perception_rng(seed, k)
        self.applied_accel = 0.0
        self.commands.begin_episode()
        self.fallback_decisions = 0
        yield Publish(topics.EPISODE, episode_start_msg(k, seed, self.params.mode, self.sim_ns))
        yield from self._decision(now)
        yield Publish(topics.TF_STATIC, self.frames.static_message(self.sim_ns))

    def _decision(self, now: float) -> Iterator[Output]:
        state, rng = self.state, self.perception_rng
        assert state is not None and rng is not None
        scene = self.perception.sense(state, rng, self.episode, self.applied_accel)
        label = Label(self.episode, int(state.decision_index[0]))
        self.commands.await_command(label)
        # Scene and observation first; /clock follows at once, stamped with the same time.
        yield Publish(topics.SCENE, self.codec.message(scene, self.sim_ns))
        yield Publish(topics.OBSERVATION,
                      observation_msg(self.perception.observation(scene)[0], label))
        if self.params.ground_truth:
            yield Publish(topics.GROUND_TRUTH, ground_truth_msg(
                state, self.params.seed, self.episode, scene.target_id, self.sim_ns))
        yield from self._clock(now)
        listened = self.listened
        if listened(topics.EGO_ODOM):
            yield Publish(topics.EGO_ODOM, odom_msg(self.sim.path, float(state.ego_s_m[0]),
                                                    float(state.ego_v_mps[0]), self.sim_ns))
        if listened(topics.TF):
            yield Publish(topics.TF, self.frames.message(state, self.sim_ns))
        if (self.params.marker_period_s > 0.0 and now >= self.next_marker
                and listened(topics.MARKERS)):
            self.next_marker = now + self.params.marker_period_s
            yield Publish(topics.MARKERS, self.markers.message(state, self.sim_ns))
        self._deadline_pending = True

    def _step(self, action: int, now: float) -> Iterator[Output]:
        out = self.world.step(action)
        state = self.state = self.world.state
        self.applied_accel = float(self.sim.accelerations_mps2[action])
        self.sim_ns += self.dt_ns
        self.decisions_total += 1
        if not (out.terminated[0] or out.truncated[0]):
            yield from self._decision(now)
            return
        outcome = "collision" if out.collided[0] else "success" if out.success[0] else "timeout"
        decisions, score = int(state.decision_index[0]), float(state.score[0])
        yield from self._clock(now)
        yield Publish(topics.EPISODE, episode_end_msg(
            self.episode, self.params.seed, self.params.mode, self.sim_ns, outcome, decisions,
            score, self.late_commands, self.fallback_decisions))
        yield Log(f"episode {self.episode}: {outcome} after {decisions} decisions, "
                  f"score {score:.2f}")
        self.episodes_done += 1
        self.commands.end_episode()
        if self.params.episodes and self.episodes_done >= self.params.episodes:
            self.done = True
            self.state = None
            return
        yield from self._begin_episode(self.episode + 1, now)

    def _clock(self, now: float) -> Iterator[Output]:
        """/clock, at most ``clock_max_rate_hz`` of wall time: every /clock costs each
        use_sim_time node a callback in rclpy's TimeSource (~0.5 ms, a quarter of lockstep's
        throughput at one per decision), and no stamp of the stack comes from a receiver's
        clock (they all derive from the scene's)."""
        rate = self.params.clock_max_rate_hz
        if rate > 0.0 and now < self.next_clock:
            return
        self.next_clock = now + (1.0 / rate if rate else 0.0)
        yield Publish(topics.CLOCK, clock_msg(self.sim_ns))

    def _fallback_action(self) -> int:
        """The sim's own safe fallback acts on the true state (it stands in for the vehicle's
        last-resort controller, not for a planner)."""
        assert self.state is not None
        return int(self.fallback(self.sim.observation(self.state))[0])
