"""Small builders shared by the tests (imported as a module: test/ is on sys.path)."""

from __future__ import annotations

from collections.abc import Sequence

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
