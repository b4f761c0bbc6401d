"""The rclpy glue shared by the nodes: topic names, QoS profiles, message conversions, the
spin loop, diagnostics and process handling.

Only node code (``sim_node``, ``policy_nodes``, ``planner_node``, the stack launcher's monitor)
imports this subpackage; the library around it never does, so it stays testable without ROS.
``topics``, ``fallback`` and ``processes`` themselves import no rclpy.
"""
