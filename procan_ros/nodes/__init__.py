"""Thin rclpy nodes of the procan_ros graph (one node per module)."""
