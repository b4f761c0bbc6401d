"""The stack across hosts (bench/multihost.py, short): five network namespaces on a bridge, DDS
between them on a domain of its own, two lockstep episodes equal to the single-host run decision
by decision, a policy host cut off during a third episode without a decision left uncommanded,
and nothing left behind (namespaces, links, processes). Skipped, with the reason, where network
namespaces cannot be made (not root, no iproute2)."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "bench" / "multihost.py"
PREFIX = "cmhtest"     # namespaces and links: cmhtest-*
RUN_TIMEOUT_S = 420.0


def _domain_pair(shell_domain: str | None) -> int:
    """The first of 61, 63, ... 229 that, with the next one, differs from ``shell_domain``
    (the ROS_DOMAIN_ID of the user's shell), so that the bench's two domains are its own."""
    for domain in range(61, 230, 2):
        if shell_domain not in (str(domain), str(domain + 1)):
            return domain
    raise AssertionError(f"no free domain pair for ROS_DOMAIN_ID={shell_domain!r}")


DOMAIN = _domain_pair(os.environ.get("ROS_DOMAIN_ID"))     # and DOMAIN + 1: the single host


def _bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_multihost", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module      # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def _self_and_ancestors() -> set[str]:
    """The pids of this process and of every process above it (pytest, the shell that ran
    it): their environment is the user's, not the bench's."""
    pids: set[str] = set()
    pid = os.getpid()
    while pid > 0 and str(pid) not in pids:
        pids.add(str(pid))
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            break
        pid = int(stat.rsplit(")", 1)[1].split()[1])      # the field after the state
    return pids


def _processes_on_domains(domains: set[str]) -> list[str]:
    """Pids of processes whose environment sets ROS_DOMAIN_ID to one of ``domains``, other
    than this process and its ancestors."""
    found = []
    mine = _self_and_ancestors()
    for env_file in Path("/proc").glob("[0-9]*/environ"):
        if env_file.parent.name in mine:
            continue
        try:
            env = env_file.read_bytes().split(b"\0")
        except OSError:
            continue
        if any(e.startswith(b"ROS_DOMAIN_ID=") and e[14:].decode() in domains for e in env):
            found.append(env_file.parent.name)
    return found


def _episodes(chosen: list[str], action: int) -> dict[str, object]:
    ep = {"episode": 0, "seed": 0, "outcome": "success", "steps": 2, "score": -1.0,
          "chosen": chosen}
    return {"episodes": [ep], "per_decision": [[0, 0, chosen[0], 3, "policy_node"],
                                               [0, 1, chosen[1], action, "policy_node"]]}


def test_compare_finds_a_different_decision() -> None:
    mh = _bench()
    same = _episodes(["pi_star", "pi1"], 2)
    assert mh.compare(same, _episodes(["pi_star", "pi1"], 2)) == []
    diffs = mh.compare(same, _episodes(["pi_star", "pi1"], 4))
    assert diffs == ["e0/d1: chosen, action ('pi1', 2) vs ('pi1', 4)"]
    assert any("chosen" in d for d in mh.compare(same, _episodes(["pi_star", "pi_star"], 2)))


def test_domains_differ_from_the_shells_and_the_scan_skips_this_process() -> None:
    assert _domain_pair(None) == 61 and _domain_pair("0") == 61
    assert _domain_pair("61") == 63 and _domain_pair("62") == 63 and _domain_pair("63") == 61
    assert os.environ.get("ROS_DOMAIN_ID") not in (str(DOMAIN), str(DOMAIN + 1))
    mine = _self_and_ancestors()
    assert str(os.getpid()) in mine and str(os.getppid()) in mine
    # A child with this process's domain in its environment is found; this process is not.
    own = os.environ.get("ROS_DOMAIN_ID", "")
    domain = own if own else "219"
    env = {**os.environ, "ROS_DOMAIN_ID": domain}
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"], env=env)
    try:
        found = _processes_on_domains({domain})
        assert str(child.pid) in found
        assert not mine & set(found), (mine, found)
    finally:
        child.kill()
        child.wait()


def test_stack_across_network_namespaces(tmp_path: Path) -> None:
    mh = _bench()
    reason = mh.namespaces_unavailable()
    if reason is not None:
        print(f"test_multihost skipped: {reason}")
        pytest.skip(f"cannot make network namespaces here: {reason}")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "FASTRTPS_"))}
    env["ROS_LOG_DIR"] = str(tmp_path / "ros")
    argv = [sys.executable, str(SCRIPT), "--episodes", "2", "--cut-episodes", "1",
            "--cut-after-decisions", "2", "--domain", str(DOMAIN), "--prefix", PREFIX,
            "--subnet", "10.213.61", "--work-dir", str(tmp_path / "work"), "--timeout", "150"]
    proc = subprocess.Popen(argv, env=env, cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)        # the bench removes what it made
        out, _ = proc.communicate(timeout=60)
        pytest.fail(f"bench/multihost.py took over {RUN_TIMEOUT_S:g} s:\n{out[-3000:]}")
    lines = out.strip().splitlines()
    assert lines, "no output"
    summary = json.loads(lines[-1])
    assert summary.get("leftover_namespaces") == [], out[-3000:]
    assert mh.list_namespaces(PREFIX) == [] and mh.list_links(PREFIX) == []
    assert _processes_on_domains({str(DOMAIN), str(DOMAIN + 1)}) == []
    assert proc.returncode == 0, out[-3000:]
    assert summary["equal_to_single_host"] is True
    assert summary["episodes_compared"] == 2 and summary["decisions_compared"] > 0
    assert summary["decisions_after_cut"] > 0
    assert summary["commands_missed_after_cut"] == 0
    assert summary["leftover_processes"] == []
    assert summary["multihost_decisions_per_s"] > 0
    # Each policy host held only its own checkpoint; the planner host none.
    assert ("pistar: config/paper_pair.yaml, fastdds.xml, models/pi_star.json, "
            "models/pi_star.safetensors; pi1: config/paper_pair.yaml, fastdds.xml, "
            "models/pi1_rbinit.json, models/pi1_rbinit.safetensors; planner: "
            "config/paper_pair.yaml, fastdds.xml;") in out
