"""contingency-stack end to end: real node processes over DDS, started, run and stopped by the
launcher; on its own, on Ctrl-C, and when a node dies."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from contingency_ros.cli.stack import recorder_available
from contingency_ros.ros.processes import node_environment
from contingency_testing.stack import stack_checkpoints, write_checkpoints

DOMAINS = {"clean": 101, "sigint": 102, "died": 103, "startup": 104, "record": 105}


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_checkpoints(tmp_path_factory.mktemp("models"), stack_checkpoints())


_RUNS: list[StackRun] = []


@pytest.fixture(autouse=True)
def _kill_leftovers() -> Iterator[None]:
    """A failed test leaves nothing running: its stack and the stack's nodes are killed."""
    yield
    while _RUNS:
        _RUNS.pop().kill()


class StackRun:
    """``contingency-stack`` as a child process whose output lines are collected as they come."""

    def __init__(self, tmp: Path, models: Path, domain: int, *args: str) -> None:
        _RUNS.append(self)
        env = node_environment(domain, tmp / "logs")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "contingency_ros.cli.stack", "--models", str(models),
             "--domain-id", str(domain), "--log-dir", str(tmp / "logs"),
             "--startup-timeout", "150", *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
            start_new_session=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    def wait_for(self, pattern: str, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and self.proc.poll() is None:
            if re.search(pattern, self.text):
                return True
            time.sleep(0.05)
        return bool(re.search(pattern, self.text))

    def node_pids(self) -> dict[str, int]:
        m = re.search(r"nodes \((.*?)\), domain", self.text)
        assert m, self.text
        return {name: int(pid) for name, pid in re.findall(r"(\w+) pid (\d+)", m.group(1))}

    def kill(self) -> None:
        """SIGKILL the stack's process group and every node's (each runs in its own session)."""
        groups = [self.proc.pid]
        if re.search(r"nodes \((.*?)\), domain", self.text):
            groups += list(self.node_pids().values())
        for pid in groups:
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self.proc.wait()

    def finish(self, timeout_s: float) -> int:
        try:
            code = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
            raise AssertionError(f"contingency-stack did not finish:\n{self.text}") from None
        self._reader.join(timeout=5.0)
        return code


def _gone(pids: dict[str, int], timeout_s: float = 5.0) -> list[str]:
    """Names of processes still alive after ``timeout_s`` (zombies count as gone)."""
    end = time.monotonic() + timeout_s
    alive = list(pids)
    while alive and time.monotonic() < end:
        alive = [n for n in alive if _alive(pids[n])]
        time.sleep(0.05)
    return alive


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_stack_runs_episodes_and_stops_cleanly(tmp_path: Path, models: Path) -> None:
    run = StackRun(tmp_path, models, DOMAINS["clean"], "--episodes", "3", "--seed", "2",
                   "--json", str(tmp_path / "run.json"))
    code = run.finish(300.0)
    assert code == 0, run.text
    pids = run.node_pids()
    assert set(pids) == {"sim_node", "policy_pi_star", "policy_pi1_rbinit", "policy_pi2_rbinit",
                         "planner_node"}
    assert not _gone(pids)
    episode_lines = [ln for ln in run.lines if ln.startswith("episode ")]
    assert len(episode_lines) == 3, run.text
    assert re.search(r"3 episodes: success rate \d\.\d{3}", run.text), run.text
    assert "policy switches" in run.text and "fallback decisions" in run.text
    report = json.loads((tmp_path / "run.json").read_text())
    assert report["summary"]["episodes"] == 3
    assert report["exit_codes"] == dict.fromkeys(pids, 0)
    for ep in report["episodes"]:
        assert ep["outcome"] in ("success", "collision", "timeout")
        # mu reaches the evaluation through /sim/ground_truth (episode events do not carry it).
        assert ep["seed"] == 2 and ep["mu"] is not None and set(ep["mu"]) <= {0, 1}
        assert ep["steps"] == len(ep["chosen"]) >= 1
        assert set(ep["chosen"]) <= {"pi_star", "pi1_rbinit", "pi2_rbinit"}
        assert ep["fallback_decisions"] == 0
    wins = [e["score"] for e in report["episodes"] if e["outcome"] == "success"]
    assert report["summary"]["success_rate"] == pytest.approx(len(wins) / 3)


def test_ctrl_c_stops_every_node(tmp_path: Path, models: Path) -> None:
    run = StackRun(tmp_path, models, DOMAINS["sigint"], "--episodes", "0")
    assert run.wait_for(r"(?m)^episode ", 200.0), run.text
    pids = run.node_pids()
    os.kill(run.proc.pid, signal.SIGINT)
    code = run.finish(60.0)
    assert code == 130, run.text
    assert "interrupted" in run.text
    assert re.search(r"\d+ episodes: success rate", run.text), run.text
    assert not _gone(pids), run.text
    assert "did not stop cleanly" not in run.text, run.text


def test_node_dying_makes_the_stack_fail(tmp_path: Path, models: Path) -> None:
    run = StackRun(tmp_path, models, DOMAINS["died"], "--episodes", "0")
    assert run.wait_for(r"(?m)^episode ", 200.0), run.text
    pids = run.node_pids()
    os.kill(pids["planner_node"], signal.SIGKILL)
    code = run.finish(60.0)
    assert code == 1, run.text
    assert "planner_node exited unexpectedly" in run.text, run.text
    assert not _gone(pids), run.text


def test_node_refusing_to_start_makes_the_stack_fail(tmp_path: Path, models: Path) -> None:
    run = StackRun(tmp_path, models, DOMAINS["startup"], "--episodes", "2",
                   "--set", "policy_pi1_rbinit.checkpoint=/nonexistent/pi1_rbinit")
    code = run.finish(200.0)
    assert code == 1, run.text
    # Started with activate_on_start false, the node stays up, unconfigured, and the
    # launcher's configure fails with its log's reason.
    assert re.search(r"/policy_pi1_rbinit: configure failed; the node is unconfigured",
                     run.text), \
        run.text
    assert "not found" in run.text, run.text
    assert not _gone(run.node_pids()), run.text


def test_recording_with_bags(tmp_path: Path, models: Path) -> None:
    """With --bags the recorder (another package of this project, optional) joins the stack and
    writes one file per episode; without an installed recorder the stack says so and runs."""
    bags = tmp_path / "bags"
    run = StackRun(tmp_path, models, DOMAINS["record"], "--episodes", "2", "--bags", str(bags),
                   "--quiet")
    code = run.finish(300.0)
    assert code == 0, run.text
    pids = run.node_pids()
    assert not _gone(pids)
    if recorder_available():
        assert "recorder_node" in pids
        files = sorted(bags.glob("*.mcap"))
        assert len(files) == 2, (files, run.text)     # one per episode
    else:
        assert "recorder_node" not in pids
        assert "no recorder_node installed" in run.text
