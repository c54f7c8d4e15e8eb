"""The running graph (world + servo_driver + recorder + scripted motion) through `procan run`.

Each run spawns the nodes as processes in their own reserved ROS domain (localhost discovery,
shared-memory profile) and records a bag, which the assertions read back.
"""
import json
import time

import numpy as np
import pytest
from rclpy.serialization import deserialize_message

from procan_ros import cli
from procan_ros.bag_io import open_reader
from procan_ros.graph_runner import GraphRunner, RunOptions
from procan_ros.robot_config import load_robot_config
from procan_ros.run_summary import message_class, read_series
from procan_ros.scenario import load_scenario

SMALL_CAMERA = {"camera.rate_hz": 2.0, "camera.width": 424, "camera.height": 240}
MOTION = {"duration_s": 3.0, "hold_s": 0.5}
PUBLISHED = ["/clock", "/camera/image_raw", "/camera/camera_info", "/laser/range", "/joint_states",
             "/base/odom", "/target/ground_truth", "/controller/commands", "/controller/phase",
             "/servo/pulse_us", "/tool/captured", "/power/battery", "/diagnostics"]


def run_graph(out, lockstep=True, world=None, motion=None, rtf=None):
    opts = RunOptions(lockstep=lockstep, real_time_factor=rtf, time_limit_s=10.0, progress=False,
                      overrides={"world": {**SMALL_CAMERA, **(world or {})},
                                 "commander": {**MOTION, **(motion or {})}},
                      wall_timeout_s=120)
    return GraphRunner(load_scenario("exp2_1"), out, opts).run()


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("graph")
    fine_physics = {"physics.time_step_s": 0.000125}  # 8 kHz: momentum within 1e-3 (foundation)
    first = run_graph(base / "a", world=fine_physics)
    second = run_graph(base / "b", world=fine_physics)
    return base, first, second


def joint_trajectory(run_dir):
    """Sim time (ns, from the header) -> joint positions; t = 0 may be offered more than once
    while the lock-step loop closes, so messages are matched by stamp, not by index."""
    return {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: np.array(m.position)
            for _, m in read_series(run_dir / "bag")["/joint_states"]}


def test_run_ends_with_the_scripted_phase_and_writes_the_run_directory(lockstep_runs):
    base, summary, _ = lockstep_runs
    assert summary["error"] is None
    assert summary["final_phase"] == "DONE"
    assert 3.5 <= summary["sim_time_s"] < 5.0
    saved = json.loads((base / "a" / "summary.json").read_text())
    for key in ("scenario", "captured", "time_to_capture_s", "final_tcp_error_m", "base_displacement_max_m",
                "base_attitude_max_rad", "joint_torque_max_nm", "joint_speed_max_rad_s", "energy_mah",
                "energy_j", "collisions", "sim_time_s", "wall_time_s"):
        assert key in saved, key
    assert saved["captured"] is False and saved["energy_mah"] > 0
    assert (base / "a" / "logs" / "world.log").is_file()
    for plot in ("base_displacement.png", "base_attitude.png", "joints.png", "tcp_distance.png"):
        assert plot in saved["plots"] and (base / "a" / plot).stat().st_size > 5000, plot


def test_bag_holds_every_topic_the_nodes_publish(lockstep_runs):
    base, _, _ = lockstep_runs
    reader = open_reader(base / "a" / "bag")
    assert reader.complete
    for topic in PUBLISHED:
        assert topic in reader.topics and reader.topics[topic].message_count > 0, topic
    image = next(reader.messages(["/camera/image_raw"]))
    msg = deserialize_message(image.data, message_class("sensor_msgs/msg/Image"))
    assert (msg.width, msg.height, msg.encoding, msg.header.frame_id) == (424, 240, "rgb8", "camera_optical")


def test_joint_speeds_stay_within_omega_and_momentum_is_conserved(lockstep_runs):
    base, _, _ = lockstep_runs
    series = read_series(base / "a" / "bag")
    speeds = np.abs(np.array([m.velocity for _, m in series["/joint_states"]]))
    omega = load_robot_config().velocity_limit
    assert speeds.max(axis=0)[:4].max() > 0.1  # the arm moved
    assert np.all(speeds.max(axis=0) <= omega * 1.01), speeds.max(axis=0)
    world_diag = [s for _, m in series["/diagnostics"] for s in m.status if s.name == "world"]
    values = {kv.key: kv.value for kv in world_diag[-1].values}
    assert float(values["peak_arm_linear_momentum"]) > 0.005
    assert float(values["momentum_drift_ratio_linear"]) < 1e-3
    assert float(values["momentum_drift_ratio_angular"]) < 1e-3


def test_two_lockstep_runs_give_the_same_joint_trajectory(lockstep_runs):
    base, _, _ = lockstep_runs
    a, b = joint_trajectory(base / "a"), joint_trajectory(base / "b")
    common = sorted(set(a) & set(b))
    assert len(common) > 150 and common[-1] >= 3.5e9
    qa, qb = np.array([a[t] for t in common]), np.array([b[t] for t in common])
    assert np.abs(qa - qb).max() < 1e-9
    assert np.ptp(qa, axis=0).max() > 0.1  # not trivially equal: the joints moved


def test_watchdog_holds_the_arm_when_commands_stop(tmp_path):
    # real time: command latency in sim time does not depend on how fast this machine is
    summary = run_graph(tmp_path / "w", lockstep=False, rtf=1.0,
                        motion={"duration_s": 4.0, "hold_s": 1.0, "stop_commands_at_s": 1.5})
    assert summary["error"] is None
    series = read_series(tmp_path / "w" / "bag")
    t = np.array([s for s, _ in series["/joint_states"]])
    q = np.array([m.position for _, m in series["/joint_states"]])
    v = np.abs(np.array([m.velocity for _, m in series["/joint_states"]]))
    moving = (t > 1.0) & (t < 1.5)
    held = t > 2.2
    assert v[moving].max() > 0.05
    assert held.sum() > 20 and v[held].max() < 0.01
    assert np.ptp(q[held], axis=0).max() < 0.01
    drv = [s for _, m in series["/diagnostics"] for s in m.status if s.name == "servo_driver"]
    assert int({kv.key: kv.value for kv in drv[-1].values}["watchdog_trips"]) == 1


@pytest.mark.parametrize("text, match", [
    (None, "unknown scenario 'nope'"),
    ("target: {position_m: [0.3, 0, 0.4]\n", "malformed YAML"),
    ("target: {position_m: [0.3, 0, 0.4]}\nbase_mass: -2.0\n", "base_mass"),
    ("target: {position_m: [0.3, .nan, 0.4]}\nbase_mass: heavy\n", "NaN"),
])
def test_bad_scenarios_fail_before_any_node_starts(tmp_path, capsys, text, match):
    scenario = "nope"
    if text is not None:
        scenario = str(tmp_path / "bad.yaml")
        (tmp_path / "bad.yaml").write_text(text)
    t0 = time.monotonic()
    code = cli.main(["run", "--scenario", scenario, "--out", str(tmp_path / "run")])
    assert code == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    assert time.monotonic() - t0 < 5


def test_a_misspelt_parameter_stops_the_node_and_names_it(tmp_path):
    opts = RunOptions(lockstep=True, time_limit_s=5.0, progress=False, wall_timeout_s=60,
                      overrides={"servo_driver": {"watchdog_timeut_s": 0.3}})
    from procan_ros.graph_runner import RunError
    with pytest.raises(RunError, match="watchdog_timeut_s"):
        GraphRunner(load_scenario("exp2_1"), tmp_path / "r", opts).run()


def test_a_node_that_dies_early_ends_the_run_with_its_name_and_log(tmp_path):
    opts = RunOptions(lockstep=True, time_limit_s=5.0, progress=False, wall_timeout_s=60,
                      overrides={"world": {"camera.rate_hz": -1.0}})
    from procan_ros.graph_runner import RunError
    with pytest.raises(RunError, match="node 'world' exited early") as err:
        GraphRunner(load_scenario("exp2_1"), tmp_path / "r", opts).run()
    assert "camera.rate_hz" in str(err.value)
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert "world" in summary["error"]
    # the recorder was stopped properly: its bag is complete
    assert (tmp_path / "r" / "bag" / "metadata.yaml").is_file()
