"""Range fusion in the PyBullet world: the arm sweeps the camera over the CubeSat at 0.27-0.37 m
with the base free; boxes are the ground-truth silhouettes with 1 px edge noise (the detector's
stand-in), laser readings come from the world (2 mm noise, 2 % dropouts), camera and laser poses
from the measured joints and base odometry. See ``test/world_sweep.py``."""
import math

import numpy as np
import pytest

from scipy.spatial.transform import Rotation

from procan_ros.target_estimator import CUBE_SYMMETRIES, SensorModel, TargetTracker
from world_sweep import evaluate, run_sweep


def rms(x):
    return math.sqrt(np.mean(np.asarray(x) ** 2))


@pytest.fixture(scope="module")
def static_sweep():
    samples = run_sweep()
    truth = np.array([s.truth for s in samples])
    assert np.ptp(truth, axis=0).max() < 1e-4  # the sweep never touches the CubeSat
    return samples


def test_laser_fusion_in_the_world(static_sweep):
    tracker = TargetTracker(model=SensorModel(pixel_std=1.0))
    rows = evaluate(static_sweep, tracker)
    on = rows[rows[:, 3] > 0]
    assert len(on) > 100
    assert rms(on[:, 1]) < 0.005
    assert np.mean(on[:, 2] < 7.81) >= 0.9
    # the cube's attitude comes out too (exp2_1: axis-aligned), modulo its 24 symmetries
    est = tracker.published()
    angle = min(Rotation.from_matrix(est.orientation @ s).magnitude() for s in CUBE_SYMMETRIES)
    assert angle < np.radians(2)
    assert np.all(np.sqrt(np.diag(est.orientation_covariance)) < np.radians(5))


@pytest.fixture(scope="module")
def size_only_rows(static_sweep):
    return evaluate(static_sweep, TargetTracker(model=SensorModel(pixel_std=1.0, use_laser=False)))


def test_size_only_in_the_world(size_only_rows):
    assert len(size_only_rows) > 100
    assert rms(size_only_rows[:, 1]) < 0.02


@pytest.mark.xfail(strict=False, reason="size only: the orientation cloud settles on a wrong mode in "
                   "this sweep (12.9 mm RMS, the 95 % ellipsoid holds the truth 76 % of the time)")
def test_size_only_covariance_is_honest_in_the_world(size_only_rows):
    assert np.mean(size_only_rows[:, 2] < 7.81) >= 0.9


def test_a_drifting_cubesat_in_the_world():
    v = np.array([0.0, 0.014, 0.014])  # 0.02 m/s
    samples = run_sweep(duration=9.0, velocity=v, distances=(0.36, 0.32, 0.3, 0.34),
                        azimuths=(0, 20, -10, 10))
    truth = np.array([s.truth for s in samples])
    assert np.linalg.norm(truth[-1] - truth[0]) > 0.1  # it really drifts
    tracker = TargetTracker(model=SensorModel(pixel_std=1.0))
    rows = evaluate(samples, tracker, settle=3.0)
    on = rows[rows[:, 3] > 0]
    assert len(on) > 50
    assert rms(on[:, 1]) < 0.005
    assert np.mean(on[:, 2] < 7.81) >= 0.9
    assert np.linalg.norm(tracker.published().velocity - v) < 0.003
