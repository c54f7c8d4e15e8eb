"""Scan coverage: what the first SCAN sees whole before the cage reaches it (``test/scan_sweep.py``).

For the study's targets: when the camera first sees the cube whole and the least robot-cube
clearance before that; for 100 random front targets (0.3-0.5 m from the base centroid, z > 0.1 m):
the share seen whole before the robot comes within 1 cm, the share touched first, and the median
time of the first whole view. The shipped scan against the wrist-only sweep it replaced
(``scan.rescan_waypoints``, the j4/j5 list).

    .venv/bin/python benchmarks/scan_coverage.py [--targets 100] [--duration 40]

Prints a table; asserts nothing (test/test_scan_coverage.py does). ~1 min of wall time.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "test")]

from procan_ros.controller_config import load_controller_config  # noqa: E402
from procan_ros.cube_clearance import CubeClearance  # noqa: E402
from procan_ros.robot_config import load_robot_config  # noqa: E402
from procan_ros.scenario import load_scenario  # noqa: E402
from scan_sweep import EDGE_M, first_view, front_targets, record_scan, with_scan  # noqa: E402

STUDY = ("exp1", "exp2", "exp2_1", "exp3", "exp4", "exp5_1")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=100)
    parser.add_argument("--duration", type=float, default=40.0, help="sim seconds of scan recorded")
    args = parser.parse_args(argv)
    robot = load_robot_config()
    cfg = load_controller_config()
    scans = {"shipped": cfg,
             "wrist only (old)": with_scan(cfg, cfg.scan.rescan_joints, cfg.scan.rescan_waypoints)}
    for label, c in scans.items():
        print(f"== {label} scan")
        records = {}
        for name in STUDY:
            sc = load_scenario(name, robot)
            key = (sc.base_mass, tuple(sc.initial_joints))
            if key not in records:
                records[key] = (name, record_scan(name, args.duration, config=c))
            v = first_view(records[key][1], sc.target_position)
            seen = f"{v.time_s:5.2f} s" if v.time_s is not None else "  never"
            touched = f"touched at {v.touched_at_s:.2f} s" if v.touched_at_s is not None else ""
            print(f"  {name:7s} whole view {seen}  least clearance before {v.least_clearance_m * 100:5.1f} cm  {touched}")
        for key, (name, rec) in records.items():
            if key[1][0] != 0.0:
                continue                      # exp3's J1 = 3.14 start: front targets are behind it
            clearance = CubeClearance(rec.model, EDGE_M)
            views = [first_view(rec, p, clearance) for p in front_targets(rec, args.targets)]
            seen = [v.time_s for v in views if v.time_s is not None and v.touched_at_s is None]
            touched = sum(v.touched_at_s is not None for v in views)
            print(f"  random front targets, base {key[0]:g} kg ({name}): seen whole first {len(seen) / len(views):.0%}, "
                  f"touched first {touched / len(views):.0%}, median first view "
                  f"{np.median(seen) if seen else float('nan'):.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
