"""The free-floating reach bound of PROCaN (ROS-free).

With zero external force and zero momentum the system's centre of mass (CoM) stays fixed in
``world``. Whatever the base does, the TCP can only be where |TCP − CoM| = r(θ) for some joint
vector θ, and r(θ) does not depend on the base pose (TCP and CoM move rigidly with it). The base
attitude can be steered by arm motions (non-holonomic), so every direction is in principle
available: a target is reachable only if its distance from the CoM lies in [r_min, r_max], the
range of r over the joint box ±limit. (Self-collision is not modelled: r_min is a bound, not a
promise.)

:func:`reach_bound` samples r over the joint box and refines the extremes with L-BFGS-B using
the analytic gradient ∂r/∂θ = uᵀ(J_tcp − J_com) (u the unit TCP − CoM vector, fixed-base
Jacobians from Pinocchio). Lengths in m, angles in rad.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional

import numpy as np
import pinocchio as pin
from scipy.optimize import minimize

from procan_ros import dynamics as dyn
from procan_ros.controller_config import ReachSettings
from procan_ros.robot_config import N_JOINTS, RobotConfig, load_robot_config


@dataclass(frozen=True)
class ReachBound:
    """Range of |TCP − CoM| (m) over the joint box, and the joints (rad) that attain it."""

    r_min: float
    r_max: float
    joints_min: np.ndarray
    joints_max: np.ndarray
    base_mass: float

    def margin(self, distance: float) -> float:
        """Signed distance (m) of a target at ``distance`` from the CoM to the bound's edge:
        > 0 inside (room left), < 0 outside (how far outside)."""
        return float(min(distance - self.r_min, self.r_max - distance))

    def inside(self, distance: float, margin: float = 0.0) -> bool:
        return self.margin(distance) >= margin

    def closest_reachable(self, target, com) -> np.ndarray:
        """The point of the reachable shell nearest ``target`` (world, m), CoM ``com``."""
        t, c = np.asarray(target, dtype=float), np.asarray(com, dtype=float)
        off = t - c
        d = float(np.linalg.norm(off))
        if d < 1e-9:
            return c + np.array([self.r_min, 0.0, 0.0])
        return c + off / d * float(np.clip(d, self.r_min, self.r_max))


def tcp_com_distance(model: pin.Model, data: pin.Data, joints) -> float:
    """|TCP − CoM| (m) at ``joints`` (rad); independent of the base pose."""
    q = dyn.configuration(joints=joints)
    com = pin.centerOfMass(model, data, q)
    return float(np.linalg.norm(dyn.frame_pose(model, data, q, "tcp").translation - com))


def _distance_and_gradient(model: pin.Model, data: pin.Data, joints: np.ndarray):
    q = dyn.configuration(joints=joints)
    j_com = pin.jacobianCenterOfMass(model, data, q)[:, dyn.BASE:]
    com = data.com[0].copy()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    fid = dyn.frame_id(model, "tcp")
    tcp = data.oMf[fid].translation
    j_tcp = pin.getFrameJacobian(model, data, fid, dyn.LOCAL_WORLD_ALIGNED)[:3, dyn.BASE:]
    off = tcp - com
    r = float(np.linalg.norm(off))
    grad = (off / max(r, 1e-12)) @ (j_tcp - j_com)
    return r, grad


def reach_bound(model: pin.Model, data: pin.Data, joint_limit: float, settings: ReachSettings,
                base_mass: float = float("nan")) -> ReachBound:
    """[r_min, r_max] of |TCP − CoM| over joints in ±``joint_limit`` (rad): ``settings.samples``
    uniform samples, then L-BFGS-B from the ``settings.refine`` best samples of each end and from
    a few structured starts (straight arm / folded elbow)."""
    rng = np.random.default_rng(settings.seed)
    samples = rng.uniform(-joint_limit, joint_limit, size=(settings.samples, N_JOINTS))
    r = np.array([tcp_com_distance(model, data, s) for s in samples])
    bounds = [(-joint_limit, joint_limit)] * N_JOINTS

    # structured starts besides the best samples: the straightened arm (elbow and wrist at 0,
    # shoulder at a few angles) for the far end, folded elbows for the near end
    straight = [np.array([j1, a, 0.0, 0.0, w, 0.0]) for j1 in (0.0, 3.0) for a in (-3.0, 0.0, 3.0)
                for w in (0.0, -3.1)]
    folded = [np.array([0.0, a, np.pi - 0.2, 0.0, b, 0.0]) for a in (-2.0, 0.0, 2.0) for b in (-1.5, 1.5)]

    def extreme(sign: float):
        order = np.argsort(sign * r)[:settings.refine]
        starts = [samples[i] for i in order] + (straight if sign < 0 else folded)
        best_val, best_x = np.inf, starts[0]

        def fun(x):
            val, grad = _distance_and_gradient(model, data, x)
            return sign * val, sign * grad

        for start in starts:
            res = minimize(fun, start, jac=True, method="L-BFGS-B", bounds=bounds,
                           options={"maxiter": 200, "gtol": 1e-10})
            if res.fun < best_val:
                best_val, best_x = float(res.fun), np.asarray(res.x)
        return sign * best_val, best_x

    r_min, j_min = extreme(+1.0)
    r_max, j_max = extreme(-1.0)
    return ReachBound(r_min=r_min, r_max=r_max, joints_min=j_min, joints_max=j_max,
                      base_mass=float(base_mass))


def scenario_reach(scenario, settings: ReachSettings, robot: Optional[RobotConfig] = None,
                   bound: Optional[ReachBound] = None) -> Dict[str, object]:
    """Reach check of a scenario (:func:`procan_ros.scenario.load_scenario`): the CoM at t = 0
    (world = base_link at t = 0, initial joints), the target's distance from it and the margin
    (m, > 0 inside). Pass ``bound`` to reuse one computed for the same base mass."""
    robot = robot or load_robot_config()
    model = dyn.build_model(scenario.base_mass)
    data = model.createData()
    if bound is None:
        bound = reach_bound(model, data, robot.joint_limit, settings, scenario.base_mass)
    com = dyn.center_of_mass(model, data, dyn.configuration(joints=scenario.initial_joints))
    distance = float(np.linalg.norm(scenario.target_position - com))
    margin = bound.margin(distance)
    return {"scenario": scenario.name, "base_mass_kg": scenario.base_mass,
            "com_m": com.tolist(), "target_distance_from_com_m": distance,
            "reach_min_m": bound.r_min, "reach_max_m": bound.r_max,
            "inside": margin >= 0.0, "margin_m": margin}


def main() -> None:  # pragma: no cover - a printing helper
    """Print the reach bound of every shipped scenario."""
    from procan_ros.controller_config import load_controller_config
    from procan_ros.scenario import list_scenarios, load_scenario

    cfg = load_controller_config()
    robot = load_robot_config()
    cache: Dict[float, ReachBound] = {}
    for name in list_scenarios():
        sc = load_scenario(name, robot)
        if sc.base_mass not in cache:
            model = dyn.build_model(sc.base_mass)
            cache[sc.base_mass] = reach_bound(model, model.createData(), robot.joint_limit,
                                              cfg.reach, sc.base_mass)
        info = scenario_reach(sc, cfg.reach, robot, cache[sc.base_mass])
        print(f"{name:7s} base {sc.base_mass:6.3f} kg  |target-CoM| {info['target_distance_from_com_m']:.4f} m  "
              f"bound [{info['reach_min_m']:.4f}, {info['reach_max_m']:.4f}] m  "
              f"{'inside' if info['inside'] else 'OUTSIDE'} by {info['margin_m']:+.4f} m")


if __name__ == "__main__":  # pragma: no cover
    main()
