"""The robot's own image (procan_ros/self_occlusion.py): its mask and the box edges next to it."""
import numpy as np
import pinocchio as pin
import pybullet
import pytest

from procan_ros import dynamics as dyn
from procan_ros.scenario import load_scenario
from procan_ros.self_occlusion import _SIGNS, SelfOcclusion, clip_to_near_plane, occluded_edges
from procan_ros.target_estimator import Intrinsics
from procan_ros.world_sim import SPACE_RGB, ZeroGWorld

K = Intrinsics(489.4, 489.4, 426.5, 240.0, 853, 480)


def test_edges_next_to_the_mask_are_occluded_and_only_those():
    mask = np.zeros((480, 853), dtype=bool)
    box = (300.0, 150.0, 500.0, 330.0)
    assert not occluded_edges(mask, box, 4.0).any()
    mask[160:320, 0:298] = True                       # left of the box, 2 px from its left edge
    assert occluded_edges(mask, box, 4.0).tolist() == [True, False, False, False]
    assert not occluded_edges(mask, box, 1.0).any()   # farther than the margin
    mask[0:149, 250:490] = True                       # and above it
    assert occluded_edges(mask, box, 4.0).tolist() == [True, True, False, False]
    mask[:] = False
    mask[200:220, 400:420] = True                     # inside the box, away from its edges
    assert not occluded_edges(mask, box, 4.0).any()


def _camera(model, data, q):
    se3 = dyn.frame_pose(model, data, q, "camera_optical")
    return np.array(se3.translation), np.array(se3.rotation)


def test_the_mask_holds_what_the_camera_sees_of_the_robot():
    """At the stowed fold the camera looks along the cage over the base: the cage's rods come
    into the image's top and bottom edges, the bus fills its lower left (as the world renders
    them), and the middle is free."""
    model = dyn.build_model()
    data = model.createData()
    occ = SelfOcclusion(model)
    q = dyn.configuration([0, 0, 0], [0, 0, 0, 1], [0.0, 2.6, 2.6, 1.5708, 0.0, 0.0])
    mask = occ.mask(q, _camera(model, data, q), K)
    assert mask.shape == (480, 853)
    assert not mask[200:280, 380:470].any()           # the middle: free
    assert mask[:40, 160:240].any() and mask[:40, 615:695].any() and mask[-40:, 615:695].any()   # rods
    assert not mask[:40, 300:560].any()               # between the rods
    assert mask[-60:, :300].all()                     # the bus
    assert occ.edges(q, _camera(model, data, q), K, (380, 200, 470, 280), 4.0).tolist() == [False] * 4


def test_a_box_cut_by_the_near_plane_keeps_only_its_part_in_front():
    """A cube of half 0.05 m centred on the camera's plane, cut at z = 0.01: its four far corners
    and the four points where its edges cross the plane, nothing behind it."""
    corners = _SIGNS * 0.05
    front = clip_to_near_plane(corners, 0.01)
    assert front.shape == (8, 3) and np.all(front[:, 2] >= 0.01 - 1e-12)
    assert sorted(np.round(front[:, 2], 6).tolist()) == [0.01] * 4 + [0.05] * 4
    assert np.allclose(np.abs(front[:, :2]), 0.05)
    assert np.allclose(clip_to_near_plane(corners + [0, 0, 1.0], 0.01), corners + [0, 0, 1.0])   # all in front
    # a tilted box (edges of all three directions cross the plane): what is kept is the box cut by
    # the plane, its points on the box's surface and none behind
    rot = np.array(pin.rpy.rpyToMatrix(0.4, -0.3, 0.7))
    tilted = (_SIGNS * [0.05, 0.03, 0.08]) @ rot.T + [0.0, 0.0, 0.02]
    front = clip_to_near_plane(tilted, 0.01)
    local = (front - [0.0, 0.0, 0.02]) @ rot
    assert np.all(front[:, 2] >= 0.01 - 1e-12) and np.all(np.abs(local) <= np.array([0.05, 0.03, 0.08]) + 1e-12)
    assert np.count_nonzero(np.isclose(front[:, 2], 0.01)) >= 3


# Configurations (free-flyer q) from whole-graph runs: exp5 at 7.48 s, link3 reaching from behind
# the camera to 1.6 cm in front of it beside the lens (clamped to the near plane instead of cut,
# its corners once masked the whole image); exp1 at 14.0 s, the base and link3 over most of the
# image (hulls far beyond it); the stowed fold.
_SEEN_FROM = (
    [0.0075, 0.0009, -0.0032, -0.0063, 0.1323, 0.0126, 0.9911, 0.0, 2.9974, 1.4145, 2.4851, 2.1691, -0.0044],
    [0.0261, 0.0072, 0.0112, -0.1267, 0.6713, -0.0879, 0.7249, 0.0982, 2.6172, -1.8071, -1.6383, -1.05, -1.5275],
    [0, 0, 0, 0, 0, 0, 1, 0.0, 2.6, 2.6, 1.5708, 0.0, 0.0],
)


@pytest.fixture(scope="module")
def world_without_target():
    scenario = load_scenario("exp5")
    scenario.world["camera"]["pixel_noise_std"] = 0.0
    world = ZeroGWorld(scenario)
    pybullet.resetBasePositionAndOrientation(world.target, [5, 5, 5], [0, 0, 0, 1], physicsClientId=world.client)
    yield world
    world.close()


@pytest.mark.parametrize("q", _SEEN_FROM, ids=["exp5 7.48 s", "exp1 14.0 s", "stowed"])
def test_the_mask_is_what_the_world_renders_of_the_robot(world_without_target, q):
    """Against the world's own image of the robot (the target moved away, no pixel noise): every
    robot pixel but at most 0.1 % of the image (edge pixels) is masked, and the mask reaches at most 0.5 % of the image beyond it (edge
    pixels; measured 0.09 %). Hulls reaching far out of the image are cut to a guard rectangle
    around it: clamping their corners into it bent them (2.3 % beyond in exp1 at 14 s)."""
    world, q = world_without_target, np.asarray(q, dtype=float)
    world.robot.reset(q[:3], q[3:7], q[7:])
    robot = np.any(world.render() != np.array(SPACE_RGB, dtype=np.uint8), axis=2)
    cam = world.camera
    mask = SelfOcclusion(dyn.build_model()).mask(q, world.camera_pose(), Intrinsics.from_matrix(cam.k, cam.width, cam.height))
    assert robot.any()
    assert (robot & ~mask).mean() < 0.001
    assert (mask & ~robot).mean() < 0.005
