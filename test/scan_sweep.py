"""TEST-ONLY: what the first SCAN sweeps past before it sees a target (no ROS).

:func:`record_scan` runs the capture controller's SCAN in the PyBullet world with no estimate ever
given and the CubeSat's collisions off (the sweep never stops, nothing is pushed), and records the
free-flyer configuration q (13,: base pose and joints, world). :func:`first_view` then replays that
record against a cube (edge 0.1 m, faces along the world axes, still at its scenario position):
when the camera first sees it whole, and how close the robot's collision geometry
(:class:`procan_ros.cube_clearance.CubeClearance`) came to it before. Used by
``benchmarks/scan_coverage.py`` and ``test/test_scan_coverage.py``.
"""
from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np
import pinocchio as pin

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from procan_ros import dynamics as dyn  # noqa: E402
from procan_ros.capture_phases import CaptureController, ControlInput  # noqa: E402
from procan_ros.controller_config import ControllerConfig, load_controller_config  # noqa: E402
from procan_ros.cube_clearance import CubeClearance  # noqa: E402
from procan_ros.cube_geometry import box_edges  # noqa: E402
from procan_ros.reach_bound import reach_bound  # noqa: E402
from procan_ros.robot_config import load_robot_config  # noqa: E402
from procan_ros.scenario import load_scenario  # noqa: E402
from procan_ros.servo_driver_core import ServoDriverCore  # noqa: E402
from procan_ros.servo_model import load_servo_config  # noqa: E402
from procan_ros.target_estimator import EDGE_M  # noqa: E402
from procan_ros.world_sim import CameraModel, ZeroGWorld  # noqa: E402

WHOLE_MARGIN_PX = 4.0     # every corner this far inside the image counts as a whole view
TOUCH_M = 0.01            # the robot this close to the cube counts as touching it


@dataclass
class ScanRecord:
    model: pin.Model
    camera: CameraModel
    samples: List[Tuple[float, np.ndarray]]     # (time s, q (13,))


@dataclass
class FirstView:
    time_s: Optional[float]          # first whole view (None: never)
    least_clearance_m: float         # before that view (or over the whole record)
    touched_at_s: Optional[float]    # first time within TOUCH_M before the view


def with_scan(cfg: ControllerConfig, joints, waypoints) -> ControllerConfig:
    """``cfg`` with the first scan's joints (0-based indices) and waypoints replaced, the light
    base's too (its waypoints are of the same joints)."""
    wps = tuple(tuple(map(float, w)) for w in waypoints)
    return dataclasses.replace(cfg, scan=dataclasses.replace(
        cfg.scan, joints=tuple(joints), waypoints=wps, light_waypoints=wps))


def record_scan(scenario: str = "exp5_1", duration_s: float = 12.0, every_s: float = 0.05,
                config: Optional[ControllerConfig] = None) -> ScanRecord:
    """SCAN of ``scenario``'s robot (its base mass and initial joints) for ``duration_s`` of sim
    time with no estimate, sampled every ``every_s``."""
    robot, servo = load_robot_config(), load_servo_config()
    cfg = config or load_controller_config()
    sc = load_scenario(scenario, robot)
    model = dyn.build_model(sc.base_mass)
    reach = reach_bound(model, model.createData(), robot.joint_limit, cfg.reach, sc.base_mass)
    controller = CaptureController(robot, cfg, sc.base_mass, reach=reach)
    world = ZeroGWorld(sc, robot, servo)
    try:
        world._set_target_collisions(False)
        period = float(sc.world["physics"]["control_period_s"])
        driver = ServoDriverCore(robot, servo, command_period=period, fixed_period=True)
        state = world.state()
        driver.initialize(state.joint_position)
        samples, next_t = [], 0.0
        while state.time < duration_s:
            out = controller.step(ControlInput(
                time=state.time, joint_position=state.joint_position, joint_velocity=state.joint_velocity,
                base_position=state.base_position, base_quaternion=state.base_quaternion, estimate=None,
                captured=False, base_twist=np.zeros(6)))
            if out.phase != "SCAN":
                break
            world.set_pulses(driver.command(out.rates, state.time))
            if state.time + 1e-9 >= next_t:
                next_t += every_s
                samples.append((state.time, dyn.configuration(state.base_position, state.base_quaternion,
                                                              state.joint_position)))
            world.advance(period)
            state = world.state()
        return ScanRecord(model, world.camera, samples)
    finally:
        world.close()


def _whole(camera: CameraModel, pose: pin.SE3, centre: np.ndarray) -> bool:
    edges, _, valid = box_edges(centre, np.eye(3)[None], 0.5 * EDGE_M, pose.translation, pose.rotation,
                                camera.fx, camera.fy, camera.cx, camera.cy)
    u0, v0, u1, v1 = edges[0]
    m = WHOLE_MARGIN_PX
    return bool(valid[0] and u0 > m and v0 > m and u1 < camera.width - 1 - m and v1 < camera.height - 1 - m)


def first_view(record: ScanRecord, centre, clearance: Optional[CubeClearance] = None) -> FirstView:
    """Replay ``record`` against a cube at ``centre`` (world, m)."""
    centre = np.asarray(centre, dtype=float)
    clearance = clearance or CubeClearance(record.model, EDGE_M)
    data = record.model.createData()
    least, touched = float("inf"), None
    for t, q in record.samples:
        if _whole(record.camera, dyn.frame_pose(record.model, data, q, "camera_optical"), centre):
            return FirstView(t, least, touched)
        d = clearance(q, centre)
        least = min(least, d)
        if d < TOUCH_M and touched is None:
            touched = t
    return FirstView(None, least, touched)


def front_targets(record: ScanRecord, n: int = 100, seed: int = 0) -> np.ndarray:
    """``n`` random cube centres (seeded): 0.3-0.5 m from the base centroid (the study's targets
    are 0.36-0.62 m), above z = 0.1 m and in front of x = -0.15 m, at least 5 cm clear of the
    robot at the record's start."""
    rng = np.random.default_rng(seed)
    clearance = CubeClearance(record.model, EDGE_M)
    q0 = record.samples[0][1]
    out = []
    while len(out) < n:
        p = rng.uniform(-0.5, 0.5, 3)
        if 0.3 <= np.linalg.norm(p) <= 0.5 and p[2] > 0.1 and p[0] > -0.15 and clearance(q0, p) > 0.05:
            out.append(p)
    return np.array(out)
