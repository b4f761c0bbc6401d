"""contingency_ros: hierarchical contingency planning for an unprotected left turn.

The pure library (no rclpy): scenario, vectorised simulator, belief, planner, training,
evaluation and bag I/O. ROS 2 nodes live in ``sim_node``, ``policy_nodes`` and ``planner_node``.
"""

__version__ = "0.1.0"
