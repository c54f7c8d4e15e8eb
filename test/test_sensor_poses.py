"""Sensor poses at a past stamp from buffered joint states and odometry."""
import numpy as np
import pytest

from procan_ros import dynamics
from procan_ros.sensor_poses import SensorPoses

Q0 = np.array([0.0, 0.9, 1.2, 0.0, 0.6, 0.0])


def filled(times, gap_after=None):
    sp = SensorPoses(max_gap=0.05)
    for t in times:
        sp.add_joints(t, Q0 + [0.1 * t, 0, 0, 0, 0, 0])
        sp.add_base(t, [0.01 * t, 0, 0], [0, 0, np.sin(0.05 * t), np.cos(0.05 * t)])
    return sp


def test_interpolates_between_samples_and_matches_forward_kinematics():
    sp = filled(np.arange(0, 1.0, 0.02))
    status, poses = sp.poses(0.51)  # between 0.50 and 0.52
    assert status == "ok"
    model = dynamics.build_model()
    data = model.createData()
    q = dynamics.configuration([0.0051, 0, 0], [0, 0, np.sin(0.0255), np.cos(0.0255)], Q0 + [0.051, 0, 0, 0, 0, 0])
    cam = dynamics.frame_pose(model, data, q, "camera_optical")
    np.testing.assert_allclose(poses["camera_optical"][0], cam.translation, atol=1e-6)
    np.testing.assert_allclose(poses["camera_optical"][1], cam.rotation, atol=1e-5)
    assert set(poses) == {"camera_optical", "laser"}


def test_future_stamps_wait_and_gaps_or_old_stamps_are_stale():
    times = list(np.arange(0, 0.5, 0.02)) + list(np.arange(0.8, 1.0, 0.02))  # 0.3 s hole
    sp = filled(times)
    assert sp.poses(1.5)[0] == "pending"      # state not arrived yet
    assert sp.poses(0.65)[0] == "stale"       # inside the hole
    assert sp.poses(-0.1)[0] == "stale"       # older than the buffer
    assert sp.poses(0.9)[0] == "ok"


def test_bad_state_is_refused():
    sp = SensorPoses()
    with pytest.raises(ValueError):
        sp.add_joints(0.0, [0.0, np.nan, 0, 0, 0, 0])
    with pytest.raises(ValueError):
        sp.add_base(0.0, [0, 0, 0], [0, 0, 0, 0])
    with pytest.raises(ValueError):
        sp.add_joints(0.0, [0.0] * 5)
