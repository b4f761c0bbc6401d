"""Starting and stopping the stack's nodes as separate OS processes (no rclpy here).

Each node runs as ``sys.executable -m <module> --ros-args ...`` in its own session (so a Ctrl-C
at the terminal reaches only the launcher, which then stops each node once), with its output in
``<log_dir>/<node>.log`` and its ROS log under ``<log_dir>/ros``. Stopping is SIGINT, then
SIGKILL after a deadline (measured with these wheels: SIGINT'ed nodes leave the graph in
milliseconds; a SIGKILLed one lingers 20 s).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .runtime_env import limit_threads, prepare_environment

NODE_MODULES = {
    "sim_node": "sim_node.main",
    "policy_node": "policy_nodes.main",
    "planner_node": "planner_node.main",
    "recorder_node": "recorder_node.main",
    "viewer_node": "viewer_node.main",
}


def node_environment(domain_id: int | None = None, log_dir: Path | None = None,
                     base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of a child node: the caller's, localhost discovery and the ament index
    by default, the given domain, ROS logs under ``log_dir/ros``."""
    env = dict(os.environ if base is None else base)
    prepare_environment(env)
    limit_threads(env)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    if log_dir is not None:
        env["ROS_LOG_DIR"] = str(log_dir / "ros")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def ros_value(value: object) -> str:
    """A parameter value as ``-p name:=value`` wants it (YAML syntax)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value if value else "''"
    if isinstance(value, list | tuple):
        # A YAML flow sequence; strings double-quoted ("pi1:contingency" holds a colon).
        return "[" + ", ".join(json.dumps(v) if isinstance(v, str) else ros_value(v)
                               for v in value) + "]"
    return str(value)


@dataclass
class NodeProcess:
    """One node process of the stack."""

    name: str
    argv: list[str]
    log_path: Path
    popen: subprocess.Popen[bytes] | None = None
    stopping: bool = field(default=False)

    def start(self, env: Mapping[str, str], cwd: Path | None = None) -> NodeProcess:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "ab") as log:
            self.popen = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=log,
                                          stderr=subprocess.STDOUT, env=dict(env), cwd=cwd,
                                          start_new_session=True)
        return self

    @property
    def pid(self) -> int:
        assert self.popen is not None
        return self.popen.pid

    def poll(self) -> int | None:
        return None if self.popen is None else self.popen.poll()

    @property
    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def signal(self, sig: int) -> None:
        if self.running:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def log_tail(self, lines: int = 20) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


def node_process(executable: str, node_name: str, log_dir: Path,
                 params_files: Sequence[Path] = (),
                 params: Mapping[str, object] | None = None,
                 extra_args: Sequence[str] = ()) -> NodeProcess:
    """A node process (not started): ``python -m <module> --ros-args -r __node:=<name>
    --params-file F... -p <name>:k:=v...``: the ``-p`` values win over the files."""
    argv = [sys.executable, "-m", NODE_MODULES[executable], *extra_args, "--ros-args",
            "-r", f"__node:={node_name}"]
    for f in params_files:
        argv += ["--params-file", str(f)]
    for k, v in (params or {}).items():
        # Node-qualified: a plain -p is a "/**" value, which loses to the file's node section
        # whatever the order on the command line.
        argv += ["-p", f"{node_name}:{k}:={ros_value(v)}"]
    return NodeProcess(node_name, argv, log_dir / f"{node_name}.log")


def stop_popen(p: subprocess.Popen[bytes], deadline_s: float = 10.0) -> int:
    """SIGINT one process, SIGKILL it if still running after ``deadline_s``; its exit code."""
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=deadline_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    return p.returncode


def stop_processes(procs: Iterable[NodeProcess], deadline_s: float = 10.0) -> dict[str, int]:
    """SIGINT every running process, wait up to ``deadline_s`` for all, SIGKILL the rest.
    Returns each process's exit code (negative: killed by that signal)."""
    procs = list(procs)
    for p in procs:
        p.stopping = True
        p.signal(signal.SIGINT)
    end = time.monotonic() + deadline_s
    for p in procs:
        if p.popen is None:
            continue
        try:
            p.popen.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.signal(signal.SIGKILL)
            p.popen.wait()
    return {p.name: p.popen.returncode for p in procs if p.popen is not None}
