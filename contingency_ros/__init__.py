"""contingency_ros: hierarchical contingency planning for an unprotected left turn.

The pure library (no rclpy): scenario, vectorised simulator, perception, estimation, belief,
planner, training, evaluation and bag I/O. ROS 2 nodes live in ``sim_node``, ``policy_nodes``,
``planner_node`` and ``recorder_node``.
"""

import hashlib as _hashlib
import os as _os
from pathlib import Path as _Path

__version__ = "0.5.0"


def _numba_cache_dir() -> str:
    """numba's on-disk cache checks a kernel against its own file only, yet the kernels of
    ``rollouts.py`` and ``estimation_kernel.py`` compile ``dynamics.py``'s functions into
    themselves: an edit there would leave them stale. Keying the cache directory by the
    kernel sources together makes any edit a fresh cache."""
    here = _Path(__file__).parent
    digest = _hashlib.sha256()
    for name in ("dynamics.py", "rollouts.py", "estimation_kernel.py"):
        try:
            digest.update((here / name).read_bytes())
        except OSError:
            pass
    return str(here / "__pycache__" / f"numba-{digest.hexdigest()[:16]}")


if "NUMBA_CACHE_DIR" not in _os.environ:
    _os.environ["NUMBA_CACHE_DIR"] = _numba_cache_dir()
