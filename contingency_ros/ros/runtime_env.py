"""Environment hygiene for ROS 2 from PyPI wheels; no rclpy here, so that it can
run before ``rclpy`` is imported."""

from __future__ import annotations

import os
import sys
from collections.abc import MutableMapping
from pathlib import Path

# Fast DDS's participant discovery timing for the stack (announcements every 0.5 s, a 5 s
# lease); the file says why. Used where no Fast DDS profile file is set and Fast DDS is the RMW.
DISCOVERY_PROFILE = Path(__file__).with_name("fastdds_discovery.xml")
PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def prepare_environment(env: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Localhost-only discovery unless the caller chose otherwise, the stack's Fast DDS
    discovery profile (``DISCOVERY_PROFILE``) unless a profile file is set or another RMW is
    chosen, and an ament index that names this environment (``ament_index_python`` raises
    otherwise). Mutates and returns ``env`` (default ``os.environ``)."""
    target = os.environ if env is None else env
    target.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rmw = target.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if rmw.startswith("rmw_fastrtps") and not any(target.get(v) for v in PROFILE_VARIABLES):
        target["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(DISCOVERY_PROFILE)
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
