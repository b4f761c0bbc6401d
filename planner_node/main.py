"""Entry point: ``planner_node [--ros-args ...]`` (also ``ros2 run contingency_ros
planner_node``)."""

from __future__ import annotations

import sys
from collections.abc import Sequence


def main(args: Sequence[str] | None = None) -> int:
    from contingency_ros.ros.runtime_env import limit_threads

    limit_threads()     # before numpy loads
    from contingency_ros.ros.runtime import spin

    from .node import PlannerNode

    return spin(args, PlannerNode, "planner_node")


if __name__ == "__main__":
    sys.exit(main())
