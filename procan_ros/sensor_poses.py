"""Camera and laser poses in ``world`` at a past instant, from buffered joint states and base
odometry (ROS-free part of the ``range_fusion`` node).

Joint angles (rad, j1..j6) and the base pose (``world`` → ``base_link``: position m, quaternion
x y z w) are kept for ``horizon`` s of stamps; a query at time t interpolates between the two
samples around t (linear, normalised-linear for the quaternion) when both lie within ``max_gap``
s, and the forward kinematics of the foundation model (Pinocchio) gives the poses of
``camera_optical`` and ``laser``. A query newer than the newest sample is *pending* (the state
has not arrived yet); one in a gap or older than the buffer is *stale*.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from procan_ros import dynamics

Pose = Tuple[np.ndarray, np.ndarray]  # position (3,), rotation (3, 3)


@dataclass
class _Series:
    times: List[float] = field(default_factory=list)
    values: List[np.ndarray] = field(default_factory=list)

    def add(self, t: float, value: np.ndarray, horizon: float) -> None:
        i = bisect.bisect_right(self.times, t)
        if i > 0 and self.times[i - 1] == t:
            self.values[i - 1] = value
        else:
            self.times.insert(i, t)
            self.values.insert(i, value)
        while self.times and self.times[0] < self.times[-1] - horizon:
            self.times.pop(0)
            self.values.pop(0)

    def at(self, t: float, max_gap: float) -> Tuple[str, Optional[np.ndarray]]:
        """("ok", value) / ("pending", None) / ("stale", None)."""
        if not self.times or t > self.times[-1] + 1e-9:
            return "pending", None
        i = bisect.bisect_left(self.times, t - 1e-9)
        if i < len(self.times) and abs(self.times[i] - t) <= 1e-9:
            return "ok", self.values[i]
        if i == 0:
            return "stale", None
        t0, t1 = self.times[i - 1], self.times[i]
        if t1 - t0 > max_gap:
            return "stale", None
        a = (t - t0) / (t1 - t0)
        return "ok", (1 - a) * self.values[i - 1] + a * self.values[i]


@dataclass
class SensorPoses:
    """Buffered robot state → sensor poses at a stamp."""

    horizon: float = 3.0   # s of state kept
    max_gap: float = 0.05  # s: larger gaps between samples are not interpolated
    frames: Tuple[str, ...] = ("camera_optical", "laser")
    _joints: _Series = field(default_factory=_Series)
    _base: _Series = field(default_factory=_Series)

    def __post_init__(self):
        self.model = dynamics.build_model()
        self.data = self.model.createData()

    def add_joints(self, t: float, positions) -> None:
        self._joints.add(t, dynamics.joint_vector("joint positions", positions), self.horizon)

    def add_base(self, t: float, position, quaternion_xyzw) -> None:
        q = np.asarray(quaternion_xyzw, dtype=float)
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(q)) and np.linalg.norm(q) > 1e-9):
            raise ValueError("base pose must be finite with a non-zero quaternion")
        # keep the quaternion in the hemisphere of the previous one, so interpolation is short
        if self._base.values and np.dot(self._base.values[-1][3:], q) < 0:
            q = -q
        self._base.add(t, np.concatenate([np.asarray(position, dtype=float), q]), self.horizon)

    def newest(self) -> Optional[float]:
        if not self._joints.times or not self._base.times:
            return None
        return min(self._joints.times[-1], self._base.times[-1])

    def configuration(self, t: float) -> Tuple[str, Optional[np.ndarray]]:
        """("ok", the free-flyer configuration (13,) in ``world`` at t), or ("pending"/"stale", None)."""
        s1, joints = self._joints.at(t, self.max_gap)
        s2, base = self._base.at(t, self.max_gap)
        if s1 != "ok" or s2 != "ok":
            return ("stale" if "stale" in (s1, s2) else "pending"), None
        return "ok", dynamics.configuration(base[:3], base[3:], joints)

    def poses(self, t: float) -> Tuple[str, Optional[Dict[str, Pose]]]:
        """("ok", {frame: (position, rotation)}) in ``world``, or ("pending"/"stale", None)."""
        status, q = self.configuration(t)
        if status != "ok":
            return status, None
        out = {}
        for frame in self.frames:
            se3 = dynamics.frame_pose(self.model, self.data, q, frame)
            out[frame] = (np.array(se3.translation), np.array(se3.rotation))
        return "ok", out

    def base_pose(self, t: float) -> Optional[Pose]:
        """(position, rotation) of ``base_link`` in ``world`` at t, or None."""
        status, base = self._base.at(t, self.max_gap)
        if status != "ok":
            return None
        q = dynamics.configuration(base[:3], base[3:], np.zeros(6))
        se3 = dynamics.frame_pose(self.model, self.data, q, "base_link")
        return np.array(se3.translation), np.array(se3.rotation)
