"""The robot's clearance from itself: the base and the upper arm against the arm's far links."""
import numpy as np
import pytest

from procan_ros import dynamics as dyn
from procan_ros.robot_config import load_robot_config
from procan_ros.self_clearance import SelfClearance

# exp3's pre-capture pose of the plan the whole graph used (main a28ed45): the cage below the
# cube, pointing up; the wrist's J4 at the base's top face (z = 0.10 m)
EXP3_PRE_CAPTURE = [-0.4, 1.63, -2.39, -0.51, 2.12, -0.42]


@pytest.fixture(scope="module")
def clearance():
    return SelfClearance(dyn.build_model())


def test_pairs_are_the_base_and_upper_arm_against_the_far_links(clearance):
    pairs = set(clearance.pairs)
    assert ("base_link_0", "link4_0") in pairs and ("base_link_0", "link6_1") in pairs
    assert ("link2_0", "link6_0") in pairs
    # neighbours, and the forearm against the wrist (their boxes overlap in every pose), are not
    assert ("base_link_0", "link1_0") not in pairs and ("base_link_0", "link2_0") not in pairs
    assert ("link3_0", "link5_0") not in pairs and ("link4_0", "link6_0") not in pairs


def test_the_stowed_fold_is_the_reference_and_an_upright_arm_is_clear(clearance):
    stowed = load_robot_config().pose("stowed")
    d = clearance.distances(dyn.configuration(joints=stowed))
    assert d.min() < -0.02                       # the cage's boxes overlap the base's there
    depth, _, pair = clearance.overlap_beyond([stowed, [0.0] * 6], stowed)
    assert depth == 0.0 and pair is None
    assert clearance.distances(dyn.configuration(joints=np.zeros(6))).min() > 0.05


def test_a_wrist_inside_the_base_is_measured(clearance):
    stowed = load_robot_config().pose("stowed")
    poses = [stowed, EXP3_PRE_CAPTURE, stowed]
    depth, at, pair = clearance.overlap_beyond(poses, stowed)
    assert at == 1 and pair[0] == "base_link_0" and pair[1].startswith("link4")
    assert 0.04 < depth < 0.06                   # 5.6 cm overlap, 1.1 cm of it at the stowed fold too
    # the base pose does not matter
    q = dyn.configuration(base_position=[0.3, -0.2, 0.1], base_quaternion=np.array([0.1, 0.2, 0.3, 0.927]) / np.linalg.norm([0.1, 0.2, 0.3, 0.927]),
                          joints=np.asarray(EXP3_PRE_CAPTURE))
    assert np.allclose(clearance.distances(q),
                       clearance.distances(dyn.configuration(joints=np.asarray(EXP3_PRE_CAPTURE))), atol=1e-9)
