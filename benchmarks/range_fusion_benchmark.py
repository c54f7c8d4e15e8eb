"""Range-fusion benchmark: estimator update time, node latency (detection published → estimate
received, through DDS), and the error figures of laser+size fusion, size only and laser only
(box centre + laser) side by side, on world sweeps (``test/world_sweep.py``: two sweeps of the
camera at 0.2-0.5 m from a static CubeSat, one at 0.25-0.45 m from a CubeSat drifting at
0.02 m/s) and synthetic sweeps.

    .venv/bin/python benchmarks/range_fusion_benchmark.py [--quick] [--no-node]

Prints tables; asserts nothing (the tests do).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "test")]

from procan_ros.target_estimator import SensorModel, TargetTracker  # noqa: E402

MODES = {"laser+size": dict(), "size only": dict(use_laser=False), "laser only": dict(use_size=False)}


def world_errors(samples, mode, settle=2.0):
    """RMS error (m), fraction of the time the 95 % ellipsoid holds the truth, mean NEES and the
    number of estimates: while the laser is on the target (size only: all)."""
    from world_sweep import evaluate
    rows = evaluate(samples, TargetTracker(model=SensorModel(pixel_std=1.0, **MODES[mode])), settle=settle)
    sel = rows if mode == "size only" else rows[rows[:, 3] > 0]
    return math.sqrt(np.mean(sel[:, 1] ** 2)), float(np.mean(sel[:, 2] < 7.81)), float(np.mean(sel[:, 2])), len(sel)


def synthetic_errors(seed, mode):
    import test_target_estimator as synth
    data = synth.sweep(np.random.default_rng(seed), laser=mode != "size only")
    tracker = TargetTracker(model=SensorModel(pixel_std=1.5, **MODES[mode]), seed=seed)
    errors, nees = synth.run(tracker, data)
    return (math.sqrt(np.mean(errors[20:] ** 2)), float(np.mean(nees[20:] < 7.81)), float(np.mean(nees[20:])),
            len(errors) - 20)


def update_times(samples):
    tracker = TargetTracker(model=SensorModel(pixel_std=1.0))
    times = {"detection": [], "laser": []}
    for s in samples:
        t0 = time.perf_counter()
        tracker.add(s.observation)
        dt = time.perf_counter() - t0
        if tracker.state is not None and len(tracker.state.log_w) == tracker.hypotheses:
            times["detection" if s.observation.detection is not None else "laser"].append(dt)
    return {k: (1e3 * np.median(v), 1e3 * np.percentile(v, 95)) for k, v in times.items() if v}


def node_latency(n=50):
    """Median/p95 wall time from publishing a detection to receiving its /target/estimate."""
    import subprocess

    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, JointState, PointCloud2
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Header

    from procan_ros import ros_env
    from procan_ros.cube_geometry import box_edges
    from procan_ros.detection_msg import boxes_to_msg
    from procan_ros.nodes.node_runtime import seconds_from_stamp, stamp_from_seconds
    from procan_ros.robot_config import JOINT_NAMES
    from procan_ros.world_sim import CameraModel
    from test_range_fusion_node import BASE_P, BASE_Q, scene

    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    with ros_env.reserved_domain() as domain:
        ros_env.apply_to_current_process(domain)
        env = ros_env.isolated_environment(domain)
        env["PYTHONPATH"] = str(ROOT)
        proc = subprocess.Popen([sys.executable, "-m", "procan_ros.nodes.range_fusion"], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        node = rclpy.create_node("latency_probe", context=ctx)
        ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        sent, got = {}, []

        def on_est(msg):
            t = round(seconds_from_stamp(msg.header.stamp), 6)
            if t in sent:
                got.append(time.perf_counter() - sent[t])

        node.create_subscription(PoseWithCovarianceStamped, "/target/estimate", on_est, reliable)
        pubs = dict(det=node.create_publisher(PointCloud2, "/detector/detections", qos_profile_sensor_data),
                    info=node.create_publisher(CameraInfo, "/camera/camera_info", qos_profile_sensor_data),
                    joints=node.create_publisher(JointState, "/joint_states", reliable),
                    odom=node.create_publisher(Odometry, "/base/odom", reliable))
        cam = CameraModel.from_diagonal_fov(853, 480, 90.0)
        steps, centre = scene()
        try:
            end = time.monotonic() + 20
            while any(p.get_subscription_count() == 0 for p in pubs.values()) and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.05)
            info = CameraInfo(width=853, height=480)
            info.k = [float(v) for v in cam.k.ravel()]
            for i, (t, q, poses) in enumerate(steps[:n * 2]):
                stamp = stamp_from_seconds(t)
                pubs["joints"].publish(JointState(header=Header(stamp=stamp), name=list(JOINT_NAMES),
                                                  position=[float(v) for v in q]))
                od = Odometry(header=Header(stamp=stamp))
                od.pose.pose.position.x, od.pose.pose.position.y, od.pose.pose.position.z = BASE_P.tolist()
                od.pose.pose.orientation.z, od.pose.pose.orientation.w = float(BASE_Q[2]), float(BASE_Q[3])
                pubs["odom"].publish(od)
                if i % 2 == 0:
                    p, r = poses["camera_optical"]
                    e, _, _ = box_edges(centre, np.eye(3)[None], 0.05, p, r, cam.k[0, 0], cam.k[1, 1],
                                        cam.k[0, 2], cam.k[1, 2])
                    info.header.stamp = stamp
                    pubs["info"].publish(info)  # as the world does: one per image
                    sent[round(t, 6)] = time.perf_counter()
                    pubs["det"].publish(boxes_to_msg([tuple(e[0]) + (1.0,)], Header(stamp=stamp)))
                end = time.monotonic() + 0.066
                while time.monotonic() < end:
                    ex.spin_once(timeout_sec=0.005)
        finally:
            proc.send_signal(2)
            log = proc.communicate(timeout=20)[0]
            ex.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)
    if len(got) < 10:
        raise RuntimeError(f"range_fusion published {len(got)} estimates; its log:\n{log}")
    lat = np.array(got[5:]) * 1e3  # after the first updates over the 8192 initial hypotheses
    return float(np.median(lat)), float(np.percentile(lat, 95)), len(lat)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="one world sweep, two synthetic seeds, no node")
    ap.add_argument("--no-node", action="store_true", help="skip the node latency (DDS)")
    args = ap.parse_args()
    from world_sweep import DRIFT_SWEEP, SWEEP_2, run_sweep
    sweeps = {"world sweep 1": (run_sweep(seed=0), 2.0)}
    if not args.quick:
        sweeps["world sweep 2"] = (run_sweep(seed=1, **SWEEP_2), 2.0)
        sweeps["drifting"] = (run_sweep(**DRIFT_SWEEP), 3.0)
    for name, (samples, _) in sweeps.items():
        d = [s.camera_distance for s in samples if s.observation.detection is not None]
        print(f"{name}: camera {min(d):.3f}-{max(d):.3f} m from the CubeSat centre, {len(d)} boxes, "
              f"laser on the target in {np.mean([s.laser_on_target for s in samples]):.0%} of the samples")
    seeds = (1, 2) if args.quick else (1, 2, 3, 4, 5)
    print("\nPosition error of the estimate vs ground truth (RMS mm / fraction of time the 95 % ellipsoid "
          "holds the truth / mean NEES (3 = honest, less = conservative) / samples); laser+size and laser "
          "only: while the laser is on the target")
    print(f"{'mode':12s} | " + " | ".join(sweeps) + " | " + " | ".join(f"synthetic {s}" for s in seeds))
    for mode in MODES:
        cells = [world_errors(samples, mode, settle) for samples, settle in sweeps.values()] \
            + [synthetic_errors(s, mode) for s in seeds]
        print(f"{mode:12s} | " + " | ".join(f"{1e3 * r:5.1f} / {h:.2f} / {m:.2f} / {n}" for r, h, m, n in cells))
    times = update_times(sweeps["world sweep 1"][0])
    print("\nEstimator update time (1024 hypotheses, this CPU): "
          + ", ".join(f"{k} median {a:.2f} ms p95 {b:.2f} ms" for k, (a, b) in times.items()))
    if not args.quick and not args.no_node:
        med, p95, n = node_latency()
        print(f"Node latency, detection published -> /target/estimate received: median {med:.1f} ms, "
              f"p95 {p95:.1f} ms ({n} estimates); add the detector's per-frame latency for image -> estimate")


if __name__ == "__main__":
    main()
