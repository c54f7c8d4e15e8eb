"""Exact clearance between PROCaN's collision geometry and the CubeSat (ROS-free).

The robot's collision shapes are the URDF's (:func:`procan_ros.dynamics.robot_urdf_text`: the base,
each link's shell, the camera housing and the four net panels of the capture cage, all boxes);
the CubeSat is a box of its edge. Distances come from Pinocchio's geometry layer (coal/hpp-fcl
GJK-EPA), so a cube edge between two panel corners is not missed as it is by sampled points.

Frames and units: ``q`` is the free-flyer configuration (13,) in ``world``; the cube's centre (m)
and face axes (columns of a rotation matrix) are in ``world``; distances in m, negative when the
shapes overlap (penetration depth).
"""
from __future__ import annotations

from typing import Optional

import coal
import numpy as np
import pinocchio as pin

from procan_ros import dynamics as dyn


class CubeClearance:
    """Least distance from the robot to a cube of ``edge`` m.

    ``model`` the free-flyer model (:func:`procan_ros.dynamics.build_model`); ``urdf_text`` the
    URDF it was built from (default: the shipped robot's)."""

    def __init__(self, model: pin.Model, edge: float, urdf_text: Optional[str] = None):
        self.model = model
        self.data = model.createData()
        text = urdf_text if urdf_text is not None else dyn.robot_urdf_text(None, None)
        self.geom = pin.buildGeomFromUrdfString(model, text, pin.GeometryType.COLLISION)
        robot_ids = list(range(len(self.geom.geometryObjects)))
        self.cube_id = self.geom.addGeometryObject(
            pin.GeometryObject("cubesat", 0, pin.SE3.Identity(), coal.Box(edge, edge, edge)))
        for i in robot_ids:
            self.geom.addCollisionPair(pin.CollisionPair(i, self.cube_id))
        self.geom_data = self.geom.createData()
        self.names = [self.geom.geometryObjects[i].name for i in robot_ids]
        # the shapes a cube held in the cage is not checked against: the four net panels, which
        # are the tool link's collision boxes after its first, the camera housing
        # (procan_ros/urdf_builder.py)
        tool = [i for i in robot_ids if self.geom.geometryObjects[i].parentJoint == model.njoints - 1]
        self.holder_free = np.array([i not in tool[1:] for i in robot_ids])

    def distances(self, q, centre, axes=np.eye(3)) -> np.ndarray:
        """Distance (m) of each robot collision shape (in :attr:`names` order) to the cube."""
        self.geom.geometryObjects[self.cube_id].placement = pin.SE3(np.asarray(axes, dtype=float),
                                                                     np.asarray(centre, dtype=float))
        pin.updateGeometryPlacements(self.model, self.data, self.geom, self.geom_data,
                                     np.asarray(q, dtype=float))
        pin.computeDistances(self.geom, self.geom_data)
        return np.array([r.min_distance for r in self.geom_data.distanceResults])

    def __call__(self, q, centre, axes=np.eye(3)) -> float:
        """Least distance (m) from the robot to the cube; negative when they overlap."""
        return float(np.min(self.distances(q, centre, axes)))
