"""Test-only: sweep the eye-in-hand camera over the CubeSat in the PyBullet world (base free) and
collect what range fusion would receive — boxes, laser readings and the robot state — with the
ground truth beside them. Also a printing script (``python test/world_sweep.py``).

Boxes are the ground-truth silhouette boxes (the CubeSat's corners projected through the
camera model, plus Gaussian edge noise): the detector's stand-in until it lands. The camera and
laser poses given to the filter come from the *measured* joints and base pose through the
foundation model's forward kinematics (:class:`procan_ros.sensor_poses.SensorPoses`), as in the
node; the readings come from PyBullet (laser ray test with its noise and dropouts).
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional

import numpy as np
import pybullet

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from procan_ros import dynamics  # noqa: E402
from procan_ros.controller_config import load_controller_config  # noqa: E402
from procan_ros.cube_geometry import box_edges  # noqa: E402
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


def camera_waypoints(target: np.ndarray, distances, azimuths_deg, joints0) -> List[np.ndarray]:
    """Joint configurations (fixed-base IK) putting the camera at each distance from the target,
    looking at it, from directions turned by each azimuth about world z from the target→J1 line."""
    model = dynamics.build_model()
    data = model.createData()
    cfg = load_controller_config()
    robot = load_robot_config()
    shoulder = np.array([0.116, 0.0, 0.0])
    base_dir = shoulder - target
    base_dir /= np.linalg.norm(base_dir)
    out, q = [], np.asarray(joints0, dtype=float)
    for d, az in zip(distances, azimuths_deg):
        c, s = math.cos(math.radians(az)), math.sin(math.radians(az))
        toward_cam = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ base_dir
        look = -toward_cam
        tcp_goal = target + toward_cam * (d - CAMERA_TO_TCP)
        q, _, _ = solve_ik(model, data, q, tcp_goal, look, settings=cfg.ik, joint_limit=robot.joint_limit)
        out.append(q.copy())
    return out


def run_sweep(scenario: str = "exp2_1", duration: float = 14.0, pixel_std: float = 1.0, seed: int = 0,
              velocity: Optional[np.ndarray] = None, camera_rate: float = 15.0, laser_rate: float = 25.0,
              distances=(0.37, 0.3, 0.3, 0.32, 0.36, 0.3), azimuths=(0, 25, -10, -25, 10, 0)
              ) -> List[SweepSample]:
    sc = load_scenario(scenario)
    if velocity is not None:
        sc.target_linear_velocity = np.asarray(velocity, dtype=float)
    world = ZeroGWorld(sc)
    rng = np.random.default_rng(seed)
    try:
        cam = world.camera
        k = Intrinsics(cam.k[0, 0], cam.k[1, 1], cam.k[0, 2], cam.k[1, 2], cam.width, cam.height)
        seg = duration / len(distances)
        drift = sc.target_linear_velocity
        waypoints = []  # aimed at where the (drifting) target will be in the middle of each segment
        for i, (d, az) in enumerate(zip(distances, azimuths)):
            aim = sc.target_position + drift * (i + 0.5) * seg
            waypoints += camera_waypoints(aim, [d], [az], waypoints[-1] if waypoints else IK_SEED)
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
            if det is not None or reading is not None:
                obs = Observation(t, k, sensor["camera_optical"],
                                  None if det is None else Detection(t, *det),
                                  sensor["laser"], reading)
                truth = world.target_pose()[0]
                cam_p = sensor["camera_optical"][0]
                face = _face_distance(world, sensor["laser"]) if reading is not None and math.isfinite(reading) else None
                on_target = face is not None and abs(face - reading) < 0.02
                samples.append(SweepSample(t, obs, truth, float(np.linalg.norm(truth - cam_p)), on_target))
            # scripted motion: blend towards the current waypoint (the servo plant limits the speed)
            w = min(int(t / seg), len(waypoints) - 1)
            world.set_pulses(angles_to_pulses(world.servo, waypoints[w]))
            world.advance(period)
        return samples
    finally:
        world.close()


def _true_box(world: ZeroGWorld, k: Intrinsics, pixel_std: float, rng) -> Optional[tuple]:
    """The CubeSat's projected silhouette box (+ edge noise), None when it is not fully in front
    of the camera or not in the image at all; edges are clipped to the image."""
    pos, quat = world.target_pose()
    rot = np.array(pybullet.getMatrixFromQuaternion(quat)).reshape(3, 3)
    cam_p, cam_r = world.camera_pose()
    e, _, valid = box_edges(pos, rot[None], 0.5 * EDGE_M, cam_p, cam_r, k.fx, k.fy, k.cx, k.cy)
    if not valid[0]:
        return None
    e = e[0] + rng.normal(0.0, pixel_std, 4)
    e = np.clip(e, [-0.5, -0.5, -0.5, -0.5], [k.width - 0.5, k.height - 0.5, k.width - 0.5, k.height - 0.5])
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
