"""The stack across hosts: each host a Linux network namespace on one bridge, DDS between them.

Hosts (namespaces ``<prefix>-<host>``, each with its own address on a private /24, loopback up,
one veth ``eth0`` into the bridge ``<prefix>-br``, and its own working directory holding only
what that host needs):

  sim       sim_node and recorder_node   config/paper_pair.yaml (the recorder writes bags/ there)
  pistar    policy_node pi_star          config/paper_pair.yaml, models/pi_star.{safetensors,json}
  pi1       policy_node pi1_rbinit       config/paper_pair.yaml, models/pi1_rbinit.{safetensors,
                                         json}
  planner   planner_node                 config/paper_pair.yaml (no weights: it mirrors them
                                         from the policies' latched /policy/<name>/weights)
  console   this bench's observer        config/paper_pair.yaml (the StackMonitor and the probe
                                         of bench/ros_loop.py, as contingency-stack runs them)

The stack is the paper's pair (config/paper_pair.yaml), one host per policy.

Every node and the observer use one ROS domain of their own (--domain), discovery beyond the
host (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET: SPDP multicast on the bridge, or --discovery static:
multicast switched off on every host interface and ROS_STATIC_PEERS naming the other hosts),
and a Fast DDS profile with the UDPv4 transport only (FASTRTPS_DEFAULT_PROFILES_FILE): the
namespaces share /dev/shm, so the shared-memory transport would carry data between "hosts"
that a real network would not.

The run:
1. single host: the same stack on this machine as contingency-stack starts it (localhost
   discovery, default transports), domain --domain + 1, --episodes lockstep episodes;
2. across hosts: the same episodes (same --seed), compared decision by decision with run 1
   (episode seed, outcome, steps, score; each decision's chosen policy and action);
3. then, still across hosts, --cut-episodes more episodes, during the first of which (after
   --cut-after-decisions decisions) the --cut policy host's link goes down (``ip link set eth0
   down`` in its namespace): every decision after the cut must still get a /planner/command
   (the remaining policy, or the safe fallback), counted at the observer and by the sim.
Decisions/s = decisions of the compared episodes / wall time from /sim/start to the last
episode's end event; observation -> command latency at the observer's probe (receive times of
/sim/observation and /planner/command with the same label). Both runs measure the same way.

Everything it made (namespaces, veths, the bridge, node processes) is removed at the end, also
on failure, SIGTERM or Ctrl-C; leftovers of a crashed earlier run with the same --prefix are
removed at the start. Needs root and iproute2 (``ip``). Prints a table, then one JSON line with
equal_to_single_host, multihost_decisions_per_s, single_host_decisions_per_s,
multihost_obs_to_cmd_p99_ms, commands_missed_after_cut, leftover_namespaces (and more).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

BENCH_DIR = Path(__file__).resolve().parent
SOURCE_ROOT = BENCH_DIR.parent
CONFIG = Path("config") / "paper_pair.yaml"   # the paper's pair: one host per policy
TARGETS = {"multihost_decisions_per_s": ">= 150", "equal_to_single_host": "true",
           "commands_missed_after_cut": "0"}
WORKER_STOP_S = 40.0       # wall s a worker gets to stop its stack after a SIGINT

# Fast DDS 2.14 profile: UDPv4 only (no shared memory between namespaces that share /dev/shm).
FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udpv4_only</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="contingency_udpv4_only" is_default_profile="true">
      <rtps>
        <userTransports><transport_id>udpv4_only</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


@dataclass(frozen=True)
class Host:
    name: str                    # namespace <prefix>-<name>
    host_id: int                 # last byte of its address
    nodes: tuple[str, ...]       # ROS node names (config/stack.yaml sections) it runs
    checkpoints: tuple[str, ...] = ()   # models/<name>.{safetensors,json} it gets


HOSTS = (
    Host("sim", 11, ("sim_node", "recorder_node")),
    Host("pistar", 12, ("policy_pi_star",), ("pi_star",)),
    Host("pi1", 13, ("policy_pi1_rbinit",), ("pi1_rbinit",)),
    Host("planner", 14, ("planner_node",)),
    Host("console", 20, ()),
)
POLICY_HOSTS = {"pi_star": "pistar", "pi1_rbinit": "pi1"}     # policy name: its host


class BenchError(RuntimeError):
    """The bench could not run as asked; the text says why."""


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


# ------------------------------------------------------------------------------ the network
def ip(*argv: str, check: bool = True) -> str:
    done = subprocess.run(["ip", *argv], capture_output=True, text=True)
    if check and done.returncode != 0:
        raise BenchError(f"ip {' '.join(argv)} failed: {done.stderr.strip()}")
    return done.stdout


def namespaces_unavailable() -> str | None:
    """Why network namespaces cannot be made here, or None if they can."""
    if shutil.which("ip") is None:
        return "no 'ip' command (iproute2)"
    if os.geteuid() != 0:
        return f"not root (uid {os.geteuid()}): ip netns needs CAP_SYS_ADMIN"
    name = f"cmhprobe{os.getpid()}"
    done = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if done.returncode != 0:
        return f"ip netns add failed: {done.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return None


def list_namespaces(prefix: str) -> list[str]:
    out = ip("netns", "list", check=False)
    return sorted(n for n in (line.split()[0] for line in out.splitlines() if line.strip())
                  if n.startswith(prefix + "-"))


def list_links(prefix: str) -> list[str]:
    out = ip("-o", "link", "show", check=False)
    names = [line.split(":")[1].strip().split("@")[0] for line in out.splitlines()
             if line.count(":") >= 2]
    return sorted(n for n in names if n.startswith(prefix + "-"))


def namespace_pids(ns: str) -> list[int]:
    return [int(p) for p in ip("netns", "pids", ns, check=False).split()]


def stop_pids(pids: Sequence[int], deadline_s: float = 10.0) -> None:
    """SIGINT these processes (ours), SIGKILL what is left after ``deadline_s``."""
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGINT)
    end = time.monotonic() + deadline_s
    while time.monotonic() < end and any(_alive(p) for p in pids):
        time.sleep(0.1)
    for pid in pids:
        if _alive(pid):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def remove_network(prefix: str) -> None:
    """Remove every namespace and link named ``<prefix>-*``: the processes still in a namespace
    first (a namespace with a process in it outlives ``ip netns del``), then the namespaces
    (which takes their veths along), then what is left in this namespace (the bridge)."""
    for ns in list_namespaces(prefix):
        stop_pids(namespace_pids(ns), 5.0)
        ip("netns", "del", ns, check=False)
    for link in list_links(prefix):
        ip("link", "del", link, check=False)
    end = time.monotonic() + 5.0         # veths go with their namespace, asynchronously
    while list_links(prefix) and time.monotonic() < end:
        time.sleep(0.1)


class Network:
    """The hosts' namespaces, veths and bridge; ``remove()`` undoes all of it."""

    def __init__(self, prefix: str, subnet: str, discovery: str) -> None:
        self.prefix, self.subnet, self.discovery = prefix, subnet, discovery
        self.bridge = f"{prefix}-br"

    def netns(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def address(self, host: Host) -> str:
        return f"{self.subnet}.{host.host_id}"

    def create(self) -> None:
        ip("link", "add", self.bridge, "type", "bridge")
        # No IGMP querier on this bridge: without snooping it floods multicast to every port,
        # as an unmanaged switch does.
        ip("link", "set", self.bridge, "type", "bridge", "mcast_snooping", "0")
        ip("link", "set", self.bridge, "up")
        for h in HOSTS:
            ns, outer = self.netns(h.name), f"{self.prefix}-{h.name}"[:13] + "-b"
            inner = f"{self.prefix}{h.host_id}h"
            ip("netns", "add", ns)
            ip("link", "add", outer, "type", "veth", "peer", "name", inner)
            ip("link", "set", inner, "netns", ns)
            ip("-n", ns, "link", "set", inner, "name", "eth0")
            ip("-n", ns, "addr", "add", f"{self.address(h)}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", ns, "link", "set", "eth0", "up")
            if self.discovery == "multicast":
                ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "eth0")
            else:
                ip("-n", ns, "link", "set", "dev", "eth0", "multicast", "off")
            ip("link", "set", outer, "master", self.bridge)
            ip("link", "set", outer, "up")

    def cut_command(self, host: str) -> list[str]:
        return ["ip", "-n", self.netns(host), "link", "set", "eth0", "down"]

    def remove(self) -> None:
        remove_network(self.prefix)


def make_host_dirs(root: Path) -> dict[str, Path]:
    """One working directory per host with only what it needs."""
    dirs = {}
    for h in HOSTS:
        d = root / h.name
        (d / "config").mkdir(parents=True)
        shutil.copy2(SOURCE_ROOT / CONFIG, d / CONFIG)
        (d / "fastdds.xml").write_text(FASTDDS_PROFILE)
        if h.checkpoints:
            (d / "models").mkdir()
            for name in h.checkpoints:
                for ext in (".safetensors", ".json"):
                    shutil.copy2(SOURCE_ROOT / "models" / f"{name}{ext}", d / "models")
        dirs[h.name] = d
    return dirs


# ------------------------------------------------------------------------------ the workers
def clean_environment() -> dict[str, str]:
    """This process's environment without ROS or DDS settings of the caller's shell."""
    return {k: v for k, v in os.environ.items()
            if not k.startswith(("ROS_", "FASTRTPS_", "FASTDDS_", "RMW_"))}


def run_worker(spec: dict[str, Any], env: dict[str, str], netns: str | None,
               timeout_s: float) -> dict[str, Any]:
    """Run one stack (``--worker SPEC``) as a child process, in ``netns`` if given; its result.
    On an interrupt or timeout the child gets SIGINT (it stops its nodes), then SIGKILL, and
    any node it had started and left is stopped by its pid."""
    from contingency_ros.ros.processes import stop_popen

    work = Path(spec["work_dir"])
    spec_path = work / f"worker-{spec['mode']}.json"
    spec_path.write_text(json.dumps(spec))
    argv = [sys.executable, str(Path(__file__).resolve()), "--worker", str(spec_path)]
    if netns is not None:
        argv = ["ip", "netns", "exec", netns, *argv]
    log = work / f"worker-{spec['mode']}.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(argv, env=env, cwd=spec["cwd"], stdin=subprocess.DEVNULL,
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise BenchError(f"the {spec['mode']} run took over {timeout_s:g} s; log {log}") from None
    finally:
        stop_popen(proc, WORKER_STOP_S)
        pids_file = Path(spec["pids_file"])
        if pids_file.exists():
            stop_pids([p for p in json.loads(pids_file.read_text()) if _alive(p)])
    result_file = Path(spec["result_file"])
    if proc.returncode != 0 or not result_file.exists():
        tail = log.read_text(errors="replace")[-3000:]
        raise BenchError(f"the {spec['mode']} run failed (exit {proc.returncode}); "
                         f"last lines of {log}:\n{tail}")
    result: dict[str, Any] = json.loads(result_file.read_text())
    return result


def _label_episode(label: str) -> int:
    from contingency_ros.ros.topics import Label, LabelError

    try:
        return Label.parse(label).episode
    except LabelError:
        return -1


def worker(spec: dict[str, Any]) -> int:
    """One stack run (single host, or the nodes in their namespaces), measured by a
    StackMonitor and ros_loop's Probe in this process; writes ``spec['result_file']``."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _raise_interrupt)
    sys.path.insert(0, str(BENCH_DIR))
    import numpy as np
    from ros_loop import Probe

    from contingency_ros.cli.stack import Stack, StackError, build_parser

    n, n_cut = int(spec["episodes"]), int(spec["cut_episodes"])
    argv = ["--config", str(CONFIG), "--episodes", str(n + n_cut), "--seed", str(spec["seed"]),
            "--mode", "lockstep", "--domain-id", str(spec["domain"]),
            "--log-dir", spec["log_dir"], "--quiet"]
    if spec["record"]:
        argv += ["--bags", spec["bags"], "--record",
                 "--set", f"recorder_node.output_dir={spec['bags']}"]
    hosts: dict[str, dict[str, str]] = spec.get("hosts") or {}
    if hosts:
        # Each policy host's own copy (absolute: a relative path not found in the working
        # directory would be looked up in the source tree).
        for node, ckpt in (("policy_pi_star", "pi_star"), ("policy_pi1_rbinit", "pi1_rbinit")):
            argv += ["--set", f"{node}.checkpoint={hosts[node]['dir']}/models/{ckpt}"]
    else:
        argv += ["--models", str(SOURCE_ROOT / "models")]
    stack = Stack(build_parser().parse_args(argv), CONFIG)
    result: dict[str, Any] = {"mode": spec["mode"]}
    try:
        for p in stack.procs:
            if hosts:
                h = hosts[p.name]
                p.argv = ["ip", "netns", "exec", h["netns"], *p.argv]
                p.log_path = Path(h["dir"]) / "log" / f"{p.name}.log"
                p.start({**stack.env, "ROS_LOG_DIR": f"{h['dir']}/log/ros", "HOME": h["dir"],
                         "FASTRTPS_DEFAULT_PROFILES_FILE": f"{h['dir']}/fastdds.xml"},
                        cwd=Path(h["dir"]))
            else:
                p.start(stack.env)
        Path(spec["pids_file"]).write_text(json.dumps([p.pid for p in stack.procs]))
        t_up = time.monotonic()
        stack.start(trigger=False)
        result["startup_s"] = time.monotonic() - t_up
        m = stack.monitor
        assert m is not None
        m.keep_decisions = 1_000_000
        m.decisions = type(m.decisions)(maxlen=m.keep_decisions)
        probe = Probe(stack)
        m.spin_for(1.0)          # the probe's subscriptions are matched before the start
        t0 = time.monotonic()
        stack.trigger()
        deadline = t0 + float(spec["timeout_s"])

        def ended(first: int, count: int) -> list[Any]:
            recs = [m.episodes[k] for k in sorted(m.episodes)][first:first + count]
            return [r for r in recs if r.end is not None]

        def check() -> None:
            stack.check_nodes()
            if time.monotonic() > deadline:
                raise StackError(f"{spec['timeout_s']} s passed with "
                                 f"{len(ended(0, n + n_cut))} episodes ended")

        cut_command = spec.get("cut_command") if n_cut else None
        t_cut: list[float] = []

        def progress() -> bool:
            # The sim runs the cut episodes right after the compared ones: the link goes down
            # from here, as soon as the first of them has made its decisions before the cut.
            keys = sorted(m.episodes)
            if (cut_command and not t_cut and len(keys) > n
                    and len(m.episodes[keys[n]].chosen) >= int(spec["cut_after_decisions"])):
                done = subprocess.run(cut_command, capture_output=True, text=True)
                if done.returncode != 0:
                    raise StackError(f"cutting the link failed: {done.stderr.strip()}")
                t_cut.append(time.monotonic())
            return len(ended(0, n + n_cut)) >= n + n_cut

        m.spin_until(progress, float(spec["timeout_s"]), check)
        every = ended(0, n + n_cut)
        m.spin_until(lambda: all(r.complete for r in every), 3.0, check)
        recs = every[:n]
        t_end = max(float(r.end_received_s or t0) for r in recs)
        keys = {r.episode for r in recs}
        decisions = sum(int(r.end["steps"]) for r in recs if r.end is not None)
        lat = np.array([(probe.cmd[k] - t) * 1e3 for k, t in probe.obs.items()
                        if k in probe.cmd and _label_episode(k) in keys])
        result.update(
            episodes=[r.as_dict() for r in recs], decisions=decisions,
            wall_s=t_end - t0, decisions_per_s=decisions / (t_end - t0),
            obs_to_cmd_ms={"p50": float(np.percentile(lat, 50)) if lat.size else None,
                           "p99": float(np.percentile(lat, 99)) if lat.size else None,
                           "n": int(lat.size)},
            per_decision=[[d["episode"], d["decision"], d["chosen"], d["action"], d["source"]]
                          for _, d in m.decisions if int(d["episode"]) in keys])
        if cut_command:
            if not t_cut:
                raise StackError("the cut episode ended before its decision "
                                 f"{spec['cut_after_decisions']}: lower --cut-after-decisions")
            result["cut"] = cut_report(str(spec["cut"]), m, probe, every[n:], t_cut[0])
    except (StackError, KeyboardInterrupt) as exc:
        result["error"] = str(exc) or type(exc).__name__
    finally:
        result["exit_codes"] = stack.stop()
    Path(spec["result_file"]).write_text(json.dumps(result))
    if "error" in result:
        print(f"worker {spec['mode']}: {result['error']}", file=sys.stderr)
        return 1
    return 0


def cut_report(cut: str, m: Any, probe: Any, recs: list[Any], t_cut: float) -> dict[str, Any]:
    """What happened from the cut (monotonic ``t_cut``) to the end of the episodes ``recs``."""
    keys = {r.episode for r in recs}
    observed = [k for k, t in probe.obs.items() if t >= t_cut and _label_episode(k) in keys]
    decided = [d for t, d in m.decisions if t >= t_cut]
    dropped = next((t - t_cut for t, p in m.policy_history
                    if t >= t_cut and cut not in p.get("usable", [])), None)
    return {
        "policy": cut, "decisions_after_cut": len(observed),
        "observations_without_command": sorted(k for k in observed if k not in probe.cmd),
        "sim_fallback_decisions": sum(int((r.end or {}).get("fallback_decisions", 0))
                                      for r in recs),
        "late_commands": sum(int((r.end or {}).get("late_commands", 0)) for r in recs),
        "commands_by_source": dict(Counter(f"{d['chosen']}/{d['source']}" for d in decided)),
        "policy_dropped_after_s": dropped,
        "episodes": [r.as_dict() for r in recs],
    }


# ------------------------------------------------------------------------------ comparison
def compare(single: dict[str, Any], multi: dict[str, Any]) -> list[str]:
    """Differences between the two runs' episodes and decisions (empty: equal)."""
    diffs: list[str] = []
    fields = ("seed", "outcome", "steps", "score", "chosen")
    a, b = single["episodes"], multi["episodes"]
    if len(a) != len(b):
        diffs.append(f"{len(a)} single-host episodes, {len(b)} across hosts")
    for ea, eb in zip(a, b, strict=False):
        for f in fields:
            if ea[f] != eb[f]:
                diffs.append(f"episode {ea['episode']}: {f} {ea[f]!r} vs {eb[f]!r}")
    da = {(e, d): (c, act) for e, d, c, act, _ in single["per_decision"]}
    db = {(e, d): (c, act) for e, d, c, act, _ in multi["per_decision"]}
    if set(da) != set(db):
        diffs.append(f"decisions seen: {len(da)} single-host, {len(db)} across hosts")
    diffs += [f"e{e}/d{d}: chosen, action {da[e, d]} vs {db[e, d]}"
              for e, d in sorted(set(da) & set(db)) if da[e, d] != db[e, d]]
    return diffs


# ------------------------------------------------------------------------------ main
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=20,
                    help="lockstep episodes compared with the single-host run (default 20)")
    ap.add_argument("--cut-episodes", type=int, default=3,
                    help="episodes run after those, with the link cut in the first (default 3; "
                         "0 = no cut)")
    ap.add_argument("--cut", choices=sorted(POLICY_HOSTS), default="pi_star",
                    help="policy whose host is cut off (default pi_star, the one the planner "
                         "prefers: the contingency policy or the fallback must take over)")
    ap.add_argument("--cut-after-decisions", type=int, default=4,
                    help="decisions of the first cut episode before the link goes down "
                         "(default 4)")
    ap.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    ap.add_argument("--domain", type=int, default=77,
                    help="ROS domain across hosts; the single-host run uses the next (default 77)")
    ap.add_argument("--discovery", choices=("multicast", "static"), default="multicast",
                    help="multicast: SPDP multicast on the bridge (a multicast route on each "
                         "host); static: multicast off on every host interface, ROS_STATIC_PEERS "
                         "= the other hosts (default multicast)")
    ap.add_argument("--prefix", default="cmh",
                    help="name prefix of the namespaces and links made (and of the leftovers "
                         "removed at the start; default cmh)")
    ap.add_argument("--subnet", default="10.213.37",
                    help="first three bytes of the hosts' private /24 (default 10.213.37)")
    ap.add_argument("--record", action=argparse.BooleanOptionalAction, default=True,
                    help="run recorder_node on the sim host (and in the single-host run; "
                         "default on)")
    ap.add_argument("--timeout", type=float, default=300.0,
                    help="seconds each run may take, start-up included (default 300)")
    ap.add_argument("--work-dir", default=None,
                    help="the hosts' working directories and logs (default: a temporary "
                         "directory, removed at the end)")
    ap.add_argument("--skip-single-host", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    return ap


def run(args: argparse.Namespace, work: Path, net: Network) -> dict[str, Any]:
    base = {"episodes": args.episodes, "seed": args.seed, "record": args.record,
            "timeout_s": args.timeout, "work_dir": str(work)}
    (work / "single").mkdir()
    single_spec = {**base, "mode": "single", "cut_episodes": 0, "domain": args.domain + 1,
                   "cwd": str(SOURCE_ROOT), "log_dir": str(work / "single" / "log"),
                   "bags": str(work / "single" / "bags"),
                   "pids_file": str(work / "single" / "pids.json"),
                   "result_file": str(work / "single" / "result.json")}
    env = clean_environment()
    single = run_worker(single_spec, {**env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"},
                        None, args.timeout + WORKER_STOP_S)
    net.create()
    dirs = make_host_dirs(work / "hosts")
    hosts = {node: {"netns": net.netns(h.name), "dir": str(dirs[h.name])}
             for h in HOSTS for node in h.nodes}
    console = dirs["console"]
    multi_spec = {**base, "mode": "multihost", "cut_episodes": args.cut_episodes,
                  "domain": args.domain, "cwd": str(console), "log_dir": str(console / "log"),
                  "bags": "bags", "hosts": hosts, "cut": args.cut,
                  "cut_after_decisions": args.cut_after_decisions,
                  "cut_command": net.cut_command(POLICY_HOSTS[args.cut]),
                  "pids_file": str(console / "pids.json"),
                  "result_file": str(console / "result.json")}
    menv = {**env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "HOME": str(console),
            "FASTRTPS_DEFAULT_PROFILES_FILE": str(console / "fastdds.xml")}
    if args.discovery == "static":
        menv["ROS_STATIC_PEERS"] = ";".join(net.address(h) for h in HOSTS)
    # The hosts' node processes get the worker's ROS settings (Stack copies its environment).
    multi = run_worker(multi_spec, menv, net.netns("console"), 2 * args.timeout + WORKER_STOP_S)
    bags = sorted(str(p.relative_to(dirs["sim"])) for p in (dirs["sim"] / "bags").rglob("*")
                  if p.is_file()) if args.record else []
    return {"single": single, "multi": multi, "bags_on_sim_host": len(bags),
            "files": {h: sorted(str(p.relative_to(d)) for p in d.rglob("*")
                                if p.is_file() and "log" not in p.parts
                                and "bags" not in p.parts)
                      for h, d in dirs.items()}}


def report(args: argparse.Namespace, out: dict[str, Any], leftover: list[str],
           leftover_pids: list[int]) -> dict[str, Any]:
    single, multi = out["single"], out["multi"]
    diffs = compare(single, multi)
    cut = multi.get("cut") or {}
    missed = (len(cut.get("observations_without_command", []))
              + int(cut.get("sim_fallback_decisions", 0))) if cut else None
    summary = {
        "equal_to_single_host": not diffs,
        "episodes_compared": len(multi["episodes"]),
        "decisions_compared": len(multi["per_decision"]),
        "multihost_decisions_per_s": round(multi["decisions_per_s"], 1),
        "single_host_decisions_per_s": round(single["decisions_per_s"], 1),
        "multihost_obs_to_cmd_p50_ms": _round(multi["obs_to_cmd_ms"]["p50"]),
        "multihost_obs_to_cmd_p99_ms": _round(multi["obs_to_cmd_ms"]["p99"]),
        "single_host_obs_to_cmd_p50_ms": _round(single["obs_to_cmd_ms"]["p50"]),
        "single_host_obs_to_cmd_p99_ms": _round(single["obs_to_cmd_ms"]["p99"]),
        "cut_policy": cut.get("policy"),
        "decisions_after_cut": cut.get("decisions_after_cut"),
        "commands_missed_after_cut": missed,
        "commands_after_cut_by_source": cut.get("commands_by_source"),
        "policy_dropped_after_s": _round(cut.get("policy_dropped_after_s")),
        "discovery": args.discovery,
        "multihost_startup_s": _round(multi.get("startup_s")),
        "bags_on_sim_host": out["bags_on_sim_host"],
        "leftover_namespaces": leftover, "leftover_processes": leftover_pids,
    }
    for d in diffs[:10]:
        print(f"differs: {d}")
    rows = [
        ("episodes compared (decisions)",
         f"{summary['episodes_compared']} ({summary['decisions_compared']})", ""),
        ("equal to single host, decision by decision", str(summary["equal_to_single_host"]),
         TARGETS["equal_to_single_host"]),
        ("lockstep decisions/s across hosts", f"{summary['multihost_decisions_per_s']}",
         TARGETS["multihost_decisions_per_s"]),
        ("lockstep decisions/s single host", f"{summary['single_host_decisions_per_s']}", ""),
        ("obs -> command p50 / p99 across hosts (ms)",
         f"{summary['multihost_obs_to_cmd_p50_ms']} / {summary['multihost_obs_to_cmd_p99_ms']}",
         ""),
        ("obs -> command p50 / p99 single host (ms)",
         f"{summary['single_host_obs_to_cmd_p50_ms']} / "
         f"{summary['single_host_obs_to_cmd_p99_ms']}", ""),
        (f"decisions after cutting {cut.get('policy')}'s host",
         str(summary["decisions_after_cut"]), ""),
        ("  without a command (observer + sim fallback)",
         str(summary["commands_missed_after_cut"]), TARGETS["commands_missed_after_cut"]),
        ("  commands by chosen/source", json.dumps(summary["commands_after_cut_by_source"]),
         ""),
        ("  planner dropped the policy after (s)", str(summary["policy_dropped_after_s"]), ""),
        ("leftover namespaces / processes", f"{leftover} / {leftover_pids}", "[] / []"),
    ]
    print(f"stack across {len(HOSTS)} network namespaces ({args.discovery} discovery, domain "
          f"{args.domain}), {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}")
    from ros_loop import print_table

    print_table(rows)
    print("files per host (outside log/ and bags/): " + "; ".join(
        f"{h}: {', '.join(f) or '-'}" for h, f in out["files"].items()))
    return summary


def _round(v: float | None) -> float | None:
    return None if v is None else round(float(v), 3)


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """SIGINT and SIGTERM raise KeyboardInterrupt inside; ignored while cleaning up after."""
    previous = {sig: signal.signal(sig, _raise_interrupt) for sig in (signal.SIGINT,
                                                                      signal.SIGTERM)}
    try:
        yield
    finally:
        for sig in previous:
            signal.signal(sig, signal.SIG_IGN)


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.worker:
        return worker(json.loads(Path(args.worker).read_text()))
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    if not 0 <= args.domain <= 231:
        ap.error(f"--domain must be in 0..231 (it and the next), got {args.domain}")
    reason = namespaces_unavailable()
    if reason is not None:
        print(f"multihost: cannot make network namespaces: {reason}", file=sys.stderr)
        return 77
    made_tmp = args.work_dir is None
    work = Path(tempfile.mkdtemp(prefix="multihost-") if made_tmp else args.work_dir)
    work.mkdir(parents=True, exist_ok=True)
    net = Network(args.prefix, args.subnet, args.discovery)
    out: dict[str, Any] | None = None
    code = 0
    try:
        with interruptible():
            stale = list_namespaces(args.prefix) + list_links(args.prefix)
            if stale:
                print(f"removing leftovers of an earlier run: {', '.join(stale)}",
                      file=sys.stderr)
            net.remove()
            out = run(args, work, net)
    except BenchError as exc:
        print(f"multihost: {exc}", file=sys.stderr)
        code = 1
    except KeyboardInterrupt:
        print("multihost: interrupted; removing the namespaces", file=sys.stderr)
        code = 130
    finally:
        leftover_pids = [p for ns in list_namespaces(args.prefix) for p in namespace_pids(ns)]
        net.remove()
        leftover = list_namespaces(args.prefix) + [
            n for n in list_links(args.prefix) if n not in list_namespaces(args.prefix)]
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if out is None:
        print(json.dumps({"error": code, "leftover_namespaces": leftover}))
        return code
    summary = report(args, out, leftover, leftover_pids)
    print(json.dumps(summary))
    if made_tmp:
        shutil.rmtree(work, ignore_errors=True)
    return 0 if (summary["equal_to_single_host"] and not leftover
                 and summary["commands_missed_after_cut"] in (0, None)) else 1


if __name__ == "__main__":
    sys.exit(main())
