"""sim_node: the left-turn simulator as a ROS 2 node.

Each decision it publishes /clock (its own simulated time), what the ego's sensors report
(``perception.Perception``: contingency_msgs/PerceivedScene on /sim/scene), the policies'
observation computed from that scene (/sim/observation), the ego's odometry, and the hidden
truth (mu, desired speeds, exact states: contingency_msgs/GroundTruth, latched, on
/sim/ground_truth, for the recorder and the evaluation only), all labelled with the decision,
and /tf (frames ``ego`` and ``target_<id>`` in ``map``); markers at most every
``marker_period_s`` of wall time (odometry, /tf and markers only while some node subscribes:
``sim_session.ON_DEMAND_TOPICS``); /tf_static and episode events on /sim/episode (without mu)
at each episode's start. It applies the acceleration of the /planner/command with the
current label and steps the world (``worlds``: the packaged simulator, or Eclipse SUMO with
``world: sumo``), built from its own scenario (``world_scenario``, ``world_overrides``) apart
from the model the planner and the policies use (``scenario``: also the observation encoding
it publishes). Sensor noise of episode k draws from ``perception_rng(seed, k)``, as offline
evaluation does.

Modes: ``lockstep`` advances as soon as the command for the current decision arrives; with none
within ``command_timeout_s`` (wall) it applies the safe fallback (``SafeFallbackPolicy``) and
counts a fallback decision. ``realtime`` steps at ``realtime_rate_hz``: the command for the
current decision if it arrived, else the previous command holds (a late command); with no
command in the episode yet, or none for ``command_timeout_s``, the fallback. These rules are
``contingency_ros.ros.sim_timing``'s (``CommandGate``, ``RealtimeTicker``).

Start: with ``autostart`` the episodes start once the planner is connected and lists at least
``min_usable_policies`` usable policies on its latched /planner/policies (their nodes subscribed
to /sim/observation); a /sim/start call starts them without waiting for policies. With
``wait_for_recorder`` set, neither starts them before that recorder node subscribes to every
per-decision topic. The rules are ``contingency_ros.ros.readiness.StartGate``'s.

Lifecycle (a managed node): parameters are declared at construction, loaded in ``configure``
(scenario, world: SUMO starts there; a bad one leaves the node unconfigured with an ERROR line
naming it); ``activate`` publishes, serves /sim/start and runs the episodes by the rules above;
``deactivate`` stops stepping (a command arriving meanwhile is kept); ``cleanup`` closes the
world. ``activate_on_start`` (default true): configure and activate at construction (a bad
parameter then exits 2); false: wait unconfigured for a manager or ``ros2 lifecycle set``.

This node is wiring: the parameters are ``contingency_ros.ros.sim_parameters``'s, the episode
loop ``sim_session.SimSession``'s, the start ``sim_start.SimStart``'s and the status summary
``sim_summary``'s; it hands what they return to its publishers, logger and diagnostics.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any

from geometry_msgs.msg import AccelStamped
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from std_srvs.srv import Trigger

from contingency_msgs.msg import PlannerPolicies
from contingency_ros.ros import managed, qos, topics
from contingency_ros.ros.convert import time_msg
from contingency_ros.ros.diagnostics import Diagnostics
from contingency_ros.ros.runtime import (
    ParameterError,
    guarded,
    report_exception,
)
from contingency_ros.ros.sim_lifecycle import (
    create_sim_publishers,
    declare_sim_parameters,
    graph_snapshot,
    sim_parameters,
)
from contingency_ros.ros.sim_parameters import SimParameters
from contingency_ros.ros.sim_session import (
    SIM_TIME_START_NS,
    Log,
    Output,
    Problem,
    Publish,
    SimSession,
    open_session,
)
from contingency_ros.ros.sim_start import SimStart, startup_line
from contingency_ros.ros.sim_summary import sim_summary

OK, FAILED = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE


class SimNode(LifecycleNode):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("sim_node", **kwargs)
        start = managed.declare_activate_on_start(self)
        self.declare_error = declare_sim_parameters(self, raise_error=start)
        self.params: SimParameters | None = None
        self.session: SimSession | None = None
        self.starter: SimStart | None = None
        self.pubs: dict[str, Any] = {}
        self.active = False
        self.configure_errors: list[str] = []
        self.policies_msg: PlannerPolicies | None = None     # the latest /planner/policies
        self.carry = (0, SIM_TIME_START_NS)     # where a new session goes on from
        self.diag = Diagnostics(self, lambda: time_msg(
            self.session.sim_ns if self.session else SIM_TIME_START_NS))
        # In every state; commands count once configured, /sim/start once active.
        self.sub_command = self.create_subscription(
            AccelStamped, topics.COMMAND, guarded(self, self._on_command), qos.STATE)
        self.create_subscription(PlannerPolicies, topics.PLANNER_POLICIES,
                                 guarded(self, self._on_planner_policies), qos.LATCHED)
        self.create_service(Trigger, topics.SIM_START, guarded(self, self._on_start_request))
        # Ranges and read-only flags are enforced by rclpy; accepted changes apply here.
        self.add_post_set_parameters_callback(self._apply_change)
        self.next_summary = 0.0
        managed.start(self, start, self.configure_errors)

    def destroy_node(self) -> None:
        self._release()
        super().destroy_node()

    # ----------------------------------------------------------------------- parameters
    def _apply_change(self, params: list[Parameter]) -> None:
        for p in params:
            if self.params is not None:
                self.params.change(p.name, p.value)

    # ------------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            if self.declare_error:
                raise ParameterError(self.declare_error)
            self.params = params = sim_parameters(self)
            self.session = session = open_session(params, *self.carry)
            self.pubs = create_sim_publishers(self, params)
            session.listened = self._listened
            self.starter = SimStart(session)
            if self.policies_msg is not None:
                self._report(self.starter.on_planner_policies(self.policies_msg))
            for msg in session.warm_up():
                serialize_message(msg)
        except ParameterError as exc:
            self._release()
            self.configure_errors.append(str(exc))
            self.get_logger().error(f"configure failed: {exc}")
            return FAILED
        except Exception as exc:    # a bug: reported as in any callback, then unconfigured
            self._release()
            report_exception(self, "on_configure", exc)
            self.configure_errors.append(f"unexpected {type(exc).__name__} in on_configure: "
                                         f"{exc}")
            return TransitionCallbackReturn.ERROR
        self.get_logger().info(startup_line(params))
        return OK

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        assert self.session is not None
        self.session.resume(time.monotonic())
        self.active = True
        return OK

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        return OK

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return OK

    on_shutdown = on_cleanup

    def _release(self) -> None:     # back to unconfigured
        self.active = False
        if self.session is not None:
            self.carry = self.session.carry()
            self.session.world.close()
        for pub in self.pubs.values():
            self.destroy_publisher(pub)
        self.session, self.starter, self.params, self.pubs = None, None, None, {}

    # ------------------------------------------------------------------------- outputs
    def _listened(self, topic: str) -> bool:     # does some node subscribe to topic now?
        return topic in self.pubs and self.pubs[topic].get_subscription_count() > 0

    def _emit(self, outputs: Iterable[Output]) -> None:
        """Each output as it comes (to its publisher, the log, /diagnostics); then the
        decision published awaits its command."""
        assert self.session is not None
        for out in outputs:
            if isinstance(out, Publish):
                self.pubs[out.topic].publish(out.msg)
            elif isinstance(out, Log):
                self.get_logger().info(out.text)
            else:
                self.diag.problem(out.kind, out.text)
        self.session.published(time.monotonic())

    def _report(self, problem: Problem | None) -> None:
        if problem is not None:
            self.diag.problem(problem.kind, problem.text)

    # ------------------------------------------------------------------------ callbacks
    def _on_command(self, msg: AccelStamped) -> None:
        if self.session is not None:
            self._report(self.session.on_command(msg, time.monotonic()))

    def _on_planner_policies(self, msg: PlannerPolicies) -> None:
        self.policies_msg = msg
        if self.starter is not None:
            self._report(self.starter.on_planner_policies(msg))

    def _on_start_request(self, request: Trigger.Request,
                          response: Trigger.Response) -> Trigger.Response:
        if not self.active or self.starter is None:
            state = "inactive" if self.session is not None else "unconfigured"
            response.success, response.message = False, f"sim_node is {state}: activate it"
            return response
        requested = self.starter.request()
        if requested:
            self._poll_gate(time.monotonic())
        response.success, response.message = self.starter.reply(requested)
        return response

    # ------------------------------------------------------------------------ the start
    def _poll_gate(self, now: float) -> None:
        starter = self.starter
        assert starter is not None
        self._emit(starter.poll(now, lambda: graph_snapshot(
            self, starter, self.sub_command, self.pubs[topics.SCENE])))

    # ------------------------------------------------------------------------- the loop
    def wake_timeout_s(self) -> float:
        now = time.monotonic()
        if not self.active or self.session is None:
            return 0.1
        return min(self.next_summary, now + 0.1, self.session.wake_at(now)) - now

    def on_wake(self) -> None:
        """Active only: the start's polls, the steps and the periodic summary."""
        session, starter, params = self.session, self.starter, self.params
        if not self.active or session is None or starter is None or params is None:
            return
        now = time.monotonic()
        if starter.due(now):
            self._poll_gate(now)
        pause = session.tick_pause_s(now)
        if pause > 0.0:
            time.sleep(pause)           # the last stretch to a realtime tick
        self._emit(session.advance(time.monotonic() if pause > 0.0 else now))
        if now >= self.next_summary:
            self.next_summary = now + params.diagnostics_period_s
            summary = sim_summary(session, starter.gate.waiting_for)
            self.diag.summary(summary.level, summary.text, summary.values)
        if session.done and params.exit_when_done:
            self.get_logger().info("all episodes done; exiting")
            self.context.try_shutdown()
