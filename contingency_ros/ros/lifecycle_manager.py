"""Bringing the stack's managed nodes (sim_node, policy_node, planner_node) up through their
standard lifecycle services: ``LifecycleManager`` is a plain class around its own rclpy node in
a given context. ``bring_up`` configures every node at once (each loads its own parameters,
weights and world in its own process), then activates them one after another in the order
given (the stack's: the sim, the policies, the planner); the first failure raises
``LifecycleError`` naming the node, the transition and the state the node is in.

``refuse_invalid_transitions`` is for the managed nodes themselves: rclpy's change_state service
raises on a transition the state machine does not have from the current state (rcl_lifecycle's
"Transition is not registered"), so the caller gets no answer and the node reports an
unexpected exception; with it the node answers ``success: false`` and logs a WARN line naming
the transition and its state."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.client import Client
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode

TRANSITIONS = {"configure": Transition.TRANSITION_CONFIGURE,
               "cleanup": Transition.TRANSITION_CLEANUP,
               "activate": Transition.TRANSITION_ACTIVATE,
               "deactivate": Transition.TRANSITION_DEACTIVATE}
SPIN_S = 0.02


class LifecycleError(RuntimeError):
    """A node did not make a transition; the text names the node, the transition and its
    state."""


def refuse_invalid_transitions(node: LifecycleNode) -> None:
    """Make ``node``'s change_state service answer ``success: false`` to a transition that is
    not registered for its current state (logged as a WARN line), instead of raising."""
    service = node._service_change_state
    serve = service.callback

    def change_state(request: ChangeState.Request,
                     response: ChangeState.Response) -> ChangeState.Response:
        state = node._state_machine.current_state[1]
        try:
            result: ChangeState.Response = serve(request, response)
            return result
        except _rclpy.RCLError as exc:
            transition = request.transition.label or str(request.transition.id)
            node.get_logger().warning(f"transition {transition!r} refused: the node is "
                                      f"{state} ({exc})")
            response.success = False
            return response

    service.callback = change_state


def node_path(name: str) -> str:
    """'/sim_node' for 'sim_node' or '/sim_node'."""
    return name if name.startswith("/") else f"/{name}"


class LifecycleManager:
    """Lifecycle transitions of other nodes, through a node ``name`` in ``context``."""

    def __init__(self, context: rclpy.Context, name: str = "lifecycle_manager") -> None:
        self.context = context
        self.node = rclpy.create_node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self._clients: dict[tuple[str, str], Client] = {}

    def _client(self, node: str, service: str) -> Client:
        key = (node_path(node), service)
        if key not in self._clients:
            srv_type: Any = ChangeState if service == "change_state" else GetState
            self._clients[key] = self.node.create_client(srv_type, f"{key[0]}/{service}")
        return self._clients[key]

    def _spin_until(self, done: Callable[[], bool], deadline: float,
                    check: Callable[[], None] | None) -> bool:
        while not done():
            if check is not None:
                check()
            if time.monotonic() >= deadline or not self.context.ok():
                return done()
            self.executor.spin_once(timeout_sec=SPIN_S)
        return True

    def _call(self, node: str, service: str, request: Any, deadline: float,
              check: Callable[[], None] | None) -> Any:
        client = self._client(node, service)
        if not self._spin_until(client.service_is_ready, deadline, check):
            raise LifecycleError(f"{node_path(node)}: no {node_path(node)}/{service} service "
                                 "(is the node running, and a managed node?)")
        future = client.call_async(request)
        if not self._spin_until(future.done, deadline, check):
            raise LifecycleError(f"{node_path(node)}: {service} did not answer in time")
        return future.result()

    def get_state(self, node: str, timeout_s: float = 10.0,
                  check: Callable[[], None] | None = None) -> str:
        """The node's state label (unconfigured, inactive, active, finalized...)."""
        result = self._call(node, "get_state", GetState.Request(),
                            time.monotonic() + timeout_s, check)
        return str(result.current_state.label)

    def change_state(self, node: str, transition: str, timeout_s: float = 30.0,
                     check: Callable[[], None] | None = None) -> None:
        """One transition (configure, activate, deactivate, cleanup) of ``node``."""
        self.change_states([node], transition, time.monotonic() + timeout_s, check)

    def change_states(self, nodes: Sequence[str], transition: str, deadline: float,
                      check: Callable[[], None] | None = None) -> None:
        """``transition`` of every node at once; LifecycleError names the first that fails."""
        request = ChangeState.Request(transition=Transition(id=TRANSITIONS[transition]))
        clients = [self._client(n, "change_state") for n in nodes]
        for n, c in zip(nodes, clients, strict=True):
            if not self._spin_until(c.service_is_ready, deadline, check):
                raise LifecycleError(f"{node_path(n)}: no {node_path(n)}/change_state service "
                                     f"for {transition} (is the node running, and a managed "
                                     "node?)")
        futures = [c.call_async(request) for c in clients]
        self._spin_until(lambda: all(f.done() for f in futures), deadline, check)
        for n, f in zip(nodes, futures, strict=True):
            if not f.done():
                raise LifecycleError(f"{node_path(n)}: {transition} did not finish in time")
            result = f.result()
            if result is None or not result.success:
                state = self.get_state(n, max(1.0, deadline - time.monotonic()), check)
                raise LifecycleError(f"{node_path(n)}: {transition} failed; the node is "
                                     f"{state} (its log says why)")

    def bring_up(self, nodes: Sequence[str], timeout_s: float,
                 check: Callable[[], None] | None = None) -> float:
        """Configure every node of ``nodes`` at once, then activate them in that order, all
        within ``timeout_s``; a node already active is left so. Returns the seconds taken.
        ``check`` runs while waiting (e.g. to raise if a node process died)."""
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        states = {n: self.get_state(n, max(0.0, deadline - time.monotonic()), check)
                  for n in nodes}
        self.change_states([n for n in nodes if states[n] == "unconfigured"], "configure",
                           deadline, check)
        for n in nodes:
            if states[n] != "active":
                self.change_states([n], "activate", deadline, check)
        return time.monotonic() - t0

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.executor.shutdown()
        self.node.destroy_node()

