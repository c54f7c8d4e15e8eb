"""Entry points of the executables whose nodes are not built yet.

They exist so that ``ros2 run procan_ros <name>`` resolves in an installed tree; each prints
what it will be and which issue brings it, then exits with status 2. They are not nodes.
"""
from __future__ import annotations

import sys

PENDING = {
    "detector": "YOLO-style CubeSat detector (issue: the detector)",
}


def _pending(name: str) -> int:
    print(f"usage: ros2 run procan_ros {name} [--ros-args ...]\n"
          f"procan_ros {name}: not implemented yet: {PENDING[name]}.", file=sys.stderr)
    return 2


def detector() -> int:
    return _pending("detector")

