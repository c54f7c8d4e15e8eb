"""The range-fusion estimator on synthetic measurements with known truth (no ROS, no world)."""
import itertools
from dataclasses import replace
import math

import numpy as np
import pytest

from scipy.spatial.transform import Rotation

from procan_ros.cube_geometry import box_edges, ray_hits
from procan_ros.target_estimator import (Detection, Intrinsics, Observation, SensorModel,
                                         TargetTracker, centre_measurement)
from world_sweep import clipped_box_with_noise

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


SWEEP_CUBE_ROT = rot_z(0.7) @ np.array([[1, 0, 0], [0, math.cos(0.4), -math.sin(0.4)],
                                       [0, math.sin(0.4), math.cos(0.4)]])


def sweep(rng, n=150, centre=np.array([0.30, 0.0, 0.40]), velocity=np.zeros(3), laser=True, dt=1 / 15):
    """Camera positions along an arc 0.2-0.5 m from the target, random cube orientations."""
    out = []
    cube_rot = SWEEP_CUBE_ROT
    for i in range(n):
        t = i * dt
        c = centre + velocity * t
        dist = 0.2 + 0.3 * (0.5 + 0.5 * math.sin(0.3 * t))
        ang = 0.6 * math.sin(0.2 * t)
        cam_p = c + dist * np.array([-math.cos(ang), math.sin(ang), -0.3])
        out.append((t, c, synth(rng, t, c, cube_rot, cam_p, aim_error=0.01, laser=laser)))
    return out


def observations(data):
    return [Observation(t, K, cam, det, las, reading) for t, _, (det, cam, las, reading) in data]


def run(tracker, data):
    errors, nees = [], []
    for (t, truth, _), obs in zip(data, observations(data)):
        if not tracker.add(obs):
            continue
        est = tracker.published()
        e = est.position - truth
        errors.append(np.linalg.norm(e))
        nees.append(e @ np.linalg.solve(est.covariance, e))
    return np.array(errors), np.array(nees)


def rms(errors):
    return math.sqrt(np.mean(errors ** 2))


def test_laser_and_size_fusion_is_accurate_and_honest():
    rng = np.random.default_rng(1)
    errors, nees = run(TargetTracker(), sweep(rng))
    assert rms(errors[20:]) < 0.005                          # RMS < 5 mm with the laser
    assert np.mean(nees[20:] < 7.81) > 0.9                    # 95 % ellipsoid holds the truth ≥ 90 %


@pytest.mark.parametrize("seed", [2, 3, 4, 5])
def test_laser_fusion_on_other_sweeps(seed):
    errors, nees = run(TargetTracker(seed=seed), sweep(np.random.default_rng(seed)))
    assert rms(errors[20:]) < 0.005
    assert np.mean(nees[20:] < 7.81) > 0.9


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_size_only_is_within_two_centimetres(seed):
    rng = np.random.default_rng(seed)
    errors, nees = run(TargetTracker(seed=seed), sweep(rng, laser=False))
    assert rms(errors[20:]) < 0.02
    assert np.mean(nees[20:] < 7.81) > 0.9


def _single_hypothesis_run(cube_rot, laser, **kw):
    tracker = TargetTracker(hypotheses=1, initial_rotations=cube_rot, jitter_rad=0.0, rotation_diffusion=0.0, **kw)
    data = sweep(np.random.default_rng(1), laser=laser)
    errors, nees = [], []
    for (t, truth, _), obs in zip(data, observations(data)):
        if tracker.add(obs):
            st = tracker.estimate()
            e = st.x[:3] - truth
            errors.append(np.linalg.norm(e))
            nees.append(e @ np.linalg.solve(st.p[:3, :3], e))
    angle = Rotation.from_matrix(tracker.state.rotations[0] @ SWEEP_CUBE_ROT.T).magnitude()
    return np.array(errors[20:]), np.array(nees[20:]), angle


def test_the_true_orientation_gives_millimetres_in_both_modes():
    """The measurement model itself is exact: with the cube's orientation known (one hypothesis,
    no jitter) laser fusion and size only both reach ~1-2 mm with an honest covariance."""
    for laser, bound in ((True, 0.003), (False, 0.004)):
        errors, nees, _ = _single_hypothesis_run(SWEEP_CUBE_ROT, laser)
        assert rms(errors) < bound
        assert np.mean(nees < 7.81) > 0.9


@pytest.mark.parametrize("laser", [True, False], ids=["laser+size", "size only"])
def test_a_hypothesis_a_few_degrees_off_is_corrected(laser):
    """Each hypothesis' filter refines its orientation: one hypothesis 3° off converges to the
    truth with an honest covariance; taken as exact (``orientation_std_rad=0``) it stays 3° off
    and its covariance is overconfident — what left size only centimetres off in the world."""
    off = Rotation.from_rotvec([0.03, -0.04, 0.02]).as_matrix() @ SWEEP_CUBE_ROT
    errors, nees, angle = _single_hypothesis_run(off, laser)
    assert rms(errors) < 0.002
    assert np.mean(nees < 7.81) > 0.9
    assert angle < np.radians(1)
    errors, nees, angle = _single_hypothesis_run(off, laser, orientation_std_rad=0.0)
    assert np.mean(nees < 7.81) < 0.5
    assert angle > np.radians(3)


def test_rotation_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    rot = Rotation.random(40, random_state=1).as_matrix()
    centre = np.array([0.3, 0.0, 0.4]) + rng.normal(0, 0.01, (40, 3))
    cam_p = np.array([0.0, 0.02, 0.3])
    cam_r = look_at(cam_p, np.array([0.3, 0.0, 0.4]))
    edges, _, _, jac = box_edges(centre, rot, 0.05, cam_p, cam_r, K.fx, K.fy, K.cx, K.cy, rotation_jacobian=True)
    origin, direction = cam_p, cam_r[:, 2]
    dist, _, hit, jac_las = ray_hits(centre, rot, 0.05, origin, direction, rotation_jacobian=True)
    assert hit.sum() > 10
    eps = 1e-6
    for k in range(3):
        turn = Rotation.from_rotvec(np.eye(3)[k] * eps).as_matrix() @ rot
        moved = box_edges(centre, turn, 0.05, cam_p, cam_r, K.fx, K.fy, K.cx, K.cy)[0]
        np.testing.assert_allclose((moved - edges) / eps, jac[:, :, k], atol=1e-2)  # px/rad, of ~100
        moved = ray_hits(centre, turn, 0.05, origin, direction)[0]
        np.testing.assert_allclose(((moved - dist) / eps)[hit], jac_las[hit, k], atol=1e-5)


def test_a_drifting_target_is_tracked():
    rng = np.random.default_rng(3)
    v = np.array([0.02, 0.0, -0.01])
    tracker = TargetTracker()
    errors, _ = run(tracker, sweep(rng, n=200, velocity=v))
    assert rms(errors[60:]) < 0.005
    assert np.linalg.norm(tracker.estimate().x[3:] - v) < 0.005


def _one_view_track(seed, model):
    """30 frames (2 s) of one static view, 0.23 m from a cube of a random attitude (exp1's first
    view from the light base's rise), laser on it: (estimates with the truth beyond 3σ, estimates)."""
    rng = np.random.default_rng(seed)
    cube, centre = Rotation.random(random_state=seed).as_matrix(), np.array([0.3, 0.0, 0.2])
    cam_p = centre - np.array([0.23, 0.0, 0.0])
    tracker = TargetTracker(model=model, seed=seed)
    beyond = used = 0
    for i in range(30):
        det, cam, las, reading = synth(rng, i / 15, centre, cube, cam_p, aim_error=0.01)
        if tracker.add(Observation(i / 15, K, cam, det, las, reading)):
            est = tracker.published()
            used += 1
            beyond += np.linalg.norm(est.position - centre) > 3 * math.sqrt(np.trace(est.covariance) / 3)
    return beyond, used


def test_a_track_started_from_one_close_view_is_honest_about_its_centre():
    """The first box's centre is not the centre's projection (the silhouette's nearer faces look
    larger), so the track's start takes the centre across its ray as uncertain by
    ``SensorModel.box_centre_std``. Without it (0) the start was as certain as the pixel noise
    (0.5 mm across at 0.23 m), the hypotheses whose attitude explains the box from there won,
    and 27 of 600 estimates of these 20 views had the truth beyond 3σ (19 of 30 in one; 5 with
    it). In the whole graph, exp1's first view held its centre 12-17 mm off at σ 4-5 mm."""
    beyond, used = map(sum, zip(*(_one_view_track(seed, SensorModel()) for seed in range(20))))
    assert used > 500 and beyond / used < 0.02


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
    assert not tracker.add(Observation(t, K, cam, ghost))
    assert tracker.last_info.reason == "gated out"
    assert np.linalg.norm(tracker.estimate().x[:3] - before[:3]) < 0.01
    assert tracker.rejected >= 1


def test_laser_dropouts_and_clutter_do_not_break_the_track():
    rng = np.random.default_rng(8)
    data = sweep(rng, n=120)
    obs = observations(data)
    for i in range(30, 120, 3):  # every third reading: a dropout (NaN), no return (inf) or clutter
        o = obs[i]
        reading = (float("nan"), float("inf"), o.laser_range + 0.3 if o.laser_range else 1.0)[i % 9 // 3]
        obs[i] = Observation(o.stamp, K, o.camera, o.detection, o.laser, reading)
    tracker = TargetTracker()
    errors = []
    for (t, truth, _), o in zip(data, obs):
        tracker.add(o)
        errors.append(np.linalg.norm(tracker.estimate().x[:3] - truth))
    assert rms(np.array(errors[40:])) < 0.005


def test_measurements_out_of_order_give_the_same_estimate():
    rng = np.random.default_rng(6)
    obs = observations(sweep(rng, n=60))
    ordered, shuffled = TargetTracker(), TargetTracker()
    for o in obs:
        ordered.add(o)
    order = list(range(len(obs)))
    for i in range(0, len(order) - 3, 4):  # swap neighbours: late by one or two frames
        order[i], order[i + 2] = order[i + 2], order[i]
    for i in order:
        shuffled.add(obs[i])
    assert shuffled.reordered > 0
    np.testing.assert_array_equal(shuffled.estimate().x, ordered.estimate().x)


def test_track_is_lost_after_the_timeout_and_restarts():
    rng = np.random.default_rng(7)
    tracker = TargetTracker(lost_timeout=1.0, confident_lost_timeout=1.0)  # the confident track too
    data = sweep(rng, n=30)
    run(tracker, data)
    t_last = data[-1][0]
    assert tracker.tracking(t_last + 0.5) and not tracker.tracking(t_last + 1.5)
    _, truth, (det, cam, las, reading) = sweep(rng, n=1, centre=np.array([0.1, 0.2, 0.3]))[0]
    t_new = t_last + 3.0
    det = Detection(t_new, det.u_min, det.v_min, det.u_max, det.v_max)
    assert tracker.add(Observation(t_new, K, cam, det, las, reading))  # a new track, not gated out
    st = tracker.estimate()
    e = st.x[:3] - truth
    assert np.linalg.norm(e) < 0.04  # one view: the orientation leaves ±2 cm of depth open
    assert e @ np.linalg.solve(st.p[:3, :3], e) < 16.3


def test_a_track_outlives_a_blind_transit_and_a_moved_cube_still_restarts_it():
    """The controller keeps a still target's world fix through the approach's blind transit
    (exp1, world seed 3: 3.9 s without a box) and looks at it again from the pre-capture pose;
    with the track lost after 2 s, the views from there (boxes cut by the cage) could not start
    a new one. A confident track (centre σ within ``confident_std_m``) is kept for
    ``confident_lost_timeout``: the first box after the gap updates the same track. A cube that
    moved meanwhile is still found again: its boxes are gated out and, after
    ``max_gated_in_a_row``, restart the track there. An unconfident track is lost after
    ``lost_timeout`` as before."""
    rng = np.random.default_rng(7)
    data = sweep(rng, n=30)
    t_last = data[-1][0]
    one_view = TargetTracker()
    run(one_view, data[-1:])
    assert one_view.tracking(data[-1][0] + 1.5) and not one_view.tracking(data[-1][0] + 2.5)
    data = sweep(rng, n=60)                          # 4 s: its velocity is known to 0.5 mm/s
    t_last = data[-1][0]
    tracker = TargetTracker()
    run(tracker, data)
    assert tracker.predicted_std(t_last + 4.5) <= tracker.confident_std_m < tracker.predicted_std(t_last + 7.0)
    assert not tracker.tracking(t_last + 7.0)        # an old fix's prediction is not kept
    updates = tracker.estimate().updates
    centre = data[-1][1]
    cam_p = centre + np.array([-0.29, 0.0, -0.05])
    det, cam, _, _ = synth(rng, t_last + 4.5, centre, SWEEP_CUBE_ROT, cam_p)
    assert tracker.tracking(t_last + 4.5)
    assert tracker.add(Observation(t_last + 4.5, K, cam, det))
    assert tracker.restarts == 0 and tracker.estimate().updates == updates + 1   # the same track
    assert np.linalg.norm(tracker.published().position - centre) < 0.005

    moved = centre + np.array([0.0, 0.06, 0.0])      # pushed 6 cm while unseen
    t = t_last + 5.0
    for i in range(tracker.max_gated_in_a_row + 3):
        det, cam, _, _ = synth(rng, t, moved, SWEEP_CUBE_ROT, cam_p)
        tracker.add(Observation(t, K, cam, det))
        t += 1 / 15
    assert tracker.restarts == 1
    assert np.linalg.norm(tracker.published().position - moved) < 0.03


def test_nan_and_cut_boxes_are_rejected():
    tracker = TargetTracker()
    cam = (np.zeros(3), np.eye(3))
    nan_box = Detection(0.0, np.nan, 100.0, 60.0, 200.0)
    assert not tracker.add(Observation(0.0, K, cam, nan_box))
    assert tracker.last_info.reason == "invalid"
    cut = Detection(0.0, 0.0, 100.0, 60.0, 200.0)  # touches the left border, no laser
    assert centre_measurement(cut, K, cam, cam, None) is None
    assert not tracker.add(Observation(0.0, K, cam, cut))
    assert tracker.state is None
    assert not tracker.add(Observation(0.0, K, cam, None, cam, 0.3))  # laser alone cannot start a track


@pytest.mark.parametrize("keeps", [True, False])
def test_laser_on_the_cube_keeps_the_track_when_the_detector_loses_it(keeps):
    data = sweep(np.random.default_rng(9), n=80)
    obs = observations(data)
    tracker = TargetTracker(lost_timeout=1.0, confident_lost_timeout=1.0, laser_keeps_track=keeps)
    for o in obs[:30]:
        tracker.add(o)
    for o in obs[30:]:  # close in: no boxes any more, the laser still on the cube
        tracker.add(Observation(o.stamp, K, o.camera, None, o.laser, o.laser_range))
    t_end = obs[-1].stamp
    assert tracker.tracking(t_end) == keeps
    if keeps:
        assert np.linalg.norm(tracker.published().position - data[-1][1]) < 0.005


def _view(rng, t, cam_p, cam_r, box_centre, laser_centre, cube_rot=np.eye(3)):
    """The observations from a given camera pose, as the node makes them (one per topic): the
    box of a cube at ``box_centre``, the laser reading of one at ``laser_centre`` (1 px and 2 mm
    noise)."""
    pts = (cam_r.T @ ((cube_rot @ CORNERS.T).T + box_centre - cam_p).T).T
    uv = np.array([K.project(p) for p in pts])
    lo, hi = uv.min(axis=0) + rng.normal(0, 1.0, 2), uv.max(axis=0) + rng.normal(0, 1.0, 2)
    las_p = cam_p + cam_r @ np.array([0.0, 0.015, 0.0])
    las_r = np.column_stack([cam_r[:, 2], cam_r[:, 0], cam_r[:, 1]])
    reading = ray_cube(las_p, las_r[:, 0], laser_centre, cube_rot) + rng.normal(0, 0.002)
    cam = (cam_p, cam_r)
    return (Observation(t, K, cam, Detection(t, lo[0], lo[1], hi[0], hi[1])),
            Observation(t + 0.01, K, cam, None, (las_p, las_r), reading))


@pytest.mark.parametrize("distance, restarts", [(0.30, True), (0.19, False)])
def test_whole_boxes_that_keep_disagreeing_restart_the_track_unless_the_cube_is_close(distance, restarts):
    """A track 2.5 cm off whose laser reading still fits it (exp1, world seed 5: the boxes within
    1.5 px of the truth gated out for 2 s while the laser kept the track alive): whole boxes
    gated 10 in a row restart it when the laser reads the cube farther than close_range_m (the
    new track is on the boxes); closer, as the cage's mouth comes around the cube and its boxes
    disagree with a good track, the laser keeps the track."""
    rng = np.random.default_rng(11)
    old = np.array([0.30, 0.0, 0.40])
    new = old + np.array([0.0, 0.025, 0.0])        # lateral to the view
    cam_p = old + np.array([-distance, 0.0, 0.0])
    tracker = TargetTracker()
    for i in range(30):                             # the track, on the cube where the laser says
        wobble = cam_p + rng.normal(0, 0.01, 3)
        for obs in _view(rng, i / 15, wobble, look_at(wobble, old), old, old):
            tracker.add(obs)
    assert np.linalg.norm(tracker.published().position - old) < 0.005
    for i in range(30, 60):                         # the boxes say otherwise, the laser does not
        box, laser = _view(rng, i / 15, cam_p, look_at(cam_p, old), new, old)
        accepted = tracker.add(box)
        assert accepted or tracker.last_info.reason == "gated out"
        if i == 30:
            assert not accepted and tracker._whole_box(box)
        tracker.add(laser)
    assert 0.14 < tracker.close_range_m < 0.25      # the faces' ranges here
    if restarts:
        assert tracker.restarts >= 1
        assert np.linalg.norm(tracker.published().position[1] - new[1]) < 0.01
    else:
        assert tracker.restarts == 0
        assert np.linalg.norm(tracker.published().position - old) < 0.01


def clipped_box(rng, t, centre, cube_rot, cam_p, cam_r, pixel_std=1.0):
    """The box of the cube's silhouette clipped to the image (the detector's labels, scene.py):
    edge noise only off the border. Also how far each edge lies from the unclipped silhouette's."""
    pts = (cam_r.T @ ((cube_rot @ CORNERS.T).T + centre - cam_p).T).T
    uv = np.array([K.project(p) for p in pts])
    noisy, exact = clipped_box_with_noise(uv, K.width, K.height, pixel_std, rng)
    return Detection(t, *noisy), exact - np.r_[uv.min(axis=0), uv.max(axis=0)]


def _views_with_the_cube_low_in_the_image(agreement):
    """Whole views (and the laser), then 30 views turned up so the cube's lower part is below the
    image. Returns the estimate's error (m), its NEES and the cut boxes' edge shifts (px)."""
    rng = np.random.default_rng(0)
    centre = np.array([0.3, 0.0, 0.4])
    tracker = TargetTracker(model=SensorModel(pixel_std=1.0), clipped_edge_agreement=agreement)
    pitch = np.array([[1, 0, 0], [0, math.cos(0.45), -math.sin(0.45)], [0, math.sin(0.45), math.cos(0.45)]])
    shifts = []
    for i in range(45):
        t = i / 15
        ang = 0.25 * math.sin(0.6 * t)
        cam_p = centre + 0.3 * np.array([-math.cos(ang), math.sin(ang), -0.3])
        if i < 15:
            det, cam, las, reading = synth(rng, t, centre, SWEEP_CUBE_ROT, cam_p)
            tracker.add(Observation(t, K, cam, det, las, reading))
            continue
        cam_r = look_at(cam_p, centre) @ pitch
        det, shift = clipped_box(rng, t, centre, SWEEP_CUBE_ROT, cam_p, cam_r)
        shifts.append(shift)
        tracker.add(Observation(t, K, (cam_p, cam_r), det))
    st = tracker.estimate()
    e = st.x[:3] - centre
    return float(np.linalg.norm(e)), float(e @ np.linalg.solve(st.p[:3, :3], e)), np.array(shifts)


def test_an_edge_made_by_the_image_border_is_not_taken_for_the_silhouette():
    """In those views the box's left edge is where a slanted side of the silhouette leaves the
    image, 20-23 px inside the silhouette's own left corner. Taken for the silhouette's edge
    (clipped_edge_agreement -1: every edge inside the image kept, the old model) the track
    restarted on such boxes and ended 1.7 cm off with a NEES of 267; the edges whose corner lies
    outside the image are dropped and the estimate stays honest."""
    err, nees, shifts = _views_with_the_cube_low_in_the_image(0.9)
    assert np.all(shifts[:, 0] > 15) and np.all(np.abs(shifts[:, 1:3]) < 1)   # u_min made by the clip
    assert err < 0.015 and nees < 16.3
    _, nees_old, _ = _views_with_the_cube_low_in_the_image(-1.0)
    assert nees_old > 16.3


def test_zero_clutter_and_miss_probabilities_keep_the_track_finite():
    """With ``laser_clutter_prob`` and ``laser_miss_prob`` 0 (the node accepts both) a reading no
    hypothesis explains, and a no-return on the cube, have zero likelihood under every hypothesis:
    floored, they leave the weights as they were instead of 0/0."""
    rng = np.random.default_rng(8)
    data = sweep(rng, n=90)
    obs = observations(data)
    for i in range(30, 90, 4):    # clutter 0.3 m behind the cube, or no return
        o = obs[i]
        reading = o.laser_range + 0.3 if (i // 4) % 2 and o.laser_range else float("inf")
        obs[i] = Observation(o.stamp, K, o.camera, o.detection, o.laser, reading)
    tracker = TargetTracker(model=SensorModel(laser_clutter_prob=0.0, laser_miss_prob=0.0))
    errors = []
    for (t, truth, _), o in zip(data, obs):
        tracker.add(o)
        x = tracker.estimate().x
        assert np.all(np.isfinite(x)), (t, x)
        errors.append(np.linalg.norm(x[:3] - truth))
    assert rms(np.array(errors[40:])) < 0.01


def test_each_cloud_keeps_its_share_of_the_weight():
    """Two clouds are two filters: after every update each cloud's weights sum to 1/2, so neither
    takes the other's weight (their disagreement stays in the covariance)."""
    tracker = TargetTracker(hypotheses=64, initial_hypotheses=256, clouds=2)
    for obs in observations(sweep(np.random.default_rng(3), n=40)):
        tracker.add(obs)
        w = np.exp(tracker.state.log_w).reshape(2, -1)
        assert w.shape[1] in (64, 256)
        assert np.allclose(w.sum(axis=1), 0.5)


def test_a_cloud_no_hypothesis_of_which_fits_keeps_its_weights():
    from procan_ros.target_estimator import _normalise
    prior = np.log(np.array([0.1, 0.15, 0.05, 0.2, 0.3, 0.2]))
    new = _normalise(np.array([-np.inf, -np.inf, -np.inf, 1.0, 2.0, 3.0]), 2, prior)
    w = np.exp(new)
    assert np.allclose(w[:3], np.array([0.1, 0.15, 0.05]) / 0.3 / 2)
    assert np.allclose(w[3:] / w[3:].sum(), np.exp([1.0, 2.0, 3.0]) / np.exp([1.0, 2.0, 3.0]).sum())
    assert np.isclose(w.sum(), 1.0)


def test_box_edges_the_robot_occludes_are_not_taken_for_the_silhouette():
    """From frame 40 on, every box reaches 60 px over something left of the cube (the robot's own
    body, close in): flagged as occluded (``Observation.occluded``, procan_ros/self_occlusion.py),
    the tracker leaves that edge out and stays on the cube; taken as the silhouette's, it is pulled
    off (or gates the boxes out)."""
    data = sweep(np.random.default_rng(4), n=120)
    obs = observations(data)
    for i in range(40, len(obs)):
        o = obs[i]
        d = o.detection
        reached = Detection(d.stamp, d.u_min - 60.0, d.v_min, d.u_max, d.v_max)
        obs[i] = Observation(o.stamp, K, o.camera, reached, o.laser, o.laser_range)
    flagged = [replace(o, occluded=np.array([True, False, False, False])) if i >= 40 else o
               for i, o in enumerate(obs)]

    def late_errors(observations_):
        tracker, errors = TargetTracker(), []
        for (t, truth, _), o in zip(data, observations_):
            tracker.add(o)
            if t >= data[60][0] and tracker.tracking(t):
                errors.append(np.linalg.norm(tracker.estimate().x[:3] - truth))
        return np.array(errors)

    ok, off = late_errors(flagged), late_errors(obs)
    assert len(ok) > 50 and rms(ok) < 0.005
    assert len(off) < 30 or rms(off) > 0.01


def _cut_view(hidden: float = 0.3):
    """A cube 0.24 m in front of the camera (exp1's pre-capture view, world seed 2), its box's left
    ``hidden`` share cut off by the robot's own image (the edge marked occluded), and the laser
    reading of the same view (a noise-free hit on the cube)."""
    rng = np.random.default_rng(12)
    centre = np.array([0.3, 0.0, 0.3])
    det, cam, las, reading = synth(rng, 1.0, centre, SWEEP_CUBE_ROT, centre - np.array([0.29, 0.0, 0.0]),
                                   pixel_std=0.0, laser_std=0.0)
    cut = Detection(1.0, det.u_min + hidden * (det.u_max - det.u_min), det.v_min, det.u_max, det.v_max)
    return centre, cut, cam, las, reading


@pytest.mark.parametrize("hidden", [0.0, 0.3])
def test_a_cut_box_starts_a_track_with_the_laser_reading_just_before_it(hidden):
    """The range_fusion node feeds camera boxes and laser readings as separate observations, so a
    box the border or the robot's image cuts could never start a track (exp1, world seed 2: 2.4 s
    at the pre-capture pose with the laser on the cube and no track). It starts one with the
    newest laser reading at most ``start_laser_pair_s`` older, the centre across its ray as
    uncertain as ``SensorModel.cut_box_centre_std`` (what the cut hides)."""
    centre, cut, cam, las, reading = _cut_view(hidden)
    occluded = np.array([True, False, False, False])

    def start(pair_s, laser_stamp=0.98, laser_range=reading):
        tracker = TargetTracker(start_laser_pair_s=pair_s)
        tracker.add(Observation(laser_stamp, K, cam, laser=las, laser_range=laser_range))
        tracker.add(Observation(1.0, K, cam, cut, las, occluded=occluded))
        return tracker

    tracker = start(0.04)
    est = tracker.published()
    assert est is not None, tracker.last_info.reason
    error = np.linalg.norm(est.position - centre)
    sigma = math.sqrt(np.trace(est.covariance) / 3)
    assert error < 3 * sigma and error < 0.02, (error, sigma)
    assert start(0.0).state is None                                # not paired: no track, as before
    assert start(0.04, laser_stamp=0.94).state is None             # a reading 60 ms older
    assert start(0.04, laser_range=float("inf")).state is None     # nothing in range
    assert start(0.04, laser_range=reading + 0.3).state is None    # a hit far behind the cube's size range


def test_a_cut_box_pairs_only_with_an_earlier_reading_whatever_the_arrival_order():
    """The pairing looks back from the detection's stamp in the re-filtered history: a reading
    stamped after the box does not start the track, one stamped before it does even when it
    arrives after the box (the history is re-filtered from its stamp). The cut box's centre
    takes cut_box_centre_std across its ray."""
    centre, cut, cam, las, reading = _cut_view(0.3)
    occluded = np.array([True, False, False, False])
    box = Observation(1.0, K, cam, cut, las, occluded=occluded)

    def fed(*observations, **model):
        tracker = TargetTracker(start_laser_pair_s=0.04, model=SensorModel(**model))
        for obs in observations:
            tracker.add(obs)
        return tracker

    after = fed(box, Observation(1.02, K, cam, laser=las, laser_range=reading))
    assert after.published() is None
    late = fed(box, Observation(0.98, K, cam, laser=las, laser_range=reading))
    assert late.published() is not None
    assert np.linalg.norm(late.published().position - centre) < 0.02

    def start_std(**model):
        m = centre_measurement(cut, K, cam, las, reading, SensorModel(**model), cut=True)
        return math.sqrt(np.trace(m.covariance) / 3)
    assert start_std() > 2 * start_std(cut_box_centre_std=0.0)
