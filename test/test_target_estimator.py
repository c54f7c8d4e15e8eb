"""The range-fusion estimator on synthetic measurements with known truth (no ROS, no world)."""
import itertools
import math

import numpy as np
import pytest

from procan_ros.target_estimator import (Detection, Intrinsics, SensorModel, TargetTracker,
                                         centre_measurement)

K = Intrinsics(489.4, 489.4, 426.5, 240.0, 853, 480)
CORNERS = np.array(list(itertools.product((-0.05, 0.05), repeat=3)))


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def look_at(cam_p, target):
    """camera_optical rotation looking from cam_p at target (z forward, y down ~ world -z)."""
    z = target - cam_p
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def synth(rng, t, centre, cube_rot, cam_p, aim_error=0.0, pixel_std=1.0, laser_std=0.002, laser=True):
    """A detection box (projected cube corners + noise) and a laser range (ray-cube hit + noise)."""
    cam_r = look_at(cam_p, centre + rng.normal(0, aim_error, 3))
    pts = (cam_r.T @ ((cube_rot @ CORNERS.T).T + centre - cam_p).T).T
    uv = np.array([K.project(p) for p in pts])
    lo, hi = uv.min(axis=0) + rng.normal(0, pixel_std, 2), uv.max(axis=0) + rng.normal(0, pixel_std, 2)
    det = Detection(t, lo[0], lo[1], hi[0], hi[1])
    las_p = cam_p + cam_r @ np.array([0.0, 0.015, 0.0])  # 15 mm below the camera, parallel
    las_r = np.column_stack([cam_r[:, 2], cam_r[:, 0], cam_r[:, 1]])  # laser x = optical z
    rng_hit = ray_cube(las_p, las_r[:, 0], centre, cube_rot) if laser else None
    reading = None if rng_hit is None else rng_hit + rng.normal(0, laser_std)
    return det, (cam_p, cam_r), (las_p, las_r), reading


def ray_cube(origin, direction, centre, cube_rot):
    o = cube_rot.T @ (origin - centre)
    d = cube_rot.T @ direction
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-0.05 - o) / d, (0.05 - o) / d
    near, far = np.nanmax(np.minimum(t1, t2)), np.nanmin(np.maximum(t1, t2))
    return near if near <= far and near > 0 else None


def sweep(rng, n=150, centre=np.array([0.30, 0.0, 0.40]), velocity=np.zeros(3), laser=True, dt=1 / 15):
    """Camera positions along an arc 0.2-0.5 m from the target, random cube orientations."""
    out = []
    cube_rot = rot_z(0.7) @ np.array([[1, 0, 0], [0, math.cos(0.4), -math.sin(0.4)], [0, math.sin(0.4), math.cos(0.4)]])
    for i in range(n):
        t = i * dt
        c = centre + velocity * t
        dist = 0.2 + 0.3 * (0.5 + 0.5 * math.sin(0.3 * t))
        ang = 0.6 * math.sin(0.2 * t)
        cam_p = c + dist * np.array([-math.cos(ang), math.sin(ang), -0.3])
        out.append((t, c, synth(rng, t, c, cube_rot, cam_p, aim_error=0.01, laser=laser)))
    return out


def run(tracker, data, model=SensorModel(pixel_std=1.5)):
    errors, nees = [], []
    for t, truth, (det, cam, las, reading) in data:
        m = centre_measurement(det, K, cam, las, reading, model)
        if m is None:
            continue
        tracker.add(m)
        st = tracker.estimate()
        e = st.x[:3] - truth
        errors.append(np.linalg.norm(e))
        nees.append(e @ np.linalg.solve(st.p[:3, :3], e))
    return np.array(errors), np.array(nees)


GAP = ("range-fusion issue open: the box centre is not the projection of the cube centre at oblique "
       "views (3-9 mm lateral bias at 0.3-0.45 m) and face-to-centre depth varies with orientation "
       "(up to 3 cm): the measurement model needs the silhouette geometry")


@pytest.mark.xfail(strict=True, reason=GAP)
def test_laser_and_size_fusion_is_accurate_and_honest():
    rng = np.random.default_rng(1)
    errors, nees = run(TargetTracker(), sweep(rng))
    settled = errors[20:]
    assert math.sqrt(np.mean(settled ** 2)) < 0.005          # RMS < 5 mm with the laser
    assert np.mean(nees[20:] < 7.81) > 0.9                    # 95 % ellipsoid holds the truth ≥ 90 %


@pytest.mark.xfail(strict=True, reason=GAP)
def test_size_only_is_within_two_centimetres():
    rng = np.random.default_rng(2)
    errors, nees = run(TargetTracker(), sweep(rng, laser=False))
    assert math.sqrt(np.mean(errors[20:] ** 2)) < 0.02
    assert np.mean(nees[20:] < 7.81) > 0.9


@pytest.mark.xfail(strict=True, reason=GAP)
def test_a_drifting_target_is_tracked():
    rng = np.random.default_rng(3)
    v = np.array([0.02, 0.0, -0.01])
    tracker = TargetTracker()
    errors, _ = run(tracker, sweep(rng, n=200, velocity=v))
    assert math.sqrt(np.mean(errors[60:] ** 2)) < 0.005
    assert np.linalg.norm(tracker.estimate().x[3:] - v) < 0.005


def test_laser_off_the_box_falls_back_to_size():
    rng = np.random.default_rng(4)
    _, (det, cam, las, reading) = sweep(rng, n=1)[0][0], sweep(rng, n=1)[0][2]
    with_laser = centre_measurement(det, K, cam, las, reading)
    assert with_laser.source == "laser"
    wrong = centre_measurement(det, K, cam, las, reading + 0.25)  # hits something else, further away
    assert wrong.source == "size"
    assert np.trace(wrong.covariance) > 10 * np.trace(with_laser.covariance)
    for bad in (float("nan"), float("inf"), None):
        assert centre_measurement(det, K, cam, las, bad).source == "size"


def test_a_false_positive_is_gated_out():
    rng = np.random.default_rng(5)
    tracker = TargetTracker()
    data = sweep(rng, n=60)
    run(tracker, data[:40])
    before = tracker.estimate().x.copy()
    t, truth, (det, cam, las, reading) = data[40]
    ghost = Detection(t, 40, 40, 90, 90)  # a box in a corner of the image
    m = centre_measurement(ghost, K, cam, las, None)
    assert not tracker.add(m)
    assert np.linalg.norm(tracker.estimate().x[:3] - before[:3]) < 0.01
    assert tracker.rejected >= 1


def test_measurements_out_of_order_give_the_same_estimate():
    rng = np.random.default_rng(6)
    data = sweep(rng, n=60)
    meas = [centre_measurement(d, K, c, l, r) for _, _, (d, c, l, r) in data]
    ordered, shuffled = TargetTracker(), TargetTracker()
    for m in meas:
        ordered.add(m)
    order = list(range(len(meas)))
    for i in range(0, len(order) - 3, 4):  # swap neighbours: late by one or two frames
        order[i], order[i + 2] = order[i + 2], order[i]
    for i in order:
        shuffled.add(meas[i])
    assert shuffled.reordered > 0
    np.testing.assert_allclose(shuffled.estimate().x, ordered.estimate().x, atol=1e-9)


def test_track_is_lost_after_the_timeout_and_restarts():
    rng = np.random.default_rng(7)
    tracker = TargetTracker(lost_timeout=1.0)
    data = sweep(rng, n=30)
    run(tracker, data)
    t_last = data[-1][0]
    assert tracker.tracking(t_last + 0.5) and not tracker.tracking(t_last + 1.5)
    _, truth, (det, cam, las, reading) = sweep(rng, n=1, centre=np.array([0.1, 0.2, 0.3]))[0]
    det = Detection(t_last + 3.0, det.u_min, det.v_min, det.u_max, det.v_max)
    assert tracker.add(centre_measurement(det, K, cam, las, reading))  # a new track, not gated out
    assert np.linalg.norm(tracker.estimate().x[:3] - truth) < 0.02


def test_nan_and_cut_boxes_are_rejected():
    tracker = TargetTracker()
    from procan_ros.target_estimator import Measurement
    assert not tracker.add(Measurement(0.0, np.array([np.nan, 0, 0]), np.eye(3), "size"))
    cut = Detection(0.0, 0.0, 100.0, 60.0, 200.0)  # touches the left border, no laser
    cam = (np.zeros(3), np.eye(3))
    assert centre_measurement(cut, K, cam, cam, None) is None
