"""The ROS 2 stack's loop through real DDS: lockstep throughput, observation->command latency,
realtime jitter and the idle stack's CPU.

Three stacks of real processes (sim_node, one policy_node per policy section of the params
file, planner_node with M = 200, as ``contingency-stack`` starts them), each in its own ROS domain:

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
  delivery and the probe's own scheduling;
* start-up: wall time from starting the stack (the command's process) to the first
  /planner/command at a probe in this process (subscribed before the start), for
  `contingency-stack --episodes 0` and for `ros2 launch contingency_ros contingency.launch.py`
  (median and worst of --startup-runs each; episodes run until the Ctrl-C, so that a probe
  whose discovery of the planner is late still sees a command: it then counts late). The
  launch needs the real ros2 tools and a non-editable install of the package: the test venv
  that test/test_ros2_cli.py builds (.venv/ros2cli-test-venv, from the ros2 tools kit and
  scripts/install.sh) or --launch-venv; without one the launch row is skipped with the reason.
  Every run is stopped with SIGINT to its process group (Ctrl-C) once the first command
  arrived, and must leave no process behind.

The stacks run --params-file (default config/stack.yaml: pi*, pi1 + init. and pi2 + init.;
config/paper_pair.yaml is the paper's pair). Checkpoints: --models DIR (default models/ if every
checkpoint the params file names fits the scenario, else random-weight policies written to a
temporary directory; the weights change the episodes, hence how often the belief's support is
enumerated, not the machinery's cost per message).

Prints a table, then one JSON line with lockstep_decisions_per_s, obs_to_cmd_p99_ms,
realtime_jitter_p99_ms, stack_episode0_s and launch_episode0_s (start to episode 0 driven by
the planner's commands, from the run's own output), stack_first_command_s and
launch_first_command_s (start to the first command at an outside probe; and more).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from contingency_ros.cli.stack import DEFAULT_CONFIG, Stack, build_parser
from contingency_ros.ros.paths import SOURCE_ROOT

TARGETS = {"lockstep_decisions_per_s": ">= 300", "obs_to_cmd_p99_ms": "<= 5",
           "realtime_jitter_p99_ms": "<= 5", "first_command_s": "<= 3"}
DEFAULT_LAUNCH_VENV = SOURCE_ROOT / ".venv" / "ros2cli-test-venv"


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


def make_models(directory: Path, params_file: Path) -> Path:
    from contingency_testing.stack import stack_checkpoints, write_checkpoints

    return write_checkpoints(directory, stack_checkpoints(params_file))


def shipped_models(params_file: Path) -> Path | None:
    """models/ if every checkpoint the params file names is there and fits the scenario."""
    from contingency_ros.checkpoint import CheckpointError, load_checkpoint
    from contingency_ros.scenario import load_scenario
    from contingency_testing.stack import stack_checkpoints

    shipped = SOURCE_ROOT / "models"
    try:
        for name, _, _ in stack_checkpoints(params_file):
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
    ns = build_parser().parse_args(["--config", str(args.params_file),
                                    "--models", str(args.models), "--episodes", "0",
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


# ------------------------------------------------------------------------------ start-up
class CommandProbe:
    """A subscription to /planner/command in this process, on ``domain``: the first arrival's
    monotonic time."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from geometry_msgs.msg import AccelStamped
        from rclpy.experimental import EventsExecutor
        from rclpy.signals import SignalHandlerOptions

        from contingency_ros.ros import qos, topics

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("bench_first_command", context=self.context)
        self.first: float | None = None
        self.node.create_subscription(AccelStamped, topics.COMMAND, self._on_command, qos.STATE)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_command(self, msg: Any) -> None:
        if self.first is None:
            self.first = time.monotonic()

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _reset_sigint() -> None:
    # Started from a non-interactive shell with `&`, SIGINT may be ignored here and in every
    # child: `ros2 launch` would never see the Ctrl-C.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _session_alive(sid: int) -> list[str]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, IndexError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if fields[0] != "Z" and int(fields[3]) == sid:
                out.append(stat.parent.name)
    return out


EPISODE0 = re.compile(rb"^episode +0 .* fallback 0 ", re.M)


def time_to_first_command(argv: list[str], env: dict[str, str], domain: int, cwd: Path,
                          log: Path, timeout_s: float) -> tuple[float | None, float | None]:
    """Seconds from starting ``argv`` (in its own session) to (a) the first /planner/command at
    a probe that was up before it, and (b) the run's own line for episode 0 driven without a
    fallback decision (every command of it reached the sim: an upper bound of the sim's first
    command that no outside participant's discovery delays); None if it did not come within
    ``timeout_s``. The run is then stopped with SIGINT to its group (SIGKILL after 20 s) and
    checked to leave nothing."""
    probe = CommandProbe(domain)
    try:
        probe.spin(0.3)             # the probe's own participant is not the stack's start-up
        with open(log, "wb") as out:
            t0 = time.monotonic()
            proc = subprocess.Popen(argv, env=env, cwd=cwd, stdin=subprocess.DEVNULL,
                                    stdout=out, stderr=subprocess.STDOUT,
                                    start_new_session=True, preexec_fn=_reset_sigint)
        try:
            episode0: float | None = None
            while ((probe.first is None or episode0 is None) and proc.poll() is None
                   and time.monotonic() - t0 < timeout_s):
                probe.executor.spin_once(timeout_sec=0.01)
                if episode0 is None and EPISODE0.search(log.read_bytes()):
                    episode0 = time.monotonic()
            first = probe.first
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=20.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                print(f"{argv[0]}: still running 20 s after SIGINT (killed); log {log}",
                      file=sys.stderr)
            end = time.monotonic() + 10.0
            while (left := _session_alive(proc.pid)) and time.monotonic() < end:
                time.sleep(0.05)
            if left:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                print(f"{argv[0]}: processes {left} left after the run (killed)", file=sys.stderr)
    finally:
        probe.close()
    if first is None:
        print(f"no /planner/command within {timeout_s:g} s of starting {' '.join(argv[:3])}; "
              f"last lines of {log}:\n{log.read_text(errors='replace')[-2000:]}",
              file=sys.stderr)
        return None, None if episode0 is None else episode0 - t0
    return first - t0, None if episode0 is None else episode0 - t0


def launch_venv(path: Path) -> tuple[Path | None, str]:
    """The venv to run `ros2 launch` from, and a note (why there is none, or how fresh its
    install of the package is)."""
    ros2 = path / "bin" / "ros2"
    if not ros2.exists():
        return None, (f"no {ros2}: run test/test_ros2_cli.py once (it builds that venv from "
                      "the ros2 tools kit with a non-editable install), or pass --launch-venv")
    if not (path / "share" / "contingency_ros" / "launch" / "contingency.launch.py").exists():
        return None, f"{path} has no non-editable install of contingency_ros (scripts/install.sh)"
    installed = path / "share" / "contingency_ros" / "package.xml"
    when = time.strftime("%Y-%m-%d %H:%M", time.localtime(installed.stat().st_mtime))
    return path, (f"installed {when}; test/test_ros2_cli.py reinstalls it when the checkout "
                  "changes")


def launch_env(venv: Path, domain: int, log_dir: Path) -> dict[str, str]:
    """A user's shell after a colcon-style install: AMENT_PREFIX_PATH, the ROS_ variables, no
    activated venv (no venv's bin on PATH, none of this venv's bootstrap variables)."""
    def is_venv_bin(d: str) -> bool:
        return bool(d) and (Path(d).parent / "pyvenv.cfg").exists()

    env = {k: os.environ[k] for k in ("HOME", "LANG", "LC_ALL", "TMPDIR", "USER")
           if k in os.environ}
    env.update(PATH=os.pathsep.join(d for d in os.environ.get("PATH", "").split(os.pathsep)
                                    if d and not is_venv_bin(d)),
               AMENT_PREFIX_PATH=str(venv), ROS_DOMAIN_ID=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_LOG_DIR=str(log_dir),
               PYTHONUNBUFFERED="1")
    return env


def startup(args: argparse.Namespace) -> dict[str, Any]:
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    root = Path(args.log_dir) / "startup"
    out: dict[str, Any] = {"stack": [], "launch": [], "stack_episode0": [],
                           "launch_episode0": [], "launch_note": ""}
    stack_bin = Path(sys.executable).parent / "contingency-stack"
    domain = args.domain + 2
    for i in range(args.startup_runs):
        d = root / f"stack{i}"
        d.mkdir(parents=True, exist_ok=True)
        env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
        env.update(ROS_LOG_DIR=str(d / "ros"), PYTHONUNBUFFERED="1")
        argv = [str(stack_bin), "--config", str(args.params_file), "--episodes", "0",
                "--domain-id", str(domain + i),
                "--log-dir", str(d / "nodes")]
        if args.models is not None:
            argv += ["--models", str(args.models)]
        probe_s, episode0_s = time_to_first_command(argv, env, domain + i, d, d / "out.log",
                                                    args.startup_timeout)
        out["stack"].append(probe_s)
        out["stack_episode0"].append(episode0_s)
    venv, note = launch_venv(args.launch_venv)
    out["launch_note"] = note
    if venv is None:
        print(f"launch row skipped: {note}", file=sys.stderr)
        return out
    domain += args.startup_runs
    for i in range(args.startup_runs):
        d = root / f"launch{i}"
        d.mkdir(parents=True, exist_ok=True)
        argv = [str(venv / "bin" / "ros2"), "launch", "contingency_ros", "contingency.launch.py",
                f"params_file:={args.params_file.resolve()}"]
        probe_s, episode0_s = time_to_first_command(
            argv, launch_env(venv, domain + i, d / "ros"), domain + i, d, d / "out.log",
            args.startup_timeout)
        out["launch"].append(probe_s)
        out["launch_episode0"].append(episode0_s)
    return out


def print_table(rows: Sequence[tuple[str, str, str]]) -> None:
    """The benchmarks' Markdown table: measure, value, target."""
    width = max(len(r[0]) for r in rows)
    print(f"| {'measure':{width}s} | value | target |")
    print(f"|{'-' * (width + 2)}|------:|--------|")
    for name, value, target in rows:
        print(f"| {name:{width}s} | {value} | {target} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params-file", type=Path, default=SOURCE_ROOT / DEFAULT_CONFIG,
                    help="the stack's ROS params file, for every stack measured (default "
                         f"{DEFAULT_CONFIG}: the default stack; config/paper_pair.yaml runs "
                         "the paper's pair)")
    ap.add_argument("--models", type=Path, default=None,
                    help="checkpoint folder (default models/ when every checkpoint the params "
                         "file names fits the scenario, else random-weight policies)")
    ap.add_argument("--window-s", type=float, default=8.0, help="measurement windows (s)")
    ap.add_argument("--warmup-s", type=float, default=3.0)
    ap.add_argument("--realtime-s", type=float, default=20.0)
    ap.add_argument("--domain", type=int, default=150,
                    help="first of the ROS domain ids (2 + 2 x --startup-runs)")
    ap.add_argument("--log-dir", default=None)
    ap.add_argument("--startup-runs", type=int, default=3,
                    help="start-ups measured per command (0: skip the start-up rows)")
    ap.add_argument("--startup-timeout", type=float, default=60.0,
                    help="seconds to wait for a run's first command")
    ap.add_argument("--launch-venv", type=Path, default=DEFAULT_LAUNCH_VENV,
                    help="venv with the ros2 tools and a non-editable install of the package "
                         f"(default {DEFAULT_LAUNCH_VENV})")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory(prefix="ros-loop-")
    if args.models is None:
        args.models = (shipped_models(args.params_file)
                       or make_models(Path(tmp.name), args.params_file))
    args.log_dir = args.log_dir or tmp.name
    ls = lockstep(args)
    rt = realtime(args)
    su: dict[str, Any] = (startup(args) if args.startup_runs > 0 else
                          {"stack": [], "launch": [], "stack_episode0": [],
                           "launch_episode0": [], "launch_note": "not measured"})
    lat, late, arr = ls["latency_ms"], rt["lateness_ms"], rt["jitter_ms"]

    def pct(a: np.ndarray, q: float) -> float:
        return float(np.percentile(a, q)) if a.size else float("nan")

    def startup_cell(runs: list[float | None]) -> str:
        if not runs:
            return "skipped"
        ok = [r for r in runs if r is not None]
        missed = len(runs) - len(ok)
        if not ok:
            return f"no command in {len(runs)} run(s)"
        return (f"{float(np.median(ok)):.2f} (worst {max(ok):.2f}, {len(runs)} runs"
                + (f", {missed} without a command" if missed else "") + ")")

    def median(runs: list[float | None]) -> float | None:
        ok = [r for r in runs if r is not None]
        return round(float(np.median(ok)), 3) if ok and len(ok) == len(runs) else None

    rows = [
        ("lockstep decisions/s (M = 200)", f"{ls['decisions_per_s']:.1f}",
         TARGETS["lockstep_decisions_per_s"]),
        ("obs -> command latency p50 (ms)", f"{pct(lat, 50):.2f}", ""),
        ("obs -> command latency p99 (ms)", f"{pct(lat, 99):.2f}", TARGETS["obs_to_cmd_p99_ms"]),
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
        ("start -> episode 0 driven by commands, contingency-stack (s)",
         startup_cell(su["stack_episode0"]), TARGETS["first_command_s"]),
        ("start -> episode 0 driven by commands, ros2 launch (s)",
         startup_cell(su["launch_episode0"]), TARGETS["first_command_s"]),
        ("  start -> first command at an outside probe, contingency-stack (s)",
         startup_cell(su["stack"]), ""),
        ("  start -> first command at an outside probe, ros2 launch (s)",
         startup_cell(su["launch"]), ""),
    ]
    load = os.getloadavg()[0]
    print(f"ROS 2 loop, {os.cpu_count()} cores (load average {load:.2f} before the run), "
          f"models {args.models}")
    print_table(rows)
    if su["launch_note"]:
        print(f"ros2 launch from {args.launch_venv}: {su['launch_note']}")
    print(json.dumps({
        "lockstep_decisions_per_s": round(ls["decisions_per_s"], 1),
        "obs_to_cmd_p50_ms": round(pct(lat, 50), 3), "obs_to_cmd_p99_ms": round(pct(lat, 99), 3),
        "realtime_jitter_p99_ms": round(pct(late, 99), 3),
        "realtime_jitter_p50_ms": round(pct(late, 50), 3),
        "scene_interarrival_jitter_p99_ms": round(pct(arr, 99), 3),
        "idle_cpu_percent": round(sum(rt["idle_cpu"].values()), 2),
        "lockstep_fallback_decisions": ls["fallback_decisions"],
        "realtime_late_commands": rt["late_commands"],
        "stack_episode0_s": median(su["stack_episode0"]),
        "launch_episode0_s": median(su["launch_episode0"]),
        "stack_first_command_s": median(su["stack"]),
        "launch_first_command_s": median(su["launch"]),
        "stack_first_command_runs_s": [None if r is None else round(r, 3) for r in su["stack"]],
        "launch_first_command_runs_s": [None if r is None else round(r, 3)
                                        for r in su["launch"]]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
