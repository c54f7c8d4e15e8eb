"""Range fusion in the PyBullet world: the arm sweeps the camera over the CubeSat at 0.2-0.5 m
with the base free (two sweeps; a drifting CubeSat at 0.25-0.45 m); boxes are the ground-truth
silhouettes with 1 px edge noise (the detector's stand-in), laser readings come from the world
(2 mm noise, 2 % dropouts), camera and laser poses from the measured joints and base odometry.
See ``test/world_sweep.py``."""
import math

import numpy as np
import pytest

from procan_ros.target_estimator import SensorModel, TargetTracker, attitude_difference
from world_sweep import DRIFT_SWEEP, SWEEP_2, evaluate, run_sweep


def rms(x):
    return math.sqrt(np.mean(np.asarray(x) ** 2))


def covered(rows):
    """Fraction of the time the 95 % ellipsoid holds the truth."""
    return float(np.mean(rows[:, 2] < 7.81))


@pytest.fixture(scope="module", params=["sweep 1", "sweep 2"])
def static_sweep(request):
    samples = run_sweep() if request.param == "sweep 1" else run_sweep(seed=1, **SWEEP_2)
    truth = np.array([s.truth for s in samples])
    assert np.ptp(truth, axis=0).max() < 1e-4  # the sweep never touches the CubeSat
    distance = [s.camera_distance for s in samples if s.observation.detection is not None]
    assert min(distance) < 0.21 and max(distance) > 0.48  # the 0.2-0.5 m
    return samples


def test_laser_fusion_in_the_world(static_sweep):
    tracker = TargetTracker(model=SensorModel(pixel_std=1.0))
    rows = evaluate(static_sweep, tracker)
    on = rows[rows[:, 3] > 0]
    assert len(on) > 150
    assert rms(on[:, 1]) < 0.005
    assert covered(on) >= 0.9
    # the cube's attitude comes out too (exp2_1: axis-aligned), modulo its 24 symmetries
    est = tracker.published()
    angle = attitude_difference(np.eye(3), est.orientation)
    assert angle < np.radians(2)
    assert np.all(np.sqrt(np.diag(est.orientation_covariance)) < np.radians(5))


@pytest.fixture(scope="module")
def size_only_rows(static_sweep):
    return evaluate(static_sweep, TargetTracker(model=SensorModel(pixel_std=1.0, use_laser=False)))


def test_size_only_in_the_world(size_only_rows):
    assert len(size_only_rows) > 150
    assert rms(size_only_rows[:, 1]) < 0.02


def test_size_only_covariance_is_honest_in_the_world(size_only_rows):
    assert len(size_only_rows) > 150
    assert covered(size_only_rows) >= 0.9
    assert np.mean(size_only_rows[:, 2]) < 7.81  # no run of huge misses hidden by the fraction


def test_exact_orientation_hypotheses_are_overconfident_in_one_cloud_without_the_laser():
    """The failure the orientation corrections fix (and the check above catches): with each
    hypothesis' orientation taken as exact, the box edges (1 px) pin the orientation down far more
    finely than 1024 hypotheses sample it (~5° apart), the few best-fitting ones take the weight
    and their confident centres are off — in one cloud the 95 % ellipsoid misses the truth most of
    the time. Two independent clouds (``clouds=2``) settle on different few, and their
    disagreement in the covariance covers the truth again. The track starts on the box centre's
    ray taken as exact too (``box_centre_std`` 0, as before 2026-12-25): with the start's 5 mm
    across, this sweep's one cloud holds the truth 100 % of the time even with exact orientations."""
    samples = run_sweep(seed=1, **SWEEP_2)
    exact = dict(model=SensorModel(pixel_std=1.0, use_laser=False, box_centre_std=0.0), orientation_std_rad=0.0)
    assert covered(evaluate(samples, TargetTracker(clouds=1, **exact))) < 0.9
    assert covered(evaluate(samples, TargetTracker(clouds=2, **exact))) >= 0.9


@pytest.fixture(scope="module")
def drift_sweep():
    samples = run_sweep(**DRIFT_SWEEP)
    truth = np.array([s.truth for s in samples])
    assert np.linalg.norm(truth[-1] - truth[0]) > 0.15  # it really drifts
    return samples


@pytest.mark.parametrize("laser", [True, False], ids=["laser+size", "size only"])
def test_a_drifting_cubesat_in_the_world(drift_sweep, laser):
    v = DRIFT_SWEEP["velocity"]
    tracker = TargetTracker(model=SensorModel(pixel_std=1.0, use_laser=laser))
    rows = evaluate(drift_sweep, tracker, settle=3.0)
    sel = rows[rows[:, 3] > 0] if laser else rows
    assert len(sel) > 100
    assert rms(sel[:, 1]) < (0.005 if laser else 0.02)
    assert covered(sel) >= 0.9
    assert np.linalg.norm(tracker.published().velocity - v) < 0.003
