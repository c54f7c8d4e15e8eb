"""Exact robot–CubeSat clearance (procan_ros/cube_clearance.py) on the URDF's collision boxes."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from procan_ros import dynamics as dyn
from procan_ros.cube_clearance import CubeClearance
from procan_ros.robot_config import load_robot_config

ROBOT = load_robot_config()
MODEL = dyn.build_model()
CLEAR = CubeClearance(MODEL, ROBOT.cubesat_edge)
Q = dyn.configuration(joints=[0.0, 1.2, 1.6, 0.0, -1.2, 0.0])
HALF = ROBOT.cubesat_edge / 2
# outer face of a cage panel across the tool axis (m, tcp frame): inner half width + the bar
PANEL = ROBOT.tool_cage["inner_width_m"] / 2 + ROBOT.tool_cage["bar_m"]


def tcp():
    return dyn.frame_pose(MODEL, MODEL.createData(), Q, "tcp")


def test_a_cube_beside_a_cage_panel_is_measured_exactly():
    """A face 2 mm off the side panel, level with the middle of the cage, where the cage points
    sampled before (mouth corners and edge midpoints, middle and rear corners) saw 2 cm of room:
    the exp2_1 approach that clipped the cube in the world although predicted 2 cm clear."""
    pose = tcp()
    for gap in (0.002, 0.010):
        centre = pose.act(np.array([-0.007, PANEL + HALF + gap, 0.0]))
        assert CLEAR(Q, centre, pose.rotation) == pytest.approx(gap, abs=2e-4)


def test_overlap_is_negative_and_the_cube_in_the_cage_is_clear():
    pose = tcp()
    inside_panel = pose.act(np.array([0.03, PANEL + HALF - 0.004, 0.0]))
    assert CLEAR(Q, inside_panel, pose.rotation) < 0.0
    # the captured cube, centred at the TCP inside the 0.14 m cage: clear of every panel
    assert CLEAR(Q, pose.translation, pose.rotation) == pytest.approx(
        ROBOT.tool_cage["inner_width_m"] / 2 - HALF, abs=2e-4)


def test_face_axes_turn_the_cube():
    """Yawed 45°, the cube's edge reaches √2 · half towards the panel."""
    pose = tcp()
    centre = pose.act(np.array([0.03, PANEL + HALF * np.sqrt(2) + 0.005, 0.0]))
    yawed = pose.rotation @ pin.exp3(np.array([0.0, 0.0, np.pi / 4]))
    assert CLEAR(Q, centre, yawed) == pytest.approx(0.005, abs=3e-4)
    assert CLEAR(Q, centre, pose.rotation) == pytest.approx(0.005 + HALF * (np.sqrt(2) - 1), abs=3e-4)


def test_every_collision_shape_is_checked():
    far = CLEAR.distances(Q, np.array([5.0, 0.0, 0.0]))
    assert len(far) == len(CLEAR.names) >= 8 and np.all(far > 4.0)
    assert any(n.startswith("base_link") for n in CLEAR.names)
