"""rclpy shell: the stack served to Foxglove over its WebSocket protocol (see docs/view.md)."""
