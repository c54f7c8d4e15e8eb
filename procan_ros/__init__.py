"""procan_ros: a ROS 2 node graph that simulates and controls the PROCaN free-floating space robot.

The ROS-free core (robot model, free-floating dynamics, PyBullet world) lives in plain
modules; the rclpy nodes in :mod:`procan_ros.nodes` only translate messages and parameters.
"""

__version__ = "0.1.0"
