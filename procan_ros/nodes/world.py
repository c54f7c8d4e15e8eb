"""``world`` node: the PyBullet zero-g world of a scenario on ROS topics (see INTERFACES.md).

Publishes /clock, /joint_states, /base/odom, /target/ground_truth, /tool/captured (every control
period), /camera/image_raw + /camera/camera_info (camera rate), /laser/range (laser rate) and
/diagnostics (1 Hz sim); subscribes /servo/pulse_us and /tool/command.

Parameters: ``scenario`` (name or YAML path), and every leaf of config/world.yaml by its dotted
name (``physics.lockstep``, ``camera.rate_hz``, ``laser.noise_std_m``, ...), whose defaults are the
scenario's merged values. Pacing: ``physics.real_time_factor`` (1.0 real time, 0 as fast as
possible) or ``physics.lockstep`` (advance one control period only after that period's
/servo/pulse_us arrived: deterministic runs).
"""
from __future__ import annotations

import sys
import time
from typing import Optional

import numpy as np
import pybullet
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState, Range
from std_msgs.msg import Bool, Float64MultiArray, Header

from procan_ros.image_conversion import numpy_to_image
from procan_ros.nodes.node_runtime import (ParameterError, declare, positive, run, seconds_from_stamp,
                                          stamp_from_seconds)
from procan_ros.robot_config import JOINT_NAMES, ConfigError
from procan_ros.scenario import DEFAULT_SCENARIO, load_scenario, validate_world
from procan_ros.world_sim import ZeroGWorld

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _leaves(tree: dict, prefix: str = ""):
    for key, value in tree.items():
        if isinstance(value, dict):
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def _set_leaf(tree: dict, dotted: str, value) -> None:
    *parents, leaf = dotted.split(".")
    for p in parents:
        tree = tree[p]
    tree[leaf] = value


LATCHED_STATUS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)


class WorldNode(Node):
    def __init__(self):
        super().__init__("world")
        name = declare(self, "scenario", DEFAULT_SCENARIO, "scenario name or YAML path")
        try:
            scenario = load_scenario(name)
        except ConfigError as exc:
            raise ParameterError(f"parameter 'scenario': {exc}") from None
        for dotted, default in _leaves(scenario.world):
            if isinstance(default, int) and not isinstance(default, bool) and dotted != "seed":
                default = float(default)  # sizes and rates are numbers: accept 5 for 5.0
            _set_leaf(scenario.world, dotted,
                      declare(self, dotted, default, f"world setting {dotted} (config/world.yaml)"))
        try:
            validate_world(scenario.world, "parameters")
        except ConfigError as exc:
            raise ParameterError(str(exc)) from None
        self.min_subscribers = int(declare(
            self, "startup.min_subscribers", 0,
            "before t = 0, wait until /joint_states has this many subscribers (the graph is up)"))
        self.min_image_subscribers = int(declare(
            self, "startup.min_image_subscribers", 0,
            "before t = 0, wait until /camera/image_raw has this many subscribers (recorder, detector)"))
        self.wait_all_topics = bool(declare(
            self, "startup.wait_all_topics", False,
            "before t = 0, also wait until every topic the world publishes has a subscriber (a recorder)"))
        self.startup_timeout = positive("startup.timeout_s", declare(
            self, "startup.timeout_s", 30.0, "longest wait for them (s, wall)"))
        self.world = ZeroGWorld(scenario)
        w = scenario.world
        self.period = float(w["physics"]["control_period_s"])
        self.rtf = float(w["physics"]["real_time_factor"])
        self.lockstep = bool(w["physics"]["lockstep"])
        self.lockstep_timeout = float(w["physics"]["lockstep_timeout_s"])
        self.lockstep_perception = self.lockstep and bool(w["physics"]["lockstep_perception"])
        self.image_published: Optional[float] = None  # stamp of the last frame (s)
        self.image_acked = -1.0                        # newest frame range_fusion has processed (s)
        self.laser_published: Optional[float] = None
        self.laser_acked = -1.0
        self.camera_period = 1.0 / float(w["camera"]["rate_hz"])
        self.laser_period = 1.0 / float(w["laser"]["rate_hz"])
        self.frame_drop = float(w["camera"]["frame_drop_prob"])
        self.next_camera = 0.0
        self.next_laser = 0.0
        self.next_diag = 0.0
        self.counts = {"pulse_messages": 0, "pulse_rejected": 0, "tool_commands": 0,
                       "camera_frames": 0, "camera_frames_dropped": 0, "lockstep_timeouts": 0}
        self.pulses_received = 0
        self.pulses_consumed = 0
        self._last_warn = -1e9

        self.pub_clock = self.create_publisher(Clock, "/clock", RELIABLE)
        self.pub_joints = self.create_publisher(JointState, "/joint_states", RELIABLE)
        self.pub_odom = self.create_publisher(Odometry, "/base/odom", RELIABLE)
        self.pub_truth = self.create_publisher(PoseStamped, "/target/ground_truth", RELIABLE)
        self.pub_captured = self.create_publisher(Bool, "/tool/captured", LATCHED)
        self.pub_image = self.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
        self.pub_info = self.create_publisher(CameraInfo, "/camera/camera_info", qos_profile_sensor_data)
        self.pub_range = self.create_publisher(Range, "/laser/range", qos_profile_sensor_data)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE)
        self.sub_pulses = self.create_subscription(Float64MultiArray, "/servo/pulse_us", self._on_pulses, RELIABLE)
        self.create_subscription(Bool, "/tool/command", self._on_tool, RELIABLE)
        if self.lockstep_perception:
            self.create_subscription(DiagnosticStatus, "/target/status", self._on_perception_ack, LATCHED_STATUS)
        self._captured_state = None
        self.get_logger().info(
            f"scenario {scenario.name}: base {scenario.base_mass:g} kg, target at "
            f"{np.round(scenario.target_position, 3).tolist()} m, step {self.world.time_step * 1e3:g} ms, "
            f"{'lock-step' if self.lockstep else f'real-time factor {self.rtf:g}'}")

    # ---------------------------------------------------------------- inputs
    def _warn(self, text: str) -> None:
        now = time.monotonic()
        if now - self._last_warn > 2.0:
            self.get_logger().warning(text)
            self._last_warn = now

    def _on_perception_ack(self, msg: DiagnosticStatus) -> None:
        for kv in msg.values:
            if kv.key == "image_stamp" and kv.value:
                self.image_acked = max(self.image_acked, float(kv.value))
            elif kv.key == "laser_stamp" and kv.value:
                self.laser_acked = max(self.laser_acked, float(kv.value))

    def _perception_done(self) -> bool:
        return ((self.image_published is None or self.image_acked >= self.image_published - 1e-9)
                and (self.laser_published is None or self.laser_acked >= self.laser_published - 1e-9))

    def wait_for_perception(self) -> bool:
        """Lock-step with perception: after a camera frame or laser reading, wait until
        range_fusion reports it done with (its /target/status ``image_stamp``/``laser_stamp``), so
        the next control cycle always sees the estimate of the measurements before it: a fixed
        one-period latency instead of a race."""
        if self._perception_done():
            return True
        deadline = time.monotonic() + self.lockstep_timeout
        while rclpy.ok() and not self._perception_done():
            if time.monotonic() > deadline:
                return False
            rclpy.spin_once(self, timeout_sec=0.002)
        return True

    def _on_pulses(self, msg: Float64MultiArray) -> None:
        self.counts["pulse_messages"] += 1
        try:
            self.world.set_pulses(msg.data)
        except ValueError as exc:
            self.counts["pulse_rejected"] += 1
            self._warn(f"/servo/pulse_us dropped ({self.counts['pulse_rejected']} so far): {exc}")
            return
        self.pulses_received += 1

    def _on_tool(self, msg: Bool) -> None:
        self.counts["tool_commands"] += 1
        attempt = self.world.command_tool(bool(msg.data))
        if attempt is not None:
            self.get_logger().info(
                f"tool closed at t={attempt.time:.2f} s, CubeSat centre {attempt.distance_m * 100:.1f} cm "
                f"from the TCP: {'captured' if attempt.captured else 'missed (nothing held)'}")

    # --------------------------------------------------------------- outputs
    def publish_state(self) -> None:
        w = self.world
        t = w.time
        stamp = stamp_from_seconds(t)
        self.pub_clock.publish(Clock(clock=stamp))
        s = w.state()
        # the capture flag first: a cycle steps on the joint state and odometry of a stamp, and it
        # should see that stamp's flag (subscriptions on one node are taken in creation order)
        if s.captured != self._captured_state:
            self.pub_captured.publish(Bool(data=s.captured))
            self._captured_state = s.captured
        self.pub_joints.publish(self._joint_state(s, w.measured_joints(s)))
        self.pub_odom.publish(self._odometry(s))
        gt = PoseStamped()
        gt.header.stamp = stamp
        gt.header.frame_id = "world"
        gt.pose.position.x, gt.pose.position.y, gt.pose.position.z = map(float, s.target_position)
        (gt.pose.orientation.x, gt.pose.orientation.y, gt.pose.orientation.z,
         gt.pose.orientation.w) = map(float, s.target_quaternion)
        self.pub_truth.publish(gt)
        if t + 1e-9 >= self.next_laser:
            self.next_laser += self.laser_period
            self.publish_range(stamp)
        if t + 1e-9 >= self.next_camera:
            self.next_camera += self.camera_period
            if self.frame_drop > 0 and w.rng.random() < self.frame_drop:
                self.counts["camera_frames_dropped"] += 1
            else:
                self.publish_camera(stamp)
        if t + 1e-9 >= self.next_diag:
            self.next_diag += 1.0
            self.publish_diagnostics(stamp)

    def publish_range(self, stamp) -> None:
        las = self.world.scenario.world["laser"]
        r = Range()
        r.header.stamp = stamp
        r.header.frame_id = "laser"
        r.radiation_type = Range.INFRARED
        r.field_of_view = 0.005
        r.min_range = float(las["min_range_m"])
        r.max_range = float(las["max_range_m"])
        r.range = self.world.laser_range()
        r.variance = float(las["noise_std_m"]) ** 2
        self.pub_range.publish(r)
        self.laser_published = seconds_from_stamp(stamp)

    def publish_camera(self, stamp) -> None:
        cam = self.world.camera
        img = numpy_to_image(self.world.render(), "rgb8")
        img.header.stamp = stamp
        img.header.frame_id = "camera_optical"
        info = CameraInfo()
        info.header = img.header
        info.width, info.height = cam.width, cam.height
        info.distortion_model = "plumb_bob"
        info.d = [0.0] * 5
        info.k = cam.k.reshape(-1).tolist()
        info.r = np.eye(3).reshape(-1).tolist()
        info.p = np.hstack([cam.k, np.zeros((3, 1))]).reshape(-1).tolist()
        self.pub_image.publish(img)
        self.pub_info.publish(info)
        self.counts["camera_frames"] += 1
        self.image_published = seconds_from_stamp(stamp)

    def publish_diagnostics(self, stamp) -> None:
        w = self.world
        ratio = w.momentum_drift_ratio()
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name="world", hardware_id="pybullet",
                                  message="running")
        if self.counts["pulse_rejected"]:
            status.level = DiagnosticStatus.WARN
            status.message = f"{self.counts['pulse_rejected']} pulse messages rejected"
        values = dict(self.counts)
        values.update(sim_time_s=round(w.time, 4), physics_steps=w.steps,
                      collision_events=w.collision_events,
                      capture_attempts=len(w.capture_attempts), captured=w.captured,
                      momentum_drift_linear=float(w.momentum_drift[0]),
                      momentum_drift_angular=float(w.momentum_drift[1]),
                      peak_arm_linear_momentum=float(w.arm_momentum_peak[0]),
                      peak_arm_angular_momentum=float(w.arm_momentum_peak[1]),
                      momentum_drift_ratio_linear=float(ratio[0]),
                      momentum_drift_ratio_angular=float(ratio[1]),
                      real_time_factor=round(w.time / max(1e-9, time.monotonic() - self.wall_start), 3))
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        self.pub_diag.publish(DiagnosticArray(header=Header(stamp=stamp),
                                              status=[status]))

    # ------------------------------------------------------------------- loop
    def spin_pending(self, timeout: float = 0.0) -> None:
        rclpy.spin_once(self, timeout_sec=timeout)
        for _ in range(50):  # drain what is queued, without blocking
            before = self.pulses_received + self.counts["tool_commands"] + self.counts["pulse_rejected"]
            rclpy.spin_once(self, timeout_sec=0.0)
            if self.pulses_received + self.counts["tool_commands"] + self.counts["pulse_rejected"] == before:
                break

    def wait_for_pulses(self) -> bool:
        """Lock-step: wait for a pulse message newer than the last step (True) or time out."""
        deadline = time.monotonic() + self.lockstep_timeout
        while rclpy.ok() and self.pulses_received <= self.pulses_consumed:
            if time.monotonic() > deadline:
                return False
            rclpy.spin_once(self, timeout_sec=0.005)
        self.spin_pending()
        self.pulses_consumed = self.pulses_received
        return True

    def _graph_ready(self) -> bool:
        if self.pub_joints.get_subscription_count() < self.min_subscribers \
                or self.pub_image.get_subscription_count() < self.min_image_subscribers:
            return False
        if self.lockstep and self.sub_pulses.get_publisher_count() < 1:
            # lock-step: a first pulse message sent before the match would be lost (matched, not
            # only discovered: in one suite run the world never had the first answer, which the
            # controller and the recorder had)
            return False
        outputs = (self.pub_clock, self.pub_joints, self.pub_odom, self.pub_truth, self.pub_captured,
                   self.pub_image, self.pub_info, self.pub_range, self.pub_diag)
        return not self.wait_all_topics or all(p.get_subscription_count() > 0 for p in outputs)

    def wait_for_graph(self) -> None:
        """Hold t = 0 until the graph is up (subscribers of /joint_states, and a recorder)."""
        deadline = time.monotonic() + self.startup_timeout
        while rclpy.ok() and not self._graph_ready():
            if time.monotonic() > deadline:
                self.get_logger().warning(
                    f"startup: graph not complete after {self.startup_timeout:g} s "
                    f"({self.pub_joints.get_subscription_count()} /joint_states subscribers); starting")
                return
            rclpy.spin_once(self, timeout_sec=0.02)

    def loop(self) -> None:
        self.wait_for_graph()
        self.wall_start = time.monotonic()
        self.publish_state()
        if self.lockstep:
            # do not start before the control loop has closed once: re-offer t = 0 until it has
            while rclpy.ok() and self.pulses_received == 0:
                for _ in range(100):
                    rclpy.spin_once(self, timeout_sec=0.005)
                    if self.pulses_received:
                        break
                else:  # a late subscriber (commander) may have missed t = 0: offer it again
                    s = self.world.state()
                    self.pub_joints.publish(self._joint_state(s, s.joint_position))
                    self.pub_odom.publish(self._odometry(s))
            self.pulses_consumed = self.pulses_received
            # t = 0's camera frame and laser reading went out before the graph had closed its
            # loop, and range_fusion never reports the frame (it waited lockstep_timeout_s in every
            # run): a measurement not done with by now is not waited for
            if self.image_published is not None and self.image_acked < self.image_published - 1e-9:
                self.image_published = None
            if self.laser_published is not None and self.laser_acked < self.laser_published - 1e-9:
                self.laser_published = None
            self.wall_start = time.monotonic()
        while rclpy.ok():
            self.world.advance(self.period)
            self.publish_state()
            if self.lockstep:
                if not self.wait_for_pulses():
                    self.counts["lockstep_timeouts"] += 1
                    self._warn(f"lock-step: no /servo/pulse_us within {self.lockstep_timeout:g} s "
                               f"({self.counts['lockstep_timeouts']} timeouts), stepping with held pulses")
                if self.lockstep_perception and not self.wait_for_perception():
                    self.counts["lockstep_timeouts"] += 1
                    self._warn(f"lock-step: range_fusion did not report the measurements of "
                               f"{self.world.time - self.period:.3f} s within {self.lockstep_timeout:g} s "
                               f"({self.counts['lockstep_timeouts']} timeouts)")
            else:
                self.spin_pending()
                if self.rtf > 0:
                    delay = self.wall_start + self.world.time / self.rtf - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)

    @staticmethod
    def _odometry(s) -> Odometry:
        od = Odometry()
        od.header.stamp = stamp_from_seconds(s.time)
        od.header.frame_id = "world"
        od.child_frame_id = "base_link"
        p, q = s.base_position, s.base_quaternion
        od.pose.pose.position.x, od.pose.pose.position.y, od.pose.pose.position.z = map(float, p)
        (od.pose.pose.orientation.x, od.pose.pose.orientation.y, od.pose.pose.orientation.z,
         od.pose.pose.orientation.w) = map(float, q)
        rot = np.array(pybullet.getMatrixFromQuaternion(q)).reshape(3, 3)
        lin_b, ang_b = rot.T @ s.base_linear_velocity, rot.T @ s.base_angular_velocity  # in base_link
        od.twist.twist.linear.x, od.twist.twist.linear.y, od.twist.twist.linear.z = map(float, lin_b)
        od.twist.twist.angular.x, od.twist.twist.angular.y, od.twist.twist.angular.z = map(float, ang_b)
        return od

    @staticmethod
    def _joint_state(s, positions) -> JointState:
        js = JointState()
        js.header.stamp = stamp_from_seconds(s.time)
        js.name = list(JOINT_NAMES)
        js.position = [float(x) for x in positions]
        js.velocity = s.joint_velocity.tolist()
        js.effort = s.joint_effort.tolist()
        return js


def _shutdown(node: WorldNode) -> None:
    """Final diagnostics (the last collision and capture counts reach the bag), then close."""
    if hasattr(node, "wall_start"):
        node.publish_diagnostics(stamp_from_seconds(node.world.time))
    node.world.close()


def main(args=None) -> int:
    return run(WorldNode, args, loop=lambda node: node.loop(), on_shutdown=_shutdown)


if __name__ == "__main__":
    sys.exit(main())
