"""PROCaN as a free-floating PyBullet multibody in zero gravity (ROS-free).

PyBullet is used only as the physics engine (the world); control quantities come from
:mod:`procan_ros.dynamics`. Poses are in the PyBullet world frame (m), quaternions x y z w,
velocities in world axes. The base link's inertial frame coincides with ``base_link``, and
every fixed frame (``tcp``, ``camera_optical``, ...) has its inertial at its origin, so
PyBullet's COM velocities are the frames' origin velocities.
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from typing import Dict, Optional, Sequence

import numpy as np
import pybullet

from procan_ros.robot_config import JOINT_NAMES


def connect_zero_g(time_step: float = 1e-3) -> int:
    """A new headless PyBullet client (DIRECT) with zero gravity and the given step (s)."""
    if not (np.isfinite(time_step) and time_step > 0):
        raise ValueError(f"time_step must be > 0 s, got {time_step!r}")
    client = pybullet.connect(pybullet.DIRECT)
    pybullet.setGravity(0, 0, 0, physicsClientId=client)
    pybullet.setTimeStep(time_step, physicsClientId=client)
    return client


def load_urdf_text(client: int, urdf_text: str, position=(0, 0, 0), orientation=(0, 0, 0, 1),
                   fixed_base: bool = False, flags: int = 0) -> int:
    """Load URDF text (PyBullet only reads files: goes through a temporary file)."""
    fd, path = tempfile.mkstemp(suffix=".urdf")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(urdf_text)
        return pybullet.loadURDF(path, list(position), list(orientation), useFixedBase=fixed_base,
                                 flags=flags | pybullet.URDF_USE_INERTIA_FROM_FILE,
                                 physicsClientId=client)
    finally:
        os.unlink(path)


def zero_damping(client: int, body: int) -> None:
    """Remove PyBullet's default linear/angular damping (0.04) from every link of ``body``."""
    for link in range(-1, pybullet.getNumJoints(body, physicsClientId=client)):
        pybullet.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0,
                                jointDamping=0.0, physicsClientId=client)


@dataclass
class BulletRobot:
    """Handle on the PROCaN multibody in a PyBullet client."""

    client: int
    body: int
    joint_index: Dict[str, int] = field(default_factory=dict)  # j1..j6 -> PyBullet joint index
    link_index: Dict[str, int] = field(default_factory=dict)   # link name -> index (-1: base)

    @classmethod
    def load(cls, client: int, urdf_text: str, base_position=(0, 0, 0),
             base_orientation=(0, 0, 0, 1)) -> "BulletRobot":
        body = load_urdf_text(client, urdf_text, base_position, base_orientation)
        zero_damping(client, body)
        robot = cls(client, body)
        robot.link_index["base_link"] = -1
        for j in range(pybullet.getNumJoints(body, physicsClientId=client)):
            info = pybullet.getJointInfo(body, j, physicsClientId=client)
            robot.link_index[info[12].decode()] = j
            if info[1].decode() in JOINT_NAMES:
                robot.joint_index[info[1].decode()] = j
        missing = [n for n in JOINT_NAMES if n not in robot.joint_index]
        if missing:
            raise ValueError(f"URDF lacks joints {missing}")
        robot.release_motors()
        return robot

    @property
    def joints(self):
        return [self.joint_index[n] for n in JOINT_NAMES]

    def release_motors(self) -> None:
        """Turn off PyBullet's default velocity motors (they act as joint friction)."""
        pybullet.setJointMotorControlArray(self.body, self.joints, pybullet.VELOCITY_CONTROL,
                                           forces=[0.0] * len(self.joints),
                                           physicsClientId=self.client)

    def drive_velocities(self, rates: Sequence[float], max_torque: Sequence[float]) -> None:
        """Velocity-servo every joint towards ``rates`` (rad/s) with torque limits (N·m)."""
        pybullet.setJointMotorControlArray(self.body, self.joints, pybullet.VELOCITY_CONTROL,
                                           targetVelocities=list(map(float, rates)),
                                           forces=list(map(float, max_torque)),
                                           physicsClientId=self.client)

    def reset(self, base_position, base_orientation, joints, joint_rates=None,
              base_linear=(0, 0, 0), base_angular=(0, 0, 0)) -> None:
        """Teleport the robot to a state (world frame)."""
        pybullet.resetBasePositionAndOrientation(self.body, list(base_position),
                                                 list(base_orientation), physicsClientId=self.client)
        pybullet.resetBaseVelocity(self.body, list(base_linear), list(base_angular),
                                   physicsClientId=self.client)
        rates = np.zeros(len(JOINT_NAMES)) if joint_rates is None else joint_rates
        for j, q, dq in zip(self.joints, joints, rates):
            pybullet.resetJointState(self.body, j, float(q), float(dq), physicsClientId=self.client)

    def joint_state(self):
        """(positions rad, velocities rad/s, applied motor torques N·m) of j1..j6."""
        states = pybullet.getJointStates(self.body, self.joints, physicsClientId=self.client)
        return (np.array([s[0] for s in states]), np.array([s[1] for s in states]),
                np.array([s[3] for s in states]))

    def base_state(self):
        """(position, quaternion xyzw, linear velocity, angular velocity) of base_link, world."""
        pos, quat = pybullet.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        lin, ang = pybullet.getBaseVelocity(self.body, physicsClientId=self.client)
        return np.array(pos), np.array(quat), np.array(lin), np.array(ang)

    def pinocchio_q(self) -> np.ndarray:
        """The current state as a Pinocchio free-flyer configuration (13,)."""
        pos, quat, _, _ = self.base_state()
        return np.concatenate([pos, quat, self.joint_state()[0]])

    def frame_pose(self, link: str):
        """(position, quaternion xyzw) of a URDF link frame in world."""
        idx = self.link_index[link]
        if idx < 0:
            return self.base_state()[:2]
        st = pybullet.getLinkState(self.body, idx, computeForwardKinematics=True,
                                   physicsClientId=self.client)
        return np.array(st[4]), np.array(st[5])

    def frame_twist(self, link: str) -> np.ndarray:
        """[linear; angular] velocity (world axes) of a link's inertial origin."""
        idx = self.link_index[link]
        if idx < 0:
            _, _, lin, ang = self.base_state()
            return np.concatenate([lin, ang])
        st = pybullet.getLinkState(self.body, idx, computeLinkVelocity=True,
                                   computeForwardKinematics=True, physicsClientId=self.client)
        return np.concatenate([st[6], st[7]])

    def momentum_and_com(self, links: Optional[Sequence[int]] = None):
        """(P kg·m/s, L about the world origin kg·m²/s, CoM m, mass kg) of the given link
        indices (default: all, base included), computed from PyBullet's own body states."""
        indices = list(range(-1, pybullet.getNumJoints(self.body, physicsClientId=self.client)))
        if links is not None:
            indices = list(links)
        p_total, l_total, mr, m_total = np.zeros(3), np.zeros(3), np.zeros(3), 0.0
        for idx in indices:
            dyn = pybullet.getDynamicsInfo(self.body, idx, physicsClientId=self.client)
            mass, inertia_diag = dyn[0], np.array(dyn[2])
            if idx < 0:
                pos, quat, lin, ang = self.base_state()
            else:
                st = pybullet.getLinkState(self.body, idx, computeLinkVelocity=True,
                                           computeForwardKinematics=True,
                                           physicsClientId=self.client)
                pos, quat, lin, ang = (np.array(st[0]), st[1], np.array(st[6]), np.array(st[7]))
            rot = np.array(pybullet.getMatrixFromQuaternion(quat)).reshape(3, 3)
            inertia_world = rot @ np.diag(inertia_diag) @ rot.T
            p_total += mass * lin
            l_total += np.cross(pos, mass * lin) + inertia_world @ ang
            mr += mass * pos
            m_total += mass
        return p_total, l_total, mr / m_total, m_total

    def arm_link_indices(self):
        return [i for n, i in self.link_index.items() if i >= 0]

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            pybullet.stepSimulation(physicsClientId=self.client)
