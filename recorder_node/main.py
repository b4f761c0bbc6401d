"""Entry point: ``recorder_node [--ros-args ...]`` (also ``ros2 run contingency_ros
recorder_node``)."""

from __future__ import annotations

import sys
from collections.abc import Sequence


def main(args: Sequence[str] | None = None) -> int:
    from contingency_ros.ros.runtime import spin

    from .node import RecorderNode

    return spin(args, RecorderNode, "recorder_node")


if __name__ == "__main__":
    sys.exit(main())
