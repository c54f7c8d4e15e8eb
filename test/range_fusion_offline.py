"""TEST-ONLY: a run's range fusion re-filtered from its bag, without ROS nodes, against the truth.

The recorded ``/detector/detections``, ``/camera/camera_info``, ``/laser/range``, ``/joint_states``
and ``/base/odom`` go, in stamp order, into a fresh :class:`procan_ros.target_estimator.TargetTracker`
as the ``range_fusion`` node feeds it (its default parameters, the best box above ``min_score``,
the sensor poses from :class:`procan_ros.sensor_poses.SensorPoses` at each measurement's stamp;
a measurement waits until the robot state reaches its stamp). Each estimate after a measurement is
compared with ``/target/ground_truth`` (that is why this is test-only): the centre's error against
its σ, the cube attitude's error (modulo the cube's 24 symmetries) against its σ. So the filter's
honesty can be measured on a whole-graph run and another filter setting tried on the same input
(``--set hypotheses=4096``, ``--set pixel_std=3.0``: a :class:`TargetTracker` or
:class:`SensorModel` field).

    PYTHONPATH=. AMENT_PREFIX_PATH=$PWD/.venv .venv/bin/python test/range_fusion_offline.py \\
        RUN_DIR/bag [--until 21.8] [--print] [--set hypotheses=4096]

(rclpy only deserializes here; no node, no DDS traffic.)
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Sequence

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from sensor_msgs.msg import CameraInfo, JointState, PointCloud2, Range  # noqa: E402

from procan_ros.bag_io import open_reader  # noqa: E402
from procan_ros.detection_msg import msg_to_boxes  # noqa: E402
from procan_ros.nodes.node_runtime import seconds_from_stamp  # noqa: E402
from procan_ros.nodes.range_fusion import intrinsics_from_camera_info, measurement_observation  # noqa: E402
from procan_ros.self_occlusion import DEFAULT_MARGIN_PX, SelfOcclusion  # noqa: E402
from procan_ros.sensor_poses import SensorPoses  # noqa: E402
from procan_ros.target_estimator import (CUBE_SYMMETRIES, Detection, SensorModel,  # noqa: E402
                                         TargetTracker)

TYPES = {"/joint_states": JointState, "/base/odom": Odometry, "/camera/camera_info": CameraInfo,
         "/laser/range": Range, "/detector/detections": PointCloud2, "/target/ground_truth": PoseStamped}
MIN_SCORE = 0.25   # the node's min_score


@dataclass(frozen=True)
class Sample:
    """One estimate after a measurement (``kind`` "detection" or "laser"), against the truth."""
    stamp: float                 # s, sim time
    kind: str
    accepted: bool
    laser_range: Optional[float]  # m (inf: no return), laser samples only
    centre_error_m: float
    centre_std_m: float          # sqrt(trace(P) / 3) of the published covariance
    attitude_error_rad: float    # modulo the cube's symmetries
    attitude_std_rad: float      # sqrt of the published attitude covariance's largest eigenvalue
    orientation_ess: float


def default_tracker(**overrides) -> TargetTracker:
    """A tracker with the ``range_fusion`` node's default parameters (those of
    :class:`SensorModel` and :class:`TargetTracker`), fields of either overridden by name."""
    model_fields = {f.name for f in dataclasses.fields(SensorModel)}
    model = SensorModel(**{k: v for k, v in overrides.items() if k in model_fields})
    return TargetTracker(model=model, **{k: v for k, v in overrides.items() if k not in model_fields})


def attitude_error(estimated: np.ndarray, truth: np.ndarray) -> float:
    """Angle (rad) between two cube attitudes (3×3, cube → world), the nearest of the 24
    equivalent ones."""
    rel = np.einsum("ji,jk,nkl->nil", estimated, truth, CUBE_SYMMETRIES)
    return float(np.min(Rotation.from_matrix(rel).magnitude()))


def replay_range_fusion(bag_dir, tracker: Optional[TargetTracker] = None,
                        until: float = math.inf, self_occlusion_margin_px: float = DEFAULT_MARGIN_PX) -> Iterator[Sample]:
    """:class:`Sample` of every measurement the re-filter applies up to ``until`` (s) while the
    truth is known; ``self_occlusion_margin_px`` > 0: box edges that near the robot's own image
    are not the cube's (the node's parameter of that name)."""
    tracker = default_tracker() if tracker is None else tracker
    poses = SensorPoses()
    self_occlusion = SelfOcclusion(poses.model) if self_occlusion_margin_px > 0 else None
    intrinsics, truth, pending = None, None, []
    for rec in open_reader(bag_dir).messages(list(TYPES)):
        msg = deserialize_message(rec.data, TYPES[rec.topic])
        t = seconds_from_stamp(msg.header.stamp)
        if t > until:
            break
        if rec.topic == "/joint_states":
            poses.add_joints(t, list(msg.position))
        elif rec.topic == "/base/odom":
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            poses.add_base(t, [p.x, p.y, p.z], [q.x, q.y, q.z, q.w])
        elif rec.topic == "/camera/camera_info":
            intrinsics = intrinsics_from_camera_info(msg) or intrinsics
        elif rec.topic == "/target/ground_truth":
            p, q = msg.pose.position, msg.pose.orientation
            truth = (np.array([p.x, p.y, p.z]), Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix())
        elif rec.topic == "/detector/detections":
            boxes = [b for b in msg_to_boxes(msg) if b.score >= MIN_SCORE]
            if boxes and intrinsics is not None:
                b = max(boxes, key=lambda b: b.score)
                pending.append(("detection", t, Detection(t, b.u_min, b.v_min, b.u_max, b.v_max, b.score)))
        elif rec.topic == "/laser/range" and not math.isnan(float(msg.range)):
            pending.append(("laser", t, float(msg.range)))
        waiting = []
        for kind, stamp, payload in sorted(pending, key=lambda item: item[1]):
            status, at = poses.poses(stamp)
            if status == "pending":
                waiting.append((kind, stamp, payload))
                continue
            if status != "ok" or intrinsics is None:
                continue
            obs = measurement_observation(kind, stamp, payload, intrinsics, at, poses, self_occlusion,
                                          self_occlusion_margin_px)
            accepted = tracker.add(obs)
            est = tracker.published()
            if est is None or truth is None:
                continue
            yield Sample(stamp, kind, accepted, payload if kind == "laser" else None,
                         float(np.linalg.norm(est.position - truth[0])),
                         math.sqrt(float(np.trace(est.covariance)) / 3),
                         attitude_error(est.orientation, truth[1]),
                         math.sqrt(float(np.max(np.linalg.eigvalsh(est.orientation_covariance)))),
                         tracker.orientation_spread())
        pending = waiting


def honesty(samples: Sequence[Sample], confident_rad: float = 0.05, wrong_rad: float = math.radians(10)
            ) -> Dict[str, float]:
    """Figures of a re-filtered run: how often the attitude was confident (σ below
    ``confident_rad``) and wrong (beyond ``wrong_rad``), the largest error while confident, the
    fractions of centre and attitude errors beyond 3σ, and the last sample's errors."""
    if not samples:
        return {"samples": 0}
    confident = [s for s in samples if s.attitude_std_rad < confident_rad]
    last = samples[-1]
    return {
        "samples": len(samples),
        "confident": len(confident),
        "confident_and_wrong": sum(s.attitude_error_rad > wrong_rad for s in confident),
        "max_attitude_error_while_confident_deg": max((math.degrees(s.attitude_error_rad) for s in confident),
                                                      default=float("nan")),
        "centre_beyond_3_sigma": float(np.mean([s.centre_error_m > 3 * s.centre_std_m for s in samples])),
        "attitude_beyond_3_sigma": float(np.mean([s.attitude_error_rad > 3 * s.attitude_std_rad for s in samples])),
        "last_centre_error_mm": 1000 * last.centre_error_m,
        "last_attitude_error_deg": math.degrees(last.attitude_error_rad),
        "last_attitude_std_rad": last.attitude_std_rad,
    }


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", help="a run's bag directory (RUN_DIR/bag)")
    ap.add_argument("--until", type=float, default=math.inf, help="stop at this stamp (s; e.g. the capture)")
    ap.add_argument("--print", action="store_true", help="print every sample")
    ap.add_argument("--self-occlusion-margin-px", type=float, default=DEFAULT_MARGIN_PX,
                    help="box edges this near the robot's own image are dropped (px; 0: off; default: the node's)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="a TargetTracker or SensorModel field (the value YAML)")
    args = ap.parse_args(argv)
    overrides = dict(item.split("=", 1) for item in args.set)
    tracker = default_tracker(**{k: yaml.safe_load(v) for k, v in overrides.items()})
    samples: List[Sample] = []
    for s in replay_range_fusion(args.bag, tracker, args.until, args.self_occlusion_margin_px):
        samples.append(s)
        if args.print:
            rng = "" if s.laser_range is None else f" {s.laser_range:.3f} m"
            print(f"{s.stamp:7.2f} {s.kind:9s}{rng:9s} centre {1000 * s.centre_error_m:5.1f} mm "
                  f"σ {1000 * s.centre_std_m:5.1f} | attitude {math.degrees(s.attitude_error_rad):5.1f}° "
                  f"σ {s.attitude_std_rad:.3f} rad | ess {s.orientation_ess:.3f}")
    for key, value in honesty(samples).items():
        print(f"{key:40s} {value:.3f}" if isinstance(value, float) else f"{key:40s} {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
