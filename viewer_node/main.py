"""Entry point: ``viewer_node [--ros-args ...]`` (also ``ros2 run contingency_ros
viewer_node``). Needs foxglove-sdk: ``pip install 'contingency_ros[view]'``."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Sequence


def main(args: Sequence[str] | None = None) -> int:
    from contingency_ros.ros.runtime_env import limit_threads

    limit_threads()     # before numpy loads
    if importlib.util.find_spec("foxglove") is None:
        print("viewer_node: the foxglove-sdk package is not installed; install it with "
              "pip install 'contingency_ros[view]' (or pip install foxglove-sdk)",
              file=sys.stderr)
        return 2
    from contingency_ros.ros.runtime import spin

    from .node import ViewerNode

    return spin(args, ViewerNode, "viewer_node")


if __name__ == "__main__":
    sys.exit(main())
