"""viewer_node's CPU while it serves the stack to Foxglove.

The realtime stack at 10 Hz (``contingency-stack --mode realtime --view``,
``sim_node.realtime_rate_hz=10.0``; markers every ``marker_period_s`` = 0.2 s), episodes
running: the viewer process's CPU (utime + stime from /proc/<pid>/stat, every thread of it,
the foxglove-sdk server's included) over a window with no client connected, then over a window
with one client (``contingency_testing.ws_client``, written to the published protocol)
subscribed to every channel and reading every frame, as the Foxglove app would (it does not
decode them: that is the app's work, not the viewer's).

Target: <= 10 % of one core with one client. Prints a table, then one JSON line with
``viewer_cpu_pct_one_client``, ``viewer_cpu_pct_no_client``, ``client_messages_per_s``,
``decisions_per_s`` and ``within_target``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from contingency_ros.cli.stack import Stack, build_parser
from contingency_ros.ros import paths

TARGET_PCT = 10.0


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_models(directory: Path) -> Path:
    from contingency_testing.stack import stack_checkpoints, write_checkpoints

    return write_checkpoints(directory, stack_checkpoints())      # config/stack.yaml's


class Reader:
    """One protocol client subscribed to every advertised channel, reading in a thread."""

    def __init__(self, port: int) -> None:
        from contingency_testing.ws_client import FoxgloveClient

        self.client = FoxgloveClient(f"ws://127.0.0.1:{port}")
        channels = self.client.wait_for_topics({"/sim/markers", "/view/belief"}, 20.0)
        self.client.subscribe(list(channels.values()))
        self.counts: dict[str, int] = {}
        self.bytes = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            m = self.client.receive(0.2)
            if m is not None:
                self.counts[m.channel.topic] = self.counts.get(m.channel.topic, 0) + 1
                self.bytes += len(m.payload)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.client.close()


def window(stack: Stack, pid: int, seconds: float) -> tuple[float, int]:
    """(CPU % of one core of ``pid``, decisions seen by the stack's monitor) over ``seconds``."""
    assert stack.monitor is not None
    decisions0 = stack.monitor.decision_count
    cpu0, t0 = cpu_seconds(pid), time.monotonic()
    stack.monitor.spin_for(seconds)
    dt = time.monotonic() - t0
    return 100.0 * (cpu_seconds(pid) - cpu0) / dt, stack.monitor.decision_count - decisions0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--window", type=float, default=20.0, help="seconds per window (20)")
    ap.add_argument("--warmup", type=float, default=5.0, help="seconds before each window (5)")
    ap.add_argument("--rate-hz", type=float, default=10.0, help="sim realtime rate (10)")
    ap.add_argument("--domain", type=int, default=171)
    ap.add_argument("--models", type=Path, default=None,
                    help="checkpoints (default: random-weight ones in a temporary directory)")
    ap.add_argument("--log-dir", default=None)
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory(prefix="bench-viewer-")
    models = args.models or make_models(Path(tmp.name) / "models")
    port = free_port()
    ns = build_parser().parse_args([
        "--models", str(models), "--episodes", "0", "--mode", "realtime", "--view",
        "--view-port", str(port), "--domain-id", str(args.domain),
        "--log-dir", args.log_dir or str(Path(tmp.name) / "logs"),
        "--set", f"sim_node.realtime_rate_hz={args.rate_hz}"])
    config = paths.resolve(ns.config)
    assert config is not None
    stack = Stack(ns, config)
    reader: Reader | None = None
    rows: list[tuple[str, float, float, float]] = []
    result: dict[str, Any] = {}
    try:
        stack.start()
        viewer = next(p for p in stack.procs if p.name == "viewer_node")
        assert stack.monitor is not None
        stack.monitor.spin_for(args.warmup)
        pct_none, n_none = window(stack, viewer.pid, args.window)
        rows.append(("no client", pct_none, n_none / args.window, 0.0))
        reader = Reader(port)
        stack.monitor.spin_for(args.warmup)
        before = sum(reader.counts.values())
        pct_one, n_one = window(stack, viewer.pid, args.window)
        msgs = (sum(reader.counts.values()) - before) / args.window
        rows.append(("one client, every channel", pct_one, n_one / args.window, msgs))
        stack.check_nodes()
        result = {
            "viewer_cpu_pct_one_client": round(pct_one, 2),
            "viewer_cpu_pct_no_client": round(pct_none, 2),
            "client_messages_per_s": round(msgs, 1),
            "client_messages_by_topic": dict(sorted(reader.counts.items())),
            "decisions_per_s": round(n_one / args.window, 2),
            "rate_hz": args.rate_hz, "window_s": args.window, "target_pct": TARGET_PCT,
            "within_target": pct_one <= TARGET_PCT, "cores": os.cpu_count(),
        }
    finally:
        if reader is not None:
            reader.close()
        codes = stack.stop()
        tmp.cleanup()
    unclean = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT)}
    print(f"viewer_node CPU, realtime stack at {args.rate_hz:g} Hz, {args.window:g} s windows "
          f"({os.cpu_count()} cores)")
    print(f"{'window':<28} {'viewer CPU %':>12} {'decisions/s':>12} {'client msgs/s':>14}")
    for name, pct, dps, mps in rows:
        print(f"{name:<28} {pct:>12.2f} {dps:>12.2f} {mps:>14.1f}")
    print(f"target: <= {TARGET_PCT:g} % of one core with one client: "
          f"{'met' if result.get('within_target') else 'NOT met'}")
    if unclean:
        print(f"nodes that did not stop cleanly: {unclean}", file=sys.stderr)
    result["nodes_stopped_cleanly"] = not unclean
    print(json.dumps(result))
    return 0 if result.get("within_target") and not unclean else 1


if __name__ == "__main__":
    sys.exit(main())
