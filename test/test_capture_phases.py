"""The hybrid capture state machine (procan_ros/capture_phases.py) without ROS or PyBullet.

The plant here is kinematic and free-floating: the commanded rates move the joints exactly and
the base follows the zero-momentum reaction −H_b⁻¹H_bm θ̇ (Pinocchio ``integrate``); the target
is a still point in ``world``. The physics (servos, contacts, the real capture) is covered by
test_closed_loop.py.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import least_squares

from procan_ros import dynamics as dyn
from procan_ros import rmrc
from procan_ros.capture_phases import (CaptureController, ControlInput, Phase, TargetEstimate,
                                       approach_axes, estimate_problem, fix_weight)
from procan_ros.controller_config import load_controller_config
from procan_ros.motion_planner import LEG_TOO_FAST, BackgroundPlanner, MotionPlanner, Plan
from procan_ros.reach_bound import ReachBound
from procan_ros.robot_config import load_robot_config

ROBOT = load_robot_config()
CFG = load_controller_config()
HEAVY = ROBOT.base_mass("heavy")
# reach bound of the heavy base (test_reach_bound.py computes it; fixed here to keep this fast)
REACH = ReachBound(0.0, 0.668, np.zeros(6), np.zeros(6), HEAVY)
STOWED = ROBOT.pose("stowed")
TARGET = np.array([0.3, 0.0, 0.4])           # exp2_1, world
DT = CFG.control_period_s


class KinematicPlant:
    """Free-floating kinematics driven by joint rates; the capture closes like the world's."""

    def __init__(self, controller: CaptureController, joints, target=TARGET):
        self.c = controller
        self.q = dyn.configuration(joints=joints)
        self.qd = np.zeros(6)
        self.t = 0.0
        self.target = np.asarray(target, float)
        self.captured = False
        self.grasps = True            # False: a tool that never reports a capture
        self.closes = 0

    def estimate(self, visible=True, stamp=None, position=None) -> TargetEstimate | None:
        if not visible:
            return None
        rot = pin.Quaternion(self.q[3:7]).toRotationMatrix()
        p = rot.T @ (self.target - self.q[:3]) if position is None else position
        return TargetEstimate(p, np.eye(3) * 1e-6, self.t if stamp is None else stamp, True)

    def input(self, est, hold=False) -> ControlInput:
        """The cycle input of this state with the estimate ``est`` (``hold``: the joint rates
        read 0, the arm at rest)."""
        return ControlInput(self.t, self.q[7:].copy(), np.zeros(6) if hold else self.qd.copy(),
                            self.q[:3].copy(), self.q[3:7].copy(), est, self.captured)

    def step(self, est="auto"):
        est = self.estimate() if isinstance(est, str) else est
        out = self.c.step(self.input(est))
        if out.tool_close and not self.captured:
            tcp, _ = rmrc.tcp_pose(self.c.model, self.c.data, self.q)
            self.closes += 1
            if self.grasps and np.linalg.norm(tcp - self.target) <= 0.03:
                self.captured = True
        model = self.c.motion_planner.payload_model if self.captured else self.c.model
        data = self.c.motion_planner.payload_data if self.captured else self.c.data
        vb = rmrc.base_rate_map(model, data, self.q) @ out.rates
        self.q = pin.integrate(model, self.q, np.concatenate([vb, out.rates]) * DT)
        if self.captured:  # the held cube rides with the TCP
            self.target = rmrc.tcp_pose(self.c.model, self.c.data, self.q)[0]
        self.qd = out.rates
        self.t += DT
        return out


@pytest.fixture(scope="module")
def controller():
    return CaptureController(ROBOT, CFG, HEAVY, reach=REACH)


def fresh(controller):
    controller.reset()
    return controller


def test_scan_sweeps_the_wrist_first_until_the_target_is_seen(controller):
    plant = KinematicPlant(fresh(controller), STOWED)
    for _ in range(25):
        out = plant.step(est=None)
        assert out.phase == "SCAN" and not out.tool_close
        assert np.all(out.rates[[0, 1, 2, 5]] == 0.0)
        assert np.all(np.abs(out.rates) <= ROBOT.velocity_limit + 1e-12)
    assert np.abs(out.rates[3:5]).max() > 0.1
    out = plant.step()
    assert out.phase == "APPROACH", out.reason
    assert "approach along" in out.reason
    plan = controller.plan
    assert plan is not None and plan.clearance >= CFG.approach.clearance_m
    # the cage comes in square to the cube: tool x along the (tilted) face normal
    largest = max((CFG.approach.max_tilt_rad,) + CFG.approach.extra_tilts_rad + CFG.approach.fallback_tilts_rad)
    assert np.degrees(rmrc.axis_angle_error(plan.direction, [0, 0, 1])) <= np.degrees(largest) + 1e-6


def test_first_scan_rises_to_the_look_out_a_rescan_sweeps_only_the_wrist(controller):
    """No target: after the front sweep the first scan raises the arm to the look-out fold
    (scan.waypoints: j2 3.0, j3 1.4); a scan after a lost track backs off from the last fix
    until that is blocked (here a joint limit at 0.21 m), then holds j1-j3 and j6 where they are
    and sweeps j4/j5 (scan.rescan_waypoints)."""
    plant = KinematicPlant(fresh(controller), STOWED)
    lowest_j3 = np.inf
    for _ in range(int(9.0 / DT)):
        out = plant.step(est=None)
        assert out.phase == "SCAN"
        lowest_j3 = min(lowest_j3, plant.q[7 + 2])
    assert lowest_j3 < 1.5 and abs(plant.q[7 + 1] - 3.0) < 0.05
    plant, out = _into_servo(controller)
    frozen_stamp = plant.t
    sweeping = 0
    for _ in range(int((CFG.estimate.lost_after_s + 8.0) / DT)):
        out = plant.step(est=plant.estimate(stamp=frozen_stamp))
        if out.phase == "SCAN" and "scan_waypoint" in out.info:
            sweeping += 1
            if sweeping > 25:           # the back-off's rates have ramped down (the limiter)
                assert np.all(np.abs(out.rates[[0, 1, 2, 5]]) < 1e-9), out.rates
    assert sweeping > 25 and np.abs(out.rates[3:5]).max() > 0.05


def test_a_plan_arrives_at_its_pre_capture_pose_once_the_base_has_moved(controller):
    """exp4's yawed cube seen from the look-out (the base pitched 0.26 rad): where the pre-capture
    pose cannot be re-solved for the predicted base pose the candidate is rejected. It used to keep
    the stale pose: the harness's run reached the plan's joints 17 cm off, and lost the track."""
    from scipy.spatial.transform import Rotation
    c = fresh(controller)
    c.target_axes = Rotation.from_euler("z", 45, degrees=True).as_matrix()
    base_q = Rotation.from_euler("xyz", [-0.008, 0.259, 0.024]).as_quat()
    inp = ControlInput(10.0, np.array([0.0, 2.997, 1.414, 2.491, 2.169, -0.006]), np.zeros(6),
                       np.zeros(3), base_q, None, False)
    target = np.array([0.342, -0.238, 0.418])
    plan = c.make_plan(target, inp)
    if plan is not None:
        q0 = dyn.configuration(np.zeros(3), base_q, inp.joint_position)
        qf, _, _, _ = c.motion_planner.simulate_path(q0, plan.via + [plan.pre_joints], ROBOT.velocity_limit)
        pre = target - plan.standoff * plan.direction
        assert np.linalg.norm(rmrc.tcp_pose(c.model, c.data, qf)[0] - pre) < 0.02, plan.label
    else:
        assert c.plan_rejections.get("pre-capture pose out of reach once the base has recoiled", 0) > 0


def test_a_longer_standoff_is_planned_only_where_nothing_clears_at_the_first(controller):
    """approach.standoff_m (14 cm: the servo's straight last leg is shorter and turns the base
    less), then approach.fallback_standoffs_m (16 cm) only when no plan is feasible at 14 cm: from
    exp2_1's earliest find pose (the ground-truth stand-in sees it at 1.84 s, the wrist still
    sweeping to the front) every 14 cm path clips the cube. From the graph's find pose (the whole
    view, 2.5 s) the 14 cm plan is feasible and is taken. The tilt levels are held at 8-16° (20°
    fallback), towards the line of sight, here: the shipped levels up to 32° find a 14 cm plan
    from the early pose too (25°)."""
    early = ControlInput(1.84, np.array([0.0, 2.6, 2.6, 0.499, -0.611, 0.003]), np.zeros(6),
                         np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), None, False)
    # (and the 1 cm clearance these poses were measured with: at the shipped 1.5 cm the later
    # pose's 14 cm paths at these levels clip too)
    cfg = replace(CFG, approach=replace(CFG.approach, extra_tilts_rad=(0.21, 0.28), fallback_tilts_rad=(0.35,),
                                        lean_azimuths_rad=(0.0,), clearance_m=0.010))
    c = CaptureController(ROBOT, cfg, HEAVY, reach=REACH)
    plan = c.make_plan(TARGET, early)
    assert plan is not None and plan.standoff == pytest.approx(0.16), plan and plan.label
    assert "16 cm standoff" in plan.label
    only_first = replace(cfg, approach=replace(cfg.approach, fallback_standoffs_m=()))
    c = CaptureController(ROBOT, only_first, HEAVY, reach=REACH)
    assert c.make_plan(TARGET, early) is None
    assert c.plan_rejections.get("path clips the cube", 0) > 0
    later = replace(early, time=2.5, joint_position=np.array([0.0, 2.6, 2.6, 0.3, -0.72, 0.003]))
    plan = CaptureController(ROBOT, cfg, HEAVY, reach=REACH).make_plan(TARGET, later)
    assert plan is not None and plan.standoff == pytest.approx(CFG.approach.standoff_m), plan and plan.label
    # with the shipped levels the early pose plans at 14 cm, leaning further
    plan = fresh(controller).make_plan(TARGET, early)
    assert plan is not None and plan.standoff == pytest.approx(CFG.approach.standoff_m), plan and plan.label


def test_a_long_transit_keeps_the_fallback_standoff(controller):
    """approach.standoff_max_transit_s: exp3's plans from its find pose (J1 at 3.0 rad, the cube
    above and behind the base) all turn J1 by ~3.3 rad, a transit of 6.7 s or more; at the 14 cm
    standoff the whole graph's run touched the cube on arrival. They keep 16 cm; allowed any
    transit, the same find pose plans at 14 cm."""
    found = ControlInput(2.24, np.array([3.005, 2.596, 2.487, 0.249, -0.749, 0.003]), np.zeros(6),
                         np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), None, False)
    target = np.array([-0.1, -0.003, 0.401])
    # the leans towards the line of sight only: a lean aside finds a short transit there (below)
    # (and the 1 cm clearance this find pose was measured with: at the shipped 1.5 cm no plan
    # leaning towards the line of sight clears the cube from here)
    toward = replace(CFG, approach=replace(CFG.approach, lean_azimuths_rad=(0.0,), clearance_m=0.010))
    c = CaptureController(ROBOT, toward, HEAVY, reach=REACH)
    plan = c.make_plan(target, found)
    assert plan is not None and plan.standoff == pytest.approx(0.16), plan and plan.label
    assert plan.duration > CFG.approach.standoff_max_transit_s
    assert c.plan_rejections.get("transit too long for the first standoff", 0) > 0
    anyway = replace(toward, approach=replace(toward.approach, standoff_max_transit_s=60.0))
    plan = CaptureController(ROBOT, anyway, HEAVY, reach=REACH).make_plan(target, found)
    assert plan is not None and plan.standoff == pytest.approx(CFG.approach.standoff_m), plan and plan.label


# exp3's find pose and fix in the whole graph (lock-step, 2.18 s)
EXP3_FOUND = ControlInput(2.18, np.array([3.0864, 2.6, 2.6, 0.2967, -0.7797, 0.0031]), np.zeros(6),
                          np.array([0.0007, -0.0006, -0.0002]), np.array([0.0089, 0.0067, 0.0044, 0.9999]),
                          None, False)
EXP3_TARGET = np.array([-0.102, -0.0006, 0.4039])


def test_a_lean_aside_of_the_line_of_sight_keeps_exp3s_arm_behind_the_base(controller):
    """approach.lean_azimuths_rad: from exp3's find pose (J1 at 3.0 rad, the cube above and behind
    the base) the leans towards the line of sight all need J1 turned ~3.3 rad (a 6.8 s transit,
    0.92 rad predicted); the face normal leant 32° at 40° aside of it keeps J1 near π (3.4 s,
    0.40 rad). In the whole graph exp3 went from 13.1 s / 0.69 rad to 9.1 s / 0.38."""
    plan = fresh(controller).make_plan(EXP3_TARGET, EXP3_FOUND)
    assert plan is not None and "aside" in plan.label, plan and plan.label
    assert abs(plan.capture_joints[0]) > 2.5 and plan.duration < CFG.approach.standoff_max_transit_s
    toward = replace(CFG, approach=replace(CFG.approach, lean_azimuths_rad=(0.0,)))
    plan_toward = CaptureController(ROBOT, toward, HEAVY, reach=REACH).make_plan(EXP3_TARGET, EXP3_FOUND)
    assert abs(plan_toward.capture_joints[0]) < 1.0
    assert plan.predicted_rotation < plan_toward.predicted_rotation - 0.3
    assert plan.duration < plan_toward.duration - 3.0


def test_the_servo_checks_the_cage_further_out_for_a_leant_cube(controller):
    """servo.clear_depth_m holds for a cube met face-on; leant, the cube reaches further along the
    approach direction (a corner leant 32° and 40° aside: ~2.5 cm), and the servo's clearance
    checks start that much further out (exp5_1's plan touched the cube at 13 cm without it)."""
    c = fresh(controller)
    n = np.array([1.0, 0.0, 0.0])
    c.plan = Plan(n, np.eye(3), "face on", STOWED, STOWED, 0.0, 0.0, standoff=0.14)
    assert c._clear_depth() == pytest.approx(CFG.servo.clear_depth_m)
    leant = pin.exp3(np.array([0.0, 0.0, 1.0]) * 0.56) @ n
    leant = pin.exp3(n * 0.7) @ leant
    c.plan = replace(c.plan, direction=leant)
    extent = ROBOT.cubesat_edge / 2 * np.sum(np.abs(leant))
    assert c._clear_depth() == pytest.approx(CFG.servo.clear_depth_m + extent - ROBOT.cubesat_edge / 2)
    assert c._clear_depth() > CFG.servo.clear_depth_m + 0.02


def test_full_cycle_kinematic_to_done(controller):
    """SCAN → APPROACH → SERVO → CAPTURE → RETRACT → DONE on the kinematic plant."""
    plant = KinematicPlant(fresh(controller), STOWED)
    phases = []
    prev = np.zeros(6)
    max_step = np.asarray(CFG.max_joint_acceleration_rad_s2) * DT
    for _ in range(int(60 / DT)):
        out = plant.step(est=plant.estimate(visible=plant.t > 0.5))
        if not phases or phases[-1] != out.phase:
            phases.append(out.phase)
        limit = ROBOT.velocity_limit_payload if plant.captured else ROBOT.velocity_limit
        assert np.all(np.abs(out.rates) <= limit + 1e-9)
        assert np.all(np.abs(out.rates - prev) <= max_step + 1e-9)     # never a jump
        prev = out.rates
        if out.phase in ("DONE", "ABORT"):
            break
    assert out.phase == "DONE", (phases, out.reason)
    assert phases[:3] == ["SCAN", "APPROACH", "SERVO"] and "RETRACT" in phases
    assert plant.captured and plant.closes >= 1
    goal = controller.retract_goal
    assert np.max(np.abs(plant.q[7:] - goal)) < CFG.retract.tolerance_rad + 1e-6
    np.testing.assert_allclose(goal[1:3], STOWED[1:3])      # the stowed fold of shoulder and elbow
    name, keep, rotation, _ = controller.motion_planner.retract_prediction
    free = [j for j in range(6) if j not in keep]
    np.testing.assert_allclose(goal[free], STOWED[free])
    assert keep in CFG.retract.keep_joint_options


def test_retraction_keeps_the_wrist_when_that_turns_the_base_less(controller):
    """exp2_1's capture pose: turning the wrist to `stowed` swings the 2 kg payload and turns the
    base far more than folding j2/j3 with the wrist kept; the held cube stays clear of the robot."""
    c = fresh(controller)
    q = dyn.configuration(joints=[0.25, 1.63, 1.60, -0.21, -1.34, 0.05])
    vias, goal = c.motion_planner.plan_retract(q, c.retract_pose)
    name, keep, rotation, _ = c.motion_planner.retract_prediction
    assert keep == (0, 3, 4, 5)
    np.testing.assert_allclose(goal, [0.25, STOWED[1], STOWED[2], -0.21, -1.34, 0.05])
    stowed_goal = STOWED.copy()
    stowed_goal[0] = 0.25
    _, rot_stowed, _, _ = c.motion_planner.simulate_path(q, [stowed_goal], ROBOT.velocity_limit_payload, payload=True)
    assert rotation < rot_stowed - 0.1
    _, _, clear, _ = c.motion_planner.simulate_path(q, vias + [goal], ROBOT.velocity_limit_payload, payload=True,
                                     held_clearance=True)
    assert clear >= CFG.approach.clearance_m


def _into_servo(controller):
    plant = KinematicPlant(fresh(controller), STOWED)
    for _ in range(int(30 / DT)):
        out = plant.step()
        if out.phase == "SERVO":
            return plant, out
    raise AssertionError(f"never reached SERVO: {out.phase} {out.reason}")


def _ramp_profile(controller):
    """(largest depth lag (m) of the TCP behind the servo's depth reference, the reference's mean
    rate (m/s)) while it ramps from 3 cm below the standoff to 3 cm."""
    plant, out = _into_servo(controller)
    points = []
    for _ in range(int(8.0 / DT)):
        out = plant.step()
        if out.phase != "SERVO":
            break
        d_ref = out.info.get("d_ref_m")
        if d_ref is not None and 0.03 < d_ref < CFG.approach.standoff_m - 0.03:
            points.append((plant.t, d_ref, out.info["depth_m"] - d_ref))
    assert len(points) > 1, out.reason
    (t0, d0, _), (t1, d1, _) = points[0], points[-1]
    return max(p[2] for p in points), (d0 - d1) / (t1 - t0)


def _ramp_lag(controller):
    """Largest depth lag (m) of the TCP behind the servo's depth reference while it ramps."""
    return _ramp_profile(controller)[0]


def _laser_angle(c, q, target):
    """Angle (rad) between the laser's beam and the line from the laser to ``target``."""
    pose = dyn.frame_pose(c.model, c.data, q, "laser")
    return rmrc.axis_angle_error(pose.rotation[:, 0], target - pose.translation)


def test_a_track_that_does_not_settle_turns_the_laser_onto_it(controller):
    """An estimate that stays uncertain (σ twice approach.plan_max_std_m): the arm holds for
    scan.settle_look_after_s, then only the wrist (j4-j6) moves, turning the laser's beam onto
    the fix so that the laser can range the cube (exp2: found with the beam off the cube)."""
    c = fresh(controller)
    plant = KinematicPlant(c, STOWED)
    wide = np.eye(3) * (2 * CFG.approach.plan_max_std_m) ** 2
    start = _laser_angle(c, plant.q, TARGET)
    outs = []
    while plant.t < CFG.scan.settle_timeout_s - 0.1:
        e = plant.estimate()
        outs.append((plant.t, plant.step(est=TargetEstimate(e.position, wide, e.stamp, True))))
    assert all(o.phase == "SCAN" and "settling" in o.reason for _, o in outs)
    assert all(np.all(o.rates == 0.0) for t, o in outs if t < CFG.scan.settle_look_after_s - DT)
    assert all(np.all(o.rates[:3] == 0.0) for _, o in outs)
    end = _laser_angle(c, plant.q, TARGET)
    assert start > 0.5 and end < start - 0.4, (start, end)
    off = replace(CFG, scan=replace(CFG.scan, settle_look_gain=0.0))
    held = KinematicPlant(CaptureController(ROBOT, off, HEAVY, reach=REACH), STOWED)
    for _ in range(len(outs)):
        e = held.estimate()
        assert np.all(held.step(est=TargetEstimate(e.position, wide, e.stamp, True)).rates == 0.0)


def _look_from(c, joints, target):
    """Run the settling look (an estimate at twice approach.plan_max_std_m) from ``joints`` with the
    cube at ``target`` for the whole settle: the clearances (m) from the start and the largest
    joint rate commanded (rad/s)."""
    plant = KinematicPlant(c, joints, target=target)
    wide = np.eye(3) * (2 * CFG.approach.plan_max_std_m) ** 2
    clear, moved = [c.clearance(plant.q, target)], 0.0
    while plant.t < CFG.scan.settle_timeout_s - 0.1:
        e = plant.estimate()
        out = plant.step(est=TargetEstimate(e.position, wide, e.stamp, True))
        assert out.phase == "SCAN" and np.all(out.rates[:3] == 0.0)
        moved = max(moved, float(np.abs(out.rates).max()))
        clear.append(c.clearance(plant.q, target))
    return plant, clear, moved


def test_a_look_from_too_close_turns_the_cage_only_away_from_the_cube(controller):
    """Where the robot is within approach.clearance_m of the cube already, the look's turn is
    taken only where it ends further from the cube. The light base's look-out, the cube 3.6 mm
    from the cage (exp1, world seed 3, the body mask, at 10.7 s: its fix in base_link, here 1.4 cm
    further out; 0.8 cm clear there, the look blocked, one still view for the whole settle, the
    plan on its unsettled estimate infeasible): the wrist turns, the clearance never falls while
    closer than approach.clearance_m, and the beam comes onto the fix. The stowed fold with a cube
    1.1 cm before the cage, where the look's turn would take the cage closer: it holds."""
    light = CaptureController(ROBOT, CFG, ROBOT.base_mass("light"), reach=REACH)
    joints = [0.0, 3.0065, 0.497, -0.8223, 1.7242, 0.0028]
    target = np.array([-0.0198, -0.0397, 0.345])
    angle = _laser_angle(light, dyn.configuration(joints=joints), target)
    plant, clear, moved = _look_from(light, joints, target)
    assert 0.0 < clear[0] < CFG.approach.clearance_m
    assert moved > 0.1
    assert all(b >= a - 1e-9 for a, b in zip(clear, clear[1:]) if a < CFG.approach.clearance_m), clear
    assert clear[-1] >= CFG.approach.clearance_m
    assert _laser_angle(light, plant.q, target) < angle - 0.1
    _, clear, moved = _look_from(fresh(controller), STOWED, np.array([0.235, 0.2, 0.2]))
    assert 0.0 < clear[0] < CFG.approach.clearance_m
    assert moved == 0.0 and min(clear) >= clear[0] - 1e-6, (moved, min(clear), clear[0])


def test_the_look_does_not_turn_the_cage_into_a_cube_close_by(controller):
    """A cube close in front of the stowed cage ([0.3, 0.2, 0.2]): the look at the unsettled track
    turns the wrist, but stops while the robot is still approach.clearance_m from the cube (the
    unguarded look went 1.3 cm into it)."""
    _, clear, moved = _look_from(fresh(controller), STOWED, np.array([0.3, 0.2, 0.2]))
    assert moved > 0.1
    assert min(clear) >= CFG.approach.clearance_m, min(clear)


def test_servo_fits_the_cage_to_the_cubes_current_attitude(controller):
    """The cube's attitude estimate turns 12° about the approach axis after the plan (exp5_1's
    first estimate was 10° off): the servo rolls the cage with it, so that the cube's silhouette
    stays inside the cage; the plan's own roll would leave it bigger."""
    plant, out = _into_servo(controller)
    a = controller.plan.direction
    turned = pin.exp3(a * np.radians(12.0)) @ controller.target_axes
    controller.target_axes = turned

    def silhouette(rot):
        return ROBOT.cubesat_edge / 2 * np.max(np.abs(rot[:, 1:].T @ turned).sum(axis=1))
    for _ in range(int(1.0 / DT)):
        out = plant.step()
    assert out.phase == "SERVO", out.reason
    _, rot = rmrc.tcp_pose(controller.model, controller.data, plant.q)
    fit = ROBOT.tool_cage["inner_width_m"] / 2 - CFG.approach.fit_margin_m
    assert silhouette(rot) <= fit + 0.001
    assert silhouette(controller.plan.rotation) > silhouette(rot) + 0.003


def _servo_depths(cfg, seconds=6.0):
    """Least depth reference (m) the servo reaches from a fresh SERVO entry in ``seconds``."""
    c = CaptureController(ROBOT, cfg, HEAVY, reach=REACH)
    plant, out = _into_servo(c)
    least = np.inf
    for _ in range(int(seconds / DT)):
        out = plant.step()
        if out.phase not in ("SERVO", "CAPTURE"):
            break
        least = min(least, out.info.get("d_ref_m", least))
    return least, out


def test_the_servo_advances_only_while_the_cage_clears_the_cube():
    """servo.advance_clearance_m: with the cube inside the clear depth the depth reference only
    advances while the robot keeps that far from the cube (here the fit leaves it 5-9 mm): at the
    default the servo reaches the capture; asking for 2 cm it stops short of the cube."""
    least, out = _servo_depths(CFG)
    assert least == 0.0, out.reason
    strict = replace(CFG, servo=replace(CFG.servo, advance_clearance_m=0.02, retreat_clearance_m=0.0))
    least, out = _servo_depths(strict)
    assert least > CFG.approach.standoff_m - CFG.servo.clear_depth_m, (least, out.reason)


def test_servo_feeds_the_depth_ramp_forward():
    """With the ramp's rate fed forward (servo.depth_feedforward) the TCP keeps up with the depth
    reference; a PID alone trails it by about advance_speed / kp (5 cm)."""
    lag = _ramp_lag(CaptureController(ROBOT, CFG, HEAVY, reach=REACH))
    no_ff = replace(CFG, servo=replace(CFG.servo, depth_feedforward=0.0))
    lag_pid = _ramp_lag(CaptureController(ROBOT, no_ff, HEAVY, reach=REACH))
    assert lag < 0.015 < 0.03 < lag_pid, (lag, lag_pid)


def test_the_depth_ramp_waits_for_a_speed_limited_arm():
    """An arm that cannot follow the ramp (the RMRC's rates scaled down to 0.2 ω; the plan's leg
    is feasible at 3 cm/s, the ramp starts from 6): the depth reference advances at the advance
    the RMRC realised the cycle before (servo.advance_min_scale of the nominal speed at least), so
    the TCP stays within 7 mm of it, the reference at 2.5 cm/s on average; at the full ramp
    speed (advance_min_scale 1) the reference runs 6.9 cm ahead, and the nominal speed times the
    realised share of the commanded advance settles 2.2 cm ahead (exp1 world seed 1: 2.5 cm
    ahead, the cube 8.6 mm off the tool axis, a panel on it)."""
    slow = replace(CFG, rmrc=replace(CFG.rmrc, speed_fraction=0.2))
    lag, rate = _ramp_profile(CaptureController(ROBOT, slow, HEAVY, reach=REACH))
    full = replace(slow, servo=replace(slow.servo, advance_min_scale=1.0))
    lag_full = _ramp_lag(CaptureController(ROBOT, full, HEAVY, reach=REACH))
    assert lag < 0.009 < 0.03 < lag_full, (lag, lag_full)
    # ... and it keeps up with the arm, above its floor (advance_min_scale × 6 cm/s = 1.5 cm/s),
    # where a wrong sign or axis of the realised advance would hold it: 2.5 cm/s
    floor = CFG.servo.advance_min_scale * CFG.servo.advance_speed_m_s
    assert rate > 1.3 * floor, (rate, floor)


class SpikyPlant(KinematicPlant):
    """The measured joint rates spike (j5 +0.3 rad/s, ~5 cm/s at the TCP) one cycle in eight, as
    the world's did at rest."""

    cycles = 0

    def step(self, est="auto"):
        self.cycles += 1
        if self.cycles % 8 == 0:        # only what the controller reads: step() then sets qd
            self.qd = self.qd + np.array([0, 0, 0, 0, 0.3, 0])
        return super().step(est)


class DitheredPlant(KinematicPlant):
    """The measured joint rates dither about the true ones, as the servos' PWM steps make them:
    j5 reads 0.3 rad/s more one cycle and 0.3 less the next (~5 cm/s at the TCP each way,
    nothing on average)."""

    cycles = 0

    def step(self, est="auto"):
        self.cycles += 1
        self.qd = self.qd + np.array([0, 0, 0, 0, 0.3 if self.cycles % 2 else -0.3, 0])
        return super().step(est)


def _time_to_close(cfg, plant_class=SpikyPlant):
    c = CaptureController(ROBOT, cfg, HEAVY, reach=REACH)
    plant = plant_class(c, STOWED)
    for _ in range(int(20 / DT)):
        out = plant.step()
        if out.phase == "CAPTURE":
            return plant.t
    return None


def test_a_one_cycle_spike_of_the_measured_speed_does_not_restart_the_dwell():
    """capture.velocity_filter_s low-passes the relative velocity: with it the tool closes;
    without it each spike restarts the 0.2 s dwell (8 cycles apart, the dwell is 10) and it never
    does."""
    assert _time_to_close(CFG) is not None
    unfiltered = replace(CFG, capture=replace(CFG.capture, velocity_filter_s=0.0))
    assert _time_to_close(unfiltered) is None


def test_a_zero_mean_dither_of_the_measured_rates_does_not_hold_the_capture_off():
    """The relative velocity is low-passed as a vector, then its norm taken: a dither of the
    measured rates that moves the TCP nowhere on average reads ~0.5 cm/s and the tool closes,
    as without it. (The filtered norm read ~5 cm/s here, above the 2 cm/s tolerance, and the
    tool never closed; in exp5_1's whole graph it held the dwell off ~1 s.)"""
    clean = _time_to_close(CFG, KinematicPlant)
    dithered = _time_to_close(CFG, DitheredPlant)
    assert clean is not None and dithered is not None
    assert dithered < clean + 0.5, (dithered, clean)


def test_stale_and_nan_estimates_hold_then_scan_never_jump(controller):
    plant, out = _into_servo(controller)
    for _ in range(10):
        out = plant.step()
    assert np.abs(out.rates).max() > 0.0
    frozen_stamp = plant.t
    max_step = np.asarray(CFG.max_joint_acceleration_rad_s2) * DT
    prev = out.rates
    # NaN estimates: ignored; the last good fix is still fresh for stale_after_s
    for _ in range(3):
        out = plant.step(est=TargetEstimate(np.array([np.nan, 0, 0]), np.eye(3), plant.t))
        assert out.info["estimate_problem"] == "NaN in estimate"
        assert np.all(np.abs(out.rates - prev) <= max_step + 1e-9)
        prev = out.rates
    # then only stale estimates: hold (rates ramp down to zero, no jump), later SCAN
    seen = []
    for _ in range(int((CFG.estimate.lost_after_s + 1.0) / DT)):
        out = plant.step(est=plant.estimate(stamp=frozen_stamp))
        assert np.all(np.abs(out.rates - prev) <= max_step + 1e-9)
        prev = out.rates
        seen.append((out.phase, out.reason))
    held = [r for p, r in seen if p == "SERVO" and r.startswith("holding")]
    assert held, seen[:5]
    assert seen[-1][0] == "SCAN" and "track lost" in seen[-1][1]
    # while holding, the command decays to zero
    idx = [i for i, (p, r) in enumerate(seen) if r.startswith("holding")]
    assert idx and max(abs(v) for v in controller.prev_rates) < 1.0


def test_scan_holds_still_while_a_new_track_settles(controller):
    """A first estimate with σ above approach.plan_max_std_m: hold still (the target stays in view)
    and plan once it is certain — or after settle_timeout_s anyway."""
    plant = KinematicPlant(fresh(controller), STOWED)
    sc = CFG.scan
    for _ in range(20):                                   # sweeping
        plant.step(est=None)
    wide = np.eye(3) * (2 * CFG.approach.plan_max_std_m) ** 2

    def rough():
        e = plant.estimate()
        return TargetEstimate(e.position, wide, e.stamp, True)
    outs = [plant.step(est=rough()) for _ in range(10)]
    assert all(o.phase == "SCAN" and "settling" in o.reason for o in outs)
    assert np.abs(outs[-1].rates).max() < np.abs(outs[0].rates).max()     # braking, no jump
    out = plant.step()                                    # σ 1 mm: plan now
    assert out.phase == "APPROACH", out.reason
    # never certain: plan after the timeout
    plant = KinematicPlant(fresh(controller), STOWED)
    t0 = plant.t
    out = plant.step(est=rough())
    while out.phase == "SCAN":
        out = plant.step(est=rough())
    assert out.phase == "APPROACH"
    assert plant.t - t0 == pytest.approx(sc.settle_timeout_s, abs=2 * DT)


def test_a_stray_estimate_is_held_back_until_it_persists(controller):
    plant, out = _into_servo(controller)
    fix = controller.target_world.copy()
    stray = plant.estimate()
    shifted = TargetEstimate(stray.position + np.array([0.0, 0.05, 0.0]), np.eye(3) * 0.005 ** 2,
                             stray.stamp, True)
    out = plant.step(est=shifted)
    assert "jumped 5.0 cm" in out.info["estimate_problem"]
    np.testing.assert_allclose(controller.target_world, fix, atol=1e-3)   # the fix stays
    out = plant.step()                                    # back to consistent estimates
    assert out.info["estimate_problem"] is None and controller.jump_since is None
    # a real move: the shifted estimates persist, and are taken after jump_confirm_s
    t0 = plant.t
    while True:
        e = plant.estimate()
        out = plant.step(est=TargetEstimate(e.position + np.array([0.0, 0.08, 0.0]), np.eye(3) * 1e-6,
                                            e.stamp, True))
        if out.info["estimate_problem"] is None:
            break
        assert plant.t - t0 < CFG.estimate.jump_confirm_s + 2 * DT
    assert plant.t - t0 >= CFG.estimate.jump_confirm_s - DT
    assert any("moved 8.0 cm: taken" in r for _, _, r in controller.events)


def test_a_long_transit_keeps_the_world_fix_of_a_still_target():
    """The camera looks away during the approach; a transit longer than predicted must not drop
    the fix (exp3: the track was lost and the scan restarted half-way)."""
    cfg = replace(CFG, approach=replace(CFG.approach, blind_s=0.3))
    c = CaptureController(ROBOT, cfg, HEAVY, reach=REACH)
    plant = KinematicPlant(c, STOWED)
    out = plant.step()
    while out.phase == "SCAN":
        out = plant.step()
    assert out.phase == "APPROACH"
    c.plan.duration = 0.5                          # the transit takes longer than predicted
    blind_until = plant.t + cfg.estimate.stale_after_s + cfg.approach.blind_s + c.plan.duration
    while out.phase == "APPROACH":
        out = plant.step(est=None)                 # nothing seen during the transit
        assert out.phase != "APPROACH" or not out.reason.startswith("holding"), out.reason
    # the transit ran to the pre-capture pose (later than blind_s after the last fix), where
    # SERVO takes over; only there does a target still unseen send it back to SCAN
    assert plant.t > blind_until
    assert [p for _, p, _ in c.events][:2] == ["APPROACH", "SERVO"], c.events


def _blind_arrival(cfg):
    """A controller and plant just arrived in SERVO from a transit during which nothing was
    seen (the fix older than ``estimate.lost_after_s``)."""
    c = CaptureController(ROBOT, cfg, HEAVY, reach=REACH)
    plant = KinematicPlant(c, STOWED)
    out = plant.step()
    while out.phase == "SCAN":
        out = plant.step()
    last_fix = plant.t
    while out.phase == "APPROACH":
        out = plant.step(est=None)                 # nothing seen during the transit
    assert out.phase == "SERVO", c.events
    assert plant.t - last_fix > cfg.estimate.lost_after_s   # the fix is older than the lost time
    return c, plant, out


def test_after_a_blind_transit_the_pre_capture_view_gets_its_chance_before_the_scan():
    """exp1, world seed 3: the arm reached the pre-capture pose with the fix 3.9 s old and went
    back to SCAN in the same cycle. Now SERVO holds there for ``estimate.lost_after_s`` from the
    arrival: a track seen again in that time is servoed on; one not seen then is scanned for."""
    cfg = replace(CFG, approach=replace(CFG.approach, blind_s=10.0))
    c, plant, out = _blind_arrival(cfg)
    arrived = plant.t
    while plant.t - arrived < cfg.estimate.lost_after_s - 2 * DT:
        out = plant.step(est=None)
        assert out.phase == "SERVO", (plant.t - arrived, c.events)
        assert np.allclose(out.rates, 0.0, atol=1e-9) or out.reason.startswith("holding"), out.reason
    out = plant.step()                             # seen again from the pre-capture pose
    assert out.phase == "SERVO" and not out.reason.startswith("holding"), out.reason
    for _ in range(20):
        out = plant.step()
    assert out.phase in ("SERVO", "CAPTURE", "RETRACT"), c.events
    assert "SCAN" not in [p for _, p, _ in c.events[1:]], c.events

    # not seen from there either: SCAN once lost_after_s has passed since the arrival
    c, plant, out = _blind_arrival(cfg)
    arrived = plant.t
    while out.phase == "SERVO":
        out = plant.step(est=None)
    assert out.phase == "SCAN"
    assert cfg.estimate.lost_after_s <= plant.t - arrived <= cfg.estimate.lost_after_s + 2 * DT


def test_tilt_levels_compared_by_score():
    """Every tilt level up to the last extra tilt is planned and the lowest score (duration +
    rotation_cost × predicted rotation) wins, so it is never worse than taking the first feasible
    level. For exp2_1 from the stowed fold the best lean (25°, nearly onto the line of sight, which
    the 15 cm cage fits) turns the base 0.11 rad predicted; held to the levels up to 16° (20°
    fallback) the plan turns it 0.35 rad."""
    inp = ControlInput(0.0, STOWED, np.zeros(6), np.zeros(3), np.array([0, 0, 0, 1.0]))
    ap = CFG.approach
    first = CaptureController(ROBOT, replace(CFG, approach=replace(
        ap, extra_tilts_rad=(), fallback_tilts_rad=ap.extra_tilts_rad + ap.fallback_tilts_rad)), HEAVY, reach=REACH)
    plan_first = first.make_plan(TARGET, inp)
    best = CaptureController(ROBOT, CFG, HEAVY, reach=REACH)
    plan_best = best.make_plan(TARGET, inp)
    assert plan_best.score <= plan_first.score + 1e-9
    assert rmrc.axis_angle_error(plan_best.direction, [0, 0, 1]) > 0.28 + 1e-6
    small = CaptureController(ROBOT, replace(CFG, approach=replace(
        ap, extra_tilts_rad=(0.21, 0.28), fallback_tilts_rad=(0.35,))), HEAVY, reach=REACH)
    plan_small = small.make_plan(TARGET, inp)
    assert plan_best.predicted_rotation < plan_small.predicted_rotation - 0.15


def test_the_plan_score_takes_the_slower_plan_that_turns_the_base_less():
    """exp5_1, world seed 4 (2026-12-25, fifth session), from the controller's inputs at its plan
    (7.16 s; the cube's faces taken as the world axes, as its attitude was not yet certain): the
    plan leaning 16° on a joint line is predicted 0.8 s shorter but turns the base 0.351 rad, the
    one leaning 24° with the wrist first 0.312 rad. With ``approach.rotation_cost`` 20 the first
    won, and the base turned 0.283 rad γ until the capture, above half the study's 0.551; with
    30 (the shipped weight) it is the second, 0.273 rad β in the whole graph."""
    joints = np.array([0.0, 2.99741, 1.39898, 2.50644, 2.19982, 0.0216])
    inp = ControlInput(7.16, joints, np.zeros(6), np.array([0.00756, 0.00087, -0.00327]),
                       np.array([-0.00661, 0.13358, 0.01275, 0.99093]))
    target = np.array([0.2618, -0.15187, 0.30865])
    plan = CaptureController(ROBOT, CFG, HEAVY, reach=REACH).make_plan(target, inp)
    assert plan.predicted_rotation < 0.33, plan.label


def test_background_planning_holds_then_takes_the_same_plan():
    """With a worker-thread planner the cycle holds (zero rates) while the plan is made, then
    enters APPROACH with the plan the inline planner makes."""
    inline = CaptureController(ROBOT, CFG, HEAVY, reach=REACH)
    background = CaptureController(ROBOT, CFG, HEAVY, reach=REACH, background_planning=True)
    try:
        plant = KinematicPlant(background, STOWED)
        out = plant.step()
        assert out.phase == "SCAN" and "planning" in out.reason and not np.any(out.rates)
        background.background_planner.future.result(timeout=120)
        out = plant.step()
        assert out.phase == "APPROACH", out.reason
        ref = inline.make_plan(TARGET, ControlInput(0.0, STOWED, np.zeros(6), np.zeros(3),
                                                    np.array([0, 0, 0, 1.0])))
        assert background.plan.label == ref.label
        np.testing.assert_allclose(background.plan.pre_joints, ref.pre_joints, atol=1e-9)
        # a plan asked in a phase that has ended is dropped, not taken
        background.reset()
        plant = KinematicPlant(background, STOWED)
        assert plant.step().phase == "SCAN"
        background.reset()
        background.background_planner.future.result(timeout=120)
        assert plant.step().phase == "SCAN"
        # closing gives up the plan in progress at once
        future = background.background_planner.future
        t0 = time.monotonic()
        background.background_planner.close()
        while not future.done() and time.monotonic() - t0 < 5.0:   # (wait() misses a cancel)
            time.sleep(0.01)
        assert time.monotonic() - t0 < 1.0
        assert future.cancelled() or future.result()[0] is None
    finally:
        background.background_planner.close()


def test_the_background_planner_plans_with_the_arguments_it_is_given():
    """BackgroundPlanner.poll hands make_plan its arguments (copied, in order): with the cube's
    faces turned 20° about z the background plan is the inline one, rejections included, and
    its cage is squared to the turned faces (not to the world axes)."""
    planner = MotionPlanner(ROBOT, CFG, HEAVY)
    axes = pin.exp3(np.array([0.0, 0.0, np.radians(20.0)]))
    q0 = dyn.configuration(joints=STOWED)
    args = (TARGET, axes, q0, STOWED, ROBOT.velocity_limit)
    ref = planner.make_plan(*args)
    ref_rejections = dict(planner.plan_rejections)
    square = planner.make_plan(TARGET, np.eye(3), q0, STOWED, ROBOT.velocity_limit)
    background = BackgroundPlanner(planner)
    try:
        assert background.poll("key", *args) == (False, None)
        background.future.result(timeout=120)
        ready, plan = background.poll("key", *args)
    finally:
        background.close()
    assert ready and plan is not None and ref is not None
    assert plan.label == ref.label and np.array_equal(plan.pre_joints, ref.pre_joints)
    assert background.rejections == ref_rejections and sum(ref_rejections.values()) > 0
    assert not np.allclose(plan.rotation, square.rotation, atol=1e-3)


def test_a_larger_tilt_only_when_no_direction_is_feasible(controller):
    """exp4's cube (yawed 45°, 62 cm out) has no pre-capture pose within max_tilt_rad of a face
    normal; the planner leans further (extra_tilts_rad, fallback_tilts_rad) with the cube still
    fitting the cage."""
    c = fresh(controller)
    inp = ControlInput(0.0, STOWED, np.zeros(6), np.zeros(3), np.array([0, 0, 0, 1.0]))
    c.target_axes = pin.exp3(np.array([0.0, 0.0, np.pi / 4]))
    target = np.array([0.367, -0.248, 0.423])
    c.make_plan(target, inp)
    assert c.plan_rejections.get("the cube does not fit the cage along this direction", 0) > 0
    candidates = []
    c = CaptureController(ROBOT, replace(CFG, approach=replace(CFG.approach, plan_workers=0)),
                          HEAVY, reach=REACH)       # the spy sees this process's directions only
    c.target_axes = pin.exp3(np.array([0.0, 0.0, np.pi / 4]))
    original = c.motion_planner._best_path

    def spy(cands, *args, **kwargs):
        candidates.extend(cands)
        return original(cands, *args, **kwargs)
    c.motion_planner._best_path = spy
    try:
        c.make_plan(target, inp)
    finally:
        del c.motion_planner._best_path
    tilts = [min(rmrc.axis_angle_error(a, c.target_axes @ n) for n in np.asarray(CFG.approach.directions, float))
             for a, *_ in candidates]
    assert candidates and max(tilts) > CFG.approach.max_tilt_rad + 1e-6
    half = ROBOT.tool_cage["inner_width_m"] / 2 - CFG.approach.fit_margin_m
    for a, r, *_ in candidates:
        assert ROBOT.cubesat_edge / 2 * np.max(np.abs(r[:, 1:].T @ c.target_axes).sum(axis=1)) <= half + 1e-9


EXP4_TARGET = np.array([0.367, -0.248, 0.423])
# exp4's find pose in a lock-step graph run (2026-12-14): the look-out, the base pitched 0.267 rad
EXP4_FOUND = (np.array([0.0, 2.9974, 1.4145, 2.4911, 2.3226, 0.0064]), np.array([0.0075, 0.0009, -0.0033]),
              np.array([-0.0068, 0.1329, 0.0128, 0.991]))


# exp4 in world seed 5 (2026-12-25): back at the stowed fold after the look-out's plan failed
# (13.46 s), and range fusion's fix of the cube there
EXP4_SEED5_STOWED = (np.array([-0.00001, 2.61097, 2.58318, 0.69339, -1.46622, -0.89868]),
                     np.array([-0.00064, 0.00064, -0.0006]), np.array([-0.01417, -0.00627, 0.01099, 0.99982]))
EXP4_SEED5_FIX = np.array([0.36555, -0.24712, 0.42028])


class YawedCubePlant(KinematicPlant):
    """exp4's cube, yawed 45° about z, from ``found`` ((joints, base position, base quaternion),
    default the look-out); its attitude goes with the estimate when ``attitude``, with the σ
    ``attitude_std`` (rad)."""

    def __init__(self, controller, attitude=True, found=EXP4_FOUND, target=EXP4_TARGET, attitude_std=0.0,
                 yaw=np.pi / 4, cube=None):
        joints, base_p, base_q = found
        super().__init__(controller, joints, target=target)
        self.q[:3], self.q[3:7] = base_p, base_q / np.linalg.norm(base_q)
        self.attitude = attitude
        self.attitude_std = attitude_std
        self.cube = pin.exp3(np.array([0.0, 0.0, yaw])) if cube is None else cube    # cube → world

    def estimate(self, visible=True, stamp=None, position=None):
        est = super().estimate(visible, stamp, position)
        if est is not None and self.attitude:
            rot = pin.Quaternion(self.q[3:7]).toRotationMatrix()
            est = replace(est, orientation=pin.Quaternion(rot.T @ self.cube).coeffs(), orientation_std=self.attitude_std)
        return est


def test_where_the_world_axes_give_no_plan_a_less_certain_attitude_is_tried(controller):
    """exp4, world seed 5 (2026-12-25, sixth session): back at the stowed fold, range fusion's
    attitude of the 45°-yawed cube came 1.6-2.8° off with σ 0.040-0.047 rad, above
    estimate.orientation_max_std_rad; the plan took the world axes, found nothing, and the run
    aborted. Below estimate.orientation_fallback_std_rad the plan is tried once more along that
    attitude, finds one, and the cube is taken along it from then on; a less certain attitude
    is not planned on (the second plan failing aborts, as the arm has gone back once). World
    seed 6's, σ 0.055-0.058 rad, is planned on too."""
    est = CFG.estimate
    for std in (0.044, 0.08):
        assert est.orientation_max_std_rad < 0.044 < est.orientation_fallback_std_rad < 0.08
        c = fresh(controller)
        c.repositioned = True
        plant = YawedCubePlant(c, found=EXP4_SEED5_STOWED, target=EXP4_SEED5_FIX, attitude_std=std)
        out = plant.step()
        tried = [e for e in c.events if "no feasible approach along the axes taken so far" in e[2]]
        if std < est.orientation_fallback_std_rad:
            assert out.phase == "APPROACH" and len(tried) == 1, out.reason
            assert not c.orientation_known
            np.testing.assert_allclose(c.target_axes, pin.exp3(np.array([0.0, 0.0, np.pi / 4])), atol=1e-9)
            assert c.plan.clearance >= CFG.approach.clearance_m
        else:
            assert out.phase == "ABORT" and "no feasible approach for any direction" in out.reason
            assert not tried and np.allclose(c.target_axes, np.eye(3))


def test_no_approach_from_the_look_out_takes_the_arm_back_and_plans_there(controller):
    """exp4's cube found from the look-out: with the base pitched 0.27 rad no capture pose is in
    reach, so SCAN takes the joints' line back to the stowed fold (zero momentum: the base turns
    back with it), looking at the target at the end, and the plan made there is taken."""
    plant = YawedCubePlant(fresh(controller))
    assert rmrc.base_rotation_angle(plant.q) > 0.26
    out = plant.step()
    assert out.phase == "SCAN" and out.info.get("repositioning"), out.reason
    assert any("no feasible approach from here" in e[2] for e in controller.events)
    for _ in range(int(6.0 / DT)):
        out = plant.step()
        assert np.all(np.abs(out.rates) <= ROBOT.velocity_limit + 1e-12)
        if out.phase != "SCAN":
            break
    assert out.phase == "APPROACH", out.reason
    assert np.max(np.abs(plant.q[7:10] - STOWED[:3])) < CFG.approach.via_tolerance_rad
    assert rmrc.base_rotation_angle(plant.q) < 0.05         # turned back (0.035 rad)
    assert controller.plan is not None and controller.plan.clearance >= CFG.approach.clearance_m


def test_in_servo_an_attitude_far_from_the_planned_axes_turns_the_cage(controller):
    """exp2_1's cube yawed 30° (not a study scenario; the whole graph, 2026-12-25, sixth
    session): planned on the world axes (the attitude not certain), its SERVO saw the attitude
    within 1° at σ 2.4-3.8°, never below estimate.orientation_max_std_rad; the cage stayed
    squared to the world axes, 30° off the faces, pushed the cube (7 contacts) and the run
    aborted. In SERVO an attitude below estimate.orientation_fallback_std_rad that is more than
    estimate.orientation_reject_sigma σ from the cube's axes replaces them, and the cage's roll
    squares to it; one 5° off at σ 0.05 (within 3σ) does not."""
    from procan_ros.target_estimator import attitude_difference
    std = 0.05
    assert CFG.estimate.orientation_max_std_rad < std < CFG.estimate.orientation_fallback_std_rad
    for yaw, taken in ((np.radians(30), True), (np.radians(5), False)):
        c = fresh(controller)
        plant = YawedCubePlant(c, found=(STOWED, np.zeros(3), np.array([0, 0, 0, 1.0])), target=TARGET,
                               attitude_std=std, yaw=yaw)
        for _ in range(int(8.0 / DT)):
            out = plant.step()
            if out.phase == "SERVO":
                break
        assert out.phase == "SERVO", out.reason
        assert np.allclose(c.plan.rotation[:, 0], c.plan.direction)
        for _ in range(3):
            plant.step()
        off = [e for e in c.events if "off its axes" in e[2]]
        cage, _ = c._cage_fit()
        if taken:
            assert len(off) == 1 and attitude_difference(c.target_axes, plant.cube) < 1e-6
            # the cage's roll squares it to the yawed faces: the cube's half width across the
            # cage's panels (its y and z axes) shrinks (0.075 m inner half width, robot.yaml)
            def across(r):
                return ROBOT.cubesat_edge / 2 * max(np.sum(np.abs(plant.cube.T @ r[:, k])) for k in (1, 2))
            assert across(cage) < across(c.plan.rotation) - 0.01, (across(cage), across(c.plan.rotation))
        else:
            assert not off and np.allclose(c.target_axes, np.eye(3))


def test_an_attitude_that_does_not_fit_the_plans_direction_plans_again(controller):
    """exp2_1's cube rolled 30° about x (not a study scenario; the whole graph, 2026-12-25,
    sixth session): taken in SERVO (above), it does not fit the cage at any roll along the plan's
    direction ([0, 0, 1] tilted 25°, 7.3 cm half width across it), and the cage pushed it (2
    contacts, no progress, ABORT). Such an attitude, leaving less than approach.refit_margin_m
    inside the cage, sends the cycle back to SCAN, which plans again at once along it (captured
    in the whole graph at 7.8 s, no contact); so does a certain attitude that arrives in APPROACH
    (exp5_1 pitched 25°: 7.6 cm half width across the cage, 1 contact, ABORT before)."""
    rolled = pin.exp3(np.array([np.radians(30), 0.0, 0.0]))
    room = ROBOT.tool_cage["inner_width_m"] / 2 - CFG.approach.refit_margin_m
    for first_std, then_std, where in ((0.05, 0.05, "SERVO"), (0.1, 0.02, "APPROACH")):
        c = fresh(controller)
        plant = YawedCubePlant(c, found=(STOWED, np.zeros(3), np.array([0, 0, 0, 1.0])), target=TARGET,
                               attitude_std=first_std, cube=rolled)
        planned = False
        for _ in range(int(8.0 / DT)):
            out = plant.step()
            if out.phase == "APPROACH":
                plant.attitude_std = then_std
            if planned and out.phase == "APPROACH" and any("does not fit the cage" in e[2] for e in c.events):
                break           # planned again
            planned = planned or out.phase == "APPROACH"
        again = [e for e in c.events if "does not fit the cage" in e[2]]
        assert len(again) == 1 and again[0][1] == "SCAN", c.events
        served = [e for e in c.events if e[1] == "SERVO" and e[0] <= again[0][0]]
        assert bool(served) == (where == "SERVO"), (where, c.events)
        assert out.phase == "APPROACH", out.reason
        _, half = rmrc.cage_rotation(c.plan.direction, c.plan.rotation[:, 1], plant.cube, ROBOT.cubesat_edge / 2)
        assert half <= room


def test_the_arm_goes_back_once_then_a_failed_plan_aborts(controller, monkeypatch):
    """No plan anywhere: one reposition (the look there ends after scan.reposition_look_s
    without the cube's attitude), then ABORT with the planner's reasons; and none where the line
    back would come within approach.clearance_m of the cube."""
    c = fresh(controller)
    monkeypatch.setattr(c, "make_plan", lambda target, inp, axes=None: None)
    plant = YawedCubePlant(c, attitude=False)
    phases = []
    for _ in range(int(10.0 / DT)):
        out = plant.step()
        phases.append(out.phase)
        if out.phase == "ABORT":
            break
    assert out.phase == "ABORT" and "no feasible approach for any direction" in out.reason
    assert sum("no feasible approach from here" in e[2] for e in c.events) == 1
    looked = [e for e in c.events if "looking at the target" in e[2]]
    assert len(looked) == 1 and plant.t - looked[0][0] >= CFG.scan.reposition_look_s - DT
    c.reset()
    joints, base_p, base_q = EXP4_FOUND
    q = dyn.configuration(base_p, base_q / np.linalg.norm(base_q), joints)
    assert c._reposition_goal(q, EXP4_TARGET, False) is not None
    # a cube on the way: where the stowed fold's wrist passes
    on_the_way = dyn.frame_pose(c.model, c.data, dyn.configuration(base_p, base_q / np.linalg.norm(base_q),
                                                                   STOWED), "link5").translation
    assert c._reposition_goal(q, on_the_way, False) is None


def test_where_the_line_back_clips_the_cube_the_arm_retraces_the_rise(controller):
    """The light base's scan (scan.light_waypoints) rises first; exp2's cube, found from up there
    with no plan, is 2.3 cm into the straight line back to the stowed fold. The way back then goes
    through the wrist's stowed angles, then the arm's (the rise retraced, to the stowed fold
    itself), which clears it and turns the base back from 0.94 rad to under 0.1; the first scan
    then goes on from there (its front sweep)."""
    light = ROBOT.base_mass("light")
    c = CaptureController(ROBOT, CFG, light, reach=ReachBound(0.0, 0.560, np.zeros(6), np.zeros(6), light))
    assert c.scan_waypoints == CFG.scan.light_waypoints and c.scan_gain == CFG.scan.light_gain
    q = dyn.configuration(joints=STOWED)
    for wp in ([0.0, 3.0, 0.5, 1.5708, 0.0, 0.0], [0.0, 3.0, 0.5, -1.5, 1.5, 0.0]):   # the rise, its second view
        q, _, _, _ = c.motion_planner.simulate_path(q, [np.array(wp)], ROBOT.velocity_limit)
    exp2 = np.array([0.3, 0.0, 0.4])
    look = c._look_goal(q, exp2, False)                 # where the straight line would go
    _, _, straight, _ = c.motion_planner.simulate_path(q, [look], ROBOT.velocity_limit, exp2, target_axes=np.eye(3))
    goal = c._reposition_goal(q, exp2, False)
    assert goal is not None and np.allclose(goal, STOWED) and len(c.reposition_vias) == 1
    there, _, clear, _ = c.motion_planner.simulate_path(q, c.reposition_vias + [goal], ROBOT.velocity_limit,
                                                        exp2, target_axes=np.eye(3))
    assert straight < 0.0 < CFG.approach.clearance_m <= clear
    assert rmrc.base_rotation_angle(q) > 0.9 and rmrc.base_rotation_angle(there) < 0.1
    # the cycle follows the vias in turn, then the goal
    c.phase, c.reposition_goal, c.repositioned = Phase.SCAN, goal, True
    joints = q[7:].copy()
    inp = ControlInput(time=0.0, joint_position=joints, joint_velocity=np.zeros(6), base_position=q[:3],
                       base_quaternion=q[3:7], estimate=None, captured=False)
    rates, info = c._reposition(inp, q)
    assert info.get("repositioning") and np.allclose(np.sign(rates[3:5]), np.sign(c.reposition_vias[0][3:5] - joints[3:5]))
    assert controller.scan_waypoints == CFG.scan.waypoints     # the heavy base: the front sweep first ...
    assert controller.scan_gain == CFG.scan.gain != CFG.scan.light_gain     # ... at its own gain


def test_where_turning_the_whole_wrist_back_comes_too_close_its_joints_turn_one_at_a_time():
    """exp2 with the body mask (whole graph, 7.64 s): found 0.26 s further up the rise, where the
    straight line back clips the cube (−2.4 cm) and turning the whole wrist back first comes
    1.25 cm from it (the run aborted: no feasible approach). j5 back first, then j4 and j6, then
    the arm clears it by 1.85 cm and turns the base back from 0.94 rad."""
    c = CaptureController(ROBOT, CFG, LIGHT, reach=ReachBound(0.0, 0.560, np.zeros(6), np.zeros(6), LIGHT))
    base_q = np.array([-0.0643, 0.4495, 0.0012, 0.891])
    q = dyn.configuration([0.0247, -0.0003, -0.0229], base_q / np.linalg.norm(base_q),
                          [0.0, 2.9973, 0.5093, -0.5308, 1.0646, 0.0369])
    cube = np.array([0.293, 0.0009, 0.4008])
    whole_wrist = np.concatenate([q[7:10], STOWED[3:]])
    _, _, close, _ = c.motion_planner.simulate_path(q, [whole_wrist, STOWED], ROBOT.velocity_limit, cube,
                                                    target_axes=np.eye(3))
    assert close < CFG.approach.clearance_m
    goal = c._reposition_goal(q, cube, False)
    assert goal is not None and np.allclose(goal, STOWED)
    first = c.reposition_vias[0] - q[7:]
    assert np.flatnonzero(np.abs(first) > 1e-9).tolist() == [4]          # j5 alone
    there, _, clear, _ = c.motion_planner.simulate_path(q, c.reposition_vias + [goal], ROBOT.velocity_limit,
                                                        cube, target_axes=np.eye(3))
    assert clear >= CFG.approach.clearance_m
    assert rmrc.base_rotation_angle(q) > 0.9 and rmrc.base_rotation_angle(there) < rmrc.base_rotation_angle(q)


LIGHT = ROBOT.base_mass("light")
EXP2_FOUND = np.array([0.0, 2.6, 2.6, 0.14, -0.84, 0.0])   # exp2's find pose: the stowed fold, wrist to the front


def _light_base_candidate(tilt, cfg=CFG):
    """exp2 (the light base, TARGET): the first pre-capture / capture candidate along the +z face
    normal leant ``tilt`` rad, from EXP2_FOUND."""
    c = CaptureController(ROBOT, cfg, LIGHT, reach=ReachBound(0.0, 0.56, np.zeros(6), np.zeros(6), LIGHT))
    q0 = dyn.configuration(joints=EXP2_FOUND)
    a_w, label = c.motion_planner._direction([0.0, 0.0, 1.0], TARGET, q0, tilt)
    fit = ROBOT.tool_cage["inner_width_m"] / 2 - CFG.approach.fit_margin_m
    cands = c.motion_planner._pose_candidates(a_w, label, TARGET, [EXP2_FOUND], q0[:3], q0[3:7], fit, 0.16,
                               lambda why: None)      # the 16 cm standoff these were measured at
    assert cands
    return c, q0, cands[0]


def _end_on_pose(c, q0, name, pre, pre_w, r_w, limit):
    """Test-only: the end of path option ``name`` whose free-floating prediction puts the TCP on
    ``pre_w`` with the cage at ``r_w`` (least squares on the prediction, from ``pre``)."""
    lim = ROBOT.joint_limit - CFG.ik.limit_margin_rad

    def residual(g):
        qf, _, _, _ = c.motion_planner.simulate_path(q0, c.motion_planner._path(name, EXP2_FOUND, g), limit)
        tcp, rot = rmrc.tcp_pose(c.model, c.data, qf)
        return np.concatenate([tcp - pre_w, 0.1 * pin.log3(r_w @ rot.T)])
    sol = least_squares(residual, np.clip(pre, -lim + 1e-6, lim - 1e-6), bounds=(-lim, lim), diff_step=1e-3)
    assert np.linalg.norm(sol.fun) < 1e-3
    return sol.x


def test_a_path_end_off_its_pre_capture_pose_is_re_solved_on_and_else_rejected():
    """The light base turns as much as the arm: each fixed-point re-solve of the path's end for
    the predicted base pose succeeds, yet after approach.predict_iterations (3) the path ends
    6 cm off the pre-capture pose. The planner rejects it (it used to plan it and clip, or
    stall). Re-solving on (approach.predict_iterations_max) brings this one within 1 cm."""
    limit = ROBOT.velocity_limit

    def end_offset(c, cand):
        _, r_w, _, pre, _, pre_w = cand
        fixed = c.motion_planner._resolved_goal(q0, EXP2_FOUND, "line", pre, pre_w, r_w, limit)
        qf, _, _, _ = c.motion_planner.simulate_path(q0, c.motion_planner._path("line", EXP2_FOUND, fixed), limit)
        return float(np.linalg.norm(rmrc.tcp_pose(c.model, c.data, qf)[0] - pre_w))
    c, q0, cand = _light_base_candidate(0.28)
    assert end_offset(c, cand) < 0.012                              # 1.0 cm after 12 re-solves
    three = replace(CFG.approach, predict_iterations_max=CFG.approach.predict_iterations)
    c, q0, cand = _light_base_candidate(0.28, replace(CFG, approach=three))
    assert end_offset(c, cand) > CFG.approach.arrive_position_m     # 6 cm after 3
    rejected = {}
    assert c.motion_planner._best_path([cand], q0, EXP2_FOUND, TARGET, limit,
                        lambda why: rejected.__setitem__(why, rejected.get(why, 0) + 1)) is None
    # every path option ends 6-7 cm off (and within 1 cm of the cube: without the check they
    # were rejected as clipping, and the last one's clearance was 0.1 mm from passing)
    assert rejected == {"pre-capture pose out of reach once the base has recoiled": 5}


def test_a_capture_leg_the_servo_cannot_follow_is_rejected(controller):
    """A path along exp2's +z normal leant 16° (arm first) that ends on its pre-capture pose (solved
    here by least squares): the capture pose re-solves there, but the servo's straight last leg
    runs into a singularity (the kinematic plant's servo stalled 16 cm out on such a plan):
    rejected. exp2_1's plan (the heavy base) passes."""
    c, q0, (a_w, r_w, _, pre, cap, pre_w) = _light_base_candidate(0.28)
    limit = ROBOT.velocity_limit
    end = _end_on_pose(c, q0, "arm first", pre, pre_w, r_w, limit)
    qf, _, clear, _ = c.motion_planner.simulate_path(q0, c.motion_planner._path("arm first", EXP2_FOUND, end), limit, TARGET)
    assert clear > 0.010          # clear of the cube by the 1 cm it was measured with (1.26 cm)
    assert c.motion_planner._servo_line_rotation(qf, TARGET, r_w, limit) is None
    assert c.motion_planner._capture_leg_rotation(qf, cap, TARGET, r_w, a_w, limit) is None
    plant, _ = _into_servo(controller)
    assert controller.motion_planner._servo_line_rotation(plant.q, TARGET, controller.plan.rotation, limit) is not None



def test_untracked_and_too_uncertain_estimates_are_ignored():
    est = TargetEstimate(np.zeros(3), np.eye(3) * 1e-6, 1.0, tracking=False)
    assert estimate_problem(est, 1.0, 0.4, 0.05) == "estimate not tracking"
    est = TargetEstimate(np.zeros(3), np.eye(3) * 0.2 ** 2, 1.0)
    assert estimate_problem(est, 1.0, 0.4, 0.05) == "estimate too uncertain"
    est = TargetEstimate(np.zeros(3), np.eye(3) * 1e-6, 0.2)
    assert estimate_problem(est, 1.0, 0.4, 0.05) == "stale estimate"
    assert estimate_problem(None, 1.0, 0.4, 0.05) == "no estimate"
    est = TargetEstimate(np.zeros(2), np.eye(3), 1.0)
    assert estimate_problem(est, 1.0, 0.4, 0.05) == "malformed estimate"
    assert estimate_problem(TargetEstimate(np.zeros(3), np.eye(3) * 1e-6, 1.0), 1.0, 0.4, 0.05) is None


@pytest.mark.parametrize("target, match", [
    ([0.12, 0.05, 0.05], "target at the base"),
    ([0.9, 0.2, 0.8], "target beyond any reach"),
])
def test_impossible_targets_abort_with_a_reason(controller, target, match):
    plant = KinematicPlant(fresh(controller), STOWED, target=target)
    out = plant.step()
    assert out.phase == "ABORT"
    assert match in out.reason
    out = plant.step()
    assert out.phase == "ABORT" and np.abs(out.rates).max() <= np.max(CFG.max_joint_acceleration_rad_s2) * DT


def test_missed_capture_reopens_and_retries_then_aborts(controller):
    """A tool that never reports a capture: close, open after close_timeout_s, retry, give up."""
    plant, out = _into_servo(controller)
    closes, opened_after_close = 0, 0
    last_close = False
    for _ in range(int(40 / DT)):
        out = plant.c.step(ControlInput(plant.t, plant.q[7:].copy(), plant.qd.copy(), plant.q[:3].copy(),
                                        plant.q[3:7].copy(), plant.estimate(), False))
        vb = rmrc.base_rate_map(plant.c.model, plant.c.data, plant.q) @ out.rates
        plant.q = pin.integrate(plant.c.model, plant.q, np.concatenate([vb, out.rates]) * DT)
        plant.qd = out.rates
        plant.t += DT
        if out.tool_close and not last_close:
            closes += 1
        if last_close and not out.tool_close:
            opened_after_close += 1
        last_close = out.tool_close
        if out.phase == "ABORT":
            break
    assert out.phase == "ABORT" and "capture failed" in out.reason
    assert closes == CFG.capture.max_attempts
    assert opened_after_close >= CFG.capture.max_attempts - 1


class StuckPlant(KinematicPlant):
    """The arm stops 1.8 cm short of the cube and no command moves it on (as exp1's world seed 2
    held at κ 31, beyond rmrc.condition_stop, until the servo timeout)."""

    stuck_at = 0.018

    def step(self, est="auto"):
        tcp, _ = rmrc.tcp_pose(self.c.model, self.c.data, self.q)
        stuck = not self.captured and np.linalg.norm(tcp - self.target) < self.stuck_at
        q = self.q.copy()
        out = super().step(est)
        if stuck:
            self.q, self.qd = q, np.zeros(6)
        return out


def _stuck_run(cfg, after_s):
    """(phase, reason, s from the stop to the close or None, the plant) of SERVO on a
    :class:`StuckPlant`, run until the tool closes or ``after_s`` past the stop."""
    plant, out = _into_servo(CaptureController(ROBOT, cfg, HEAVY, reach=REACH))
    plant.__class__ = StuckPlant
    stopped = None
    for _ in range(int(30 / DT)):
        out = plant.step()
        tcp, _ = rmrc.tcp_pose(plant.c.model, plant.c.data, plant.q)
        if stopped is None and np.linalg.norm(tcp - plant.target) < plant.stuck_at:
            stopped = plant.t
        if out.tool_close:
            return out.phase, out.reason, plant.t - stopped, plant
        if stopped is not None and plant.t - stopped > after_s or out.phase == "ABORT":
            break
    return out.phase, out.reason, None, plant


def test_a_servo_held_short_closes_once_its_error_is_stationary():
    """PROCAN.md §5 step 7: the TCP held 1.8 cm from the cube (outside the 1.2 cm tolerance,
    inside the world's 3 cm lock) closes the tool once the error has stopped shrinking for
    capture.stationary_s, and the cube is held; with the stationary tolerance at the capture
    tolerance the tool stays open."""
    cp = CFG.capture
    assert cp.position_tolerance_m < StuckPlant.stuck_at < cp.stationary_tolerance_m < 0.03
    phase, reason, after, plant = _stuck_run(CFG, 4.0)
    assert phase == "CAPTURE" and "stationary" in reason, reason
    assert cp.stationary_s <= after <= cp.stationary_s + cp.dwell_s + 0.2, after
    assert plant.captured
    out = plant.step()
    assert out.phase == "RETRACT", out.reason
    strict = replace(CFG, capture=replace(cp, stationary_tolerance_m=cp.position_tolerance_m))
    phase, reason, after, _ = _stuck_run(strict, 3.0)
    assert phase == "SERVO" and after is None, reason


def test_out_of_bound_target_ends_at_the_bound(controller):
    """A target just outside the free-floating reach: the controller aims at the bound and
    aborts saying so (here with a deliberately small bound)."""
    small = ReachBound(0.0, 0.45, np.zeros(6), np.zeros(6), HEAVY)
    c = CaptureController(ROBOT, CFG, HEAVY, reach=small)
    plant = KinematicPlant(c, STOWED)
    for _ in range(int(60 / DT)):
        out = plant.step()
        if out.phase == "ABORT":
            break
    assert out.phase == "ABORT"
    assert "outside the reach bound" in out.reason
    com = c.com_world
    tcp, _ = rmrc.tcp_pose(c.model, c.data, plant.q)
    assert abs(np.linalg.norm(tcp - com) - small.r_max) < 0.01     # ended within 1 cm of the bound


def test_study_preset_runs_with_its_slower_gains(controller):
    """Same state, same error: the study's PID asks for a slower TCP than ours."""
    study = CaptureController(ROBOT, load_controller_config(preset="study"), HEAVY, reach=REACH)
    plant, out = _into_servo(controller)
    state = plant.q.copy()
    speed = {}
    for name, c in (("default", controller), ("study", study)):
        if name == "study":
            c.reset()
            c.step(ControlInput(plant.t, state[7:], np.zeros(6), state[:3], state[3:7], plant.estimate(), False))
            # hand it the same plan and phase as ours, then one servo cycle
            c.plan, c.plan_target, c.com_world = controller.plan, controller.plan_target, controller.com_world
            c._enter(Phase.SERVO, plant.t, "test")
            c.d_ref = controller.plan.standoff
        c.prev_rates = np.zeros(6)
        res = c.step(ControlInput(plant.t + DT, state[7:], np.zeros(6), state[:3], state[3:7],
                                  plant.estimate(stamp=plant.t + DT), False))
        assert res.phase == "SERVO", res.reason
        speed[name] = float(np.linalg.norm(res.rates))
    assert study.cfg.servo.lateral.kp == 0.1
    assert speed["study"] < speed["default"]


def test_pid_axes_are_orthonormal_with_depth_along_the_approach():
    for a in ([0, 0, 1.0], [1.0, 0, 0], [0.3, -0.5, 0.8]):
        axes = approach_axes(a)
        np.testing.assert_allclose(axes @ axes.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(axes[2], np.asarray(a) / np.linalg.norm(a))


# exp2 (light base) as the whole graph found it (2026-12-14, main 484b181): t s, joints rad, base
# position m and quaternion (x y z w) from /base/odom, the target fix m (world)
EXP2_FIND = (2.8, [0.0, 2.6, 2.6, 0.2025, -0.902, -0.0584], [-0.00359, -0.00053, -0.00247],
             [-0.0292, -0.00764, 0.03753, 0.99884], [0.3063, 0.0014, 0.4067])


def test_the_light_base_path_end_is_re_solved_until_the_path_meets_the_pre_capture_pose():
    """Where the base turns as much as the arm, each re-solve of the path's end for the predicted
    base pose turns it further: after approach.predict_iterations (3) exp2's paths end 2.6-3.3 cm
    off the pre-capture pose and none is feasible; re-solving on while the end is further than
    approach.predict_tolerance_m finds the plan the whole graph captured with (7.7 s)."""
    light = ROBOT.base_mass("light")
    t, joints, base_p, base_q, target = EXP2_FIND
    inp = ControlInput(t, np.array(joints), np.zeros(6), np.array(base_p),
                       np.array(base_q) / np.linalg.norm(base_q))
    reach = ReachBound(0.0, 0.560, np.zeros(6), np.zeros(6), light)
    c = CaptureController(ROBOT, CFG, light, reach=reach)
    plan = c.make_plan(np.array(target), inp)
    assert plan is not None, c.plan_rejections
    pre_w = np.array(target) - plan.standoff * plan.direction
    qf, rot, clear, _ = c.motion_planner.simulate_path(c._q(inp), plan.via + [plan.pre_joints], ROBOT.velocity_limit,
                                        np.array(target))
    assert np.linalg.norm(rmrc.tcp_pose(c.model, c.data, qf)[0] - pre_w) <= CFG.approach.predict_tolerance_m
    assert clear >= CFG.approach.clearance_m and rot > 0.3            # the light base turns (0.59 rad)
    ap = replace(CFG.approach, predict_iterations_max=CFG.approach.predict_iterations)
    old = CaptureController(ROBOT, replace(CFG, approach=ap), light, reach=reach)
    assert old.make_plan(np.array(target), inp) is None
    assert old.plan_rejections.get("pre-capture pose out of reach once the base has recoiled", 0) > 0


# exp5_1 as the whole graph found it (benchmarks/plan_benchmark.py, main c29ddc6): t s, joints rad,
# base position m and quaternion (x y z w), the target fix m (world)
EXP5_1_FIND = (7.78, [0.0, 2.9974, 1.4296, 2.4605, 2.1848, -0.0044], [0.00736, 0.00084, -0.0032],
               [-0.00637, 0.13104, 0.01256, 0.99128], [0.2567, -0.1492, 0.3077])


def test_a_servo_leg_too_fast_at_the_advance_speed_is_planned_slower():
    """exp5_1's approach leant 32° at 40° aside keeps the base at the scan's rise (predicted
    0.267 rad, under half the study's 0.551), but its servo leg turns J1 1.4 rad in 14 cm: at
    servo.advance_speed_m_s it needs joint rates far above ω. At approach.slow_leg_fractions
    (half) of that speed it keeps within ω: the plan carries the slower speed for SERVO. (With
    the nominal leg only, the plan was "tilted 16°", 0.38 rad; whole graph 13.1 s / 0.382.)"""
    t, joints, base_p, base_q, target = EXP5_1_FIND
    target = np.array(target)
    inp = ControlInput(t, np.array(joints), np.zeros(6), np.array(base_p),
                       np.array(base_q) / np.linalg.norm(base_q))
    # the 1 cm clearance this find pose was measured with (at 1.5 cm another plan, 0.335 rad; the
    # whole graph's own find pose at 1.5 cm gives this one, predicted 0.267)
    cfg = replace(CFG, approach=replace(CFG.approach, clearance_m=0.010))
    c = CaptureController(ROBOT, cfg, HEAVY, reach=REACH)
    plan = c.make_plan(target, inp)
    assert plan is not None, c.plan_rejections
    nominal = CFG.servo.advance_speed_m_s
    assert plan.advance_speed == pytest.approx(CFG.approach.slow_leg_fractions[0] * nominal)
    assert plan.predicted_rotation < 0.551 / 2
    limit = ROBOT.velocity_limit
    qf, _, _, _ = c.motion_planner.simulate_path(c._q(inp), plan.via + [plan.pre_joints], limit)
    c.motion_planner.leg_failure = ""
    assert c.motion_planner._servo_line_rotation(qf, target, plan.rotation, limit) is None
    assert c.motion_planner.leg_failure == LEG_TOO_FAST
    assert c.motion_planner._servo_line_rotation(qf, target, plan.rotation, limit, plan.advance_speed) is not None


def _depth_steps(controller, advance_speed):
    """The servo's depth-reference steps (m per control period) while it advances."""
    plant, out = _into_servo(controller)
    plant.c.plan.advance_speed = advance_speed
    steps, last = [], out.info.get("d_ref_m")
    for _ in range(int(3.0 / DT)):
        out = plant.step()
        if out.phase != "SERVO":
            break
        d_ref = out.info.get("d_ref_m")
        if last is not None and d_ref is not None and d_ref < last:
            steps.append(last - d_ref)
        last = d_ref
    assert steps, out.reason
    return max(steps)


def test_servo_advances_at_the_plans_leg_speed_only_when_told(controller):
    """By default a slow-leg plan's ramp starts from the nominal speed (the governed ramp slows
    it where the joints bind); with servo.follow_plan_leg_speed it ramps at the plan's speed."""
    nominal = CFG.servo.advance_speed_m_s
    assert not CFG.servo.follow_plan_leg_speed
    assert _depth_steps(controller, None) == pytest.approx(nominal * DT)
    assert _depth_steps(controller, 0.5 * nominal) == pytest.approx(nominal * DT)
    follow = replace(CFG, servo=replace(CFG.servo, follow_plan_leg_speed=True))
    told = CaptureController(ROBOT, follow, HEAVY, reach=REACH)
    assert _depth_steps(told, None) == pytest.approx(nominal * DT)
    assert _depth_steps(told, 0.5 * nominal) == pytest.approx(0.5 * nominal * DT)


def _fixes(c, fixes):
    """Feed (t s, x m, σ m) estimates of a target on the x axis (base at rest) into ``c``."""
    for t, x, sigma in fixes:
        est = TargetEstimate(np.array([x, 0.0, 0.4]), np.eye(3) * sigma ** 2, t)
        inp = ControlInput(t, STOWED, np.zeros(6), np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), est)
        assert c._update_estimate(inp, np.eye(3)) is None
    return c


# exp5_1's first fixes in the whole graph (t s, x m, σ m): short of the cube, then on it
EXP5_1_FIRST_FIXES = [(7.52, 0.249, 0.0138), (7.64, 0.243, 0.012), (7.76, 0.266, 0.0046),
                      (7.88, 0.2673, 0.0042), (8.0, 0.2681, 0.0024)]


def test_a_converging_track_is_not_taken_for_a_moving_target():
    """exp5_1's first fixes (σ 12-14 mm) sat 2 cm short of the cube and the next (σ 4.6 mm) on
    it: differenced, that was a 7 cm/s drift, and the fix extrapolated while the camera looked
    away re-planned the approach. The velocity learns only from fixes both within
    estimate.velocity_max_std_m; a certain track of a moving target is still followed."""
    converging = _fixes(CaptureController(ROBOT, CFG, HEAVY, reach=REACH), EXP5_1_FIRST_FIXES)
    assert np.linalg.norm(converging.target_velocity) < 0.01
    assert np.linalg.norm(converging._target_now(9.0) - converging.target_world) < 0.01
    moving = _fixes(CaptureController(ROBOT, CFG, HEAVY, reach=REACH),
                    [(1.0 + 0.1 * k, 0.25 + 0.002 * k, 0.002) for k in range(20)])   # 2 cm/s
    assert moving.target_velocity[0] == pytest.approx(0.02, rel=0.1)
    every = replace(CFG, estimate=replace(CFG.estimate, velocity_max_std_m=1.0))
    old = _fixes(CaptureController(ROBOT, every, HEAVY, reach=REACH), EXP5_1_FIRST_FIXES)
    assert np.linalg.norm(old._target_now(9.0) - old.target_world) > 0.02


def _still_input(t, joints, target, stamp=None):
    """A cycle's input with the arm at rest at ``joints``, the base at the world origin and the
    estimate ``target`` (world, σ 1 mm) stamped ``stamp`` (default ``t``)."""
    est = TargetEstimate(np.asarray(target, float), np.eye(3) * 1e-6, t if stamp is None else stamp, True)
    return ControlInput(t, np.asarray(joints, float), np.zeros(6), np.zeros(3),
                        np.array([0.0, 0.0, 0.0, 1.0]), est)


def test_failed_re_plans_do_not_hide_how_far_the_target_has_moved(controller, monkeypatch):
    """A target moving 3 cm at a time in APPROACH, no re-plan found: each shift keeps the plan, but
    once it has moved replan_abort_shift_m (8 cm) from where the plan was made for, ABORT (the
    old pre-capture pose would put the cage into it)."""
    c = fresh(controller)
    out = c.step(_still_input(0.0, STOWED, TARGET))
    assert out.phase == "APPROACH", out.reason
    monkeypatch.setattr(c, "_plan", lambda target, inp: (True, None))
    t, target, outs = DT, TARGET.copy(), []
    for _ in range(3):
        target = target + np.array([0.0, 0.03, 0.0])
        for _ in range(int(1.0 / DT)):               # past jump_confirm_s and the fix's filter
            outs.append(c.step(_still_input(t, STOWED, target)))
            t += DT
            if outs[-1].phase != "APPROACH":
                break
    kept = [r for _, _, r in c.events if "failed: keeping the plan" in r]
    assert len(kept) == 2, c.events
    assert outs[-1].phase == "ABORT" and "after the target moved 9.0 cm" in outs[-1].reason, outs[-1].reason


def test_a_small_shift_keeps_the_plan_when_the_new_one_turns_the_base_more(controller, monkeypatch):
    """A 3 cm shift of the target in APPROACH: a new plan predicted to turn the base more than
    approach.replan_rotation_margin_rad beyond the plan being followed does not replace it (SERVO
    corrects the shift, as after a failed re-plan: exp1 seed 1 re-planned 1.204 -> 1.708 rad for
    2 cm); one within the margin does, and so does the worse one where the rest of the current
    path would come within approach.clearance_m of the shifted cube (3 cm up the path clears it
    by 4.4 cm, 3 cm down it would go 1.3 cm into it)."""
    margin = CFG.approach.replan_rotation_margin_rad

    def shifted_once(new_rotation, shift=(0.0, 0.0, 0.03)):
        c = fresh(controller)
        out = c.step(_still_input(0.0, STOWED, TARGET))
        assert out.phase == "APPROACH", out.reason
        first = c.plan
        offer = replace(first, label="the new plan", predicted_rotation=first.predicted_rotation + new_rotation)
        monkeypatch.setattr(c, "_plan", lambda target, inp: (True, offer))
        target, t = TARGET + np.asarray(shift), DT
        for _ in range(int(1.0 / DT)):                # past jump_confirm_s and the fix's filter
            out = c.step(_still_input(t, STOWED, target))
            t += DT
            assert out.phase == "APPROACH", out.reason
        shifts = [r for _, _, r in c.events if "shift" in r]
        monkeypatch.undo()
        return first, c.plan, shifts

    first, plan, shifts = shifted_once(margin + 0.3)
    assert plan is first and len(shifts) == 1, shifts
    assert "keeping the plan" in shifts[0] and "would turn the base" in shifts[0], shifts[0]
    first, plan, shifts = shifted_once(0.5 * margin)
    assert plan.label == "the new plan" and "re-planned" in shifts[0], shifts
    first, plan, shifts = shifted_once(margin + 0.3, shift=(0.0, 0.0, -0.03))
    assert plan.label == "the new plan" and "re-planned" in shifts[0], shifts


def test_a_background_plan_asked_before_the_arm_moved_on_is_asked_again():
    """SCAN asks a plan in the background and holds; without a fresh fix the arm moves on (here
    the back-off from the last fix). The plan, made from where the arm was, is not taken once it
    is done: it is asked again from where the arm is."""
    c = CaptureController(ROBOT, CFG, HEAVY, reach=REACH, background_planning=True)
    try:
        plant = KinematicPlant(c, STOWED)
        out = plant.step()
        assert out.phase == "SCAN" and "planning" in out.reason
        first = c.background_planner.future
        start = plant.q[7:].copy()
        while np.max(np.abs(plant.q[7:] - start)) <= 2 * CFG.approach.via_tolerance_rad:
            plant.step(est=None)
            assert plant.t < 10.0
        first.result(timeout=120)
        out = plant.step()
        assert out.phase == "SCAN" and "planning" in out.reason, out.reason
        assert c.background_planner.future is not None and c.background_planner.future is not first
        np.testing.assert_allclose(c.background_planner.asked_joints, plant.q[7:], atol=0.05)
    finally:
        c.background_planner.close()


def test_a_background_plan_that_raised_is_not_raised_again():
    """BackgroundPlanner: a plan whose worker raised re-raises once, at the poll that collects it;
    the next poll asks a new plan instead of raising the old error again."""
    planner = MotionPlanner(ROBOT, CFG, HEAVY)
    calls = []

    def broken(*args, **kwargs):
        calls.append(1)
        raise RuntimeError("boom")
    planner.make_plan = broken
    background = BackgroundPlanner(planner)
    background.twin.make_plan = broken
    q0 = dyn.configuration(joints=STOWED)
    args = (TARGET, np.eye(3), q0, STOWED, ROBOT.velocity_limit)
    try:
        assert background.poll("key", *args) == (False, None)
        while not background.future.done():
            time.sleep(0.01)
        with pytest.raises(RuntimeError, match="boom"):
            background.poll("key", *args)
        assert background.poll("key", *args) == (False, None)      # asked again
        while not background.future.done():
            time.sleep(0.01)
        assert len(calls) == 2
    finally:
        background.close()


def test_the_dwell_starts_again_after_the_track_was_lost_while_closing():
    """CAPTURE with a tool that is slow to report (close_timeout_s 5 s): the track goes stale past
    the servo's blind advance, the tool opens (SERVO); when the fix is fresh again the tool
    closes only after a whole dwell, not at once."""
    cfg = replace(CFG, capture=replace(CFG.capture, close_timeout_s=5.0))
    c = CaptureController(ROBOT, cfg, HEAVY, reach=REACH)
    plant, out = _into_servo(c)
    plant.grasps = False
    while out.phase != "CAPTURE":
        out = plant.step()
        assert plant.t < 60, out.reason
    frozen = plant.t - DT
    while out.phase == "CAPTURE":                         # the fix ages; the arm holds
        out = c.step(plant.input(plant.estimate(stamp=frozen), hold=True))
        plant.t += DT
    assert out.phase == "SERVO" and not out.tool_close
    assert any("track lost while closing" in r for _, _, r in c.events)
    closed_after = None
    for k in range(int(1.0 / DT)):
        out = c.step(plant.input(plant.estimate(), hold=True))
        plant.t += DT
        if out.tool_close:
            closed_after = k
            break
    assert closed_after is not None and closed_after * DT >= cfg.capture.dwell_s - DT, closed_after


def test_time_going_back_starts_over_from_scan(controller):
    """A clock that goes back (a bag looped, the world restarted) would leave every timer and fix
    ahead of it: the controller starts over in SCAN, and says so."""
    plant, out = _into_servo(controller)
    assert out.phase == "SERVO"
    plant.t = 0.0
    out = plant.step(est=None)
    assert out.phase == "SCAN" and out.reason == "searching for the target", out.reason
    assert any("time went back" in r for _, _, r in controller.events)
    assert controller.target_world is None and controller.plan is None
    # a step back within clock_back_restart_s (a state re-sent with an older stamp) is no new
    # cycle: the last command again, the phase and its timers as they were
    for _ in range(5):
        out = plant.step(est=None)
    phase_since, rates = controller.phase_since, controller.prev_rates.copy()
    plant.t -= 0.5
    out = plant.c.step(plant.input(None))
    assert out.info == {"clock_back_s": pytest.approx(0.5 - DT)} and np.array_equal(out.rates, rates)
    assert controller.phase_since == phase_since and controller.restarts == 1


def test_a_planner_that_raises_ends_the_run_with_its_error(controller, monkeypatch):
    """A bug in the planner (here: make_plan raising) is not a crash of the cycle: no plan, and
    the run aborts with the error in its reason."""
    c = fresh(controller)

    def broken(*args, **kwargs):
        raise RuntimeError("boom")
    monkeypatch.setattr(c.motion_planner, "make_plan", broken)
    out = c.step(_still_input(0.0, STOWED, TARGET))
    for k in range(1, int(20 / DT)):
        if out.phase == "ABORT":
            break
        out = c.step(_still_input(k * DT, STOWED, TARGET))
    assert out.phase == "ABORT" and "planner error (RuntimeError: boom)" in out.reason, out.reason


def test_after_a_gap_the_fix_weighs_a_less_certain_estimate_by_its_certainty():
    assert fix_weight(0.4, 2e-5, 8e-5) == pytest.approx(0.4)           # within the smoothing: as is
    assert fix_weight(3.0, 2e-5, 2e-5) == 1.0                          # after a gap, as certain: whole
    assert fix_weight(3.0, 8e-5, 2e-5) == 1.0                          # ... more certain: whole
    assert fix_weight(3.0, 1.16e-4, 7.56e-4) == pytest.approx(0.266, abs=0.001)   # less: its share


def test_a_track_restarted_on_a_stray_estimate_does_not_drag_the_fix():
    """exp1 with the robot's body masked (whole graph, 14.54 s): after a 3.7 s blind transit the
    track re-started 7.7 cm off at σ 27 mm, then came 11 mm off at σ 22 mm and within 4 mm at
    σ 5-6 mm. Taken whole, the first dragged the fix, the good ones were held back as jumps from
    it, and the approach was re-planned for a 5.3 cm shift. Weighed by certainty, the fix moves a
    quarter of the way (2.3 of 8.9 cm) and is on the cube (x 0.300 m) within 0.2 s, nothing held
    back."""
    c = CaptureController(ROBOT, CFG, HEAVY, reach=REACH)
    fixes = [(10.72, 0.2885, 0.004), (10.80, 0.2880, 0.004), (14.54, 0.377, 0.0275), (14.56, 0.311, 0.022),
             (14.60, 0.304, 0.006), (14.64, 0.3023, 0.005), (14.68, 0.3029, 0.005), (14.72, 0.3023, 0.0048)]
    _fixes(c, fixes[:3])
    assert abs(c.target_world[0] - 0.311) < 0.005   # a quarter of the way (taken whole: 0.377)
    _fixes(c, fixes[3:])
    assert abs(c.target_world[0] - 0.300) < 0.005
