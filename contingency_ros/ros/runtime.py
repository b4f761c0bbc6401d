"""How every node of the stack is run: environment hygiene, typed parameter declaration with
descriptors, and the spin loop.

The loop is ``EventsExecutor.spin_once`` driven by the node's own wake-up time: EventsExecutor
is several times cheaper than SingleThreadedExecutor, but its ``spin()`` is broken in these
wheels, and each node has wall-clock deadlines (lockstep command timeout, action deadline,
graph polling) that must not follow sim time.
"""

from __future__ import annotations

import functools
import signal
import sys
import traceback
from collections import Counter
from collections.abc import Callable, Sequence
from types import FrameType
from typing import Any, Protocol, TypeVar

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from ..scenario import Scenario, ScenarioError, load_scenario
from .diagnostics import Diagnostics
from .runtime_env import prepare_environment


class ParameterError(ValueError):
    """A parameter given at start-up is invalid; the text says which, the value and why."""


def scenario_parameter(path: str) -> Scenario:
    """The scenario named by a node's ``scenario`` parameter ('' = the packaged one)."""
    try:
        return load_scenario(path or None)
    except ScenarioError as exc:
        raise ParameterError(f"parameter 'scenario': {exc}") from None


def world_scenario_parameter(path: str, overrides: Sequence[str], model_path: str,
                             ) -> Scenario:
    """The world's scenario of sim_node: its ``world_scenario`` file ('' = the ``scenario``
    parameter's, the model's) with ``world_overrides`` applied, checked against the model
    (``evaluation.check_world_matches_model``)."""
    from ..evaluation import check_world_matches_model

    try:
        world = load_scenario(path or model_path or None, list(overrides))
    except ScenarioError as exc:
        name = "world_overrides" if overrides else "world_scenario"
        raise ParameterError(f"parameter '{name}': {exc}") from None
    try:
        check_world_matches_model(world, scenario_parameter(model_path))
    except ScenarioError as exc:
        raise ParameterError(f"parameter 'world_scenario': {exc}") from None
    return world


def describe(text: str, *, read_only: bool = False,
             float_range: tuple[float, float] | None = None,
             int_range: tuple[int, int] | None = None,
             choices: Sequence[str] | None = None) -> ParameterDescriptor:
    if choices:
        text = f"{text} One of: {', '.join(choices)}."
    d = ParameterDescriptor(description=text, read_only=read_only)
    if float_range is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(float_range[0]),
                                                     to_value=float(float_range[1]), step=0.0)]
    if int_range is not None:
        d.integer_range = [IntegerRange(from_value=int(int_range[0]),
                                        to_value=int(int_range[1]), step=0)]
    if choices:
        d.additional_constraints = f"one of {list(choices)}"
    return d


def declare(node: Node, name: str, default: Any, descriptor: ParameterDescriptor,
            choices: Sequence[str] | None = None) -> Any:
    """Declare one parameter and return its value; a value outside its range or choices, or of
    the wrong type, raises ParameterError naming the parameter."""
    try:
        value = node.declare_parameter(name, default, descriptor).value
    except InvalidParameterTypeException as exc:
        hint = (" (write a floating-point value with a decimal point, e.g. 10.0)"
                if isinstance(default, float) else "")
        raise ParameterError(f"parameter '{name}': {exc}{hint}") from None
    except (InvalidParameterValueException, ParameterException) as exc:
        raise ParameterError(f"parameter '{name}': {exc}") from None
    if choices is not None and value not in choices:
        shown = ", ".join(c for c in choices if c) + (" (or empty)" if "" in choices else "")
        raise ParameterError(f"parameter '{name}' = {value!r}: must be one of {shown}")
    return value


F = TypeVar("F", bound=Callable[..., Any])


def report_exception(node: Node, callback: str, exc: BaseException) -> None:
    """An unexpected exception caught in ``callback`` of ``node``: counted per callback and
    published as an ERROR diagnostic naming it (``Diagnostics.exception``), through the node's
    ``diag`` once it has one; logged with the traceback either way."""
    trace = traceback.format_exc()
    diag = getattr(node, "diag", None)
    if isinstance(diag, Diagnostics):
        diag.exception(callback, exc, trace)
        return
    counts = node.__dict__.setdefault("_early_exceptions", Counter())
    counts[callback] += 1
    node.get_logger().error(f"unexpected exception #{counts[callback]} in {callback} (before "
                            f"diagnostics were up):\n{trace}")


def guarded(node: Node, callback: F, name: str | None = None) -> F:
    """``callback`` with any exception caught and reported (``report_exception``: counted,
    ERROR on /diagnostics naming ``name``, default the callback's ``__name__``, and logged)
    instead of raised: an exception escaping a callback into EventsExecutor can take the
    process down (its error path crashed on a QoS event callback here), and one bad message
    must never stop a node. Expected bad input is refused inside the callback, with a WARN
    problem; what reaches this guard is a bug. ``functools.wraps`` keeps the signature, so rclpy
    still sees whether the callback takes the message info."""
    where: str = name or str(getattr(callback, "__name__", "callback"))

    @functools.wraps(callback)
    def run(*args: Any) -> Any:
        try:
            return callback(*args)
        except Exception as exc:
            if node.context.ok():
                report_exception(node, where, exc)
            return None

    return run  # type: ignore[return-value]


class LoopNode(Protocol):
    """What ``spin`` needs from a node: when to wake at the latest, and what to do then."""

    def wake_timeout_s(self) -> float: ...

    def on_wake(self) -> None: ...


class _Stop:
    """SIGINT/SIGTERM set a flag that the loop checks between callbacks: no callback then runs
    against a context already shut down (which rclpy's own handler allows)."""

    requested = False

    @classmethod
    def handler(cls, signum: int, frame: FrameType | None) -> None:
        cls.requested = True


MAX_WAKE_S = 0.1    # how late a stop request can be noticed


def spin(args: Sequence[str] | None, make_node: Callable[[], Node], prog: str) -> int:
    """The Jazzy ``main`` shape around a LoopNode: init, build (a refused parameter exits 2
    with the reason), spin until SIGINT/SIGTERM or an external shutdown, destroy, shut down."""
    prepare_environment()
    rclpy.init(args=list(args) if args is not None else None,
               signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _Stop.handler)
    node: Node | None = None
    executor = None
    code = 0
    try:
        node = make_node()
        executor = EventsExecutor()
        executor.add_node(node)
        loop: Any = node
        while rclpy.ok() and not _Stop.requested:
            # Which part of the loop was running: an exception escaping spin_once comes from
            # a callback that is not guarded.
            where = "wake_timeout_s"
            try:
                timeout = min(MAX_WAKE_S, max(0.0, loop.wake_timeout_s()))
                where = "executor (unguarded callback)"
                executor.spin_once(timeout_sec=timeout)
                if not _Stop.requested:
                    where = "on_wake"
                    loop.on_wake()
            except ExternalShutdownException:
                break
            except Exception as exc:
                if not rclpy.ok():      # a callback racing an external shutdown
                    break
                # A bug must not take the node down with it: report it and keep serving.
                report_exception(node, where, exc)
    except ParameterError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
