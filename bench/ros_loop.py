"""The ROS 2 stack's loop through real DDS: lockstep throughput, observation->command latency,
realtime jitter and the idle stack's CPU.

Three stacks of real processes (sim_node, two policy_nodes, planner_node with M = 200, as
``contingency-stack`` starts them), each in its own ROS domain:

* lockstep: decisions per second over a window while episodes run back to back, with only the
  stack's own monitor listening; then, over a second window, a probe in this process records the
  wall time each /sim/observation and its /planner/command arrive (latency p50/p99; the probe's
  two extra subscriptions cost CPU, so throughput is measured before it subscribes);
* idle: the realtime stack after the graph is up and before its episodes start: CPU share of each
  node process over a window (from /proc);
* realtime at 10 Hz (``sim_node.realtime_rate_hz=10.0``; the scenario's own rate is 2 Hz):
  jitter = how late each step runs after its scheduled instant, measured by the sim on its
  monotonic clock and reported (every sample) in its /diagnostics summaries; p50/p99 over the
  window. Also shown: |inter-arrival time of /sim/scene at the probe - 100 ms|, which adds the
  delivery and the probe's own scheduling.

Checkpoints: --models DIR (default models/ if its pi_star and pi1_rbinit fit the scenario, else
random-weight policies written to a temporary directory; the weights change the episodes, hence
how often the belief's support is enumerated, not the machinery's cost per message).

Prints a table, then one JSON line with lockstep_decisions_per_s, obs_to_cmd_p99_ms,
realtime_jitter_p99_ms (and more).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from contingency_ros.cli.stack import Stack, build_parser
from contingency_ros.ros.paths import SOURCE_ROOT

TARGETS = {"lockstep_decisions_per_s": ">= 150", "realtime_jitter_p99_ms": "<= 5"}


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_shares(stack: Stack, window_s: float) -> dict[str, float]:
    """Percent of one core used by each node process over ``window_s`` (spinning the monitor)."""
    before = {p.name: cpu_seconds(p.pid) for p in stack.procs}
    t0 = time.monotonic()
    assert stack.monitor is not None
    stack.monitor.spin_for(window_s)
    dt = time.monotonic() - t0
    return {p.name: 100.0 * (cpu_seconds(p.pid) - before[p.name]) / dt for p in stack.procs}


def make_models(directory: Path) -> Path:
    from contingency_ros.ros.testing import write_checkpoints

    return write_checkpoints(directory, [("pi_star", "optimal", 0),
                                         ("pi1_rbinit", "contingency", 1)])


def shipped_models() -> Path | None:
    """models/ if both of the stack's checkpoints there fit the scenario in use."""
    from contingency_ros.checkpoint import CheckpointError, load_checkpoint
    from contingency_ros.scenario import load_scenario

    shipped = SOURCE_ROOT / "models"
    try:
        for name in ("pi_star", "pi1_rbinit"):
            load_checkpoint(shipped / f"{name}.safetensors", load_scenario())
    except CheckpointError as exc:
        print(f"not using {shipped}: {exc}", file=sys.stderr)
        return None
    return shipped


class Probe:
    """Receive times (wall, this process) of observations, commands and scenes by label."""

    def __init__(self, stack: Stack) -> None:
        from geometry_msgs.msg import AccelStamped
        from rclpy.node import Node
        from std_msgs.msg import Float32MultiArray

        from contingency_msgs.msg import PerceivedScene
        from contingency_ros.ros import qos, topics

        assert stack.monitor is not None
        self.node = Node("bench_probe", context=stack.context)
        self.obs: dict[str, float] = {}
        self.cmd: dict[str, float] = {}
        self.scene_times: list[float] = []
        def on_obs(m: Float32MultiArray) -> None:
            self.obs.setdefault(m.layout.dim[0].label, time.monotonic())

        def on_cmd(m: AccelStamped) -> None:
            self.cmd.setdefault(m.header.frame_id, time.monotonic())

        def on_scene(m: PerceivedScene) -> None:
            self.scene_times.append(time.monotonic())

        self.node.create_subscription(Float32MultiArray, topics.OBSERVATION, on_obs, qos.STATE)
        self.node.create_subscription(AccelStamped, topics.COMMAND, on_cmd, qos.STATE)
        self.node.create_subscription(PerceivedScene, topics.SCENE, on_scene, qos.STATE)
        stack.monitor.executor_.add_node(self.node)

    def latencies_ms(self) -> np.ndarray:
        return np.array([(self.cmd[k] - t) * 1e3 for k, t in self.obs.items() if k in self.cmd])


def run_stack(args: argparse.Namespace, extra: list[str], domain: int) -> Stack:
    ns = build_parser().parse_args(["--models", str(args.models), "--episodes", "0",
                                    "--domain-id", str(domain), "--log-dir",
                                    str(Path(args.log_dir) / f"domain{domain}"), *extra])
    from contingency_ros.ros import paths

    config = paths.resolve(ns.config)
    assert config is not None
    return Stack(ns, config)


def lockstep(args: argparse.Namespace) -> dict[str, Any]:
    stack = run_stack(args, ["--mode", "lockstep"], args.domain)
    try:
        stack.start()
        m = stack.monitor
        assert m is not None
        m.spin_for(args.warmup_s)
        n0, t0 = m.decision_count, time.monotonic()
        cpu = cpu_shares(stack, args.window_s)
        rate = (m.decision_count - n0) / (time.monotonic() - t0)
        probe = Probe(stack)
        m.spin_for(1.0)
        probe.obs.clear()
        probe.cmd.clear()
        m.spin_for(args.window_s)
        lat = probe.latencies_ms()
        ends = [r.end for r in m.episodes.values() if r.end is not None]
        fallbacks = sum(int(e["fallback_decisions"]) for e in ends)
    finally:
        stack.stop()
    return {"decisions_per_s": rate, "latency_ms": lat, "cpu": cpu, "episodes": len(ends),
            "fallback_decisions": fallbacks}


def realtime(args: argparse.Namespace) -> dict[str, Any]:
    stack = run_stack(args, ["--mode", "realtime", "--set", "sim_node.realtime_rate_hz=10.0"],
                      args.domain + 1)
    try:
        stack.start(trigger=False)
        assert stack.monitor is not None
        m = stack.monitor
        m.spin_for(2.0)
        idle = cpu_shares(stack, args.window_s)
        probe = Probe(stack)
        m.spin_for(1.0)
        stack.trigger()
        m.spin_for(1.0)
        probe.scene_times.clear()
        since = time.monotonic()
        m.spin_for(args.realtime_s)
        times = np.array(probe.scene_times)
        jitter = np.abs(np.diff(times) * 1e3 - 100.0)
        lateness = np.array([float(x) for t, s in m.diagnostics if t >= since
                             and s.name == "sim_node: status" for v in s.values
                             if v.key == "tick_lateness_ms" and v.value
                             for x in v.value.split(",")])
        late = sum(int(r.end["late_commands"]) for r in m.episodes.values() if r.end)
        skipped = [int(v.value) for t, s in m.diagnostics if s.name == "sim_node: status"
                   for v in s.values if v.key == "skipped_ticks"]
    finally:
        stack.stop()
    return {"jitter_ms": jitter, "lateness_ms": lateness,
            "idle_cpu": idle, "late_commands": late,
            "skipped_ticks": skipped[-1] if skipped else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", type=Path, default=None)
    ap.add_argument("--window-s", type=float, default=8.0, help="measurement windows (s)")
    ap.add_argument("--warmup-s", type=float, default=3.0)
    ap.add_argument("--realtime-s", type=float, default=20.0)
    ap.add_argument("--domain", type=int, default=150, help="first of two ROS domain ids")
    ap.add_argument("--log-dir", default=None)
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory(prefix="ros-loop-")
    if args.models is None:
        args.models = shipped_models() or make_models(Path(tmp.name))
    args.log_dir = args.log_dir or tmp.name
    ls = lockstep(args)
    rt = realtime(args)
    lat, late, arr = ls["latency_ms"], rt["lateness_ms"], rt["jitter_ms"]

    def pct(a: np.ndarray, q: float) -> float:
        return float(np.percentile(a, q)) if a.size else float("nan")

    rows = [
        ("lockstep decisions/s (M = 200)", f"{ls['decisions_per_s']:.1f}",
         TARGETS["lockstep_decisions_per_s"]),
        ("obs -> command latency p50 (ms)", f"{pct(lat, 50):.2f}", ""),
        ("obs -> command latency p99 (ms)", f"{pct(lat, 99):.2f}", ""),
        (f"realtime 10 Hz tick jitter p99 (ms, {late.size} ticks)", f"{pct(late, 99):.2f}",
         TARGETS["realtime_jitter_p99_ms"]),
        ("realtime 10 Hz tick jitter p50 (ms)", f"{pct(late, 50):.2f}", ""),
        ("  /sim/scene inter-arrival jitter p99 at a subscriber (ms)", f"{pct(arr, 99):.2f}", ""),
        ("realtime late commands / skipped ticks",
         f"{rt['late_commands']} / {rt['skipped_ticks']}", ""),
        ("idle stack CPU, all nodes (% of a core)", f"{sum(rt['idle_cpu'].values()):.1f}", ""),
        *[(f"  idle {k}", f"{v:.1f}", "") for k, v in rt["idle_cpu"].items()],
        ("lockstep CPU, all nodes (% of a core)", f"{sum(ls['cpu'].values()):.1f}", ""),
        *[(f"  lockstep {k}", f"{v:.1f}", "") for k, v in ls["cpu"].items()],
    ]
    load = os.getloadavg()[0]
    print(f"ROS 2 loop, {os.cpu_count()} cores (load average {load:.2f} before the run), "
          f"models {args.models}")
    width = max(len(r[0]) for r in rows)
    print(f"| {'measure':{width}s} | value | target |")
    print(f"|{'-' * (width + 2)}|------:|--------|")
    for name, value, target in rows:
        print(f"| {name:{width}s} | {value} | {target} |")
    print(json.dumps({
        "lockstep_decisions_per_s": round(ls["decisions_per_s"], 1),
        "obs_to_cmd_p50_ms": round(pct(lat, 50), 3), "obs_to_cmd_p99_ms": round(pct(lat, 99), 3),
        "realtime_jitter_p99_ms": round(pct(late, 99), 3),
        "realtime_jitter_p50_ms": round(pct(late, 50), 3),
        "scene_interarrival_jitter_p99_ms": round(pct(arr, 99), 3),
        "idle_cpu_percent": round(sum(rt["idle_cpu"].values()), 2),
        "lockstep_fallback_decisions": ls["fallback_decisions"],
        "realtime_late_commands": rt["late_commands"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
