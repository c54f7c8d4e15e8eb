"""The PyBullet zero-gravity world of a capture scenario (ROS-free; the ``world`` node wraps it).

Frames: ``world`` is PyBullet's frame and equals the base pose at t = 0 (the base starts at the
origin, unrotated, at rest). Units SI. The world holds:

* PROCaN, free-floating, zero damping, joints driven by the hobby-servo plant of
  :func:`procan_ros.servo_model.servo_plant` from the latest pulse widths (one per channel);
* the 1U CubeSat at the scenario's pose and twist, textured (solar cells, rails);
* sensors: the eye-in-hand camera (``camera_optical``, C930e-like intrinsics), the laser range
  finder (ray cast along ``laser`` +x), joint encoders, base pose (ground truth odometry);
* the capture tool: closing it locks the CubeSat to ``link6`` with a fixed constraint when the
  CubeSat centre is within ``capture.tolerance_m`` of the TCP; otherwise nothing happens (the
  attempt is recorded). Tool/link contacts with the CubeSat are counted as collision events.
"""
from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from typing import List, Optional, Tuple

import cv2
import numpy as np
import pybullet

from procan_ros import dynamics as dyn
from procan_ros.bullet_robot import BulletRobot, connect_zero_g, zero_damping
from procan_ros.cubesat_texture import face_texture
from procan_ros.robot_config import RobotConfig, load_robot_config
from procan_ros.scenario import Scenario
from procan_ros.servo_model import ServoConfig, angles_to_pulses, load_servo_config, servo_plant
from procan_ros.resources import urdf_path


SPACE_RGB = (4, 4, 8)


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics (px) of an image of ``width`` × ``height``; principal point at the image
    centre, ((W − 1)/2, (H − 1)/2) with pixel centres at integer coordinates."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_diagonal_fov(cls, width: int, height: int, fov_diagonal_deg: float) -> "CameraModel":
        f = 0.5 * math.hypot(width, height) / math.tan(math.radians(fov_diagonal_deg) / 2)
        # PyBullet's symmetric frustum puts the optical axis at the image centre, which in the
        # ROS/OpenCV pixel-centre convention is ((W - 1) / 2, (H - 1) / 2)
        return cls(int(width), int(height), f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def k(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def vertical_fov_deg(self) -> float:
        return math.degrees(2 * math.atan(self.height / 2 / self.fy))

    def project(self, point_optical: np.ndarray) -> np.ndarray:
        """Pixel (u, v) of a point in the ``camera_optical`` frame (z forward)."""
        x, y, z = point_optical
        return np.array([self.fx * x / z + self.cx, self.fy * y / z + self.cy])


@dataclass
class CaptureAttempt:
    time: float
    distance_m: float
    captured: bool


@dataclass
class WorldState:
    """Sensor-free truth at the current time (world frame)."""

    time: float
    joint_position: np.ndarray
    joint_velocity: np.ndarray
    joint_effort: np.ndarray
    base_position: np.ndarray
    base_quaternion: np.ndarray
    base_linear_velocity: np.ndarray   # world axes
    base_angular_velocity: np.ndarray  # world axes
    target_position: np.ndarray
    target_quaternion: np.ndarray
    tcp_position: np.ndarray
    captured: bool


class ZeroGWorld:
    """A scenario's physics: step it with :meth:`advance`, drive it with :meth:`set_pulses`."""

    def __init__(self, scenario: Scenario, robot_cfg: RobotConfig | None = None,
                 servo_cfg: ServoConfig | None = None):
        self.scenario = scenario
        self.cfg = robot_cfg or load_robot_config()
        self.servo = servo_cfg or load_servo_config()
        w = scenario.world
        self.time_step = float(w["physics"]["time_step_s"])
        self.client = connect_zero_g(self.time_step)
        try:
            self._build(scenario, w)
        except Exception:
            self.close()
            raise

    def _build(self, scenario: Scenario, w: dict) -> None:
        self.robot = BulletRobot.load(self.client, dyn.robot_urdf_text(scenario.base_mass))
        self.robot.reset((0, 0, 0), (0, 0, 0, 1), scenario.initial_joints)
        self.target = pybullet.loadURDF(str(urdf_path("cubesat_1u.urdf")),
                                        scenario.target_position.tolist(),
                                        scenario.target_quaternion.tolist(),
                                        flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
                                        physicsClientId=self.client)
        zero_damping(self.client, self.target)
        pybullet.resetBaseVelocity(self.target, scenario.target_linear_velocity.tolist(),
                                   scenario.target_angular_velocity.tolist(), physicsClientId=self.client)
        self._apply_texture()
        self.rng = np.random.default_rng(int(w.get("seed", 1)))
        self.camera = CameraModel.from_diagonal_fov(int(w["camera"]["width"]), int(w["camera"]["height"]),
                                                    float(w["camera"]["fov_diagonal_deg"]))
        self.pulses = angles_to_pulses(self.servo, scenario.initial_joints)
        self.time = 0.0
        self.steps = 0
        self.tool_closed = False
        self.constraint: Optional[int] = None
        self.capture_attempts: List[CaptureAttempt] = []
        self.collision_events = 0
        self.collision_times: List[float] = []
        self._in_contact = False
        self._tcp = self.robot.link_index["tcp"]
        self._link6 = self.robot.link_index["link6"]
        self.momentum_start = self.momentum()
        self.momentum_drift = np.zeros(2)       # max |P − P0|, max |L − L0|
        self.arm_momentum_peak = np.zeros(2)    # max |P_arm|, max |L_arm − c0 × P_arm|
        self._com0 = self.robot.momentum_and_com()[2]

    # ----------------------------------------------------------------- set-up
    def _apply_texture(self) -> None:
        fd, path = tempfile.mkstemp(suffix=".png")
        os.close(fd)
        try:
            cv2.imwrite(path, cv2.cvtColor(face_texture(256), cv2.COLOR_RGB2BGR))
            tex = pybullet.loadTexture(path, physicsClientId=self.client)
            pybullet.changeVisualShape(self.target, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1],
                                       physicsClientId=self.client)
        finally:
            os.unlink(path)

    def close(self) -> None:
        if self.client is not None:
            pybullet.disconnect(self.client)
            self.client = None

    # ---------------------------------------------------------------- commands
    def set_pulses(self, pulses_us) -> None:
        """Latest servo pulse widths (µs), one per channel; raises ValueError on bad input."""
        p = np.asarray(pulses_us, dtype=float).reshape(-1)
        if p.shape != (self.servo.n_channels,):
            raise ValueError(f"expected {self.servo.n_channels} pulse widths, got {p.shape[0]}")
        if not np.all(np.isfinite(p)):
            raise ValueError("pulse widths contain NaN or inf")
        self.pulses = np.clip(p, self.servo.min_us, self.servo.max_us)

    def command_tool(self, close: bool) -> Optional[CaptureAttempt]:
        """Close (lock the CubeSat if it is at the TCP) or open (release) the capture tool."""
        if not close:
            self.tool_closed = False
            if self.constraint is not None:
                pybullet.removeConstraint(self.constraint, physicsClientId=self.client)
                self.constraint = None
                self._set_target_collisions(True)
            return None
        if self.captured:
            return None  # already holding it
        # closing a closed but empty tool is a new attempt (it re-opens and closes again)
        self.tool_closed = True
        distance = float(np.linalg.norm(self.target_pose()[0] - self.tcp_position()))
        ok = distance <= float(self.scenario.world["capture"]["tolerance_m"])
        if ok:
            self._lock_target()
        attempt = CaptureAttempt(self.time, distance, ok)
        self.capture_attempts.append(attempt)
        return attempt

    def _lock_target(self) -> None:
        st = pybullet.getLinkState(self.robot.body, self._link6, computeForwardKinematics=True,
                                   physicsClientId=self.client)
        com_pos, com_quat = st[0], st[1]
        tpos, tquat = self.target_pose()
        inv_pos, inv_quat = pybullet.invertTransform(com_pos, com_quat)
        rel_pos, rel_quat = pybullet.multiplyTransforms(inv_pos, inv_quat, tpos.tolist(), tquat.tolist())
        self.constraint = pybullet.createConstraint(
            self.robot.body, self._link6, self.target, -1, pybullet.JOINT_FIXED, [0, 0, 0],
            parentFramePosition=rel_pos, childFramePosition=[0, 0, 0],
            parentFrameOrientation=rel_quat, childFrameOrientation=[0, 0, 0, 1],
            physicsClientId=self.client)
        pybullet.changeConstraint(self.constraint, maxForce=1e4, physicsClientId=self.client)
        self._set_target_collisions(False)  # the held CubeSat must not fight the cage's contacts

    def _set_target_collisions(self, enabled: bool) -> None:
        for link in self.robot.link_index.values():
            pybullet.setCollisionFilterPair(self.robot.body, self.target, link, -1, int(enabled),
                                            physicsClientId=self.client)

    @property
    def captured(self) -> bool:
        return self.constraint is not None

    # ------------------------------------------------------------------ physics
    def step(self) -> None:
        q, dq, _ = self.robot.joint_state()
        plant = servo_plant(self.servo, self.pulses, q, dq)
        self.robot.drive_velocities(plant.target_velocity, plant.max_torque)
        pybullet.stepSimulation(physicsClientId=self.client)
        self.steps += 1
        self.time = self.steps * self.time_step
        self._track_contacts()

    def advance(self, duration: float) -> None:
        for _ in range(max(1, int(round(duration / self.time_step)))):
            self.step()
        self._track_momentum()

    def _track_momentum(self) -> None:
        """Momentum bookkeeping (robot + CubeSat), sampled once per :meth:`advance`."""
        p, l = self.momentum()
        p0, l0 = self.momentum_start
        self.momentum_drift = np.maximum(self.momentum_drift,
                                         [np.linalg.norm(p - p0), np.linalg.norm(l - l0)])
        pa, la, _, _ = self.robot.momentum_and_com(self.robot.arm_link_indices())
        self.arm_momentum_peak = np.maximum(self.arm_momentum_peak,
                                            [np.linalg.norm(pa), np.linalg.norm(la - np.cross(self._com0, pa))])

    def momentum_drift_ratio(self) -> np.ndarray:
        """Momentum drift relative to the peak arm momentum so far: [linear, angular]."""
        return self.momentum_drift / np.maximum(self.arm_momentum_peak, 1e-12)

    def _track_contacts(self) -> None:
        touching = bool(pybullet.getContactPoints(self.robot.body, self.target,
                                                  physicsClientId=self.client)) and not self.captured
        if touching and not self._in_contact:
            self.collision_events += 1
            self.collision_times.append(self.time)
        self._in_contact = touching

    # ----------------------------------------------------------------- readings
    def target_pose(self) -> Tuple[np.ndarray, np.ndarray]:
        pos, quat = pybullet.getBasePositionAndOrientation(self.target, physicsClientId=self.client)
        return np.array(pos), np.array(quat)

    def tcp_position(self) -> np.ndarray:
        return self.robot.frame_pose("tcp")[0]

    def state(self) -> WorldState:
        q, dq, tau = self.robot.joint_state()
        bpos, bquat, blin, bang = self.robot.base_state()
        tpos, tquat = self.target_pose()
        return WorldState(self.time, q, dq, tau, bpos, bquat, blin, bang, tpos, tquat,
                          self.tcp_position(), self.captured)

    def measured_joints(self, state: WorldState) -> np.ndarray:
        """Encoder reading: true angles + Gaussian noise (``joint_noise_std_rad``)."""
        std = float(self.scenario.world["joint_noise_std_rad"])
        return state.joint_position + (self.rng.normal(0, std, 6) if std > 0 else 0.0)

    def camera_pose(self) -> Tuple[np.ndarray, np.ndarray]:
        """(position, rotation matrix) of ``camera_optical`` in world."""
        pos, quat = self.robot.frame_pose("camera_optical")
        return pos, np.array(pybullet.getMatrixFromQuaternion(quat)).reshape(3, 3)

    def render(self) -> np.ndarray:
        """RGB uint8 image (height, width, 3) from ``camera_optical``, with pixel noise."""
        cam = self.scenario.world["camera"]
        pos, rot = self.camera_pose()
        view = pybullet.computeViewMatrix(pos.tolist(), (pos + rot[:, 2]).tolist(), (-rot[:, 1]).tolist())
        proj = pybullet.computeProjectionMatrixFOV(self.camera.vertical_fov_deg,
                                                   self.camera.width / self.camera.height,
                                                   float(cam["near_m"]), float(cam["far_m"]))
        _, _, rgba, _, seg = pybullet.getCameraImage(
            self.camera.width, self.camera.height, view, proj, renderer=pybullet.ER_TINY_RENDERER,
            lightDirection=[0.4, -0.3, 1.0], shadow=0, physicsClientId=self.client)
        shape = (self.camera.height, self.camera.width)
        img = np.asarray(rgba, dtype=np.uint8).reshape(*shape, 4)[:, :, :3].copy()
        img[np.asarray(seg).reshape(shape) < 0] = SPACE_RGB  # nothing hit: black space
        noise = self._noise_frame(img.shape, float(cam["pixel_noise_std"]))
        if noise is not None:
            img = cv2.add(img, noise, dtype=cv2.CV_8U)  # saturating uint8 + int16
        return np.ascontiguousarray(img)

    NOISE_BANK = 16

    def _noise_frame(self, shape, std: float):
        """Sensor noise: one of NOISE_BANK frames of Gaussian noise (std in 8-bit levels), drawn
        from the seeded generator once and picked at random per frame (a fresh 853×480×3 draw
        would cost ~20 ms a frame)."""
        if std <= 0:
            return None
        key = (shape, std)
        if getattr(self, "_noise_key", None) != key:
            self._noise_bank = [np.round(self.rng.normal(0.0, std, shape)).astype(np.int16)
                                for _ in range(self.NOISE_BANK)]
            self._noise_key = key
        return self._noise_bank[int(self.rng.integers(self.NOISE_BANK))]

    def laser_range(self) -> float:
        """Laser reading (m) along ``laser`` +x: +inf when nothing is in range, NaN on a dropout."""
        las = self.scenario.world["laser"]
        if self.rng.random() < float(las["dropout_prob"]):
            return float("nan")
        pos, quat = self.robot.frame_pose("laser")
        axis = np.array(pybullet.getMatrixFromQuaternion(quat)).reshape(3, 3)[:, 0]
        r_min, r_max = float(las["min_range_m"]), float(las["max_range_m"])
        hit = pybullet.rayTest((pos + r_min * axis).tolist(), (pos + r_max * axis).tolist(),
                               physicsClientId=self.client)[0]
        if hit[0] < 0:
            return float("inf")
        distance = r_min + hit[2] * (r_max - r_min) + self.rng.normal(0.0, float(las["noise_std_m"]))
        return float(max(r_min, distance))

    def momentum(self):
        """(P, L about the world origin) of robot + CubeSat, from PyBullet's body states."""
        p, l, _, _ = self.robot.momentum_and_com()
        dyn_t = pybullet.getDynamicsInfo(self.target, -1, physicsClientId=self.client)
        lin, ang = pybullet.getBaseVelocity(self.target, physicsClientId=self.client)
        pos, quat = self.target_pose()
        rot = np.array(pybullet.getMatrixFromQuaternion(quat)).reshape(3, 3)
        m = dyn_t[0]
        p = p + m * np.array(lin)
        l = l + np.cross(pos, m * np.array(lin)) + rot @ np.diag(dyn_t[2]) @ rot.T @ np.array(ang)
        return p, l
