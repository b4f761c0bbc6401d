"""Small builders shared by the tests (imported as a module: test/ is on sys.path)."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

import numpy as np

from contingency_ros.simulator import SimState


def make_state(ego_s: float, ego_v: float, d: Sequence[float], behaviour: Sequence[int],
               v: float = 9.0) -> SimState:
    """One environment; every target at speed ``v`` equal to its desired speed."""
    n = len(d)
    return SimState(
        ego_s_m=np.array([ego_s], dtype=np.float64),
        ego_v_mps=np.array([ego_v], dtype=np.float64),
        target_d_m=np.array([d], dtype=np.float64),
        target_v_mps=np.full((1, n), v, dtype=np.float64),
        target_desired_v_mps=np.full((1, n), v, dtype=np.float64),
        behaviour=np.array([behaviour], dtype=np.int8),
        decision_index=np.zeros(1, dtype=np.int64),
        score=np.zeros(1),
    )


def load_module(path: Path, name: str) -> ModuleType:
    """The Python file ``path`` imported as module ``name`` (registered in ``sys.modules``,
    which dataclasses need)."""
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def load_script(name: str) -> ModuleType:
    """``scripts/<name>.py`` imported as a module."""
    return load_module(Path(__file__).resolve().parent.parent / "scripts" / f"{name}.py", name)


NODE_EXECUTABLES = ("sim_node", "policy_node", "planner_node", "recorder_node", "stack_summary")


def runtime_topic_table(path: Path | None = None) -> dict[str, dict[str, object]]:
    """docs/runtime.md's topic table by topic (``/policy/<name>/action`` as written; a service
    as ``/sim/start``): ``type`` (``pkg/msg/Type``, ``pkg/srv/Type`` for a service),
    ``service``, ``publishers`` and ``subscribers`` (the executables each column names;
    ``all``: every one)."""
    import re

    text = (path or Path(__file__).resolve().parent.parent / "docs" / "runtime.md").read_text()
    lines = text.splitlines()
    start = lines.index("| topic | type | QoS | meaning | publisher | subscribers |")
    table: dict[str, dict[str, object]] = {}
    for line in lines[start + 2:]:
        if not line.startswith("| `"):
            break
        cells = [c.strip() for c in line.strip("|").split(" | ")]
        topic_cell, type_cell, publisher, subscribers = cells[0], cells[1], cells[-2], cells[-1]
        topic = re.match(r"`([^`]+)`", topic_cell)
        assert topic is not None, line
        service = "(service)" in topic_cell
        package, _, name = type_cell.split()[0].partition("/")

        def nodes(cell: str) -> tuple[str, ...]:
            if cell == "all":
                return NODE_EXECUTABLES
            return tuple(re.findall(r"\b(" + "|".join(NODE_EXECUTABLES) + r")\b", cell))

        table[topic.group(1)] = {
            "type": f"{package}/{'srv' if service else 'msg'}/{name}", "service": service,
            "publishers": nodes(publisher), "subscribers": nodes(subscribers)}
    return table



# The allow-list of the planner tests whose policies are pi* and one contingency policy named
# pi1 (the planner's default lists the recommended controller's: pi_star, pi1_rbinit,
# pi2_rbinit).
PI1_LISTED = ["pi_star:optimal", "pi1:contingency"]
