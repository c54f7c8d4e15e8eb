#!/usr/bin/env python3
"""Time per control cycle of the capture controller core (procan_ros/capture_phases.py).

Drives CaptureController on a kinematic free-floating plant (rates integrated exactly, base from
−H_b⁻¹H_bm θ̇, target a still point) through exp2_1's cycle and prints, per phase, the median and
max wall time of step() (the APPROACH entry includes the plan). No ROS, no PyBullet.

Usage: .venv/bin/python benchmarks/controller_benchmark.py [--preset default|study]
"""
from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from procan_ros import dynamics as dyn, rmrc  # noqa: E402
from procan_ros.capture_phases import CaptureController, ControlInput, TargetEstimate  # noqa: E402
from procan_ros.controller_config import load_controller_config  # noqa: E402
from procan_ros.robot_config import load_robot_config  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default=None)
    args = ap.parse_args()
    robot = load_robot_config()
    cfg = load_controller_config(preset=args.preset)
    t0 = time.perf_counter()
    c = CaptureController(robot, cfg, robot.base_mass("heavy"))
    print(f"constructor (reach bound included): {time.perf_counter() - t0:.2f} s")
    q = dyn.configuration(joints=robot.pose("stowed"))
    target, captured, t, dt = np.array([0.3, 0.0, 0.4]), False, 0.0, cfg.control_period_s
    times = defaultdict(list)
    while t < 60.0:
        rot = pin.Quaternion(q[3:7]).toRotationMatrix()
        est = TargetEstimate(rot.T @ (target - q[:3]), np.eye(3) * 1e-6, t) if t > 0.5 else None
        s = time.perf_counter()
        out = c.step(ControlInput(t, q[7:].copy(), np.zeros(6), q[:3].copy(), q[3:7].copy(), est, captured))
        times[out.phase].append(time.perf_counter() - s)
        if out.tool_close and not captured and np.linalg.norm(rmrc.tcp_pose(c.model, c.data, q)[0] - target) < 0.03:
            captured = True
        model, data = (c.motion_planner.payload_model, c.motion_planner.payload_data) if captured else (c.model, c.data)
        vb = rmrc.base_rate_map(model, data, q) @ out.rates
        q = pin.integrate(model, q, np.concatenate([vb, out.rates]) * dt)
        if captured:
            target = rmrc.tcp_pose(c.model, c.data, q)[0]
        t += dt
        if out.phase in ("DONE", "ABORT"):
            break
    print(f"ended {out.phase} at {t:.2f} s sim: {out.reason}")
    for phase, ts in times.items():
        ms = np.array(ts) * 1e3
        print(f"{phase:9s} cycles {len(ms):5d}  median {np.median(ms):7.2f} ms  max {ms.max():8.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
