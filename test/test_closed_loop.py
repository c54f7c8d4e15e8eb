"""Closed loop without ROS: the controller core captures exp2_1 in the PyBullet world.

Runs test/closed_loop_harness.py (test-only: the target estimate there is the world's ground
truth, seen only while the target is in the camera's view, standing in for detector + range
fusion; or range fusion's core on ground-truth boxes and the laser). ~5-15 s wall each on this
machine.
"""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from closed_loop_harness import run_scenario  # noqa: E402

STUDY_TIME_S = 43.3        # exp2_1 in the study (PROCAN.md §7)
STUDY_ATTITUDE_RAD = 0.535


@pytest.fixture(scope="module")
def exp2_1():
    return run_scenario("exp2_1", noise_std=0.002, seed=1)


def test_exp2_1_captures_and_stows(exp2_1):
    r = exp2_1
    assert r.captured, r.reason
    assert r.final_phase == "DONE", r.reason
    assert r.time_to_capture_s <= STUDY_TIME_S / 2          # the goal: half the study's time
    assert r.collisions == 0                                 # never clipped the CubeSat
    assert r.capture_attempts == 1
    assert r.command_ratio_max <= 1.0 + 1e-9                 # commands within ω (ω40 while held)
    assert r.final_tcp_error_m < 0.03                        # the cube is in the cage
    assert [p for _, p, _ in r.phases][:4] == ["APPROACH", "SERVO", "CAPTURE", "RETRACT"]
    assert max(r.base_attitude_max_rad) < STUDY_ATTITUDE_RAD  # better than the study ...


def test_exp2_1_attitude_half_the_study(exp2_1):
    """The study's maximum (0.535 rad) halved: the 15 cm cage fits the cube leant 27-32° from a face,
    onto the line of sight, and the arm hardly turns the base on the way: 0.09 rad here, 7.3 s."""
    assert max(exp2_1.base_attitude_max_rad) <= STUDY_ATTITUDE_RAD / 2


@pytest.fixture(scope="module")
def exp2_1_fusion():
    return run_scenario("exp2_1", seed=1, estimator="range_fusion")


def test_exp2_1_with_range_fusion_captures(exp2_1_fusion):
    """Controller + range fusion's core (the detector's boxes stood in by the true silhouette):
    captured in under half the study's time, the base turned less than the study's maximum.
    Seeds 0-4: 7.5-9.6 s; 0.21-0.24 rad in four, 0.34 in one (its cube attitude estimate made
    another 16° face plan score best); the whole graph: 7.6 s, 0.21 rad."""
    r = exp2_1_fusion
    assert r.captured and r.final_phase == "DONE", r.reason
    assert r.time_to_capture_s <= STUDY_TIME_S / 2
    assert r.collisions == 0 and r.capture_attempts == 1
    assert max(r.base_attitude_max_rad) < STUDY_ATTITUDE_RAD


def test_exp2_1_retraction_adds_no_attitude(exp2_1):
    """The fold with the wrist kept (retract.keep_joint_options) barely turns the base with the
    2 kg payload: the run's max attitude is the one before the capture."""
    assert max(exp2_1.base_attitude_max_rad) <= max(exp2_1.base_attitude_before_capture_max_rad) + 0.02


def test_exp5_1_with_range_fusion_captures():
    """exp5_1's cube (0.25 m from the stowed camera) is seen whole only from the scan's look-out
    fold: found there, captured in under half the study's 59.0 s, no collision (15.7 s here, seeds
    0, 2, 3: 15.3-15.6 s). Before the look-out the sweep hit the cube at 8.1 s."""
    r = run_scenario("exp5_1", seed=1, estimator="range_fusion", time_limit=30.0, stop_at_capture=True)
    assert r.captured, r.reason
    assert r.time_to_capture_s <= 59.0 / 2
    assert r.collisions == 0 and r.capture_attempts == 1
    assert r.phases[0][1] == "APPROACH" and r.phases[0][0] > 6.0     # found from the look-out
