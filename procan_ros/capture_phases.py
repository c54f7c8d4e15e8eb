"""The hybrid capture state machine of PROCaN (ROS-free core of the ``controller`` node).

Cycle (PROCAN.md §5), one :meth:`CaptureController.step` per control period:

* **SCAN** — move the scan joints through ``scan.waypoints`` until a fresh, tracked estimate
  arrives; then check the target (at the base / beyond any reach → ABORT) and plan. The first
  scan sweeps the wrist to the front at the stowed fold, then raises the arm to a look-out fold
  (the wrist high behind the shoulder) whose wrist sweep sees targets close to the front whole;
  a scan after a lost track sweeps only the wrist (``scan.rescan_*``) from where the arm is.
  A new track whose σ is above ``approach.plan_max_std_m`` is left to settle (the arm holds);
  one still settling after ``scan.settle_look_after_s`` has the wrist turn the laser onto it.
  No feasible approach from where the target was found: once a track, the joints' straight
  line back to ``scan.reposition_pose`` (stowed; zero momentum: retracing the scan's rise turns
  the base back), the wrist turned to keep the laser on the fix, a look there for the cube's
  attitude (``scan.reposition_look_s``), and the plan again; a second failure → ABORT.
* **APPROACH** — deliberative: inverse kinematics (:func:`procan_ros.rmrc.solve_ik`, base held)
  of a pre-capture pose ``approach.standoff_m`` before the target along an approach direction
  (``approach.fallback_standoffs_m`` when nothing is feasible there, or for a transit predicted
  longer than ``approach.standoff_max_transit_s``), and of the capture pose itself, the cage
  square to the cube's faces. Each direction × IK solution × path
  option (straight joint line, wrist / arm / elbow / j1 first) is predicted free-floating (the
  base integrated from −H_b⁻¹H_bm θ̇) and its end re-solved for the predicted base pose (a
  candidate whose pre-capture pose cannot be re-solved there is rejected); paths that bring the
  robot's collision geometry within ``approach.clearance_m`` of the cube
  (:class:`procan_ros.cube_clearance.CubeClearance`), that end further than
  ``approach.arrive_position_m`` from the pre-capture pose, or whose capture pose is out of reach
  once the base has recoiled on the last leg (the servo's straight line predicted there too, at
  ``servo.advance_speed_m_s`` or, where only its joint rates are too high, at one of
  ``approach.slow_leg_fractions`` of it, which the plan then carries for SERVO's depth ramp),
  are rejected; the shortest with the least predicted base rotation until the capture wins.
  Besides leaning up to ``approach.max_tilt_rad`` from a face normal, the normals lean further
  (``approach.extra_tilts_rad``, each level planned, the best score wins) while the cube still
  fits the cage; ``approach.fallback_tilts_rad`` only when none of those is feasible.
  Each direction is planned on its own (:meth:`CaptureController.plan_direction`), in
  ``approach.plan_workers`` processes (:mod:`procan_ros.plan_pool`), and the results are taken
  in the directions' order: the same plan as one process finds.
  The arm follows the path in joint space (the 6-D GJM is near-singular at the folded start
  poses); a target that moves is re-planned.
* **SERVO** — reactive: PID (lateral, vertical, depth axes of the approach direction) on the fused
  position error → v_d (world) → θ̇ = J*⁺ v_d (:func:`procan_ros.rmrc.resolve_rates`, the full
  twist: the tool axis on the approach direction, the cage's roll fitted to the cube's current
  attitude estimate). Anti-clip: the depth reference only advances while the lateral and axis
  errors are inside their gates and, with the cube inside the clear depth, the robot keeps
  ``servo.advance_clearance_m`` from it; it backs off when the lateral error grows or the
  clearance falls below ``servo.retreat_clearance_m`` with the cube near the cage mouth — align
  laterally first, then advance along the tool axis with the cage open.
* **CAPTURE** — error and relative velocity inside tolerances for ``dwell_s`` → close the tool;
  ``/tool/captured`` → RETRACT; no capture within ``close_timeout_s`` → open, back to SERVO
  (``max_attempts``).
* **RETRACT** — joint-space line to ``retract.pose`` (stowed) within ω40 → **DONE**.
* **ABORT** — with a reason: target at the base, beyond any reach, pushed out of reach, joint
  limit / stall, timeouts, failed captures.

Estimates: a stale, NaN, untracked or too uncertain estimate is ignored; without a fresh fix the
arm holds (zero rates, through the acceleration limiter: never a jump) and after
``estimate.lost_after_s`` goes back to SCAN. Close to the target (inside the cage's clear depth)
the last world fix is kept for ``servo.blind_advance_s`` (the camera cannot see a cube that fills
its view). The fix's velocity (a drifting target) is learnt only from consecutive fixes whose σ
are both within ``estimate.velocity_max_std_m``: a track converging from an uncertain first view
is not a moving target.

Frames and units: the estimate is the target centre in ``base_link`` (m) with a 3×3 covariance
(m²) and a stamp (s); base pose ``world`` → ``base_link`` (odometry: position m, quaternion
x y z w); joints rad, rad/s. Internally the target is held in ``world`` (the CubeSat does not turn
with the base). Outputs: joint rates j1..j6 (rad/s), tool close (bool), phase name, reason.
The controller never sees ground truth.
"""
from __future__ import annotations

import copy
import math
import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from enum import Enum
from typing import Dict, List, Optional, Tuple

import numpy as np
import pinocchio as pin

from procan_ros import dynamics as dyn
from procan_ros import plan_pool, rmrc
from procan_ros.controller_config import ControllerConfig
from procan_ros.cube_clearance import CubeClearance
from procan_ros.reach_bound import ReachBound, reach_bound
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


class Phase(str, Enum):
    SCAN = "SCAN"
    APPROACH = "APPROACH"
    SERVO = "SERVO"
    CAPTURE = "CAPTURE"
    RETRACT = "RETRACT"
    DONE = "DONE"
    ABORT = "ABORT"


@dataclass
class TargetEstimate:
    """Fused target estimate (``/target/estimate``): centre in ``base_link`` (m), covariance
    3×3 (m²), stamp (s, sim time), ``tracking`` false when the tracker has lost it."""

    position: np.ndarray
    covariance: np.ndarray
    stamp: float
    tracking: bool = True
    orientation: Optional[np.ndarray] = None   # quaternion x y z w in base_link, if estimated


@dataclass
class ControlInput:
    """One cycle's measurements. ``time`` s (sim); joints rad, rad/s (j1..j6); base pose in
    ``world`` (m, quaternion x y z w); ``base_twist`` [v m/s; w rad/s] in ``base_link`` (optional,
    for diagnostics); ``captured`` = ``/tool/captured``."""

    time: float
    joint_position: np.ndarray
    joint_velocity: np.ndarray
    base_position: np.ndarray
    base_quaternion: np.ndarray
    estimate: Optional[TargetEstimate] = None
    captured: bool = False
    base_twist: Optional[np.ndarray] = None


@dataclass
class ControlOutput:
    rates: np.ndarray              # rad/s j1..j6 (/controller/commands)
    tool_close: bool               # /tool/command
    phase: str                     # /controller/phase
    reason: str                    # why the phase is what it is (ABORT reasons end up in the summary)
    info: Dict[str, object] = field(default_factory=dict)


@dataclass
class Plan:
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


@dataclass
class _Pid:
    integral: np.ndarray = field(default_factory=lambda: np.zeros(3))
    previous: Optional[np.ndarray] = None
    derivative: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def reset(self):
        self.integral[:] = 0.0
        self.previous = None
        self.derivative[:] = 0.0


def approach_axes(direction) -> np.ndarray:
    """Rows (lateral, vertical, depth) of the PID frame for an approach ``direction`` (world):
    depth along it, vertical the world z (or x, for a near-vertical approach) made orthogonal."""
    a = np.asarray(direction, dtype=float)
    a = a / np.linalg.norm(a)
    up = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    vert = up - np.dot(up, a) * a
    vert /= np.linalg.norm(vert)
    lat = np.cross(vert, a)
    return np.vstack([lat, vert, a])


def estimate_problem(est: Optional[TargetEstimate], now: float, stale_after: float,
                     max_std: float) -> Optional[str]:
    """Why an estimate cannot be used (None when it can)."""
    if est is None:
        return "no estimate"
    if not est.tracking:
        return "estimate not tracking"
    try:
        p = np.asarray(est.position, dtype=float).reshape(-1)
        cov = np.asarray(est.covariance, dtype=float)
        stamp = float(est.stamp)
    except (TypeError, ValueError):
        return "malformed estimate"
    if p.shape != (3,) or cov.shape != (3, 3):
        return "malformed estimate"
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(cov)) and math.isfinite(stamp)):
        return "NaN in estimate"
    if now - stamp > stale_after:
        return "stale estimate"
    if stamp > now + 1.0:
        return "estimate from the future"
    evals = np.linalg.eigvalsh(0.5 * (cov + cov.T))
    if evals.min() < -1e-12 or math.sqrt(max(evals.max(), 0.0)) > max_std:
        return "estimate too uncertain"
    return None


class CaptureController:
    """The state machine; call :meth:`step` once per control period with a :class:`ControlInput`.

    ``robot``: :func:`procan_ros.robot_config.load_robot_config`; ``config``:
    :func:`procan_ros.controller_config.load_controller_config`; ``base_mass`` kg (the scenario's);
    ``reach``: a precomputed :class:`procan_ros.reach_bound.ReachBound` (computed here otherwise,
    ~2 s).
    """

    def __init__(self, robot: RobotConfig, config: ControllerConfig, base_mass: float,
                 reach: Optional[ReachBound] = None, background_planning: bool = False):
        self.robot = robot
        self.cfg = config
        self.base_mass = float(base_mass)
        self.model = dyn.build_model(base_mass)
        self.data = self.model.createData()
        self.reach = reach or reach_bound(self.model, self.data, robot.joint_limit, config.reach,
                                          base_mass)
        self.retract_pose = robot.pose(config.retract.pose)   # rad; see also retract.keep_joint_options
        self.reposition_pose = robot.pose(config.scan.reposition_pose) if config.scan.reposition_pose else None
        self.payload_model = payload_model(self.model, robot.cubesat_mass, robot.cubesat_edge)
        self.payload_data = self.payload_model.createData()
        self.cube_clearance = CubeClearance(self.model, robot.cubesat_edge)
        # plans in a worker thread (real time: the cycle goes on, holding, while a plan takes
        # seconds); inline (lock-step, tests): the cycle waits and runs are deterministic
        self.cancel = threading.Event()   # set: a plan in progress gives up (BackgroundPlanner.close)
        # the approach directions planned in worker processes (approach.plan_workers; the pool is
        # this process's, shared by its controllers): the same plan as here, in less wall time
        self._plan_setup: Optional[bytes] = None
        workers = self._plan_workers()
        if workers > 1:                  # started now (~1-2 s), not in the first plan
            plan_pool.shared_pool(workers)
        self.planner = BackgroundPlanner(self) if background_planning else None
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        self.phase = Phase.SCAN
        self.reason = "searching for the target"
        self.phase_since: Optional[float] = None
        self.last_time: Optional[float] = None
        self.prev_rates = np.zeros(N_JOINTS)
        self.tool_close = False
        self.target_world: Optional[np.ndarray] = None
        self.target_velocity = np.zeros(3)
        self.fix_time: Optional[float] = None
        self.fix_stamp: Optional[float] = None
        self.fix_var = 0.0                           # m², the fix's largest variance
        self.jump_since: Optional[float] = None      # since when estimates disagree with the fix
        self.plan: Optional[Plan] = None
        self.plan_target: Optional[np.ndarray] = None
        self.d_ref = 0.0
        self.rel_speed: Optional[float] = None       # SERVO: low-passed TCP-target speed (m/s)
        self.pid = _Pid()
        self.scan_index = 0
        self.rescan = False                          # SCAN after a lost track: scan.rescan_* waypoints
        self.backoff_best: Optional[Tuple[float, float]] = None   # (farthest distance m, when)
        self.backoff_blocked = False                 # the back-off stopped gaining: sweep from here
        self.settle_since: Optional[float] = None   # SCAN: since when a fresh track has been settling
        self.reposition_goal: Optional[np.ndarray] = None   # SCAN: joints the arm goes back to, to plan there
        self.reposition_look_until: Optional[float] = None  # ... then looks at the target until then
        self.reposition_since = 0.0                 # ... since when (s; approach.timeout_s bounds the line)
        self.repositioned = False                   # ... once a track (a second plan failing aborts)
        self.orientation_known = False              # the last estimate taken carried the cube's attitude
        self.leg_failure = ""                       # why the last predicted capture leg failed (_capture_leg_rotation)
        self.cage_fit = None      # SERVO: ((plan direction, plan rotation, cube axes), cage rotation)
        self.dwell_since: Optional[float] = None
        self.close_time: Optional[float] = None
        self.attempts = 0
        self.best_error = float("inf")
        self.best_time: Optional[float] = None
        self.com_world: Optional[np.ndarray] = None
        self.events: List[Tuple[float, str, str]] = []
        self.retract_via: Optional[List[np.ndarray]] = None
        self.retract_goal: Optional[np.ndarray] = None
        self.plan_rejections: Dict[str, int] = {}
        if getattr(self, "planner", None) is not None:
            self.planner.discard()
        # the cube's face axes (columns, world): the world axes unless the estimate has an orientation
        self.target_axes = np.eye(3)

    def _enter(self, phase: Phase, now: float, reason: str) -> None:
        if phase != self.phase:
            self.events.append((now, phase.value, reason))
        self.phase, self.phase_since, self.reason = phase, now, reason
        self.best_error, self.best_time = float("inf"), now

    # ------------------------------------------------------------------ helpers
    def _speed_limit(self, captured: bool) -> np.ndarray:
        return self.robot.velocity_limit_payload if captured else self.robot.velocity_limit

    def _q(self, inp: ControlInput) -> np.ndarray:
        return dyn.configuration(inp.base_position, inp.base_quaternion, inp.joint_position)

    def _update_estimate(self, inp: ControlInput, rot: np.ndarray) -> Optional[str]:
        """Take a usable estimate into the world-frame fix; return the problem otherwise."""
        est = self.cfg.estimate
        problem = estimate_problem(inp.estimate, inp.time, est.stale_after_s, est.max_position_std_m)
        if problem is not None:
            return problem
        stamp = float(inp.estimate.stamp)
        if self.fix_stamp is not None and stamp <= self.fix_stamp:
            return None  # same (or older) fix: nothing new, still usable
        p_world = np.asarray(inp.base_position, float) + rot @ np.asarray(inp.estimate.position, float)
        var = max(float(np.linalg.eigvalsh(np.asarray(inp.estimate.covariance, float)).max()), 0.0)
        jump = None if inp.captured else self._jump(p_world, var, stamp, inp.time)   # held: it moves with the TCP
        if jump is not None:
            return jump
        ori = inp.estimate.orientation
        self.orientation_known = ori is not None
        if ori is not None:
            o = np.asarray(ori, dtype=float).reshape(-1)
            if o.shape == (4,) and np.all(np.isfinite(o)) and np.linalg.norm(o) > 1e-6:
                self.target_axes = rot @ pin.Quaternion(o / np.linalg.norm(o)).toRotationMatrix()
        if self.target_world is not None and self.fix_stamp is not None and stamp > self.fix_stamp:
            dt = stamp - self.fix_stamp
            predicted = self.target_world + self.target_velocity * dt
            # first-order smoothing of the fix (noise at the TCP scale), and of its velocity
            p_world = predicted + min(1.0, dt / est.position_filter_s) * (p_world - predicted)
            if math.sqrt(max(var, self.fix_var)) <= est.velocity_max_std_m:
                raw = (p_world - self.target_world) / dt
                alpha = min(1.0, dt / est.velocity_filter_s)
                self.target_velocity = (1 - alpha) * self.target_velocity + alpha * raw
        self.target_world = p_world
        self.fix_var = var
        self.fix_stamp = stamp
        self.fix_time = inp.time
        return None

    def _jump(self, p_world, var: float, stamp: float, now: float) -> Optional[str]:
        """A new estimate further from the fix than ``estimate.jump_gate_sigma`` combined σ (and
        ``jump_min_m``) is held back until such estimates persist for ``jump_confirm_s`` (the
        target really moved, or the track re-started elsewhere): a single stray estimate from an
        odd view does not re-plan the approach or drag the servo (exp2_1: one estimate 6.5 cm off,
        σ 5 mm, on re-sighting the cube after a 3.4 s transit, among 2 mm ones)."""
        est = self.cfg.estimate
        if self.target_world is None or self.fix_stamp is None:
            return None
        # as _target_now: extrapolated, and its uncertainty grown, for at most max_extrapolation_s
        dt = min(max(stamp - self.fix_stamp, 0.0), est.max_extrapolation_s)
        predicted = self.target_world + self.target_velocity * dt
        gap = float(np.linalg.norm(p_world - predicted))
        sigma = math.sqrt(self.fix_var + var + (est.jump_growth_m_s * dt) ** 2)
        if gap <= max(est.jump_gate_sigma * sigma, est.jump_min_m):
            self.jump_since = None
            return None
        if self.jump_since is None:
            self.jump_since = now
        if now - self.jump_since >= est.jump_confirm_s:
            self.jump_since = None
            self.events.append((now, self.phase.value, f"target estimate moved {gap * 100:.1f} cm: taken"))
            return None
        return f"estimate jumped {gap * 100:.1f} cm from the fix (σ {sigma * 1000:.0f} mm): held back"

    def _fix_age(self, now: float) -> float:
        return float("inf") if self.fix_stamp is None else now - self.fix_stamp

    def _target_now(self, now: float) -> np.ndarray:
        """The fix extrapolated to ``now`` with the filtered velocity, for at most
        ``estimate.max_extrapolation_s`` (a velocity filtered from noisy fixes must not walk a
        still target away during a long blind transit)."""
        age = min(max(0.0, self._fix_age(now)), self.cfg.estimate.max_extrapolation_s)
        return self.target_world + self.target_velocity * age

    def _limit_output(self, rates: np.ndarray, now: float, captured: bool) -> np.ndarray:
        dt = self.cfg.control_period_s
        if self.last_time is not None and now > self.last_time:
            dt = min(now - self.last_time, 2 * self.cfg.control_period_s)
        step = np.asarray(self.cfg.max_joint_acceleration_rad_s2) * dt
        change = rates - self.prev_rates
        worst = float(np.max(np.abs(change) / step))
        # scale the change as a whole: the joint-space direction (and so the path) is kept
        out = self.prev_rates + (change / worst if worst > 1.0 else change)
        lim = self._speed_limit(captured)
        worst = float(np.max(np.abs(out) / lim))
        if worst > 1.0:
            out = out / worst
        return out

    def _output(self, rates, now, captured, **info) -> ControlOutput:
        rates = np.where(np.isfinite(rates), rates, 0.0)
        out = self._limit_output(np.asarray(rates, dtype=float), now, captured)
        self.prev_rates = out
        self.last_time = now
        return ControlOutput(out.copy(), bool(self.tool_close), self.phase.value, self.reason, info)

    # ------------------------------------------------------------------ planning
    def target_check(self, target_world: np.ndarray, inp: ControlInput) -> Tuple[Optional[str], float]:
        """(abort reason or None, reach margin m) for a target at ``target_world``."""
        ab = self.cfg.abort
        rel = target_world - np.asarray(inp.base_position, float)
        if np.linalg.norm(rel) < ab.base_clearance_m:
            return (f"target at the base: its centre is {np.linalg.norm(rel):.3f} m from the base "
                    f"centroid (< {ab.base_clearance_m} m)"), -1.0
        distance = float(np.linalg.norm(target_world - self.com_world))
        margin = self.reach.margin(distance)
        if margin < -ab.beyond_reach_m:
            return (f"target beyond any reach: {distance:.3f} m from the system CoM, reach bound "
                    f"[{self.reach.r_min:.3f}, {self.reach.r_max:.3f}] m ({-margin:.3f} m outside)"), margin
        return None, margin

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

    def clearance(self, q, target_world) -> float:
        """Least distance (m) from the robot's collision geometry (links, camera housing, cage
        panels: :class:`procan_ros.cube_clearance.CubeClearance`) to the target cube (centre
        ``target_world``, faces along :attr:`target_axes`) at configuration ``q`` (13,);
        negative when they overlap."""
        return self.cube_clearance(q, target_world, self.target_axes)

    def simulate_path(self, q0, waypoints, speed_limit, target_world=None, dt: Optional[float] = None,
                      payload: bool = False, speed_fraction: Optional[float] = None,
                      held_clearance: bool = False):
        """Free-floating prediction of a joint-space path: straight lines through ``waypoints``
        (rad) at ``approach.speed_fraction`` of ``speed_limit`` (uniform scaling, as the command),
        the base integrated from the zero-momentum base twist −H_b⁻¹H_bm θ̇ (Pinocchio
        ``integrate`` on the free-flyer). Returns (final q (13,), max base rotation angle from
        the world axes (rad), least clearance to ``target_world`` (m), duration (s)).
        ``payload``: with the CubeSat held at the TCP (:func:`payload_model`);
        ``held_clearance``: the clearance is the held cube's (:meth:`held_clearance`)."""
        dt = dt or self.cfg.approach.predict_step_s
        frac = self.cfg.approach.speed_fraction if speed_fraction is None else speed_fraction
        caps = frac * np.asarray(speed_limit, dtype=float)
        model, data = (self.payload_model, self.payload_data) if payload else (self.model, self.data)
        q = np.asarray(q0, dtype=float).copy()
        rot_max = rmrc.base_rotation_angle(q)
        checked = held_clearance or target_world is not None

        def clearance(q):
            return self.held_clearance(q) if held_clearance else self.clearance(q, target_world)
        clear = clearance(q) if checked else float("inf")
        duration = 0.0
        for wp in waypoints:
            for _ in range(400):
                diff = np.asarray(wp) - q[7:]
                t_left = float(np.max(np.abs(diff) / caps))
                if t_left < 1e-4:
                    break
                step = min(dt, t_left)
                q = rmrc.free_floating_step(model, data, q, diff / t_left, step)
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

    def make_plan(self, target_world: np.ndarray, inp: ControlInput) -> Optional[Plan]:
        """Choose the approach direction and path (see module doc). For each direction and IK seed:
        the pre-capture pose (TCP ``standoff_m``, else a fallback standoff, before the target on the
        approach line, cage square to the cube's faces) and the capture pose; each joint path option is predicted
        free-floating (:meth:`simulate_path`) and its end re-solved for the predicted base pose;
        paths that bring the tool within ``clearance_m`` of the target centre are rejected; the
        score is the duration + ``rotation_cost`` × the predicted max base rotation until the capture."""
        q0 = self._q(inp)
        ap = self.cfg.approach
        joints = np.asarray(inp.joint_position, float)
        limit = self._speed_limit(inp.captured)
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
        """One approach direction of :meth:`make_plan`: ``unit`` = (direction a_w unit world,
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
                self._plan_setup = plan_pool.setup_bytes(self.robot, self.cfg, self.base_mass, self.reach)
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

    def _plan(self, target_world: np.ndarray, inp: ControlInput) -> Tuple[bool, Optional[Plan]]:
        """(ready, plan) for ``target_world``: inline, :meth:`make_plan` now; with a background
        planner, (False, None) while the worker plans (the caller holds), then its result. A
        result is for the phase it was asked in: one asked before a phase change is dropped."""
        if self.planner is None:
            return True, self.make_plan(target_world, inp)
        return self.planner.poll(self, (self.phase, self.phase_since), target_world, inp)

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
                        other += f", servo leg at {leg[1] * 100:.0f} cm/s"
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

    def predicted_rotation(self, start, goal) -> float:
        """Predicted max base rotation (rad) along the straight joint line start → goal from rest
        at the identity attitude."""
        _, rot, _, _ = self.simulate_path(dyn.configuration(joints=start), [np.asarray(goal)],
                                          self.robot.velocity_limit)
        return rot

    # ------------------------------------------------------------------ the cycle
    def step(self, inp: ControlInput) -> ControlOutput:
        now = float(inp.time)
        if self.phase_since is None:
            self.phase_since = now
            self.best_time = now
        try:
            q = self._q(inp)
            qd = dyn.joint_vector("joint_velocity", inp.joint_velocity)
        except dyn.ModelError as exc:
            return self._output(np.zeros(N_JOINTS), now, inp.captured, input_error=str(exc))
        rot = pin.Quaternion(np.asarray(q[3:7])).toRotationMatrix()
        if self.com_world is None:
            # zero momentum: the CoM stays where it was at the first cycle
            self.com_world = dyn.center_of_mass(self.model, self.data, q)
        problem = self._update_estimate(inp, rot)
        handler = {Phase.SCAN: self._scan, Phase.APPROACH: self._approach, Phase.SERVO: self._servo,
                   Phase.CAPTURE: self._servo, Phase.RETRACT: self._retract}.get(self.phase)
        if handler is None:  # DONE / ABORT: stop (smoothly, through the limiter)
            return self._output(np.zeros(N_JOINTS), now, inp.captured)
        rates, info = handler(inp, q, qd, rot, problem)
        info["estimate_problem"] = problem
        return self._output(rates, now, inp.captured, **info)

    # SCAN ---------------------------------------------------------------
    def _scan(self, inp, q, qd, rot, problem):
        now = inp.time
        sc = self.cfg.scan
        fresh = problem is None and self._fix_age(now) <= self.cfg.estimate.stale_after_s
        if self.reposition_goal is not None:
            return self._reposition(inp, q)
        if self.reposition_look_until is not None:
            if now < self.reposition_look_until and not (fresh and self.orientation_known):
                return self._reposition(inp, q)
            self.reposition_look_until = None
            self.settle_since = None
            if not fresh:   # not seen from there: sweep the wrist from there (the arm stays folded)
                self.rescan, self.scan_index = True, 0
        if fresh:
            std = math.sqrt(self.fix_var)       # of the estimate behind the fix (_update_estimate)
            if self.settle_since is None:
                self.settle_since = now
            if std > self.cfg.approach.plan_max_std_m and now - self.settle_since < sc.settle_timeout_s:
                # a fresh track is still converging (the first estimate can be centimetres off):
                # hold still with the target in view rather than plan on it
                self.reason = f"target found, estimate settling (σ {std * 1000:.0f} mm): holding"
                if now - self.settle_since < sc.settle_look_after_s:
                    return np.zeros(N_JOINTS), {}
                return self._look_at_rates(q, self.target_world, inp.captured), {}
            target = self._target_now(now)
            reason, margin = self.target_check(target, inp)
            if reason is not None:
                self._enter(Phase.ABORT, now, reason)
                return np.zeros(N_JOINTS), {}
            ready, plan = self._plan(target, inp)
            if not ready:
                self.reason = "target found: planning the approach (holding)"
                return np.zeros(N_JOINTS), {}
            if plan is None:
                why = ", ".join(f"{k}: {v}" for k, v in self.plan_rejections.items())
                self.reposition_goal = self._reposition_goal(q, target, inp.captured)
                if self.reposition_goal is not None:
                    self.repositioned, self.reposition_since = True, now
                    self.events.append((now, self.phase.value, f"no feasible approach from here ({why}): "
                                                               f"the arm back to {sc.reposition_pose}"))
                    return self._reposition(inp, q)
                self._enter(Phase.ABORT, now, f"no feasible approach for any direction ({why})")
                return np.zeros(N_JOINTS), {}
            self.plan, self.plan_target = plan, target.copy()
            note = "" if margin >= self.cfg.abort.reach_margin_m else \
                f"; target {-margin:.3f} m outside the reach bound: going to the bound"
            self._enter(Phase.APPROACH, now, f"target found; approach along {plan.label}, predicted base "
                                             f"rotation {plan.predicted_rotation:.3f} rad{note}")
            return self._approach(inp, q, qd, rot, None)
        self.settle_since = None
        if now - self.phase_since > sc.timeout_s:
            self._enter(Phase.ABORT, now, f"scan timeout: no target found in {sc.timeout_s:g} s")
            return np.zeros(N_JOINTS), {}
        if self.target_world is not None:
            # lost close to the target: back off from the last fix before sweeping the wrist
            tcp, _ = rmrc.tcp_pose(self.model, self.data, q)
            away = tcp - self.target_world
            dist = float(np.linalg.norm(away))
            if self.backoff_best is None or dist > self.backoff_best[0] + sc.backoff_progress_m:
                self.backoff_best = (dist, now)
            elif dist < sc.keep_out_m and not self.backoff_blocked \
                    and now - self.backoff_best[1] > sc.backoff_stall_s:
                # blocked (a joint limit, a singularity): sweep the wrist from here
                self.backoff_blocked = True
                self.reason = f"track lost near the target: backing off blocked at {dist:.2f} m, scanning"
            if dist < sc.keep_out_m and not self.backoff_blocked:
                v = sc.retreat_speed_m_s * away / max(dist, 1e-9)
                res = rmrc.resolve_rates(self.model, self.data, q, v, None, settings=self.cfg.rmrc,
                                         speed_limit=self._speed_limit(inp.captured),
                                         joint_limit=self.robot.joint_limit, mode="position")
                self.reason = f"track lost near the target: backing off ({dist:.2f} m)"
                return res.rates, {"rmrc_status": res.status}
        joints = np.asarray(inp.joint_position, float)
        idx, waypoints = (list(sc.rescan_joints), sc.rescan_waypoints) if self.rescan else \
            (list(sc.joints), sc.waypoints)
        goal = np.asarray(waypoints[self.scan_index % len(waypoints)])
        if np.max(np.abs(joints[idx] - goal)) < sc.waypoint_tolerance_rad:
            self.scan_index += 1
            goal = np.asarray(waypoints[self.scan_index % len(waypoints)])
        full_goal = joints.copy()
        full_goal[idx] = goal
        rates = rmrc.joint_space_rates(joints, full_goal, self._speed_limit(inp.captured),
                                       sc.speed_fraction, sc.gain, self.robot.joint_limit,
                                       self.cfg.rmrc.limit_stop_margin_rad)
        if self.reason.startswith("track lost near the target: backing off ("):
            self.reason = "track lost: scanning"
        return rates, {"scan_waypoint": self.scan_index % len(waypoints)}

    def _reposition_goal(self, q, target_world, captured: bool) -> Optional[np.ndarray]:
        """Where SCAN may take the arm to plan again (None: it may not): j1-j3 of
        ``scan.reposition_pose`` with the wrist turned so that the laser's beam points at
        ``target_world`` from there (the base where the joints' line there is predicted to leave
        it). Once a track; not when the arm is there already, when that line comes within
        ``approach.clearance_m`` of the cube, or when it is not predicted to turn the base back
        (exp1's light base, whose cube the scan knocked away: 1.46 rad at the stowed fold)."""
        if self.reposition_pose is None or self.repositioned:
            return None
        limit = self._speed_limit(captured)
        goal = self.reposition_pose.copy()
        at, _, _, _ = self.simulate_path(q, [goal], limit)
        for _ in range(200):      # the look's own law, run to rest (its rates are capped, 0.05 s steps)
            rates = self._look_at_rates(at, target_world, captured)
            if np.max(np.abs(rates)) < 1e-3:
                break
            at[7:] += 0.05 * rates
        goal = at[7:].copy()
        if np.max(np.abs(goal - q[7:])[:3]) < self.cfg.approach.via_tolerance_rad:
            return None
        there, _, clear, _ = self.simulate_path(q, [goal], limit, target_world)
        if clear < self.cfg.approach.clearance_m or \
                rmrc.base_rotation_angle(there) >= rmrc.base_rotation_angle(q):
            return None
        return goal

    def _reposition(self, inp, q) -> Tuple[np.ndarray, dict]:
        """SCAN after a failed plan: the joints' straight line to :attr:`reposition_goal`
        (approach gains and speed; zero momentum: retracing the scan's rise turns the base back),
        then the wrist keeps the laser on the fix (:meth:`_look_at_rates`) for up to
        ``scan.reposition_look_s`` or until a fresh estimate carries the cube's attitude; the next
        fresh estimate is then planned on."""
        now, ap, sc = inp.time, self.cfg.approach, self.cfg.scan
        joints = np.asarray(inp.joint_position, float)
        if self.reposition_goal is not None and np.max(np.abs(self.reposition_goal - joints)) < ap.via_tolerance_rad:
            self.reposition_goal = None
            self.reposition_look_until = now + sc.reposition_look_s
            self.events.append((now, self.phase.value, f"at {sc.reposition_pose}, the base turned "
                                f"{rmrc.base_rotation_angle(q):.3f} rad: looking at the target"))
        if self.reposition_goal is not None and now - self.reposition_since > ap.timeout_s:
            self.reposition_goal = None
            self._enter(Phase.ABORT, now, f"the arm did not reach {sc.reposition_pose} within "
                                          f"{ap.timeout_s:g} s (no feasible approach from where the target was found)")
            return np.zeros(N_JOINTS), {}
        if self.reposition_goal is not None:
            self.reason = f"no feasible approach from here: the arm back to {sc.reposition_pose}"
            return self._transit_rates(joints, self.reposition_goal, self._speed_limit(inp.captured)), \
                {"repositioning": True}
        self.reason = f"at {sc.reposition_pose}: looking at the target"
        return self._look_at_rates(q, self.target_world, inp.captured), {"repositioning": True}

    def _transit_rates(self, joints, goal, limit) -> np.ndarray:
        """Joint-space rates (rad/s) along the line to ``goal`` at the approach's gain and speed
        (``approach.speed_fraction`` of ``limit``, not below ``approach.cruise_fraction``)."""
        ap = self.cfg.approach
        return rmrc.joint_space_rates(joints, goal, limit, ap.speed_fraction, ap.gain,
                                      self.robot.joint_limit, self.cfg.rmrc.limit_stop_margin_rad,
                                      min_speed_fraction=ap.cruise_fraction)

    def _look_at_rates(self, q, target_world, captured: bool) -> np.ndarray:
        """Wrist rates (rad/s; j1-j3 held) turning the laser's beam (its +x) onto ``target_world``
        (m, world): ``scan.settle_look_gain`` × the angle, at most ``scan.settle_look_rate_rad_s``,
        through the laser frame's GJM angular rows for j4-j6 (damped least squares), within the
        speed and joint-limit caps; zero where that would bring the robot within
        ``approach.clearance_m`` of the cube there."""
        sc = self.cfg.scan
        rates = np.zeros(N_JOINTS)
        if sc.settle_look_gain <= 0.0 or target_world is None:
            return rates
        pose = dyn.frame_pose(self.model, self.data, q, "laser")
        omega = rmrc.axis_alignment_rate(pose.rotation[:, 0], target_world - pose.translation,
                                         sc.settle_look_gain, sc.settle_look_rate_rad_s)
        jac = dyn.generalized_jacobian(self.model, self.data, q, "laser")[3:, 3:]
        lam2 = self.cfg.rmrc.damping_max ** 2
        rates[3:] = jac.T @ dyn.small_solve(jac @ jac.T + lam2 * np.eye(3), omega)
        # through the joint-space limiter (gain 1 on a goal one second ahead: the rates themselves)
        rates = rmrc.joint_space_rates(q[7:], q[7:] + rates, self._speed_limit(captured),
                                       self.cfg.rmrc.speed_fraction, 1.0, self.robot.joint_limit,
                                       self.cfg.rmrc.limit_stop_margin_rad)
        # the cage turns with the view: not into a cube close by (approach.clearance_m, looking
        # approach.predict_step_s ahead)
        ahead = q.copy()
        ahead[7:] = q[7:] + rates * self.cfg.approach.predict_step_s
        if self.clearance(ahead, target_world) < self.cfg.approach.clearance_m:
            return np.zeros(N_JOINTS)
        return rates

    def _hold_or_scan(self, inp, problem) -> Tuple[np.ndarray, dict]:
        """No fresh fix: hold still; after ``lost_after_s`` go back to SCAN (never a jump)."""
        now = inp.time
        lost_after = self.cfg.estimate.lost_after_s
        if self.phase == Phase.APPROACH:
            lost_after += self._approach_blind_s(now)
        if self._fix_age(now) > lost_after:
            self.tool_close = False
            self._enter(Phase.SCAN, now, f"track lost ({problem or 'no fresh estimate'}): scanning")
            self.scan_index = 0
            self.rescan = True
            self.repositioned = False       # a new track may go back to the reposition pose again
            self.backoff_best, self.backoff_blocked = None, False
        else:
            self.reason = f"holding: {problem or 'no fresh estimate'}"
        return np.zeros(N_JOINTS), {}

    # APPROACH -----------------------------------------------------------
    def _approach_blind_s(self, now: float) -> float:
        """How long (s) the world-frame fix of a still target stays usable while the camera looks
        away during the transit: ``approach.blind_s`` beyond the plan's predicted duration, or
        beyond the time spent so far when the transit takes longer than predicted (the
        pre-capture pose looks at the target again; the approach timeout still applies)."""
        return self.cfg.approach.blind_s + max(self.plan.duration, now - self.phase_since)

    def _approach(self, inp, q, qd, rot, problem):
        now = inp.time
        ap = self.cfg.approach
        # the fix is kept in world: a still target stays where it was while the camera looks
        # away during the transit (up to approach.blind_s)
        if self._fix_age(now) > self.cfg.estimate.stale_after_s + self._approach_blind_s(now):
            return self._hold_or_scan(inp, problem)
        if now - self.phase_since > ap.timeout_s:
            self._enter(Phase.ABORT, now, f"approach timeout ({ap.timeout_s:g} s)")
            return np.zeros(N_JOINTS), {}
        target = self._target_now(now)
        reason, _ = self.target_check(target, inp)
        if reason is not None:
            self._enter(Phase.ABORT, now, reason)
            return np.zeros(N_JOINTS), {}
        shift = np.linalg.norm(target - self.plan_target) if self.plan_target is not None else 0.0
        if shift > ap.replan_shift_m and math.sqrt(self.fix_var) <= ap.plan_max_std_m:
            # the target moved (or its estimate converged; an uncertain estimate from an odd view
            # does not re-plan: the pre-capture pose looks at the target again): plan again
            ready, plan = self._plan(target, inp)
            if not ready:
                self.reason = f"re-planning for a {shift * 100:.1f} cm shift (holding)"
                return np.zeros(N_JOINTS), {}
            if plan is None and shift > ap.replan_abort_shift_m:
                self._enter(Phase.ABORT, now, f"no feasible approach after the target moved {shift * 100:.1f} cm")
                return np.zeros(N_JOINTS), {}
            if plan is None:  # a small shift: the old plan still ends near it, SERVO corrects the rest
                self.events.append((now, self.phase.value, f"re-plan for a {shift * 100:.1f} cm shift failed: keeping the plan"))
            else:
                self.plan = plan
                self.events.append((now, self.phase.value, f"re-planned for a {shift * 100:.1f} cm shift: "
                                                           f"approach along {plan.label}"))
            self.plan_target = target.copy()
        a = self.plan.direction
        pre_w = target - self.plan.standoff * a
        tcp, trot = rmrc.tcp_pose(self.model, self.data, q)
        err = float(np.linalg.norm(pre_w - tcp))
        ang = rmrc.rotation_error(trot, self.plan.rotation)
        info = {"pre_capture_error_m": err, "axis_error_rad": ang}
        joints = np.asarray(inp.joint_position, float)
        limit = self._speed_limit(inp.captured)
        while self.plan.via and np.max(np.abs(joints - self.plan.via[0])) < ap.via_tolerance_rad:
            self.plan.via.pop(0)
        at_goal = not self.plan.via and np.max(np.abs(joints - self.plan.pre_joints)) < ap.via_tolerance_rad
        if (err < ap.arrive_position_m and ang < ap.arrive_axis_rad) or at_goal:
            self._enter(Phase.SERVO, now, f"at the pre-capture pose ({err * 100:.1f} cm, {ang:.2f} rad off): aligning")
            self.d_ref = self.plan.standoff
            self.pid.reset()
            self.rel_speed = None
            return self._servo(inp, q, qd, rot, problem)
        goal = self.plan.via[0] if self.plan.via else self.plan.pre_joints
        rates = self._transit_rates(joints, goal, limit)
        info["via_left"] = len(self.plan.via)
        return rates, info

    # SERVO / CAPTURE ----------------------------------------------------
    def _cage_fit(self) -> np.ndarray:
        """The cage's rotation (world) for the plan's approach direction, its roll fitted to the
        cube's current attitude estimate (it can have moved 10° since the plan: exp5_1), nearest
        the plan's roll; recomputed only when that estimate changes."""
        key = (self.plan.direction.tobytes(), self.plan.rotation.tobytes(), self.target_axes.tobytes())
        if self.cage_fit is None or self.cage_fit[0] != key:
            rot, _ = rmrc.cage_rotation(self.plan.direction, self.plan.rotation[:, 1], self.target_axes,
                                        self.robot.cubesat_edge / 2)
            self.cage_fit = (key, rot)
        return self.cage_fit[1]

    def _clear_depth(self) -> float:
        """Depth to go (m, TCP to the target along the plan's direction) above which the cage's
        mouth cannot reach the cube: ``servo.clear_depth_m`` for a cube met face-on, more by as
        far as the cube reaches further along the direction when it is leant (its faces along
        :attr:`target_axes`)."""
        half = self.robot.cubesat_edge / 2
        extent = half * float(np.sum(np.abs(self.target_axes.T @ self.plan.direction)))
        return self.cfg.servo.clear_depth_m + max(0.0, extent - half)

    def _servo(self, inp, q, qd, rot, problem):
        now = inp.time
        sv, cp = self.cfg.servo, self.cfg.capture
        dt = self.cfg.control_period_s if self.last_time is None else \
            float(np.clip(now - self.last_time, 1e-4, 2 * self.cfg.control_period_s))
        age = self._fix_age(now)
        tcp, trot = rmrc.tcp_pose(self.model, self.data, q)
        a = self.plan.direction
        clear_depth = self._clear_depth()
        close_in = self.target_world is not None and \
            float(np.dot(self._target_now(now) - tcp, a)) < clear_depth
        blind_ok = close_in and age <= self.cfg.estimate.stale_after_s + sv.blind_advance_s
        if inp.captured:
            self._enter(Phase.RETRACT, now, "captured: retracting with the payload (ω40)")
            self.tool_close = True
            return self._retract(inp, q, qd, rot, problem)
        if age > self.cfg.estimate.stale_after_s and not blind_ok:
            self.tool_close = False
            if self.phase == Phase.CAPTURE:
                self._enter(Phase.SERVO, now, "track lost while closing: tool opened")
            return self._hold_or_scan(inp, problem)
        if now - self.phase_since > sv.timeout_s and self.phase == Phase.SERVO:
            self._enter(Phase.ABORT, now, f"servo timeout ({sv.timeout_s:g} s)")
            return np.zeros(N_JOINTS), {}
        target = self._target_now(now)
        reason, margin = self.target_check(target, inp)
        if reason is not None:
            self._enter(Phase.ABORT, now, reason.replace("target beyond any reach", "target pushed out of reach"))
            return np.zeros(N_JOINTS), {}
        outside = margin < self.cfg.abort.reach_margin_m
        aim = target
        if outside:  # end at the bound, as close to the target as the free-floating arm can get
            aim = self.reach.closest_reachable(target, self.com_world)
            aim = self.com_world + (aim - self.com_world) * (1 - self.cfg.abort.reach_margin_m /
                                                             max(np.linalg.norm(aim - self.com_world), 1e-9))
        to_target = aim - tcp
        depth = float(np.dot(to_target, a))
        lateral = float(np.linalg.norm(to_target - depth * a))
        cage_rot = self._cage_fit()
        ang = rmrc.rotation_error(trot, cage_rot)

        # depth reference: align laterally first, then advance along the tool axis while the
        # cage stays clear of the cube (for a target outside the bound the TCP ends at the bound,
        # which need not be on the cube's axis)
        clear = self.clearance(q, target) if depth < clear_depth and not outside else float("inf")
        d_ref_before = self.d_ref
        advance_speed = sv.advance_speed_m_s if self.plan.advance_speed is None else self.plan.advance_speed
        if lateral < sv.lateral_gate_m and ang < sv.axis_gate_rad and clear >= sv.advance_clearance_m:
            self.d_ref = max(0.0, self.d_ref - advance_speed * dt)
        elif (lateral > sv.retreat_lateral_m or clear < sv.retreat_clearance_m) and depth < clear_depth:
            self.d_ref = min(self.plan.standoff, self.d_ref + sv.retreat_speed_m_s * dt)

        goal = aim - self.d_ref * a
        axes = approach_axes(a)
        e = axes @ (goal - tcp)                     # lateral, vertical, depth (m)
        gains = [sv.lateral, sv.vertical, sv.depth]
        kp = np.array([g.kp for g in gains])
        ki = np.array([g.ki for g in gains])
        kd = np.array([g.kd for g in gains])
        self.pid.integral = np.clip(self.pid.integral + e * dt, -sv.integral_limit_m, sv.integral_limit_m)
        if self.pid.previous is not None:
            raw = (e - self.pid.previous) / dt
            alpha = min(1.0, dt / sv.derivative_filter_s)
            self.pid.derivative = (1 - alpha) * self.pid.derivative + alpha * raw
        self.pid.previous = e
        v_axes = kp * e + ki * self.pid.integral + kd * self.pid.derivative
        v = axes.T @ v_axes + self.target_velocity   # feed-forward of a drifting target
        # and of the depth reference's rate (the goal moves along a as d_ref shrinks)
        v -= sv.depth_feedforward * (self.d_ref - d_ref_before) / dt * a
        speed = float(np.linalg.norm(v))
        if speed > sv.max_speed_m_s:
            v *= sv.max_speed_m_s / speed
        w = rmrc.rotation_rate(trot, cage_rot, sv.axis_gain, sv.max_axis_rate_rad_s)
        res = rmrc.resolve_rates(self.model, self.data, q, v, w, settings=self.cfg.rmrc,
                                 speed_limit=self._speed_limit(inp.captured),
                                 joint_limit=self.robot.joint_limit, mode="full")
        gjm = dyn.generalized_jacobian(self.model, self.data, q, "tcp")
        rel_speed = float(np.linalg.norm(gjm[:3] @ qd - self.target_velocity))
        alpha = min(1.0, dt / cp.velocity_filter_s) if cp.velocity_filter_s > 0 else 1.0
        self.rel_speed = rel_speed if self.rel_speed is None else \
            (1 - alpha) * self.rel_speed + alpha * rel_speed
        distance = float(np.linalg.norm(aim - tcp))
        info = {"tcp_error_m": distance, "lateral_m": lateral, "depth_m": depth, "axis_error_rad": ang,
                "d_ref_m": self.d_ref, "clearance_m": clear, "condition": res.condition,
                "rmrc_status": res.status,
                "relative_speed_m_s": self.rel_speed}

        # progress / stall (out of reach, limits)
        if distance < self.best_error - sv.stall_progress_m:
            self.best_error, self.best_time = distance, now
        elif now - self.best_time > sv.stall_s and self.phase == Phase.SERVO \
                and (outside or distance > 2 * cp.position_tolerance_m):
            true_gap = float(np.linalg.norm(target - tcp))
            if outside:
                bound_gap = float(np.linalg.norm(self.com_world - target)) - self.reach.r_max
                self._enter(Phase.ABORT, now, (
                    f"target outside the reach bound by {bound_gap:.3f} m: TCP stopped {true_gap:.3f} m "
                    f"from the target, {distance:.3f} m from the bound"))
            elif res.frozen:
                self._enter(Phase.ABORT, now, f"joint limit: j{res.frozen[0] + 1} at its margin, "
                                               f"TCP {true_gap:.3f} m from the target")
            else:
                self._enter(Phase.ABORT, now, f"no progress for {sv.stall_s:g} s ({res.status}), TCP "
                                               f"{true_gap:.3f} m from the target")
            return np.zeros(N_JOINTS), info

        if self.phase == Phase.SERVO:
            ready = (not outside and self.d_ref == 0.0 and distance < cp.position_tolerance_m
                     and info["relative_speed_m_s"] < cp.velocity_tolerance_m_s)
            if ready:
                if self.dwell_since is None:
                    self.dwell_since = now
                if now - self.dwell_since >= cp.dwell_s:
                    self.attempts += 1
                    self.tool_close = True
                    self.close_time = now
                    self._enter(Phase.CAPTURE, now, f"closing the tool (attempt {self.attempts}), "
                                                    f"TCP error {distance * 100:.1f} cm")
            else:
                self.dwell_since = None
                self.reason = "advancing" if self.d_ref < self.plan.standoff else "aligning laterally"
        elif self.phase == Phase.CAPTURE and now - self.close_time > cp.close_timeout_s:
            self.tool_close = False
            self.dwell_since = None
            if self.attempts >= cp.max_attempts:
                self._enter(Phase.ABORT, now, f"capture failed after {self.attempts} attempts")
                return np.zeros(N_JOINTS), info
            self._enter(Phase.SERVO, now, f"no capture after closing: tool opened, retry {self.attempts}")
        return res.rates, info

    # RETRACT ------------------------------------------------------------
    def _retract(self, inp, q, qd, rot, problem):
        now = inp.time
        rt = self.cfg.retract
        self.tool_close = True
        if not inp.captured:
            self._enter(Phase.ABORT, now, "payload lost during the retraction")
            return np.zeros(N_JOINTS), {}
        joints = np.asarray(inp.joint_position, float)
        if self.retract_goal is None:
            self.retract_via, self.retract_goal = self.plan_retract(q)
        err = float(np.max(np.abs(joints - self.retract_goal)))
        if err < rt.tolerance_rad:
            self._enter(Phase.DONE, now, "stowed with the payload")
            return np.zeros(N_JOINTS), {}
        if now - self.phase_since > rt.timeout_s:
            self._enter(Phase.ABORT, now, f"retract timeout ({rt.timeout_s:g} s)")
            return np.zeros(N_JOINTS), {}
        while self.retract_via and np.max(np.abs(joints - self.retract_via[0])) < self.cfg.approach.via_tolerance_rad:
            self.retract_via.pop(0)
        goal = self.retract_via[0] if self.retract_via else self.retract_goal
        rates = rmrc.joint_space_rates(joints, goal, self.robot.velocity_limit_payload,
                                       rt.speed_fraction, rt.gain, self.robot.joint_limit,
                                       self.cfg.rmrc.limit_stop_margin_rad,
                                       min_speed_fraction=self.cfg.approach.cruise_fraction * rt.speed_fraction)
        return rates, {"retract_error_rad": err, "via_left": len(self.retract_via)}

    def plan_retract(self, q) -> Tuple[List[np.ndarray], np.ndarray]:
        """(joint waypoints before the goal, goal) (rad) of the retraction from ``q`` (13,): for
        each goal of ``retract.keep_joint_options`` (the ``retract.pose`` fold with those joints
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
            goal = self.retract_pose.copy()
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
                    self.retract_prediction = (name, tuple(keep), rot_max, duration)
        return best if best is not None else fallback

    def held_clearance(self, q) -> float:
        """Least distance (m) from a cube held at the TCP (faces along the TCP axes) to the
        robot's collision shapes other than the cage's four panels around it."""
        tcp, rot = rmrc.tcp_pose(self.model, self.data, q)
        d = self.cube_clearance.distances(q, tcp, rot)
        return float(np.min(d[self.cube_clearance.holder_free]))


class BackgroundPlanner:
    """Runs :meth:`CaptureController.make_plan` in one worker thread on a twin of the controller
    with its own Pinocchio data and collision data (the cycle keeps using the controller's).

    :meth:`poll` submits a plan for a key (the phase and its start) and answers (False, None)
    until it is done, then (True, plan) once; the twin's rejection counts are copied back. A
    result for another key is dropped and a new plan asked."""

    def __init__(self, controller: "CaptureController"):
        self.twin = copy.copy(controller)
        self.twin.planner = None
        self.twin.cancel = threading.Event()
        self.twin.data = controller.model.createData()
        self.twin.payload_data = controller.payload_model.createData()
        self.twin.cube_clearance = CubeClearance(controller.model, controller.robot.cubesat_edge)
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="capture-planner")
        self.future: Optional[Future] = None
        self.key = None

    def _run(self, target_axes, target_world, inp):
        self.twin.target_axes = target_axes
        plan = self.twin.make_plan(target_world, inp)
        return plan, dict(self.twin.plan_rejections)

    def poll(self, controller, key, target_world, inp) -> Tuple[bool, Optional[Plan]]:
        if self.future is not None and self.future.done():
            if self.key == key:
                plan, rejections = self.future.result()
                self.future, self.key = None, None
                controller.plan_rejections = rejections
                return True, plan
            self.future, self.key = None, None
        if self.future is None:
            self.key = key
            self.future = self.pool.submit(self._run, controller.target_axes.copy(),
                                           np.asarray(target_world, float).copy(), copy.deepcopy(inp))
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
