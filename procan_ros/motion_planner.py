"""Free-floating motion planning for the capture controller (ROS-free): the APPROACH plan and the
retraction path (:class:`MotionPlanner`), planned inline or in a background thread
(:class:`BackgroundPlanner`).

**The approach plan** (:meth:`MotionPlanner.make_plan`; the controller's APPROACH follows it):
inverse kinematics (:func:`procan_ros.rmrc.solve_ik`, base held) of a pre-capture pose
``approach.standoff_m`` before the target along an approach direction
(``approach.fallback_standoffs_m`` when nothing is feasible there, or for a transit predicted
longer than ``approach.standoff_max_transit_s``), and of the capture pose itself, the cage square
to the cube's faces. Each direction × IK solution × path option (straight joint line, wrist / arm
/ elbow / j1 first) is predicted free-floating (the base integrated from −H_b⁻¹H_bm θ̇) and its
end re-solved for the predicted base pose (a candidate whose pre-capture pose cannot be re-solved
there is rejected); paths that bring the robot's collision geometry within
``approach.clearance_m`` of the cube (:class:`procan_ros.cube_clearance.CubeClearance`), that end
further than ``approach.arrive_position_m`` from the pre-capture pose, or whose capture pose is
out of reach once the base has recoiled on the last leg (the servo's straight line predicted
there too, at ``servo.advance_speed_m_s`` or, where only its joint rates are too high, at one of
``approach.slow_leg_fractions`` of it, which the plan then carries for SERVO's depth ramp), are
rejected; the shortest with the least predicted base rotation until the capture wins. Besides
leaning up to ``approach.max_tilt_rad`` from a face normal, the normals lean further
(``approach.extra_tilts_rad``, each level planned, the best score wins) while the cube still fits
the cage; ``approach.fallback_tilts_rad`` only when none of those is feasible. Each direction is
planned on its own (:meth:`MotionPlanner.plan_direction`), in ``approach.plan_workers``
processes (:mod:`procan_ros.plan_pool`), and the results are taken in the directions' order: the
same plan as one process finds.

**The retraction** (:meth:`MotionPlanner.plan_retract`): the free-floating prediction with the
payload (:func:`payload_model`) of each fold and path option; the held cube keeps clear of the
robot.

Frames and units: positions m (world), rotations 3×3 (world), joints rad, rates rad/s,
configurations q (13,: base position, base quaternion x y z w, joints; Pinocchio's free-flyer).
"""
from __future__ import annotations

import copy
import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np
import pinocchio as pin

from procan_ros import dynamics as dyn
from procan_ros import plan_pool, rmrc
from procan_ros.controller_config import ControllerConfig
from procan_ros.cube_clearance import CubeClearance
from procan_ros.robot_config import N_JOINTS, RobotConfig

# Why a predicted servo leg failed: on its joint rates, the failure a slower leg is tried for (the
# rates' scale holds the speed cap's factor, which a slower line relaxes, times a singularity
# slow-down or a joint's slow zone, which it does not: exp5_1's accepted leg has both) ...
LEG_TOO_FAST = "the servo's last leg needs joint rates far above ω"
# ... or any other way (the RMRC stops at a singularity or a limit, or the line times out).
LEG_OUT_OF_REACH = "capture pose out of reach once the base has recoiled"
# A plan's IK solutions go on to the path prediction nearest the current joints by this weighted
# distance: the heavy proximal joints move the base most.
PLAN_JOINT_WEIGHTS = np.array([3.0, 3.0, 2.0, 1.0, 0.3, 0.3])


@dataclass
class Plan:
    """An approach plan (:meth:`MotionPlanner.make_plan`): APPROACH follows its joint path (``via``,
    then ``pre_joints``), SERVO its direction, cage rotation and advance speed."""

    direction: np.ndarray          # approach direction, unit, world
    rotation: np.ndarray           # tool rotation at capture (world): x along direction, square to the faces
    label: str
    pre_joints: np.ndarray         # rad, IK of the pre-capture pose
    capture_joints: np.ndarray     # rad, IK of the capture pose
    predicted_rotation: float      # rad, largest base rotation until the capture (path + servo line, predicted)
    score: float
    clearance: float = float("inf")  # m, least distance of the cage/wrist to the cube on the way
    duration: float = 0.0            # s, predicted duration of the joint-space path
    via: List[np.ndarray] = field(default_factory=list)  # joint waypoints before pre_joints
    standoff: float = float("nan")   # m, the pre-capture TCP this far before the target centre
    advance_speed: Optional[float] = None  # m/s, SERVO's depth ramp (None: servo.advance_speed_m_s)


class MotionPlanner:
    """Plans for one robot (``robot``: :func:`procan_ros.robot_config.load_robot_config`) on a base
    of ``base_mass`` kg under ``config`` (:func:`procan_ros.controller_config.load_controller_config`):
    :meth:`make_plan` (the approach), :meth:`plan_retract`, and the free-floating predictions
    they share (:meth:`simulate_path`). ``model``: the robot's Pinocchio model on that base,
    ``dynamics.build_model(base_mass)`` (built here when None; the worker processes of
    :mod:`procan_ros.plan_pool` build that one from the base mass); the planner keeps its own
    data. Not thread-safe: a planning thread uses its own :meth:`twin`."""

    def __init__(self, robot: RobotConfig, config: ControllerConfig, base_mass: float,
                 model: Optional[pin.Model] = None):
        self.robot = robot
        self.cfg = config
        self.base_mass = float(base_mass)
        self.model = dyn.build_model(base_mass) if model is None else model
        self.data = self.model.createData()
        self.payload_model = payload_model(self.model, robot.cubesat_mass, robot.cubesat_edge)
        self.payload_data = self.payload_model.createData()
        self.cube_clearance = CubeClearance(self.model, robot.cubesat_edge)
        # the cube's face axes (columns, world) of the plan being made (make_plan sets them)
        self.target_axes = np.eye(3)
        self.plan_rejections: Dict[str, int] = {}   # the last plan's rejections, by reason
        self.leg_failure = ""          # why the last predicted capture leg failed (_capture_leg_rotation)
        self.retract_prediction = None  # the last plan_retract's choice (see there)
        self.cancel = threading.Event()   # set: a plan in progress gives up (BackgroundPlanner.close)
        # the approach directions planned in worker processes (approach.plan_workers; the pool is
        # this process's, shared by its planners): the same plan as here, in less wall time
        self._plan_setup: Optional[bytes] = None
        workers = self._plan_workers()
        if workers > 1:                  # started now (~1-2 s), not in the first plan
            plan_pool.shared_pool(workers)

    def twin(self) -> "MotionPlanner":
        """A planner for another thread: the same robot, model and configuration, its own
        Pinocchio and collision data and :attr:`cancel`."""
        twin = copy.copy(self)
        twin.data = self.model.createData()
        twin.payload_data = self.payload_model.createData()
        twin.cube_clearance = CubeClearance(self.model, self.robot.cubesat_edge)
        twin.cancel = threading.Event()
        twin.plan_rejections = {}
        return twin

    def _shoulder(self, q: np.ndarray) -> np.ndarray:
        return dyn.frame_pose(self.model, self.data, q, "link2").translation.copy()

    def _direction(self, spec, target_world, q, max_tilt: float, azimuth: float = 0.0) -> Tuple[np.ndarray, str]:
        """Approach direction (unit, world) for a config entry: "radial" is the line of sight
        from the shoulder; a face normal is tilted towards that line by up to ``max_tilt`` rad
        (the arm moves less; the plan checks that the cube still fits the cage). ``azimuth``
        (rad) turns the tilt about the face normal, aside of the line of sight, by the full
        ``max_tilt``."""
        radial = target_world - self._shoulder(q)
        radial /= np.linalg.norm(radial)
        if isinstance(spec, str):
            return radial, "radial"
        n = self.target_axes @ np.asarray(spec, dtype=float)   # a face normal of the cube
        label = "[" + ", ".join(f"{v:g}" for v in spec) + "]"
        angle = float(np.arccos(np.clip(np.dot(n, radial), -1.0, 1.0)))
        tilt = min(max_tilt, angle) if azimuth == 0.0 else max_tilt
        if tilt < 1e-6 or angle > np.pi / 2 or angle < 1e-6:
            return n, label
        axis = np.cross(n, radial)
        axis /= np.linalg.norm(axis)
        if azimuth != 0.0:
            axis = pin.exp3(n * azimuth) @ axis
            label += f" {np.degrees(azimuth):+.0f}° aside"
        return pin.exp3(axis * tilt) @ n, f"{label} tilted {np.degrees(tilt):.0f}°"

    def _ik(self, seed, goal, axis, iterations=None, rotation=None, base=None):
        """IK with the base held at ``base`` = (position, quaternion) (default identity: goal in
        base_link)."""
        ik = self.cfg.ik
        if iterations is not None:
            ik = type(ik)(**{**ik.__dict__, "iterations": iterations})
        bp, bq = base if base is not None else ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        return rmrc.solve_ik(self.model, self.data, seed, goal, axis, settings=ik,
                             joint_limit=self.robot.joint_limit, target_rotation=rotation,
                             base_position=bp, base_quaternion=bq)

    def clearance(self, q, target_world, target_axes=None) -> float:
        """Least distance (m) from the robot's collision geometry (links, camera housing, cage
        panels: :class:`procan_ros.cube_clearance.CubeClearance`) to the target cube (centre
        ``target_world``, faces along ``target_axes``; default :attr:`target_axes`, the last
        plan's) at
        configuration ``q`` (13,); negative when they overlap."""
        return self.cube_clearance(q, target_world, self.target_axes if target_axes is None else target_axes)

    def simulate_path(self, q0, waypoints, speed_limit, target_world=None, dt: Optional[float] = None,
                      payload: bool = False, speed_fraction: Optional[float] = None,
                      held_clearance: bool = False, target_axes=None):
        """Free-floating prediction of a joint-space path: straight lines through ``waypoints``
        (rad) at ``approach.speed_fraction`` of ``speed_limit`` (uniform scaling, as the command),
        the base integrated from the zero-momentum base twist −H_b⁻¹H_bm θ̇ (Pinocchio
        ``integrate`` on the free-flyer). Returns (final q (13,), max base rotation angle from
        the world axes (rad), least clearance to ``target_world`` (m), duration (s)).
        ``payload``: with the CubeSat held at the TCP (:func:`payload_model`);
        ``held_clearance``: the clearance is the held cube's (:meth:`held_clearance`);
        ``target_axes``: the target cube's face axes (default :attr:`target_axes`, the last
        plan's)."""
        dt = dt or self.cfg.approach.predict_step_s
        frac = self.cfg.approach.speed_fraction if speed_fraction is None else speed_fraction
        caps = frac * np.asarray(speed_limit, dtype=float)
        model, data = (self.payload_model, self.payload_data) if payload else (self.model, self.data)
        q = dyn.check_q(model, np.asarray(q0, dtype=float).copy())
        rot_max = rmrc.base_rotation_angle(q)
        checked = held_clearance or target_world is not None

        def clearance(q):
            return self.held_clearance(q) if held_clearance else self.clearance(q, target_world, target_axes)
        clear = clearance(q) if checked else float("inf")
        duration = 0.0
        for wp in waypoints:
            # the line's steps (joints, rates, length) need nothing of the base: they are laid out
            # first, and the zero-momentum reaction at all of them solved at once
            # (dynamics.base_rate_maps); then the base is integrated step by step, as
            # rmrc.free_floating_step does (the same arithmetic: the same q to the bit)
            wp = np.asarray(wp, dtype=float)
            joints = q[7:].copy()
            rows, rates_seq, steps = [], [], []
            for _ in range(400):
                diff = wp - joints
                t_left = float(np.max(np.abs(diff) / caps))
                if t_left < 1e-4:
                    break
                step = min(dt, t_left)
                rates = diff / t_left
                rows.append(joints)
                rates_seq.append(rates)
                steps.append(step)
                joints = joints + rates * step      # what pin.integrate does to a revolute joint
            if not rows:
                continue
            for b_map, rates, step in zip(dyn.base_rate_maps(model, data, rows), rates_seq, steps):
                q = pin.integrate(model, q, np.concatenate([b_map @ rates, rates]) * step)
                duration += step
                rot_max = max(rot_max, rmrc.base_rotation_angle(q))
                if checked:
                    clear = min(clear, clearance(q))
        return q, rot_max, clear, duration

    @staticmethod
    def _path_options(start, goal) -> List[Tuple[str, List[np.ndarray]]]:
        """Joint-space paths start → goal: straight, wrist first, arm first, elbow first, j1 first."""
        wrist_first = np.concatenate([start[:3], goal[3:]])
        arm_first = np.concatenate([goal[:3], start[3:]])
        elbow_first = start.copy()
        elbow_first[2] = goal[2]
        turn_first = start.copy()
        turn_first[0] = goal[0]
        return [("line", [goal]), ("wrist first", [wrist_first, goal]),
                ("arm first", [arm_first, goal]), ("elbow first", [elbow_first, goal]),
                ("turn first", [turn_first, goal])]

    def _path(self, name: str, start, goal) -> List[np.ndarray]:
        """The waypoints of path option ``name`` from ``start`` to ``goal`` (rad)."""
        return dict(self._path_options(start, goal))[name]

    def make_plan(self, target_world: np.ndarray, target_axes: np.ndarray, q0: np.ndarray,
                  joints: np.ndarray, limit: np.ndarray) -> Optional[Plan]:
        """Choose the approach direction and path (see module doc). For each direction and IK seed:
        the pre-capture pose (TCP ``standoff_m``, else a fallback standoff, before the target on the
        approach line, cage square to the cube's faces) and the capture pose; each joint path option is predicted
        free-floating (:meth:`simulate_path`) and its end re-solved for the predicted base pose;
        paths that bring the robot's collision geometry within ``clearance_m`` of the cube are
        rejected (and the others of the module doc); the score is the duration +
        ``rotation_cost`` × the predicted max base rotation until the capture. None when no
        candidate is feasible, or once :attr:`cancel` is set.

        ``target_world``: the target centre (m, world); ``target_axes``: the cube's face axes
        (columns, world; kept in :attr:`target_axes` for the plan's clearances); ``q0``: the
        configuration (13,: base pose in world, joints rad); ``joints``: the measured joints
        (rad) the paths start from; ``limit``: the joints' speed limits (rad/s, ω or ω40). The
        rejection counts by reason are left in :attr:`plan_rejections`."""
        self.target_axes = np.array(target_axes, dtype=float)
        ap = self.cfg.approach
        base_p, base_q = q0[:3], q0[3:7]
        seeds = [joints] + [np.asarray(sd) for sd in ap.ik_seeds]
        # and the same seeds turned (j1) to face the target, or to face away from it
        rel_b = pin.Quaternion(base_q).toRotationMatrix().T @ (target_world - base_p)
        azimuth = float(np.arctan2(rel_b[1], rel_b[0] - self.robot.dh[0].a_prev))
        for sd in list(ap.ik_seeds):
            for j1 in (azimuth, azimuth - np.sign(azimuth or 1.0) * np.pi):
                turned = np.asarray(sd, dtype=float).copy()
                turned[0] = j1
                if j1 != azimuth:
                    turned[1:3] = -turned[1:3]     # mirrored shoulder and elbow
                seeds.append(turned)
        rng = np.random.default_rng(ap.random_seeds)      # deterministic multi-start
        lim = self.robot.joint_limit - self.cfg.ik.limit_margin_rad
        seeds += list(rng.uniform(-lim, lim, size=(ap.random_seeds, N_JOINTS)))
        rejected: Dict[str, int] = {}
        self.plan_rejections = rejected
        best: Optional[Plan] = None
        # every tilt level up to the last extra tilt is planned and the best score wins (a larger
        # lean can keep the arm more upright and turn the base less: exp2_1 0.29 rad at 16°
        # against 0.38 at 8°); the fallback tilts only when none of those is feasible
        levels = [(ap.max_tilt_rad,) + tuple(ap.extra_tilts_rad)] + [(t,) for t in ap.fallback_tilts_rad]
        # the next standoff only when no tilt level is feasible at the one before (14 cm: a
        # shorter straight servo leg turns the base less; 16 cm where nothing clears the cube)
        stages = [(standoff, group) for standoff in (ap.standoff_m,) + tuple(ap.fallback_standoffs_m)
                  for group in levels]
        planned = set()        # a face normal already within a tilt of the line of sight (or facing
        for standoff, group in stages:   # away) gives the same direction at every level: planned once
            units = []
            for tilt in group:
                for spec in ap.directions:
                    for azimuth in ap.lean_azimuths_rad:
                        a_w, label = self._direction(spec, target_world, q0, tilt, azimuth)
                        key = tuple(np.round(a_w, 12)) + (standoff,)
                        if key not in planned:
                            planned.add(key)
                            units.append((a_w, label, standoff))
            results = self._plan_units(units, target_world, q0, joints, limit, seeds)
            if results is None:                  # the background planner is closing
                return None
            # in the directions' order, the first of equal scores: what one pass over them all
            # (each tilt's candidates, then the tilts) keeps
            for plan, why in results:
                for k, n in why.items():
                    rejected[k] = rejected.get(k, 0) + n
                if plan is not None and (best is None or plan.score < best.score):
                    best = plan
            if best is not None:
                break
        return best

    def _plan_workers(self) -> int:
        return min(self.cfg.approach.plan_workers, os.cpu_count() or 1)

    def plan_direction(self, unit, target_world, q0, joints, limit, seeds) -> Tuple[Optional[Plan], Dict[str, int]]:
        """One approach direction of :meth:`make_plan` (:attr:`target_axes` set): ``unit`` = (direction a_w unit world,
        label, standoff m). Its pre-capture and capture poses from each IK seed
        (:meth:`_pose_candidates`), the ``approach.candidates_per_direction`` nearest the current
        ``joints`` (weighted: the heavy proximal joints move the base most), and the best path
        to one of them (:meth:`_best_path`). Returns (that plan or None, rejection counts)."""
        a_w, label, standoff = unit
        ap = self.cfg.approach
        rejected: Dict[str, int] = {}

        def reject(why):
            rejected[why] = rejected.get(why, 0) + 1
        fit_half = self.robot.tool_cage["inner_width_m"] / 2 - ap.fit_margin_m
        mine = self._pose_candidates(a_w, label, target_world, seeds, q0[:3], q0[3:7], fit_half,
                                     standoff, reject)
        mine.sort(key=lambda c: float(np.sum(PLAN_JOINT_WEIGHTS * np.abs(c[3] - joints))))
        plan = self._best_path(mine[:ap.candidates_per_direction], q0, joints, target_world, limit,
                               reject)
        return plan, rejected

    def _plan_units(self, units, target_world, q0, joints, limit, seeds) -> Optional[List]:
        """:meth:`plan_direction` of each of ``units`` in order: in this process, or in
        ``approach.plan_workers`` worker processes (:mod:`procan_ros.plan_pool`; a pool that
        broke is replaced at the next plan and this one is planned here). None once
        :attr:`cancel` is set."""
        workers = self._plan_workers()
        if workers > 1 and len(units) > 1:
            if self._plan_setup is None:
                self._plan_setup = plan_pool.setup_bytes(self.robot, self.cfg, self.base_mass)
            try:
                return plan_pool.shared_pool(workers).map(
                    self._plan_setup, self.target_axes, units, target_world, q0, joints, limit,
                    seeds, self.cancel)
            except Exception:   # the pool failed (a worker died, or the interpreter is exiting);
                pass            # planning itself failing fails here again, in this process
        results = []
        for unit in units:
            if self.cancel.is_set():
                return None
            results.append(self.plan_direction(unit, target_world, q0, joints, limit, seeds))
        return results

    def _pose_candidates(self, a_w, label, target_world, seeds, base_p, base_q, fit_half, standoff,
                         reject):
        """Pre-capture and capture poses (fixed-base IK from each seed, base at (base_p, base_q))
        for the approach direction ``a_w``: (a_w, cage rotation, label, pre joints, capture
        joints, pre-capture TCP position ``standoff`` m before the target) per distinct feasible
        solution."""
        ap = self.cfg.approach
        pre_w = target_world - standoff * a_w
        found: List[np.ndarray] = []
        mine = []
        for seed in seeds:
            pre, e_pre, ang_pre = self._ik(seed, pre_w, a_w, base=(base_p, base_q))
            if e_pre > ap.max_plan_error_m or ang_pre > 0.02:
                reject("pre-capture IK")
                continue
            # square the cage to the cube's faces, with the least roll from this solution
            tool_y = dyn.frame_pose(self.model, self.data, dyn.configuration(base_p, base_q, pre),
                                    "tcp").rotation[:, 1]
            r_w, half = rmrc.cage_rotation(a_w, tool_y, self.target_axes, self.robot.cubesat_edge / 2)
            if half > fit_half:
                reject("the cube does not fit the cage along this direction")
                continue
            pre, e_pre, ang_pre = self._ik(pre, pre_w, None, rotation=r_w, base=(base_p, base_q))
            if e_pre > ap.max_plan_error_m or ang_pre > 0.02:
                reject("pre-capture IK (square to the faces)")
                continue
            if any(np.max(np.abs(pre - f)) < 0.05 for f in found):
                continue
            found.append(pre)
            cap, e_cap, ang_cap = self._ik(pre, target_world, None, rotation=r_w, base=(base_p, base_q))
            if e_cap > ap.max_plan_error_m or ang_cap > 0.02:
                reject("capture IK")
                continue
            if not self._well_conditioned(base_p, base_q, cap, a_w):
                reject("capture pose ill-conditioned")
                continue
            mine.append((a_w, r_w, label, pre, cap, pre_w))
        return mine

    def _best_path(self, candidates, q0, joints, target_world, limit, reject) -> Optional[Plan]:
        """The best-scoring joint path to one of ``candidates`` (see :meth:`make_plan`)."""
        ap = self.cfg.approach
        best: Optional[Plan] = None
        for a_w, r_w, label, pre, cap, pre_w in candidates:
            standoff = float(np.linalg.norm(target_world - pre_w))
            first = abs(standoff - ap.standoff_m) < 1e-9
            for name, _ in self._path_options(joints, pre):
                goal = self._resolved_goal(q0, joints, name, pre, pre_w, r_w, limit)
                why, leg = None, None
                if goal is None:
                    why = "pre-capture pose out of reach once the base has recoiled"
                else:
                    path = self._path(name, joints, goal)
                    qf, rot_max, clear, duration = self.simulate_path(q0, path, limit, target_world)
                    # each re-solve can succeed while the iteration does not converge (the light
                    # base: exp2's ended 6-8 cm off): the path must end where the servo takes over
                    if np.linalg.norm(rmrc.tcp_pose(self.model, self.data, qf)[0] - pre_w) > ap.arrive_position_m:
                        why = "pre-capture pose out of reach once the base has recoiled"
                    elif clear < ap.clearance_m:
                        why = "path clips the cube"
                    elif first and ap.fallback_standoffs_m and duration > ap.standoff_max_transit_s:
                        # a long transit drifts from its free-floating prediction: it keeps the
                        # fallback standoff's margin (exp3's 6.7 s at 14 cm touched the cube)
                        why = "transit too long for the first standoff"
                    else:
                        leg = self._capture_leg_rotation(qf, cap, target_world, r_w, a_w, limit)
                        if leg is None:
                            why = self.leg_failure
                        else:   # the base's largest rotation until the capture
                            rot_max = max(rot_max, leg[0])
                if why is not None:
                    reject(why)
                    continue
                score = duration + ap.rotation_cost * rot_max
                if best is None or score < best.score:
                    other = "" if first else f", {standoff * 100:.0f} cm standoff"
                    if leg[1] < self.cfg.servo.advance_speed_m_s:
                        other += f", servo leg feasible at {leg[1] * 100:.0f} cm/s"
                    best = Plan(a_w, r_w, f"{label} ({name}{other})", goal, cap, rot_max, score,
                                clearance=clear, duration=duration,
                                via=[np.asarray(w) for w in path[:-1]], standoff=standoff,
                                advance_speed=leg[1])
        return best

    def _resolved_goal(self, q0, joints, name, pre, pre_w, r_w, limit) -> Optional[np.ndarray]:
        """The end of path option ``name`` re-solved ``approach.predict_iterations`` times for the
        base pose predicted at its end (fixed-point), then on, up to
        ``approach.predict_iterations_max`` re-solves, while the path to the last solution is
        predicted to end further than ``approach.predict_tolerance_m`` from the pre-capture pose
        ``pre_w``. Of the solutions from the ``predict_iterations``-th on, the one whose path
        ends nearest ``pre_w`` (the iteration need not converge); None when one of the first
        ``predict_iterations`` re-solves fails."""
        ap = self.cfg.approach
        goal = pre
        best, best_off = None, float("inf")
        for i in range(ap.predict_iterations_max + 1):
            qf, _, _, _ = self.simulate_path(q0, self._path(name, joints, goal), limit)
            if i >= ap.predict_iterations:
                off = float(np.linalg.norm(rmrc.tcp_pose(self.model, self.data, qf)[0] - pre_w))
                if off < best_off:
                    best, best_off = goal, off
                if off <= ap.predict_tolerance_m or i == ap.predict_iterations_max:
                    break
            sol, err, ang = self._ik(goal, pre_w, None, rotation=r_w, base=(qf[:3], qf[3:7]),
                                     iterations=30)
            if err > ap.max_plan_error_m or ang > 0.02:
                break
            goal = sol
        return best

    def _capture_leg_rotation(self, q_pre, cap, target_world, r_w, a_w, limit) -> Optional[Tuple[float, float]]:
        """(the base's largest rotation angle (rad, from the world axes) on the last leg from the
        predicted pre-capture state ``q_pre`` (13,), the servo's advance speed (m/s) for it), or
        None when the capture pose is out of reach or ill-conditioned once the base has recoiled
        further (the joint line to ``cap``, the capture pose re-solved for where the base ends up)
        or the servo's straight line there does not reach it (:meth:`_servo_line_rotation`) at
        ``servo.advance_speed_m_s``, nor, where only the joint rates it needs are too high, at one
        of ``approach.slow_leg_fractions`` of it; :attr:`leg_failure` then says why."""
        ap = self.cfg.approach
        self.leg_failure = LEG_OUT_OF_REACH
        goal = cap
        for _ in range(ap.predict_iterations):
            qf, _, _, _ = self.simulate_path(q_pre, [goal], limit)
            goal, err, ang = self._ik(goal, target_world, None, rotation=r_w, base=(qf[:3], qf[3:7]),
                                      iterations=30)
            if err > ap.max_plan_error_m or ang > 0.02:
                return None
        if not self._well_conditioned(qf[:3], qf[3:7], goal, a_w):
            return None
        # the re-solve need not converge, and the servo moves the TCP along the approach line,
        # not the joints along a line: where the base turns as much as the arm (the light base)
        # that line can run into a singularity though the joint line's end is reachable
        advance = self.cfg.servo.advance_speed_m_s
        for speed in (advance,) + tuple(f * advance for f in ap.slow_leg_fractions):
            rot = self._servo_line_rotation(q_pre, target_world, r_w, limit, speed)
            if rot is not None:
                return rot, speed
            if self.leg_failure != LEG_TOO_FAST:
                return None
        return None

    def _servo_line_rotation(self, q_pre, target_world, r_w, limit, speed: Optional[float] = None) -> Optional[float]:
        """The servo's last leg predicted from the pre-capture state ``q_pre`` (13,): the TCP
        along a straight line to ``target_world`` at ``speed`` (m/s; servo.advance_speed_m_s
        when None), the cage held
        at ``r_w``, rates from :func:`procan_ros.rmrc.resolve_rates` (GJM, free-floating). The
        base's largest rotation angle (rad, from the world axes) on it, or None when the TCP does
        not come within ``capture.position_tolerance_m`` before the RMRC stops (singular, a joint
        limit) or twice the nominal time has passed, or when the line needs joint rates above
        ω / ``approach.min_leg_speed_scale`` on the way (the RMRC's scale over its speed
        fraction; a singularity slow-down or a joint's slow zone counts too; in the whole graph
        such a leg from exp5_1's find pose, scaled to 0.15 of the 0.95 ω cap at 6 cm/s, stalled
        19-21 cm out in two runs of three; at 3 cm/s it passes, and was captured);
        :attr:`leg_failure` then says why (:data:`LEG_TOO_FAST`, else :data:`LEG_OUT_OF_REACH`)."""
        ap, sv = self.cfg.approach, self.cfg.servo
        self.leg_failure = LEG_OUT_OF_REACH
        dt = ap.predict_step_s
        q = np.asarray(q_pre, dtype=float).copy()
        start = rmrc.tcp_pose(self.model, self.data, q)[0]
        length = float(np.linalg.norm(target_world - start))
        nominal = length / (sv.advance_speed_m_s if speed is None else speed)
        t = 0.0
        rot_max = 0.0
        while t < 2.0 * nominal + 1.0:
            tcp, rot = rmrc.tcp_pose(self.model, self.data, q)
            rot_max = max(rot_max, rmrc.base_rotation_angle(q))
            if np.linalg.norm(target_world - tcp) < self.cfg.capture.position_tolerance_m:
                return rot_max
            ref = start + (target_world - start) * min(1.0, (t + dt) / nominal)
            v = (ref - tcp) / dt
            w = rmrc.rotation_rate(rot, r_w, sv.axis_gain, sv.max_axis_rate_rad_s)
            res = rmrc.resolve_rates(self.model, self.data, q, v, w, settings=self.cfg.rmrc,
                                     speed_limit=limit, joint_limit=self.robot.joint_limit, mode="full")
            if res.scale == 0.0:
                return None
            # ω over the rates the line needs (the scale is of the command's cap, a fraction of ω)
            if res.scale / self.cfg.rmrc.speed_fraction < ap.min_leg_speed_scale:
                self.leg_failure = LEG_TOO_FAST
                return None
            q = rmrc.free_floating_step(self.model, self.data, q, res.rates, dt)
            t += dt
        return None

    def _well_conditioned(self, base_p, base_q, joints, a_w) -> bool:
        """Whether the 6-D task Jacobian (GJM) at this capture configuration keeps
        ``approach.min_condition_margin`` below the RMRC stop threshold."""
        jac = rmrc.task_rows(dyn.generalized_jacobian(
            self.model, self.data, dyn.configuration(base_p, base_q, joints)), a_w, "full")
        return rmrc.condition_number(jac, 3, self.cfg.rmrc.condition_length_m) <= \
            self.cfg.rmrc.condition_stop - self.cfg.approach.min_condition_margin

    # ------------------------------------------------------------------ the retraction
    def plan_retract(self, q, pose) -> Tuple[List[np.ndarray], np.ndarray]:
        """(joint waypoints before the goal, goal) (rad) of the retraction from ``q`` (13,) to
        ``pose`` (rad, ``retract.pose``'s joints): for
        each goal of ``retract.keep_joint_options`` (that fold with those joints
        left as they are) and each path option (straight, wrist / arm / elbow / j1 first), the
        free-floating prediction with the payload; paths that bring the held cube within
        ``approach.clearance_m`` of the robot (other than the cage holding it) are rejected; the
        lowest score (duration + ``approach.rotation_cost`` × predicted max rotation) wins. When
        every path is rejected, the first goal's straight path."""
        rt = self.cfg.retract
        joints = np.asarray(q[7:], dtype=float)
        best, best_score = None, float("inf")
        fallback = None
        for keep in rt.keep_joint_options:
            goal = np.asarray(pose, dtype=float).copy()
            goal[list(keep)] = joints[list(keep)]
            if fallback is None:
                fallback = ([], goal)
            for name, path in self._path_options(joints, goal):
                _, rot_max, clear, duration = self.simulate_path(
                    q, path, self.robot.velocity_limit_payload, payload=True,
                    speed_fraction=rt.speed_fraction, held_clearance=True)
                if clear < self.cfg.approach.clearance_m:
                    continue
                score = duration + self.cfg.approach.rotation_cost * rot_max
                if score < best_score:
                    best, best_score = ([np.asarray(w) for w in path[:-1]], goal), score
                    # (path option, the joints kept, predicted max rotation rad, duration s)
                    self.retract_prediction = (name, tuple(keep), rot_max, duration)
        return best if best is not None else fallback

    def held_clearance(self, q) -> float:
        """Least distance (m) from a cube held at the TCP (faces along the TCP axes) to the
        robot's collision shapes other than the cage's four panels around it."""
        tcp, rot = rmrc.tcp_pose(self.model, self.data, q)
        d = self.cube_clearance.distances(q, tcp, rot)
        return float(np.min(d[self.cube_clearance.holder_free]))


class BackgroundPlanner:
    """Runs :meth:`MotionPlanner.make_plan` in one worker thread on a :meth:`~MotionPlanner.twin`
    of the planner (the control cycle keeps using the planner's data).

    :meth:`poll` submits a plan for a key (the controller's phase and its start) and answers
    (False, None) until it is done, then (True, plan) once, with the plan's rejection counts in
    :attr:`rejections`. A result for another key is dropped and a new plan asked."""

    def __init__(self, planner: MotionPlanner):
        self.twin = planner.twin()
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="capture-planner")
        self.future: Optional[Future] = None
        self.key = None
        self.rejections: Dict[str, int] = {}
        self.asked_joints: Optional[np.ndarray] = None   # rad, the joints of the last plan asked

    def _run(self, target_world, target_axes, q0, joints, limit):
        plan = self.twin.make_plan(target_world, target_axes, q0, joints, limit)
        return plan, dict(self.twin.plan_rejections)

    def poll(self, key, target_world, target_axes, q0, joints, limit) -> Tuple[bool, Optional[Plan]]:
        """(ready, plan) of the plan for ``key`` (the arguments as :meth:`MotionPlanner.make_plan`'s,
        copied when it is submitted)."""
        if self.future is not None and self.future.done():
            future, asked = self.future, self.key
            self.future, self.key = None, None      # (a plan that raised is not asked again)
            if asked == key:
                plan, self.rejections = future.result()
                return True, plan
        if self.future is None:
            self.key = key
            self.asked_joints = np.array(joints, dtype=float)
            self.future = self.pool.submit(self._run, *(np.array(v, dtype=float) for v in (
                target_world, target_axes, q0, joints, limit)))
        return False, None

    def discard(self) -> None:
        """Forget the plan in progress (its result will be dropped)."""
        self.key = object()

    def close(self) -> None:
        """Stop: a plan in progress gives up at its next approach direction (~0.1 s), so the
        process can exit (the pool's thread is joined at exit)."""
        self.twin.cancel.set()
        self.pool.shutdown(wait=False, cancel_futures=True)


def payload_model(model: pin.Model, mass: float, edge: float) -> pin.Model:
    """A copy of ``model`` with the CubeSat (uniform cube of ``mass`` kg, ``edge`` m) held with
    its centre at the TCP, added to the last joint's body."""
    out = model.copy()
    tcp = model.frames[dyn.frame_id(model, "tcp")]
    cube = pin.Inertia(mass, tcp.placement.translation.copy(), np.eye(3) * mass * edge ** 2 / 6.0)
    out.inertias[tcp.parentJoint] = out.inertias[tcp.parentJoint] + cube
    return out
