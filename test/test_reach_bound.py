"""The free-floating reach bound (procan_ros/reach_bound.py): |TCP − CoM| over joint space."""
import numpy as np
import pytest

from procan_ros import dynamics as dyn
from procan_ros.controller_config import ReachSettings, load_controller_config
from procan_ros.reach_bound import ReachBound, _distance_and_gradient, reach_bound, scenario_reach, \
    tcp_com_distance
from procan_ros.robot_config import load_robot_config
from procan_ros.scenario import load_scenario

ROBOT = load_robot_config()
FAST = ReachSettings(samples=120, refine=3, seed=3)   # the shipped settings: config/controller.yaml


@pytest.fixture(scope="module")
def bounds():
    out = {}
    for preset in ("light", "heavy"):
        mass = ROBOT.base_mass(preset)
        model = dyn.build_model(mass)
        out[preset] = (reach_bound(model, model.createData(), ROBOT.joint_limit, FAST, mass), model)
    return out


def test_distance_is_independent_of_the_base_pose_and_gradient_is_right(bounds):
    _, model = bounds["heavy"]
    data = model.createData()
    joints = np.array([0.3, 1.2, 0.8, -0.4, 0.9, 0.2])
    q = dyn.configuration((0.1, -0.2, 0.05), (0.2, -0.1, 0.3, 0.9), joints)
    d_moved = np.linalg.norm(dyn.frame_pose(model, data, q, "tcp").translation - dyn.center_of_mass(model, data, q))
    assert d_moved == pytest.approx(tcp_com_distance(model, data, joints), abs=1e-12)
    r, grad = _distance_and_gradient(model, data, joints)
    eps = 1e-6
    fd = [(tcp_com_distance(model, data, joints + eps * e) - tcp_com_distance(model, data, joints - eps * e)) / (2 * eps)
          for e in np.eye(6)]
    np.testing.assert_allclose(grad, fd, atol=1e-6)


@pytest.mark.parametrize("preset, r_max", [("light", 0.560), ("heavy", 0.668)])
def test_bound_values_and_extremes(bounds, preset, r_max):
    bound, model = bounds[preset]
    data = model.createData()
    assert bound.r_max == pytest.approx(r_max, abs=0.003)
    assert bound.r_min == pytest.approx(0.0, abs=0.01)      # the arm can fold the TCP onto the CoM
    assert tcp_com_distance(model, data, bound.joints_max) == pytest.approx(bound.r_max, abs=1e-9)
    rng = np.random.default_rng(0)
    samples = rng.uniform(-np.pi, np.pi, size=(200, 6))
    assert max(tcp_com_distance(model, data, s) for s in samples) <= bound.r_max + 1e-9
    # a local maximum: small perturbations inside the box do not go further
    for _ in range(20):
        j = np.clip(bound.joints_max + rng.normal(0, 0.05, 6), -np.pi, np.pi)
        assert tcp_com_distance(model, data, j) <= bound.r_max + 1e-9
    # the heavier base moves less, so the arm reaches further from the (fixed) CoM
    if preset == "heavy":
        assert bound.r_max > bounds["light"][0].r_max


@pytest.mark.parametrize("name, distance, margin", [
    ("exp1", 0.321, 0.239), ("exp2", 0.459, 0.101), ("exp2_1", 0.489, 0.179), ("exp4", 0.602, 0.066)])
def test_study_scenarios_are_inside_the_bound(bounds, name, distance, margin):
    sc = load_scenario(name, ROBOT)
    preset = "light" if sc.base_mass < 5 else "heavy"
    info = scenario_reach(sc, FAST, ROBOT, bounds[preset][0])
    assert info["target_distance_from_com_m"] == pytest.approx(distance, abs=0.002)
    assert info["inside"] and info["margin_m"] == pytest.approx(margin, abs=0.004)


def test_a_target_beyond_reach_is_outside(tmp_path, bounds):
    path = tmp_path / "far.yaml"
    path.write_text("name: far\ntarget: {position_m: [0.5, 0.0, 0.6]}\nbase_mass: heavy\n")
    info = scenario_reach(load_scenario(str(path), ROBOT), FAST, ROBOT, bounds["heavy"][0])
    assert not info["inside"] and info["margin_m"] < -0.1
    bound = bounds["heavy"][0]
    com = np.array(info["com_m"])
    closest = bound.closest_reachable([0.5, 0.0, 0.6], com)
    assert np.linalg.norm(closest - com) == pytest.approx(bound.r_max)
    assert bound.inside(0.3) and not bound.inside(0.7) and bound.margin(0.7) < 0


def test_shipped_settings_are_valid():
    reach = load_controller_config().reach
    assert reach.samples >= FAST.samples and reach.refine >= FAST.refine
    assert isinstance(ReachBound(0, 1, np.zeros(6), np.zeros(6), 1.0).margin(0.5), float)
