"""Where the package's data files (config/, urdf/, bags/) are.

In a source checkout they sit beside the ``procan_ros`` package directory (the repository
root, which holds ``package.xml``). In an installed tree (``colcon build`` or a ROS install)
they are under ``share/procan_ros``, found through the ament index.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

PACKAGE = "procan_ros"


@lru_cache(maxsize=1)
def share_dir() -> Path:
    """Directory holding ``package.xml``, ``config/`` and ``urdf/`` for this package."""
    source_root = Path(__file__).resolve().parent.parent
    if (source_root / "package.xml").is_file() and (source_root / "config").is_dir():
        return source_root
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(PACKAGE))
    except Exception as exc:  # PackageNotFoundError, or AMENT_PREFIX_PATH unset
        raise FileNotFoundError(
            f"cannot find the {PACKAGE} share directory: not a source checkout and the ament "
            f"index lookup failed ({exc}); export AMENT_PREFIX_PATH to the install prefix") from exc


def config_path(name: str) -> Path:
    return share_dir() / "config" / name


def urdf_path(name: str) -> Path:
    return share_dir() / "urdf" / name
