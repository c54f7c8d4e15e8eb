"""urdf/*.urdf: generated from config/robot.yaml, and what the URDF says about the robot."""
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from procan_ros import dynamics as dyn
from procan_ros.resources import urdf_path
from procan_ros.robot_config import JOINT_NAMES, load_robot_config
from procan_ros.urdf_builder import (box_shell_inertia, build_cubesat_urdf, build_robot_urdf,
                                     solid_box_inertia)


def test_shipped_urdfs_are_the_generated_ones():
    cfg = load_robot_config()
    assert urdf_path("procan.urdf").read_text() == build_robot_urdf(cfg), \
        "urdf/procan.urdf is stale: run `./procan urdf`"
    assert urdf_path("cubesat_1u.urdf").read_text() == build_cubesat_urdf(cfg)


def test_joints_carry_the_servo_limits():
    cfg = load_robot_config()
    root = ET.fromstring(urdf_path("procan.urdf").read_text())
    joints = {j.get("name"): j for j in root.findall("joint")}
    for i, name in enumerate(JOINT_NAMES):
        j = joints[name]
        assert j.get("type") == "revolute"
        lim = j.find("limit")
        assert float(lim.get("lower")) == pytest.approx(-math.pi)
        assert float(lim.get("upper")) == pytest.approx(math.pi)
        assert float(lim.get("effort")) == pytest.approx(cfg.effort_limit[i])
        assert float(lim.get("velocity")) == pytest.approx(cfg.velocity_limit[i])
    for frame in ("tool", "tcp", "camera_optical", "laser"):
        assert joints[f"{frame}_joint"].get("type") == "fixed"
    # every link has an explicit inertial (PyBullet would make a missing one 1 kg)
    assert all(link.find("inertial") is not None for link in root.findall("link"))


def test_shell_and_solid_inertia_formulas():
    # thin cubic shell of side a: I = 5 m a^2 / 18 about any central axis
    np.testing.assert_allclose(box_shell_inertia(1.0, (1, 1, 1)), [5 / 18] * 3)
    np.testing.assert_allclose(solid_box_inertia(6.0, (1, 1, 1)), [1.0] * 3)
    # long thin tube along x: I_yy ~ m L^2 / 12 * (shell of ends negligible) bounds
    i = box_shell_inertia(1.0, (1.0, 0.01, 0.01))
    assert i[1] == pytest.approx(1 / 12, rel=0.02)


def test_frames_sit_where_the_spec_puts_them():
    cfg = load_robot_config()
    model = dyn.build_model()
    data = model.createData()
    q = dyn.configuration(joints=cfg.pose("extended"))
    cam = dyn.frame_pose(model, data, q, "camera_optical")
    tcp = dyn.frame_pose(model, data, q, "tcp")
    j6 = dyn.frame_pose(model, data, q, "link6")
    # TCP 12.8 cm in front of the camera, along the optical axis (z)
    np.testing.assert_allclose(tcp.translation - cam.translation, 0.128 * cam.rotation[:, 2], atol=1e-9)
    # camera 38 mm off the J6 axis (link6 z)
    offset = cam.translation - j6.translation
    radial = offset - (offset @ j6.rotation[:, 2]) * j6.rotation[:, 2]
    assert np.linalg.norm(radial) == pytest.approx(0.038)
    # at q = 0 the arm is straight along base +x: tool at 0.116 + 0.23 + 0.1721 + 0.0205 - 0.0019 + 0.0884
    tool0 = dyn.frame_pose(model, data, dyn.configuration(), "tool").translation
    assert tool0[0] == pytest.approx(0.6251)


def test_cubesat_urdf():
    root = ET.fromstring(urdf_path("cubesat_1u.urdf").read_text())
    (link,) = root.findall("link")
    assert float(link.find("inertial/mass").get("value")) == 2.0
    assert link.find("collision/geometry/box").get("size") == "0.1 0.1 0.1"
    assert float(link.find("inertial/inertia").get("ixx")) == pytest.approx(2.0 * 0.01 / 6)
