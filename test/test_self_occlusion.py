"""The robot's own image (procan_ros/self_occlusion.py): its mask and the box edges next to it."""
import numpy as np

from procan_ros import dynamics as dyn
from procan_ros.self_occlusion import SelfOcclusion, occluded_edges
from procan_ros.target_estimator import Intrinsics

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
