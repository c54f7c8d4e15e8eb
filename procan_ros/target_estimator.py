"""Tracked 3D estimate of the CubeSat centre from camera boxes, laser range and apparent size
(ROS-free core of the ``range_fusion`` node).

Frames and units: image pixels (u right, v down; top-left pixel centre (0, 0)) of
``camera_optical`` (z forward); poses of ``camera_optical`` and ``laser`` in ``world`` as
(position m, rotation matrix); ranges in m; times in s (the measurement's stamp). The state is
the target centre and its velocity in ``world`` (constant velocity: a CubeSat pushed by the tool
keeps drifting) plus a cloud of orientation hypotheses of the cube.

Why orientation hypotheses: a 10 cm cube's image box is not centred on the projection of its
centre at oblique views (3–9 mm lateral at 0.3–0.45 m), its silhouette spans 1 to √3 edges, and
the laser hits a face 5–8.7 cm in front of the centre depending on the orientation. Each
hypothesis predicts the exact box edges (the extreme projected corners) and the laser's entry
point (:mod:`procan_ros.cube_geometry`); the filter is a Gaussian-sum (one Kalman update per
hypothesis with a shared prior on the centre, then moment-matched) whose hypothesis weights
learn the orientation as the camera moves. The spread of the hypotheses enters the covariance,
so it stays honest while the orientation is ambiguous. Each hypothesis' Kalman filter also
estimates a small correction of its orientation (prior std ``orientation_std_rad``; the box
edges' and laser's Jacobians w.r.t. it), folded into the hypothesis after each update: box edges
with 1 px noise pin the orientation down far more finely than 1024 hypotheses (~5° apart modulo
the cube's symmetries) sample it, and with each hypothesis taken as exact the few that fit best
took all the weight and published a confident, centimetres-off centre (size only). A systematic
resample with a small rotation jitter keeps the cloud alive; the jitter is seeded from the
stamp, so re-filtering the same measurements gives bit-identical results. With ``clouds`` > 1 the
hypotheses are that many independent clouds (equal blocks, each keeping 1/``clouds`` of the
weight and resampled from its own hypotheses): one thin cloud can collapse onto a wrong point of
an ambiguity by the luck of its draw, and where the clouds disagree the published mixture's
covariance says so.

Measurements (:class:`Observation`): a detection box (edges touching the image border are
dropped, and so are a cut box's edges that the border made: the box is the extent of the
silhouette clipped to the image, so an edge inside the image is the silhouette's own only where
the corner that makes it lies inside too; and so are the edges ``Observation.occluded`` marks,
next to the robot's own image: :mod:`procan_ros.self_occlusion`), a laser reading (finite: from the cube with probability ``1 − laser_clutter_prob``,
else clutter; +inf: no return; NaN: a dropout, no information), or both. Modes: ``use_size``
(all box edges: bearing and apparent size) and ``use_laser``; without ``use_size`` only the box
centre is used (bearing). Outliers (a false-positive box) fail a χ² gate on the best hypothesis.
Measurements may arrive late and out of order: the tracker keeps a short history and re-filters
from the last state before an old one. The track is lost after ``lost_timeout`` s without an
accepted detection (up to ``confident_lost_timeout`` s while the centre's σ predicted from the
last one stays within ``confident_std_m``: a still target seen well is kept through a blind
transit).

The first detection starts the track with :func:`centre_measurement` (box-centre bearing, range
from the laser when it hits the box, else from the apparent size; a box the border or the
robot's image cuts only with the laser: the detection's own reading or, where it has none (the
``range_fusion`` node feeds the two sensors as separate observations), the newest one at most
``start_laser_pair_s`` older).
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import List, Optional, Tuple

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from procan_ros.cube_geometry import box_edges, ray_hits

EDGE_M = 0.1
SILHOUETTE_MEAN = EDGE_M * (1 + math.sqrt(3)) / 2          # 1 to √3 edge widths, mid value
SILHOUETTE_STD = EDGE_M * (math.sqrt(3) - 1) / math.sqrt(12)  # uniform over that span
HALF_DEPTH_MEAN = EDGE_M * (0.5 + math.sqrt(3) / 2) / 2     # face to centre along the ray
HALF_DEPTH_STD = EDGE_M * (math.sqrt(3) / 2 - 0.5) / math.sqrt(12)
CHI2_3DOF_GATE = 16.27  # 99.9 %
STATE = 9  # per hypothesis: centre, orientation correction (the measured part, first), velocity
C, TH, V = slice(0, 3), slice(3, 6), slice(6, 9)
MEASURED = slice(0, 6)
CENTRE_VELOCITY = np.r_[0:3, 6:9]


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_matrix(cls, k, width: int, height: int) -> "Intrinsics":
        """From a pinhole camera matrix K (3×3, or its 9 entries row by row: fx, fy, cx, cy in px,
        as sensor_msgs/CameraInfo's ``k``) and the image size (px)."""
        k = np.asarray(k, dtype=float).reshape(3, 3)
        return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), int(width), int(height))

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
    """Noise models of the measurements (σ are standard deviations)."""

    pixel_std: float = 2.0           # box-edge noise (px), each edge independent
    laser_std: float = 0.002         # laser range noise (m)
    box_centre_std: float = 0.005    # track start: the cube centre across the box centre's ray (m, at the target)
    cut_box_centre_std: float = 0.02  # ... added for a box cut by the border or the robot's image (m; such a box starts only with the laser: its own reading, which the node's never carry, or a paired one)
    size_gate_sigma: float = 3.0     # track start: laser used when within this many σ of the size estimate
    laser_clutter_prob: float = 0.05  # a finite reading that did not come from the cube
    laser_max_range: float = 2.0     # clutter readings uniform over [0, this] (m)
    laser_miss_prob: float = 0.02    # no return although the beam is on the cube
    border_margin: float = 2.0       # box edges this close to the image border are dropped (px)
    use_size: bool = True            # all four box edges (bearing + apparent size), else centre only
    use_laser: bool = True


def size_range(det: Detection, k: Intrinsics) -> Tuple[float, float]:
    """Range (m) to the target centre from the apparent size, and its std (m)."""
    f = 0.5 * (k.fx + k.fy)
    rng = f * SILHOUETTE_MEAN / max(det.size, 1.0)
    return rng, rng * SILHOUETTE_STD / SILHOUETTE_MEAN


def centre_measurement(det: Detection, k: Intrinsics, cam_pose, laser_pose, laser_range: Optional[float],
                       model: SensorModel = SensorModel(), cut: Optional[bool] = None) -> Optional[Measurement]:
    """Fuse one detection (and the laser reading of the same instant, if any) into a 3D point.

    ``cam_pose``/``laser_pose``: (position, rotation) of ``camera_optical``/``laser`` in world.
    Returns None for a box cut by the image border (its size then says nothing about range and
    its centre is biased) when no laser reading confirms it; ``cut``: whether the box is cut
    (default: whether it touches the image border; a box the robot's own body cuts is cut too).
    """
    cam_p, cam_r = cam_pose
    if cut is None:
        cut = det.touches_border(k)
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
        if uv is not None and det.contains(uv) and consistent:
            source, r_centre = "laser", candidate
            s_range = math.hypot(model.laser_std, HALF_DEPTH_STD)
    if source == "size" and cut:
        return None
    p_cam = ray_cam * r_centre
    # covariance in a frame with z along the ray: depth from the range; lateral from pixel noise
    # and from the silhouette's box not being centred on the centre's projection (by up to the
    # cube's size across its nearer faces' perspective: model.box_centre_std). Without the
    # latter, a track started at 0.23 m (exp1's first view) held its centre 12-17 mm off at
    # σ 4-5 mm: the hypotheses whose attitude fits the box from that too-certain start won.
    lateral = math.hypot(r_centre * model.pixel_std / (0.5 * (k.fx + k.fy)), model.box_centre_std)
    if cut:
        # a cut box's centre is off the cube's by what the cut hides (a laser-confirmed start)
        lateral = math.hypot(lateral, model.cut_box_centre_std)
    axis = ray_cam
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    basis = np.column_stack([e1, e2, axis])
    cov_cam = basis @ np.diag([lateral ** 2, lateral ** 2, s_range ** 2]) @ basis.T
    return Measurement(det.stamp, cam_p + cam_r @ p_cam, cam_r @ cov_cam @ cam_r.T, source)


Pose = Tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class Observation:
    """What the sensors gave at ``stamp``: a detection box, a laser reading, or both.

    ``camera``/``laser``: (position, rotation) of ``camera_optical``/``laser`` in ``world`` at
    ``stamp`` (from the joint states and the base odometry).
    """

    stamp: float
    intrinsics: Intrinsics
    camera: Pose
    detection: Optional[Detection] = None
    laser: Optional[Pose] = None
    laser_range: Optional[float] = None
    occluded: Optional[np.ndarray] = None  # (4,) bool: box edges next to the robot's own image (procan_ros/self_occlusion.py)


@dataclass
class TrackState:
    """Rao-Blackwellised state: per orientation hypothesis a Kalman estimate of the centre, the
    velocity and a small correction δθ of the hypothesis' orientation (``xs`` (N, 9): centre m,
    δθ rad about the world axes, velocity m/s in world; ``ps`` (N, 9, 9)) and a weight. The
    correction is folded into ``rotations`` after each update (its mean is then zero; its covariance stays: how far the
    orientation may still be from the hypothesis). ``x``/``p`` are the moment-matched mixture of
    centre and velocity (what is published)."""

    stamp: float
    xs: np.ndarray
    ps: np.ndarray
    rotations: np.ndarray  # (N, 3, 3) orientation hypotheses, cube → world
    log_w: np.ndarray      # (N,) normalised log weights
    updates: int = 0       # observations applied since the track started

    @cached_property
    def _mixture(self) -> Tuple[np.ndarray, np.ndarray]:
        cv = CENTRE_VELOCITY
        return _collapse(np.exp(self.log_w), self.xs[:, cv], self.ps[:, cv][:, :, cv])

    @property
    def x(self) -> np.ndarray:
        return self._mixture[0]

    @property
    def p(self) -> np.ndarray:
        return self._mixture[1]


@dataclass(frozen=True)
class Estimate:
    """What the tracker publishes: the centre (m) and velocity (m/s) in ``world`` at ``stamp``
    and the position covariance (m²) including the model-error floor."""

    stamp: float
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    orientation: np.ndarray = field(default_factory=lambda: np.eye(3))  # cube → world, one of 24 equivalent
    orientation_covariance: np.ndarray = field(default_factory=lambda: np.eye(3) * 1e6)  # rad², world axes


CUBE_SYMMETRIES = Rotation.create_group("O").as_matrix()  # (24, 3, 3): the cube's rotations onto itself


def attitude_difference(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad) between two cube attitudes (3×3, cube → one frame) modulo the cube's symmetry:
    the least rotation taking ``a``'s faces onto ``b``'s."""
    trace = np.max(CUBE_SYMMETRIES.reshape(-1, 9) @ (np.asarray(a).T @ np.asarray(b)).reshape(9))
    return float(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))


def mean_orientation(rotations: np.ndarray, weights: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Weighted mean of cube orientations modulo the cube's symmetry, and the covariance (rad²)
    of the hypotheses about it (rotation vectors of R_k R̄ᵀ, i.e. about the ``world`` axes).
    Each hypothesis is first replaced by its symmetric equivalent nearest to the best one."""
    best = rotations[int(np.argmax(weights))]
    m = np.swapaxes(rotations, 1, 2) @ best                                    # Rᵀ B (N, 3, 3)
    score = m.reshape(-1, 9) @ CUBE_SYMMETRIES.reshape(-1, 9).T                # tr(Bᵀ R S) = Σ (Rᵀ B) ⊙ S
    aligned = rotations @ CUBE_SYMMETRIES[np.argmax(score, axis=1)]
    u, _, vt = np.linalg.svd(np.einsum("n,nij->ij", weights, aligned))
    mean = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    dev = Rotation.from_matrix(aligned @ mean.T).as_rotvec()
    return mean, np.einsum("n,ni,nj->ij", weights, dev, dev)


@dataclass
class UpdateInfo:
    accepted: bool
    reason: str = ""                 # why not accepted
    laser_on_target: Optional[float] = None  # posterior probability that the reading hit the cube
    d2: float = 0.0                  # gate statistic of the detection


_LIKELIHOOD_FLOOR = 1e-300   # a laser reading's likelihood per hypothesis is at least this


def _normalise(log_w: np.ndarray, clouds: int, prior: np.ndarray) -> np.ndarray:
    """Normalised log weights. The hypotheses are ``clouds`` equal blocks (the independent
    clouds), each normalised to 1/``clouds``; a block no hypothesis of which is possible (all
    −inf) keeps its ``prior`` (normalised) weights."""
    blocks = log_w.reshape(clouds, -1)
    m = np.max(blocks, axis=1, keepdims=True)
    dead = ~np.isfinite(m[:, 0])
    if np.any(dead):
        blocks = np.where(dead[:, None], prior.reshape(clouds, -1), blocks)
        m = np.max(blocks, axis=1, keepdims=True)
    out = blocks - (m + np.log(np.sum(np.exp(blocks - m), axis=1, keepdims=True))) - math.log(clouds)
    return out.reshape(-1)


def _predicted_covariance(ps: np.ndarray, dt: float, accel_std: float, c: slice = C, v: slice = V) -> np.ndarray:
    """F P Fᵀ + Q of the constant-velocity model over ``dt`` (s): F = I + dt (centre ``c`` ←
    velocity ``v``), Q from white acceleration ``accel_std`` (m/s²); ``ps`` (..., n, n), copied."""
    ps = ps.copy()
    ps[..., c, :] += dt * ps[..., v, :]  # rows, then columns
    ps[..., :, c] += dt * ps[..., :, v]
    a2 = accel_std ** 2
    i3 = np.eye(3)
    ps[..., c, c] += dt ** 4 / 4 * a2 * i3
    ps[..., c, v] += dt ** 3 / 2 * a2 * i3
    ps[..., v, c] += dt ** 3 / 2 * a2 * i3
    ps[..., v, v] += dt ** 2 * a2 * i3
    return ps


def _collapse(w: np.ndarray, xk: np.ndarray, pk: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Moment-match a Gaussian mixture (weights (N,), means (N, 6), covariances (N, 6, 6))."""
    x = w @ xk
    dx = xk - x
    p = np.einsum("n,nij->ij", w, pk) + np.einsum("n,ni,nj->ij", w, dx, dx)
    return x, 0.5 * (p + p.T)


def _kalman_batch(xs, ps, h, jac_c, z, r, jac_r=None):
    """One Kalman update per hypothesis: priors ``xs`` (N, 9), ``ps`` (N, 9, 9), predicted
    ``h`` (N, m) with Jacobians w.r.t. the centre ``jac_c`` (N, m, 3) and the orientation
    correction ``jac_r`` (N, m, 3; None: not observed), measurement ``z`` (m,), noise ``r`` (m, m).
    Returns posterior means (N, 9), covariances (N, 9, 9), log likelihoods (N,) and Mahalanobis
    distances² (N,)."""
    if jac_r is None:
        jac, sub = jac_c, C
    else:
        jac, sub = np.concatenate([jac_c, jac_r], axis=2), MEASURED
    pht = ps[:, :, sub] @ np.swapaxes(jac, 1, 2)         # P Hᵀ (N, 9, m)
    s = jac @ pht[:, sub, :] + r                          # H P Hᵀ + R (N, m, m)
    s_inv = np.linalg.inv(s)
    nu = z - h
    s_nu = (s_inv @ nu[:, :, None])[..., 0]
    d2 = np.sum(nu * s_nu, axis=1)
    _, logdet = np.linalg.slogdet(s)
    loglik = -0.5 * (d2 + logdet + h.shape[1] * math.log(2 * math.pi))
    gain = pht @ s_inv                                    # (N, 6, m)
    xk = xs + (pht @ s_nu[:, :, None])[..., 0]
    pk = ps - gain @ np.swapaxes(pht, 1, 2)
    return xk, 0.5 * (pk + np.swapaxes(pk, 1, 2)), loglik, d2


def _rotate(rotvecs: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """exp([δθ]×) R per hypothesis (δθ about the world axes)."""
    return Rotation.from_rotvec(rotvecs).as_matrix() @ rotations


def _fold(st: TrackState) -> TrackState:
    """Move each hypothesis' orientation correction into its rotation (the correction's mean is
    then zero; its covariance is kept)."""
    if not np.any(st.xs[:, TH]):
        return st
    xs = st.xs.copy()
    rot = _rotate(xs[:, TH], st.rotations)
    xs[:, TH] = 0.0
    return TrackState(st.stamp, xs, st.ps, rot, st.log_w, st.updates)


@dataclass
class TargetTracker:
    """Gaussian-sum filter of the target centre in ``world`` over cube-orientation hypotheses,
    robust to late, out-of-order and outlier measurements (see the module docstring)."""

    model: SensorModel = field(default_factory=SensorModel)
    edge_m: float = EDGE_M
    accel_std: float = 0.0002        # process noise: white acceleration (m/s²); a free CubeSat only drifts
    gate_prob: float = 0.999         # χ² gate of a detection (on the best hypothesis)
    lost_timeout: float = 2.0        # s without an accepted detection (or a laser reading on the cube)
    # ... this long (s) while the centre's σ predicted from the last sighting stays within
    # confident_std_m (m, largest axis; a still target seen long has a small velocity σ): it
    # outlives the controller's blind transit (approach.blind_s beyond the plan's, the camera
    # looking away), so the pre-capture pose's first boxes, cut by the cage, update
    # the track where they could not start one (exp1, world seed 3: 3.9 s blind, lost at 2 s,
    # back to SCAN). A cube that moved meanwhile is gated out and restarts the track
    # (max_gated_in_a_row). An unconfident track is not kept longer: exp2's from the rise (8 mm
    # off at σ 7 mm), kept through the retrace, was updated only by boxes the image border cut
    # and planned on unconverged (2 contacts), where a new track from the front sweep converges.
    confident_lost_timeout: float = 8.0
    confident_std_m: float = 0.004
    laser_keeps_track: bool = True   # a laser reading explained by the cube (P > 0.9) keeps the track alive
    # A cut box (the border or the robot's image) without a laser reading of its own starts a track
    # with the newest laser reading at most this much older (s; 0: never): at 25 Hz one comes every
    # 40 ms. Without it such a box could never start one (exp1, world seed 2: the pre-capture
    # pose reached blind, its box next to the upper arm's image and the laser on the cube 0.24 m
    # away for 2.4 s, no track until the rescan moved the arm). Off by default: in the whole graph
    # exp1's (world seed 1) track then started on the rise from cut boxes, 2 mm off where it was
    # 8 mm, its plan came 1.3 s sooner, arrived blind and the cage touched the cube 3 times.
    # A reset (track lost, or restarted) clears the history, so the first cut box after one
    # pairs only with a reading that comes after the reset; keep this well below ``history``.
    start_laser_pair_s: float = 0.0
    history: float = 2.0             # s of observations kept for re-filtering
    initial_velocity_std: float = 0.002  # m/s: the target is expected at rest or drifting slowly
    hypotheses: int = 1024           # orientation hypotheses kept while tracking (per cloud)
    initial_hypotheses: int = 8192   # drawn at track start (per cloud; the first resample thins them)
    clouds: int = 1                  # independent clouds of hypotheses, each weighted 1/clouds (their disagreement enters the covariance)
    initial_updates: int = 2         # ... at the latest after this many observations (each costs ~8×)
    resample_ess: float = 0.5        # resample when the effective sample size drops below this fraction
    jitter_rad: float = 0.01         # rotation jitter of resampled hypotheses (rad)
    rotation_diffusion: float = 0.002  # orientation random walk (rad/√s): a pushed CubeSat turns
    orientation_std_rad: float = 0.04  # prior std of each hypothesis' orientation correction (rad);
    #                                    0: hypotheses taken as exact (no correction, nor random walk)
    max_iterations: int = 3          # iterated-EKF steps of a detection update while uncertain
    iterate_above_m: float = 0.005   # ... i.e. while a hypothesis' centre std (weighted RMS) exceeds this (m)
    weight_tempering: float = 0.15   # hypothesis weights use likelihood^this (< 1: slower, safer)
    clipped_edge_agreement: float = 0.9  # weight of the hypotheses that must put a cut box's inside edge on a corner inside the image
    max_gated_in_a_row: int = 10     # this many detections gated out in a row (and no laser reading on the cube between): restart
    close_range_m: float = 0.16      # ... whole boxes (inside the image) also when the laser read the cube only farther than this (m)
    covariance_floor_m: float = 0.002  # model error added to the published covariance (std, m)
    orientation_floor_rad: float = 0.02  # the same for the orientation (std, rad)
    initial_rotations: Optional[np.ndarray] = None  # (M, 3, 3) known orientation prior, else uniform
    seed: int = 0
    state: Optional[TrackState] = None
    accepted: int = 0
    rejected: int = 0
    reordered: int = 0
    too_old: int = 0
    laser_used: int = 0
    restarts: int = 0
    last_accepted: Optional[float] = None
    last_info: Optional[UpdateInfo] = None
    _gated_run: int = 0
    _gated_whole_run: int = 0   # ... of boxes all inside the image (a laser reading does not reset it)
    _sighting: Optional[Tuple[float, np.ndarray]] = None   # (stamp s, centre-velocity covariance 6×6) then
    _log: List[Tuple[float, Observation]] = field(default_factory=list)
    _states: List[Optional[TrackState]] = field(default_factory=list)  # state after each logged observation
    _base: Optional[TrackState] = None  # state before the first logged observation

    # --- public API -----------------------------------------------------------------------
    def tracking(self, now: float) -> bool:
        if self.state is None or self.last_accepted is None:
            return False
        gap = now - self.last_accepted
        if gap <= self.lost_timeout:
            return True
        return gap <= self.confident_lost_timeout and self.predicted_std(now) <= self.confident_std_m

    def predicted_std(self, now: float) -> float:
        """The centre's σ (m, largest axis, no model-error floor) predicted to ``now`` from the
        last sighting (constant velocity, as :meth:`_predict`); inf without one."""
        if self._sighting is None:
            return math.inf
        stamp, p = self._sighting     # centre 0:3, velocity 3:6
        p = _predicted_covariance(p, max(0.0, now - stamp), self.accel_std, slice(0, 3), slice(3, 6))
        return math.sqrt(max(float(np.linalg.eigvalsh(p[:3, :3]).max()), 0.0))

    def _sighted(self, stamp: float) -> None:
        """An accepted detection (or a laser reading on the cube) at ``stamp``: the track is seen."""
        if self.last_accepted is None or stamp >= self.last_accepted:
            self.last_accepted = stamp
            self._sighting = (self.state.stamp, self.state.p.copy())

    def add(self, obs: Observation) -> bool:
        """Apply an observation (any order). Returns True when it was used (a detection that
        passed the gate, or a laser reading applied to the track)."""
        obs = self._sanitise(obs)
        if obs is None:
            self.rejected += 1
            self.last_info = UpdateInfo(False, "invalid")
            return False
        if obs.detection is not None and self.state is not None and not self.tracking(obs.stamp) \
                and obs.stamp > self.state.stamp:
            self.reset()  # track lost: start over from this detection
        if self._base is not None and self._log and obs.stamp < self._log[0][0]:
            self.too_old += 1  # older than the kept history: cannot be re-filtered
            self.rejected += 1
            self.last_info = UpdateInfo(False, "older than the history")
            return False
        times = [t for t, _ in self._log]
        idx = bisect.bisect_right(times, obs.stamp)
        if idx < len(self._log):
            self.reordered += 1
        self._log.insert(idx, (obs.stamp, obs))
        info = self._refilter(idx, obs)
        self._trim()
        if obs.detection is not None:
            gated = info.reason == "gated out"
            self._gated_run = self._gated_run + 1 if gated else 0
            self._gated_whole_run = self._gated_whole_run + 1 if gated and self._whole_box(obs) else 0
            if max(self._gated_run, self._gated_whole_run) >= self.max_gated_in_a_row:
                # the boxes keep disagreeing with the track: it locked onto a wrong solution (or
                # the target was pushed); start a new track from this detection
                self.reset()
                self.restarts += 1
                self._log.insert(0, (obs.stamp, obs))
                info = self._refilter(0, obs)
        self.last_info = info
        if info.accepted:
            self.accepted += 1
            if obs.detection is not None:
                self._sighted(obs.stamp)
            if info.laser_on_target is not None and info.laser_on_target > 0.5:
                self.laser_used += 1
            if info.laser_on_target is not None and info.laser_on_target > 0.9:
                # the laser still sees the cube where the track says: keep it (close in, the
                # boxes disagree with it: cut by the border, or whole with the cage's mouth around
                # the cube, exp1/exp2/exp5_1 at 0.105-0.125 m). Farther than close_range_m not
                # after whole boxes: one range fits a track centimetres off as well (exp1, world
                # seed 5: boxes within 1.5 px of the truth gated out for 2 s at 0.25-0.16 m, the
                # track 1.4 → 3.3 cm off on the laser alone, the cage into the cube)
                self._gated_run = 0
                if obs.laser_range < self.close_range_m:
                    self._gated_whole_run = 0
                if obs.detection is None and self.laser_keeps_track:
                    # close in, the cube overfills the image and the detector loses it; a reading
                    # the filter explains by the cube still shows it is there
                    self._sighted(obs.stamp)
        else:
            self.rejected += 1
        return info.accepted

    def estimate(self, t: Optional[float] = None) -> Optional[TrackState]:
        """The estimate at time ``t`` (default: the last observation's time), predicted forward
        (orientation hypotheses are not diffused by this prediction)."""
        if self.state is None:
            return None
        return self.state if t is None else self._predict(self.state, t, diffuse=False)

    def published(self, t: Optional[float] = None) -> Optional[Estimate]:
        """The estimate to publish: :meth:`estimate` with the covariance floor — the filter's own
        covariance does not cover what the model leaves out (detector box bias, the orientation
        cloud thinned by resampling), which measured 1-3 mm in the world sweeps."""
        st = self.estimate(t)
        if st is None:
            return None
        cov = st.p[:3, :3] + np.eye(3) * self.covariance_floor_m ** 2
        w = np.exp(st.log_w)
        rot, rot_cov = mean_orientation(st.rotations, w)
        rot_cov = rot_cov + np.einsum("n,nij->ij", w, st.ps[:, TH, TH]) + np.eye(3) * self.orientation_floor_rad ** 2
        return Estimate(st.stamp, st.x[:3].copy(), st.x[3:].copy(), cov, rot, rot_cov)

    def orientation_spread(self) -> float:
        """Effective sample size fraction of the orientation hypotheses (1: undecided)."""
        if self.state is None:
            return 1.0
        w = np.exp(self.state.log_w)
        return float(1.0 / np.sum(w ** 2) / len(w))

    def reset(self) -> None:
        self.state = None
        self.last_accepted = None
        self._sighting = None
        self._gated_run = self._gated_whole_run = 0
        self._log, self._states, self._base = [], [], None

    # --- filter -----------------------------------------------------------------------------
    def _edges_inside(self, obs: Observation) -> np.ndarray:
        """(4,) bool: which edges of the observation's box (u_min, v_min, u_max, v_max) lie
        farther than the model's ``border_margin`` inside the image (the others the border may
        have made)."""
        d, k, margin = obs.detection, obs.intrinsics, self.model.border_margin
        z = np.array([d.u_min, d.v_min, d.u_max, d.v_max])
        limit = np.array([0.0, 0.0, k.width - 1.0, k.height - 1.0])
        inside = np.abs(z - limit) > margin + 0.5
        inside[:2] &= z[:2] > margin - 0.5
        inside[2:] &= z[2:] < limit[2:] - margin
        if obs.occluded is not None:
            inside &= ~np.asarray(obs.occluded, dtype=bool)   # the robot's own body made them
        return inside

    def _whole_box(self, obs: Observation) -> bool:
        """Whether every edge of the observation's box lies inside the image
        (:meth:`_edges_inside`; a box the border cut says less than the track)."""
        return bool(self._edges_inside(obs).all())

    @staticmethod
    def _sanitise(obs: Observation) -> Optional[Observation]:
        """Drop what cannot be used: a NaN/negative laser reading (a dropout) or one without a
        laser pose is removed; an observation with non-finite poses or box, or with nothing
        left, is invalid (None)."""
        arrays = [obs.camera[0], obs.camera[1]]
        if obs.detection is not None:
            d = obs.detection
            arrays.append([d.u_min, d.v_min, d.u_max, d.v_max])
        if obs.laser is not None:
            arrays += [obs.laser[0], obs.laser[1]]
        if not math.isfinite(obs.stamp) or not all(np.all(np.isfinite(np.asarray(a, dtype=float)))
                                                    for a in arrays):
            return None
        r = obs.laser_range
        if r is not None and (obs.laser is None or math.isnan(r) or r < 0.0):
            obs = replace(obs, laser_range=None)
        if obs.detection is None and obs.laser_range is None:
            return None
        return obs

    def _rng(self, stamp: float, salt: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, salt, int(round(stamp * 1e6)) & 0xFFFFFFFFFFFF])

    def _predict(self, st: TrackState, t: float, diffuse: bool = True) -> TrackState:
        """Constant-velocity prediction; ``diffuse``: the orientation random walk enters each
        hypothesis' orientation covariance."""
        dt = max(0.0, t - st.stamp)
        xs = st.xs.copy()
        xs[:, C] += dt * xs[:, V]
        ps = _predicted_covariance(st.ps, dt, self.accel_std)
        if diffuse:
            ps[:, TH, TH] += self.rotation_diffusion ** 2 * dt * np.eye(3)
        return TrackState(t, xs, ps, st.rotations, st.log_w, st.updates)

    def _start(self, obs: Observation) -> Optional[TrackState]:
        if obs.detection is None:
            return None
        cut = obs.detection.touches_border(obs.intrinsics) or bool(obs.occluded is not None and np.any(obs.occluded))
        laser, laser_range = obs.laser, obs.laser_range
        if laser_range is None and cut:
            # (a whole box starts from its size, as before: it needs no laser reading)
            laser, laser_range = self._paired_laser(obs.stamp) or (laser, None)
        m = centre_measurement(obs.detection, obs.intrinsics, obs.camera, laser,
                               laser_range if self.model.use_laser else None, self.model, cut=cut)
        if m is None:
            return None
        p = np.zeros((STATE, STATE))
        p[C, C] = 4.0 * m.covariance  # σ × 2: the same detection is applied again below
        p[V, V] = np.eye(3) * self.initial_velocity_std ** 2
        p[TH, TH] = np.eye(3) * self.orientation_std_rad ** 2
        k = int(self.clouds)
        if self.initial_rotations is not None:
            rot = np.tile(np.array(self.initial_rotations, dtype=float).reshape(-1, 3, 3), (k, 1, 1))
        else:
            rot = Rotation.random(k * int(max(self.initial_hypotheses, self.hypotheses)),
                                  random_state=self._rng(0.0, 2)).as_matrix()
        n = len(rot)
        x = np.concatenate([m.position, np.zeros(6)])  # centre, δθ = 0, velocity 0
        return TrackState(obs.stamp, np.tile(x, (n, 1)), np.tile(p, (n, 1, 1)), rot,
                          np.full(n, -math.log(n)))

    def _paired_laser(self, stamp: float) -> Optional[Tuple[Pose, float]]:
        """(laser pose, range) of the newest finite laser reading in the history stamped at most
        ``start_laser_pair_s`` before ``stamp`` (and not after it), or None."""
        if self.start_laser_pair_s <= 0:
            return None
        times = [t for t, _ in self._log]
        for j in range(bisect.bisect_right(times, stamp) - 1, -1, -1):
            t, o = self._log[j]
            if t < stamp - self.start_laser_pair_s:
                break
            if o.detection is None and o.laser is not None and o.laser_range is not None \
                    and math.isfinite(o.laser_range):
                return o.laser, o.laser_range
        return None

    def _update(self, prior: Optional[TrackState], obs: Observation
                ) -> Tuple[Optional[TrackState], UpdateInfo]:
        """Prior (None: no track) + observation → posterior (None: still no track)."""
        if prior is None:
            st = self._start(obs)
            if st is None:
                return None, UpdateInfo(False, "no track: needs a detection inside the image")
        else:
            st = self._predict(prior, obs.stamp)
        info = UpdateInfo(True)
        if obs.detection is not None:
            post, info = self._detection_update(st, obs)
            if post is None:
                return (prior if prior is None else st), info
            st = post
        if self.model.use_laser and obs.laser is not None and obs.laser_range is not None \
                and not math.isnan(obs.laser_range):
            st, info.laser_on_target = self._laser_update(st, obs)
        elif obs.detection is None:
            return st, UpdateInfo(False, "laser not used")
        return self._resample(replace(st, updates=st.updates + 1)), info

    def _detection_update(self, st: TrackState, obs: Observation) -> Tuple[Optional[TrackState], UpdateInfo]:
        k, det, mdl = obs.intrinsics, obs.detection, self.model
        z = np.array([det.u_min, det.v_min, det.u_max, det.v_max])
        inside = self._edges_inside(obs)
        # the predicted boxes at the prior: the first linearisation below, and for a cut box
        # where each edge's corner lies
        *prior_box, across = box_edges(st.xs[:, C], st.rotations, 0.5 * self.edge_m, obs.camera[0],
                                       obs.camera[1], k.fx, k.fy, k.cx, k.cy, rotation_jacobian=True,
                                       extreme_across=True)
        if not inside.all():
            # a box cut by the border is the extent of the silhouette clipped to the image: an edge
            # inside the image is the silhouette's own only where the corner that makes it lies
            # inside too; otherwise it is where a slanted side leaves the image (the detector's
            # box, its labels: procan_ros/detection/scene.py). Kept when the hypotheses agree.
            span = np.array([k.height, k.width, k.height, k.width]) - 1.0
            own = (across > mdl.border_margin) & (across < span - mdl.border_margin)
            inside &= np.exp(st.log_w) @ own >= self.clipped_edge_agreement
        if mdl.use_size:
            a = np.eye(4)[inside]
        elif inside.all():
            a = np.array([[0.5, 0, 0.5, 0], [0, 0.5, 0, 0.5]])
        else:
            a = np.zeros((0, 4))
        if len(a) < 2:
            return None, UpdateInfo(False, "box cut by the image border")
        r = mdl.pixel_std ** 2 * (a @ a.T)
        # iterated EKF: re-linearise the box edges at the updated centre while it is uncertain
        spread = float(np.sqrt(np.exp(st.log_w) @ np.trace(st.ps[:, C, C], axis1=1, axis2=2)))  # typical hypothesis
        iterations = self.max_iterations if spread > self.iterate_above_m else 1
        refine = self.orientation_std_rad > 0
        x_lin, rot_lin = st.xs, st.rotations
        for i in range(iterations):
            if i == 0:
                edges, jac, valid, jac_r = prior_box
            else:
                if refine:
                    rot_lin = _rotate(x_lin[:, TH], st.rotations)
                edges, jac, valid, jac_r = box_edges(x_lin[:, C], rot_lin, 0.5 * self.edge_m, obs.camera[0],
                                                     obs.camera[1], k.fx, k.fy, k.cx, k.cy, rotation_jacobian=True)
            h = edges @ a.T + np.einsum("nmi,ni->nm", a @ jac, st.xs[:, C] - x_lin[:, C])
            if refine:
                h = h + np.einsum("nmi,ni->nm", a @ jac_r, st.xs[:, TH] - x_lin[:, TH])
            xk, pk, loglik, d2 = _kalman_batch(st.xs, st.ps, h, a @ jac, a @ z, r, a @ jac_r if refine else None)
            x_lin = xk
        loglik = np.where(valid, loglik, -np.inf)
        plausible = st.log_w > np.max(st.log_w) - math.log(1e3)
        best = float(np.min(np.where(valid & plausible, d2, np.inf)))
        if not best <= chi2.ppf(self.gate_prob, len(a)):
            return None, UpdateInfo(False, "gated out", d2=best)
        log_w = _normalise(st.log_w + self.weight_tempering * loglik, self.clouds, st.log_w)
        return _fold(TrackState(st.stamp, xk, pk, st.rotations, log_w, st.updates)), UpdateInfo(True, d2=best)

    def _laser_update(self, st: TrackState, obs: Observation) -> Tuple[TrackState, float]:
        """Mixture update with a laser reading: per hypothesis, the reading came from the cube
        (if the beam enters it) or is clutter; no return (+inf) only re-weights."""
        mdl = self.model
        origin, rot = obs.laser
        dist, jac, hit, jac_r = ray_hits(st.xs[:, C], st.rotations, 0.5 * self.edge_m, origin, rot[:, 0],
                                         rotation_jacobian=True)
        reading = float(obs.laser_range)
        if not math.isfinite(reading):
            # floored: with laser_miss_prob 0 a no-return on every hypothesis would weigh them all 0
            lik = np.maximum(np.where(hit, mdl.laser_miss_prob, 1.0), _LIKELIHOOD_FLOOR)
            log_w = _normalise(st.log_w + np.log(lik), self.clouds, st.log_w)
            return TrackState(st.stamp, st.xs, st.ps, st.rotations, log_w, st.updates), 0.0
        safe = np.where(hit, dist, reading)
        xk, pk, loglik, _ = _kalman_batch(st.xs, st.ps, safe[:, None], jac[:, None, :], np.array([reading]),
                                          np.array([[mdl.laser_std ** 2]]),
                                          jac_r[:, None, :] if self.orientation_std_rad > 0 else None)
        clutter = mdl.laser_clutter_prob / mdl.laser_max_range
        from_cube = np.where(hit, (1.0 - mdl.laser_clutter_prob - mdl.laser_miss_prob) * np.exp(loglik), 0.0)
        # floored: with laser_clutter_prob 0 a reading no hypothesis's beam explains weighs all 0
        lik = np.maximum(from_cube + clutter, _LIKELIHOOD_FLOOR)
        rho = from_cube / lik                              # P(reading from the cube | hypothesis)
        dx = xk - st.xs
        xm = st.xs + rho[:, None] * dx                      # mixture of "from the cube" and "clutter"
        pm = rho[:, None, None] * pk + (1 - rho)[:, None, None] * st.ps \
            + (rho * (1 - rho))[:, None, None] * np.einsum("ni,nj->nij", dx, dx)
        log_w = _normalise(st.log_w + np.log(lik), self.clouds, st.log_w)
        return _fold(TrackState(st.stamp, xm, pm, st.rotations, log_w, st.updates)), float(np.exp(log_w) @ rho)

    def _resample(self, st: TrackState) -> TrackState:
        """Systematic resample of each cloud to ``hypotheses`` (with a rotation jitter) when one
        cloud's effective sample size is below ``resample_ess`` of its size, or to thin the
        initial draw."""
        k, n = int(self.clouds), int(self.hypotheses)
        w = np.exp(st.log_w).reshape(k, -1) * k     # each cloud's weights, summing to 1
        size = w.shape[1]
        ess = 1.0 / np.sum(w ** 2, axis=1)
        thin = size > n and (np.min(ess) < n or st.updates >= self.initial_updates)
        if np.min(ess) >= self.resample_ess * min(n, size) and not thin:
            return st
        rng = self._rng(st.stamp, 3)
        idx = np.empty(k * n, dtype=int)
        for c in range(k):
            positions = (rng.random() + np.arange(n)) / n
            idx[c * n:(c + 1) * n] = c * size + np.minimum(np.searchsorted(np.cumsum(w[c]), positions), size - 1)
        jitter = Rotation.from_rotvec(rng.normal(0.0, self.jitter_rad, (k * n, 3))).as_matrix()
        ps = st.ps[idx]  # (a copy)
        if self.orientation_std_rad > 0:
            ps[:, TH, TH] += np.eye(3) * self.jitter_rad ** 2  # the jitter is orientation noise
        return TrackState(st.stamp, st.xs[idx], ps, st.rotations[idx] @ jitter, np.full(k * n, -math.log(k * n)),
                          st.updates)

    # --- history ------------------------------------------------------------------------------
    def _refilter(self, idx: int, new: Observation) -> UpdateInfo:
        prior = self._states[idx - 1] if idx > 0 else self._base
        states = self._states[:idx]
        info_new = UpdateInfo(False, "not applied")
        for j in range(idx, len(self._log)):
            _, obs = self._log[j]
            st, info = self._update(prior, obs)
            if obs is new:
                info_new = info
            states.append(st)
            prior = st
        self._states = states
        self.state = self._states[-1]
        return info_new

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
