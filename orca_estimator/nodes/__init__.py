"""ROS 2 nodes (they import rclpy; the core package does not)."""
