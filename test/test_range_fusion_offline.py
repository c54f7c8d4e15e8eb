"""The bag re-filter of range fusion (test/range_fusion_offline.py) on the sample bag: it reproduces
the run's estimates and measures them against the ground truth."""
import math

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.serialization import deserialize_message
from scipy.spatial.transform import Rotation

from procan_ros.bag_io import open_reader
from procan_ros.nodes.node_runtime import seconds_from_stamp
from procan_ros.resources import share_dir
from range_fusion_offline import attitude_error, default_tracker, honesty, replay_range_fusion

SAMPLE = share_dir() / "bags" / "sample_exp2_1" / "bag"


def test_attitude_error_is_taken_modulo_the_cubes_symmetries():
    eye = np.eye(3)
    quarter = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    tilt = Rotation.from_euler("xy", [10, 90], degrees=True).as_matrix()
    assert attitude_error(eye, quarter) < 1e-9
    assert abs(math.degrees(attitude_error(eye, tilt)) - 10.0) < 1e-6
    assert abs(math.degrees(attitude_error(quarter, Rotation.from_euler("z", 30, degrees=True).as_matrix())) - 30) < 1e-6


def test_the_sample_bag_re_filtered_matches_the_run_and_the_truth():
    recorded = {}
    for m in open_reader(SAMPLE).messages(["/target/estimate_world"]):
        msg = deserialize_message(m.data, PoseWithCovarianceStamped)
        p = msg.pose.pose.position
        recorded[round(seconds_from_stamp(msg.header.stamp), 6)] = np.array([p.x, p.y, p.z])
    tracker = default_tracker()
    samples, gaps = [], []
    for s in replay_range_fusion(SAMPLE, tracker):
        samples.append(s)
        if round(s.stamp, 6) in recorded:
            gaps.append(np.linalg.norm(tracker.published().position - recorded[round(s.stamp, 6)]))
    assert len(samples) > 50 and len(gaps) > 30
    assert np.median(gaps) < 0.003, np.median(gaps)       # the run's own estimates, re-made
    figures = honesty(samples)
    assert figures["last_centre_error_mm"] < 5.0, figures
    assert figures["confident_and_wrong"] == 0, figures
    assert figures["centre_beyond_3_sigma"] < 0.05, figures
    # a setting is tried on the same input: a filter that trusts its boxes 10× more, the track's
    # start on the box centre's ray too, is less honest about the centre (the test can fail; with
    # the start's box-centre σ kept, 0.10 of its estimates are beyond 3σ, without it 0.98)
    sharp = [s for s in replay_range_fusion(SAMPLE, default_tracker(pixel_std=0.2, covariance_floor_m=1e-4,
                                                                    box_centre_std=0.0))]
    assert honesty(sharp)["centre_beyond_3_sigma"] > 0.5 > figures["centre_beyond_3_sigma"]
