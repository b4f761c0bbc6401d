"""rclpy shell: see DESIGN.md."""
