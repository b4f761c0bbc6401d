"""recorder_node throughput and cost: 1 KB messages received over DDS from another process and
written to MCAP without drops, and the recorder's CPU share during a lockstep stack run.

* ``sustained``: a publisher process sends ``--seconds`` of 1 KB ``std_msgs/UInt8MultiArray``
  messages (a sequence number in the first 8 bytes) at each offered rate, paced in 1 ms bursts;
  a real ``recorder_node`` process (``topics:=[/bench/data]``, one file) records them. After
  the recorder is stopped (SIGINT), the file is read back: ``dropped`` = sent - distinct
  sequence numbers recorded; the rate is messages over the span of their receive times. The
  sweep stops at the first rate with drops. Recorder CPU = its user + system time over the
  run (``/proc``), as a share of one core.
* ``lockstep``: ``contingency-stack --episodes N --bags`` (lockstep mode), CPU time of every
  node process from ``/proc``: the recorder's share of the stack's CPU, and the run's decisions
  per second. Skipped (with the reason) if the stack cannot run here.

Both run on this machine's cores alongside each other's processes; the publisher competes with
the recorder for them. Prints a table, then one JSON line with msgs_per_s (the highest offered
rate recorded without a drop), dropped (at the 5,000 msgs/s target), and the details.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from contingency_ros.bag.reader import iter_messages  # noqa: E402
from contingency_ros.ros.processes import stop_popen  # noqa: E402

TARGET_MSGS_PER_S = 5000
TICKS = os.sysconf("SC_CLK_TCK")

PUBLISHER = textwrap.dedent(r"""
    import random, sys, time
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, HistoryPolicy
    from std_msgs.msg import UInt8MultiArray

    rate, seconds, size = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
    rclpy.init()
    node = rclpy.create_node("bench_publisher")
    depth = int(sys.argv[4])
    pub = node.create_publisher(UInt8MultiArray, "/bench/data",
                                QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth))
    deadline = time.monotonic() + 30
    while pub.get_subscription_count() < 1:
        if time.monotonic() > deadline:
            sys.exit("no recorder subscribed within 30 s")
        time.sleep(0.01)
    # The publisher seeing the match is not the recorder seeing it: an acknowledged warm-up
    # message (sequence 2**64 - 1, not counted) proves both sides matched.
    warm = UInt8MultiArray()
    warm.data = (2**64 - 1).to_bytes(8, "little") + bytes(size - 8)
    pub.publish(warm)
    if not pub.wait_for_all_acked(Duration(seconds=30)):
        sys.exit("the warm-up message was never acknowledged")
    total = int(rate * seconds)
    rng = random.Random(0)
    msg = UInt8MultiArray()
    print("START", flush=True)
    t0 = time.perf_counter()
    sent = 0
    while sent < total:
        due = min(total, int((time.perf_counter() - t0) * rate) + 1)
        while sent < due:
            # Incompressible, like policy weights: zstd gets no help from repeats.
            msg.data = sent.to_bytes(8, "little") + rng.randbytes(size - 8)
            pub.publish(msg)
            sent += 1
        time.sleep(0.001)
    wall = time.perf_counter() - t0
    print(f"SENT {sent} {wall:.6f}", flush=True)
    time.sleep(1.0)              # reliable: let the last ones be acknowledged
    node.destroy_node()
    rclpy.shutdown()
""")


def env_for(domain: int, log_dir: Path) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("RMW_IMPLEMENTATION", None)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(log_dir / "ros"), AMENT_PREFIX_PATH=sys.prefix,
               PYTHONUNBUFFERED="1")
    return env


def cpu_s(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / TICKS      # utime + stime


def stop(p: subprocess.Popen[bytes], deadline_s: float = 20.0) -> int:
    return stop_popen(p, deadline_s)


def _idle_cpu(pid: int, quiet_s: float = 0.5, deadline_s: float = 30.0) -> float:
    """The process's CPU seconds once it has used (almost) none for ``quiet_s``."""
    end = time.monotonic() + deadline_s
    last = cpu_s(pid) or 0.0
    while time.monotonic() < end:
        time.sleep(quiet_s)
        now = cpu_s(pid) or last
        if now - last < 0.05 * quiet_s:
            return last
        last = now
    return last


def sustained(rate: float, seconds: float, size: int, work: Path, domain: int,
              pub_depth: int, sub_depth: int) -> dict[str, float]:
    out = work / f"rate{int(rate)}"
    env = env_for(domain, work)
    with open(work / f"recorder_{int(rate)}.log", "wb") as log:
        rec = subprocess.Popen(
            [sys.executable, "-m", "recorder_node.main", "--ros-args",
             "-p", f"output_dir:={out}", "-p", "topics:=[/bench/data]",
             "-p", "split_episodes:=false", "-p", f"queue_depth:={sub_depth}"],
            stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO, start_new_session=True)
    cpu_start = cpu_end = 0.0
    lines: list[str] = []
    try:
        pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, str(rate), str(seconds),
                                str(size), str(pub_depth)], env=env, cwd=REPO,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
        assert pub.stdout is not None
        for line in pub.stdout:
            lines.append(line)
            if line.startswith("START"):
                cpu_start = cpu_s(rec.pid) or 0.0
            elif line.startswith("SENT"):
                # The recorder may still be draining its queue: give it until it idles.
                cpu_end = _idle_cpu(rec.pid)
        pub.wait(timeout=60)
    finally:
        code = stop(rec)
    if pub.returncode != 0:
        raise SystemExit(f"publisher failed: {pub.stderr.read()[-2000:] if pub.stderr else ''}")
    if code != 0:
        log_text = (work / f"recorder_{int(rate)}.log").read_text()[-2000:]
        raise SystemExit(f"recorder exited {code}: {log_text}")
    sent_line = next(ln for ln in lines if ln.startswith("SENT"))
    sent, pub_wall = int(sent_line.split()[1]), float(sent_line.split()[2])
    [bag] = list(out.glob("*.mcap"))
    seqs: set[int] = set()
    first = last = 0
    n = 0
    for m in iter_messages(bag, log_time_order=False):
        seq = int.from_bytes(m.data[16:24], "little")   # CDR: 4 + dim len 4 + offset 4 + len 4
        if seq >= sent:
            continue                                    # the warm-up
        seqs.add(seq)
        first = m.log_time_ns if n == 0 else min(first, m.log_time_ns)
        last = max(last, m.log_time_ns)
        n += 1
    span = (last - first) / 1e9 if n > 1 else float("nan")
    return {"offered": rate, "sent": sent, "publish_rate": sent / pub_wall, "recorded": n,
            "dropped": sent - len(seqs & set(range(sent))), "recv_rate": (n - 1) / span,
            "recorder_cpu_s": cpu_end - cpu_start,
            "recorder_cpu_share": (cpu_end - cpu_start) / max(pub_wall, 1e-9),
            "bag_bytes": bag.stat().st_size}


def _node_cpu(parent: int) -> dict[str, float]:
    """CPU seconds of each node process (a child of ``parent`` named by ``__node:=``)."""
    out: dict[str, float] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if ppid != parent:
                continue
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        name = next((c.decode().removeprefix("__node:=") for c in cmd
                     if c.startswith(b"__node:=")), None)
        cpu = cpu_s(int(d.name))
        if name and cpu is not None:
            out[name] = out.get(name, 0.0) + cpu
    return out


def lockstep(episodes: int, work: Path, domain: int) -> dict[str, object]:
    """CPU of every node between the start of the episodes ("graph up") and the end of the
    last one, from /proc: start-up (imports, discovery) and shutdown are left out."""
    stack = [sys.executable, "-m", "contingency_ros.cli.stack", "--episodes", str(episodes),
             "--mode", "lockstep", "--bags", str(work / "stack_bags"), "--record",
             "--domain-id", str(domain), "--log-dir", str(work / "stack_logs"),
             "--json", str(work / "stack.json")]
    p = subprocess.Popen(stack, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         env=env_for(domain, work), cwd=REPO, text=True,
                         start_new_session=True)
    assert p.stdout is not None
    before: dict[str, float] = {}
    after: dict[str, float] = {}
    tail: list[str] = []
    for line in p.stdout:
        tail = [*tail[-20:], line.rstrip()]
        if line.startswith("graph up"):
            before = _node_cpu(p.pid)
        elif line.startswith(f"episode {episodes - 1:4d}"):
            after = _node_cpu(p.pid)
    p.wait()
    if p.returncode != 0 or not (work / "stack.json").exists() or not after:
        return {"skipped": f"contingency-stack exited {p.returncode}: "
                           f"{tail[-1] if tail else ''}"}
    summary = json.loads((work / "stack.json").read_text())["summary"]
    per_node = {k: after[k] - before.get(k, 0.0) for k in after}
    total = sum(per_node.values())
    rec = per_node.get("recorder_node", 0.0)
    bags = sorted((work / "stack_bags").glob("*.mcap"))
    return {"episodes": summary["episodes"], "decisions": summary["decisions"],
            "wall_s": summary["wall_s"], "decisions_per_s": summary["decisions_per_s"],
            "cpu_s_per_node": {k: round(v, 2) for k, v in sorted(per_node.items())},
            "recorder_cpu_s": round(rec, 2),
            "recorder_share_of_stack_cpu": round(rec / total, 4) if total else None,
            "recorder_share_of_a_core": round(rec / summary["wall_s"], 4)
            if summary["wall_s"] else None,
            "bag_files": len(bags), "bag_bytes": sum(b.stat().st_size for b in bags)}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", type=float, nargs="+",
                    default=[2000, 5000, 10000, 20000, 30000, 40000],
                    help="offered rates in msgs/s, swept upwards until one drops")
    ap.add_argument("--seconds", type=float, default=5.0, help="seconds per rate (default 5)")
    ap.add_argument("--size", type=int, default=1024, help="payload bytes (default 1024)")
    ap.add_argument("--episodes", type=int, default=3,
                    help="episodes of the lockstep stack run (0 = skip it)")
    ap.add_argument("--pub-depth", type=int, default=1000,
                    help="history depth of the bench publisher (default 1000)")
    ap.add_argument("--queue-depth", type=int, default=1000,
                    help="the recorder's queue_depth parameter (default 1000, its default)")
    ap.add_argument("--domain-id", type=int, default=57)
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench-recorder-"))
    rows = []
    for rate in sorted(args.rates):
        r = sustained(rate, args.seconds, args.size, work, args.domain_id, args.pub_depth,
                      args.queue_depth)
        rows.append(r)
        print(f"offered {rate:>8.0f}/s: sent {r['sent']} at {r['publish_rate']:.0f}/s, "
              f"recorded {r['recorded']} at {r['recv_rate']:.0f}/s, dropped {r['dropped']}, "
              f"recorder CPU {100 * r['recorder_cpu_share']:.0f}% of a core", flush=True)
        if r["dropped"] and rate >= TARGET_MSGS_PER_S:
            break
    stack = (lockstep(args.episodes, work, args.domain_id + 1) if args.episodes
             else {"skipped": "--episodes 0"})

    print(f"\nrecorder_node, {args.size} B messages over DDS from another process "
          f"({os.cpu_count()} cores), {args.seconds:g} s per rate")
    print(f"{'offered/s':>10}{'sent/s':>10}{'recv/s':>10}{'sent':>9}{'recorded':>10}"
          f"{'dropped':>9}{'cpu %core':>11}{'MB/s':>8}")
    for r in rows:
        mbps = r["bag_bytes"] / 1e6 / args.seconds
        print(f"{r['offered']:>10.0f}{r['publish_rate']:>10.0f}{r['recv_rate']:>10.0f}"
              f"{r['sent']:>9}{r['recorded']:>10}{r['dropped']:>9}"
              f"{100 * r['recorder_cpu_share']:>11.0f}{mbps:>8.1f}")
    clean = [r for r in rows if r["dropped"] == 0]
    best = max(clean, key=lambda r: r["recv_rate"]) if clean else None
    at_target = next((r for r in rows if r["offered"] == TARGET_MSGS_PER_S), None)
    if "skipped" in stack:
        print(f"\nlockstep stack run: skipped ({stack['skipped']})")
    else:
        print(f"\nlockstep stack run, {stack['episodes']} episodes, {stack['decisions']} "
              f"decisions in {stack['wall_s']} s ({stack['decisions_per_s']}/s): recorder "
              f"{stack['recorder_cpu_s']} CPU s = "
              f"{100 * float(str(stack['recorder_share_of_stack_cpu'] or 0)):.1f}% of the "
              f"stack's CPU, {100 * float(str(stack['recorder_share_of_a_core'] or 0)):.1f}% "
              f"of a core; per node {stack['cpu_s_per_node']}")
    print(f"target: >= {TARGET_MSGS_PER_S} msgs/s without drops")
    print(json.dumps({
        "msgs_per_s": round(best["recv_rate"]) if best else 0,
        "dropped": at_target["dropped"] if at_target else None,
        "highest_clean_offered_per_s": best["offered"] if best else None,
        "sweep": [{k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()}
                  for r in rows],
        "lockstep": stack,
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
