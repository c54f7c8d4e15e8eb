"""The package builds with colcon as ament_python and installs what `ros2 run` needs."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXECUTABLES = ["world", "servo_driver", "detector", "range_fusion", "controller", "recorder",
               "player", "scripted_motion", "procan"]
IGNORE = shutil.ignore_patterns(".venv", ".git", "build", "install", "log", "runs",
                                "__pycache__", "*.egg-info", ".pytest_cache")


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    ws = tmp_path_factory.mktemp("colcon_ws")
    shutil.copytree(ROOT, ws / "src" / "procan_ros", ignore=IGNORE)
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}"
    listed = subprocess.run(["colcon", "list"], cwd=ws, env=env, capture_output=True, text=True)
    build = subprocess.run(["colcon", "build", "--event-handlers", "console_direct-"], cwd=ws,
                           env=env, capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    return ws, listed.stdout


def installed_env(ws):
    prefix = ws / "install" / "procan_ros"
    env = dict(os.environ)
    site = next(prefix.glob("lib/python3*/site-packages"))
    env["PYTHONPATH"] = str(site)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(prefix), sys.prefix])
    return env


def test_colcon_sees_an_ament_python_package(workspace):
    _, listed = workspace
    assert "procan_ros" in listed and "(ros.ament_python)" in listed, listed


def test_executables_installed_to_lib_procan_ros(workspace):
    ws, _ = workspace
    lib = ws / "install" / "procan_ros" / "lib" / "procan_ros"
    for exe in EXECUTABLES:
        assert (lib / exe).is_file() and os.access(lib / exe, os.X_OK), exe


def test_share_files_found_through_the_ament_index(workspace):
    ws, _ = workspace
    code = ("from ament_index_python.packages import get_package_share_directory, get_package_prefix\n"
            "import pathlib\n"
            "share = pathlib.Path(get_package_share_directory('procan_ros'))\n"
            "print(share)\n"
            "assert (share / 'package.xml').is_file()\n"
            "assert (share / 'config' / 'robot.yaml').is_file()\n"
            "assert (share / 'config' / 'fastdds_shm.xml').is_file()\n"
            "assert (share / 'urdf' / 'procan.urdf').is_file()\n"
            "assert (share / 'urdf' / 'cubesat_1u.urdf').is_file()\n"
            "assert (share / 'models' / 'cubesat_detector_v2.pt').is_file()\n"
            "assert (share / 'bags' / 'sample_exp2_1' / 'bag' / 'metadata.yaml').is_file()\n"
            "prefix = pathlib.Path(get_package_prefix('procan_ros'))\n"
            "assert (prefix / 'lib' / 'procan_ros' / 'world').is_file()\n")
    out = subprocess.run([sys.executable, "-c", code], env=installed_env(ws), capture_output=True,
                         text=True, cwd=ws)
    assert out.returncode == 0, out.stderr
    assert str(ws / "install" / "procan_ros" / "share" / "procan_ros") in out.stdout


def test_installed_tree_runs_from_its_own_share(workspace):
    ws, _ = workspace
    lib = ws / "install" / "procan_ros" / "lib" / "procan_ros"
    code = "from procan_ros.resources import share_dir; print(share_dir())"
    out = subprocess.run([sys.executable, "-c", code], env=installed_env(ws), capture_output=True,
                         text=True, cwd=ws)
    assert out.stdout.strip() == str(ws / "install" / "procan_ros" / "share" / "procan_ros"), out.stderr
    # an installed node takes --ros-args and names a bad parameter (exit 2), as `ros2 run` would show
    bad = subprocess.run([str(lib / "range_fusion"), "--ros-args", "-p", "hypotheses:=0"],
                         env=installed_env(ws), capture_output=True, text=True, cwd=ws, timeout=60)
    assert bad.returncode == 2 and "hypotheses" in bad.stderr, bad.stderr
