"""The PyBullet world class and scenarios, without ROS."""
import numpy as np
import pybullet
import pytest

from procan_ros.robot_config import ConfigError
from procan_ros.scenario import list_scenarios, load_scenario
from procan_ros.servo_model import angles_to_pulses
from procan_ros.world_sim import CameraModel, ZeroGWorld

LOOK = np.array([0.0, 2.6, 2.6, 0.0, -0.9, 0.0])


@pytest.fixture
def world():
    w = ZeroGWorld(load_scenario("exp2_1"))
    yield w
    w.close()


def test_study_scenarios_ship_and_load():
    assert {"exp1", "exp2", "exp2_1", "exp3", "exp4", "exp5", "exp5_1"} <= set(list_scenarios())
    exp4 = load_scenario("exp4")
    np.testing.assert_allclose(exp4.target_position, [0.367, -0.248, 0.423])
    yaw = 2 * np.arctan2(exp4.target_quaternion[2], exp4.target_quaternion[3])
    assert yaw == pytest.approx(np.radians(45))
    assert load_scenario("exp1").base_mass == pytest.approx(1.874)
    assert load_scenario("exp3").initial_joints[0] == pytest.approx(3.14)


@pytest.mark.parametrize("text, match", [
    ("target: {position_m: [0.3, 0, 0.4]\n", "malformed YAML"),
    ("target: {position_m: [0.3, 0, .nan]}\nbase_mass: heavy\n", "NaN"),
    ("target: {position_m: [0.3, 0, 0.4]}\nbase_mass: -3\n", "base_mass"),
    ("target: {position_m: [0.3, 0, 0.4]}\nbase_mass: medium\n", "preset 'medium'"),
    ("target: {position_m: [0.3, 0]}\nbase_mass: heavy\n", "position_m"),
    ("target: {position_m: [0.3, 0, 0.4]}\nbase_mass: heavy\nsensors: {laser: {dropout_prob: 2}}\n", "dropout_prob"),
    ("target: {position_m: [0.3, 0, 0.4]}\nbase_mass: heavy\nsensors: {lazer: {}}\n", "lazer"),
    ("target: {position_m: [0.3, 0, 0.4]}\nbase_mass: heavy\ntime_limit_s: 0\n", "time_limit_s"),
    ("target: {position_m: [0.3, 0, 0.4]}\nbase_mass: heavy\nsensors: {laser: {min_range_m: 3.0}}\n",
     "min_range_m"),
    ("target: {position_m: [0.3, 0, 0.4]}\nbase_mass: heavy\nsensors: {camera: {width: 853.5}}\n",
     "whole number"),
])
def test_bad_scenarios_are_named(tmp_path, text, match):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_scenario(str(path))
    with pytest.raises(ConfigError, match="unknown scenario"):
        load_scenario("exp9")


def test_intrinsics_from_the_diagonal_fov():
    cam = CameraModel.from_diagonal_fov(853, 480, 90.0)
    assert cam.fx == pytest.approx(np.hypot(853, 480) / 2)
    assert cam.vertical_fov_deg == pytest.approx(52.25, abs=0.01)


def test_servo_plant_moves_the_joints_and_the_base_reacts(world):
    world.set_pulses(angles_to_pulses(world.servo, LOOK))
    for _ in range(100):
        world.advance(0.02)  # momentum is sampled once per advance, as the node does per period
    s = world.state()
    assert np.abs(s.joint_position - LOOK).max() < 0.02
    assert np.linalg.norm(s.base_position) > 1e-4  # the free base moved
    ratio = world.momentum_drift_ratio()
    assert world.arm_momentum_peak[0] > 0.01 and ratio.max() < 0.02
    with pytest.raises(ValueError):
        world.set_pulses([1500.0] * 7)
    with pytest.raises(ValueError):
        world.set_pulses([float("nan")] * 8)


def _put_target_in_view(world, distance=0.30):
    world.set_pulses(angles_to_pulses(world.servo, LOOK))
    world.advance(1.5)
    pos, rot = world.camera_pose()
    centre = pos + distance * rot[:, 2]
    pybullet.resetBasePositionAndOrientation(world.target, centre.tolist(), [0, 0, 0, 1],
                                             physicsClientId=world.client)
    return pos, rot, centre


def test_camera_sees_the_cubesat_where_the_intrinsics_project_it(world):
    pos, rot, centre = _put_target_in_view(world)
    img = world.render()
    assert img.shape == (480, 853, 3)
    pybullet.resetBasePositionAndOrientation(world.target, [5, 5, 5], [0, 0, 0, 1],
                                             physicsClientId=world.client)
    empty = world.render()  # black space and the cage bars at the corners
    bright = np.abs(img.astype(int) - empty.astype(int)).max(axis=2) > 40  # what the CubeSat adds
    v, u = np.nonzero(bright)
    expected = world.camera.project(rot.T @ (centre - pos))
    # the CubeSat blob is centred where the pinhole model puts its centre (lit faces: within 25 px)
    assert abs(np.median(u) - expected[0]) < 25 and abs(np.median(v) - expected[1]) < 25
    # apparent size: a 0.1 m cube at 0.25-0.3 m spans ~160-200 px
    assert 120 < u.max() - u.min() < 260


def test_laser_measures_the_range_to_the_cubesat_face(world):
    pos, rot, centre = _put_target_in_view(world)
    world.scenario.world["laser"]["dropout_prob"] = 0.0
    lpos, lquat = world.robot.frame_pose("laser")
    axis = np.array(pybullet.getMatrixFromQuaternion(lquat)).reshape(3, 3)[:, 0]
    expected = (centre - lpos) @ axis - 0.05  # the near face, the laser being parallel to the view
    r = np.median([world.laser_range() for _ in range(20)])
    assert r == pytest.approx(expected, abs=0.005)
    pybullet.resetBasePositionAndOrientation(world.target, [5, 5, 5], [0, 0, 0, 1],
                                             physicsClientId=world.client)
    assert world.laser_range() == float("inf")


def test_closing_the_tool_captures_only_at_the_tcp(world):
    far = world.command_tool(True)
    assert not far.captured and not world.captured and far.distance_m > 0.2
    again = world.command_tool(True)  # closing an empty closed tool again is a new attempt
    assert again is not None and not again.captured and len(world.capture_attempts) == 2
    world.command_tool(False)
    tcp = world.tcp_position()
    tilted = pybullet.getQuaternionFromEuler([0.3, 0.5, 0.7])  # its corners reach into the net panels
    pybullet.resetBasePositionAndOrientation(world.target, (tcp + [0.01, 0, 0]).tolist(), tilted,
                                             physicsClientId=world.client)
    pybullet.resetBaseVelocity(world.target, [0, 0, 0], [0, 0, 0], physicsClientId=world.client)
    near = world.command_tool(True)
    assert near.captured and world.captured
    assert world.command_tool(True) is None  # already holding it

    def relative():
        l6p, l6q = world.robot.frame_pose("link6")
        tp, tq = world.target_pose()
        inv = pybullet.invertTransform(l6p.tolist(), l6q.tolist())
        return pybullet.multiplyTransforms(*inv, tp.tolist(), tq.tolist())

    rel0 = relative()
    world.set_pulses(angles_to_pulses(world.servo, world.scenario.initial_joints + [0.3, 0, 0, 0, 0, 0]))
    for _ in range(50):
        world.advance(0.02)
    rel1 = relative()
    # the CubeSat moves rigidly with the tool: position within 1 mm, attitude within 0.01 rad
    assert np.linalg.norm(np.subtract(rel1[0], rel0[0])) < 1e-3
    dq = pybullet.getDifferenceQuaternion(rel0[1], rel1[1])
    assert 2 * np.arccos(min(1.0, abs(dq[3]))) < 0.01
    world.command_tool(False)
    assert not world.captured


def test_a_tool_that_hits_the_cubesat_pushes_it_away_and_counts_it(world):
    tcp = world.tcp_position()
    # the CubeSat above the cage (the tool points along +y in `stowed`), drifting down onto its bars
    pybullet.resetBasePositionAndOrientation(world.target, (tcp + [0.0, 0.0, 0.16]).tolist(), [0, 0, 0, 1],
                                             physicsClientId=world.client)
    pybullet.resetBaseVelocity(world.target, [0, 0, -0.1], [0, 0, 0], physicsClientId=world.client)
    for _ in range(75):
        world.advance(0.02)
    assert world.collision_events >= 1
    vel = pybullet.getBaseVelocity(world.target, physicsClientId=world.client)[0]
    assert vel[2] > -0.05  # the contact stopped or reversed it
