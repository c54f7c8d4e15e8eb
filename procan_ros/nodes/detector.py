"""``detector`` node: CubeSat boxes from the eye-in-hand camera (thin node over
:class:`procan_ros.detection.inference.Detector`).

Subscribes ``/camera/image_raw`` (sensor_msgs/Image rgb8 or bgr8, also rgba8/bgra8; sensor-data
QoS). Only the latest frame is processed: frames that arrive while inference runs replace the
waiting one and are counted as dropped. Publishes

* ``/detector/detections`` (sensor_msgs/PointCloud2, layout of :mod:`procan_ros.detection_msg`:
  float32 u_min, v_min, u_max, v_max (px of the image), score; ``width`` = number of boxes, 0 when
  nothing is seen; header copied from the image), reliable depth 10;
* ``/detector/debug_image`` (rgb8, boxes drawn; sensor-data QoS) when ``publish_debug_image``;
* ``/diagnostics`` every ``diagnostics_period_s`` (wall clock): frames received / processed /
  dropped / rejected, processing latency (ms, median and p95 of the last 200 frames: image
  conversion + inference + decoding + edge refinement), weights and settings.

Parameters: ``weights`` (path; empty = the shipped ``models/cubesat_detector_v2.pt``),
``score_threshold``, ``nms_iou``, ``input_size`` ([w, h] px, multiples of 32), ``threads`` (torch
CPU threads), ``tta_views`` (1, 2 or 4 mirrored views averaged: finer boxes for more CPU),
``max_detections``, ``publish_debug_image``, ``diagnostics_period_s``.

Bad input (unsupported encoding, buffer size not height × step) is dropped, counted and warned
about at most every 2 s. Missing or corrupt weights stop the node at start-up (exit 2) with a
message saying how to get them.
"""
from __future__ import annotations

import sys
import time
from collections import deque

import cv2
import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import Header

from procan_ros.detection_msg import boxes_to_msg
from procan_ros.image_conversion import image_to_numpy, numpy_to_image
from procan_ros.nodes.node_runtime import ParameterError, declare, positive, probability, run

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
TO_RGB = {"rgb8": None, "bgr8": cv2.COLOR_BGR2RGB, "rgba8": cv2.COLOR_RGBA2RGB, "bgra8": cv2.COLOR_BGRA2RGB}


class DetectorNode(Node):
    def __init__(self):
        super().__init__("detector")
        weights = declare(self, "weights", "", "detector weights file; empty = the shipped models/cubesat_detector_v2.pt")
        score = probability("score_threshold", declare(
            self, "score_threshold", 0.3, "operating score threshold in (0, 1]"))
        nms_iou = probability("nms_iou", declare(self, "nms_iou", 0.5, "NMS IoU threshold in (0, 1]"))
        try:
            self.declare_parameter("input_size", [320, 192], ParameterDescriptor(
                description="network input [width, height] px, multiples of 32 (camera frames are resized to it)",
                read_only=True))
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            raise ParameterError(f"parameter 'input_size': {exc}") from None
        size = self.get_parameter("input_size").value
        try:
            size = [int(s) for s in size]
        except (TypeError, ValueError):
            raise ParameterError("input_size", f"must be two integers [width, height], got {size!r}") from None
        if len(size) != 2 or any(s < 32 or s % 32 for s in size):
            raise ParameterError("input_size", f"must be [width, height], multiples of 32 px, got {size}")
        threads = declare(self, "threads", 1, "torch CPU threads for inference")
        if threads < 1:
            raise ParameterError("threads", f"must be >= 1, got {threads}")
        tta = declare(self, "tta_views", 1, "mirrored views averaged per frame: 1, 2 (left-right) or 4")
        if tta not in (1, 2, 4):
            raise ParameterError("tta_views", f"must be 1, 2 or 4, got {tta}")
        max_det = declare(self, "max_detections", 10, "most boxes per image")
        if max_det < 1:
            raise ParameterError("max_detections", f"must be >= 1, got {max_det}")
        self.debug = bool(declare(self, "publish_debug_image", False, "publish /detector/debug_image with the boxes drawn"))
        self.diag_period = positive("diagnostics_period_s", declare(
            self, "diagnostics_period_s", 1.0, "period of /diagnostics (s, wall clock)"))
        if score == 0:
            raise ParameterError("score_threshold", "must be > 0")
        if nms_iou == 0:
            raise ParameterError("nms_iou", "must be > 0")

        from procan_ros.detection.inference import Detector
        from procan_ros.detection.weights import WeightsError
        try:
            self.detector = Detector(weights or None, score, nms_iou, size, int(threads), int(max_det), int(tta))
        except WeightsError as exc:
            raise ParameterError("weights", str(exc)) from None
        except ValueError as exc:
            raise ParameterError(str(exc)) from None

        self.pub_det = self.create_publisher(PointCloud2, "/detector/detections", RELIABLE)
        self.pub_debug = (self.create_publisher(Image, "/detector/debug_image", qos_profile_sensor_data)
                          if self.debug else None)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE)
        self.create_subscription(Image, "/camera/image_raw", self._on_image, qos_profile_sensor_data)
        self.pending = None
        self.counts = {"frames_received": 0, "frames_processed": 0, "frames_dropped": 0,
                       "frames_rejected": 0, "detections": 0}
        self.latencies = deque(maxlen=200)
        self.last_stamp = None
        self._last_warn = -1e9
        self._next_diag = time.monotonic() + self.diag_period
        m = self.detector.meta
        self.get_logger().info(
            f"weights {m['path']} (model {m['model']} v{m['model_version']}), input {size[0]}x{size[1]}, "
            f"{threads} thread(s), {tta} view(s), score >= {score:g}, NMS IoU {nms_iou:g}")

    def _warn(self, text: str) -> None:
        if time.monotonic() - self._last_warn > 2.0:
            self.get_logger().warning(text)
            self._last_warn = time.monotonic()

    def _on_image(self, msg: Image) -> None:
        self.counts["frames_received"] += 1
        if self.pending is not None:
            self.counts["frames_dropped"] += 1   # a newer frame replaces the unprocessed one
        self.pending = msg

    def process_pending(self) -> None:
        msg, self.pending = self.pending, None
        if msg is None:
            return
        t0 = time.perf_counter()
        try:
            if msg.encoding not in TO_RGB:
                raise ValueError(f"unsupported encoding {msg.encoding!r} (supported: {sorted(TO_RGB)})")
            img = image_to_numpy(msg)
            if TO_RGB[msg.encoding] is not None:
                img = cv2.cvtColor(img, TO_RGB[msg.encoding])
        except ValueError as exc:
            self.counts["frames_rejected"] += 1
            self._warn(f"/camera/image_raw dropped ({self.counts['frames_rejected']} so far): {exc}")
            return
        det = self.detector.detect(img)
        self.pub_det.publish(boxes_to_msg(det.tolist(), msg.header))
        self.latencies.append((time.perf_counter() - t0) * 1e3)
        self.counts["frames_processed"] += 1
        self.counts["detections"] += len(det)
        self.last_stamp = msg.header.stamp
        if self.pub_debug is not None:
            self.pub_debug.publish(numpy_to_image(draw_boxes(img, det), "rgb8", msg.header))

    def maybe_publish_diagnostics(self) -> None:
        now = time.monotonic()
        if now < self._next_diag:
            return
        self._next_diag = now + self.diag_period
        c = self.counts
        lat = np.array(self.latencies) if self.latencies else np.array([np.nan])
        level = DiagnosticStatus.WARN if c["frames_rejected"] or c["frames_dropped"] else DiagnosticStatus.OK
        status = DiagnosticStatus(level=level, name="detector", hardware_id="camera",
                                  message=f"{c['frames_processed']} frames processed")
        values = {**c, "latency_ms_median": round(float(np.median(lat)), 2),
                  "latency_ms_p95": round(float(np.percentile(lat, 95)), 2),
                  "latency_ms_last": round(float(lat[-1]), 2),
                  "weights": self.detector.meta["path"], "model_version": self.detector.meta["model_version"],
                  "input_size": "x".join(map(str, self.detector.input_size)), "threads": self.detector.threads,
                  "tta_views": self.detector.tta_views}
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        header = Header()
        if self.last_stamp is not None:
            header.stamp = self.last_stamp
        self.pub_diag.publish(DiagnosticArray(header=header, status=[status]))

    def loop(self) -> None:
        while rclpy.ok():
            rclpy.spin_once(self, timeout_sec=0.05)
            for _ in range(50):   # take every frame that queued up meanwhile: only the newest is kept
                before = self.counts["frames_received"]
                rclpy.spin_once(self, timeout_sec=0.0)
                if self.counts["frames_received"] == before:
                    break
            self.process_pending()
            self.maybe_publish_diagnostics()


def draw_boxes(img: np.ndarray, det: np.ndarray) -> np.ndarray:
    out = img.copy()
    for u0, v0, u1, v1, s in det:
        cv2.rectangle(out, (int(round(u0)), int(round(v0))), (int(round(u1)), int(round(v1))), (255, 60, 60), 2)
        cv2.putText(out, f"{s:.2f}", (int(u0), max(12, int(v0) - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (255, 60, 60), 1)
    return out


def main(args=None) -> int:
    return run(DetectorNode, args, loop=lambda node: node.loop())


if __name__ == "__main__":
    sys.exit(main())
