"""Test-only: sweep the eye-in-hand camera over the CubeSat in the PyBullet world (base free) and
collect what range fusion would receive — boxes, laser readings and the robot state — with the
ground truth beside them. Also a printing script (``python test/world_sweep.py``).

Boxes are the ground-truth silhouette boxes (the CubeSat's corners projected through the
camera model, plus Gaussian edge noise): the detector's stand-in until it lands. The camera and
laser poses given to the filter come from the *measured* joints and base pose through the
foundation model's forward kinematics (:class:`procan_ros.sensor_poses.SensorPoses`), as in the
node; the readings come from PyBullet (laser ray test with its noise and dropouts). The arm
follows a scripted camera path (:class:`CameraScript`; :data:`SWEEP_1`, :data:`SWEEP_2`: 0.2-0.5 m
from the CubeSat centre; :data:`DRIFT_SWEEP`: a drifting CubeSat at 0.25-0.45 m).
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional

import numpy as np
import pybullet
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from procan_ros import dynamics  # noqa: E402
from procan_ros.controller_config import load_controller_config  # noqa: E402
from procan_ros.cube_geometry import CORNER_SIGNS, MIN_DEPTH_M  # noqa: E402
from procan_ros.detection.scene import silhouette_in_image  # noqa: E402
from procan_ros.rmrc import solve_ik  # noqa: E402
from procan_ros.robot_config import load_robot_config  # noqa: E402
from procan_ros.scenario import load_scenario  # noqa: E402
from procan_ros.sensor_poses import SensorPoses  # noqa: E402
from procan_ros.servo_model import angles_to_pulses  # noqa: E402
from procan_ros.target_estimator import EDGE_M, Detection, Intrinsics, Observation  # noqa: E402
from procan_ros.world_sim import ZeroGWorld  # noqa: E402

CAMERA_TO_TCP = 0.128
IK_SEED = np.array([0.0, 1.5, 2.0, 0.0, -1.0, 0.0])  # arm raised in front of the base


@dataclass
class SweepSample:
    stamp: float
    observation: Observation
    truth: np.ndarray          # CubeSat centre in world (m)
    camera_distance: float     # m
    laser_on_target: bool      # the reading is finite and within 2 cm of the true face distance


def camera_direction(azimuth_deg: float, elevation_deg: float, target: np.ndarray) -> np.ndarray:
    """Unit vector from the target towards the camera: the target→J1 line turned up by the
    elevation (about the horizontal axis across it: towards the horizontal, behind the base), then
    by the azimuth about world z."""
    shoulder = np.array([0.116, 0.0, 0.0])
    v = shoulder - target
    v /= np.linalg.norm(v)
    across = np.cross(v, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    v = Rotation.from_rotvec(across * math.radians(elevation_deg)).apply(v)
    return Rotation.from_rotvec([0.0, 0.0, math.radians(azimuth_deg)]).apply(v)


def _square_to_axes(look: np.ndarray) -> np.ndarray:
    """Tool orientation (``tcp``/``link6`` axes in world) looking along ``look`` with the tool's y
    as close to world y as it goes: for a look in the world x-z plane the cage's walls are then
    square to an axis-aligned CubeSat's y faces (rolled 45° its diagonal would touch them), and to
    the others when looking along x or z."""
    x = look / np.linalg.norm(look)
    y = np.array([0.0, 1.0, 0.0]) - x[1] * x
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


class CameraScript:
    """The scripted camera motion: waypoints (distance m, azimuth °, elevation °; see
    :func:`camera_direction`) about the CubeSat, one per segment of ``duration / len`` s. In each
    segment the camera moves from the previous waypoint to this one in spherical coordinates about
    the (true, possibly drifting) target over the first ``move_fraction`` of the segment (smooth
    step), then holds; the arm follows by fixed-base IK re-solved every ``replan_s`` with the
    measured base pose (the free base turns as the arm moves: a plan made once for the initial
    base pose leaves the camera centimetres off) and seeded with the last solution (no wrist
    flips between waypoints)."""

    def __init__(self, distances, azimuths, elevations, duration: float, move_fraction: float = 0.6,
                 replan_s: float = 0.1):
        self.way = np.column_stack([distances, azimuths, elevations]).astype(float)
        self.seg = duration / len(self.way)
        self.move_fraction = move_fraction
        self.replan_s = replan_s
        self.model = dynamics.build_model()
        self.data = self.model.createData()
        self.cfg = load_controller_config()
        self.limit = load_robot_config().joint_limit
        self.q = IK_SEED.copy()
        self.next_plan = 0.0
        self.reference: Optional[np.ndarray] = None

    def goal(self, t: float) -> np.ndarray:
        """(distance, azimuth, elevation) of the camera at time ``t``."""
        w = min(int(t / self.seg), len(self.way) - 1)
        if w == 0:
            return self.way[0]
        s = min(1.0, max(0.0, (t - w * self.seg) / (self.move_fraction * self.seg)))
        s = s * s * (3.0 - 2.0 * s)
        return (1.0 - s) * self.way[w - 1] + s * self.way[w]

    def joints(self, t: float, target: np.ndarray, base_position, base_quaternion) -> np.ndarray:
        if t + 1e-9 >= self.next_plan:
            self.next_plan += self.replan_s
            d, az, el = self.goal(t)
            if self.reference is None:
                self.reference = np.array(target, dtype=float)  # directions fixed in world
            toward_cam = camera_direction(az, el, self.reference)
            self.q, _, _ = solve_ik(self.model, self.data, self.q, target + toward_cam * (d - CAMERA_TO_TCP),
                                    None, settings=self.cfg.ik, joint_limit=self.limit,
                                    target_rotation=_square_to_axes(-toward_cam),
                                    base_position=base_position, base_quaternion=base_quaternion)
        return self.q


# Two sweeps covering 0.2-0.5 m of camera distance from the CubeSat centre (exp2_1), the camera
# upright, from behind and above the base (elevation 45-55° from the target->J1 line, i.e. looking
# 10-20° up at the CubeSat: along the target->J1 line the arm cannot hold the camera farther than
# ~0.37 m), in to 0.2 m (the cube's near face then 0.15 m from the camera, 4 cm inside the tool's
# cage; more oblique, or turning about it there, its faces would touch the cage) and back out
# along the same line.
SWEEP_1 = dict(distances=(0.45, 0.5, 0.4, 0.3, 0.22, 0.2, 0.3, 0.45),
               azimuths=(0, 10, -10, 15, 0, 0, 0, -15),
               elevations=(45, 45, 45, 45, 65, 65, 65, 45))
SWEEP_2 = dict(distances=(0.5, 0.42, 0.34, 0.28, 0.21, 0.2, 0.3, 0.42),
               azimuths=(-10, 15, -15, 10, 0, 0, 0, -5),
               elevations=(45, 45, 45, 45, 65, 65, 65, 45))
# A CubeSat drifting at 0.02 m/s (18 cm over the sweep), the camera at 0.25-0.45 m: the cube does
# not enter the cage (closer in, the arm lags the moving target and the cage touches it).
DRIFT_SWEEP = dict(duration=12.0, velocity=np.array([0.0, 0.014, 0.014]),
                   distances=(0.45, 0.36, 0.28, 0.25, 0.34, 0.45), azimuths=(0, 10, -5, 0, -10, 0),
                   elevations=(45, 45, 50, 55, 50, 45))


def run_sweep(scenario: str = "exp2_1", duration: float = 18.0, pixel_std: float = 1.0, seed: int = 0,
              velocity: Optional[np.ndarray] = None, camera_rate: float = 15.0, laser_rate: float = 25.0,
              distances=SWEEP_1["distances"], azimuths=SWEEP_1["azimuths"],
              elevations=SWEEP_1["elevations"]) -> List[SweepSample]:
    """Sweep the camera through the waypoints (:class:`CameraScript`) and collect what range fusion
    receives, with the ground truth."""
    sc = load_scenario(scenario)
    if velocity is not None:
        sc.target_linear_velocity = np.asarray(velocity, dtype=float)
    world = ZeroGWorld(sc)
    rng = np.random.default_rng(seed)
    try:
        cam = world.camera
        k = Intrinsics.from_matrix(cam.k, cam.width, cam.height)
        script = CameraScript(distances, azimuths, elevations, duration)
        poses = SensorPoses()
        period = float(sc.world["physics"]["control_period_s"])
        steps = int(round(duration / period))
        next_cam = next_laser = 0.0
        samples: List[SweepSample] = []
        for i in range(steps + 1):
            t = i * period
            st = world.state()
            poses.add_joints(t, world.measured_joints(st))
            poses.add_base(t, st.base_position, st.base_quaternion)
            _, sensor = poses.poses(t)
            det = None
            reading = None
            if t + 1e-9 >= next_cam:
                next_cam += 1.0 / camera_rate
                det = _true_box(world, k, pixel_std, rng)
            if t + 1e-9 >= next_laser:
                next_laser += 1.0 / laser_rate
                reading = world.laser_range()
            truth = world.target_pose()[0]
            if det is not None or reading is not None:
                obs = Observation(t, k, sensor["camera_optical"],
                                  None if det is None else Detection(t, *det),
                                  sensor["laser"], reading)
                cam_p = sensor["camera_optical"][0]
                face = _face_distance(world, sensor["laser"]) if reading is not None and math.isfinite(reading) else None
                on_target = face is not None and abs(face - reading) < 0.02
                samples.append(SweepSample(t, obs, truth, float(np.linalg.norm(truth - cam_p)), on_target))
            q = script.joints(t, truth, st.base_position, st.base_quaternion)
            world.set_pulses(angles_to_pulses(world.servo, q))
            world.advance(period)
        return samples
    finally:
        world.close()


def clipped_box_with_noise(uv: np.ndarray, width: int, height: int, pixel_std: float, rng):
    """The detector's stand-in box of projected corners ``uv`` (px): the box of the silhouette
    clipped to the image, as the detector's labels (``silhouette_in_image``), with Gaussian edge
    noise only off the border (the detector puts a cut edge on the border). Returns (noisy
    edges, exact edges) or None when the clipped silhouette is empty."""
    _, clipped = silhouette_in_image(uv, width, height)
    if len(clipped) < 3:
        return None
    exact = np.r_[clipped.min(axis=0), clipped.max(axis=0)]
    lo, hi = np.full(4, -0.5), np.array([width - 0.5, height - 0.5] * 2)
    on_border = (exact <= lo + 1e-6) | (exact >= hi - 1e-6)
    return np.clip(np.where(on_border, exact, exact + rng.normal(0.0, pixel_std, 4)), lo, hi), exact


def _true_box(world: ZeroGWorld, k: Intrinsics, pixel_std: float, rng) -> Optional[tuple]:
    """The CubeSat's silhouette box (:func:`clipped_box_with_noise`), None when a corner is not in
    front of the camera or the cube is not in the image."""
    pos, quat = world.target_pose()
    rot = np.array(pybullet.getMatrixFromQuaternion(quat)).reshape(3, 3)
    cam_p, cam_r = world.camera_pose()
    corners = (pos + 0.5 * EDGE_M * CORNER_SIGNS @ rot.T - cam_p) @ cam_r
    if np.any(corners[:, 2] <= MIN_DEPTH_M):
        return None
    uv = np.column_stack([k.fx * corners[:, 0] / corners[:, 2] + k.cx, k.fy * corners[:, 1] / corners[:, 2] + k.cy])
    box = clipped_box_with_noise(uv, k.width, k.height, pixel_std, rng)
    if box is None:
        return None
    e = box[0]
    if e[2] - e[0] < 4 or e[3] - e[1] < 4:
        return None
    return tuple(e) + (1.0,)


def _face_distance(world: ZeroGWorld, laser_pose) -> Optional[float]:
    """Noise-free distance along the laser beam to the CubeSat (None: the beam misses it)."""
    p, r = laser_pose
    hit = pybullet.rayTest(p.tolist(), (p + 2.0 * r[:, 0]).tolist(), physicsClientId=world.client)[0]
    if hit[0] != world.target:
        return None
    return hit[2] * 2.0


def evaluate(samples: List[SweepSample], tracker, settle: float = 2.0):
    """Feed the tracker; per accepted detection: error (m), NEES, laser-on-target flag, distance."""
    rows = []
    for s in samples:
        ok = tracker.add(s.observation)
        if not ok or s.observation.detection is None or s.stamp < settle:
            continue
        est = tracker.published()
        e = est.position - s.truth
        laser_recent = any(x.laser_on_target for x in samples
                           if s.stamp - 0.2 <= x.stamp <= s.stamp)
        rows.append((s.stamp, float(np.linalg.norm(e)), float(e @ np.linalg.solve(est.covariance, e)),
                     laser_recent, s.camera_distance))
    return np.array(rows)


if __name__ == "__main__":  # pragma: no cover - a printing helper
    import time

    from procan_ros.target_estimator import SensorModel, TargetTracker
    t0 = time.perf_counter()
    samples = run_sweep()
    print(f"sweep: {len(samples)} samples in {time.perf_counter() - t0:.1f} s wall; distances "
          f"{min(s.camera_distance for s in samples):.3f}-{max(s.camera_distance for s in samples):.3f} m; "
          f"boxes {sum(s.observation.detection is not None for s in samples)}; laser on target "
          f"{sum(s.laser_on_target for s in samples)}")
    for name, model in (("laser+size", SensorModel(pixel_std=1.0)),
                        ("size only", SensorModel(pixel_std=1.0, use_laser=False)),
                        ("laser only", SensorModel(pixel_std=1.0, use_size=False))):
        rows = evaluate(samples, TargetTracker(model=model))
        for label, mask in (("laser on target", rows[:, 3] > 0), ("laser off", rows[:, 3] == 0)):
            if mask.any():
                r = rows[mask]
                print(f"{name:11s} {label:15s}: n={mask.sum():3d} RMS {1000 * math.sqrt(np.mean(r[:, 1] ** 2)):.1f} mm, "
                      f"95% ellipsoid holds truth {np.mean(r[:, 2] < 7.81):.2f}")
