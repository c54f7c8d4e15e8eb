"""The GJM resolved-motion-rate law (procan_ros/rmrc.py) with the Pinocchio dynamics core, no ROS."""
import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from procan_ros import dynamics as dyn
from procan_ros import rmrc
from procan_ros.controller_config import ConfigError, load_controller_config, load_controller_yaml, \
    parse_controller_config
from procan_ros.robot_config import load_robot_config

ROBOT = load_robot_config()
CFG = load_controller_config()
MODEL = dyn.build_model(ROBOT.base_mass("heavy"))
DATA = MODEL.createData()
# a well-conditioned capture-like pose (exp2_1's capture pose), base turned a little
JOINTS = np.array([0.18, 1.62, 1.56, -0.18, -1.51, 0.01])
Q = dyn.configuration((0.01, -0.02, 0.03), pin.Quaternion(pin.exp3(np.array([0.1, -0.2, 0.05]))).coeffs(),
                      JOINTS)


def _resolve(q=Q, linear=(0.03, -0.02, 0.04), angular=(0.0, 0.0, 0.0), mode="full", settings=None,
             limit=None, **kw):
    return rmrc.resolve_rates(MODEL, DATA, q, np.asarray(linear), np.asarray(angular),
                              settings=settings or CFG.rmrc,
                              speed_limit=ROBOT.velocity_limit if limit is None else limit,
                              joint_limit=ROBOT.joint_limit, mode=mode, **kw)


def _free_floating_tcp_twist(q, rates, dt=1e-4):
    """TCP twist (world) measured by integrating the free-floating kinematics (zero momentum):
    an independent check of what J* predicts."""
    vb = rmrc.base_rate_map(MODEL, DATA, q) @ rates
    q2 = pin.integrate(MODEL, q, np.concatenate([vb, rates]) * dt)
    p1, r1 = rmrc.tcp_pose(MODEL, DATA, q)
    p2, r2 = rmrc.tcp_pose(MODEL, DATA, q2)
    return np.concatenate([(p2 - p1) / dt, pin.log3(r2 @ r1.T) / dt])


@pytest.mark.parametrize("mode", ["full", "position", "position_axis"])
def test_rates_produce_the_desired_tcp_velocity_through_the_gjm(mode):
    v, w = np.array([0.03, -0.02, 0.04]), np.array([0.1, -0.05, 0.2])
    res = _resolve(linear=v, angular=w, mode=mode)
    assert res.status == "ok" and res.scale == 1.0
    measured = _free_floating_tcp_twist(Q, res.rates)
    np.testing.assert_allclose(measured[:3], v, atol=2e-4)
    if mode == "full":
        np.testing.assert_allclose(measured[3:], w, atol=2e-3)
    if mode == "position_axis":   # only the components across the tool axis are imposed
        perp = rmrc.perpendicular_basis(rmrc.tcp_pose(MODEL, DATA, Q)[1][:, 0])
        np.testing.assert_allclose(perp @ measured[3:], perp @ w, atol=2e-3)
    np.testing.assert_allclose(res.tcp_twist, measured, atol=3e-3)


def test_the_base_reacts_and_the_gjm_accounts_for_it():
    """The same rates through the fixed-base Jacobian would miss the target velocity."""
    res = _resolve(mode="position")
    _, j_m = dyn.jacobian_blocks(MODEL, DATA, Q)
    fixed_base_prediction = j_m[:3] @ res.rates
    assert np.linalg.norm(fixed_base_prediction - np.array([0.03, -0.02, 0.04])) > 5e-3
    assert np.linalg.norm(res.base_angular_velocity) > 1e-3


def test_redundancy_reduces_base_rotation():
    no_weight = dataclasses.replace(CFG.rmrc, base_rotation_weight=0.0)
    heavy_weight = dataclasses.replace(CFG.rmrc, base_rotation_weight=200.0)
    plain = _resolve(mode="position", settings=no_weight)
    weighted = _resolve(mode="position", settings=heavy_weight)
    # both realise the task ...
    np.testing.assert_allclose(plain.tcp_twist[:3], weighted.tcp_twist[:3], atol=1e-4)
    # ... the weighted one with a clearly slower base rotation
    assert np.linalg.norm(weighted.base_angular_velocity) < 0.5 * np.linalg.norm(plain.base_angular_velocity)


@pytest.mark.parametrize("payload", [False, True])
def test_uniform_scaling_respects_omega_and_keeps_the_direction(payload):
    limit = ROBOT.velocity_limit_payload if payload else ROBOT.velocity_limit
    v = np.array([0.6, -0.4, 0.5])          # far too fast for the servos
    res = _resolve(linear=v, mode="position", limit=limit)
    assert res.status == "speed_limited"
    assert np.all(np.abs(res.rates) <= CFG.rmrc.speed_fraction * limit + 1e-12)
    assert np.max(np.abs(res.rates) / limit) == pytest.approx(CFG.rmrc.speed_fraction)
    direction = res.tcp_twist[:3] / np.linalg.norm(res.tcp_twist[:3])
    np.testing.assert_allclose(direction, v / np.linalg.norm(v), atol=1e-3)


def test_the_advance_gives_way_first_when_the_speed_caps_bind():
    """resolve_rates_advance_last: a command too fast for the servos, mostly along the tool's
    advance axis. The part across the axis (and the rotation) is realised in full, the advance
    with the share s that the caps leave (a joint at its cap), where the uniform scaling cuts
    the alignment by the same factor as the advance. A command within the caps is resolve_rates'
    own (s = 1)."""
    axis = np.array([0.0, 0.6, 0.8])
    across = np.array([0.012, 0.0, 0.0])            # 1.2 cm/s of alignment, ⊥ axis
    v = across + 0.3 * axis                          # 30 cm/s of advance: far above ω
    w = np.array([0.0, 0.05, 0.0])
    uniform = _resolve(linear=v, angular=w)
    assert uniform.status == "speed_limited" and uniform.scale < 0.5
    res, share = rmrc.resolve_rates_advance_last(MODEL, DATA, Q, v, w, axis, settings=CFG.rmrc,
                                                 speed_limit=ROBOT.velocity_limit,
                                                 joint_limit=ROBOT.joint_limit)
    caps = CFG.rmrc.speed_fraction * ROBOT.velocity_limit
    assert np.all(np.abs(res.rates) <= caps + 1e-9)
    assert np.max(np.abs(res.rates) / caps) == pytest.approx(1.0)          # the share the caps leave
    assert 0.0 < share < 1.0
    measured = _free_floating_tcp_twist(Q, res.rates)
    lin = measured[:3]
    np.testing.assert_allclose(lin - np.dot(lin, axis) * axis, across, atol=5e-4)   # alignment in full
    assert np.dot(lin, axis) == pytest.approx(share * 0.3, rel=0.02)
    np.testing.assert_allclose(measured[3:], w, atol=3e-3)
    uniform_lin = uniform.tcp_twist[:3]
    assert np.linalg.norm(uniform_lin - np.dot(uniform_lin, axis) * axis) < 0.5 * 0.012
    slow = 0.01 * axis + across
    plain = _resolve(linear=slow, angular=w)
    res, share = rmrc.resolve_rates_advance_last(MODEL, DATA, Q, slow, w, axis, settings=CFG.rmrc,
                                                 speed_limit=ROBOT.velocity_limit,
                                                 joint_limit=ROBOT.joint_limit)
    assert plain.status == "ok" and share == 1.0
    np.testing.assert_array_equal(res.rates, plain.rates)


def test_the_advance_gives_way_within_a_joints_slow_zone_cap():
    """A joint inside its slow zone (j1 0.146 rad from its stop margin, heading towards it) has a
    lower cap than speed_fraction · ω while another joint binds the command (status
    speed_limited): the mixed rates keep it (uniform caps let j1 reach 0.277 rad/s, its cap
    0.249)."""
    joints = JOINTS.copy()
    joints[0] = 2.936
    q = dyn.configuration(joints=joints)
    axis = np.array([-0.9774, -0.0804, 0.1955])
    axis /= np.linalg.norm(axis)
    v = np.array([-0.00032, -0.01044, -0.00591]) + 0.3 * axis
    kw = dict(settings=CFG.rmrc, speed_limit=ROBOT.velocity_limit, joint_limit=ROBOT.joint_limit)
    res, share = rmrc.resolve_rates_advance_last(MODEL, DATA, q, v, np.zeros(3), axis, **kw)
    assert res.status == "speed_limited" and 0.0 < share < 1.0
    upper, lower = rmrc.joint_rate_caps(joints, ROBOT.velocity_limit, CFG.rmrc, ROBOT.joint_limit,
                                        CFG.rmrc.speed_fraction)
    assert upper[0] < CFG.rmrc.speed_fraction * ROBOT.velocity_limit[0]     # j1 in its slow zone
    assert np.all(res.rates <= upper + 1e-9) and np.all(-res.rates <= lower + 1e-9)
    assert res.rates[0] > 0.9 * upper[0]                                    # ... and at that cap


def test_dls_stays_bounded_at_a_singularity():
    """Stretched arm, wrist aligned (j5 = 0): the plain inverse blows up, DLS does not."""
    q = dyn.configuration(joints=[0.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    gjm = dyn.generalized_jacobian(MODEL, DATA, q)
    s = np.linalg.svd(gjm, compute_uv=False)
    assert s[-1] / s[0] < 0.01           # (nearly) singular in 6-D
    plain = np.linalg.pinv(gjm) @ np.array([0.05, 0, 0, 0, 0, 0.1])
    rates, _, lam = rmrc.weighted_dls(gjm, np.array([0.05, 0, 0, 0, 0, 0.1]), np.eye(6),
                                      CFG.rmrc.damping_max, CFG.rmrc.sigma_threshold)
    assert lam == pytest.approx(CFG.rmrc.damping_max, rel=0.05)
    # each singular direction's gain σ/(σ² + λ²) is at most 1/(2λ)
    v = np.array([0.05, 0, 0, 0, 0, 0.1])
    assert np.all(np.isfinite(rates)) and np.linalg.norm(rates) <= np.linalg.norm(v) / (2 * lam) + 1e-9
    assert np.linalg.norm(rates) < 0.5 * np.linalg.norm(plain)
    res = _resolve(q=q, linear=(0.05, 0.0, 0.0), angular=(0.0, 0.0, 0.1), mode="full")
    assert np.all(np.isfinite(res.rates)) and np.all(np.abs(res.rates) <= ROBOT.velocity_limit + 1e-12)
    assert res.condition > CFG.rmrc.condition_stop


def test_singularity_thresholds_slow_then_stop():
    assert rmrc.singularity_scale(10.0, 17.0, 30.0) == 1.0
    assert rmrc.singularity_scale(23.5, 17.0, 30.0) == pytest.approx(0.5)
    assert rmrc.singularity_scale(31.0, 17.0, 30.0) == 0.0
    # stretching the arm further (towards the singularity) from a near-singular pose is stopped,
    # folding it back (away) is not
    q = dyn.configuration(joints=[0.0, 0.6, 0.12, 0.0, -0.2, 0.0])
    tcp, _ = rmrc.tcp_pose(MODEL, DATA, q)
    shoulder = dyn.frame_pose(MODEL, DATA, q, "link2").translation
    out = (tcp - shoulder) / np.linalg.norm(tcp - shoulder)
    # 1 cm/s: slow enough that the speed caps do not bind (they would scale both alike)
    towards = _resolve(q=q, linear=0.01 * out, mode="position_axis")
    away = _resolve(q=q, linear=-0.01 * out, mode="position_axis")
    assert towards.condition > CFG.rmrc.condition_slowdown
    assert "slowdown" in towards.flags or "singular" in towards.flags
    assert towards.scale < 1.0
    assert "slowdown" not in away.flags and "singular" not in away.flags
    assert np.linalg.norm(away.rates) > np.linalg.norm(towards.rates)


def test_joint_limit_margins_freeze_and_slow_joints():
    lim = ROBOT.joint_limit
    stop = lim - CFG.rmrc.limit_stop_margin_rad
    joints = JOINTS.copy()
    joints[2] = stop + 0.01                      # j3 inside its stop margin
    q = dyn.configuration(joints=joints)
    # find a TCP velocity that the plain law would serve by driving j3 outwards
    gjm = dyn.generalized_jacobian(MODEL, DATA, q)
    v = gjm[:3] @ np.array([0, 0, 0.05, 0, 0, 0])
    res = _resolve(q=q, linear=v, mode="position")
    assert 2 in res.frozen and res.rates[2] == 0.0
    assert "joint_limit" in res.flags
    # the other joints take over (damped: the reduced arm is less dexterous)
    cos = res.tcp_twist[:3] @ v / np.linalg.norm(res.tcp_twist[:3]) / np.linalg.norm(v)
    assert cos > 0.95 and np.linalg.norm(res.tcp_twist[:3]) > 0.5 * np.linalg.norm(v)
    # inward motion of the same joint is allowed
    res_in = _resolve(q=q, linear=-v, mode="position")
    assert 2 not in res_in.frozen
    # in the slow zone the outward rate is capped in proportion to the room left
    joints[2] = stop - 0.5 * CFG.rmrc.limit_slow_zone_rad
    q = dyn.configuration(joints=joints)
    res = _resolve(q=q, linear=5 * v, mode="position")
    assert abs(res.rates[2]) <= 0.5 * CFG.rmrc.speed_fraction * ROBOT.velocity_limit[2] + 1e-9


def test_joint_space_rates_arrive_together_within_limits():
    cur, goal = np.array([0.0, 2.6, 2.6, 1.57, 0.0, 0.0]), np.array([0.2, 1.5, 2.0, 0.0, -1.5, 0.2])
    r = rmrc.joint_space_rates(cur, goal, ROBOT.velocity_limit_payload, 0.9, 2.0, ROBOT.joint_limit, 0.06)
    assert np.max(np.abs(r) / ROBOT.velocity_limit_payload) == pytest.approx(0.9)
    np.testing.assert_allclose(r / np.linalg.norm(r), (goal - cur) / np.linalg.norm(goal - cur))
    # a goal beyond the limits is clamped inside them
    r = rmrc.joint_space_rates(np.zeros(6), np.full(6, 4.0), ROBOT.velocity_limit, 1.0, 1.0, np.pi, 0.1)
    assert np.all(r > 0)
    # near the goal: no crawl below the cruise fraction
    r = rmrc.joint_space_rates(cur, cur + 1e-3, ROBOT.velocity_limit, 0.9, 2.0, np.pi, 0.06,
                               min_speed_fraction=0.2)
    assert np.max(np.abs(r) / ROBOT.velocity_limit) == pytest.approx(0.2)


def test_ik_reaches_a_pose_and_face_aligned_rotation_is_square():
    target = np.array([0.3, 0.0, 0.4])
    axis = np.array([0.0, 0.0, 1.0])
    r_d = rmrc.face_aligned_rotation(axis, np.array([0.1, 1.0, 0.0]))
    np.testing.assert_allclose(r_d @ r_d.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(r_d[:, 0], axis)
    assert abs(r_d[:, 1] @ np.array([0, 1.0, 0])) == pytest.approx(1.0)
    joints, pos_err, rot_err = rmrc.solve_ik(MODEL, DATA, [0.0, 1.2, 1.6, 0.0, -1.2, 0.0], target,
                                             settings=CFG.ik, joint_limit=ROBOT.joint_limit,
                                             target_rotation=r_d)
    assert pos_err < 2e-3 and rot_err < 0.01
    p, r = rmrc.tcp_pose(MODEL, DATA, dyn.configuration(joints=joints))
    np.testing.assert_allclose(p, target, atol=2e-3)
    assert rmrc.rotation_error(r, r_d) < 0.01
    assert np.all(np.abs(joints) <= ROBOT.joint_limit - CFG.ik.limit_margin_rad + 1e-12)


def test_cage_rotation_fits_the_cube_into_the_square_cage():
    half = ROBOT.cubesat_edge / 2
    # face-on: the face-aligned roll is the best fit, half extent = half the edge
    r, h = rmrc.cage_rotation([0.0, 0.0, 1.0], np.array([0.1, 1.0, 0.0]), np.eye(3), half)
    np.testing.assert_allclose(r, rmrc.face_aligned_rotation([0.0, 0.0, 1.0], np.array([0.1, 1.0, 0.0])))
    assert h == pytest.approx(half)
    # a cube yawed 45° met along the world z axis: the face-aligned choice keeps the cage square to
    # the faces, no roll can do better
    yaw = pin.exp3(np.array([0.0, 0.0, np.pi / 4]))
    _, h = rmrc.cage_rotation([0.0, 0.0, 1.0], np.array([0.0, 1.0, 0.0]), yaw, half)
    assert h == pytest.approx(half)
    # tilted 20° along a face diagonal: no roll fits the cube tighter (brute force over 0.5°)
    tilt = pin.exp3(np.array([1.0, -1.0, 0.0]) / np.sqrt(2) * np.radians(20.0)) @ np.array([0.0, 0.0, 1.0])
    aligned = rmrc.face_aligned_rotation(tilt, np.array([0.0, 1.0, 0.0]))
    h_aligned = half * np.max(np.abs(aligned[:, 1:].T).sum(axis=1))
    r, h = rmrc.cage_rotation(tilt, np.array([0.0, 1.0, 0.0]), np.eye(3), half)
    np.testing.assert_allclose(r[:, 0], tilt, atol=1e-12)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert h <= h_aligned + 1e-12 and h == pytest.approx(half * np.max(np.abs(r[:, 1:].T).sum(axis=1)))
    rolls = [aligned @ pin.exp3(np.array([a, 0.0, 0.0])) for a in np.radians(np.arange(0.0, 90.0, 0.5))]
    best = min(half * np.max(np.abs(x[:, 1:].T).sum(axis=1)) for x in rolls)
    assert best - 1e-4 <= h < best + 0.001 + 1e-4     # the face-aligned roll is kept within 1 mm
    assert h < 0.07 - CFG.approach.fit_margin_m          # it fits the 0.14 m cage


def test_the_scalar_vector_helpers_agree_with_numpy():
    """The planner's 3-vector helpers (written on floats to shed numpy's per-call overhead) give
    numpy's values, the degenerate cases included; the base rows of the mass matrix are CRBA's
    upper triangle, mirrored."""
    rng = np.random.default_rng(3)
    for a, b in rng.normal(size=(20, 2, 3)):
        assert rmrc.norm(a) == np.linalg.norm(a)
        np.testing.assert_allclose(rmrc.cross3(a, b), np.cross(a, b), rtol=0, atol=1e-15)
        ua, ub = a / np.linalg.norm(a), b / np.linalg.norm(b)
        angle = np.arctan2(np.linalg.norm(np.cross(ua, ub)), ua @ ub)
        assert rmrc.axis_angle_error(ua, ub) == pytest.approx(angle, abs=1e-12)
        rate = rmrc.axis_alignment_rate(a, b, 2.0, 0.5)
        np.testing.assert_allclose(rate, np.cross(ua, ub) / np.linalg.norm(np.cross(ua, ub)) * min(2 * angle, 0.5),
                                   atol=1e-12)
        basis = rmrc.perpendicular_basis(a)
        np.testing.assert_allclose(basis @ basis.T, np.eye(2), atol=1e-12)
        np.testing.assert_allclose(basis @ ua, 0.0, atol=1e-12)
    x = np.array([1.0, 0.0, 0.0])
    np.testing.assert_array_equal(rmrc.axis_alignment_rate(x, x, 1.0, 1.0), np.zeros(3))
    turn = rmrc.axis_alignment_rate(x, -x, 1.0, 0.7)          # opposite: any perpendicular axis, capped
    assert np.linalg.norm(turn) == pytest.approx(0.7) and abs(turn @ x) < 1e-12
    assert np.all(np.isnan(rmrc.perpendicular_basis(np.zeros(3))))
    for q in (Q, dyn.configuration(joints=rng.uniform(-3, 3, 6))):
        upper = pin.crba(MODEL, DATA, q).copy()
        full = np.triu(upper) + np.triu(upper, 1).T
        np.testing.assert_array_equal(dyn.mass_matrix(MODEL, DATA, q), full)
        h_b, h_bm = dyn.base_blocks(MODEL, DATA, q)
        np.testing.assert_array_equal(h_b, full[:6, :6])
        np.testing.assert_array_equal(h_bm, full[:6, 6:])


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError):
        _resolve(linear=(np.nan, 0, 0))
    with pytest.raises(dyn.ModelError):
        _resolve(q=np.full(13, np.nan))


# ------------------------------------------------------------------ the controller config loader
def test_presets_load_with_the_study_gains():
    study = load_controller_config(preset="study")
    assert (study.servo.lateral.kp, study.servo.lateral.ki, study.servo.lateral.kd) == (0.1, 0.01, 0.01)
    assert (study.servo.depth.kp, study.servo.depth.ki, study.servo.depth.kd) == (0.1, 0.01, 0.01)
    assert (study.servo.vertical.kp, study.servo.vertical.ki, study.servo.vertical.kd) == (0.15, 0.0, 0.01)
    assert CFG.preset == "default" and CFG.servo.lateral.kp > study.servo.lateral.kp
    assert (CFG.rmrc.condition_slowdown, CFG.rmrc.condition_stop) == (17.0, 30.0)
    assert study.rmrc == CFG.rmrc            # only the gains differ


@pytest.mark.parametrize("path, value, match", [
    (("common", "rmrc", "damping_max"), -1.0, "rmrc.damping_max"),
    (("common", "rmrc", "joint_weights"), [1, 1, 1], "rmrc.joint_weights"),
    (("common", "servo", "lateral", "kp"), "fast", "servo.lateral.kp"),
    (("common", "capture", "dwell_s"), float("nan"), "capture.dwell_s"),
    (("common", "capture", "max_attempts"), 1.5, "capture.max_attempts"),
    (("common", "scan", "joints"), ["j4", "j9"], "scan.joints"),
    (("common", "scan", "waypoints"), [[2.6, 2.6, 0.0]], r"scan.waypoints\[0\]"),
    (("common", "scan", "rescan_joints"), "j4", "scan.rescan_joints"),
    (("common", "scan", "rescan_waypoints"), [], "scan.rescan_waypoints"),
    (("common", "scan", "backoff_stall_s"), -1.0, "scan.backoff_stall_s"),
    (("common", "scan", "settle_look_after_s"), -0.3, "scan.settle_look_after_s"),
    (("common", "scan", "settle_look_gain"), "fast", "scan.settle_look_gain"),
    (("common", "servo", "retreat_clearance_m"), 0.01, "servo.retreat_clearance_m"),
    (("common", "servo", "follow_plan_leg_speed"), "yes", "servo.follow_plan_leg_speed"),
    (("common", "servo", "follow_plan_leg_speed"), 1, "servo.follow_plan_leg_speed"),
    (("common", "approach", "directions"), [[0, 0, 0]], r"approach.directions\[0\]"),
    (("common", "rmrc", "condition_stop"), 10.0, "condition_stop"),
    (("common", "approach", "extra_tilts_rad"), [0.1], "extra_tilts_rad"),
    (("common", "approach", "extra_tilts_rad"), "0.3", "extra_tilts_rad"),
    (("common", "approach", "fallback_tilts_rad"), [0.25], "fallback_tilts_rad"),
    (("common", "approach", "slow_leg_fractions"), [1.0], "slow_leg_fractions"),
    (("common", "approach", "slow_leg_fractions"), [0.5, 0.5], "slow_leg_fractions"),
    (("common", "approach", "slow_leg_fractions"), [0.0], "slow_leg_fractions"),
    (("common", "estimate", "velocity_max_std_m"), 0.0, "estimate.velocity_max_std_m"),
    (("common", "estimate", "orientation_fallback_std_rad"), 0.02, "estimate.orientation_fallback_std_rad"),
    (("common", "estimate", "orientation_reject_sigma"), 0.0, "estimate.orientation_reject_sigma"),
    (("common", "approach", "refit_margin_m"), -0.001, "approach.refit_margin_m"),
    (("common", "approach", "plan_workers"), -1, "approach.plan_workers"),
    (("common", "approach", "plan_workers"), 1.5, "approach.plan_workers"),
    (("common", "rmrc", "dampnig_max"), 0.1, "dampnig_max"),
    (("presets", "study", "servo", "latteral"), {}, "latteral"),
])
def test_malformed_values_name_the_key(path, value, match):
    raw = load_controller_yaml()
    node = raw
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with pytest.raises(ConfigError, match=match):
        parse_controller_config(raw, "study" if path[0] == "presets" else None, "test.yaml")
    with pytest.raises(ConfigError, match="preset 'fastest' unknown"):
        parse_controller_config(load_controller_yaml(), "fastest")
