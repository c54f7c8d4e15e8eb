"""Free-floating dynamics (Pinocchio) validated against PyBullet, checks 1-5 of the foundation."""
import numpy as np
import pybullet
import pytest

from procan_ros import dynamics as dyn
from procan_ros import dynamics_validation as val
from procan_ros.bullet_robot import BulletRobot, connect_zero_g
from procan_ros.robot_config import load_robot_config

CFG = load_robot_config()
PRESETS = {name: CFG.base_mass(name) for name in ("light", "heavy")}


@pytest.mark.parametrize("preset", PRESETS)
def test_1_forward_kinematics_matches_pybullet(preset):
    r = val.check_forward_kinematics(PRESETS[preset], n=20)
    assert r["max_position_error_m"] < 1e-6
    assert r["max_rotation_error_rad"] < 1e-6


@pytest.mark.parametrize("preset", PRESETS)
def test_2_pybullet_conserves_momentum_and_com(preset):
    r = val.check_momentum_conservation(PRESETS[preset], duration=5.0)
    assert r["rate_hz"] >= 1000
    assert r["peak_arm_linear_momentum"] > 0.01  # the arm really moved
    assert r["linear_drift_ratio"] < 1e-3
    assert r["angular_drift_ratio"] < 1e-3
    assert r["com_excursion_m"] < 1e-3


@pytest.mark.parametrize("preset", PRESETS)
def test_3_generalized_jacobian_predicts_tcp_twist(preset):
    r = val.check_gjm_twist(PRESETS[preset], n=10)
    assert r["max_tcp_twist_rel_error"] < 0.01


@pytest.mark.parametrize("preset", PRESETS)
def test_4_base_twist_and_attitude_from_momentum(preset):
    r = val.check_base_twist(PRESETS[preset], duration=2.0)
    assert r["max_base_twist_rel_error"] < 0.01
    assert r["attitude_change_bullet_rad"] > 0.01  # the base really turned
    assert r["attitude_change_rel_error"] < 0.02


@pytest.mark.parametrize("preset", PRESETS)
def test_4b_nonzero_initial_momentum(preset):
    r = val.check_initial_momentum(PRESETS[preset])
    assert r["initial_momentum_norm"] > 0.05
    assert r["max_base_twist_rel_error"] < 0.01
    assert r["max_tcp_twist_rel_error"] < 0.01


def test_5_massive_base_gives_fixed_base_jacobian():
    r = val.check_massive_base((1e6, 1e8))
    # the residual is the base's physical reaction and falls as 1/m (same box, denser)
    assert r["scaled_difference_1e+06kg"] == pytest.approx(r["scaled_difference_1e+08kg"], rel=0.01)
    assert r["max_abs_difference_1e+06kg"] < 1e-4
    assert r["max_abs_difference_1e+08kg"] < 1e-6


def test_gjm_differs_from_fixed_base_for_a_light_base():
    # guards the checks above against a J* that is silently J_m
    model = dyn.build_model(CFG.base_mass("light"))
    data = model.createData()
    q = dyn.configuration(joints=val.START_JOINTS)
    j_star = dyn.generalized_jacobian(model, data, q)
    _, j_m = dyn.jacobian_blocks(model, data, q)
    assert np.abs(j_star - j_m).max() > 0.05


@pytest.mark.parametrize("preset", ["light", "heavy"])
def test_base_rate_maps_are_the_per_configuration_maps_to_the_bit(preset):
    """dynamics.base_rate_maps (one batched solve, the base pose left out) gives at each joint
    configuration what rmrc.base_rate_map gives at that configuration with any base pose."""
    import pinocchio as pin
    from procan_ros import rmrc
    model = dyn.build_model(PRESETS[preset])
    data = model.createData()
    rng = np.random.default_rng(3)
    joints = rng.uniform(-np.pi, np.pi, (25, 6))
    maps = dyn.base_rate_maps(model, data, joints)
    assert maps.shape == (25, 6, 6)
    for row, b_map in zip(joints, maps):
        turned = pin.Quaternion(pin.exp3(rng.normal(0.0, 0.7, 3))).coeffs()
        q = dyn.configuration(rng.normal(0.0, 0.1, 3), turned, row)
        assert np.array_equal(b_map, rmrc.base_rate_map(model, data, q))
    with pytest.raises(dyn.ModelError, match="NaN"):
        dyn.base_rate_maps(model, data, [[0.0, np.nan, 0.0, 0.0, 0.0, 0.0]])


def test_free_flying_inertia_is_symmetric_positive_and_below_fixed_base():
    model = dyn.build_model(CFG.base_mass("light"))
    data = model.createData()
    q = dyn.configuration(joints=val.START_JOINTS)
    h_star = dyn.free_flying_inertia(model, data, q)
    _, _, h_m = dyn.momentum_blocks(model, data, q)
    np.testing.assert_allclose(h_star, h_star.T, atol=1e-12)
    assert np.linalg.eigvalsh(h_star).min() > 0
    assert np.linalg.eigvalsh(h_m - h_star).min() > -1e-12  # a free base only lowers inertia


@pytest.mark.parametrize("mass", [CFG.base_mass("light"), 7.0])
def test_base_mass_is_identical_in_pinocchio_and_pybullet(mass):
    model = dyn.build_model(mass)
    client = connect_zero_g()
    try:
        robot = BulletRobot.load(client, dyn.robot_urdf_text(mass))
        info = pybullet.getDynamicsInfo(robot.body, -1, physicsClientId=client)
    finally:
        pybullet.disconnect(client)
    base = model.inertias[model.getJointId("root_joint")]
    assert base.mass == pytest.approx(mass)
    assert info[0] == pytest.approx(mass)
    np.testing.assert_allclose(np.diag(base.inertia), info[2], rtol=1e-9)
    assert dyn.total_mass(model) == pytest.approx(mass + 1.281, abs=1e-4)


def test_bad_inputs_are_named(tmp_path):
    with pytest.raises(dyn.ModelError, match="not found"):
        dyn.build_model(urdf=tmp_path / "missing.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><link name='base_link'>")
    with pytest.raises(dyn.ModelError, match="not valid XML"):
        dyn.build_model(urdf=bad)
    for mass in (0.0, -1.0, float("nan"), "heavy"):
        with pytest.raises(dyn.ModelError, match="base_mass"):
            dyn.build_model(mass)
    model = dyn.build_model()
    data = model.createData()
    with pytest.raises(dyn.ModelError, match="joints must have 6"):
        dyn.configuration(joints=[0, 0, 0])
    with pytest.raises(dyn.ModelError, match="NaN"):
        dyn.configuration(joints=[0, 0, float("nan"), 0, 0, 0])
    q = dyn.configuration()
    with pytest.raises(dyn.ModelError, match="joint_rates"):
        dyn.base_twist(model, data, q, [0.1] * 5)
    with pytest.raises(dyn.ModelError, match="q must have 13"):
        dyn.generalized_jacobian(model, data, q[:12])
    with pytest.raises(dyn.ModelError, match="frame 'nose'"):
        dyn.generalized_jacobian(model, data, q, "nose")
