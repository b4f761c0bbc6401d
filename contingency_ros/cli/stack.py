"""contingency-stack: run the whole ROS 2 stack as separate processes and drive N episodes.

Starts sim_node, one policy_node per policy section of the parameter file (by default the
recommended controller: pi_star from models/pi_star as the optimal policy, pi1_rbinit from
models/pi1_rbinit and pi2_rbinit from models/pi2_rbinit as the contingency policies;
config/paper_pair.yaml is the paper's pair, pi_star and pi1_rbinit), planner_node, with --bags and
an installed recorder_node the recorder, and with --view viewer_node (the stack live in Foxglove,
docs/view.md). sim_node, the policy nodes and planner_node are managed (lifecycle) nodes: they
start with ``activate_on_start: false`` and the launcher configures and activates them
(``contingency_ros.ros.lifecycle_manager``: the sim, the policies, the planner); with --no-activate
it leaves them unconfigured and prints the ``ros2 lifecycle set`` commands that bring them up. It
then waits until the graph is up (every node subscribed, every policy mirrored by the planner),
starts the episodes (/sim/start; when recording, the sim holds them until the recorder is
subscribed to every per-decision topic: its ``wait_for_recorder`` parameter), prints one line per
episode and a summary, and stops every node (SIGINT, then SIGKILL after a deadline) when done or on
Ctrl-C. Exits 1 if a node died, 130 on Ctrl-C.

Parameters come from one ROS params file (config/stack.yaml: a ``/**`` section for all nodes and
one section per node name), the same file launch/contingency.launch.py uses; command-line options
override it.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import yaml

from ..ros.runtime_env import PROFILE_VARIABLES
from ..worlds.base import WORLDS

if TYPE_CHECKING:
    from ..ros.lifecycle_manager import LifecycleManager
    from ..ros.monitor import EpisodeRecord, StackMonitor
    from ..ros.processes import NodeProcess

DEFAULT_CONFIG = "config/stack.yaml"
DECISION_GRACE_S = 2.0   # wall s an ended episode waits for its last /planner/decision messages
MANAGED = ("sim_node", "policy_node", "planner_node")   # the lifecycle nodes' executables


class StackError(RuntimeError):
    """The stack could not run as asked; the text says why."""


@dataclass(frozen=True)
class NodeSpec:
    executable: str          # sim_node | policy_node | planner_node | recorder_node
    name: str                # ROS node name (its params-file section)
    params: dict[str, Any]   # the section's ros__parameters


def read_config(path: Path) -> dict[str, dict[str, Any]]:
    """Node name -> ros__parameters of a ROS params file."""
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise StackError(f"cannot read parameter file {path}: {exc}") from None
    if not isinstance(data, dict):
        raise StackError(f"{path}: expected node sections (e.g. '/**:', 'sim_node:')")
    out: dict[str, dict[str, Any]] = {}
    for key, section in data.items():
        params = (section or {}).get("ros__parameters", {}) if isinstance(section, dict) else None
        if not isinstance(params, dict):
            raise StackError(f"{path}: section {key!r} has no 'ros__parameters' mapping")
        out[str(key).lstrip("/") if key != "/**" else "/**"] = params
    return out


def check_policy_list(policies: Sequence[dict[str, Any]], planner: dict[str, Any]) -> None:
    """Raise StackError if a policy node to be started (its parameters) could not drive: its
    name or role is not in the planner's ``policies`` parameter (unless the planner's
    ``allow_unlisted_policies`` is set)."""
    from ..ros.registry import DEFAULT_POLICIES, PolicyList, PolicyListError

    entries = planner.get("policies", list(DEFAULT_POLICIES))
    try:
        listed = PolicyList.parse([str(e) for e in entries] if isinstance(entries, list)
                                  else [str(entries)],
                                  bool(planner.get("allow_unlisted_policies", False)))
    except PolicyListError as exc:
        raise StackError(f"planner_node parameter 'policies': {exc}") from None
    for params in policies:
        name, role = str(params.get("policy_name", "")), str(params.get("role", "") or "")
        spec = listed.spec(name)
        if spec is None and not listed.allow_unlisted:
            raise StackError(f"policy {name!r} is not in planner_node's policies parameter "
                             f"({listed}): the planner would ignore it. Add "
                             f"'{name}:{role or '<role>'}' to it")
        if spec is not None and role and role != spec.role:
            raise StackError(f"policy {name!r} has role {role!r}, but planner_node's policies "
                             f"parameter lists it as {spec.role!r}: the planner would refuse it")


def stack_nodes(config: dict[str, dict[str, Any]], record: bool,
                view: bool = False) -> list[NodeSpec]:
    """The processes to start: sim, every section with a ``checkpoint`` (a policy node), the
    planner, the recorder when recording and the Foxglove viewer with ``view``. Every policy
    must be one the planner's ``policies`` parameter lists (``check_policy_list``)."""
    specs = [NodeSpec("sim_node", "sim_node", config.get("sim_node", {}))]
    for name, params in config.items():
        if name != "/**" and "checkpoint" in params:
            if not params.get("policy_name"):
                raise StackError(f"policy section {name!r} needs a policy_name parameter")
            specs.append(NodeSpec("policy_node", name, params))
    if len(specs) == 1:
        raise StackError("the parameter file has no policy section (one with 'checkpoint')")
    specs.append(NodeSpec("planner_node", "planner_node", config.get("planner_node", {})))
    check_policy_list([s.params for s in specs if s.executable == "policy_node"],
                      specs[-1].params)
    if record:
        specs.append(NodeSpec("recorder_node", "recorder_node", config.get("recorder_node", {})))
    if view:
        specs.append(NodeSpec("viewer_node", "viewer_node", config.get("viewer_node", {})))
    return specs


def managed_nodes(specs: Sequence[NodeSpec]) -> list[str]:
    """The names of the managed nodes among ``specs``, in the order they are brought up (the
    sim, the policies, the planner: ``stack_nodes``' order)."""
    return [spec.name for spec in specs if spec.executable in MANAGED]


def lifecycle_commands(names: Sequence[str]) -> list[str]:
    """The ``ros2 lifecycle set`` commands that bring ``names`` up, in order."""
    return [f"ros2 lifecycle set /{name} {transition}"
            for transition in ("configure", "activate") for name in names]


def recorder_available() -> bool:
    return importlib.util.find_spec("recorder_node.main") is not None or bool(
        shutil.which("recorder_node"))


def viewer_available() -> bool:
    """viewer_node needs foxglove-sdk (``pip install 'contingency_ros[view]'``)."""
    return importlib.util.find_spec("foxglove") is not None


def parse_set(items: Sequence[str]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, value = item.partition("=")
        node, dot, param = key.strip().partition(".")
        if not sep or not dot or not node or not param:
            raise StackError(f"--set expects NODE.PARAM=VALUE, got {item!r}")
        out.setdefault(node, {})[param] = yaml.safe_load(value)
    return out


def _format_episode(rec: EpisodeRecord) -> str:
    e = rec.end or {}
    return (f"episode {rec.episode:4d}  seed {rec.seed}  {e.get('outcome', '?'):9s} "
            f"{e.get('steps', 0):3d} steps  score {float(e.get('score', math.nan)):6.2f}  "
            f"switches {rec.policy_switches}  late {e.get('late_commands', 0)}  "
            f"fallback {e.get('fallback_decisions', 0)}  "
            f"({', '.join(f'{k} {n}' for k, n in sorted(rec.sources.items()))})")


def summarise(records: Sequence[EpisodeRecord], wall_s: float,
              exceptions: dict[str, int] | None = None) -> dict[str, Any]:
    """The run's summary; ``exceptions``: the nodes' unexpected callback exceptions
    (``StackMonitor.exception_counts``), reported as ``callback_exceptions``."""
    ended = [r for r in records if r.end is not None]
    outcomes = [str(r.end["outcome"]) for r in ended if r.end is not None]
    wins = [float(r.end["score"]) for r in ended if r.end is not None
            and r.end["outcome"] == "success"]
    decisions = sum(int(r.end["steps"]) for r in ended if r.end is not None)
    return {
        "episodes": len(ended),
        "success_rate": len(wins) / len(ended) if ended else None,
        "avg_score_successes": sum(wins) / len(wins) if wins else None,
        "collisions": outcomes.count("collision"), "timeouts": outcomes.count("timeout"),
        "policy_switches": sum(r.policy_switches for r in ended),
        "late_commands": sum(int((r.end or {}).get("late_commands", 0)) for r in ended),
        "fallback_decisions": sum(int((r.end or {}).get("fallback_decisions", 0))
                                  for r in ended),
        "decisions": decisions, "wall_s": round(wall_s, 3),
        "decisions_per_s": round(decisions / wall_s, 1) if wall_s > 0 else None,
        "callback_exceptions": dict(sorted((exceptions or {}).items())),
    }


def _print_summary(s: dict[str, Any]) -> None:
    def fmt(v: Any, spec: str) -> str:
        return "n/a" if v is None else format(v, spec)

    print(f"\n{s['episodes']} episodes: success rate {fmt(s['success_rate'], '.3f')}, "
          f"average score over successes {fmt(s['avg_score_successes'], '.3f')}, "
          f"collisions {s['collisions']}, timeouts {s['timeouts']}")
    print(f"policy switches {s['policy_switches']}, late commands {s['late_commands']}, "
          f"fallback decisions {s['fallback_decisions']}; {s['decisions']} decisions in "
          f"{s['wall_s']:.1f} s ({fmt(s['decisions_per_s'], '.1f')}/s)")
    failed = s.get("callback_exceptions") or {}
    print(f"unexpected exceptions in node callbacks: {sum(failed.values())}"
          + (f" ({', '.join(f'{k} {n}' for k, n in failed.items())})" if failed else ""))


class Stack:
    """The processes of one stack run and the monitor watching them."""

    def __init__(self, args: argparse.Namespace, config_path: Path) -> None:
        from ..ros import processes

        self.args = args
        self.config_path = config_path
        config = read_config(config_path)
        self.record = bool(args.bags) and args.record is not False
        if self.record and not recorder_available():
            if args.record:
                raise StackError("--record: no recorder_node is installed")
            print("contingency-stack: no recorder_node installed; not recording",
                  file=sys.stderr)
            self.record = False
        if args.view and not viewer_available():
            raise StackError("--view: the foxglove-sdk package is not installed; install it "
                             "with pip install 'contingency_ros[view]'")
        self.specs = stack_nodes(config, self.record, view=args.view)
        overrides = parse_set(args.set)
        check_policy_list([{**spec.params, **overrides.get(spec.name, {})} for spec in self.specs
                           if spec.executable == "policy_node"],
                          {**config.get("planner_node", {}), **overrides.get("planner_node", {})})
        # The launcher starts the episodes itself (/sim/start) once every policy it started is
        # usable; the sim's own rules say the same, should autostart be set back on, and with
        # a recorder the sim holds the start until the recorder subscribes to every topic.
        n_policies = sum(spec.executable == "policy_node" for spec in self.specs)
        sim_over: dict[str, Any] = {"seed": args.seed, "episodes": args.episodes,
                                    "autostart": False, "min_usable_policies": n_policies}
        self.managed = managed_nodes(self.specs)
        if self.record:
            sim_over["wait_for_recorder"] = "recorder_node"
        if args.mode:
            sim_over["mode"] = args.mode
        if args.world:
            sim_over["world"] = args.world
        self.policy_names: list[str] = []
        self.procs: list[NodeProcess] = []
        log_dir = Path(args.log_dir)
        for spec in self.specs:
            params: dict[str, Any] = dict(overrides.get(spec.name, {}))
            if spec.executable in MANAGED:
                # Brought up by ``start`` (or by hand, with --no-activate).
                params = {"activate_on_start": False, **params}
            if spec.executable == "sim_node":
                params = {**sim_over, **params}
            elif spec.executable == "planner_node":
                planner_seed = args.seed if args.planner_seed is None else args.planner_seed
                params = {"seed": planner_seed, **params}
            elif spec.executable == "policy_node":
                self.policy_names.append(str(params.get("policy_name",
                                                        spec.params["policy_name"])))
                if args.models is not None and "checkpoint" not in params:
                    params["checkpoint"] = str(Path(args.models) / Path(
                        str(spec.params["checkpoint"])).name)
            elif spec.executable == "recorder_node":
                params.setdefault("output_dir", str(Path(args.bags).resolve()))
            elif spec.executable == "viewer_node" and args.view_port is not None:
                params["port"] = args.view_port
            self.procs.append(processes.node_process(spec.executable, spec.name, log_dir,
                                                     [config_path], params))
        self.env = processes.node_environment(args.domain_id, log_dir)
        self.monitor: StackMonitor | None = None
        self.manager: LifecycleManager | None = None
        self.context: Any = None
        self.bring_up_s: float | None = None      # how long the transitions took

    # -------------------------------------------------------------------------- running
    def check_nodes(self) -> None:
        for p in self.procs:
            code = p.poll()
            if code is not None and not p.stopping:
                raise StackError(f"node {p.name} exited unexpectedly with code {code}; "
                                 f"last lines of {p.log_path}:\n{p.log_tail()}")

    def start_processes(self) -> None:
        """Start every node process (once)."""
        # This process's own participant (the monitor, the lifecycle manager) discovers and
        # is discovered like the nodes: the same ROS variables and Fast DDS profile.
        os.environ.update({k: v for k, v in self.env.items()
                           if k.startswith("ROS_") or k in ("AMENT_PREFIX_PATH",
                                                            *PROFILE_VARIABLES)})
        for p in self.procs:
            if p.popen is None:
                p.start(self.env)

    def start(self, trigger: bool = True) -> None:
        """Start the nodes, configure and activate the managed ones (unless --no-activate),
        wait until the graph is up, then (``trigger``) start the episodes."""
        import rclpy
        from rclpy.signals import SignalHandlerOptions

        from ..ros import topics
        from ..ros.lifecycle_manager import LifecycleError, LifecycleManager
        from ..ros.monitor import StackMonitor

        self.start_processes()
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.args.domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.monitor = m = StackMonitor(self.context)
        n_pol = len(self.policy_names)
        if self.args.activate:
            self.manager = LifecycleManager(self.context, "contingency_stack_lifecycle")
            try:
                self.bring_up_s = self.manager.bring_up(self.managed, self.args.startup_timeout,
                                                        self.check_nodes)
                print(f"contingency-stack: {len(self.managed)} managed nodes configured and "
                      f"activated in {self.bring_up_s:.2f} s", flush=True)
            except LifecycleError as exc:
                failed = [p for p in self.procs if f"/{p.name}:" in str(exc)]
                tail = "".join(f"; last lines of {p.log_path}:\n{p.log_tail()}" for p in failed)
                raise StackError(f"{exc}{tail or f'; logs in {self.args.log_dir}'}") from None
        else:
            print("contingency-stack: --no-activate: the managed nodes wait unconfigured; bring "
                  "them up with:\n  " + "\n  ".join(lifecycle_commands(self.managed)),
                  flush=True)

        def graph_up() -> bool:
            usable = set(m.usable_policies())
            return (set(self.policy_names) <= usable
                    and m.count_subscribers(topics.COMMAND) >= 1
                    and m.count_publishers(topics.COMMAND) >= 1
                    and m.count_subscribers(topics.SCENE) >= 1 + int(self.record)
                    and m.count_subscribers(topics.OBSERVATION) >= n_pol + 1
                    and m.start_client.service_is_ready())

        if not m.spin_until(graph_up, self.args.startup_timeout, self.check_nodes):
            raise StackError(
                f"the graph was not up within {self.args.startup_timeout:g} s: planner's usable "
                f"policies {m.usable_policies()} (expected {self.policy_names}), "
                f"/planner/command subscribers {m.count_subscribers(topics.COMMAND)}, "
                f"/sim/observation subscribers {m.count_subscribers(topics.OBSERVATION)}; logs "
                f"in {self.args.log_dir}")
        if trigger:
            self.trigger()

    def trigger(self) -> None:
        assert self.monitor is not None
        ok, text = self.monitor.call_start()
        if not ok:
            raise StackError(f"the sim did not start: {text}")

    def run(self) -> list[EpisodeRecord]:
        m = self.monitor
        assert m is not None
        n = self.args.episodes
        printed: set[int] = set()
        end_wall = time.monotonic() + self.args.timeout if self.args.timeout else math.inf

        def finished() -> bool:
            for rec in m.take_ready(printed, DECISION_GRACE_S):
                if not self.args.quiet:
                    print(_format_episode(rec), flush=True)
            return bool(n) and len(printed) >= n

        def check() -> None:
            self.check_nodes()
            if time.monotonic() > end_wall:
                raise StackError(f"--timeout {self.args.timeout:g} s passed with "
                                 f"{len(printed)} of {n} episodes done")

        while not m.spin_until(finished, 1.0, check):
            pass
        return [m.episodes[k] for k in sorted(printed)]

    def wait_for_recorder(self, episodes: int, timeout_s: float) -> bool:
        """Let the recorder close the file of every episode run before it is stopped (it closes
        a file a grace period after the episode's end and reports ``files_closed`` in its
        /diagnostics summary)."""
        m = self.monitor
        if not self.record or m is None or episodes == 0:
            return True

        def closed() -> int:
            for _, status in reversed(m.diagnostics):
                if status.name == "recorder_node: status":
                    values = {kv.key: kv.value for kv in status.values}
                    return int(values.get("files_closed", 0) or 0)
            return 0

        ok = m.spin_until(lambda: closed() >= episodes, timeout_s, self.check_nodes)
        if not ok:
            print(f"contingency-stack: the recorder closed {closed()} of {episodes} episode "
                  f"files within {timeout_s:g} s", file=sys.stderr)
        return ok

    def stop(self) -> dict[str, int]:
        import rclpy

        from ..ros.processes import stop_processes

        codes = stop_processes(self.procs, self.args.stop_timeout)
        if self.manager is not None:
            self.manager.close()
        if self.monitor is not None:
            self.monitor.close()
        if self.context is not None:
            rclpy.try_shutdown(context=self.context)
        return codes


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="contingency-stack", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=DEFAULT_CONFIG,
                    help=f"ROS params file of every node (default {DEFAULT_CONFIG}, looked up "
                         "in the working directory, the source tree, then share/contingency_ros)")
    ap.add_argument("--episodes", type=int, default=10,
                    help="episodes to run (default 10; 0 = until Ctrl-C)")
    ap.add_argument("--seed", type=int, default=0, help="run seed S (default 0)")
    ap.add_argument("--planner-seed", type=int, default=None,
                    help="seed of the planner's own sampling stream (default: --seed, which "
                         "reproduces offline H-control; the planner never sees the sim's seed)")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default=None,
                    help="sim mode (default: the parameter file's, lockstep)")
    ap.add_argument("--world", choices=WORLDS, default=None,
                    help="the world sim_node drives in (default: the parameter file's, "
                         "packaged); sumo: Eclipse SUMO's drivers (pip install "
                         "'contingency_ros[sumo]')")
    ap.add_argument("--models", default=None,
                    help="directory holding the policies' checkpoints (overrides the directory "
                         "of each policy's checkpoint parameter)")
    ap.add_argument("--bags", default=None, help="record every episode under this directory")
    ap.add_argument("--record", action=argparse.BooleanOptionalAction, default=None,
                    help="with --bags: require (--record) or skip (--no-record) the recorder "
                         "(default: record if recorder_node is installed)")
    ap.add_argument("--view", action="store_true",
                    help="also start viewer_node: the stack live in Foxglove on "
                         "ws://localhost:8765 (docs/view.md; needs foxglove-sdk)")
    ap.add_argument("--view-port", type=int, default=None,
                    help="with --view: the viewer's port (default: viewer_node's port "
                         "parameter, 8765)")
    ap.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", 0)),
                    help="ROS_DOMAIN_ID of the stack (default: $ROS_DOMAIN_ID or 0)")
    ap.add_argument("--log-dir", default=None,
                    help="node output and ROS logs (default: a new temporary directory)")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                    help="override one node parameter, e.g. sim_node.realtime_rate_hz=10")
    ap.add_argument("--json", default=None, help="write per-episode results and the summary here")
    ap.add_argument("--startup-timeout", type=float, default=120.0,
                    help="seconds for the graph to come up (default 120)")
    ap.add_argument("--activate", action=argparse.BooleanOptionalAction, default=True,
                    help="configure and activate the managed nodes (default); --no-activate: "
                         "leave them unconfigured, for ros2 lifecycle set (the episodes start "
                         "once they are active, within --startup-timeout)")
    ap.add_argument("--timeout", type=float, default=0.0,
                    help="give up after this many seconds of episodes (default: never)")
    ap.add_argument("--stop-timeout", type=float, default=10.0,
                    help="seconds between SIGINT and SIGKILL when stopping (default 10)")
    ap.add_argument("--quiet", action="store_true", help="no per-episode lines")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.episodes < 0:
        ap.error(f"--episodes must be >= 0, got {args.episodes}")
    if args.view_port is not None and not (args.view and 0 <= args.view_port <= 65535):
        ap.error(f"--view-port needs --view and a port in 0..65535, got {args.view_port}")
    if not 0 <= args.domain_id <= 232:
        ap.error(f"--domain-id must be in 0..232, got {args.domain_id}")
    from ..ros import paths

    config_path = paths.resolve(args.config)
    if config_path is None:
        print(f"contingency-stack: parameter file {args.config!r} not found", file=sys.stderr)
        return 2
    if args.log_dir is None:
        args.log_dir = tempfile.mkdtemp(prefix="contingency-stack-")
    try:
        stack = Stack(args, config_path)
    except StackError as exc:
        print(f"contingency-stack: {exc}", file=sys.stderr)
        return 2
    # Ctrl-C and SIGTERM both stop the stack cleanly, even when started from a script that
    # runs it in the background (where SIGINT arrives ignored).
    previous = {sig: signal.signal(sig, _raise_interrupt) for sig in (signal.SIGTERM,
                                                                      signal.SIGINT)}
    t0 = time.monotonic()
    records: list[EpisodeRecord] = []
    code = 0
    try:
        stack.start_processes()
        print(f"contingency-stack: {len(stack.procs)} nodes "
              f"({', '.join(f'{p.name} pid {p.pid}' for p in stack.procs)}), "
              f"domain {args.domain_id}, logs in {args.log_dir}", flush=True)
        stack.start()
        t0 = time.monotonic()
        print(f"graph up; policies {', '.join(stack.policy_names)}; running "
              f"{args.episodes or 'unlimited'} episodes, seed {args.seed}", flush=True)
        records = stack.run()
    except StackError as exc:
        print(f"contingency-stack: {exc}", file=sys.stderr)
        code = 1
    except KeyboardInterrupt:
        print("\ncontingency-stack: interrupted; stopping the nodes", file=sys.stderr)
        code = 130
    finally:
        wall = time.monotonic() - t0
        if stack.monitor is not None and not records:
            records = [r for r in stack.monitor.episodes.values() if r.end is not None]
        if code == 0:
            try:
                stack.wait_for_recorder(len(records), args.stop_timeout)
            except (StackError, KeyboardInterrupt) as exc:
                print(f"contingency-stack: {exc or 'interrupted'}", file=sys.stderr)
                code = 1 if isinstance(exc, StackError) else 130
        codes = stack.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    killed = [name for name, c in codes.items() if c not in (0, -signal.SIGINT)]
    if killed:
        print(f"contingency-stack: nodes that did not stop cleanly: "
              f"{', '.join(f'{n} ({codes[n]})' for n in killed)}", file=sys.stderr)
    summary = summarise(records, wall, stack.monitor.exception_counts()
                        if stack.monitor is not None else None)
    _print_summary(summary)
    if summary["callback_exceptions"] and code == 0:
        # A bug in a node is a failed run, even if every episode ended (no silent failures).
        print(f"contingency-stack: unexpected exceptions in node callbacks (see the node logs "
              f"in {args.log_dir}):\n{stack.monitor.exception_report() if stack.monitor else ''}",
              file=sys.stderr)
        code = 1
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({
            "summary": summary, "episodes": [r.as_dict() for r in records],
            "exit_codes": codes, "args": {k: v for k, v in vars(args).items()}}, indent=2)
            + "\n")
    return code


if __name__ == "__main__":
    sys.exit(main())
