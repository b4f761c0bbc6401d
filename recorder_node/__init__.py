"""rclpy shell: the episode recorder (rosbag2-compatible MCAP)."""
