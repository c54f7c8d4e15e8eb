"""ament_python setup for procan_ros: executables go to lib/procan_ros (see setup.cfg)."""
import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "procan_ros"
NODES = ["world", "servo_driver", "detector", "range_fusion", "controller", "recorder", "player",
         "scripted_motion"]


def share(sub, pattern):
    files = [f for f in glob(pattern) if os.path.isfile(f) and not f.endswith(".gitkeep")]
    return [(f"share/{PACKAGE}/{sub}", files)] if files else []


def share_tree(top):
    """Every file below ``top`` (e.g. the sample bags), keeping the directory layout."""
    return [(f"share/{PACKAGE}/{d}", [os.path.join(d, f) for f in files])
            for d, _, files in os.walk(top) if files]


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *share("config", "config/*.*"),
        *share("config/scenarios", "config/scenarios/*.yaml"),
        *share("urdf", "urdf/*.*"),
        *share("models", "models/*.*"),
        *share_tree("bags"),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="procan_ros developers",
    maintainer_email="procan-dev@example.com",
    description="ROS 2 graph simulating and controlling the PROCaN free-floating space robot",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [f"{n} = {PACKAGE}.nodes.{n}:main" for n in NODES]
        + [f"procan = {PACKAGE}.cli:main"],
    },
)
