"""sim_node: the left-turn simulator as a ROS 2 node.

Each decision it publishes /clock (its own simulated time), what the ego's sensors report
(``perception.Perception``: contingency_msgs/PerceivedScene on /sim/scene), the policies'
observation computed from that scene (/sim/observation), the ego's odometry, and the hidden
truth (mu, desired speeds, exact states: contingency_msgs/GroundTruth, latched, on
/sim/ground_truth, for the recorder and the evaluation only), all labelled with the decision;
markers at most every ``marker_period_s`` of wall time; episode events on /sim/episode
(without mu). It applies the acceleration of the /planner/command with the current label and
steps the library's ``Simulator``. Sensor noise of episode k draws from
``perception_rng(seed, k)``, as offline evaluation does.

Modes: ``lockstep`` advances as soon as the command for the current decision arrives; with none
within ``command_timeout_s`` (wall) it applies the safe fallback (``SafeFallbackPolicy``) and
counts a fallback decision. ``realtime`` steps at ``realtime_rate_hz``: the command for the
current decision if it arrived, else the previous command holds (a late command); with no
command in the episode yet, or none for ``command_timeout_s``, the fallback. These rules are
``contingency_ros.ros.sim_timing``'s (``CommandGate``, ``RealtimeTicker``); this node is wiring.

Start: with ``autostart`` the episodes start once the planner is connected and lists at least
``min_usable_policies`` usable policies on its latched /planner/policies (their nodes subscribed
to /sim/observation); a /sim/start call starts them without waiting for policies. With
``wait_for_recorder`` set, neither starts them before that recorder node subscribes to every
per-decision topic. The rules are ``contingency_ros.ros.readiness.StartGate``'s.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float32MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from contingency_msgs.msg import EpisodeEvent, GroundTruth, PerceivedScene, PlannerPolicies
from contingency_ros.episodes import (
    EVALUATION_P_AGGRESSIVE,
    episode_initial_state,
    perception_rng,
)
from contingency_ros.perception import Perception
from contingency_ros.ros import qos, topics
from contingency_ros.ros.convert import (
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
    parse_planner_policies,
    time_msg,
    time_ns,
)
from contingency_ros.ros.diagnostics import OK, WARN, Diagnostics
from contingency_ros.ros.readiness import (
    GraphSnapshot,
    PlannerPoliciesError,
    StartGate,
    node_matches,
    usable_policies,
)
from contingency_ros.ros.runtime import (
    declare,
    describe,
    guarded,
    scenario_parameter,
)
from contingency_ros.ros.sim_timing import CommandGate, RealtimeTicker
from contingency_ros.ros.topics import Label
from contingency_ros.scripted import SafeFallbackPolicy
from contingency_ros.simulator import SimState, Simulator

MODES = ("lockstep", "realtime")
SIM_TIME_START_NS = 1_000_000_000   # sim time starts at 1 s: a zero stamp reads as "unset"
GATE_POLL_S = 0.05                  # before the start: how often the graph is looked at


class SimNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("sim_node", **kwargs)
        self._declare_parameters()
        scenario = scenario_parameter(self.scenario_path)
        self.sim = Simulator(scenario)
        self.dt_ns = round(scenario.timing.decision_dt_s * 1e9)
        self.period_s = 1.0 / (self.realtime_rate_hz or 1.0 / scenario.timing.decision_dt_s)
        self.perception = Perception(self.sim)
        self.codec = SceneCodec(scenario.ego.max_speed_mps)
        self.markers = MarkerBuilder(self.sim)
        self.fallback = SafeFallbackPolicy(self.sim)
        self.diag = Diagnostics(self, lambda: time_msg(self.sim_ns))

        self.pub_clock = self.create_publisher(Clock, topics.CLOCK, qos.CLOCK)
        self.pub_scene = self.create_publisher(PerceivedScene, topics.SCENE, qos.STATE)
        self.pub_truth = (self.create_publisher(GroundTruth, topics.GROUND_TRUTH,
                                                qos.GROUND_TRUTH)
                          if self.publish_ground_truth else None)
        self.pub_obs = self.create_publisher(Float32MultiArray, topics.OBSERVATION, qos.STATE)
        self.pub_odom = self.create_publisher(Odometry, topics.EGO_ODOM, qos.STATE)
        self.pub_markers = self.create_publisher(MarkerArray, topics.MARKERS, qos.MARKERS)
        self.pub_episode = self.create_publisher(EpisodeEvent, topics.EPISODE, qos.EPISODE)
        self.sub_command = self.create_subscription(
            AccelStamped, topics.COMMAND, guarded(self, self._on_command), qos.STATE)
        self.create_subscription(PlannerPolicies, topics.PLANNER_POLICIES,
                                 guarded(self, self._on_planner_policies), qos.LATCHED)
        self.create_service(Trigger, topics.SIM_START, guarded(self, self._on_start_request))
        # Ranges and read-only flags are enforced by rclpy; accepted changes apply here.
        self.add_post_set_parameters_callback(self._apply_change)

        sim_topics = [topics.CLOCK, topics.SCENE, topics.OBSERVATION, topics.EGO_ODOM,
                      topics.EPISODE]
        if self.publish_ground_truth:
            sim_topics.append(topics.GROUND_TRUTH)
        if self.marker_period_s > 0.0:
            sim_topics.append(topics.MARKERS)
        self.gate = StartGate(self.autostart, self.min_usable_policies, self.wait_for_recorder,
                              sim_topics, self.wait_for_recorder_topics)
        self.planner_usable: tuple[str, ...] | None = None   # latest /planner/policies
        self.next_gate_poll = 0.0
        self.logged_wait = ""

        self.sim_ns = SIM_TIME_START_NS
        self.started = False
        self.done = False
        self.episode = -1
        self.state: SimState | None = None
        self.applied_accel = 0.0
        self.commands = CommandGate(lockstep=self.mode == "lockstep")
        self.ticker = RealtimeTicker(self.period_s)
        self.fallback_decisions = 0
        self.decisions_total = 0
        self.episodes_done = 0
        self.next_marker = 0.0
        self.next_clock = 0.0
        self.next_summary = 0.0
        self.perception_rng: np.random.Generator | None = None
        self._warm_up()
        start = (f"autostart with {self.min_usable_policies} usable policies"
                 if self.autostart else f"waiting for {topics.SIM_START}")
        if self.wait_for_recorder:
            start += f", once {self.wait_for_recorder} records"
        self.get_logger().info(f"{self.mode} mode, seed {self.seed}, episodes "
                               f"{self.episodes or 'unlimited'}, {start}")

    def _warm_up(self) -> None:
        """The first step, observation and serialisation of each type cost tens of ms: pay
        them now rather than in the first decision (a late first realtime tick otherwise)."""
        state = episode_initial_state(self.sim, self.seed, 0, self.p_aggressive)
        scene = self.perception.sense(state, perception_rng(self.seed, 0), 0)
        label = Label(0, 0)
        for msg in (self.codec.message(scene, 0),
                    ground_truth_msg(state, self.seed, 0, scene.target_id, 0),
                    observation_msg(self.perception.observation(scene)[0], label), clock_msg(0),
                    odom_msg(self.sim.path, 0.0, 0.0, 0), self.markers.message(state, 0),
                    episode_start_msg(0, 0, self.mode, 0), AccelStamped()):
            serialize_message(msg)
        self.sim.step(state, np.array([0]))

    # ----------------------------------------------------------------------- parameters
    def _declare_parameters(self) -> None:
        self.scenario_path: str = declare(self, "scenario", "", describe(
            "Scenario YAML file; empty = the packaged left turn.", read_only=True))
        self.mode: str = declare(self, "mode", "lockstep", describe(
            "lockstep: step as soon as the command arrives; realtime: fixed rate.",
            read_only=True, choices=MODES), choices=MODES)
        self.seed: int = declare(self, "seed", 0, describe(
            "Run seed S: episode k starts from episode_initial_state(sim, S, k).",
            read_only=True, int_range=(0, 2**31 - 1)))
        self.episodes: int = declare(self, "episodes", 0, describe(
            "Episodes to run, then idle (0 = forever).", read_only=True,
            int_range=(0, 2**31 - 1)))
        self.p_aggressive: float = declare(self, "p_aggressive", EVALUATION_P_AGGRESSIVE,
                                           describe(
            "Probability that each target is aggressive (evaluation: 0.5).", read_only=True,
            float_range=(0.0, 1.0)))
        self.command_timeout_s: float = declare(self, "command_timeout_s", 1.0, describe(
            "Wall seconds to wait for a command before the fallback applies.",
            float_range=(0.001, 60.0)))
        self.realtime_rate_hz: float = declare(self, "realtime_rate_hz", 0.0, describe(
            "Realtime step rate in Hz; 0 = 1 / decision_dt_s of the scenario (sim time then "
            "runs at wall speed).", read_only=True, float_range=(0.0, 1000.0)))
        self.clock_max_rate_hz: float = declare(self, "clock_max_rate_hz", 50.0, describe(
            "Most /clock messages per wall second (one per decision below that); 0 = one per "
            "decision whatever the rate. Matters in lockstep only.", float_range=(0.0, 1e6)))
        self.marker_period_s: float = declare(self, "marker_period_s", 0.2, describe(
            "Wall seconds between /sim/markers messages; 0 = no markers.",
            float_range=(0.0, 3600.0)))
        self.autostart: bool = declare(self, "autostart", True, describe(
            "Start the episodes once a planner is connected and lists min_usable_policies "
            f"usable policies on {topics.PLANNER_POLICIES}; false = wait for a call of "
            f"{topics.SIM_START} (std_srvs/Trigger), which starts them whatever the policies.",
            read_only=True))
        self.min_usable_policies: int = declare(self, "min_usable_policies", 1, describe(
            f"autostart: usable policies the planner must list on {topics.PLANNER_POLICIES} "
            f"(each with its node subscribed to {topics.OBSERVATION}) before the first "
            "episode; 0 = start as soon as a planner is connected.", read_only=True,
            int_range=(0, 1000)))
        self.wait_for_recorder: str = declare(self, "wait_for_recorder", "", describe(
            "Name of a recorder node (e.g. recorder_node; /ns/name for one namespace only): "
            "no episode starts, by autostart or /sim/start, before it subscribes to every "
            "per-decision topic (wait_for_recorder_topics). Empty = do not wait.",
            read_only=True))
        recorder_topics = self.declare_parameter(
            "wait_for_recorder_topics", Parameter.Type.STRING_ARRAY, describe(
                "With wait_for_recorder: the topics it must subscribe to. Unset or empty = the "
                "sim's own topics, /planner/command, /planner/decision and the action topic of "
                "every policy the planner lists as usable.", read_only=True)).value
        self.wait_for_recorder_topics: list[str] = [t for t in (recorder_topics or []) if t]
        self.publish_ground_truth: bool = declare(self, "ground_truth", True, describe(
            f"Publish the hidden truth (mu, desired speeds, exact states) on "
            f"{topics.GROUND_TRUTH} for the recorder and the evaluation; the planner never "
            "reads it.", read_only=True))
        self.exit_when_done: bool = declare(self, "exit_when_done", False, describe(
            "Exit after the last episode instead of idling.", read_only=True))
        self.diagnostics_period_s: float = declare(self, "diagnostics_period_s", 1.0, describe(
            "Wall seconds between status summaries on /diagnostics.",
            float_range=(0.05, 3600.0)))

    def _apply_change(self, params: list[Parameter]) -> None:
        for p in params:
            if p.name in ("command_timeout_s", "marker_period_s", "diagnostics_period_s",
                          "clock_max_rate_hz"):
                setattr(self, p.name, float(p.value))

    # ------------------------------------------------------------------------- episodes
    def _on_start_request(self, request: Trigger.Request,
                          response: Trigger.Response) -> Trigger.Response:
        if self.started:
            response.success, response.message = False, "episodes are already running"
            return response
        self.gate.request()
        self._poll_gate(time.monotonic())
        response.success = True
        response.message = (f"started ({self.mode})" if self.started else
                            f"start requested; waiting for {self.gate.waiting_for}")
        return response

    def _on_planner_policies(self, msg: PlannerPolicies) -> None:
        try:
            self.planner_usable = usable_policies(parse_planner_policies(msg))
        except (MessageError, PlannerPoliciesError) as exc:
            self.diag.problem("bad_planner_policies", str(exc))

    def _graph_snapshot(self) -> GraphSnapshot:
        """What the start depends on, from this node's view of the graph."""
        planner = (self.sub_command.get_publisher_count() > 0
                   and self.pub_scene.get_subscription_count() > 0)
        usable = (self.planner_usable if self.count_publishers(topics.PLANNER_POLICIES) > 0
                  else None)
        observing: set[str] = set()
        if usable:
            readers = {(i.node_namespace, i.node_name)
                       for i in self.get_subscriptions_info_by_topic(topics.OBSERVATION)}
            for name in usable:
                writers = self.get_publishers_info_by_topic(topics.policy_topic(name, "action"))
                if any((i.node_namespace, i.node_name) in readers for i in writers):
                    observing.add(name)
        recorded = {t for t in self.gate.recorder_topics(usable)
                    if any(node_matches(self.wait_for_recorder, i.node_namespace, i.node_name)
                           for i in self.get_subscriptions_info_by_topic(t))}
        return GraphSnapshot(planner, usable, frozenset(observing), frozenset(recorded))

    def _poll_gate(self, now: float) -> None:
        self.next_gate_poll = now + GATE_POLL_S
        snapshot = (self._graph_snapshot() if self.gate.needs_graph
                    else GraphSnapshot(planner_connected=False, usable=None))
        if self.gate.poll(now, snapshot):
            listed = ", ".join(self.planner_usable or ()) or "none"
            self.get_logger().info(f"starting the episodes (the planner lists usable policies: "
                                   f"{listed})")
            self._start()
        elif self.gate.waiting_for != self.logged_wait:
            self.logged_wait = self.gate.waiting_for
            self.get_logger().info(f"waiting for {self.gate.waiting_for}")

    def _start(self) -> None:
        self.started = True
        self.ticker.start(time.monotonic())
        self._begin_episode(0)

    @property
    def label(self) -> Label | None:
        """The decision awaiting its command."""
        return self.commands.label

    @property
    def late_commands(self) -> int:
        return self.commands.late_commands

    def _begin_episode(self, k: int) -> None:
        self.episode = k
        self.state = episode_initial_state(self.sim, self.seed, k, self.p_aggressive)
        self.perception_rng = perception_rng(self.seed, k)
        self.applied_accel = 0.0
        self.commands.begin_episode()
        self.fallback_decisions = 0
        self.pub_episode.publish(episode_start_msg(k, self.seed, self.mode, self.sim_ns))
        self._publish_decision()

    def _publish_decision(self) -> None:
        assert self.state is not None
        scene = self.perception.sense(self.state, self.perception_rng, self.episode,
                                      self.applied_accel)
        label = Label(self.episode, int(self.state.decision_index[0]))
        self.commands.await_command(label)
        # Scene and observation first: they start the planner and the policies (the critical
        # path of lockstep); /clock follows at once, stamped with the same time.
        self.pub_scene.publish(self.codec.message(scene, self.sim_ns))
        self.pub_obs.publish(observation_msg(self.perception.observation(scene)[0], label))
        if self.pub_truth is not None:
            self.pub_truth.publish(ground_truth_msg(self.state, self.seed, self.episode,
                                                    scene.target_id, self.sim_ns))
        self._publish_clock()
        self.pub_odom.publish(odom_msg(self.sim.path, float(self.state.ego_s_m[0]),
                                       float(self.state.ego_v_mps[0]), self.sim_ns))
        now = time.monotonic()
        if self.marker_period_s > 0.0 and now >= self.next_marker:
            self.next_marker = now + self.marker_period_s
            self.pub_markers.publish(self.markers.message(self.state, self.sim_ns))
        self.commands.set_deadline(now, self.command_timeout_s)

    def _step(self, action: int) -> None:
        assert self.state is not None
        out = self.sim.step(self.state, np.array([action]))
        self.applied_accel = float(self.sim.accelerations_mps2[action])
        self.sim_ns += self.dt_ns
        self.decisions_total += 1
        if out.terminated[0] or out.truncated[0]:
            outcome = ("collision" if out.collided[0] else
                       "success" if out.success[0] else "timeout")
            self._publish_clock()
            self.pub_episode.publish(episode_end_msg(
                self.episode, self.seed, self.mode, self.sim_ns, outcome,
                int(self.state.decision_index[0]), float(self.state.score[0]),
                self.late_commands, self.fallback_decisions))
            self.get_logger().info(
                f"episode {self.episode}: {outcome} after {int(self.state.decision_index[0])} "
                f"decisions, score {float(self.state.score[0]):.2f}")
            self.episodes_done += 1
            self.commands.end_episode()
            if self.episodes and self.episodes_done >= self.episodes:
                self.done = True
                self.state = None
                return
            self._begin_episode(self.episode + 1)
        else:
            self._publish_decision()

    def _publish_clock(self) -> None:
        """/clock at each decision, at most ``clock_max_rate_hz`` of wall time: every /clock costs
        each use_sim_time node a callback in rclpy's TimeSource (~0.5 ms, a quarter of lockstep's
        throughput at one per decision), and no stamp of the stack comes from a receiver's clock
        (they all derive from the scene's)."""
        now = time.monotonic()
        if self.clock_max_rate_hz > 0.0 and now < self.next_clock:
            return
        self.next_clock = now + (1.0 / self.clock_max_rate_hz if self.clock_max_rate_hz else 0.0)
        self.pub_clock.publish(clock_msg(self.sim_ns))

    def _fallback_action(self) -> int:
        """The sim's own safe fallback acts on the true state (it stands in for the vehicle's
        last-resort controller, not for a planner)."""
        assert self.state is not None
        return int(self.fallback(self.sim.observation(self.state))[0])

    # ------------------------------------------------------------------------- commands
    def _on_command(self, msg: AccelStamped) -> None:
        try:
            label, action = parse_command(msg, self.sim.accelerations_mps2)
        except MessageError as exc:
            self.diag.problem("bad_command", str(exc))
            return
        refused = self.commands.on_command(label, action, time_ns(msg.header.stamp),
                                           time.monotonic())
        if refused is not None:
            self.diag.problem(refused.kind, refused.text)

    # ------------------------------------------------------------------------- the loop
    def wake_timeout_s(self) -> float:
        now = time.monotonic()
        wake = min(self.next_summary, now + 0.1)
        if self.state is not None:
            if self.mode == "lockstep":
                if self.commands.command is not None:
                    return 0.0
                wake = min(wake, self.commands.deadline)
            else:
                wake = min(wake, self.ticker.wake_at())
        return wake - now

    def on_wake(self) -> None:
        now = time.monotonic()
        if not self.started and now >= self.next_gate_poll:
            self._poll_gate(now)
        if self.state is not None:
            if self.mode == "lockstep":
                self._lockstep(now)
            else:
                self._realtime(now)
        if now >= self.next_summary:
            self.next_summary = now + self.diagnostics_period_s
            self._summary()
        if self.done and self.exit_when_done:
            self.get_logger().info("all episodes done; exiting")
            self.context.try_shutdown()

    def _lockstep(self, now: float) -> None:
        if self.commands.command is not None:
            self._step(self.commands.command)
        elif self.commands.lockstep_timed_out(now):
            self.fallback_decisions += 1
            self.diag.problem("command_timeout", f"no command for {self.label} within "
                              f"{self.command_timeout_s:g} s: fallback applied")
            self._step(self._fallback_action())

    def _realtime(self, now: float) -> None:
        if not self.ticker.due(now):
            return
        if self.ticker.sleep_s(now) > 0.0:
            # The last stretch in a plain sleep: more precise than the executor's timed wait.
            time.sleep(self.ticker.sleep_s(now))
            now = time.monotonic()
        self.ticker.tick(now)
        held = self.commands.realtime_action(now, self.command_timeout_s)
        if held is not None:
            action = held
        else:
            self.fallback_decisions += 1
            self.diag.problem("command_timeout", f"no command for {self.label} and none in the "
                              f"last {self.command_timeout_s:g} s: fallback applied")
            action = self._fallback_action()
        self._step(action)

    def _summary(self) -> None:
        lateness = np.array(self.ticker.take_lateness()) * 1e3   # ticks since the last summary
        values: dict[str, object] = {
            "mode": self.mode, "episode": self.episode, "episodes_done": self.episodes_done,
            "decision": str(self.label) if self.label else "", "decisions": self.decisions_total,
            "late_commands": self.late_commands, "fallback_decisions": self.fallback_decisions,
            "sim_time_s": self.sim_ns / 1e9}
        if self.mode == "realtime":
            for q in (50, 99, 100):
                values[f"tick_lateness_p{q}_ms"] = (f"{np.percentile(lateness, q):.3f}"
                                                    if lateness.size else "")
            values["ticks"] = int(lateness.size)
            # The samples themselves, so that a tool can take percentiles over a longer run.
            values["tick_lateness_ms"] = ",".join(f"{x:.3f}" for x in lateness[:200])
            values["skipped_ticks"] = self.ticker.skipped_ticks
        level = WARN if self.fallback_decisions else OK
        waiting = f": waiting for {self.gate.waiting_for}" if self.gate.waiting_for else ""
        text = (f"waiting to start{waiting}" if not self.started else "done" if self.done
                else f"running episode {self.episode}")
        self.diag.summary(level, text, values)
