"""The replay use case for range fusion: the sample bag's detections, camera info, laser and robot
state played with `player` into a fresh `range_fusion`; its estimates are checked against the bag's
ground truth and against the estimates the original run recorded."""
import subprocess
import sys
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from procan_ros.bag_io import open_reader
from procan_ros.nodes.node_runtime import seconds_from_stamp
from procan_ros.resources import share_dir

SAMPLE = share_dir() / "bags" / "sample_exp2_1" / "bag"
PLAYED = ["/detector/detections", "/camera/camera_info", "/laser/range", "/joint_states", "/base/odom"]


def recorded(topic, cls):
    out = {}
    for m in open_reader(SAMPLE).messages([topic]):
        msg = deserialize_message(m.data, cls)
        out[round(seconds_from_stamp(msg.header.stamp), 6)] = msg
    return out


def position(msg):
    p = msg.pose.pose.position if hasattr(msg.pose, "pose") else msg.pose.position
    return np.array([p.x, p.y, p.z])


def test_range_fusion_on_the_replayed_sample_bag(ros_environment):
    truth = recorded("/target/ground_truth", PoseStamped)
    original = recorded("/target/estimate_world", PoseWithCovarianceStamped)
    assert len(original) > 20, "the sample bag must hold a tracked target"
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("replay_fusion_probe", context=ctx)
    got = {}
    node.create_subscription(PoseWithCovarianceStamped, "/target/estimate_world",
                             lambda m: got.__setitem__(round(seconds_from_stamp(m.header.stamp), 6), m),
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    fusion = subprocess.Popen([sys.executable, "-m", "procan_ros.nodes.range_fusion"], env=ros_environment,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    player = None
    try:
        deadline = time.monotonic() + 30
        while node.count_publishers("/target/estimate_world") == 0 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        player = subprocess.Popen([sys.executable, "-m", "procan_ros.nodes.player", "--ros-args",
                                   "-p", f"bag:={SAMPLE}", "-p", "rate:=0.5",
                                   "-p", "topics:=[" + ",".join(PLAYED) + "]",
                                   "-p", "wait_for_subscribers_s:=20.0"],
                                  env=ros_environment, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 120
        while player.poll() is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        end = time.monotonic() + 3
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        assert player.returncode == 0, player.stdout.read()
        assert fusion.poll() is None, "range_fusion died"
    finally:
        for proc in (player, fusion):
            if proc is not None and proc.poll() is None:
                proc.send_signal(2)
                proc.wait(timeout=20)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    common = sorted(set(got) & set(original))
    assert len(common) >= 0.8 * len(original), (len(got), len(original))
    truth_t = np.array(sorted(truth))
    errors, diffs = [], []
    for t in common[len(common) // 4:]:  # after convergence
        nearest = truth_t[np.argmin(np.abs(truth_t - t))]
        errors.append(np.linalg.norm(position(got[t]) - position(truth[round(float(nearest), 6)])))
        diffs.append(np.linalg.norm(position(got[t]) - position(original[t])))
    errors, diffs = np.array(errors), np.array(diffs)
    assert np.sqrt(np.mean(errors ** 2)) < 0.02, np.round(errors * 1000, 1)
    assert np.median(diffs) < 0.002  # the same inputs give (nearly) the same estimates as in the run
