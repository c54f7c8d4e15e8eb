"""``range_fusion`` node: detections + camera info + laser + robot state → tracked target centre.

Subscribes ``/detector/detections`` (PointCloud2 table, :mod:`procan_ros.detection_msg`),
``/camera/camera_info``, ``/laser/range`` (sensor-data QoS), ``/tool/captured``, ``/joint_states`` and ``/base/odom``
(the camera and laser poses at each measurement's stamp: :mod:`procan_ros.sensor_poses`).
Publishes ``/target/estimate`` (geometry_msgs/PoseWithCovarianceStamped, frame ``base_link`` at the
measurement's stamp, after each accepted detection and each laser reading the filter explains by
the cube — close in, the cube overfills the image and only the laser sees it; position = the CubeSat centre, covariance of the position in m²;
orientation = the cube's attitude, one of its 24 symmetric equivalents (the one nearest the
filter's best hypothesis), with its covariance in rad² about the frame's axes — large while
the attitude is still ambiguous), ``/target/estimate_world`` (the same in ``world``), ``/target/status`` (diagnostic_msgs/DiagnosticStatus: message TRACKING / LOST /
NO_TRACK / HELD — while ``/tool/captured`` is true the CubeSat is in the cage: the filter is not
fed, nothing is published, and the track starts again after a release —, values ``stamp`` (last sighting), ``image_stamp`` / ``laser_stamp`` (newest camera frame /
laser reading done with: lock-step runs wait for them), ``laser_on_target``, ``orientation_ess``;
transient-local, after every measurement and at 2 Hz) and ``/diagnostics``. The filter is :class:`procan_ros.target_estimator.TargetTracker`.

Bad input is dropped and counted (warnings throttled to one per 2 s): detections before any
camera_info, a malformed detections table, NaN laser readings (dropouts), readings outside the
Range message's [min_range, max_range] that are not +inf (no return), malformed joint states or
odometry, measurements whose robot state is stale (a gap in the state stream, or older than the
buffer).
"""
from __future__ import annotations

import math
import sys
import time
from typing import List, Optional

import numpy as np
from scipy.spatial.transform import Rotation
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, JointState, PointCloud2, Range
from std_msgs.msg import Bool, Header

from procan_ros.detection_msg import msg_to_boxes
from procan_ros.nodes.node_runtime import (ParameterError, declare, positive, probability, run,
                                          seconds_from_stamp, stamp_from_seconds)
from procan_ros.robot_config import JOINT_NAMES
from procan_ros.self_occlusion import DEFAULT_MARGIN_PX, SelfOcclusion
from procan_ros.sensor_poses import SensorPoses
from procan_ros.target_estimator import Detection, Intrinsics, Observation, SensorModel, TargetTracker

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
UNKNOWN_ORIENTATION_VAR = 1e6


def intrinsics_from_camera_info(msg: CameraInfo) -> Optional[Intrinsics]:
    """The pinhole intrinsics of a CameraInfo (K: fx, fy, cx, cy; width, height), or None for
    one with a malformed or non-finite K or no image size."""
    k = list(msg.k)
    if len(k) != 9 or not all(math.isfinite(x) for x in k) or k[0] <= 0 or k[4] <= 0 \
            or msg.width == 0 or msg.height == 0:
        return None
    return Intrinsics.from_matrix(k, msg.width, msg.height)


def measurement_observation(kind: str, t: float, payload, intrinsics: Intrinsics, poses: dict,
                            sensor_poses: SensorPoses, self_occlusion: Optional[SelfOcclusion] = None,
                            margin_px: float = 0.0) -> Observation:
    """The tracker's input for a measurement at ``t``: ``kind`` "detection" (``payload`` a
    :class:`Detection`) or "laser" (``payload`` the range, m), with the sensor poses ``poses``
    (:meth:`SensorPoses.poses` at ``t``); with ``self_occlusion``, a detection's box edges within
    ``margin_px`` of the robot's own image are marked occluded."""
    cam, las = poses["camera_optical"], poses["laser"]
    if kind != "detection":
        return Observation(t, intrinsics, cam, laser=las, laser_range=payload)
    occluded = None
    if self_occlusion is not None:
        occluded = self_occlusion.edges(sensor_poses.configuration(t)[1], cam, intrinsics,
                                        (payload.u_min, payload.v_min, payload.u_max, payload.v_max), margin_px)
    return Observation(t, intrinsics, cam, detection=payload, laser=las, occluded=occluded)


class RangeFusionNode(Node):
    def __init__(self):
        super().__init__("range_fusion")
        p = lambda name, default, text: declare(self, name, default, text)  # noqa: E731
        model = SensorModel(
            pixel_std=positive("pixel_std_px", p("pixel_std_px", 2.0, "box-edge noise of the detector (px)")),
            laser_std=positive("laser_std_m", p("laser_std_m", 0.002, "laser range noise (m)")),
            box_centre_std=positive("box_centre_std_m", p(
                "box_centre_std_m", 0.005,
                "track start: std of the cube centre across the box centre's ray (m; the box is not centred on the centre's projection)"), True),
            cut_box_centre_std=positive("cut_box_centre_std_m", p(
                "cut_box_centre_std_m", 0.02,
                "track start from a box the border or the robot's image cuts (laser-confirmed): the same std added (m)"), True),
            laser_clutter_prob=probability("laser_clutter_prob", p(
                "laser_clutter_prob", 0.05, "probability that a finite reading did not come from the CubeSat")),
            laser_miss_prob=probability("laser_miss_prob", p(
                "laser_miss_prob", 0.02, "probability of no return although the beam is on the CubeSat")),
            use_size=bool(p("use_size", True, "use the box edges (apparent size); false: box centre only")),
            use_laser=bool(p("use_laser", True, "use the laser range")))
        hyp = int(p("hypotheses", 1024, "orientation hypotheses kept while tracking, per cloud"))
        if hyp < 1:
            raise ParameterError("hypotheses", f"must be >= 1, got {hyp}")
        clouds = int(p("clouds", 1, "independent clouds of orientation hypotheses (their disagreement enters the covariance)"))
        if clouds < 1:
            raise ParameterError("clouds", f"must be >= 1, got {clouds}")
        self.tracker = TargetTracker(
            model=model, hypotheses=hyp, clouds=clouds,
            lost_timeout=positive("lost_timeout_s", p("lost_timeout_s", 2.0, "track lost after this long without a detection (s)")),
            confident_lost_timeout=positive("confident_lost_timeout_s", p(
                "confident_lost_timeout_s", 8.0,
                "... up to this long while the centre sigma predicted from the last sighting stays within confident_std_m (s)")),
            confident_std_m=positive("confident_std_m", p(
                "confident_std_m", 0.004, "predicted centre sigma (largest axis) up to which a track is kept confident_lost_timeout_s (m)"), True),
            laser_keeps_track=bool(p("laser_keeps_track", True, "a laser reading on the cube also keeps the track alive")),
            start_laser_pair_s=positive("start_laser_pair_s", p(
                "start_laser_pair_s", 0.0,
                "a box cut by the border or the robot's image starts a track with the newest laser reading at most this much older (s; 0: never)"), True),
            history=positive("history_s", p("history_s", 2.0, "measurements kept for late arrivals (s)")),
            accel_std=positive("accel_std_m_s2", p("accel_std_m_s2", 0.0002, "target process noise: white acceleration (m/s²)"), True),
            initial_velocity_std=positive("initial_velocity_std_m_s", p(
                "initial_velocity_std_m_s", 0.002, "prior std of the target's velocity at track start (m/s)"), True),
            close_range_m=positive("close_range_m", p(
                "close_range_m", 0.16, "a laser reading on the cube closer than this keeps a track that whole boxes disagree with (m)")),
            covariance_floor_m=positive("covariance_floor_m", p(
                "covariance_floor_m", 0.002, "model-error std added to the published covariance (m)"), True),
            seed=int(p("seed", 0, "seed of the orientation hypotheses")))
        self.min_score = probability("min_score", p("min_score", 0.25, "detections below this score are ignored"))
        self.poses = SensorPoses(
            max_gap=positive("max_state_gap_s", p("max_state_gap_s", 0.05, "largest gap of robot state interpolated (s)")),
            horizon=positive("state_buffer_s", p("state_buffer_s", 3.0, "robot state kept (s)")))
        self.max_wait = positive("max_wait_s", p("max_wait_s", 0.5, "how long (stamp time) a measurement waits for its robot state (s)"))
        self.occlusion_margin = positive("self_occlusion_margin_px", p(
            "self_occlusion_margin_px", DEFAULT_MARGIN_PX,
            "box edges this near the robot's own image are not the CubeSat's (px; 0: off)"), True)
        self.self_occlusion = SelfOcclusion(self.poses.model) if self.occlusion_margin > 0 else None
        self.intrinsics: Optional[Intrinsics] = None
        self.image_stamp = -1.0  # newest camera frame whose detections are done with (s)
        self.laser_stamp = -1.0  # newest laser reading done with (s)
        self.pending: List[tuple] = []
        self.counts = {k: 0 for k in ("detections", "no_detection", "detections_before_camera_info",
                                      "detections_malformed", "laser_readings", "laser_dropouts",
                                      "laser_out_of_range", "joint_states_rejected", "odom_rejected",
                                      "stale_state", "estimates_published", "measurements_while_held",
                                      "box_edges_self_occluded")}
        self.held = False   # /tool/captured: the CubeSat is in the cage, nothing to track
        self.latency_s: List[float] = []
        self._last_warn = {}
        self._status_key = None
        self.pub_est = self.create_publisher(PoseWithCovarianceStamped, "/target/estimate", RELIABLE)
        self.pub_est_world = self.create_publisher(PoseWithCovarianceStamped, "/target/estimate_world", RELIABLE)
        self.pub_status = self.create_publisher(DiagnosticStatus, "/target/status", LATCHED)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE)
        self.create_subscription(PointCloud2, "/detector/detections", self._on_detections, qos_profile_sensor_data)
        self.create_subscription(CameraInfo, "/camera/camera_info", self._on_camera_info, qos_profile_sensor_data)
        self.create_subscription(Range, "/laser/range", self._on_range, qos_profile_sensor_data)
        self.create_subscription(Bool, "/tool/captured", self._on_captured, LATCHED)
        # deep queues: a slow filter update must not lose robot state (a gap makes measurements stale)
        state_qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(JointState, "/joint_states", self._on_joints, state_qos)
        self.create_subscription(Odometry, "/base/odom", self._on_odom, state_qos)
        # wall-clock timers: they also run before /clock starts and while the sim is paused
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.5, self._publish_status, clock=steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self._publish_status()

    # --- helpers ------------------------------------------------------------------------------
    def _warn(self, key: str, text: str) -> None:
        now = time.monotonic()
        if now - self._last_warn.get(key, -1e9) > 2.0:
            self.get_logger().warning(f"{text} ({self.counts.get(key, 0)} so far)")
            self._last_warn[key] = now

    def _count(self, key: str, text: Optional[str] = None) -> None:
        self.counts[key] += 1
        if text:
            self._warn(key, text)

    # --- inputs -------------------------------------------------------------------------------
    def _on_camera_info(self, msg: CameraInfo) -> None:
        self.intrinsics = intrinsics_from_camera_info(msg) or self.intrinsics

    def _on_detections(self, msg: PointCloud2) -> None:
        self.counts["detections"] += 1
        t = seconds_from_stamp(msg.header.stamp)
        if self.intrinsics is None:
            self._count("detections_before_camera_info", "detections dropped: no /camera/camera_info yet")
            return self._ack(image_stamp=t)
        try:
            boxes = [b for b in msg_to_boxes(msg) if b.score >= self.min_score]
        except ValueError as exc:
            self._count("detections_malformed", f"/detector/detections dropped: {exc}")
            return self._ack(image_stamp=t)
        if not boxes:
            self.counts["no_detection"] += 1
            return self._ack(image_stamp=t)
        best = max(boxes, key=lambda b: b.score)
        det = Detection(t, best.u_min, best.v_min, best.u_max, best.v_max, best.score)
        self._queue(("detection", t, det, time.monotonic()))

    def _ack(self, image_stamp: float = -1.0, laser_stamp: float = -1.0) -> None:
        """A camera frame or laser reading is done with (used, or dropped): say so on
        /target/status (lock-step runs wait for it)."""
        self.image_stamp = max(self.image_stamp, image_stamp)
        self.laser_stamp = max(self.laser_stamp, laser_stamp)
        self._publish_status()

    def _on_captured(self, msg: Bool) -> None:
        """While the CubeSat is held the filter is not fed (its views from inside the cage fit no
        free cube: 3-8 cm off with 76-93 % beyond 3σ in exp3's retraction) and nothing is
        published; when it is released the track starts again from the next detection."""
        held = bool(msg.data)
        if held != self.held:
            self.tracker.reset()
            self.held = held
            self._publish_status()

    def _on_range(self, msg: Range) -> None:
        self.counts["laser_readings"] += 1
        r = float(msg.range)
        t = seconds_from_stamp(msg.header.stamp)
        if math.isnan(r):
            self.counts["laser_dropouts"] += 1
            return self._ack(laser_stamp=t)
        if not (math.isinf(r) and r > 0) and not (msg.min_range <= r <= msg.max_range):
            self._count("laser_out_of_range", f"/laser/range reading {r!r} outside "
                        f"[{msg.min_range}, {msg.max_range}] dropped")
            return self._ack(laser_stamp=t)
        self.tracker.model.laser_max_range = float(msg.max_range) or self.tracker.model.laser_max_range
        self._queue(("laser", t, r, time.monotonic()))

    def _on_joints(self, msg: JointState) -> None:
        try:
            if list(msg.name) != list(JOINT_NAMES):
                raise ValueError(f"expected joints {JOINT_NAMES}, got {list(msg.name)}")
            self.poses.add_joints(seconds_from_stamp(msg.header.stamp), list(msg.position))
        except ValueError as exc:
            self._count("joint_states_rejected", f"/joint_states dropped: {exc}")
            return
        self._drain()

    def _on_odom(self, msg: Odometry) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        try:
            self.poses.add_base(seconds_from_stamp(msg.header.stamp), [p.x, p.y, p.z], [q.x, q.y, q.z, q.w])
        except ValueError as exc:
            self._count("odom_rejected", f"/base/odom dropped: {exc}")
            return
        self._drain()

    # --- fusion -------------------------------------------------------------------------------
    def _queue(self, item: tuple) -> None:
        self.pending.append(item)
        self._drain()

    def _drain(self) -> None:
        newest = self.poses.newest()
        keep = []
        for item in sorted(self.pending, key=lambda it: it[1]):
            t = item[1]
            status, poses = self.poses.poses(t)
            if status == "pending":
                if newest is not None and newest - t > self.max_wait:
                    self._count("stale_state", "measurement dropped: no robot state for its stamp")
                    self._ack(**{("image_stamp" if item[0] == "detection" else "laser_stamp"): t})
                else:
                    keep.append(item)
                continue
            if status == "stale":
                self._count("stale_state", "measurement dropped: robot state around its stamp is missing or too old")
                self._ack(**{("image_stamp" if item[0] == "detection" else "laser_stamp"): t})
                continue
            self._apply(item, poses)
        self.pending = keep

    def _apply(self, item: tuple, poses: dict) -> None:
        kind, t, payload, received = item
        if self.intrinsics is None:
            return
        if self.held:
            self.counts["measurements_while_held"] += 1
        else:
            obs = measurement_observation(kind, t, payload, self.intrinsics, poses, self.poses,
                                          self.self_occlusion, self.occlusion_margin)
            if obs.occluded is not None:
                self.counts["box_edges_self_occluded"] += int(obs.occluded.sum())
            accepted = self.tracker.add(obs)
            info = self.tracker.last_info
            on_cube = info is not None and info.laser_on_target is not None and info.laser_on_target > 0.9
            if accepted and (kind == "detection" or on_cube) and self.tracker.tracking(t):
                self._publish_estimate(t)
                self.latency_s.append(time.monotonic() - received)
                del self.latency_s[:-200]
        if kind == "detection":
            self.image_stamp = max(self.image_stamp, t)
        else:
            self.laser_stamp = max(self.laser_stamp, t)
        self._publish_status()

    # --- outputs ------------------------------------------------------------------------------
    def _publish_estimate(self, t: float) -> None:
        est = self.tracker.published(t)
        base = self.poses.base_pose(t)
        if est is None or base is None:
            return
        stamp = stamp_from_seconds(t)
        b_p, b_r = base
        pos_b = b_r.T @ (est.position - b_p)
        self.pub_est.publish(self._pose_msg(stamp, "base_link", pos_b, b_r.T @ est.covariance @ b_r,
                                            b_r.T @ est.orientation, b_r.T @ est.orientation_covariance @ b_r))
        self.pub_est_world.publish(self._pose_msg(stamp, "world", est.position, est.covariance,
                                                  est.orientation, est.orientation_covariance))
        self.counts["estimates_published"] += 1

    @staticmethod
    def _pose_msg(stamp, frame: str, pos: np.ndarray, cov3: np.ndarray, rot: np.ndarray,
                  rot_cov: np.ndarray) -> PoseWithCovarianceStamped:
        msg = PoseWithCovarianceStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = frame
        msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = (float(v) for v in pos)
        o = msg.pose.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in Rotation.from_matrix(rot).as_quat())
        cov = np.zeros((6, 6))
        cov[:3, :3] = 0.5 * (cov3 + cov3.T)
        cov[3:, 3:] = np.minimum(0.5 * (rot_cov + rot_cov.T), UNKNOWN_ORIENTATION_VAR)
        msg.pose.covariance = [float(v) for v in cov.ravel()]
        return msg

    def track_status(self) -> str:
        tr = self.tracker
        if self.held:
            return "HELD"
        if tr.state is None:
            return "NO_TRACK"
        return "TRACKING" if tr.tracking(self.poses.newest() or tr.state.stamp) else "LOST"

    def _publish_status(self) -> None:
        tr = self.tracker
        status = self.track_status()
        level = DiagnosticStatus.OK if status == "TRACKING" else DiagnosticStatus.WARN
        info = tr.last_info
        values = {"stamp": f"{tr.last_accepted:.6f}" if tr.last_accepted is not None else "",
                  "image_stamp": f"{self.image_stamp:.6f}" if self.image_stamp >= 0 else "",
                  "laser_stamp": f"{self.laser_stamp:.6f}" if self.laser_stamp >= 0 else "",
                  "laser_on_target": f"{info.laser_on_target:.3f}" if info and info.laser_on_target is not None else "",
                  "orientation_ess": f"{tr.orientation_spread():.3f}"}
        msg = DiagnosticStatus(level=level, name="range_fusion/track", message=status, hardware_id="cubesat")
        msg.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        self.pub_status.publish(msg)
        if status != self._status_key:
            self.get_logger().info(f"track: {status}")
            self._status_key = status

    def _publish_diagnostics(self) -> None:
        tr = self.tracker
        values = dict(self.counts)
        values.update(accepted=tr.accepted, rejected=tr.rejected, reordered=tr.reordered,
                      too_old=tr.too_old, laser_used=tr.laser_used, pending=len(self.pending))
        if self.latency_s:
            lat = np.array(self.latency_s)
            values.update(latency_median_ms=round(float(np.median(lat)) * 1e3, 2),
                          latency_p95_ms=round(float(np.percentile(lat, 95)) * 1e3, 2))
        bad = sum(self.counts[k] for k in ("detections_before_camera_info", "detections_malformed",
                                           "laser_out_of_range", "joint_states_rejected", "odom_rejected",
                                           "stale_state"))
        status = DiagnosticStatus(level=DiagnosticStatus.WARN if bad else DiagnosticStatus.OK,
                                  name="range_fusion", hardware_id="cubesat", message=self.track_status())
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        self.pub_diag.publish(DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()), status=[status]))


def main(args=None) -> int:
    return run(RangeFusionNode, args)


if __name__ == "__main__":
    sys.exit(main())
