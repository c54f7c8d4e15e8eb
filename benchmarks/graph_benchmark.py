#!/usr/bin/env python3
"""Benchmark the running graph: real-time factor, camera latency, bag size per simulated minute.

For each camera setting (853×480 and 424×240, 15 and 30 Hz) it runs `procan run` as fast as
possible (real-time factor 0) for ``--sim`` seconds of the scripted motion with every image
recorded, and reads the world's own real-time factor (sim time / wall time since t = 0) and the
bag size. Camera latency: the world's render time per frame (PyBullet TinyRenderer) and the
publish-to-subscriber latency of camera-sized images between two processes (wall-stamped,
sensor-data QoS, the project's shared-memory profile).

Usage: .venv/bin/python benchmarks/graph_benchmark.py [--sim 6]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from procan_ros import ros_env  # noqa: E402
from procan_ros.graph_runner import GraphRunner, RunOptions  # noqa: E402
from procan_ros.run_summary import read_series  # noqa: E402
from procan_ros.scenario import load_scenario  # noqa: E402
from procan_ros.world_sim import ZeroGWorld  # noqa: E402

LATENCY_CHILD = textwrap.dedent("""
    import sys, time, rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image
    rclpy.init()
    role, w, h, rate = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
    node = rclpy.create_node("latency_" + role)
    if role == "pub":
        pub = node.create_publisher(Image, "/bench_image", qos_profile_sensor_data)
        while pub.get_subscription_count() == 0:
            rclpy.spin_once(node, timeout_sec=0.05)
        time.sleep(0.5)
        msg = Image(width=w, height=h, encoding="rgb8", step=w * 3, data=bytes(w * h * 3))
        for i in range(int(3 * rate)):
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
            pub.publish(msg)
            time.sleep(1 / rate)
        time.sleep(0.5)
    else:
        lat = []
        node.create_subscription(Image, "/bench_image", lambda m: lat.append(
            time.time() - m.header.stamp.sec - m.header.stamp.nanosec * 1e-9), qos_profile_sensor_data)
        end = time.monotonic() + 12
        while time.monotonic() < end and len(lat) < int(3 * rate):
            rclpy.spin_once(node, timeout_sec=0.05)
        import statistics
        print(len(lat), int(3 * rate), 1000 * statistics.median(lat) if lat else float("nan"),
              1000 * sorted(lat)[int(0.95 * (len(lat) - 1))] if lat else float("nan"))
""")


def render_ms(width: int, height: int, frames: int = 20) -> float:
    sc = load_scenario("exp2_1")
    sc.world["camera"].update(width=width, height=height)
    world = ZeroGWorld(sc)
    world.render()
    t0 = time.perf_counter()
    for _ in range(frames):
        world.render()
    world.close()
    return (time.perf_counter() - t0) / frames * 1e3


def transport_latency(width: int, height: int, rate: float):
    with ros_env.reserved_domain() as domain:
        env = ros_env.isolated_environment(domain)
        sub = subprocess.Popen([sys.executable, "-c", LATENCY_CHILD, "sub", str(width), str(height), str(rate)],
                               env=env, stdout=subprocess.PIPE, text=True)
        pub = subprocess.Popen([sys.executable, "-c", LATENCY_CHILD, "pub", str(width), str(height), str(rate)],
                               env=env, stdout=subprocess.DEVNULL)
        out, _ = sub.communicate(timeout=60)
        pub.wait(timeout=60)
    got, sent, median, p95 = out.split()
    return int(got), int(sent), float(median), float(p95)


def graph_run(width: int, height: int, rate: float, sim: float, out: Path):
    opts = RunOptions(real_time_factor=0.0, time_limit_s=sim + 2, progress=False, wall_timeout_s=600,
                      overrides={"world": {"camera.width": width, "camera.height": height,
                                           "camera.rate_hz": rate},
                                 "commander": {"duration_s": sim, "hold_s": 0.2}})
    summary = GraphRunner(load_scenario("exp2_1"), out, opts).run()
    diags = [s for _, m in read_series(out / "bag")["/diagnostics"] for s in m.status if s.name == "world"]
    values = {kv.key: kv.value for kv in diags[-1].values}
    size = sum(f.stat().st_size for f in (out / "bag").iterdir())
    return float(values["real_time_factor"]), size / summary["sim_time_s"] * 60, summary["sim_time_s"], \
        int(values["camera_frames"])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim", type=float, default=6.0, help="sim seconds per graph run")
    args = parser.parse_args(argv)
    settings = [(853, 480, 15.0), (853, 480, 30.0), (424, 240, 15.0), (424, 240, 30.0)]
    print(f"{'camera':<14} {'RTF (rtf=0)':>11} {'bag MB/sim min':>15} {'render ms':>10} "
          f"{'latency ms med/p95':>19} {'delivered':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        for k, (w, h, rate) in enumerate(settings):
            rtf, bag_per_min, sim, frames = graph_run(w, h, rate, args.sim, Path(tmp) / f"run{k}")
            got, sent, med, p95 = transport_latency(w, h, rate)
            print(f"{w}x{h}@{rate:g}Hz".ljust(14) + f" {rtf:>11.2f} {bag_per_min / 1e6:>15.1f} "
                  f"{render_ms(w, h):>10.1f} {med:>9.1f}/{p95:<9.1f} {got:>4}/{sent:<5}")
    print("RTF: sim time / wall time of the world (physics 1 kHz, lock-step off, every frame rendered);"
          " bag: every image recorded (zstd)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
