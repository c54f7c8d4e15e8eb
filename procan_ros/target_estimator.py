"""Tracked 3D estimate of the CubeSat centre from camera bearing, laser range and apparent size
(ROS-free core of the ``range_fusion`` node).

Frames and units: image pixels (u right, v down) of ``camera_optical`` (z forward); poses of
``camera_optical`` and ``laser`` in ``world`` as (position m, rotation matrix); ranges in m;
times in s (the measurement's stamp). The filter state is the target centre and its velocity in
``world`` (constant-velocity model: a CubeSat pushed by the tool keeps drifting).

Measurement (:func:`centre_measurement`): the detection box's centre gives the bearing ray; the
range to the centre comes from the laser when its spot lies on the box and agrees with the size
estimate (plus half the cube's depth along the ray, 0.05–0.087 m with the orientation), otherwise
from the apparent size (``f · W / s``, the silhouette width W of a 0.1 m cube being 1 to √3
edges, so σ_W/W ≈ 16 %). The 3D point gets a covariance with a lateral part from the pixel noise
and a depth part from the range source.

Filter (:class:`TargetTracker`): Kalman, constant velocity; measurements may arrive late and out
of order (the tracker keeps a short history and re-filters from the last state before an old
measurement); a Mahalanobis gate rejects outliers; the track is lost after ``lost_timeout`` s
without an accepted measurement.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import List, Optional, Tuple

import numpy as np

EDGE_M = 0.1
SILHOUETTE_MEAN = EDGE_M * (1 + math.sqrt(3)) / 2          # 1 to √3 edge widths, mid value
SILHOUETTE_STD = EDGE_M * (math.sqrt(3) - 1) / math.sqrt(12)  # uniform over that span
HALF_DEPTH_MEAN = EDGE_M * (0.5 + math.sqrt(3) / 2) / 2     # face to centre along the ray
HALF_DEPTH_STD = EDGE_M * (math.sqrt(3) / 2 - 0.5) / math.sqrt(12)
CHI2_3DOF_GATE = 16.27  # 99.9 %


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def ray(self, u: float, v: float) -> np.ndarray:
        """Unit bearing in ``camera_optical`` through pixel (u, v)."""
        d = np.array([(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0])
        return d / np.linalg.norm(d)

    def project(self, p_cam: np.ndarray) -> Optional[np.ndarray]:
        if p_cam[2] <= 1e-6:
            return None
        return np.array([self.fx * p_cam[0] / p_cam[2] + self.cx, self.fy * p_cam[1] / p_cam[2] + self.cy])


@dataclass(frozen=True)
class Detection:
    """A 2D box (px) of the CubeSat in an image taken at ``stamp`` (s)."""

    stamp: float
    u_min: float
    v_min: float
    u_max: float
    v_max: float
    score: float = 1.0

    @property
    def centre(self) -> Tuple[float, float]:
        return 0.5 * (self.u_min + self.u_max), 0.5 * (self.v_min + self.v_max)

    @property
    def size(self) -> float:
        return max(self.u_max - self.u_min, self.v_max - self.v_min)

    def contains(self, uv) -> bool:
        return self.u_min <= uv[0] <= self.u_max and self.v_min <= uv[1] <= self.v_max

    def touches_border(self, k: Intrinsics, margin: float = 2.0) -> bool:
        return (self.u_min <= margin or self.v_min <= margin or self.u_max >= k.width - margin
                or self.v_max >= k.height - margin)


@dataclass
class Measurement:
    """A 3D measurement of the target centre in ``world``."""

    stamp: float
    position: np.ndarray
    covariance: np.ndarray
    source: str  # "laser" or "size"


@dataclass
class SensorModel:
    pixel_std: float = 2.0        # box-centre noise (px)
    laser_std: float = 0.002      # laser noise (m)
    size_gate_sigma: float = 3.0  # laser accepted when within this many σ of the size estimate


def size_range(det: Detection, k: Intrinsics) -> Tuple[float, float]:
    """Range (m) to the target centre from the apparent size, and its std (m)."""
    f = 0.5 * (k.fx + k.fy)
    rng = f * SILHOUETTE_MEAN / max(det.size, 1.0)
    return rng, rng * SILHOUETTE_STD / SILHOUETTE_MEAN


def centre_measurement(det: Detection, k: Intrinsics, cam_pose, laser_pose, laser_range: Optional[float],
                       model: SensorModel = SensorModel()) -> Optional[Measurement]:
    """Fuse one detection (and the laser reading of the same instant, if any) into a 3D point.

    ``cam_pose``/``laser_pose``: (position, rotation) of ``camera_optical``/``laser`` in world.
    Returns None for a box cut by the image border (its size then says nothing about range and
    its centre is biased) when no laser reading confirms it.
    """
    cam_p, cam_r = cam_pose
    ray_cam = k.ray(*det.centre)
    r_size, s_size = size_range(det, k)
    source, r_centre, s_range = "size", r_size, s_size
    if laser_range is not None and math.isfinite(laser_range):
        las_p, las_r = laser_pose
        spot_world = las_p + las_r[:, 0] * laser_range
        spot_cam = cam_r.T @ (spot_world - cam_p)
        uv = k.project(spot_cam)
        # the face the laser hit, then half the cube's depth further along the camera ray
        candidate = float(np.linalg.norm(spot_cam)) + HALF_DEPTH_MEAN
        consistent = abs(candidate - r_size) <= model.size_gate_sigma * math.hypot(s_size, HALF_DEPTH_STD)
        if uv is not None and det.contains(uv) and (consistent or det.touches_border(k)):
            source, r_centre = "laser", candidate
            s_range = math.hypot(model.laser_std, HALF_DEPTH_STD)
    if source == "size" and det.touches_border(k):
        return None
    p_cam = ray_cam * r_centre
    # covariance in a frame with z along the ray: lateral from pixel noise, depth from the range
    lateral = r_centre * model.pixel_std / (0.5 * (k.fx + k.fy))
    axis = ray_cam
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    basis = np.column_stack([e1, e2, axis])
    cov_cam = basis @ np.diag([lateral ** 2, lateral ** 2, s_range ** 2]) @ basis.T
    return Measurement(det.stamp, cam_p + cam_r @ p_cam, cam_r @ cov_cam @ cam_r.T, source)


@dataclass
class TrackState:
    stamp: float
    x: np.ndarray     # (6,) position m, velocity m/s (world)
    p: np.ndarray     # (6, 6)


@dataclass
class TargetTracker:
    """Constant-velocity Kalman filter of the target centre in ``world``, robust to late,
    out-of-order and outlier measurements."""

    accel_std: float = 0.05          # process noise: white acceleration (m/s²)
    gate: float = CHI2_3DOF_GATE
    lost_timeout: float = 2.0        # s without an accepted measurement
    history: float = 2.0             # s of measurements kept for re-filtering
    initial_velocity_std: float = 0.05
    state: Optional[TrackState] = None
    accepted: int = 0
    rejected: int = 0
    reordered: int = 0
    too_old: int = 0
    last_accepted: Optional[float] = None
    _log: List[Tuple[float, Measurement]] = field(default_factory=list)
    _states: List[TrackState] = field(default_factory=list)  # state after each logged measurement
    _base: Optional[TrackState] = None  # state before the first logged measurement (trimmed ones)

    def tracking(self, now: float) -> bool:
        return self.state is not None and self.last_accepted is not None \
            and now - self.last_accepted <= self.lost_timeout

    def _predict(self, st: TrackState, t: float) -> TrackState:
        dt = max(0.0, t - st.stamp)
        f = np.eye(6)
        f[:3, 3:] = np.eye(3) * dt
        q1 = np.array([[dt ** 4 / 4, dt ** 3 / 2], [dt ** 3 / 2, dt ** 2]]) * self.accel_std ** 2
        q = np.kron(q1, np.eye(3))
        return TrackState(t, f @ st.x, f @ st.p @ f.T + q)

    def _update(self, st: TrackState, m: Measurement) -> Tuple[Optional[TrackState], float]:
        h = np.hstack([np.eye(3), np.zeros((3, 3))])
        s = h @ st.p @ h.T + m.covariance
        innov = m.position - h @ st.x
        d2 = float(innov @ np.linalg.solve(s, innov))
        if d2 > self.gate:
            return None, d2
        k = st.p @ h.T @ np.linalg.inv(s)
        i_kh = np.eye(6) - k @ h
        p = i_kh @ st.p @ i_kh.T + k @ m.covariance @ k.T  # Joseph form
        return TrackState(st.stamp, st.x + k @ innov, p), d2

    def _start(self, m: Measurement) -> TrackState:
        p = np.zeros((6, 6))
        p[:3, :3] = m.covariance
        p[3:, 3:] = np.eye(3) * self.initial_velocity_std ** 2
        return TrackState(m.stamp, np.concatenate([m.position, np.zeros(3)]), p)

    def add(self, m: Measurement) -> bool:
        """Apply a measurement (any order). Returns True when it was accepted by the gate."""
        if not (np.all(np.isfinite(m.position)) and np.all(np.isfinite(m.covariance))):
            self.rejected += 1
            return False
        if self.state is not None and not self.tracking(m.stamp) and m.stamp > self.state.stamp:
            self.reset()  # track lost: start over from this measurement
        if self._base is not None and self._log and m.stamp < self._log[0][0]:
            self.too_old += 1  # older than the kept history: cannot be re-filtered
            self.rejected += 1
            return False
        times = [t for t, _ in self._log]
        idx = bisect.bisect_right(times, m.stamp)
        if idx < len(self._log):
            self.reordered += 1
        self._log.insert(idx, (m.stamp, m))
        accepted = self._refilter(idx, m)
        self._trim()
        return accepted

    def _refilter(self, idx: int, new: Measurement) -> bool:
        prior = self._states[idx - 1] if idx > 0 else self._base
        states = self._states[:idx]
        accepted_new = False
        for j in range(idx, len(self._log)):
            _, meas = self._log[j]
            if prior is None:
                st, ok = self._start(meas), True
            else:
                updated, _ = self._update(self._predict(prior, meas.stamp), meas)
                ok = updated is not None
                st = updated if ok else self._predict(prior, meas.stamp)
            if meas is new:
                accepted_new = ok
            states.append(st)
            prior = st
        self._states = states
        self.state = self._states[-1]
        if accepted_new:
            self.accepted += 1
            self.last_accepted = max(self.last_accepted or -math.inf, new.stamp)
        else:
            self.rejected += 1
        return accepted_new

    def _trim(self) -> None:
        if not self._log:
            return
        cutoff = self._log[-1][0] - self.history
        keep = next((i for i, (t, _) in enumerate(self._log) if t >= cutoff), len(self._log))
        keep = max(0, min(keep, len(self._log) - 1))
        if keep > 0:
            self._base = self._states[keep - 1]
            self._log = self._log[keep:]
            self._states = self._states[keep:]

    def reset(self) -> None:
        self.state = None
        self.last_accepted = None
        self._log, self._states, self._base = [], [], None

    def estimate(self, t: Optional[float] = None) -> Optional[TrackState]:
        """The estimate at time ``t`` (default: the last measurement's time), predicted forward."""
        if self.state is None:
            return None
        return self.state if t is None else self._predict(self.state, t)
