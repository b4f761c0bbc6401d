"""What the policy and planner nodes share as managed (lifecycle) nodes: the
``activate_on_start`` parameter and the start-up that configures and activates a node by itself
(with ``lifecycle_manager.refuse_invalid_transitions``: a transition the current state does not
offer is answered ``success = false`` and leaves the state as it is). ``change_state`` and
``get_state`` are a client side that spins the caller's own node, for tests.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.node import Node

from .lifecycle_manager import refuse_invalid_transitions
from .runtime import ParameterError, declare, describe

ACTIVE = State.PRIMARY_STATE_ACTIVE
SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE


def declare_activate_on_start(node: LifecycleNode) -> bool:
    return bool(declare(node, "activate_on_start", True, describe(
        "Configure and activate right after start-up; false: start unconfigured and wait for "
        "lifecycle transitions (a manager, or ros2 lifecycle set).", read_only=True)))


def current_state(node: LifecycleNode) -> tuple[int, str]:
    state_id, label = node._state_machine.current_state
    return int(state_id), str(label)


def start(node: LifecycleNode, activate_on_start: bool, configure_error: list[str]) -> None:
    """With ``activate_on_start``, configure and activate ``node`` now: a failed configure
    raises ParameterError with the reason ``on_configure`` left in ``configure_error``."""
    refuse_invalid_transitions(node)      # success = false, not an exception
    if not activate_on_start:
        node.get_logger().info("unconfigured: waiting for lifecycle transitions")
        return
    if node.trigger_configure() != SUCCESS:
        raise ParameterError(configure_error[-1] if configure_error else "configure failed")
    if node.trigger_activate() != SUCCESS:
        raise ParameterError("activate failed")


Wait = Callable[[Callable[[], bool]], bool]     # spin until done() or a deadline; done()?


def _call(client_node: Node, srv_type: Any, service: str, request: Any, wait: Wait,
          tries: int = 1) -> Any:
    """``tries`` > 1 sends an unanswered request again (only for a request that may be repeated:
    a response the server wrote before it matched this client's reader is never delivered)."""
    client = client_node.create_client(srv_type, service)
    try:
        if not wait(client.service_is_ready):
            raise TimeoutError(f"{service} not available")
        for _ in range(tries):
            future = client.call_async(request)
            if wait(future.done):
                break
        else:
            raise TimeoutError(f"{service} did not answer")
        return future.result()
    finally:
        client_node.destroy_client(client)


def change_state(client_node: Node, node: str, transition_id: int, wait: Wait) -> bool:
    """Ask ``node`` (fully qualified) for a transition through its change_state service, from
    ``client_node`` (spun by ``wait``); its answer's ``success``."""
    request = ChangeState.Request(transition=Transition(id=transition_id))
    return bool(_call(client_node, ChangeState, f"{node}/change_state", request, wait).success)


def get_state(client_node: Node, node: str, wait: Wait) -> str:
    """The label of ``node``'s current lifecycle state, from its get_state service."""
    result = _call(client_node, GetState, f"{node}/get_state", GetState.Request(), wait, tries=2)
    return str(result.current_state.label)
