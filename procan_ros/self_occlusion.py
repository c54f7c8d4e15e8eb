"""Where PROCaN's own body hides the CubeSat in the camera image (ROS-free).

The camera rides on the wrist, and close in (exp1's approach past the light base) the base and the
arm's links come between it and the cube: the detector's box is then the visible part of the cube,
cut by the occluder, or reaches over the occluder (measured in exp1, two-cloud runs, 13.8-15.5 s:
edges 37-119 px off while the others fitted within 1 px). A box edge next to the robot's own
image is therefore not the cube's silhouette edge, just as an edge at the image border is not
(:class:`procan_ros.target_estimator.TargetTracker` drops both).

The robot's image is the union of its visual boxes (the URDF's, the ones the world renders),
projected with the pinhole intrinsics: each box clipped to the half-space ``near_m`` in front of the
camera (the renderer's near plane; what lies closer is not drawn), the convex hull of the clipped
box's corners filled. A box the camera sits in (its housing) is left out.

Frames and units: ``q`` the free-flyer configuration (13,) in ``world``; camera pose
(position m, rotation) of ``camera_optical`` in ``world`` (z forward); pixels as in
:mod:`procan_ros.target_estimator` (u right, v down).
"""
from __future__ import annotations

import itertools
from typing import Optional, Sequence

import cv2
import numpy as np
import pinocchio as pin

from procan_ros import dynamics as dyn

DEFAULT_MARGIN_PX = 4.0   # the range_fusion node's self_occlusion_margin_px (px; 0: off)
_SIGNS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))   # (8, 3) box corners
_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8)
          if np.count_nonzero(_SIGNS[a] != _SIGNS[b]) == 1]                # the box's 12 edges


def clip_to_near_plane(corners: np.ndarray, near_m: float) -> np.ndarray:
    """(n, 3) the corners of a convex box (``corners`` (8, 3), camera_optical, m; ordered as
    ``_SIGNS``) cut by the plane z = ``near_m``: those in front of it and where the box's edges
    cross it. Their convex hull is the part of the box in front of the plane."""
    z = corners[:, 2]
    kept = [corners[z >= near_m]]
    for a, b in _EDGES:
        if (z[a] >= near_m) != (z[b] >= near_m):
            f = (near_m - z[a]) / (z[b] - z[a])
            kept.append((corners[a] + f * (corners[b] - corners[a]))[None])
    return np.concatenate(kept)


class SelfOcclusion:
    """The image mask of the robot's own visual boxes.

    ``model`` the free-flyer model (:func:`procan_ros.dynamics.build_model`); ``urdf_text`` the
    URDF it was built from (default: the shipped robot's)."""

    def __init__(self, model: pin.Model, urdf_text: Optional[str] = None, near_m: float = 0.01):
        self.model = model
        self.data = model.createData()
        text = urdf_text if urdf_text is not None else dyn.robot_urdf_text(None, None)
        self.geom = pin.buildGeomFromUrdfString(model, text, pin.GeometryType.VISUAL)
        self.geom_data = self.geom.createData()
        self.half = [np.asarray(o.geometry.halfSide, dtype=float) for o in self.geom.geometryObjects]
        self.near_m = near_m

    def mask(self, q, camera, intrinsics) -> np.ndarray:
        """(height, width) bool: pixels where the robot's own boxes are seen from ``camera``."""
        k = intrinsics
        out = np.zeros((k.height, k.width), dtype=np.uint8)
        g = 4.0 * max(k.width, k.height)   # px: a guard rectangle this far around the image
        lo, hi = np.array([-g, -g]), np.array([k.width + g, k.height + g])
        frame = np.array([lo, [hi[0], lo[1]], hi, [lo[0], hi[1]]], dtype=np.float32)
        pin.updateGeometryPlacements(self.model, self.data, self.geom, self.geom_data, np.asarray(q, dtype=float))
        cam_p, cam_r = np.asarray(camera[0], dtype=float), np.asarray(camera[1], dtype=float)
        for placement, half in zip(self.geom_data.oMg, self.half):
            rot, pos = np.array(placement.rotation), np.array(placement.translation)
            if np.all(np.abs(rot.T @ (cam_p - pos)) <= half):
                continue                                   # the camera's own housing
            corners = (cam_r.T @ ((_SIGNS * half) @ rot.T + pos - cam_p).T).T   # (8, 3) camera_optical
            if np.all(corners[:, 2] < self.near_m):
                continue                                   # all behind the near plane
            front = clip_to_near_plane(corners, self.near_m)
            uv = np.column_stack([k.fx * front[:, 0] / front[:, 2] + k.cx, k.fy * front[:, 1] / front[:, 2] + k.cy])
            hull = cv2.convexHull(uv.astype(np.float32))
            if np.any(hull < lo) or np.any(hull > hi):        # keep cv2's int32 arithmetic sane:
                area, hull = cv2.intersectConvexConvex(hull, frame)   # the part within the guard
                if hull is None or len(hull) < 3 or not area > 0:
                    continue
            cv2.fillConvexPoly(out, np.round(hull).astype(np.int32), 1)
        return out.astype(bool)

    def edges(self, q, camera, intrinsics, box: Sequence[float], margin_px: float) -> np.ndarray:
        """(4,) bool: :func:`occluded_edges` of ``box`` in this configuration's :meth:`mask`."""
        return occluded_edges(self.mask(q, camera, intrinsics), box, margin_px)


def occluded_edges(mask: np.ndarray, box: Sequence[float], margin_px: float) -> np.ndarray:
    """(4,) bool: which edges of ``box`` (u_min, v_min, u_max, v_max; px) have the robot's image
    (``mask``, :meth:`SelfOcclusion.mask`) within ``margin_px`` of them, along the box's side."""
    h, w = mask.shape
    u0, v0, u1, v1 = (float(x) for x in box)
    m = float(margin_px)

    def strip(ua, ub, va, vb) -> bool:
        ia, ib = max(0, int(np.floor(ua))), min(w, int(np.ceil(ub)) + 1)
        ja, jb = max(0, int(np.floor(va))), min(h, int(np.ceil(vb)) + 1)
        return ia < ib and ja < jb and bool(mask[ja:jb, ia:ib].any())

    return np.array([strip(u0 - m, u0 + m, v0 - m, v1 + m), strip(u0 - m, u1 + m, v0 - m, v0 + m),
                     strip(u1 - m, u1 + m, v0 - m, v1 + m), strip(u0 - m, u1 + m, v1 - m, v1 + m)])
