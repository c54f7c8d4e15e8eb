"""Distances between PROCaN's own collision shapes (ROS-free).

The shapes are the URDF's collision boxes (:func:`procan_ros.dynamics.robot_urdf_text`: the base,
each link's shell, the camera housing, the cage's net panels). Checked: the base, link1 and link2
(the upper arm) against every shape three or more joints further out (the base counts as the
free-flyer joint): the base against the forearm, the wrist and the tool, link2 against the wrist's
last links and the tool. The forearm and the wrist's boxes are left out among themselves: they
overlap 2.5-5 cm in every pose (the wrist is more compact than its boxes). The boxes are coarse
elsewhere too: at the `stowed` fold the cage's panels overlap the base's box by 2.2 cm, so callers
compare a motion's distances with those of a reference pose (:meth:`SelfClearance.overlap_beyond`).

The world (PyBullet) does not simulate the robot's contact with itself, so a motion that passes the
arm through the base goes unseen there; the run summary reports it from the joint states
(``self_overlap_m``).

Frames and units: ``q`` is the free-flyer configuration (13,) in ``world`` (the distances do not
depend on the base pose); distances in m, negative when two boxes overlap (penetration depth).
"""
from __future__ import annotations

from typing import List, Optional, Tuple

import numpy as np
import pinocchio as pin

from procan_ros import dynamics as dyn


class SelfClearance:
    """Per-pair distances between the robot's non-adjacent collision shapes.

    ``model`` the free-flyer model (:func:`procan_ros.dynamics.build_model`); ``urdf_text`` the URDF
    it was built from (default: the shipped robot's)."""

    def __init__(self, model: pin.Model, urdf_text: Optional[str] = None):
        self.model = model
        self.data = model.createData()
        text = urdf_text if urdf_text is not None else dyn.robot_urdf_text(None, None)
        self.geom = pin.buildGeomFromUrdfString(model, text, pin.GeometryType.COLLISION)
        objs = self.geom.geometryObjects
        self.pairs: List[Tuple[str, str]] = []
        for i in range(len(objs)):
            for j in range(len(objs)):
                near, far = int(objs[i].parentJoint), int(objs[j].parentJoint)
                if near <= 3 and far - near >= 3:      # joints: 1 free flyer, 2 j1, 3 j2, ...
                    self.geom.addCollisionPair(pin.CollisionPair(i, j))
                    self.pairs.append((objs[i].name, objs[j].name))
        self.geom_data = self.geom.createData()

    def distances(self, q) -> np.ndarray:
        """Distance (m) of each checked pair (in :attr:`pairs` order) at configuration ``q``."""
        pin.updateGeometryPlacements(self.model, self.data, self.geom, self.geom_data,
                                     np.asarray(q, dtype=float))
        pin.computeDistances(self.geom, self.geom_data)
        return np.array([r.min_distance for r in self.geom_data.distanceResults])

    def overlap_beyond(self, joint_positions, reference_joints) -> Tuple[float, int, Optional[Tuple[str, str]]]:
        """The deepest a pair goes into each other over ``joint_positions`` (k, 6) (rad, j1..j6) beyond
        its overlap at ``reference_joints`` (6,) (0 for a pair clear there): (depth m ≥ 0, the
        index into ``joint_positions`` where it is deepest, the pair's names, None when 0)."""
        reference = np.asarray(reference_joints, dtype=float)
        ref = np.minimum(0.0, self.distances(dyn.configuration(joints=reference)))
        best, at, pair = 0.0, 0, None
        for k, joints in enumerate(np.asarray(joint_positions, dtype=float).reshape(-1, reference.size)):
            beyond = ref - self.distances(dyn.configuration(joints=joints))
            i = int(np.argmax(beyond))
            if beyond[i] > best:
                best, at, pair = float(beyond[i]), k, self.pairs[i]
        return best, at, pair
