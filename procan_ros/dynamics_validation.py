"""Validate the Pinocchio free-floating model against the PyBullet physics engine.

Each check runs PyBullet (zero gravity, no damping) and compares what the engine does with
what :mod:`procan_ros.dynamics` predicts; each returns its measured figures so tests assert
on them and ``procan validate`` prints them:

1. :func:`check_forward_kinematics` — frame poses at random configurations.
2. :func:`check_momentum_conservation` — engine momentum and CoM during a joint motion.
3. :func:`check_gjm_twist` — TCP twist predicted by J* vs the engine's, joints started from rest.
4. :func:`check_base_twist` — base twist from momentum vs the engine's, and the attitude
   change integrated over a motion.
5. :func:`check_massive_base` — with a 1e6 kg base, J* equals the fixed-base J_m.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Dict, List

import numpy as np
import pinocchio as pin
import pybullet

from procan_ros import dynamics as dyn
from procan_ros.bullet_robot import BulletRobot, connect_zero_g
from procan_ros.robot_config import load_robot_config

FK_FRAMES = ("link1", "link2", "link3", "link4", "link5", "link6",
             "tool", "tcp", "camera_optical", "laser")


@dataclass
class Setup:
    """A Pinocchio model and a PyBullet robot loaded from the same URDF text."""

    model: pin.Model
    data: pin.Data
    robot: BulletRobot
    base_mass: float

    def close(self):
        pybullet.disconnect(self.robot.client)


def make_setup(base_mass: float, time_step: float = 1e-3) -> Setup:
    text = dyn.robot_urdf_text(base_mass)
    model = dyn.build_model(base_mass)
    client = connect_zero_g(time_step)
    return Setup(model, model.createData(), BulletRobot.load(client, text), base_mass)


def random_state(rng: np.random.Generator, limit: float = np.pi):
    """A random base pose (within 0.3 m, any attitude) and joint configuration."""
    pos = rng.uniform(-0.3, 0.3, 3)
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    joints = rng.uniform(-limit, limit, 6)
    return pos, quat, joints


def rotation_error(quat_a, quat_b) -> float:
    """Angle (rad) between two orientations given as quaternions x y z w."""
    ra = pin.Quaternion(np.asarray(quat_a)).toRotationMatrix()
    rb = pin.Quaternion(np.asarray(quat_b)).toRotationMatrix()
    return float(np.linalg.norm(pin.log3(ra.T @ rb)))


def check_forward_kinematics(base_mass: float, n: int = 20, seed: int = 1) -> Dict[str, float]:
    """Max position (m) and rotation (rad) error of FK_FRAMES over ``n`` random configurations."""
    s = make_setup(base_mass)
    rng = np.random.default_rng(seed)
    pos_err = rot_err = 0.0
    try:
        for _ in range(n):
            pos, quat, joints = random_state(rng)
            s.robot.reset(pos, quat, joints)
            q = dyn.configuration(pos, quat, joints)
            pin.forwardKinematics(s.model, s.data, q)
            pin.updateFramePlacements(s.model, s.data)
            for name in FK_FRAMES:
                oMf = s.data.oMf[dyn.frame_id(s.model, name)]
                p_bullet, q_bullet = s.robot.frame_pose(name)
                pos_err = max(pos_err, float(np.linalg.norm(oMf.translation - p_bullet)))
                rot_err = max(rot_err, rotation_error(pin.Quaternion(oMf.rotation).coeffs(), q_bullet))
    finally:
        s.close()
    return {"configurations": n, "frames": len(FK_FRAMES), "max_position_error_m": pos_err,
            "max_rotation_error_rad": rot_err}


def joint_rate_profile(t: float, cfg=None) -> np.ndarray:
    """A smooth joint-rate command (rad/s) within the servo limits: sines, ramped in over 0.5 s."""
    cfg = cfg or load_robot_config()
    amp = np.minimum(0.8 * cfg.velocity_limit, 2.0)
    freq = np.array([0.23, 0.31, 0.37, 0.41, 0.53, 0.61])
    ramp = 0.5 * (1 - np.cos(np.pi * min(t / 0.5, 1.0)))
    return ramp * amp * np.sin(2 * np.pi * freq * t + np.arange(6))


START_JOINTS = np.array([0.3, 1.2, 1.9, -0.4, 0.6, 0.2])


MOMENTUM_CHECK_STEP = 1.0 / 8000  # drift is first order in the step: 4.4e-3 of peak at 1 kHz


def check_momentum_conservation(base_mass: float, time_step: float = MOMENTUM_CHECK_STEP,
                                duration: float = 5.0, sample_period: float = 1e-3
                                ) -> Dict[str, float]:
    """Drive the joints for ``duration`` s from rest; report momentum drift relative to the
    peak arm momentum and the system CoM excursion, all from PyBullet's own states
    (sampled every ``sample_period`` s)."""
    cfg = load_robot_config()
    s = make_setup(base_mass, time_step)
    try:
        s.robot.reset((0, 0, 0), (0, 0, 0, 1), START_JOINTS)
        p0, l0, com0, _ = s.robot.momentum_and_com()
        arm = s.robot.arm_link_indices()
        dp = dl = dcom = p_arm_peak = l_arm_peak = 0.0
        steps = int(round(duration / time_step))
        every = max(1, int(round(sample_period / time_step)))
        for k in range(steps):
            s.robot.drive_velocities(joint_rate_profile(k * time_step, cfg), cfg.effort_limit)
            s.robot.step()
            if (k + 1) % every:
                continue
            p, l, com, _ = s.robot.momentum_and_com()
            pa, la, _, _ = s.robot.momentum_and_com(arm)
            dp, dl = max(dp, np.linalg.norm(p - p0)), max(dl, np.linalg.norm(l - l0))
            dcom = max(dcom, np.linalg.norm(com - com0))
            p_arm_peak = max(p_arm_peak, np.linalg.norm(pa))
            # the arm's angular momentum about the (fixed) system CoM
            l_arm_peak = max(l_arm_peak, np.linalg.norm(la - np.cross(com0, pa)))
    finally:
        s.close()
    return {"rate_hz": 1.0 / time_step, "duration_s": duration,
            "peak_arm_linear_momentum": float(p_arm_peak),
            "peak_arm_angular_momentum": float(l_arm_peak),
            "linear_momentum_drift": float(dp), "angular_momentum_drift": float(dl),
            "linear_drift_ratio": float(dp / p_arm_peak), "angular_drift_ratio": float(dl / l_arm_peak),
            "com_excursion_m": float(dcom)}


def check_gjm_twist(base_mass: float, n: int = 10, seed: int = 2, spin_up_steps: int = 20,
                    time_step: float = 1e-3) -> Dict[str, float]:
    """From rest at random configurations, run the joints at constant random rates and compare
    the TCP twist measured in PyBullet with J*·θ̇ (θ̇, q as measured). Relative error = |Δ|/|V|."""
    cfg = load_robot_config()
    s = make_setup(base_mass, time_step)
    rng = np.random.default_rng(seed)
    errors, base_errors = [], []
    try:
        for _ in range(n):
            _, quat, joints = random_state(rng, limit=2.5)
            rates = rng.uniform(-0.8, 0.8, 6) * np.minimum(cfg.velocity_limit, 2.0)
            s.robot.reset((0, 0, 0), quat, joints)
            for _ in range(spin_up_steps):
                s.robot.drive_velocities(rates, 10 * cfg.effort_limit)
                s.robot.step()
            q = s.robot.pinocchio_q()
            theta_dot = s.robot.joint_state()[1]
            measured = s.robot.frame_twist("tcp")
            predicted = dyn.generalized_jacobian(s.model, s.data, q, "tcp") @ theta_dot
            errors.append(np.linalg.norm(predicted - measured) / np.linalg.norm(measured))
            vb = dyn.base_twist_world(s.model, q, dyn.base_twist(s.model, s.data, q, theta_dot))
            vb_measured = s.robot.frame_twist("base_link")
            base_errors.append(np.linalg.norm(vb - vb_measured) / np.linalg.norm(vb_measured))
    finally:
        s.close()
    return {"samples": n, "max_tcp_twist_rel_error": float(max(errors)),
            "median_tcp_twist_rel_error": float(np.median(errors)),
            "max_base_twist_rel_error": float(max(base_errors))}


def check_base_twist(base_mass: float, duration: float = 2.0,
                     time_step: float = 1e-3) -> Dict[str, float]:
    """During a joint motion from rest: base twist from momentum vs PyBullet's (max relative
    error over the run), and the base attitude change integrated from the predicted twist vs
    the engine's attitude change (relative error at the end)."""
    cfg = load_robot_config()
    s = make_setup(base_mass, time_step)
    try:
        s.robot.reset((0, 0, 0), (0, 0, 0, 1), START_JOINTS)
        q_pred = s.robot.pinocchio_q()
        quat0 = q_pred[3:7].copy()
        twist_err, steps = 0.0, int(round(duration / time_step))
        for k in range(steps):
            s.robot.drive_velocities(joint_rate_profile(k * time_step, cfg), 10 * cfg.effort_limit)
            s.robot.step()
            theta, theta_dot, _ = s.robot.joint_state()
            # integrate our base pose with the twist predicted at the step's start configuration
            vb = dyn.base_twist(s.model, s.data, q_pred, theta_dot)
            q_pred = pin.integrate(s.model, q_pred, np.concatenate([vb, theta_dot]) * time_step)
            q_pred[7:] = theta
            q_now = s.robot.pinocchio_q()
            if k * time_step >= 0.25:  # once the motion is under way (ratios are ill-posed at 0)
                vb_now = dyn.base_twist_world(s.model, q_now,
                                              dyn.base_twist(s.model, s.data, q_now, theta_dot))
                measured = s.robot.frame_twist("base_link")
                twist_err = max(twist_err,
                                np.linalg.norm(vb_now - measured) / np.linalg.norm(measured))
        quat_bullet = s.robot.base_state()[1]
        change_bullet = rotation_error(quat0, quat_bullet)
        change_pred = rotation_error(quat0, q_pred[3:7])
        attitude_err = rotation_error(q_pred[3:7], quat_bullet) / change_bullet
    finally:
        s.close()
    return {"duration_s": duration, "max_base_twist_rel_error": float(twist_err),
            "attitude_change_bullet_rad": float(change_bullet),
            "attitude_change_predicted_rad": float(change_pred),
            "attitude_change_rel_error": float(attitude_err)}


def check_initial_momentum(base_mass: float, duration: float = 0.5, time_step: float = 1e-3
                           ) -> Dict[str, float]:
    """The base starts tumbling (non-zero momentum L0) while the joints move: the base twist
    H_b⁻¹(L0 − H_bm θ̇) and the TCP twist J*θ̇ + J_b H_b⁻¹ L0 vs PyBullet, max relative error."""
    cfg = load_robot_config()
    s = make_setup(base_mass, time_step)
    try:
        s.robot.reset((0, 0, 0), (0, 0, 0, 1), START_JOINTS,
                      base_linear=(0.01, -0.02, 0.005), base_angular=(0.05, 0.02, -0.04))
        q0 = s.robot.pinocchio_q()
        twist0 = s.robot.frame_twist("base_link")
        rot0 = pin.XYZQUATToSE3(q0[:7]).rotation
        v0 = np.concatenate([rot0.T @ twist0[:3], rot0.T @ twist0[3:], np.zeros(6)])
        momentum = dyn.system_momentum(s.model, s.data, q0, v0)
        base_err = tcp_err = 0.0
        for k in range(int(round(duration / time_step))):
            s.robot.drive_velocities(joint_rate_profile(0.5 + k * time_step, cfg), 10 * cfg.effort_limit)
            s.robot.step()
            q = s.robot.pinocchio_q()
            theta_dot = s.robot.joint_state()[1]
            vb = dyn.base_twist(s.model, s.data, q, theta_dot, momentum)
            measured = s.robot.frame_twist("base_link")
            predicted = dyn.base_twist_world(s.model, q, vb)
            base_err = max(base_err, np.linalg.norm(predicted - measured) / np.linalg.norm(measured))
            j_b, j_m = dyn.jacobian_blocks(s.model, s.data, q, "tcp")
            tcp_pred = j_m @ theta_dot + j_b @ vb
            tcp_meas = s.robot.frame_twist("tcp")
            tcp_err = max(tcp_err, np.linalg.norm(tcp_pred - tcp_meas) / np.linalg.norm(tcp_meas))
    finally:
        s.close()
    return {"initial_momentum_norm": float(np.linalg.norm(momentum)),
            "max_base_twist_rel_error": float(base_err), "max_tcp_twist_rel_error": float(tcp_err)}


def check_massive_base(masses=(1e6, 1e8), n: int = 10, seed: int = 3) -> Dict[str, float]:
    """Max |J* − J_m| over random configurations for very heavy bases.

    The base keeps its box geometry, so its inertia grows with its mass and the residual
    (the base's reaction to a 1.3 kg arm) falls as 1/m: ``scaled_difference`` = m·|J* − J_m|
    should be the same for every mass.
    """
    out = {}
    for mass in masses:
        model = dyn.build_model(mass)
        data = model.createData()
        rng = np.random.default_rng(seed)
        err = 0.0
        for _ in range(n):
            pos, quat, joints = random_state(rng)
            q = dyn.configuration(pos, quat, joints)
            j_star = dyn.generalized_jacobian(model, data, q, "tcp")
            _, j_m = dyn.jacobian_blocks(model, data, q, "tcp")
            err = max(err, float(np.abs(j_star - j_m).max()))
        out[f"max_abs_difference_{mass:.0e}kg"] = err
        out[f"scaled_difference_{mass:.0e}kg"] = err * mass
    return out


@dataclass
class Report:
    rows: List[tuple] = field(default_factory=list)

    def add(self, check: str, preset: str, figure: str, value: float, bound: float):
        self.rows.append((check, preset, figure, value, bound, value < bound))

    def print(self):
        print(f"{'check':<26} {'base':<6} {'figure':<30} {'measured':>11} {'bound':>9}  ok")
        for c, p, f, v, b, ok in self.rows:
            print(f"{c:<26} {p:<6} {f:<30} {v:>11.3e} {b:>9.1e}  {'yes' if ok else 'NO'}")

    @property
    def ok(self):
        return all(r[-1] for r in self.rows)


def main(quick: bool = False) -> int:
    """Run all checks for both base presets and print the figures (the interim main job)."""
    cfg = load_robot_config()
    report = Report()
    t0 = time.perf_counter()
    for preset in ("light", "heavy"):
        mass = cfg.base_mass(preset)
        fk = check_forward_kinematics(mass, n=5 if quick else 20)
        report.add("1 FK vs PyBullet", preset, "max position error (m)", fk["max_position_error_m"], 1e-6)
        report.add("1 FK vs PyBullet", preset, "max rotation error (rad)", fk["max_rotation_error_rad"], 1e-6)
        mc = check_momentum_conservation(mass, duration=1.0 if quick else 5.0)
        report.add("2 momentum (8 kHz)", preset, "linear drift / peak arm", mc["linear_drift_ratio"], 1e-3)
        report.add("2 momentum (8 kHz)", preset, "angular drift / peak arm", mc["angular_drift_ratio"], 1e-3)
        report.add("2 momentum (8 kHz)", preset, "CoM excursion (m)", mc["com_excursion_m"], 1e-3)
        gj = check_gjm_twist(mass, n=3 if quick else 10)
        report.add("3 GJM TCP twist", preset, "max relative error", gj["max_tcp_twist_rel_error"], 1e-2)
        bt = check_base_twist(mass, duration=1.0 if quick else 2.0)
        report.add("4 base twist", preset, "max relative error", bt["max_base_twist_rel_error"], 1e-2)
        report.add("4 base attitude (integr.)", preset, "relative error", bt["attitude_change_rel_error"], 2e-2)
        im = check_initial_momentum(mass)
        report.add("4b base twist, L0 != 0", preset, "max relative error", im["max_base_twist_rel_error"], 1e-2)
        report.add("4b TCP twist, L0 != 0", preset, "max relative error", im["max_tcp_twist_rel_error"], 1e-2)
    mb = check_massive_base()
    report.add("5 J* -> J_m", "1e6kg", "max |J* - J_m|", mb["max_abs_difference_1e+06kg"], 1e-4)
    report.add("5 J* -> J_m", "1e8kg", "max |J* - J_m|", mb["max_abs_difference_1e+08kg"], 1e-6)
    report.print()
    print(f"({time.perf_counter() - t0:.1f} s) {'all checks pass' if report.ok else 'SOME CHECKS FAIL'}")
    return 0 if report.ok else 1
