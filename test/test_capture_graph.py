"""Capture end to end: exp2_1 with the whole graph (world, servo_driver, detector, range_fusion,
controller, recorder) in lock-step, from camera and laser only; the run summary is checked
against the study (PROCAN.md §7) and the robot's limits."""
import numpy as np
import pytest

from controller_replay import phase_timeline
from procan_ros.controller_config import load_controller_config
from procan_ros.graph_runner import GraphRunner, RunOptions
from procan_ros.robot_config import JOINT_NAMES, load_robot_config
from procan_ros.scenario import load_scenario


def graph_run(tmp_path_factory, name: str, time_limit_s: float):
    """(scenario, summary with its ``run_dir``) of ``name`` run with the whole graph, lock-step."""
    scenario = load_scenario(name)
    opts = RunOptions(commander="controller", lockstep=True, image_max_rate_hz=1.0, time_limit_s=time_limit_s,
                      progress=False)
    run_dir = tmp_path_factory.mktemp(name) / "run"
    summary = GraphRunner(scenario, run_dir, opts).run()
    summary["run_dir"] = run_dir
    return scenario, summary


def per_joint(summary, key: str) -> np.ndarray:
    """A per-joint figure of the run summary, in JOINT_NAMES order."""
    return np.array([summary[key][j] for j in JOINT_NAMES])


@pytest.fixture(scope="module")
def capture_run(tmp_path_factory):
    return graph_run(tmp_path_factory, "exp2_1", 45.0)


def test_exp2_1_is_captured_faster_than_half_the_study(capture_run):
    scenario, s = capture_run
    assert s["error"] is None
    assert s["captured"] and s["final_phase"] == "DONE", (s["final_phase"], s.get("final_reason"))
    assert s["time_to_capture_s"] <= 0.5 * scenario.study["time_s"]
    assert s["final_tcp_error_m"] < 0.03           # the CubeSat is held at the TCP, stowed
    assert s["collisions"] == 0                     # no clip, no push
    assert s["reach_margin_m"] > 0                  # reported, and the target is inside the bound
    # the base's rotation angle until the capture, under half the study's (0.088 rad measured)
    assert 0.0 < s["base_rotation_max_until_capture_rad"] <= s["base_rotation_max_rad"]
    assert s["base_rotation_max_until_capture_rad"] <= 0.5 * scenario.study["attitude_max_rad"]
    # the study's other figure, the mean of the most varying axis until the capture: under half
    # its 0.161 rad too (0.036 β measured), and never above the maximum over the same span
    mean, until = s["base_attitude_mean_rad"], s["base_attitude_max_until_capture_rad"]
    assert all(0.0 < mean[a] <= until[a] for a in mean), (mean, until)
    assert max(mean.values()) <= 0.5 * scenario.study["attitude_mean_rad"], mean
    # the world does not simulate the arm's contact with itself: measured from the joint states,
    # no box goes more than 1.5 cm deeper into the base than at the stowed fold (0.9 cm measured,
    # the front sweep; exp3's approach took the cage 10.8 cm in)
    assert s["self_overlap_m"] < 0.015, (s["self_overlap_m"], s["self_overlap_pair"], s["self_overlap_time_s"])


def test_limits_hold_in_the_capture_run(capture_run):
    _, s = capture_run
    robot = load_robot_config()
    torque = per_joint(s, "joint_torque_max_nm")
    assert np.all(torque <= robot.effort_limit * 1.001)
    mean = per_joint(s, "joint_speed_max_100ms_rad_s")
    held = per_joint(s, "joint_speed_max_300ms_payload_rad_s")
    # 100 ms means (the servos chase 15 mrad PWM steps; 300 ms with the payload) within ω and ω40
    assert np.all(mean <= robot.velocity_limit), mean / robot.velocity_limit
    assert np.all(held <= robot.velocity_limit_payload), held / robot.velocity_limit_payload


def test_the_runs_controller_decisions_replay_from_its_bag(capture_run):
    """The controller's recorded inputs, replayed through a fresh core (test/controller_replay.py),
    give the run's phases, the same plan, within a cycle: its decisions are a function of its
    inputs (so a run's plan can be studied offline from the bag). Within a cycle: the summary's
    phase times are the bag's receive stamps of /controller/phase, and /tool/captured has no
    stamp (the bag can hold it after that cycle's state)."""
    _, s = capture_run
    replayed = phase_timeline(s["run_dir"] / "bag", "exp2_1")
    assert [p for _, p, _ in replayed] == [p for _, p in s["phases"]]
    period = load_controller_config().control_period_s
    for (t, phase, _), (t_run, _) in zip(replayed, s["phases"]):
        assert abs(t - t_run) <= period + 1e-6, (phase, t, t_run)
    approach = next(reason for _, phase, reason in replayed if phase == "APPROACH")
    assert f"phase APPROACH: {approach}" in (s["run_dir"] / "logs" / "commander.log").read_text()


@pytest.fixture(scope="module")
def exp5_1_run(tmp_path_factory):
    return graph_run(tmp_path_factory, "exp5_1", 40.0)


def test_exp5_1_is_captured_from_the_look_out(exp5_1_run):
    """exp5_1 (the cube 0.25 m from the stowed camera, the study's 59.0 s capture) with the whole
    graph: found from the scan's look-out, captured without touching the cube in under half the
    study's time (14.4 s on 2026-12-25, the last leg's ramp governed by the speed caps from 6 cm/s;
    15.3 s with it at the plan's 3 cm/s; 17.0 s on 2026-12-19; 13.1 s before the slower leg), the
    base turned less than half the study's maximum until then (0.263 rad, the scan's rise, against
    0.551; 0.382 before the slower leg), stowed with it, within the joints' limits."""
    scenario, s = exp5_1_run
    assert s["error"] is None
    assert s["captured"] and s["final_phase"] == "DONE", (s["final_phase"], s.get("final_reason"))
    assert s["time_to_capture_s"] <= 0.5 * scenario.study["time_s"]
    assert s["collisions"] == 0
    approach = next(t for t, p in s["phases"] if p == "APPROACH")
    assert approach > 6.0                           # after the rise to the look-out
    attitude = max(s["base_attitude_max_until_capture_rad"].values())
    assert attitude <= 0.5 * scenario.study["attitude_max_rad"], s["base_attitude_max_until_capture_rad"]
    robot = load_robot_config()
    torque = per_joint(s, "joint_torque_max_nm")
    assert np.all(torque <= robot.effort_limit * 1.001)
    mean = per_joint(s, "joint_speed_max_100ms_rad_s")
    assert np.all(mean <= robot.velocity_limit), mean / robot.velocity_limit


@pytest.fixture(scope="module")
def exp1_run(tmp_path_factory):
    return graph_run(tmp_path_factory, "exp1", 27.0)


def test_exp1_is_captured_after_the_light_base_rises_first(exp1_run):
    """exp1 (the light base, the cube 15 cm in front of its face; the study ended 11.03 cm short)
    with the whole graph: the light base's scan rises first (scan.light_waypoints; the front
    sweep took the cage into this cube at 1.2 s), finds the cube from up there, and captures it
    without touching it before (25.3 s on 2026-12-24 with range fusion's self-occlusion mask,
    21.9 s without it; the run stops at 27 s, in the retraction)."""
    scenario, s = exp1_run
    assert s["error"] is None
    assert s["captured"], (s["final_phase"], s.get("final_reason"))
    assert s["collisions"] == 0
    assert s["reach_margin_m"] > 0
    approach = next(t for t, p in s["phases"] if p == "APPROACH")
    assert approach > 5.0                           # found on the rise, not in a front sweep
    robot = load_robot_config()
    mean = per_joint(s, "joint_speed_max_100ms_rad_s")
    assert np.all(mean <= robot.velocity_limit), mean / robot.velocity_limit
