"""Console commands (no ROS needed)."""
