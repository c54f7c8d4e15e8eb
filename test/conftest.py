"""Test session set-up: every ROS process a test starts stays on this machine.

The session reserves a ROS_DOMAIN_ID and applies the isolation environment
(localhost discovery, shared-memory Fast DDS profile) to this process; tests that spawn
processes pass ``ros_env`` to them.
"""
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from procan_ros import ros_env  # noqa: E402

_domain = ros_env.reserved_domain()
DOMAIN_ID = _domain.__enter__()
ros_env.apply_to_current_process(DOMAIN_ID)


def pytest_sessionfinish(session, exitstatus):
    _domain.__exit__(None, None, None)


@pytest.fixture
def ros_environment():
    """Environment for a child ROS process of this test session."""
    env = ros_env.isolated_environment(DOMAIN_ID)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env
