"""planner_node: hierarchical contingency planning over the policies it discovers; the
wiring of its parameters, topics and loop.

Each listed policy found by its /policy/<name>/description topic is subscribed to
(description, weights, action: ``contingency_ros.ros.planner_policies``); which are usable is
``contingency_ros.ros.registry``'s business. For each /sim/scene (what the ego's sensors
report, nothing hidden; it never subscribes to /sim/ground_truth or /sim/episode) it plans with
every usable mirror, or the safe fallback with none (``contingency_ros.ros.planner_scenes``),
and publishes /planner/command and /planner/decision (``contingency_ros.ros.planner_decisions``).
Which action becomes the command (the chosen node's served action within
``action_deadline_s``, else the mirror's, with the reason) is ``contingency_ros.ros.arbitration``'s.

A managed (lifecycle) node: configure loads the scenario, the policy list and warms up, and
creates the topics (a bad parameter fails it with an ERROR naming the parameter; the node stays
unconfigured); activate plans for the scenes that arrive; deactivate stops planning (no
command, no decision); cleanup and shutdown release the topics and the policies. A policy whose
node leaves the active state is dropped at its transition event
(``contingency_ros.ros.planner_wiring``). ``activate_on_start`` (default): configure and
activate at start-up, where a bad parameter ends the process (exit 2).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any

from geometry_msgs.msg import AccelStamped
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from std_msgs.msg import Float32MultiArray

from contingency_msgs.msg import PerceivedScene, PlannerDecision, PlannerPolicies
from contingency_ros.ros import managed, qos, topics
from contingency_ros.ros.arbitration import Verdict
from contingency_ros.ros.convert import planner_policies_msg
from contingency_ros.ros.diagnostics import Diagnostics
from contingency_ros.ros.effects import Log, Problem
from contingency_ros.ros.planner_decisions import DecisionBook
from contingency_ros.ros.planner_parameters import PLANNER_PARAMETERS, PlannerParameters
from contingency_ros.ros.planner_policies import (
    Effect,
    Listing,
    PolicyTracker,
    Subscribe,
    Unsubscribe,
    Watch,
    checkpoint_decoder,
)
from contingency_ros.ros.planner_scenes import ScenePlanner
from contingency_ros.ros.planner_wiring import PolicyWiring
from contingency_ros.ros.registry import PolicyRegistry
from contingency_ros.ros.runtime import ParameterError, declare, guarded, scenario_parameter


class PlannerNode(LifecycleNode):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("planner_node", **kwargs)
        self.values = {name: declare(self, name, default, descriptor)
                       for name, default, descriptor in PLANNER_PARAMETERS}
        activate_on_start = managed.declare_activate_on_start(self)
        self.diag = Diagnostics(self)
        self.configured = self.active = False
        self.configure_errors: list[str] = []
        self.next_poll = self.next_summary = 0.0
        self.add_post_set_parameters_callback(self._apply_change)
        managed.start(self, activate_on_start, self.configure_errors)

    # ----------------------------------------------------------------------- lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.params = params = PlannerParameters.from_values(self.values)
            self.scenario = scenario_parameter(params.scenario)
        except ParameterError as exc:
            self.configure_errors.append(str(exc))
            self.get_logger().error(f"configure failed: {exc}")
            return managed.FAILURE
        self.planner = ScenePlanner(self.scenario, params.samples, params.seed)
        sim = self.planner.sim
        self.book = DecisionBook(sim.accelerations_mps2, params.seed,
                                 self.scenario.timing.decision_dt_s)
        self.pub_command = self.create_publisher(AccelStamped, topics.COMMAND, qos.STATE)
        self.pub_decision = self.create_publisher(PlannerDecision, topics.DECISION,
                                                  qos.DECISION)
        self.pub_policies = self.create_publisher(PlannerPolicies, topics.PLANNER_POLICIES,
                                                  qos.LATCHED)
        self._subs = [self.create_subscription(PerceivedScene, topics.SCENE,
                                               guarded(self, self._on_scene), qos.STATE),
                      self.create_subscription(Float32MultiArray, topics.OBSERVATION,
                                               guarded(self, self._on_observation), qos.STATE)]
        registry = PolicyRegistry(params.liveliness_lease_s, checkpoint_decoder(
            self.scenario, params.allow_other_scenario), params.allowed)
        self.policies = PolicyTracker(registry, params.max_weights_bytes, sim.n_actions)
        self.wiring = PolicyWiring(self, self.policies, params.liveliness_lease_s, self._apply,
                                   lambda rec, served: self._finish(
                                       self.planner.arbiter.on_served(rec, served)))
        self._warm_up()
        self.configured = True
        self.next_poll = self.next_summary = 0.0
        self._apply(self.policies.publish(time.monotonic()))
        self.get_logger().info(f"planning with M = {self.planner.controller.planner.samples}, "
                               f"action deadline {params.action_deadline_s * 1e3:g} ms")
        return managed.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = True
        return managed.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._finish(self.planner.arbiter.supersede())   # the open decision gets its command
        self.active = False
        return managed.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return managed.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._release()
        return managed.SUCCESS

    def _release(self) -> None:
        if not self.configured:
            return
        self.configured = False
        self.wiring.close()
        for sub in self._subs:
            self.destroy_subscription(sub)
        for pub in (self.pub_command, self.pub_decision, self.pub_policies):
            self.destroy_publisher(pub)

    def _apply_change(self, params: list[Parameter]) -> None:
        for p in params:
            self.values[p.name] = p.value
            if self.configured:
                self.params.change(p.name, p.value)

    def _warm_up(self) -> None:
        """Compile and allocate before the first real decision (numba, first serialisation)."""
        self.planner.warm_up()
        for msg in (AccelStamped(), PlannerDecision(), PlannerPolicies()):
            serialize_message(msg)
        import contingency_ros.checkpoint  # noqa: F401 - safetensors now, not at the first mirror

    # ------------------------------------------------------------------------- policies
    def _apply(self, effects: Iterable[Problem | Log | Effect]) -> None:
        """Report, log, publish and (un)subscribe as the planner's plain classes say."""
        for e in effects:
            if isinstance(e, Problem):
                self.diag.problem(e.kind, e.text, e.level, e.values)
            elif isinstance(e, Log):
                self.get_logger().info(e.text)
            elif isinstance(e, Listing):
                e.listing["wall_time_s"] = time.time()
                self.pub_policies.publish(planner_policies_msg(e.listing))
            elif isinstance(e, Subscribe):
                self.wiring.subscribe(e.record)
            elif isinstance(e, Watch):
                self.wiring.watch(e.record, e.node)
            elif isinstance(e, Unsubscribe):
                self.wiring.unsubscribe(e.name)

    # ------------------------------------------------------------------- scenes, decisions
    def _on_observation(self, msg: Float32MultiArray) -> None:
        if self.active:
            self._apply(self.planner.on_observation(msg))

    def _on_scene(self, msg: PerceivedScene) -> None:
        if not self.active:
            return
        received = time.monotonic()
        scene = self.planner.take(msg)
        if isinstance(scene, Problem):
            self._apply([scene])
            return
        self._finish(self.planner.arbiter.supersede())
        pending, problems = self.planner.plan(scene, received,
                                              self.policies.usable(received),
                                              self.params.action_deadline_s)
        self._apply(problems)
        self._finish(self.planner.arbiter.open(pending))

    def _finish(self, verdict: Verdict | None) -> None:
        """Publish the command and the decision of a finished decision (None: none)."""
        if verdict is None or not self.active:
            return
        self._apply(self.book.served_problems(verdict))
        self.pub_command.publish(self.book.command(verdict))
        decision, problems = self.book.record(verdict, time.monotonic())
        self._apply(problems)
        self.pub_decision.publish(decision)

    # ------------------------------------------------------------------------- the loop
    def wake_timeout_s(self) -> float:
        now = time.monotonic()
        if not self.configured:
            return 1.0
        wake = min(self.next_poll, self.next_summary)
        deadline = self.planner.arbiter.deadline()
        if deadline is not None:
            wake = min(wake, deadline)
        return min(wake, self.policies.registry.next_expiry(now)) - now

    def on_wake(self) -> None:
        if not self.configured:
            return
        now = time.monotonic()
        self._finish(self.planner.arbiter.expire(now))
        if now >= self.next_poll:
            self.next_poll = now + self.params.graph_poll_period_s
            self._apply(self.policies.poll(self.wiring.graph(), time.monotonic()))
            self.wiring.ask_states()
        else:
            self._apply(self.policies.refresh(now))
        for rec in self.policies.resyncs():
            # Not from the callback that reset it: a subscription is not destroyed while
            # the executor may be dispatching to it.
            self.wiring.subscribe_description(rec)
        if now >= self.next_summary:
            self.next_summary = now + self.params.diagnostics_period_s
            usable = [e.name for e in self.policies.usable(time.monotonic())]
            self.diag.summary(*self.book.summary(usable, self.planner.episode,
                                                 sorted(self.policies.registry.ignored)))
