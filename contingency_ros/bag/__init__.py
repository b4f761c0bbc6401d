"""rosbag2-compatible MCAP bags without rclpy: write serialized (CDR) messages in the layout
rosbag2 (Jazzy) writes, read, inspect, recover, summarise and plot them.

``writer.BagWriter`` records bytes handed to it (the recorder node takes them off DDS raw);
``reader`` reads finished and unfinished files; ``recover`` rewrites a file whose writer was
killed or whose chunks are damaged; ``info``, ``echo``, ``episode`` and ``plot`` are what
``contingency-bag`` prints and draws. ``replay`` is the one module that needs rclpy, imported
only when called.
"""

from __future__ import annotations

from .errors import (
    BagError,
    DefinitionNotFoundError,
    NotMcapError,
    TruncatedBagError,
    UnknownTopicError,
)

__all__ = ["BagError", "DefinitionNotFoundError", "NotMcapError", "TruncatedBagError",
           "UnknownTopicError"]
