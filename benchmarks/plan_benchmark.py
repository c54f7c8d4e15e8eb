#!/usr/bin/env python3
"""Wall time of the APPROACH plan (:meth:`procan_ros.motion_planner.MotionPlanner.make_plan`)
from the whole graph's find poses of exp2_1, exp3, exp5_1 and exp2 (the light base).

The inputs are those of the lock-step graph runs of main c29ddc6 (2026-12-13; exp2: 484b181,
2026-12-14) at the moment the controller planned (the joints, the base pose from /base/odom and
the target fix in ``world``; the cube's faces along the world axes), rounded as printed. In
lock-step runs the sim waits for the plan; in real time the arm holds meanwhile, so this is how
long a real-time run stands still after the target is found. Prints per scenario the best and median of ``--repeat`` plans, and the plan.
``--workers N`` plans in N worker processes (``approach.plan_workers``; 0: in this process; the
default is config/controller.yaml's); the pool is started before the timing.
No ROS, no PyBullet.

Usage: .venv/bin/python benchmarks/plan_benchmark.py [--repeat 3] [--workers N] [scenario ...]
"""
from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from procan_ros.capture_phases import CaptureController, ControlInput  # noqa: E402
from procan_ros import plan_pool  # noqa: E402
from procan_ros.controller_config import load_controller_config  # noqa: E402
from procan_ros.robot_config import load_robot_config  # noqa: E402
from procan_ros.scenario import load_scenario  # noqa: E402

# scenario: (time s, joints rad, base position m, base quaternion xyzw, target fix m (world))
FIND_POSES = {
    "exp2_1": (2.46, [0.0, 2.6, 2.6, 0.2026, -0.8411, 0.0029], [-0.00096, 0.00059, -0.0005],
               [-0.0096, -0.00353, 0.01202, 0.99988], [0.2986, 0.0028, 0.3987]),
    "exp3": (2.18, [3.0864, 2.6, 2.6, 0.2967, -0.7797, 0.0031], [0.00074, -0.00062, -0.00019],
             [0.00893, 0.00666, 0.00436, 0.99993], [-0.102, -0.0006, 0.4039]),
    "exp2": (2.8, [0.0, 2.6, 2.6, 0.2025, -0.902, -0.0584], [-0.00359, -0.00053, -0.00247],
             [-0.0292, -0.00764, 0.03753, 0.99884], [0.3063, 0.0014, 0.4067]),
    "exp5_1": (7.78, [0.0, 2.9974, 1.4296, 2.4605, 2.1848, -0.0044], [0.00736, 0.00084, -0.0032],
               [-0.00637, 0.13104, 0.01256, 0.99128], [0.2567, -0.1492, 0.3077]),
}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenarios", nargs="*", default=list(FIND_POSES))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args()
    robot, cfg = load_robot_config(), load_controller_config()
    if args.workers is not None:
        cfg = dataclasses.replace(cfg, approach=dataclasses.replace(cfg.approach, plan_workers=args.workers))
    if cfg.approach.plan_workers > 1:
        pool = plan_pool.shared_pool(cfg.approach.plan_workers)
        for f in [pool.executor.submit(time.sleep, 0.5) for _ in range(pool.workers)]:
            f.result()                              # every worker is up
    print(f"plan_workers {cfg.approach.plan_workers}")
    for name in args.scenarios:
        t, joints, base_p, base_q, target = FIND_POSES[name]
        quat = np.asarray(base_q) / np.linalg.norm(base_q)
        inp = ControlInput(t, np.asarray(joints), np.zeros(6), np.asarray(base_p), quat, None, False)
        controller = CaptureController(robot, cfg, load_scenario(name, robot).base_mass)
        walls, plan = [], None
        for _ in range(args.repeat):
            controller.reset()
            t0 = time.perf_counter()
            plan = controller.make_plan(np.asarray(target), inp)
            walls.append(time.perf_counter() - t0)
        what = "no plan" if plan is None else \
            f"{plan.label}, predicted base rotation {plan.predicted_rotation:.3f} rad, transit {plan.duration:.2f} s"
        print(f"{name}: plan {min(walls):.2f} s best, {statistics.median(walls):.2f} s median "
              f"of {len(walls)} | {what}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
