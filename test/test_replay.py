"""The replay use case: the sample bag in bags/ (made by `procan run`) played with `player` into a
node, whose output is checked against what the bag recorded."""
import subprocess
import sys
import time

import numpy as np
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
from rclpy.serialization import deserialize_message

from procan_ros.bag_io import open_reader
from procan_ros.resources import share_dir

SAMPLE = share_dir() / "bags" / "sample_exp2_1" / "bag"
PLAYED = ["/clock", "/joint_states", "/controller/commands", "/tool/captured"]


def recorded_pulses():
    return [list(deserialize_message(m.data, Float64MultiArray).data)
            for m in open_reader(SAMPLE).messages(["/servo/pulse_us"])]


def test_sample_bag_is_small_complete_and_has_the_graph_topics():
    reader = open_reader(SAMPLE)
    assert reader.complete
    assert sum(f.stat().st_size for f in SAMPLE.iterdir()) < 5e6
    for topic in PLAYED + ["/servo/pulse_us", "/camera/image_raw", "/laser/range", "/base/odom"]:
        assert reader.topics[topic].message_count > 0, topic


def test_servo_driver_fed_by_the_player_reproduces_the_recorded_pulses(ros_environment):
    """servo_driver (lock-step integration, as in the recorded run) gets /clock, /joint_states,
    /controller/commands and /tool/captured from the player; its /servo/pulse_us must equal the
    pulses the original driver published in that run."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("replay_probe", context=ctx)
    got = []
    node.create_subscription(Float64MultiArray, "/servo/pulse_us", lambda m: got.append(list(m.data)),
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    driver = subprocess.Popen([sys.executable, "-m", "procan_ros.nodes.servo_driver", "--ros-args",
                               "-p", "use_sim_time:=true", "-p", "fixed_period:=true"],
                              env=ros_environment, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    player = None
    try:
        deadline = time.monotonic() + 20
        while node.count_publishers("/servo/pulse_us") == 0 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        player = subprocess.Popen([sys.executable, "-m", "procan_ros.nodes.player", "--ros-args",
                                   "-p", f"bag:={SAMPLE}", "-p", "rate:=2.0",
                                   "-p", "topics:=[" + ",".join(PLAYED) + "]",
                                   "-p", "wait_for_subscribers_s:=20.0"],
                                  env=ros_environment, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True)
        deadline = time.monotonic() + 60
        while player.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for _ in range(40):  # the last pulses
            executor.spin_once(timeout_sec=0.05)
        assert player.returncode == 0, player.stdout.read()
    finally:
        for proc in (player, driver):
            if proc is not None and proc.poll() is None:
                proc.send_signal(2)
                proc.wait(timeout=20)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    recorded = recorded_pulses()
    assert len(got) >= 0.9 * len(recorded), (len(got), len(recorded))
    # the two sequences may differ by the t = 0 messages offered while the lock-step loop closed:
    # align them at the offset that matches best; then every overlapping pulse vector must match
    # within one PWM count (4.88 µs: float round-off of the integrated targets can flip a rounding)
    count = 1e6 / 50 / 4096
    def matches(offset):
        pairs = [(g, recorded[i + offset]) for i, g in enumerate(got) if 0 <= i + offset < len(recorded)]
        return sum(np.allclose(g, r, atol=1.01 * count) for g, r in pairs), len(pairs)
    offset = max(range(-5, 6), key=lambda o: matches(o)[0])
    same, overlap = matches(offset)
    assert overlap >= 0.9 * len(recorded)
    assert same == overlap, f"{overlap - same} of {overlap} pulse vectors differ by more than one count (offset {offset})"
    assert np.ptp(np.array(got), axis=0).max() > 10  # the servos were really driven
