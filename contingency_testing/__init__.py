"""Helpers of the tests and benchmarks, outside the runtime package (not installed): real node
processes on a private ROS domain with a probe in the test process (``stack``), random-weight
checkpoints (``stack.write_checkpoints``), and an independent Foxglove WebSocket client
(``ws_client``)."""
