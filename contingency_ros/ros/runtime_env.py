"""Environment hygiene for ROS 2 from PyPI wheels; no rclpy here, so that it can
run before ``rclpy`` is imported."""

from __future__ import annotations

import os
import sys
from collections.abc import MutableMapping


def prepare_environment(env: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Localhost-only discovery unless the caller chose otherwise, and an ament index that names
    this environment (``ament_index_python`` raises otherwise). Mutates and returns ``env``
    (default ``os.environ``)."""
    target = os.environ if env is None else env
    target.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    target.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    return target


THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                    "NUMBA_NUM_THREADS")


def limit_threads(env: MutableMapping[str, str] | None = None) -> None:
    """One compute thread per node unless the caller chose otherwise: the nodes' matrix
    products are small, and four processes on a few cores each spawning a BLAS thread pool
    only contend. Must run before numpy is imported."""
    target = os.environ if env is None else env
    for name in THREAD_VARIABLES:
        target.setdefault(name, "1")
