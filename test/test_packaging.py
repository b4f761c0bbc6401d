"""Packaging: package.xml declares every package the runtime code imports (ROS packages by
name, Python libraries by their rosdep keys, the rest listed in the README and setup.py), and
the runtime (the nodes, the ROS glue, contingency-stack, contingency-bag) neither imports nor
needs torch, gymnasium or matplotlib, which are the `train` and `plot` extras. The policies act
in numpy, equal to training's torch network."""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
OWN = {"contingency_ros", "sim_node", "policy_nodes", "planner_node", "recorder_node",
       "viewer_node"}
# Python libraries: their rosdep key, or None where rosdep has none for Ubuntu noble (Jazzy's
# platform; checked against ros/rosdistro's rosdep/python.yaml): those are in the README.
PYTHON_KEYS = {"numpy": "python3-numpy", "yaml": "python3-yaml", "tqdm": "python3-tqdm",
               "numba": None, "safetensors": None, "mcap": None, "mcap_ros2": None,
               "zstandard": None, "lz4": None}
PIP_NAMES = {"yaml": "pyyaml", "mcap_ros2": "mcap-ros2-support"}
EXTRAS = {"torch": "train", "gymnasium": "train", "matplotlib": "plot", "foxglove": "view",
          "websockets": "view", "libsumo": "sumo", "sumolib": "sumo", "pomdp_py": "baselines"}
PIP_NAMES["foxglove"] = "foxglove-sdk"
PIP_NAMES["pomdp_py"] = "pomdp-py"
# Modules that may import an extra (lazily, inside the function that needs it, where noted).
EXTRA_USERS = {
    "contingency_ros/qnetwork.py", "contingency_ros/env.py", "contingency_ros/drawing.py",
    "contingency_ros/checkpoint.py",            # lazily: network() and q_values_match()
    "contingency_ros/bag/plot.py",              # lazily
    "viewer_node/node.py",                      # main.py checks for foxglove before importing it
    "contingency_ros/baselines/pomcp.py",       # evaluation.py imports it only for pomcp
}


def runtime_files() -> list[Path]:
    files = [p for d in ("contingency_ros", *sorted(OWN - {"contingency_ros"}))
             for p in (REPO / d).rglob("*.py")]
    files += sorted((REPO / "launch").glob("*.py")) + sorted((REPO / "scripts" / "nodes").glob("*"))
    files.append(REPO / "scripts" / "ros2_executable")
    return [p for p in files if "__pycache__" not in p.parts]


def imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots - set(sys.stdlib_module_names) - OWN - {"__future__"}


def package_xml() -> dict[str, set[str]]:
    root = ET.parse(REPO / "package.xml").getroot()
    out: dict[str, set[str]] = {}
    for el in root:
        if el.tag.endswith("depend"):
            out.setdefault(el.tag, set()).add((el.text or "").strip())
    return out


def setup_requirements() -> tuple[set[str], dict[str, set[str]]]:
    """install_requires and extras_require of setup.py, as lower-case project names."""
    tree = ast.parse((REPO / "setup.py").read_text())
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call)
                and getattr(n.func, "id", "") == "setup")
    kw = {k.arg: ast.literal_eval(k.value) for k in call.keywords
          if k.arg in ("install_requires", "extras_require")}

    def names(reqs: list[str]) -> set[str]:
        return {re.split(r"[<>=\[; ]", r, maxsplit=1)[0].lower() for r in reqs}

    return names(kw["install_requires"]), {k: names(v) for k, v in kw["extras_require"].items()}


def test_package_xml_declares_every_import() -> None:
    deps = package_xml()
    # <depend> is a build and an exec dependency (format 3).
    exec_deps = deps.get("exec_depend", set()) | deps.get("depend", set())
    readme = (REPO / "README.md").read_text()
    install, extras = setup_requirements()
    by_root: dict[str, list[str]] = {}
    for f in runtime_files():
        for root in imported_roots(f):
            by_root.setdefault(root, []).append(str(f.relative_to(REPO)))
    problems = []
    for root, users in sorted(by_root.items()):
        if root in EXTRAS:
            stray = sorted(u for u in set(users) - EXTRA_USERS
                           if not u.startswith("contingency_ros/training/"))   # Algorithm 1
            if stray:
                problems.append(f"{root} (extra '{EXTRAS[root]}') imported by {stray}")
            assert PIP_NAMES.get(root, root) in extras[EXTRAS[root]], root
        elif root in PYTHON_KEYS:
            key = PYTHON_KEYS[root]
            if key is not None and key not in exec_deps:
                problems.append(f"{root}: no <exec_depend>{key}</exec_depend> ({users[0]})")
            if key is None and f"`{PIP_NAMES.get(root, root)}`" not in readme:
                problems.append(f"{root}: no rosdep key, and the README does not list it")
            if PIP_NAMES.get(root, root) not in install:
                problems.append(f"{root}: not in setup.py install_requires")
        elif root not in exec_deps:
            problems.append(f"{root}: imported by {users[:3]}, not an exec_depend of package.xml")
    assert not problems, "\n".join(problems)
    # Nothing declared that the code does not import (a stale dependency).
    keys = {v for v in PYTHON_KEYS.values() if v}
    unused = exec_deps - set(by_root) - keys
    assert not unused, unused
    # The ROS interfaces the nodes use, and the extras that the setup installs.
    for name in ("rclpy", "std_srvs", "rcl_interfaces", "ament_index_python", "launch",
                 "launch_ros", "contingency_msgs", "python3-numpy", "python3-yaml"):
        assert name in exec_deps, name
    assert {"torch", "gymnasium", "matplotlib"}.isdisjoint(install)
    setup_env = (REPO / "scripts" / "setup_env.sh").read_text()
    assert "[ros,train,plot,test,bench,view,sumo,baselines]" in setup_env


BLOCKED = ("torch", "gymnasium", "matplotlib")
CHILD = textwrap.dedent(r"""
    import importlib, importlib.abc, json, os, pkgutil, sys
    BLOCKED = set(sys.argv[1].split(","))

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"blocked in this test: {name}")
            return None

    sys.meta_path.insert(0, Block())
    for probe in BLOCKED:
        try:
            importlib.import_module(probe)
        except ImportError:
            pass
        else:
            raise SystemExit(f"blocker failed: {probe} imported")
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    import contingency_ros.ros as glue
    names = ["sim_node.node", "sim_node.main", "policy_nodes.node", "policy_nodes.main",
             "planner_node.node", "planner_node.main", "recorder_node.node", "recorder_node.main",
             "contingency_ros.cli.stack", "contingency_ros.cli.bag", "contingency_ros.cli.eval",
             "contingency_ros.cli.demo", "contingency_ros.bag.replay",
             "contingency_ros.bag.episode", "contingency_ros.bag.plot",
             "contingency_ros.planner", "contingency_ros.rollouts", "contingency_ros.evaluation"]
    names += [m.name for m in pkgutil.iter_modules(glue.__path__, "contingency_ros.ros.")]
    for name in names:
        importlib.import_module(name)
    # What the policy node and the planner do with a checkpoint: load it, act, in numpy.
    import numpy as np
    from contingency_ros.checkpoint import load_checkpoint
    ckpt = load_checkpoint(sys.argv[2], None)
    q = ckpt.policy().q_values(np.zeros((2, ckpt.policy().observation_size), np.float32))
    print(json.dumps({"imported": names, "q": q.tolist(),
                      "leaked": sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)}))
""")


def test_runtime_imports_and_acts_without_torch_gymnasium_matplotlib() -> None:
    proc = subprocess.run([sys.executable, "-c", CHILD, ",".join(BLOCKED),
                           str(REPO / "models" / "pi_star.safetensors")], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not report["leaked"]
    assert "recorder_node.node" in report["imported"]
    assert "contingency_ros.ros.runtime" in report["imported"]
    assert np.isfinite(report["q"]).all() and len(report["q"]) == 2


@pytest.mark.parametrize("name", ["pi_star", "pi1", "pi1_rbinit", "pi2_rbinit"])
def test_numpy_forward_equals_torch(name: str) -> None:
    """The numpy greedy policy that drives computes training's torch network: in float64 the
    two agree to 1e-12 (same weights, same layout, same ReLUs); in float32, as they run, to
    float32 rounding (numpy's and torch's matrix products sum in different orders, so not bit
    for bit: ~3e-6 relative measured here), and the greedy actions are the same."""
    torch = pytest.importorskip("torch")
    from contingency_ros.checkpoint import load_checkpoint

    ckpt = load_checkpoint(REPO / "models" / f"{name}.safetensors", None)
    policy = ckpt.policy()
    net = ckpt.network()
    obs = np.random.default_rng(3).normal(size=(2048, policy.observation_size))
    h = obs.copy()                                  # float64 through numpy's layers
    for i, (w, b) in enumerate(policy.layers):
        h = h @ w.astype(np.float64) + b.astype(np.float64)
        if i < len(policy.layers) - 1:
            h = np.maximum(h, 0.0)
    with torch.no_grad():
        q64_torch = net.double()(torch.from_numpy(obs)).numpy()
        q32_torch = net.float()(torch.from_numpy(obs.astype(np.float32))).numpy()
    np.testing.assert_allclose(h, q64_torch, rtol=1e-12, atol=1e-12)
    q = policy.q_values(obs.astype(np.float32))
    assert q.dtype == np.float32 and q.shape == q32_torch.shape
    assert np.max(np.abs(q - q32_torch) / np.maximum(1.0, np.abs(q32_torch))) <= 2e-5
    np.testing.assert_array_equal(policy(obs.astype(np.float32)), q32_torch.argmax(axis=1))


def test_every_ros2_executable_is_the_one_launcher() -> None:
    """scripts/nodes/<name> (what `ros2 run contingency_ros <name>` finds) is a link to
    scripts/ros2_executable, which runs the main() of the module its ENTRY_POINTS gives that name;
    a name it does not know exits 2 with the known names."""
    import importlib
    import runpy

    launcher = REPO / "scripts" / "ros2_executable"
    entry_points = runpy.run_path(str(launcher), run_name="not_main")["ENTRY_POINTS"]
    links = sorted((REPO / "scripts" / "nodes").iterdir())
    assert [p.name for p in links] == sorted(entry_points)
    for link in links:
        assert link.is_symlink() and link.resolve() == launcher.resolve(), link
        assert callable(importlib.import_module(entry_points[link.name]).main), link.name
    import shutil
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        stray = Path(tmp) / "no_such_node"
        shutil.copy(launcher, stray)
        out = subprocess.run([sys.executable, str(stray)], capture_output=True, text=True,
                             check=False)
    assert out.returncode == 2
    assert "no_such_node: not an executable of contingency_ros (one of planner_node," in out.stderr


def test_test_helpers_are_not_installed() -> None:
    """The tests' and benchmarks' helpers (contingency_testing: node processes with a probe,
    random-weight checkpoints, the Foxglove client) are not part of what setup.py installs, and
    nothing installed imports them."""
    tree = ast.parse((REPO / "setup.py").read_text())
    text = ast.unparse(tree)
    assert "contingency_testing" not in text
    assert not (REPO / "contingency_ros" / "ros" / "testing.py").exists()
    for path in runtime_files():
        assert "contingency_testing" not in imported_roots(path) | _all_roots(path), path


def _all_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    return {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
            for a in n.names} | {n.module.split(".")[0] for n in ast.walk(tree)
                                 if isinstance(n, ast.ImportFrom) and n.module and not n.level}


def test_the_declared_license_is_the_license_file() -> None:
    """package.xml and setup.py declare Apache-2.0, and LICENSE holds that license's full text
    (its terms and conditions to the end, not a notice pointing elsewhere)."""
    licenses = [el.text for el in ET.parse(REPO / "package.xml").getroot().iter("license")]
    assert licenses == ["Apache-2.0"]
    assert 'license="Apache-2.0"' in (REPO / "setup.py").read_text()
    text = (REPO / "LICENSE").read_text()
    assert text.lstrip().startswith("Apache License\n")
    for clause in ("TERMS AND CONDITIONS FOR USE, REPRODUCTION, AND DISTRIBUTION",
                   "1. Definitions.", "9. Accepting Warranty or Additional Liability.",
                   "END OF TERMS AND CONDITIONS"):
        assert clause in text, clause
