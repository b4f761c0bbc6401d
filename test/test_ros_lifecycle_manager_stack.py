"""``contingency-stack --no-activate``: the managed nodes wait unconfigured, the launcher prints
the ``ros2 lifecycle set`` commands that bring them up and starts no episode; once they are
brought up, in the printed order (here by ``LifecycleManager``, as a user's commands would), it
runs its episodes and exits 0. Real node processes over DDS."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from contingency_ros.cli.stack import lifecycle_commands
from contingency_ros.ros.lifecycle_manager import TRANSITIONS, LifecycleManager
from contingency_ros.ros.processes import node_environment
from contingency_testing.stack import Probe, stack_checkpoints, write_checkpoints

DOMAIN = 173
NODES = ["sim_node", "policy_pi_star", "policy_pi1_rbinit", "policy_pi2_rbinit", "planner_node"]


def test_lifecycle_commands_bring_up_in_order() -> None:
    assert lifecycle_commands(["sim_node", "planner_node"]) == [
        "ros2 lifecycle set /sim_node configure", "ros2 lifecycle set /planner_node configure",
        "ros2 lifecycle set /sim_node activate", "ros2 lifecycle set /planner_node activate"]


def test_no_activate_waits_for_the_transitions(tmp_path: Path) -> None:
    models = write_checkpoints(tmp_path / "models", stack_checkpoints())
    env = node_environment(DOMAIN, tmp_path / "logs")
    proc = subprocess.Popen(
        [sys.executable, "-m", "contingency_ros.cli.stack", "--models", str(models),
         "--domain-id", str(DOMAIN), "--log-dir", str(tmp_path / "logs"), "--episodes", "2",
         "--startup-timeout", "150", "--no-activate"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        start_new_session=True)
    lines: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        lines.extend(line.rstrip("\n") for line in proc.stdout)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    probe = Probe(DOMAIN)
    manager = LifecycleManager(probe.context)
    try:
        printed = "\n".join(f"  {c}" for c in lifecycle_commands(NODES))
        end = time.monotonic() + 60.0
        while printed not in "\n".join(lines) and time.monotonic() < end:
            time.sleep(0.1)
        assert printed in "\n".join(lines), "\n".join(lines)
        for node in NODES:
            assert manager.get_state(node, 60.0) == "unconfigured", "\n".join(lines)
        assert not probe.wait(lambda: probe.monitor.decision_count > 0, 2.0)
        # The printed commands, in their order.
        for command in lifecycle_commands(NODES):
            m = re.fullmatch(r"ros2 lifecycle set /(\S+) (\S+)", command)
            assert m is not None and m.group(2) in TRANSITIONS, command
            node, transition = m.groups()
            manager.change_state(node, transition, 60.0)
        code = proc.wait(timeout=150.0)
        reader.join(timeout=5.0)
        text = "\n".join(lines)
        assert code == 0, text
        assert re.search(r"^graph up; policies pi_star, pi1_rbinit, pi2_rbinit; running 2 "
                         r"episodes", text, re.MULTILINE), text
        assert re.search(r"^2 episodes: success rate", text, re.MULTILINE), text
    finally:
        manager.close()
        probe.close()
        if proc.poll() is None:      # Ctrl-C: the launcher stops its nodes
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
