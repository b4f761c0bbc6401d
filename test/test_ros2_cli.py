"""The package under the real ROS 2 command-line tools: ``ros2 pkg``, ``ros2 run``, ``ros2 launch``,
``ros2 topic echo``, ``ros2 param set``, ``ros2 service call``, ``ros2 lifecycle``.

Where the tools come from: a ROS 2 install when ``ros2`` is on PATH with ROS_DISTRO set (the
package must then be in it: colcon build and source the install); otherwise the kit in
``shared/ros2-tools`` beside the repository or an ancestor of it (or ``$ROS2_TOOLS_KIT``),
installed into a test venv together with a non-editable install of this package by
``scripts/install.sh``, as a user installs it (so ``share/contingency_ros`` and
``lib/contingency_ros/`` exist). The venv is kept in ``.venv/ros2cli-test-venv`` and
rebuilt when what goes into it changes (about a minute; seconds to refresh the package).
Otherwise every test here is skipped, with the reason.

Every command runs without an activated venv: an environment holding only AMENT_PREFIX_PATH,
the ROS_ variables, HOME and a PATH without any venv's bin (``python3`` there is another
Python), as a user's shell after a colcon install has. Each test has its own ROS_DOMAIN_ID
(181-189), localhost discovery and a temporary ROS_LOG_DIR; every process is started in its own
session, stopped by SIGINT to its process group (a terminal's Ctrl-C) and SIGKILLed after a
deadline, and its session is checked empty.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
def _find_kit() -> Path:
    """``ROS2_TOOLS_KIT`` if set, else the first ``shared/ros2-tools`` beside the repository
    or one of its ancestors (a clone elsewhere on the machine still finds the workplace's)."""
    if os.environ.get("ROS2_TOOLS_KIT"):
        return Path(os.environ["ROS2_TOOLS_KIT"]) / "install.sh"
    for parent in REPO.parents:
        candidate = parent / "shared" / "ros2-tools" / "install.sh"
        if candidate.is_file():
            return candidate
    return REPO.parent / "shared" / "ros2-tools" / "install.sh"


KIT_INSTALL = _find_kit()
TEST_VENV = REPO / ".venv" / "ros2cli-test-venv"
DOMAINS = {"pkg": 181, "run": 182, "launch_done": 183, "launch_ctrl_c": 184, "launch_bad": 185,
           "launch_early_ctrl_c": 186, "lifecycle": 187, "launch_unconfigured": 188}
NODES = ("sim_node", "policy_node", "planner_node", "recorder_node", "stack_summary", "viewer_node")
# What goes into the test venv: a change to any of these reinstalls the package.
INSTALLED = ("setup.py", "setup.cfg", "package.xml", "LICENSE", "NOTICE", "resource", "launch",
             "config", "models",
             "scripts/nodes", "scripts/ros2_executable", "scripts/install.sh",
             "scripts/build_msgs.sh", "contingency_msgs", "interfaces", "contingency_ros",
             "sim_node", "policy_nodes", "planner_node", "recorder_node", "viewer_node")
STOP_DEADLINE_S = 15.0


# ----------------------------------------------------------------------------- the tools
@dataclass(frozen=True)
class Tools:
    ros2: str               # the ros2 executable
    prefix: Path            # where contingency_ros is installed (share/, lib/)
    base_env: dict[str, str]
    source: str             # what they are, for messages
    venv: bool              # the kit in a venv (not a ROS 2 install)

    def env(self, domain: int, log_dir: Path) -> dict[str, str]:
        env = dict(self.base_env)
        env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                   ROS_LOG_DIR=str(log_dir), PYTHONUNBUFFERED="1")
        return env

    @property
    def share(self) -> Path:
        return self.prefix / "share" / "contingency_ros"


def _is_venv_dir(d: str) -> bool:
    return bool(d) and (Path(d).parent / "pyvenv.cfg").exists()


def _path_without_venvs() -> str:
    return os.pathsep.join(d for d in os.environ.get("PATH", "").split(os.pathsep)
                           if d and not _is_venv_dir(d))


def _child_env_base() -> dict[str, str]:
    """This process's environment without what its venv put there. The ROS wheels' bootstrap
    (``ros_wheels_bootstrapper``) re-executes Python once with its own prefix's ``ros_*.libs``
    on LD_LIBRARY_PATH and sets _ROS_WHEELS_BOOTSTRAP_COMPLETE; a child that inherited both
    from another venv would skip its own bootstrap and load that venv's libraries."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("_ROS_WHEELS_BOOTSTRAP_COMPLETE", "VIRTUAL_ENV", "PYTHONHOME")}
    env["PATH"] = _path_without_venvs()
    ld = [d for d in env.get("LD_LIBRARY_PATH", "").split(os.pathsep)
          if d and not _is_venv_dir(d) and f"site-packages{os.sep}ros_" not in d]
    if ld:
        env["LD_LIBRARY_PATH"] = os.pathsep.join(ld)
    else:
        env.pop("LD_LIBRARY_PATH", None)
    return env


def _inputs_key() -> str:
    """A digest of everything the test venv is built from."""
    h = hashlib.sha256()
    h.update(f"{sys.version} {sys.base_prefix}\n".encode())
    kit = KIT_INSTALL.parent
    for f in sorted([KIT_INSTALL, kit / "requirements-pypi.txt", *(kit / "wheels").glob("*")]):
        h.update(f"{f.name} {f.stat().st_size}\n".encode())
    h.update(KIT_INSTALL.read_bytes())
    for item in INSTALLED:
        root = REPO / item
        files = [root] if root.is_file() else sorted(
            p for p in root.rglob("*")
            if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc")
        for f in files:
            h.update(f"{f.relative_to(REPO)}\n".encode())
            h.update(hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()[:16]


def _run_setup(argv: Sequence[str], env: Mapping[str, str], what: str, timeout_s: float) -> None:
    try:
        out = subprocess.run(argv, env=dict(env), stdin=subprocess.DEVNULL,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{what} took over {timeout_s:g} s") from None
    assert out.returncode == 0, f"{what} failed ({out.returncode}):\n{out.stdout[-4000:]}"


def _install(env: Mapping[str, str], fresh: bool) -> None:
    (TEST_VENV / ".ros2cli-test-inputs").unlink(missing_ok=True)
    if fresh:
        shutil.rmtree(TEST_VENV, ignore_errors=True)
        _run_setup([sys.executable, "-m", "venv", str(TEST_VENV)], env, "python -m venv", 60.0)
    _run_setup(["bash", str(REPO / "scripts" / "install.sh"), str(TEST_VENV)], env,
               "scripts/install.sh", 200.0)
    _run_setup(["bash", str(KIT_INSTALL), str(TEST_VENV)], env, str(KIT_INSTALL), 60.0)


def _kit_venv() -> Tools:
    env = _child_env_base()
    env.pop("AMENT_PREFIX_PATH", None)
    TEST_VENV.parent.mkdir(parents=True, exist_ok=True)
    stamp = TEST_VENV / ".ros2cli-test-inputs"
    with open(TEST_VENV.parent / "ros2cli-test-venv.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)    # another pytest run may be building it
        key = _inputs_key()
        if not (stamp.is_file() and stamp.read_text().strip() == key):
            t0 = time.monotonic()
            try:
                _install(env, fresh=not (TEST_VENV / "bin" / "python").exists())
            except AssertionError:
                # A venv left broken (an interrupted run, another Python): once from scratch.
                _install(env, fresh=True)
            stamp.write_text(key + "\n")
            print(f"\ntest venv {TEST_VENV} (re)built in {time.monotonic() - t0:.0f} s")
    base = {k: os.environ[k] for k in ("HOME", "LANG", "LC_ALL", "TMPDIR", "USER")
            if k in os.environ}
    base.update(PATH=_path_without_venvs(), AMENT_PREFIX_PATH=str(TEST_VENV))
    return Tools(str(TEST_VENV / "bin" / "ros2"), TEST_VENV, base,
                 f"the kit {KIT_INSTALL.parent} in {TEST_VENV}", venv=True)


def _ros_install() -> Tools:
    ros2 = shutil.which("ros2")
    assert ros2 is not None
    env = _child_env_base()
    out = subprocess.run([ros2, "pkg", "prefix", "contingency_ros"], env=env, text=True,
                         capture_output=True, timeout=60, check=False)
    if out.returncode != 0:
        pytest.skip(f"a ROS 2 install ({os.environ['ROS_DISTRO']}) is on PATH, but contingency_ros "
                    "is not in it: build it with colcon and source the install "
                    f"({out.stdout.strip()} {out.stderr.strip()})")
    return Tools(ros2, Path(out.stdout.strip()), env,
                 f"the ROS 2 {os.environ['ROS_DISTRO']} install ({ros2})", venv=False)


@pytest.fixture(scope="session")
def tools() -> Tools:
    if shutil.which("ros2") and os.environ.get("ROS_DISTRO"):
        found = _ros_install()
    elif KIT_INSTALL.is_file():
        found = _kit_venv()
    else:
        reason = (f"no ROS 2 tools: no ros2 on PATH with ROS_DISTRO set, and no kit at "
                  f"{KIT_INSTALL}")
        print(reason)
        pytest.skip(reason)
    print(f"\nros2 from {found.source}")
    return found


# ----------------------------------------------------------------------------- processes
def _reset_sigint() -> None:
    # Started from a non-interactive shell with `&`, this process (and so each child) may have
    # SIGINT ignored (a shell without job control ignores it in background commands, and an
    # ignored signal stays ignored across exec), and `ros2 launch` would then never see it.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def session_processes(sid: int) -> list[str]:
    """'pid args' of every live (not zombie) process of session ``sid``."""
    out: list[str] = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, IndexError):
            continue
        if fields[0] != "Z" and int(fields[3]) == sid:
            out.append(f"{stat.parent.name} {cmdline.strip()}")
    return out


class Proc:
    """A command in its own session, its output in a file."""

    def __init__(self, argv: Sequence[str], env: Mapping[str, str], log: Path,
                 cwd: Path | None = None, per_test: bool = True) -> None:
        self.argv = list(argv)
        self.log = log
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "wb") as out:
            self.popen = subprocess.Popen(self.argv, env=dict(env), cwd=cwd,
                                          stdin=subprocess.DEVNULL, stdout=out,
                                          stderr=subprocess.STDOUT, start_new_session=True,
                                          preexec_fn=_reset_sigint)
        if per_test:
            _STARTED.append(self)

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match[str] | None:
        end = time.monotonic() + timeout_s
        while True:
            m = re.search(pattern, self.text, re.MULTILINE)
            if m or time.monotonic() > end or self.popen.poll() is not None:
                return m or re.search(pattern, self.text, re.MULTILINE)
            time.sleep(0.05)

    def wait(self, timeout_s: float) -> int:
        try:
            return self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"{' '.join(self.argv)} did not finish within {timeout_s:g} "
                                 f"s:\n{self.text[-6000:]}") from None

    def interrupt(self, deadline_s: float = STOP_DEADLINE_S) -> int:
        """Ctrl-C: SIGINT to the process group; SIGKILL after ``deadline_s``."""
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.pid, signal.SIGINT)
        try:
            return self.popen.wait(timeout=deadline_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"{' '.join(self.argv)} still running {deadline_s:g} s after "
                                 f"SIGINT:\n{self.text[-6000:]}") from None

    def leftovers(self, timeout_s: float = 5.0) -> list[str]:
        end = time.monotonic() + timeout_s
        while (left := session_processes(self.pid)) and time.monotonic() < end:
            time.sleep(0.05)
        return left

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pid, signal.SIGKILL)
        self.popen.wait()


_STARTED: list[Proc] = []


@pytest.fixture(autouse=True)
def _kill_leftovers() -> Iterator[None]:
    """A failed test leaves nothing running (the `ros2 run` stack stops in its fixture)."""
    yield
    while _STARTED:
        _STARTED.pop().kill()


def ros2(tools: Tools, env: Mapping[str, str], *args: str, timeout_s: float = 60.0,
         ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([tools.ros2, *args], env=dict(env), stdin=subprocess.DEVNULL,
                          capture_output=True, text=True, timeout=timeout_s, check=False,
                          start_new_session=True, preexec_fn=_reset_sigint)


# Seconds a --no-daemon verb waits for the graph. The CLI's defaults (0.5 s of discovery, a 1 s
# wait for the node) are often too short while the lockstep stack keeps both cores busy: the
# node is up, but its discovery data has not reached the new CLI participant yet.
LOOKUP_S = "5"


def ros2_retrying(tools: Tools, env: Mapping[str, str], *args: str, until: str,
                  tries: int = 6) -> subprocess.CompletedProcess[str]:
    """A ros2 verb that looks the node up in the graph: ``--no-daemon`` discovery may not have
    found it yet on the first try ('Node not found')."""
    for _ in range(tries):
        out = ros2(tools, env, *args)
        if re.search(until, out.stdout + out.stderr):
            return out
        time.sleep(0.5)
    return out


def _weights_digest(checkpoint: Path) -> str:
    """The digest a checkpoint's weights are published and planned with (its metadata's)."""
    return str(json.loads(checkpoint.with_suffix(".json").read_text())["weights_sha256"])


# ----------------------------------------------------------------------------- ros2 pkg
def test_pkg_executables(tools: Tools, tmp_path: Path) -> None:
    env = tools.env(DOMAINS["pkg"], tmp_path / "ros")
    out = ros2(tools, env, "pkg", "executables", "contingency_ros")
    assert out.returncode == 0, out.stdout + out.stderr
    assert sorted(out.stdout.split("\n")[:-1]) == [f"contingency_ros {n}" for n in sorted(NODES)]
    prefix = ros2(tools, env, "pkg", "prefix", "contingency_ros")
    assert Path(prefix.stdout.strip()).resolve() == tools.prefix.resolve()
    for rel in ("launch/contingency.launch.py", "config/stack.yaml", "models/pi_star.json"):
        assert (tools.share / rel).is_file(), rel


# ----------------------------------------------------------------------------- ros2 run
class RunStack:
    """sim_node (autostart false), policy_pi_star, policy_pi1_rbinit, planner_node and
    recorder_node, each started with `ros2 run` as docs/runtime.md says, and a probe in this
    process."""

    NAMES = ("sim_node", "policy_pi_star", "policy_pi1_rbinit", "planner_node", "recorder_node")

    def __init__(self, tools: Tools, tmp: Path) -> None:
        from contingency_testing.stack import Probe

        self.tools, self.tmp = tools, tmp
        self.env = tools.env(DOMAINS["run"], tmp / "ros")
        params = str(tools.share / "config" / "stack.yaml")
        self.bags = tmp / "bags"
        runs = {
            "sim_node": ["sim_node", "--ros-args", "--params-file", params,
                         "-p", "sim_node:autostart:=false"],
            "policy_pi_star": ["policy_node", "--ros-args", "--params-file", params,
                               "-r", "__node:=policy_pi_star"],
            "policy_pi1_rbinit": ["policy_node", "--ros-args", "--params-file", params,
                                  "-r", "__node:=policy_pi1_rbinit"],
            "planner_node": ["planner_node", "--ros-args", "--params-file", params],
            "recorder_node": ["recorder_node", "--ros-args", "--params-file", params,
                              "-p", f"recorder_node:output_dir:={self.bags}"],
        }
        self.procs: dict[str, Proc] = {}
        for name, args in runs.items():
            self.procs[name] = Proc([tools.ros2, "run", "contingency_ros", *args], self.env,
                                    tmp / f"{name}.log", cwd=tmp, per_test=False)
        self.probe = Probe(DOMAINS["run"], name="ros2_cli_probe")
        self.codes: dict[str, int] | None = None

    def check(self) -> None:
        for name, p in self.procs.items():
            if p.popen.poll() is not None:
                raise AssertionError(f"`ros2 run` of {name} exited ({p.popen.poll()}):\n"
                                     f"{p.text[-4000:]}")

    def logs(self) -> str:
        return "\n".join(f"--- {n}:\n{p.text[-1500:]}" for n, p in self.procs.items())

    def wait_usable(self) -> None:
        m = self.probe.monitor
        assert self.probe.wait(lambda: m.usable_policies() == ["pi_star", "pi1_rbinit"], 90.0,
                               self.check), (m.policies, self.logs())

    def ensure_driving(self) -> None:
        """Episodes running (test_ros2_service_call_starts_the_sim starts them with the CLI;
        run alone, a test here starts them through the probe)."""
        m = self.probe.monitor
        if m.decision_count == 0:
            self.wait_usable()
            m.call_start()
        assert self.probe.wait(lambda: m.decision_count > 0, 30.0, self.check), self.logs()

    def stop(self) -> dict[str, int]:
        if self.codes is None:
            self.probe.close()
            for p in self.procs.values():
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGINT)
            self.codes = {}
            for name, p in self.procs.items():
                try:
                    self.codes[name] = p.popen.wait(timeout=STOP_DEADLINE_S)
                except subprocess.TimeoutExpired:
                    p.kill()
                    self.codes[name] = p.popen.returncode
        return self.codes


@pytest.fixture(scope="module")
def run_stack(tools: Tools, tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunStack]:
    stack = RunStack(tools, tmp_path_factory.mktemp("ros2_run"))
    try:
        yield stack
    finally:
        stack.stop()
        for p in stack.procs.values():
            if session_processes(p.pid):
                p.kill()


def test_ros2_run_each_node_without_a_venv(run_stack: RunStack) -> None:
    m = run_stack.probe.monitor

    def on_graph() -> bool:
        return set(RunStack.NAMES) <= {n for n, _ in m.get_node_names_and_namespaces()}

    assert run_stack.probe.wait(on_graph, 90.0, run_stack.check), (
        f"on the graph: {sorted(n for n, _ in m.get_node_names_and_namespaces())}\n"
        f"{run_stack.logs()}")
    if run_stack.tools.venv:
        # Each node runs with the venv's Python although PATH's python3 is another one: the
        # lib/contingency_ros script re-executed itself with <prefix>/bin/python3.
        assert not any(_is_venv_dir(d) for d in run_stack.env["PATH"].split(os.pathsep))
        python = str(run_stack.tools.prefix / "bin" / "python3")
        for name, p in run_stack.procs.items():
            children = [ln for ln in session_processes(p.pid) if str(p.pid) != ln.split()[0]]
            assert any(ln.split()[1] == python for ln in children), (name, children)


def test_ros2_service_call_starts_the_sim(run_stack: RunStack) -> None:
    m = run_stack.probe.monitor
    # autostart is false: nothing runs before the call, even with the policies usable.
    run_stack.wait_usable()
    run_stack.probe.wait(lambda: False, 0.5, run_stack.check)
    assert m.decision_count == 0 and not m.episodes
    out = ros2(run_stack.tools, run_stack.env, "service", "call", "/sim/start",
               "std_srvs/srv/Trigger")
    assert out.returncode == 0 and "success=True" in out.stdout, out.stdout + out.stderr
    assert run_stack.probe.wait(lambda: m.decision_count >= 20, 30.0, run_stack.check), (
        run_stack.logs())
    again = ros2(run_stack.tools, run_stack.env, "service", "call", "/sim/start",
                 "std_srvs/srv/Trigger")
    assert "success=False" in again.stdout, again.stdout + again.stderr


# topic, type, durability, a check of the decoded message
ECHOES: list[tuple[str, str, bool, Any]] = [
    ("/sim/scene", "contingency_msgs/msg/PerceivedScene", False,
     lambda d: d["header"]["frame_id"] == "map" and d["ego_speed_mps"] >= 0.0
     and isinstance(d["targets"], list) and d["decision"] >= 0),
    ("/planner/decision", "contingency_msgs/msg/PlannerDecision", False,
     lambda d: re.fullmatch(r"e\d+/d\d+", d["header"]["frame_id"]) is not None
     and d["source"] in ("policy_node", "mirror") and d["chosen"] in ("pi_star", "pi1_rbinit")
     and [p["name"] for p in d["policies"]] == ["pi_star", "pi1_rbinit"]
     and all(0.0 <= t["p_aggressive"] <= 1.0 for t in d["targets"])),
    ("/sim/ground_truth", "contingency_msgs/msg/GroundTruth", True,
     lambda d: d["seed"] == 0 and all(t["behaviour"] in (0, 1) for t in d["targets"])),
    ("/sim/episode", "contingency_msgs/msg/EpisodeEvent", True,
     lambda d: d["event"] in ("start", "end") and d["seed"] == 0),
    ("/planner/policies", "contingency_msgs/msg/PlannerPolicies", True,
     lambda d: d["usable"] == ["pi_star", "pi1_rbinit"]
     and {p["state"] for p in d["policies"]} == {"usable"}),
    ("/policy/pi1_rbinit/description", "contingency_msgs/msg/PolicyDescription", True,
     lambda d: d["name"] == "pi1_rbinit" and d["role"] == "contingency"
     and json.loads(d["metadata_json"])["weights_sha256"] == d["weights_sha256"]),
    ("/planner/command", "geometry_msgs/msg/AccelStamped", False,
     lambda d: re.fullmatch(r"e\d+/d\d+", d["header"]["frame_id"]) is not None),
    ("/policy/pi1_rbinit/action", "contingency_msgs/msg/PolicyAction", False,
     lambda d: len(d["q_values"]) == 6 and 0 <= d["action"] < 6
     and re.fullmatch(r"[0-9a-f]{64}", d["weights_sha256"]) is not None),
    ("/sim/observation", "std_msgs/msg/Float32MultiArray", False,
     lambda d: len(d["data"]) > 0 and re.fullmatch(r"e\d+/d\d+", d["layout"]["dim"][0]["label"])
     is not None),
    ("/sim/ego_odom", "nav_msgs/msg/Odometry", False,
     lambda d: d["child_frame_id"] == "ego"),
    ("/clock", "rosgraph_msgs/msg/Clock", False, lambda d: d["clock"]["sec"] >= 1),
]


ECHO_BATCH = 4     # echo processes at a time: eleven at once on two cores starve each other


def test_ros2_topic_echo_decodes_the_topics(run_stack: RunStack) -> None:
    run_stack.ensure_driving()
    failures = []
    for first in range(0, len(ECHOES), ECHO_BATCH):
        batch = ECHOES[first:first + ECHO_BATCH]
        procs = {}
        for topic, msg_type, latched, _ in batch:
            # The type given and --no-daemon: no lookup in a graph still being discovered.
            qos = ["--qos-durability", "transient_local", "--qos-reliability", "reliable"] \
                if latched else []
            procs[topic] = Proc([run_stack.tools.ros2, "topic", "echo", "--once", "--no-daemon",
                                 "-f", "--no-lost-messages", *qos, topic, msg_type],
                                run_stack.env,
                                run_stack.tmp / "echo" / f"{topic.strip('/')}.log")
        for topic, _, _, check in batch:
            p = procs[topic]
            code = p.wait(60.0)
            text = p.text
            try:
                doc = next(d for d in yaml.safe_load_all(text) if isinstance(d, dict))
                ok = code == 0 and bool(check(doc))
            except (StopIteration, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
                ok, text = False, f"{exc!r}\n{text}"
            if not ok:
                failures.append(f"{topic} (exit {code}):\n{text[:3000]}")
    assert not failures, "\n".join(failures)


MANAGED = ("sim_node", "policy_node", "planner_node")     # the lifecycle nodes' executables
LIFECYCLE_SERVICES = {"change_state": "ChangeState", "get_state": "GetState",
                      "get_available_states": "GetAvailableStates",
                      "get_available_transitions": "GetAvailableTransitions",
                      "get_transition_graph": "GetAvailableTransitions"}
LIFECYCLE_ENDPOINTS = ("/transition_event", *(f"/{srv}" for srv in LIFECYCLE_SERVICES))


def _node_info(text: str) -> dict[str, dict[str, str]]:
    """``ros2 node info`` output: section ("Subscribers", "Publishers", "Service Servers",
    ...) -> {name: type}."""
    out: dict[str, dict[str, str]] = {}
    section = None
    for line in text.splitlines():
        if re.fullmatch(r"  [A-Z][A-Za-z ]+:", line):
            section = line.strip()[:-1]
            out[section] = {}
        elif section is not None and line.startswith("    ") and ": " in line:
            name, _, type_name = line.strip().partition(": ")
            out[section][name] = type_name
    return out


def test_ros2_node_info_shows_the_documented_endpoints(run_stack: RunStack) -> None:
    """Each node's publishers, subscriptions and services are those docs/runtime.md's topic
    table gives it (publisher and subscribers columns), with the documented types: nothing
    missing, and no endpoint on a table topic that the table does not name."""
    from builders import runtime_topic_table

    run_stack.ensure_driving()
    table = runtime_topic_table()
    policies = {"policy_pi_star": "pi_star", "policy_pi1_rbinit": "pi1_rbinit"}
    executable = {"sim_node": "sim_node", "planner_node": "planner_node",
                  "recorder_node": "recorder_node", **dict.fromkeys(policies, "policy_node")}

    def expand(topic: str, node: str) -> list[str]:
        if "<name>" not in topic:
            return [topic]
        names = [policies[node]] if node in policies and executable[node] == "policy_node" \
            else list(policies.values())
        return [topic.replace("<name>", n) for n in names]

    def expected(node: str) -> dict[str, dict[str, str]]:
        want: dict[str, dict[str, str]] = {"Publishers": {}, "Subscribers": {},
                                           "Service Servers": {}}
        for topic, row in table.items():
            for column, section in (("publishers", "Service Servers" if row["service"]
                                     else "Publishers"), ("subscribers", "Subscribers")):
                if row["service"] and column == "subscribers":
                    continue        # clients: stack_summary only
                if executable[node] in row[column]:   # type: ignore[operator]
                    for name in expand(topic, node):
                        want[section][name] = str(row["type"])
        return want

    every = {name for node in executable for topic in table for name in expand(topic, node)}
    failures = []
    for node in executable:
        want = expected(node)
        # The standard lifecycle endpoints of a managed node (docs/runtime.md says every one
        # has them) are not in the table: they are checked apart from it.
        lifecycle = ({"Publishers": {f"/{node}/transition_event":
                                     "lifecycle_msgs/msg/TransitionEvent"},
                      "Service Servers": {f"/{node}/{srv}": f"lifecycle_msgs/srv/{typ}"
                                          for srv, typ in LIFECYCLE_SERVICES.items()}}
                     if executable[node] in MANAGED else {})
        for _ in range(10):         # --no-daemon: discovery may not be complete at once
            out = ros2(run_stack.tools, run_stack.env, "node", "info", "--no-daemon",
                       "--spin-time", LOOKUP_S, f"/{node}")
            shown = _node_info(out.stdout)
            got = {section: {n: t for n, t in shown.get(section, {}).items() if n in every}
                   for section in want}
            shown_lifecycle = {section: {n: t for n, t in shown.get(section, {}).items()
                                         if n.endswith(LIFECYCLE_ENDPOINTS)}
                               for section in ("Publishers", "Service Servers")}
            wanted_lifecycle = {section: lifecycle.get(section, {})
                                for section in ("Publishers", "Service Servers")}
            if got == want and shown_lifecycle == wanted_lifecycle:
                break
            time.sleep(0.5)
        if got != want or shown_lifecycle != wanted_lifecycle:
            failures.append(f"/{node}: documented {want}\nshown (table topics) {got}\n"
                            f"lifecycle endpoints {wanted_lifecycle}, shown {shown_lifecycle}\n"
                            f"{out.stdout}{out.stderr}")
    assert not failures, "\n\n".join(failures)


def test_ros2_param_set_swaps_a_checkpoint_while_driving(run_stack: RunStack) -> None:
    m = run_stack.probe.monitor
    run_stack.ensure_driving()
    tools, env = run_stack.tools, run_stack.env
    old = _weights_digest(tools.share / "models" / "pi1_rbinit")
    new = _weights_digest(tools.share / "models" / "pi1")
    assert old != new

    def pi1_rbinit_digests() -> set[str]:
        return {p["weights_sha256"] for _, d in list(m.decisions)[-20:]
                for p in d.get("policies", []) if p.get("name") == "pi1_rbinit"}

    assert run_stack.probe.wait(lambda: pi1_rbinit_digests() == {old}, 30.0,
                                run_stack.check), pi1_rbinit_digests()
    out = ros2_retrying(tools, env, "param", "set", "--no-daemon", "--timeout", LOOKUP_S,
                        "/policy_pi1_rbinit", "checkpoint",
                        "models/pi1", until="Set parameter|failed")
    assert "Set parameter successful" in out.stdout, out.stdout + out.stderr
    # The planner mirrors the new weights and keeps driving with them.
    assert run_stack.probe.wait(lambda: pi1_rbinit_digests() == {new}, 30.0,
                                run_stack.check), (pi1_rbinit_digests(), run_stack.logs())
    count = m.decision_count

    bad = ros2_retrying(tools, env, "param", "set", "--no-daemon", "--timeout", LOOKUP_S,
                        "/policy_pi1_rbinit", "checkpoint",
                        str(run_stack.tmp / "no_such_policy"), until="Set parameter|failed")
    said = bad.stdout + bad.stderr
    assert re.search(r"Setting parameter failed: checkpoint '.*no_such_policy' not found", said), (
        said)
    run_stack.check()                  # the refusal left the node running
    got = ros2_retrying(tools, env, "param", "get", "--no-daemon", "--timeout", LOOKUP_S,
                        "/policy_pi1_rbinit", "checkpoint",
                        until="String value", tries=20)
    assert "String value is: models/pi1" in got.stdout, (got.stdout + got.stderr,
                                                         run_stack.logs())
    # The refused file changed nothing: pi1_rbinit still serves the new weights, and the
    # stack drives.
    assert run_stack.probe.wait(lambda: m.decision_count >= count + 20, 30.0, run_stack.check)
    assert pi1_rbinit_digests() == {new}


def test_ros2_run_nodes_stop_on_ctrl_c(run_stack: RunStack) -> None:
    codes = run_stack.stop()
    assert codes == dict.fromkeys(RunStack.NAMES, 0), (codes, run_stack.logs())
    left = {n: p.leftovers() for n, p in run_stack.procs.items()}
    assert not any(left.values()), left


# ----------------------------------------------------------------------------- ros2 lifecycle
def test_ros2_lifecycle_brings_the_nodes_up_and_down(tools: Tools, tmp_path: Path) -> None:
    """The managed nodes started with ``activate_on_start:=false`` (`ros2 run`) wait
    unconfigured; ``ros2 lifecycle nodes`` lists them, ``get`` says unconfigured, an invalid
    transition is refused, ``set`` configure then activate each brings them up and the episodes
    run (the sim's autostart); deactivating a policy node while driving makes the planner drop
    it."""
    from contingency_testing.stack import Probe

    env = tools.env(DOMAINS["lifecycle"], tmp_path / "ros")
    params = str(tools.share / "config" / "stack.yaml")
    names = ("sim_node", "policy_pi_star", "policy_pi1_rbinit", "planner_node")
    runs = {"sim_node": ["sim_node", "-p", "sim_node:min_usable_policies:=2"],
            "policy_pi_star": ["policy_node", "-r", "__node:=policy_pi_star"],
            "policy_pi1_rbinit": ["policy_node", "-r", "__node:=policy_pi1_rbinit"],
            "planner_node": ["planner_node"]}
    procs = {name: Proc([tools.ros2, "run", "contingency_ros", exe, "--ros-args",
                         "--params-file", params, *args, "-p", "activate_on_start:=false"],
                        env, tmp_path / f"{name}.log", cwd=tmp_path)
             for name, (exe, *args) in runs.items()}
    probe = Probe(DOMAINS["lifecycle"], name="ros2_lifecycle_probe")
    m = probe.monitor

    def check() -> None:
        for name, p in procs.items():
            assert p.popen.poll() is None, f"{name} exited ({p.popen.poll()}):\n{p.text[-3000:]}"

    def lifecycle(*args: str, until: str = ".") -> subprocess.CompletedProcess[str]:
        check()
        verb, rest = args[0], args[1:]
        return ros2_retrying(tools, env, "lifecycle", verb, "--no-daemon", "--spin-time",
                             LOOKUP_S, *rest, until=until, tries=10)

    def said(out: subprocess.CompletedProcess[str]) -> str:
        return out.stdout + out.stderr

    try:
        listed = lifecycle("nodes", until="(?s)" + ".*".join(sorted(f"/{n}\n" for n in names)))
        assert listed.stdout.split() == sorted(f"/{n}" for n in names), said(listed)
        for name in names:
            got = lifecycle("get", f"/{name}", until=r"\[\d\]")
            assert got.stdout == "unconfigured [1]\n", said(got)
        assert m.decision_count == 0 and not m.episodes

        # activate from unconfigured: the CLI refuses it, naming what the state offers (the
        # node's own change_state would answer success false); the state stays.
        bad = lifecycle("set", "/sim_node", "activate", until="transition|Transition")
        assert bad.returncode == 1, said(bad)
        assert bad.stderr == ("Unknown transition requested, available ones are:\n"
                              "- configure [1]\n- shutdown [5]\n"), said(bad)
        assert lifecycle("get", "/sim_node", until=r"\[\d\]").stdout == "unconfigured [1]\n"

        for transition in ("configure", "activate"):
            for name in names:
                out = lifecycle("set", f"/{name}", transition, until="Transitioning")
                assert out.stdout == "Transitioning successful\n", (name, transition, said(out))
        for name in names:
            got = lifecycle("get", f"/{name}", until=r"\[\d\]")
            assert got.stdout == "active [3]\n", (name, said(got))
        assert probe.wait(lambda: m.decision_count >= 20, 60.0, check), (
            "\n".join(p.text[-2000:] for p in procs.values()))

        # pi1_rbinit's node deactivated while driving: the planner marks pi1_rbinit inactive
        # at once and keeps driving with pi_star.
        out = lifecycle("set", "/policy_pi1_rbinit", "deactivate", until="Transitioning")
        assert out.stdout == "Transitioning successful\n", said(out)
        assert lifecycle("get", "/policy_pi1_rbinit", until=r"\[\d\]").stdout == "inactive [2]\n"

        def pi1_rbinit_state() -> str:
            listed = {p["name"]: p for p in (m.policies or {}).get("policies", [])}
            return str(listed.get("pi1_rbinit", {}).get("state", ""))

        assert probe.wait(lambda: m.usable_policies() == ["pi_star"]
                          and pi1_rbinit_state() == "inactive", 30.0, check), m.policies
        count = m.decision_count
        assert probe.wait(lambda: m.decision_count >= count + 20, 30.0, check)
        recent = [d for _, d in list(m.decisions)[-10:]]
        assert all(d.get("chosen") == "pi_star" for d in recent), recent
    finally:
        probe.close()
        codes = {name: p.interrupt() for name, p in procs.items()}
    assert codes == dict.fromkeys(names, 0), codes


# ----------------------------------------------------------------------------- ros2 launch
def _launch(tools: Tools, domain: int, tmp: Path, *args: str) -> Proc:
    return Proc([tools.ros2, "launch", "contingency_ros", "contingency.launch.py", *args],
                tools.env(domain, tmp / "ros"), tmp / "launch.log", cwd=tmp)


EPISODE_LINE = re.compile(r"^episode +(\d+) +seed (\d+) +(success|collision|timeout) +(\d+) steps",
                          re.MULTILINE)


def test_launch_runs_the_episodes_then_stops_every_node(tools: Tools, tmp_path: Path) -> None:
    """episodes, seed, planner_seed, record and bag_dir each change what runs; the launch
    ends by itself, having printed the summary as contingency-stack does."""
    from rclpy.serialization import deserialize_message

    from contingency_msgs.msg import PlannerDecision
    from contingency_ros.bag.reader import bag_files, iter_messages

    t0 = time.monotonic()
    launch = _launch(tools, DOMAINS["launch_done"], tmp_path, "episodes:=2", "seed:=3",
                     "planner_seed:=7", "record:=true", "bag_dir:=bags")
    code = launch.wait(120.0)
    wall = time.monotonic() - t0
    text = launch.text
    assert code == 0, text[-6000:]
    assert not launch.leftovers(), launch.leftovers()
    assert "lockstep mode, seed 3, episodes 2" in text, text[-6000:]
    episodes = EPISODE_LINE.findall(text)
    assert [(e, s) for e, s, _, _ in episodes] == [("0", "3"), ("1", "3")], text[-6000:]
    assert re.search(r"^2 episodes: success rate \d\.\d{3}, average score over successes ",
                     text, re.MULTILINE), text[-3000:]
    assert re.search(r"^policy switches \d+, late commands \d+, fallback decisions \d+; "
                     r"\d+ decisions in", text, re.MULTILINE), text[-3000:]
    assert "the episodes are done: stopping the stack" in text
    # Every process finished cleanly (none had to be SIGTERMed or SIGKILLed): the sim, the
    # three policy nodes, the planner, the recorder and stack_summary.
    assert len(re.findall(r"process has finished cleanly", text)) == 7, text[-4000:]
    assert "process has died" not in text, text[-4000:]

    # record:=true bag_dir:=bags (relative to the working directory): one bag per episode.
    bags = bag_files(tmp_path / "bags")
    assert [re.sub(r"^\d{8}-\d{6}_", "", b.name) for b in bags] == [
        f"e000{k}_s3_{outcome}.mcap" for k, (_, _, outcome, _) in enumerate(episodes)], bags
    for bag, (_, _, _, steps) in zip(bags, episodes, strict=True):
        decisions = [deserialize_message(raw.data, PlannerDecision)
                     for raw in iter_messages(bag, ["/planner/decision"])]
        assert decisions and {d.planner_seed for d in decisions} == {7}, bag
        assert len(decisions) == int(steps), (bag, len(decisions), steps)
    print(f"ros2 launch, 2 episodes recorded: {wall:.1f} s")


def test_launch_realtime_with_a_params_file_then_ctrl_c(tools: Tools, tmp_path: Path) -> None:
    """mode:=realtime and params_file:= (a file with pi_star only) change what runs; Ctrl-C
    while it runs stops every process of the launch's session."""
    params = yaml.safe_load((tools.share / "config" / "stack.yaml").read_text())
    del params["policy_pi1_rbinit"], params["policy_pi2_rbinit"]
    assert params["sim_node"]["ros__parameters"]["mode"] == "lockstep"   # the argument wins
    params_file = tmp_path / "one_policy.yaml"
    params_file.write_text(yaml.safe_dump(params))
    launch = _launch(tools, DOMAINS["launch_ctrl_c"], tmp_path, "mode:=realtime",
                     f"params_file:={params_file}")
    assert launch.wait_for(r"^graph up; policies pi_star; running unlimited episodes", 90.0), (
        launch.text[-6000:])
    assert launch.wait_for(r"\[sim_node\]: realtime mode, seed 0, episodes unlimited", 5.0), (
        launch.text[-6000:])
    assert "policy_pi1_rbinit" not in launch.text and "policy_pi2_rbinit" not in launch.text
    running = session_processes(launch.pid)
    assert len(running) == 5, running      # ros2 launch, sim, pi_star, planner, stack_summary
    code = launch.interrupt()
    text = launch.text
    assert code == 0, text[-4000:]
    assert not launch.leftovers(), launch.leftovers()
    assert re.search(r"^\d+ episodes: success rate", text, re.MULTILINE), text[-3000:]
    assert "process has died" not in text, text[-4000:]


def test_launch_activate_false_leaves_the_nodes_unconfigured(tools: Tools, tmp_path: Path,
                                                             ) -> None:
    """``activate:=false``: every managed node of the default stack waits unconfigured (``ros2
    lifecycle get``), stack_summary prints the commands that bring them up, no episode starts,
    and Ctrl-C stops everything."""
    domain = DOMAINS["launch_unconfigured"]
    launch = _launch(tools, domain, tmp_path, "activate:=false", "episodes:=0")
    env = tools.env(domain, tmp_path / "ros")
    names = ("sim_node", "policy_pi_star", "policy_pi1_rbinit", "policy_pi2_rbinit",
             "planner_node")
    try:
        assert launch.wait_for(r"activate:=false: the managed nodes wait unconfigured", 90.0), (
            launch.text[-4000:])
        for name in names:
            assert f"ros2 lifecycle set /{name} configure" in launch.text, launch.text[-4000:]
            got = ros2_retrying(tools, env, "lifecycle", "get", "--no-daemon", "--spin-time",
                                LOOKUP_S, f"/{name}", until=r"\[\d\]", tries=10)
            assert got.stdout == "unconfigured [1]\n", (name, got.stdout + got.stderr)
        assert "graph up" not in launch.text and "episode 0" not in launch.text
    finally:
        code = launch.interrupt()
    assert code == 0, launch.text[-4000:]
    assert not launch.leftovers(), launch.leftovers()


def test_launch_ctrl_c_during_start_up_leaves_nothing(tools: Tools, tmp_path: Path) -> None:
    launch = _launch(tools, DOMAINS["launch_early_ctrl_c"], tmp_path, "episodes:=0")
    end = time.monotonic() + 30.0
    while launch.text.count("process started with pid") < 5 and time.monotonic() < end:
        time.sleep(0.02)
    assert "graph up" not in launch.text
    launch.interrupt()     # the nodes may die of it in their imports: they must be gone
    assert not launch.leftovers(), (launch.leftovers(), launch.text[-4000:])


def test_launch_refuses_a_bad_argument(tools: Tools, tmp_path: Path) -> None:
    launch = _launch(tools, DOMAINS["launch_bad"], tmp_path / "episodes", "episodes:=two")
    code = launch.wait(60.0)
    assert code != 0 and "launch argument episodes:='two': expected an integer" in launch.text, (
        code, launch.text[-3000:])
    assert not launch.leftovers()
    # A value only the node can judge: the sim (started unconfigured) fails its configure with
    # an ERROR naming it, stack_summary's bring-up fails and exits 1, launch stops the rest and
    # exits 1.
    launch = _launch(tools, DOMAINS["launch_bad"], tmp_path / "mode", "mode:=bogus")
    code = launch.wait(90.0)
    text = launch.text
    assert code == 1, text[-4000:]
    assert ("configure failed: parameter 'mode' = 'bogus': must be one of lockstep, realtime"
            in text), text
    assert "stack_summary: /sim_node: configure failed; the node is unconfigured" in text, text
    assert re.search(r"stack_summary-\d+ exited with code 1: stopping the stack", text), (
        text[-4000:])
    assert not launch.leftovers()
