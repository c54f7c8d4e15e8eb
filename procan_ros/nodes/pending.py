"""Entry points of the executables whose nodes are not built yet.

They exist so that ``ros2 run procan_ros <name>`` resolves in an installed tree; each prints
what it will be and which issue brings it, then exits with status 2. They are not nodes.
"""
from __future__ import annotations

import sys

PENDING = {
    "world": "PyBullet zero-gravity world (issue: the running graph)",
    "servo_driver": "joint commands -> servo pulse widths, watchdog, power model (issue: the running graph)",
    "recorder": "rosbag2/MCAP recorder of every topic (issue: the running graph)",
    "player": "bag player with original timing (issue: the running graph)",
    "detector": "YOLO-style CubeSat detector (issue: the detector)",
    "range_fusion": "camera bearing + laser range fusion (issue: range fusion)",
    "controller": "GJM-based capture controller (issue: capture)",
}


def _pending(name: str) -> int:
    print(f"usage: ros2 run procan_ros {name} [--ros-args ...]\n"
          f"procan_ros {name}: not implemented yet: {PENDING[name]}.", file=sys.stderr)
    return 2


def world() -> int:
    return _pending("world")


def servo_driver() -> int:
    return _pending("servo_driver")


def recorder() -> int:
    return _pending("recorder")


def player() -> int:
    return _pending("player")


def detector() -> int:
    return _pending("detector")


def range_fusion() -> int:
    return _pending("range_fusion")


def controller() -> int:
    return _pending("controller")
