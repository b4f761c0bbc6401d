"""Helpers for system tests of the stack: real node processes on a private ROS domain, and a
probe (monitor + publishers + parameter client) in the test process, each owning its Context.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions

from contingency_ros.ros.monitor import StackMonitor
from contingency_ros.ros.processes import (
    NodeProcess,
    node_environment,
    node_process,
    stop_processes,
)
from contingency_ros.ros.runtime_env import prepare_environment

if TYPE_CHECKING:
    from contingency_ros.scenario import Scenario


def write_checkpoints(directory: Path, policies: Iterable[tuple[str, str, int]],
                      scenario: Scenario | None = None) -> Path:
    """Random-weight checkpoints ``<directory>/<name>`` for (name, role, seed) of ``scenario``
    (default: the packaged one; the checkpoints carry its digest): the stack's behaviour does
    not depend on the weights being trained."""
    import torch

    from contingency_ros.checkpoint import save_policy
    from contingency_ros.qnetwork import QNetwork
    from contingency_ros.scenario import load_scenario

    sc = load_scenario() if scenario is None else scenario
    for name, role, seed in policies:
        torch.manual_seed(seed)
        net = QNetwork(sc.observation.size, len(sc.ego.accelerations_mps2))
        save_policy(directory / name, net, name=name, role=role, scenario=sc, training={},
                    seed=seed)
    return directory


def stack_policies(config: Path | None = None) -> list[tuple[str, str, str]]:
    """(ROS policy name, checkpoint file name, role) of every policy section of the stack's
    params file (default config/stack.yaml), in its order: the planner's planning order."""
    import yaml

    from contingency_ros.ros.paths import SOURCE_ROOT

    path = config or SOURCE_ROOT / "config" / "stack.yaml"
    sections = yaml.safe_load(path.read_text())
    return [(p["policy_name"], Path(p["checkpoint"]).name, p["role"])
            for s in sections.values() if "checkpoint" in (p := s["ros__parameters"])]


def stack_checkpoints(config: Path | None = None) -> list[tuple[str, str, int]]:
    """write_checkpoints' (name, role, seed) for the stack's policies: random weights, one seed
    each."""
    return [(ckpt, role, seed) for seed, (_, ckpt, role) in enumerate(stack_policies(config))]


class NodeSet:
    """Node processes of one test, all on ``domain_id``; ``stop()`` ends every one of them."""

    def __init__(self, domain_id: int, log_dir: Path) -> None:
        self.domain_id = domain_id
        self.log_dir = log_dir
        self.env = node_environment(domain_id, log_dir)
        self.procs: list[NodeProcess] = []

    def start(self, executable: str, name: str, params: Mapping[str, object] | None = None,
              params_files: Iterable[Path] = ()) -> NodeProcess:
        p = node_process(executable, name, self.log_dir, list(params_files),
                         {"use_sim_time": True, **(params or {})})
        self.procs.append(p.start(self.env))
        return p

    def stop(self, deadline_s: float = 10.0) -> dict[str, int]:
        return stop_processes(self.procs, deadline_s)

    def logs(self) -> str:
        return "\n".join(f"--- {p.name} ({p.poll()}):\n{p.log_tail(30)}" for p in self.procs)


class Probe:
    """The test process on the stack's domain: a StackMonitor plus publishers and a parameter
    client. Every probe of the process is kept in ``Probe.created``, so that a test fixture can
    fail any test during which a node reported an unexpected exception
    (``unexpected_exceptions``)."""

    created: ClassVar[list[Probe]] = []

    def __init__(self, domain_id: int, name: str = "test_probe") -> None:
        prepare_environment()
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.monitor = StackMonitor(self.context, name=name, keep_decisions=20000)
        self._publishers: dict[tuple[str, type], Publisher] = {}
        self.exceptions_seen = 0       # of monitor.exceptions, already reported
        Probe.created.append(self)

    def publisher(self, msg_type: type, topic: str, qos: QoSProfile) -> Publisher:
        key = (topic, msg_type)
        if key not in self._publishers:
            self._publishers[key] = self.monitor.create_publisher(msg_type, topic, qos)
        return self._publishers[key]

    def publish(self, msg: Any, topic: str, qos: QoSProfile, subscribers: int = 1,
                timeout_s: float = 15.0) -> None:
        """Publish once ``subscribers`` subscriptions are matched (discovery takes up to ~3 s)."""
        pub = self.publisher(type(msg), topic, qos)
        if not self.monitor.spin_until(lambda: pub.get_subscription_count() >= subscribers,
                                       timeout_s):
            raise TimeoutError(f"{topic}: {pub.get_subscription_count()} subscribers after "
                               f"{timeout_s} s, wanted {subscribers}")
        pub.publish(msg)

    def wait(self, done: Callable[[], bool], timeout_s: float,
             check: Callable[[], None] | None = None) -> bool:
        return self.monitor.spin_until(done, timeout_s, check)

    def decisions_since(self, t: float) -> list[dict[str, Any]]:
        return [d for when, d in self.monitor.decisions if when >= t]

    def set_parameters(self, node: str, values: Mapping[str, Any],
                       timeout_s: float = 15.0) -> list[SetParametersResult]:
        client = self.monitor.create_client(SetParameters, f"/{node}/set_parameters")
        try:
            if not self.wait(client.service_is_ready, timeout_s):
                raise TimeoutError(f"/{node}/set_parameters not available")
            request = SetParameters.Request(parameters=[
                Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
            future = client.call_async(request)
            if not self.wait(future.done, timeout_s):
                raise TimeoutError(f"/{node}/set_parameters did not answer")
            result = future.result()
            assert result is not None
            return list(result.results)
        finally:
            self.monitor.destroy_client(client)

    def close(self) -> None:
        self.monitor.close()
        rclpy.try_shutdown(context=self.context)


def unexpected_exceptions() -> list[str]:
    """The unexpected callback exceptions (ERROR ``<node>: callback_exception`` diagnostics)
    that any probe of this process received since this was last called; one line each."""
    out: list[str] = []
    for probe in Probe.created:
        new = probe.monitor.exceptions[probe.exceptions_seen:]
        probe.exceptions_seen += len(new)
        out += [f"{s.name}: {s.message}" for _, s in new]
    return out


def wait_exit(proc: NodeProcess, timeout_s: float) -> int | None:
    """The exit code once ``proc`` ends, or None after ``timeout_s``."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        code = proc.poll()
        if code is not None:
            return code
        time.sleep(0.05)
    return proc.poll()
