#!/usr/bin/env python3
"""TEST-ONLY closed loop: the capture controller core driving the PyBullet world directly (no ROS).

    ZeroGWorld.state() ──► ground-truth "estimate" (this harness only) ──► CaptureController.step
          ▲                                                                     │ rates, tool
          └── world.advance(period) ◄── set_pulses ◄── ServoDriverCore.command ◄┘

The shipped controller never reads ground truth: only this harness does, to stand in for the
detector + range fusion while they are being built. The stand-in estimate is the CubeSat centre
transformed into ``base_link`` (odometry pose), with optional Gaussian noise, reported only while
the centre projects into the camera image in front of the lens (so SCAN has to find it) and
``tracking`` as long as it is seen. The camera is never rendered (render() is the slow part).

``estimator="range_fusion"`` (``--range-fusion``, :class:`RangeFusionEstimate`): the estimate
comes instead from range fusion's core (:class:`procan_ros.target_estimator.TargetTracker`, the
node's defaults) fed with the CubeSat's true silhouette box clipped to the image (+ edge noise:
the detector's stand-in, ``test/world_sweep.py``) at the camera rate and the laser at its rate,
with the camera and laser poses from the measured joints and base pose; it passes the last
published estimate every cycle, as the controller node does. exp2_1: ~10 s wall instead of the
graph's 55 s; seeds 0-4 captured at 7.5-9.6 s with the base turned 0.21-0.34 rad (the graph:
7.6 s, 0.21 rad). ``estimator="detector"``
(``--detector``): the boxes come from the shipped detector on the rendered images (~26 s wall).

Usage (script): ``.venv/bin/python test/closed_loop_harness.py exp2_1 [exp2 ...] [--preset study]
[--noise 0.003] [--time-limit 60] [--orientation] [--range-fusion | --detector] [--phases]``; prints, per scenario: captured, time to capture, max base
attitude (rad, per axis α β γ about world X Y Z), max joint speed / ω (ω40 while held), collisions.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from procan_ros import dynamics as dyn  # noqa: E402
from procan_ros.capture_phases import CaptureController, ControlInput, TargetEstimate  # noqa: E402
from procan_ros.controller_config import (ControllerConfig, load_controller_config,  # noqa: E402
                                         load_controller_yaml, parse_controller_config)
from procan_ros.reach_bound import ReachBound, reach_bound  # noqa: E402
from procan_ros.robot_config import load_robot_config  # noqa: E402
from procan_ros.scenario import load_scenario  # noqa: E402
from procan_ros.servo_driver_core import ServoDriverCore  # noqa: E402
from procan_ros.sensor_poses import SensorPoses  # noqa: E402
from procan_ros.servo_model import load_servo_config  # noqa: E402
from procan_ros.target_estimator import Detection, Intrinsics, Observation, SensorModel, TargetTracker  # noqa: E402
from procan_ros.world_sim import ZeroGWorld  # noqa: E402

_REACH_CACHE: Dict[float, ReachBound] = {}


class RangeFusionEstimate:
    """``estimate_fn`` for :func:`run_scenario`: range fusion's core on ground-truth boxes and the
    world's laser (module docstring). ``pixel_std``: edge noise (px) of the boxes, also the
    tracker's model. ``detector``: boxes from the shipped detector on the rendered camera image
    instead (its best box scoring >= 0.25, as range_fusion takes it; ~4× the wall time)."""

    def __init__(self, world: ZeroGWorld, pixel_std: float = 2.0, seed: int = 0, detector: bool = False):
        from world_sweep import _true_box  # test-only detector stand-in
        # the estimate goes through range_fusion's message and the controller node's reading of it
        # (rclpy's message classes only: no graph)
        from procan_ros.nodes.controller import estimate_from_message
        from procan_ros.nodes.node_runtime import stamp_from_seconds
        from procan_ros.nodes.range_fusion import RangeFusionNode
        self._pose_msg, self._read, self._stamp = RangeFusionNode._pose_msg, estimate_from_message, stamp_from_seconds
        self._box = _true_box
        self.detector = None
        if detector:
            from procan_ros.detection.inference import Detector
            self.detector = Detector()
        cam = world.camera
        self.k = Intrinsics.from_matrix(cam.k, cam.width, cam.height)
        self.tracker = TargetTracker(model=SensorModel(pixel_std=pixel_std), seed=seed)
        self.poses = SensorPoses()
        self.camera_period = 1.0 / float(world.scenario.world["camera"]["rate_hz"])
        self.laser_period = 1.0 / float(world.scenario.world["laser"]["rate_hz"])
        self.next_camera = self.next_laser = 0.0
        self.pixel_std = pixel_std
        self.rng = np.random.default_rng(seed)
        self.last: Optional[TargetEstimate] = None

    def __call__(self, world: ZeroGWorld, state, rng, noise_std) -> Optional[TargetEstimate]:
        t = state.time
        self.poses.add_joints(t, world.measured_joints(state))
        self.poses.add_base(t, state.base_position, state.base_quaternion)
        _, sensor = self.poses.poses(t)
        publish = False
        if t + 1e-9 >= self.next_camera:
            self.next_camera += self.camera_period
            box = self._box(world, self.k, self.pixel_std, self.rng) if self.detector is None \
                else self._detect(world)
            if box is not None:
                ok = self.tracker.add(Observation(t, self.k, sensor["camera_optical"], Detection(t, *box),
                                                  sensor["laser"]))
                publish = ok and self.tracker.tracking(t)
        if t + 1e-9 >= self.next_laser:
            self.next_laser += self.laser_period
            ok = self.tracker.add(Observation(t, self.k, sensor["camera_optical"], laser=sensor["laser"],
                                              laser_range=world.laser_range()))
            info = self.tracker.last_info
            on_cube = info is not None and info.laser_on_target is not None and info.laser_on_target > 0.9
            publish = publish or (ok and on_cube and self.tracker.tracking(t))
        if publish:  # as range_fusion's _publish_estimate: world → base_link
            # range_fusion's own message, read by the controller node's own conversion
            est = self.tracker.published(t)
            b_r = Rotation.from_quat(state.base_quaternion).as_matrix()
            msg = self._pose_msg(self._stamp(t), "base_link", b_r.T @ (est.position - state.base_position),
                                 b_r.T @ est.covariance @ b_r, b_r.T @ est.orientation,
                                 b_r.T @ est.orientation_covariance @ b_r)
            self.last = self._read(msg)
        return self.last

    def _detect(self, world: ZeroGWorld) -> Optional[tuple]:
        det = self.detector.detect(world.render())
        det = det[det[:, 4] >= 0.25]
        return None if not len(det) else tuple(float(v) for v in det[int(np.argmax(det[:, 4]))])


@dataclass
class RunResult:
    scenario: str
    preset: str
    captured: bool
    time_to_capture_s: Optional[float]
    final_phase: str
    reason: str
    sim_time_s: float
    wall_time_s: float
    base_attitude_max_rad: List[float]        # |α|, |β|, |γ| max (world X, Y, Z)
    base_rotation_max_rad: float              # max rotation angle of the base from its start
    base_attitude_before_capture_max_rad: List[float]   # |α|, |β|, |γ| max until the capture (the study's span)
    base_displacement_max_m: float
    joint_speed_ratio_max: float              # max |q̇_j| / limit_j (ω, or ω40 while held)
    joint_speed_ratio_payload_max: float      # the same, only while the payload is held (vs ω40)
    command_ratio_max: float                  # max |commanded rate| / limit
    final_tcp_error_m: float
    collisions: int
    capture_attempts: int
    phases: List[tuple] = field(default_factory=list)
    trace: List[dict] = field(default_factory=list)

    def line(self) -> str:
        ttc = f"{self.time_to_capture_s:6.2f} s" if self.time_to_capture_s is not None else "   --   "
        att = ", ".join(f"{a:.3f}" for a in self.base_attitude_max_rad)
        pre = ", ".join(f"{a:.3f}" for a in self.base_attitude_before_capture_max_rad)
        return (f"{self.scenario:7s} {self.preset:8s} captured={str(self.captured):5s} t_capture={ttc} "
                f"end={self.final_phase}@{self.sim_time_s:.1f}s attitude max [{att}] rad "
                f"(rotation {self.base_rotation_max_rad:.3f}; until capture [{pre}]) disp {self.base_displacement_max_m * 100:.1f} cm "
                f"joint |q̇|/ω {self.joint_speed_ratio_max:.2f} (held/ω40 {self.joint_speed_ratio_payload_max:.2f}) "
                f"cmd/ω {self.command_ratio_max:.2f} collisions {self.collisions} attempts {self.capture_attempts} "
                f"wall {self.wall_time_s:.1f} s | {self.reason}")


def ground_truth_estimate(world: ZeroGWorld, state, rng: np.random.Generator, noise_std: float,
                          min_range: float = 0.0, with_orientation: bool = False) -> Optional[TargetEstimate]:
    """The harness's stand-in for range fusion: truth in base_link while the camera sees it."""
    cam_pos, cam_rot = world.camera_pose()
    p_cam = cam_rot.T @ (state.target_position - cam_pos)
    if p_cam[2] <= max(min_range, 0.02):
        return None
    u, v = world.camera.project(p_cam)
    if not (0 <= u <= world.camera.width - 1 and 0 <= v <= world.camera.height - 1):
        return None
    base_rot = Rotation.from_quat(state.base_quaternion).as_matrix()
    p_base = base_rot.T @ (state.target_position - state.base_position)
    if noise_std > 0:
        p_base = p_base + rng.normal(0.0, noise_std, 3)
    cov = np.eye(3) * max(noise_std, 1e-3) ** 2
    orientation = None
    if with_orientation:   # the cube's attitude in base_link (range fusion does not estimate it yet)
        orientation = (Rotation.from_quat(state.base_quaternion).inv()
                       * Rotation.from_quat(state.target_quaternion)).as_quat()
    return TargetEstimate(p_base, cov, state.time, True, orientation)


def run_scenario(name: str, preset: Optional[str] = None, config: Optional[ControllerConfig] = None,
                 noise_std: float = 0.0, time_limit: Optional[float] = None, seed: int = 0,
                 stop_at_capture: bool = False, estimate_fn=None, trace_every: int = 0,
                 with_orientation: bool = False, estimator: str = "truth") -> RunResult:
    """Run scenario ``name`` closed loop until DONE/ABORT or the time limit (sim s).
    ``estimator``: "truth" (:func:`ground_truth_estimate`), "range_fusion" or "detector"
    (:class:`RangeFusionEstimate` on true boxes or the detector's; ``noise_std`` unused);
    ``estimate_fn`` overrides them."""
    if estimator not in ("truth", "range_fusion", "detector"):
        raise ValueError(f"estimator must be 'truth', 'range_fusion' or 'detector', got {estimator!r}")
    wall0 = time.perf_counter()
    robot = load_robot_config()
    servo = load_servo_config()
    cfg = config or load_controller_config(preset=preset)
    sc = load_scenario(name, robot)
    period = float(sc.world["physics"]["control_period_s"])
    if sc.base_mass not in _REACH_CACHE:
        model = dyn.build_model(sc.base_mass)
        _REACH_CACHE[sc.base_mass] = reach_bound(model, model.createData(), robot.joint_limit,
                                                 cfg.reach, sc.base_mass)
    controller = CaptureController(robot, cfg, sc.base_mass, reach=_REACH_CACHE[sc.base_mass])
    world = ZeroGWorld(sc, robot, servo)
    if estimate_fn is None and estimator != "truth":
        estimate_fn = RangeFusionEstimate(world, seed=seed, detector=estimator == "detector")
    driver = ServoDriverCore(robot, servo, command_period=period, fixed_period=True)
    rng = np.random.default_rng(seed)
    limit = time_limit if time_limit is not None else sc.time_limit
    tool = False
    capture_time = None
    att_max = np.zeros(3)
    att_pre = np.zeros(3)
    rot_max = disp_max = 0.0
    ratio_max = ratio_payload_max = cmd_max = 0.0
    trace = []
    out = None
    try:
        state = world.state()
        driver.initialize(state.joint_position)
        k = 0
        while state.time < limit:
            est = estimate_fn(world, state, rng, noise_std) if estimate_fn else \
                ground_truth_estimate(world, state, rng, noise_std, with_orientation=with_orientation)
            base_lin_local = Rotation.from_quat(state.base_quaternion).inv().apply(
                np.vstack([state.base_linear_velocity, state.base_angular_velocity])).reshape(-1)
            inp = ControlInput(time=state.time, joint_position=world.measured_joints(state),
                               joint_velocity=state.joint_velocity, base_position=state.base_position,
                               base_quaternion=state.base_quaternion, estimate=est,
                               captured=state.captured, base_twist=base_lin_local)
            out = controller.step(inp)
            lim = robot.velocity_limit_payload if state.captured else robot.velocity_limit
            cmd_max = max(cmd_max, float(np.max(np.abs(out.rates) / lim)))
            driver.payload = state.captured
            world.set_pulses(driver.command(out.rates, state.time))
            if out.tool_close != tool:
                world.command_tool(out.tool_close)
                tool = out.tool_close
            if trace_every and k % trace_every == 0:
                trace.append({"t": state.time, "phase": out.phase, "reason": out.reason,
                              "joints": state.joint_position.round(3).tolist(),
                              "tcp_target_m": float(np.linalg.norm(state.tcp_position - state.target_position)),
                              "base_euler_rad": Rotation.from_quat(state.base_quaternion).as_euler("xyz").round(3).tolist(),
                              "collisions": world.collision_events,
                              "qd_ratio": float(np.max(np.abs(state.joint_velocity) / (
                                  robot.velocity_limit_payload if state.captured else robot.velocity_limit))),
                              **{kk: vv for kk, vv in out.info.items() if isinstance(vv, (int, float, str))}})
            if out.phase in ("DONE", "ABORT"):
                break
            world.advance(period)
            k += 1
            state = world.state()
            if state.captured and capture_time is None:
                capture_time = state.time
                if stop_at_capture:
                    break
            euler = Rotation.from_quat(state.base_quaternion).as_euler("xyz")
            att_max = np.maximum(att_max, np.abs(euler))
            if not state.captured:
                att_pre = np.maximum(att_pre, np.abs(euler))
            rot_max = max(rot_max, float(Rotation.from_quat(state.base_quaternion).magnitude()))
            disp_max = max(disp_max, float(np.linalg.norm(state.base_position)))
            lim = robot.velocity_limit_payload if state.captured else robot.velocity_limit
            r = float(np.max(np.abs(state.joint_velocity) / lim))
            ratio_max = max(ratio_max, r)
            if state.captured:
                ratio_payload_max = max(ratio_payload_max, r)
        final = world.state()
        return RunResult(
            scenario=name, preset=cfg.preset, captured=capture_time is not None,
            time_to_capture_s=capture_time, final_phase=out.phase if out else "none",
            reason=out.reason if out else "", sim_time_s=final.time,
            wall_time_s=time.perf_counter() - wall0, base_attitude_max_rad=att_max.tolist(),
            base_rotation_max_rad=rot_max, base_attitude_before_capture_max_rad=att_pre.tolist(),
            base_displacement_max_m=disp_max,
            joint_speed_ratio_max=ratio_max, joint_speed_ratio_payload_max=ratio_payload_max,
            command_ratio_max=cmd_max,
            final_tcp_error_m=float(np.linalg.norm(final.tcp_position - final.target_position)),
            collisions=world.collision_events, capture_attempts=len(world.capture_attempts),
            phases=list(controller.events), trace=trace)
    finally:
        world.close()


def controller_config_with(overrides, preset: Optional[str] = None) -> ControllerConfig:
    """config/controller.yaml with ``overrides`` ("section.key=value", the value YAML) applied
    to its common section."""
    raw = load_controller_yaml()
    for item in overrides:
        key, _, value = item.partition("=")
        section, _, name = key.partition(".")
        if not name or section not in raw["common"] or name not in raw["common"][section]:
            raise SystemExit(f"--set {item!r}: no key {key!r} in config/controller.yaml common")
        raw["common"][section][name] = yaml.safe_load(value)
    return parse_controller_config(raw, preset, "config/controller.yaml (with --set)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scenarios", nargs="*", default=["exp2_1"])
    parser.add_argument("--preset", default=None)
    parser.add_argument("--noise", type=float, default=0.0, help="estimate noise σ (m)")
    parser.add_argument("--time-limit", type=float, default=None)
    parser.add_argument("--phases", action="store_true", help="print the phase timeline")
    parser.add_argument("--orientation", action="store_true",
                        help="give the controller the cube's true attitude too (range fusion does not estimate it)")
    parser.add_argument("--range-fusion", action="store_true",
                        help="estimate from range fusion's core on ground-truth boxes and the laser")
    parser.add_argument("--detector", action="store_true",
                        help="... on the detector's boxes in the rendered images")
    parser.add_argument("--trace", type=int, default=0, help="print every Nth cycle")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a key of config/controller.yaml's common section (YAML value)")
    args = parser.parse_args(argv)
    config = controller_config_with(args.set, args.preset) if args.set else None
    for name in args.scenarios:
        res = run_scenario(name, preset=args.preset, config=config, noise_std=args.noise,
                           time_limit=args.time_limit,
                           trace_every=args.trace, with_orientation=args.orientation,
                           estimator="detector" if args.detector else
                           "range_fusion" if args.range_fusion else "truth")
        print(res.line(), flush=True)
        if args.phases:
            for t, phase, reason in res.phases:
                print(f"    {t:7.2f} s  {phase:8s} {reason}")
        for row in res.trace:
            print("    ", row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
