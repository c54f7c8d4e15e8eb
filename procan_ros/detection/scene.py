"""The detector's render scene: the world's camera, the real robot (capture cage) and the CubeSat.

A PyBullet DIRECT client holds PROCaN loaded from the shipped ``urdf/procan.urdf`` (through
:func:`procan_ros.dynamics.robot_urdf_text`, as the world does) at a fixed joint pose, and the 1U
CubeSat with the shipped geometry (``urdf/cubesat_1u.obj``, 10 cm cube) but a per-face texture
atlas. The CubeSat is placed directly in the ``camera_optical`` frame (z forward, x right, y down,
metres); poses that would cut through the cage's collision panels are rejected, so any occlusion
by the cage's edge rods is the one the world's camera sees. Rendering follows
:meth:`procan_ros.world_sim.ZeroGWorld.render` (TinyRenderer, same view/projection, same camera
model); where no body is hit the background image is composited (the world uses black).

Ground truth: the CubeSat's silhouette is the convex hull of its 8 projected corners
(:class:`procan_ros.world_sim.CameraModel`), clipped to the image; the box is that polygon's
bounding box in pixels (u_min, v_min, u_max, v_max; top-left pixel centre at (0, 0), so the image
spans [−0.5, W − 0.5]). It is exact (sub-pixel) and *amodal with respect to the cage rods* (the
thin rods may hide a strip of the box), and truncated at the image border.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import cv2
import numpy as np
import pybullet

from procan_ros import dynamics as dyn
from procan_ros.bullet_robot import BulletRobot, connect_zero_g
from procan_ros.detection import appearance as app
from procan_ros.resources import config_path, urdf_path
from procan_ros.world_sim import CameraModel

CUBE_HALF_M = 0.05
CAMERA_POSE_JOINTS = (0.0, 1.2, 2.2, 0.0, -0.6, 0.0)   # any pose: the CubeSat is placed in the camera frame
FAR_AWAY = [0.0, 0.0, -50.0]


def _camera_settings() -> dict:
    import yaml

    return yaml.safe_load(config_path("world.yaml").read_text())["camera"]


def silhouette_in_image(uv: np.ndarray, width: int, height: int) -> Tuple[np.ndarray, np.ndarray]:
    """(convex hull (N, 2), that hull clipped to the image [-0.5, width - 0.5] × [-0.5, height -
    0.5]) of projected points ``uv`` (px). The box of the clipped hull is the ground-truth box
    (:meth:`CubeSatScene.ground_truth_box`); it may have fewer than 3 vertices."""
    hull = cv2.convexHull(np.asarray(uv, np.float32)).reshape(-1, 2).astype(np.float64)
    return hull, clip_polygon(hull, -0.5, -0.5, width - 0.5, height - 0.5)


def clip_polygon(poly: np.ndarray, u0: float, v0: float, u1: float, v1: float) -> np.ndarray:
    """Sutherland–Hodgman clip of a convex polygon (N, 2) to the rectangle [u0, u1] × [v0, v1]."""
    def clip(pts, axis, bound, keep_less):
        out = []
        n = len(pts)
        for i in range(n):
            a, b = pts[i], pts[(i + 1) % n]
            ina = a[axis] <= bound if keep_less else a[axis] >= bound
            inb = b[axis] <= bound if keep_less else b[axis] >= bound
            if ina:
                out.append(a)
            if ina != inb:
                t = (bound - a[axis]) / (b[axis] - a[axis])
                out.append(a + t * (b - a))
        return out

    pts = [np.asarray(p, float) for p in poly]
    for axis, bound, less in ((0, u0, False), (0, u1, True), (1, v0, False), (1, v1, True)):
        if not pts:
            break
        pts = clip(pts, axis, bound, less)
    return np.array(pts).reshape(-1, 2)


@dataclass
class RenderResult:
    image: np.ndarray                 # RGB uint8 (H, W, 3), sensor effects applied
    box: Optional[np.ndarray]         # (4,) u_min, v_min, u_max, v_max (px) or None (no CubeSat)
    visible_px: int                   # CubeSat pixels in the segmentation mask
    silhouette_area_px: float         # area of the unclipped silhouette polygon (px²)
    distance_m: float                 # camera to CubeSat centre


class DetectorScene:
    """Renders CubeSat images from the eye-in-hand camera. One PyBullet client per instance."""

    def __init__(self, width: int = 853, height: int = 480, fov_diagonal_deg: float = 90.0):
        cam = _camera_settings()
        self.camera = CameraModel.from_diagonal_fov(int(width), int(height), float(fov_diagonal_deg))
        self.near, self.far = float(cam["near_m"]), float(cam["far_m"])
        self.client = connect_zero_g(1e-3)
        self._tmp = tempfile.mkdtemp(prefix="procan_det_")
        try:
            self._build()
        except Exception:
            self.close()
            raise

    def _build(self) -> None:
        c = self.client
        self.robot = BulletRobot.load(c, dyn.robot_urdf_text())
        self.robot.reset((0, 0, 0), (0, 0, 0, 1), CAMERA_POSE_JOINTS)
        pos, quat = self.robot.frame_pose("camera_optical")
        self.cam_pos = np.array(pos)
        self.cam_rot = np.array(pybullet.getMatrixFromQuaternion(quat)).reshape(3, 3)  # optical -> world
        shutil.copy(urdf_path("cubesat_1u.urdf"), os.path.join(self._tmp, "cubesat.urdf"))
        with open(os.path.join(self._tmp, "cubesat_1u.obj"), "w") as fh:
            fh.write(app.atlas_obj(urdf_path("cubesat_1u.obj").read_text()))
        self.cube = pybullet.loadURDF(os.path.join(self._tmp, "cubesat.urdf"), FAR_AWAY, [0, 0, 0, 1],
                                      flags=pybullet.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        self.textures: Dict[str, int] = {}
        lib = app.face_library()
        for name, faces in {**app.TRAIN_LOOKS, **app.SHIFTED_LOOKS}.items():
            path = os.path.join(self._tmp, f"{name}.png")
            cv2.imwrite(path, cv2.cvtColor(app.atlas(faces, lib), cv2.COLOR_RGB2BGR))
            self.textures[name] = pybullet.loadTexture(path, physicsClientId=c)
        # deployable tape antennas: visual-only thin strips, moved with the CubeSat when used
        self.antennas = []
        for _ in range(4):
            vis = pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=[0.0015, 0.0004, 0.085],
                                             rgbaColor=[0.8, 0.7, 0.4, 1], physicsClientId=c)
            self.antennas.append(pybullet.createMultiBody(0, -1, vis, FAR_AWAY, physicsClientId=c))
        cam = self.camera
        target = self.cam_pos + self.cam_rot[:, 2]
        self.view = pybullet.computeViewMatrix(self.cam_pos.tolist(), target.tolist(), (-self.cam_rot[:, 1]).tolist())
        self.proj = pybullet.computeProjectionMatrixFOV(cam.vertical_fov_deg, cam.width / cam.height,
                                                        self.near, self.far)

    def close(self) -> None:
        if getattr(self, "client", None) is not None:
            pybullet.disconnect(self.client)
            self.client = None
        if getattr(self, "_tmp", None):
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ geometry
    def to_world(self, p_optical: np.ndarray) -> np.ndarray:
        return self.cam_pos + self.cam_rot @ np.asarray(p_optical, float)

    def set_cube(self, p_optical, quat_optical) -> None:
        """Place the CubeSat centre at ``p_optical`` (m) with orientation ``quat_optical`` (x y z w),
        both in the ``camera_optical`` frame."""
        r_oc = np.array(pybullet.getMatrixFromQuaternion(list(quat_optical))).reshape(3, 3)
        r_wc = self.cam_rot @ r_oc
        q = _quat_from_matrix(r_wc)
        pybullet.resetBasePositionAndOrientation(self.cube, self.to_world(p_optical).tolist(), q.tolist(),
                                                 physicsClientId=self.client)
        self._cube_r_oc = r_oc
        self._cube_p_oc = np.asarray(p_optical, float)

    def hide_cube(self) -> None:
        pybullet.resetBasePositionAndOrientation(self.cube, FAR_AWAY, [0, 0, 0, 1], physicsClientId=self.client)
        self._cube_p_oc = None

    def cube_hits_robot(self) -> bool:
        """True when the CubeSat's collision box overlaps the robot's (the cage's net panels)."""
        pybullet.performCollisionDetection(physicsClientId=self.client)
        pts = pybullet.getClosestPoints(self.cube, self.robot.body, 0.0, physicsClientId=self.client)
        return any(p[8] < 0 for p in pts)

    def corners_optical(self) -> np.ndarray:
        s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * CUBE_HALF_M
        return self._cube_p_oc + s @ self._cube_r_oc.T

    def ground_truth_box(self):
        """(box or None, silhouette area px², area inside the image px²): see the module docstring.
        The box is None when the CubeSat is hidden, behind the near plane, or outside the image."""
        if self._cube_p_oc is None:
            return None, 0.0, 0.0
        corners = self.corners_optical()
        if np.any(corners[:, 2] <= self.near + 1e-3):
            return None, 0.0, 0.0
        uv = np.array([self.camera.project(p) for p in corners], np.float64)
        hull, clipped = silhouette_in_image(uv, self.camera.width, self.camera.height)
        area = float(cv2.contourArea(hull.astype(np.float32)))
        if len(clipped) < 3:
            return None, area, 0.0
        inside = float(cv2.contourArea(clipped.astype(np.float32)))
        box = np.array([clipped[:, 0].min(), clipped[:, 1].min(), clipped[:, 0].max(), clipped[:, 1].max()])
        return box, area, inside

    def set_antennas(self, specs) -> None:
        """Tape antennas: list of (attach point on the cube in its frame (m), direction in the cube
        frame, RGBA); the rest are hidden."""
        for k, body in enumerate(self.antennas):
            if k >= len(specs) or self._cube_p_oc is None:
                pybullet.resetBasePositionAndOrientation(body, FAR_AWAY, [0, 0, 0, 1], physicsClientId=self.client)
                continue
            attach, direction, rgba = specs[k]
            d = np.asarray(direction, float) / np.linalg.norm(direction)
            centre_c = np.asarray(attach, float) + 0.085 * d
            p_o = self._cube_p_oc + self._cube_r_oc @ centre_c
            z = self._cube_r_oc @ d
            x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
            x /= np.linalg.norm(x)
            r_o = np.column_stack([x, np.cross(z, x), z])
            q = _quat_from_matrix(self.cam_rot @ r_o)
            pybullet.resetBasePositionAndOrientation(body, self.to_world(p_o).tolist(), q.tolist(),
                                                     physicsClientId=self.client)
            pybullet.changeVisualShape(body, -1, rgbaColor=list(rgba), physicsClientId=self.client)

    # ------------------------------------------------------------------ render
    def render(self, look: str, light: app.Lighting, background: Optional[np.ndarray],
               sensor: Optional[app.SensorEffects], rng: np.random.Generator) -> RenderResult:
        c = self.client
        pybullet.changeVisualShape(self.cube, -1, textureUniqueId=self.textures[look], rgbaColor=[1, 1, 1, 1],
                                   physicsClientId=c)
        W, H = self.camera.width, self.camera.height
        _, _, rgba, _, seg = pybullet.getCameraImage(
            W, H, self.view, self.proj, renderer=pybullet.ER_TINY_RENDERER,
            lightDirection=light.direction, lightColor=light.colour, lightAmbientCoeff=light.ambient,
            lightDiffuseCoeff=light.diffuse, lightSpecularCoeff=light.specular, shadow=light.shadow,
            physicsClientId=c)
        img = np.asarray(rgba, dtype=np.uint8).reshape(H, W, 4)[:, :, :3].copy()
        seg = np.asarray(seg).reshape(H, W)
        empty = seg < 0
        if background is not None:
            img[empty] = background[empty]
        else:
            img[empty] = (4, 4, 8)
        visible = int(np.count_nonzero((seg & ((1 << 24) - 1)) == self.cube)) if self._cube_p_oc is not None else 0
        box, area, _ = self.ground_truth_box()
        if sensor is not None:
            img = app.apply_sensor(img, sensor, rng)
        dist = float(np.linalg.norm(self._cube_p_oc)) if self._cube_p_oc is not None else float("nan")
        return RenderResult(img, box, visible, area, dist)


def _quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """Rotation matrix → quaternion (x, y, z, w)."""
    m = np.asarray(r, float)
    t = np.trace(m)
    if t > 0:
        s = 0.5 / np.sqrt(t + 1.0)
        q = [(m[2, 1] - m[1, 2]) * s, (m[0, 2] - m[2, 0]) * s, (m[1, 0] - m[0, 1]) * s, 0.25 / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
        q[3] = (m[k, j] - m[j, k]) / s
    q = np.array(q)
    return q / np.linalg.norm(q)
