"""Environment hygiene for ROS 2 from PyPI wheels (ROS_NOTES.md); no rclpy here, so that it can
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
