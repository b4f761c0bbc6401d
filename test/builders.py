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
