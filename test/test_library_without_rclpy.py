"""The pure library imports without ROS: every module under ``contingency_ros`` except the ROS
glue subpackage ``contingency_ros.ros`` loads in a fresh interpreter where rclpy, rosidl and
every ``*_msgs`` package are unimportable."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHILD = textwrap.dedent(r"""
    import importlib, importlib.abc, json, pkgutil, sys, traceback

    BLOCKED_ROOTS = ("rclpy", "rosidl", "rmw", "rcl_interfaces", "builtin_interfaces")

    def blocked(name):
        root = name.split(".")[0]
        return (root in BLOCKED_ROOTS or root.startswith("rosidl")
                or root.endswith("_msgs") or root.endswith("_srvs"))

    class BlockRos(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if blocked(name):
                raise ImportError(f"ROS is blocked in this test: {name}")
            return None

    for name in list(sys.modules):
        if blocked(name):
            del sys.modules[name]
    sys.meta_path.insert(0, BlockRos())

    # The blocker works: otherwise this test would prove nothing.
    for probe in ("rclpy", "rclpy.node", "std_msgs.msg", "rosidl_runtime_py"):
        try:
            importlib.import_module(probe)
        except ImportError:
            pass
        else:
            raise SystemExit(f"blocker failed: {probe} imported")

    import contingency_ros

    def walk(package):
        # Like pkgutil.walk_packages, but never imports (or descends into) the ROS glue.
        for info in pkgutil.iter_modules(package.__path__, package.__name__ + "."):
            if info.name == "contingency_ros.ros" or info.name.startswith("contingency_ros.ros."):
                continue
            yield info.name
            if info.ispkg:
                yield from walk(importlib.import_module(info.name))

    imported, failed = [], {}
    for name in walk(contingency_ros):
        try:
            importlib.import_module(name)
            imported.append(name)
        except BaseException:
            failed[name] = traceback.format_exc()
    leaked = sorted(m for m in sys.modules if blocked(m))
    print(json.dumps({"imported": imported, "failed": failed, "leaked": leaked}))
""")


def test_every_library_module_imports_without_rclpy() -> None:
    proc = subprocess.run([sys.executable, "-c", CHILD], cwd=REPO, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not report["failed"], "\n".join(f"{k}:\n{v}" for k, v in report["failed"].items())
    assert not report["leaked"]
    imported = set(report["imported"])
    # The walk found the core (so an empty walk cannot pass).
    for core in ("scenario", "geometry", "dynamics", "simulator", "belief", "planner",
                 "controller", "episodes", "scripted"):
        assert f"contingency_ros.{core}" in imported
    assert not any(n == "contingency_ros.ros" or n.startswith("contingency_ros.ros.")
                   for n in imported)
    # Every module file of the package (outside the ROS glue) was imported.
    root = REPO / "contingency_ros"
    on_disk = set()
    for path in root.rglob("*.py"):
        rel = path.relative_to(REPO).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        name = ".".join(parts)
        if name == "contingency_ros" or name.startswith("contingency_ros.ros"):
            continue
        if all((REPO / Path(*parts[:i])).joinpath("__init__.py").exists()
               for i in range(1, len(parts))):
            on_disk.add(name)
    assert on_disk <= imported, sorted(on_disk - imported)
