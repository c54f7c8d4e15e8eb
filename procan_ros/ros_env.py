"""Environment for every ROS process procan_ros starts: DDS stays on this machine.

Each process gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, a ``ROS_DOMAIN_ID`` reserved for
the caller (``domain_coordinator``), and the shared-memory-only Fast DDS profile
``config/fastdds_shm.xml`` (no UDP socket at all), plus ``AMENT_PREFIX_PATH`` so the ament
index finds the message packages of the venv.
"""
from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import Dict, Iterator, Mapping, Optional

from procan_ros.resources import config_path

FASTDDS_PROFILE = "fastdds_shm.xml"


def venv_prefix() -> str:
    """The interpreter's prefix (the venv), where the ROS wheels put share/ and lib/."""
    return sys.prefix


def isolated_environment(domain_id: int, base: Optional[Mapping[str, str]] = None) -> Dict[str, str]:
    """A copy of ``base`` (default ``os.environ``) with the DDS isolation settings applied."""
    if not 0 <= int(domain_id) <= 101:
        raise ValueError(f"ROS_DOMAIN_ID must be in 0..101, got {domain_id}")
    env = dict(os.environ if base is None else base)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(config_path(FASTDDS_PROFILE))
    env.pop("ROS_STATIC_PEERS", None)
    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if venv_prefix() not in prefixes:
        prefixes.append(venv_prefix())
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(prefixes)
    return env


@contextlib.contextmanager
def reserved_domain() -> Iterator[int]:
    """Reserve a ROS_DOMAIN_ID (1..100) no other cooperating process on this machine uses."""
    from domain_coordinator import domain_id

    with domain_id() as value:
        yield int(value)


def apply_to_current_process(domain_id: int) -> None:
    """Apply :func:`isolated_environment` to ``os.environ`` (before ``rclpy.init``)."""
    os.environ.update(isolated_environment(domain_id))


def owned_shm_segments(pid: int):
    """Fast DDS shared-memory segments a process owns (it holds their ``<segment>_el`` lock open).
    Read them before killing a process hard: a SIGKILLed process cannot remove its segments."""
    owned = []
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return owned
    for fd in fds:
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("/dev/shm/fastrtps_") and target.endswith("_el"):
            owned += [Path(target), Path(target[:-3])]
    return owned


def remove_segments(paths) -> None:
    for path in paths:
        Path(path).unlink(missing_ok=True)
