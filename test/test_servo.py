"""Servo calibration, plant, power model and the servo driver core (ROS-free), and the
``servo_driver`` node's start-up in this process (this session's isolated ROS environment)."""
import numpy as np
import pytest

from procan_ros.robot_config import load_robot_config
from procan_ros.servo_driver_core import ServoDriverCore
from procan_ros.servo_model import (EnergyMeter, angles_to_pulses, battery_current, load_servo_config,
                                    pulses_to_angles, servo_currents, servo_plant)

SERVO = load_servo_config()
ROBOT = load_robot_config()


def test_pulse_calibration_and_pca9685_quantisation():
    assert SERVO.n_channels == 8
    assert SERVO.pwm_step_us == pytest.approx(20000 / 4096)
    angles = np.array([0.0, 1.0, -1.0, np.pi, -np.pi, 0.3])
    pulses = angles_to_pulses(SERVO, angles)
    # paired servos of J1 and J2 get the same pulse
    assert pulses[0] == pulses[1] and pulses[2] == pulses[3]
    assert np.all(pulses >= 500) and np.all(pulses <= 2500)
    assert np.allclose(pulses / SERVO.pwm_step_us, np.round(pulses / SERVO.pwm_step_us))
    back = pulses_to_angles(SERVO, pulses)[[0, 2, 4, 5, 6, 7]]
    count = SERVO.pwm_step_us / SERVO.us_per_rad  # one PWM count: 15.3 mrad
    interior = np.abs(angles) < 3.0
    assert np.abs(back - angles)[interior].max() <= 0.5 * count + 1e-12  # nearest count
    assert np.abs(back - angles).max() <= count  # at ±π: the last count inside 500..2500 µs


def test_plant_drives_towards_the_pulse_and_weakens_with_speed():
    pulses = angles_to_pulses(SERVO, np.array([0.5, 0, 0, 0, 0, -0.5]))
    cmd = servo_plant(SERVO, pulses, np.zeros(6), np.zeros(6))
    assert cmd.target_velocity[0] > 0 and cmd.target_velocity[5] < 0
    assert cmd.target_velocity[0] == pytest.approx(4.76)  # TD-8135MG no-load speed bounds the pair
    assert cmd.max_torque[0] == pytest.approx(3.43 + 1.088)  # J1: both servos at stall
    assert cmd.max_torque[4] == pytest.approx(0.216)
    fast = servo_plant(SERVO, pulses, np.zeros(6), np.full(6, 3.0))
    assert fast.max_torque[0] < cmd.max_torque[0]
    hold = servo_plant(SERVO, angles_to_pulses(SERVO, np.zeros(6)), np.zeros(6), np.zeros(6))
    assert np.all(hold.target_velocity == 0)


def test_power_model():
    idle = servo_currents(SERVO, np.zeros(6), np.zeros(6))
    assert idle == pytest.approx(np.full(8, 0.010))
    stall = servo_currents(SERVO, np.array([4.518, 0, 0, 0, 0, 0]), np.zeros(6))
    # the J1 pair shares the torque in proportion to stall torque: both near stall current
    assert stall[0] == pytest.approx(3.0, rel=0.01) and stall[1] == pytest.approx(2.5, rel=0.01)
    i_pack = battery_current(SERVO, idle)
    assert i_pack == pytest.approx((6.0 * 0.08 / 0.9 + 3.0) / 7.4)
    meter = EnergyMeter(7.4)
    meter.add(1.0, 3600.0)
    assert meter.charge_mah == pytest.approx(1000.0) and meter.energy_j == pytest.approx(7.4 * 3600)


def make_core(**kw):
    core = ServoDriverCore(ROBOT, SERVO, **kw)
    core.initialize(np.zeros(6))
    return core


def test_driver_integrates_rates_and_scales_to_the_speed_limit():
    core = make_core()
    core.command([0.1, 0, 0, 0, 0, 0], 0.0)
    core.command([0.1, 0, 0, 0, 0, 0], 0.02)
    assert core.targets[0] == pytest.approx(0.1 * 0.02 * 2)
    core.command([2.0, 0.5, 0, 0, 0, 0], 0.04)  # j1 at 3.4 ω: the vector is scaled uniformly
    step = core.targets - np.array([0.004, 0, 0, 0, 0, 0])
    assert step[0] / 0.02 == pytest.approx(0.581)
    assert step[1] / step[0] == pytest.approx(0.25)
    assert core.scaled == 1
    core.payload = True
    before = core.targets.copy()
    core.command([1.0, 0, 0, 0, 0, 0], 0.06)
    assert (core.targets - before)[0] / 0.02 == pytest.approx(0.25)  # ω40 with the payload


def test_driver_clamps_to_the_joint_range_and_rejects_bad_commands():
    core = make_core()
    for k in range(400):
        core.command([0.5, 0, 0, 0, 0, 0], 0.02 * (k + 1))
    assert core.targets[0] == pytest.approx(np.pi - 0.02)
    for bad in ([0.1] * 5, [0.1, 0, 0, float("nan"), 0, 0], [float("inf")] * 6):
        with pytest.raises(ValueError):
            core.command(bad, 9.0)
    assert core.rejected == 3


def test_a_start_pose_beyond_the_margin_is_kept_not_pulled_in():
    core = ServoDriverCore(ROBOT, SERVO)
    start = np.array([3.14, 2.6, 2.6, 1.5708, 0, 0])  # exp3: J1 beyond pi - 0.02
    core.initialize(start)
    core.command(np.zeros(6), 0.0)
    assert core.targets[0] == pytest.approx(3.14)  # zero rates: J1 does not move by itself
    core.command([0.1, 0, 0, 0, 0, 0], 0.02)       # outwards: not allowed further
    assert core.targets[0] == pytest.approx(3.14)
    core.command([-0.1, 0, 0, 0, 0, 0], 0.04)      # inwards: fine
    assert core.targets[0] < 3.14
    with pytest.raises(ValueError):
        ServoDriverCore(ROBOT, SERVO).initialize([0, 0, float("nan"), 0, 0, 0])
    with pytest.raises(ValueError):
        core.meter_power([0, 0, float("nan"), 0, 0, 0], np.zeros(6), 1.0)


def test_watchdog_holds_then_resumes_without_a_jump():
    core = make_core(watchdog_timeout=0.2)
    core.command([0.3, 0, 0, 0, 0, 0], 0.0)
    assert not core.watchdog(0.1)
    assert core.watchdog(0.25)           # trips once
    assert not core.watchdog(0.5)
    held = core.targets.copy()
    core.command([0.3, 0, 0, 0, 0, 0], 5.0)  # after a hold: one nominal period, not 5 s
    assert core.targets[0] - held[0] == pytest.approx(0.3 * 0.02)
    assert core.watchdog_trips == 1


def test_a_command_before_the_start_angles_is_applied_when_they_come():
    """servo_driver node, in this process (no spinning): a command can overtake the first
    /joint_states; it is kept and applied when the start angles arrive, so the first command of a
    lock-step run is not lost (the controller no longer repeats a command that was delivered)."""
    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, Header

    from procan_ros.nodes.node_runtime import stamp_from_seconds
    from procan_ros.nodes.servo_driver import ServoDriverNode
    from procan_ros.robot_config import JOINT_NAMES
    rclpy.init()
    try:
        node = ServoDriverNode()
        sent = []
        node._publish_pulses = lambda pulses: sent.append(list(pulses))
        node._on_command(Float64MultiArray(data=[0.0, 0.0, 0.0, 0.1, 0.0, 0.0]))
        assert sent == [] and not node.core.ready
        start = [0.0, 2.6, 2.6, 1.5708, 0.0, 0.0]
        node._on_joints(JointState(header=Header(stamp=stamp_from_seconds(0.0)), name=list(JOINT_NAMES),
                                   position=start, velocity=[0.0] * 6, effort=[0.0] * 6))
        assert len(sent) == 1 and node.core.accepted == 1
        node.destroy_node()
    finally:
        rclpy.shutdown()


def test_the_top_speed_fraction_keeps_100ms_means_within_omega():
    """Commands up to the controller's fastest (rmrc / approach ``speed_fraction`` of ω) through
    the driver's 15 mrad PWM counts and the world's servo plant: every 100 ms mean of j1-j4 (the
    run summary's ``joint_speed_max_100ms_rad_s``) stays within ω, at the cap and at the speeds
    below it (the counts per period, 0.67 at the cap, fall into other patterns there). At 0.95 ω
    j1/j2 reached 1.029 ω: a 100 ms window holds 3 or 4 counts."""
    from procan_ros.controller_config import load_controller_config
    from procan_ros.run_summary import windowed_rate
    from procan_ros.scenario import load_scenario
    from procan_ros.world_sim import ZeroGWorld
    cfg = load_controller_config()
    fraction = max(cfg.rmrc.speed_fraction, cfg.approach.speed_fraction)
    sc = load_scenario("exp2_1", ROBOT)
    period = float(sc.world["physics"]["control_period_s"])
    runs = [(j, sign, f) for j, sign in ((0, 1.0), (1, -1.0), (2, -1.0), (3, 1.0))
            for f in list(np.arange(0.5, fraction, 0.04)) + [fraction]]
    for j, sign, f in runs:
        world = ZeroGWorld(sc, ROBOT, SERVO)
        try:
            driver = ServoDriverCore(ROBOT, SERVO, command_period=period, fixed_period=True)
            state = world.state()
            driver.initialize(state.joint_position)
            rates = np.zeros(6)
            rates[j] = sign * f * ROBOT.velocity_limit[j]
            t, pos = [], []
            for _ in range(int(round(1.2 / period))):
                world.set_pulses(driver.command(rates, state.time))
                world.advance(period)
                state = world.state()
                t.append(state.time)
                pos.append(state.joint_position.copy())
        finally:
            world.close()
        t, pos = np.array(t), np.array(pos)
        rate, mid = windowed_rate(t, pos, 0.1)
        cruise = rate[mid > 0.4, j]
        assert cruise.mean() == pytest.approx(f * ROBOT.velocity_limit[j], rel=0.02)   # it ran
        assert cruise.max() <= ROBOT.velocity_limit[j], (j, f, cruise.max() / ROBOT.velocity_limit[j])
