"""MotionPlanner's free-floating path prediction (procan_ros/motion_planner.py), no ROS."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from procan_ros import dynamics as dyn
from procan_ros import rmrc
from procan_ros.controller_config import load_controller_config
from procan_ros.motion_planner import MotionPlanner
from procan_ros.robot_config import load_robot_config

ROBOT = load_robot_config()
CFG = load_controller_config()
CFG = replace(CFG, approach=replace(CFG.approach, plan_workers=0))


def stepwise(planner, q0, waypoints, limit, payload=False):
    """The prediction one rmrc.free_floating_step at a time (what simulate_path lays out in
    advance): (final q, max base rotation rad, duration s)."""
    ap = planner.cfg.approach
    caps = ap.speed_fraction * np.asarray(limit, dtype=float)
    model, data = (planner.payload_model, planner.payload_data) if payload else (planner.model, planner.data)
    q = q0.copy()
    rot_max, duration = rmrc.base_rotation_angle(q), 0.0
    for wp in waypoints:
        for _ in range(400):
            diff = wp - q[7:]
            t_left = float(np.max(np.abs(diff) / caps))
            if t_left < 1e-4:
                break
            step = min(ap.predict_step_s, t_left)
            q = rmrc.free_floating_step(model, data, q, diff / t_left, step)
            duration += step
            rot_max = max(rot_max, rmrc.base_rotation_angle(q))
    return q, rot_max, duration


@pytest.mark.parametrize("preset", ["light", "heavy"])
def test_simulate_path_is_the_step_by_step_prediction_to_the_bit(preset):
    """The joints' steps of a straight line are laid out first and the base's reaction at all of
    them solved at once: the same final configuration, rotation and duration as integrating one
    free-floating step at a time, with and without the payload."""
    planner = MotionPlanner(ROBOT, CFG, ROBOT.base_mass(preset))
    rng = np.random.default_rng(11)
    for k in range(12):
        turned = pin.Quaternion(pin.exp3(rng.normal(0.0, 0.3, 3))).coeffs()
        q0 = dyn.configuration(rng.normal(0.0, 0.01, 3), turned, rng.uniform(-3.0, 3.0, 6))
        waypoints = [rng.uniform(-3.0, 3.0, 6) for _ in range(1 + k % 2)]
        payload = k % 3 == 0
        limit = ROBOT.velocity_limit_payload if payload else ROBOT.velocity_limit
        q, rot, _, duration = planner.simulate_path(q0, waypoints, limit, payload=payload)
        q_ref, rot_ref, duration_ref = stepwise(planner, q0, waypoints, limit, payload)
        assert np.array_equal(q, q_ref) and rot == rot_ref and duration == duration_ref
        assert duration > 0.0
