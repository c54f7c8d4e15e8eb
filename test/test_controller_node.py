"""The ``controller`` node on topics: one command per control cycle (cycles fed lock-step style,
as the world does in lock-step runs: planning may block a cycle for seconds), phases on a
latched topic, bad estimates dropped and counted, bad parameters named at start-up."""
import functools
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header, String

from procan_ros.nodes.node_runtime import stamp_from_seconds
from procan_ros.robot_config import JOINT_NAMES, load_robot_config
from node_process import stop_node

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _probe():
    """(context, node, executor) of the test's own probe node."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("controller_probe", context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    return ctx, node, ex


def _spin(ex, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)


def _state(t, joints):
    """(/joint_states, /base/odom) of the world's state at ``t`` (s): ``joints`` (rad) at rest,
    the base at the world origin."""
    stamp = stamp_from_seconds(t)
    js = JointState(header=Header(stamp=stamp), name=list(JOINT_NAMES),
                    position=list(joints), velocity=[0.0] * 6, effort=[0.0] * 6)
    od = Odometry(header=Header(stamp=stamp, frame_id="world"), child_frame_id="base_link")
    od.pose.pose.orientation.w = 1.0
    return js, od


def test_bad_preset_is_named(ros_environment):
    out = subprocess.run([sys.executable, "-m", "procan_ros.nodes.controller", "--ros-args", "-p", "preset:=fast"],
                         env=ros_environment, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "preset" in out.stderr, out.stderr


def test_controller_commands_every_cycle_and_drops_bad_estimates(ros_environment):
    proc = subprocess.Popen([sys.executable, "-m", "procan_ros.nodes.controller"], env=ros_environment,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ctx, node, ex = _probe()
    commands, phases, counts = [], [], {}
    node.create_subscription(Float64MultiArray, "/controller/commands", lambda m: commands.append(list(m.data)), RELIABLE)
    node.create_subscription(String, "/controller/phase", lambda m: phases.append(m.data), LATCHED)

    def on_diag(msg):
        for s in msg.status:
            if s.name == "controller":
                counts.update({kv.key: kv.value for kv in s.values})

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, RELIABLE)
    pub_js = node.create_publisher(JointState, "/joint_states", RELIABLE)
    pub_od = node.create_publisher(Odometry, "/base/odom", RELIABLE)
    pub_est = node.create_publisher(PoseWithCovarianceStamped, "/target/estimate", RELIABLE)
    pub_status = node.create_publisher(DiagnosticStatus, "/target/status", LATCHED)
    stowed = load_robot_config().pose("stowed")

    spin = functools.partial(_spin, ex)

    try:
        deadline = time.monotonic() + 60
        while any(p.get_subscription_count() == 0 for p in (pub_js, pub_od, pub_est, pub_status)) \
                and time.monotonic() < deadline:
            spin(0.1)
        pub_status.publish(DiagnosticStatus(name="range_fusion/track", message="TRACKING"))
        n, t0 = 25, 2.0
        for k in range(n):
            stamp = stamp_from_seconds(t0 + 0.02 * k)
            js, od = _state(t0 + 0.02 * k, stowed.tolist())
            if k == 7:   # a NaN base pose, then a zero quaternion, before the good one: dropped, counted
                bad_od = _state(t0 + 0.02 * k, stowed.tolist())[1]
                bad_od.pose.pose.position.x = float("nan")
                pub_od.publish(bad_od)
                bad_od.pose.pose.position.x, bad_od.pose.pose.orientation.w = 0.0, 0.0
                pub_od.publish(bad_od)
            pub_js.publish(js)
            pub_od.publish(od)
            est = PoseWithCovarianceStamped(header=Header(stamp=stamp, frame_id="base_link"))
            est.pose.pose.position.x, est.pose.pose.position.z = 0.3, 0.4
            est.pose.pose.orientation.w = 1.0
            cov = np.eye(6) * 1e-6
            cov[3:, 3:] = np.eye(3) * 1e6
            est.pose.covariance = cov.ravel().tolist()
            if k == 5:
                est.pose.pose.position.y = float("nan")  # dropped, counted
            if k == 6:
                est.header.frame_id = "world"  # wrong frame: dropped, counted
            pub_est.publish(est)
            end = time.monotonic() + 30  # lock-step style: the next cycle after this one's command
            again = time.monotonic() + 1.0
            while len(commands) < k + 1 and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.01)
                if time.monotonic() > again:
                    # a publisher can count the subscription before the subscriber has matched it
                    # (the first cycle's messages were lost once under load): the cycle's joint
                    # state and odometry again (the same stamp: one step); the estimate is not
                    # re-sent, so the rejection count stays exact
                    pub_js.publish(js)
                    pub_od.publish(od)
                    again = time.monotonic() + 1.0
            assert len(commands) >= k + 1, f"no command for cycle {k} within 30 s"
        # the clock goes back 2.5 s (a looped bag): the controller starts over, and still commands
        js, od = _state(0.0, stowed.tolist())
        pub_js.publish(js)
        pub_od.publish(od)
        end = time.monotonic() + 30
        while len(commands) < n + 1 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (len(commands) < n or int(counts.get("estimates_rejected", 0)) < 2
                                               or int(counts.get("odom_rejected", 0)) < 2):
            spin(0.1)
        assert proc.poll() is None, "controller died"
    finally:
        out = stop_node(proc, ex, node, ctx, timeout=30)
    assert proc.returncode == 0, out
    assert len(commands) >= n + 1 and all(len(c) == 6 and all(np.isfinite(c)) for c in commands[:n + 1])
    assert phases and phases[0] == "SCAN"
    assert counts["estimates_rejected"] == "2", counts
    assert counts["odom_rejected"] == "2", counts
    assert float(counts["reach_max_m"]) > 0.5
    assert "reach" in out
    assert "time went back from 2.48 s to 0.00 s" in out and "time went back 2.48 s: restarted" in out, out


def _status(message, image_stamp=None, laser_stamp=None):
    from diagnostic_msgs.msg import KeyValue
    values = [KeyValue(key="image_stamp", value="" if image_stamp is None else f"{image_stamp:.6f}"),
              KeyValue(key="laser_stamp", value="" if laser_stamp is None else f"{laser_stamp:.6f}")]
    return DiagnosticStatus(name="range_fusion/track", message=message, values=values)


def test_a_cycles_estimate_is_set_by_the_stamps_not_by_arrival_order():
    """PerceptionInputs (no ROS graph): real time takes the latest to arrive; lock-step
    (min age 1.5 periods) the newest estimate stamped that long before the cycle, and the track
    flag of the newest status for measurements that old, whatever order they came in."""
    from procan_ros.capture_phases import TargetEstimate
    from procan_ros.nodes.controller import PerceptionInputs

    def est(stamp):
        return TargetEstimate(np.array([0.3, 0.0, 0.4]), np.eye(3) * 1e-6, stamp)
    latest = PerceptionInputs(0.0)
    stamped = PerceptionInputs(0.03)
    for inputs in (latest, stamped):
        inputs.add_estimate(est(0.06))
        inputs.add_status(_status("TRACKING", image_stamp=0.06))
        inputs.add_estimate(est(0.04))          # arrived late
        inputs.add_status(_status("TRACKING", laser_stamp=0.04))
        inputs.add_estimate(est(0.08))          # the newest, arrived before the cycle at 0.10
        inputs.add_status(_status("LOST", image_stamp=0.08))
    e, tracking = latest.at(0.10)
    assert e.stamp == 0.08 and not tracking
    e, tracking = stamped.at(0.10)
    assert e.stamp == 0.06 and tracking       # 0.08 is younger than 0.03 s at t = 0.10
    e, tracking = stamped.at(0.11)
    assert e.stamp == 0.08 and not tracking
    assert stamped.at(0.05) == (None, False)  # nothing old enough yet
    # of equal stamps the last published (range_fusion: the laser's update, then the image's)
    image_fused = replace(est(0.08), position=np.array([0.31, 0.0, 0.4]))
    stamped.add_estimate(image_fused)
    stamped.add_status(_status("TRACKING", image_stamp=0.08))
    assert stamped.at(0.11) == (image_fused, True)
    # the clock went back to 0.05 s (a looped bag): what is stamped after it is another run's
    for inputs in (latest, stamped):
        inputs.drop_after(0.05)
        assert inputs.at(0.10) == (inputs.estimates[-1], True) and inputs.estimates[-1].stamp == 0.04


def test_a_state_offered_again_gets_its_command_again_only_when_unanswered(ros_environment):
    """Lock-step start-up re-offers a state until the loop closes. The controller sends the
    state's command again only when the state is still offered command_repeat_after_s after the
    command, or after the /servo/pulse_us that answered it (the answer did not reach the world):
    an answered command sent again is integrated as one more period by the servo driver
    (fixed_period). A driver whose first state had come 1.8 s late had applied the first command
    when the old repeat, 2 s after the command, came: the run was a period ahead (exp3 parted at
    0.08 s, 2026-12-20)."""
    repeat_after = 1.0
    proc = subprocess.Popen([sys.executable, "-m", "procan_ros.nodes.controller", "--ros-args",
                             "-p", f"command_repeat_after_s:={repeat_after}"], env=ros_environment,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ctx, node, ex = _probe()
    commands = []
    node.create_subscription(Float64MultiArray, "/controller/commands", lambda m: commands.append(list(m.data)), RELIABLE)
    pub_js = node.create_publisher(JointState, "/joint_states", RELIABLE)
    pub_od = node.create_publisher(Odometry, "/base/odom", RELIABLE)
    pub_pulse = node.create_publisher(Float64MultiArray, "/servo/pulse_us", RELIABLE)
    stowed = load_robot_config().pose("stowed")

    spin = functools.partial(_spin, ex)

    def offer(t):
        js, od = _state(t, stowed.tolist())
        pub_js.publish(js)
        pub_od.publish(od)

    def offer_until_commanded(t, n):
        end = time.monotonic() + 60
        while len(commands) < n and time.monotonic() < end:
            offer(t)        # again each second until its command comes (the first may be lost)
            end_wait = time.monotonic() + 1.0
            while len(commands) < n and time.monotonic() < end_wait:
                ex.spin_once(timeout_sec=0.01)
        assert len(commands) >= n, f"no command for the state at {t} s"

    def offer_again(t, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            offer(t)
            spin(0.2)

    try:
        deadline = time.monotonic() + 60
        while any(p.get_subscription_count() == 0 for p in (pub_js, pub_od, pub_pulse)) \
                and time.monotonic() < deadline:
            spin(0.1)
        offer_until_commanded(0.0, 1)
        spin(0.6 * repeat_after)
        first = len(commands)
        pub_pulse.publish(Float64MultiArray(data=[1500.0] * 8))   # the servo driver's answer
        spin(0.2)
        offer_again(0.0, 0.6 * repeat_after)   # over repeat_after since the command, not the answer
        after_answer = len(commands)
        offer_again(0.0, 1.5 * repeat_after)   # still offered: the answer was lost to the world
        after_lost_answer = len(commands)
        offer_until_commanded(0.02, after_lost_answer + 1)
        second = len(commands)
        offer_again(0.02, 2.0 * repeat_after)  # never answered: the command was lost
        assert proc.poll() is None, "controller died"
    finally:
        out = stop_node(proc, ex, node, ctx, timeout=30)
    assert proc.returncode == 0, out
    assert after_answer == first, f"{after_answer - first} commands sent again after the answer"
    assert after_lost_answer > after_answer, "a state offered on after the answer: no command again"
    assert len(commands) > second, "an unanswered command was not sent again"
    assert all(c == commands[second - 1] for c in commands[second:])


def test_a_cube_attitude_as_confident_as_exp1s_wrong_one_is_not_planned_on():
    """The plan takes range fusion's cube attitude only below estimate.orientation_max_std_rad:
    from the light base's rise, exp1's came 29-33° off with σ 0.035-0.038 rad (world seeds 1-3;
    with the 0.05 gate seed 2 found no plan and seed 3 touched the cube 10 times); a converged
    one (σ 0.022, within 3°) is taken. The node's reading carries the attitude with its σ; the
    controller's core decides (the less certain one only for a plan the world axes cannot make,
    test_capture_phases.py)."""
    from procan_ros.capture_phases import CaptureController, ControlInput
    from procan_ros.controller_config import load_controller_config
    from procan_ros.nodes.controller import estimate_from_message
    from procan_ros.reach_bound import ReachBound
    from procan_ros.robot_config import load_robot_config

    def message(rot_std):
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = "base_link"
        msg.header.stamp = stamp_from_seconds(9.48)
        msg.pose.pose.position.x, msg.pose.pose.position.z = 0.30, 0.19
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = np.sin(0.25), np.cos(0.25)
        cov = np.diag([1e-5] * 3 + [rot_std ** 2] * 3)
        msg.pose.covariance = cov.reshape(-1).tolist()
        return msg

    robot, cfg = load_robot_config(), load_controller_config()
    mass = robot.base_mass("light")
    yawed = np.array([[np.cos(0.5), -np.sin(0.5), 0.0], [np.sin(0.5), np.cos(0.5), 0.0], [0.0, 0.0, 1.0]])
    for rot_std, taken in ((0.036, False), (0.022, True)):
        est = estimate_from_message(message(rot_std))
        assert np.allclose(est.orientation, [0, 0, np.sin(0.25), np.cos(0.25)])
        assert np.isclose(est.orientation_std, rot_std)
        core = CaptureController(robot, cfg, mass, reach=ReachBound(0.0, 0.56, np.zeros(6), np.zeros(6), mass))
        inp = ControlInput(9.5, robot.pose("stowed"), np.zeros(6), np.zeros(3), np.array([0, 0, 0, 1.0]), est)
        assert core._update_estimate(inp, np.eye(3)) is None
        assert core.orientation_known == taken
        np.testing.assert_allclose(core.target_axes, yawed if taken else np.eye(3), atol=1e-9)
    bad = message(0.022)
    bad.pose.covariance = [float("nan")] * 36
    assert estimate_from_message(bad) is None
    bad = message(0.022)
    cov = np.diag([1e-5] * 3 + [np.nan] * 3)
    bad.pose.covariance = cov.reshape(-1).tolist()
    assert estimate_from_message(bad).orientation is None      # the centre without an attitude
