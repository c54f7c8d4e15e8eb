"""The hybrid capture state machine of PROCaN (ROS-free core of the ``controller`` node).

Cycle (PROCAN.md §5), one :meth:`CaptureController.step` per control period:

* **SCAN** — move the scan joints through ``scan.waypoints`` until a fresh, tracked estimate
  arrives; then check the target (at the base / beyond any reach → ABORT) and plan. The first
  scan sweeps the wrist to the front at the stowed fold, then raises the arm to a look-out fold
  (the wrist high behind the shoulder) whose wrist sweep sees targets close to the front whole
  (a light base, ``scan.light_base_max_kg``, rises first: ``scan.light_waypoints``, at
  ``scan.light_gain``);
  a scan after a lost track sweeps only the wrist (``scan.rescan_*``) from where the arm is.
  A new track whose σ is above ``approach.plan_max_std_m`` is left to settle (the arm holds);
  one still settling after ``scan.settle_look_after_s`` has the wrist turn the laser onto it.
  The plan takes the cube's faces along its attitude from range fusion when that is certain
  (σ below ``estimate.orientation_max_std_rad``), along the world axes otherwise; where those
  give no feasible approach, once more along a less certain attitude (σ below
  ``estimate.orientation_fallback_std_rad``), taken from then on if it gives one.
  No feasible approach from where the target was found: once a track, the joints' straight
  line back to ``scan.reposition_pose`` (stowed; zero momentum: retracing the scan's rise turns
  the base back; where that line clips the cube, the wrist first, then the arm), the wrist
  turned to keep the laser on the fix, a look there for the cube's
  attitude (``scan.reposition_look_s``), and the plan again; a second failure → ABORT.
* **APPROACH** — deliberative: the plan of :meth:`procan_ros.motion_planner.MotionPlanner.make_plan`
  (an approach direction, its pre-capture and capture poses by IK, a joint path predicted
  free-floating; the best score of duration and predicted base rotation), made inline or in a
  background thread.
  The arm follows the path in joint space (the 6-D GJM is near-singular at the folded start
  poses); a target that moves is re-planned.
* **SERVO** — reactive: PID (lateral, vertical, depth axes of the approach direction) on the fused
  position error → v_d (world) → θ̇ = J*⁺ v_d (:func:`procan_ros.rmrc.resolve_rates`, the full
  twist: the tool axis on the approach direction, the cage's roll fitted to the cube's current
  attitude estimate). Anti-clip: the depth reference only advances while the lateral and axis
  errors are inside their gates and, with the cube inside the clear depth, the robot keeps
  ``servo.advance_clearance_m`` from it; it backs off when the lateral error grows or the
  clearance falls below ``servo.retreat_clearance_m`` with the cube near the cage mouth — align
  laterally first, then advance along the tool axis with the cage open. An attitude estimate
  less certain than ``estimate.orientation_max_std_rad`` (below
  ``estimate.orientation_fallback_std_rad``) is taken for the cage where it is more than
  ``estimate.orientation_reject_sigma`` σ from the axes the plan took; if the cube does not fit
  the cage along the plan's direction at it, back to SCAN, which plans again.
* **CAPTURE** — error and relative velocity inside tolerances for ``dwell_s`` → close the tool
  (also where the error has stopped shrinking inside ``capture.stationary_tolerance_m`` for
  ``stationary_s``: the servo held short by the GJM's conditioning, PROCAN.md §5 step 7);
  ``/tool/captured`` → RETRACT; no capture within ``close_timeout_s`` → open, back to SERVO
  (``max_attempts``).
* **RETRACT** — joint-space line to ``retract.pose`` (stowed) within ω40 → **DONE**.
* **ABORT** — with a reason: target at the base, beyond any reach, pushed out of reach, joint
  limit / stall, timeouts, failed captures.

Estimates: a stale, NaN, untracked or too uncertain estimate is ignored; without a fresh fix the
arm holds (zero rates, through the acceleration limiter: never a jump) and after
``estimate.lost_after_s`` goes back to SCAN (in SERVO counted from the arrival at the pre-capture
pose, which looks at the target again after a blind transit, when the fix is older). Close to the target (inside the cage's clear depth)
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

import itertools
import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Dict, List, Optional, Tuple

import numpy as np
import pinocchio as pin

from procan_ros import dynamics as dyn
from procan_ros import rmrc
from procan_ros.controller_config import ControllerConfig
from procan_ros.motion_planner import BackgroundPlanner, MotionPlanner, Plan
from procan_ros.reach_bound import ReachBound, reach_bound
from procan_ros.robot_config import N_JOINTS, RobotConfig
from procan_ros.target_estimator import attitude_difference


def fix_weight(filter_ratio: float, fix_var: float, estimate_var: float) -> float:
    """The share (0..1) a new estimate takes in the controller's world-frame fix: the first-order
    smoothing's ``min(1, dt / position_filter_s)`` (``filter_ratio``); where that would take it
    whole (after a gap) and it is less certain than the fix (variances m², the fix's grown to
    the estimate's stamp), twice its precision share instead (as certain: whole).

    "After a gap" is one ``position_filter_s`` (0.1 s: a dropped camera frame or more; frames
    come every 67 ms); estimates on schedule are smoothed as before, whatever their σ (weighing
    them all by certainty slowed exp3 by 0.7 s and exp4 by 1.1 s, and exp1 seed 2 aborted).

    After a blind transit the smoothing alone took whatever came first: exp1 with the robot's
    body masked re-started its track at 14.54 s on an estimate 7.7 cm off at σ 27 mm (the fix,
    3.7 s old, 1.2 cm off at σ 4 mm); the fix went there, the estimates 2 mm off at σ 5 mm that
    followed were held back as jumps from it, and the approach was re-planned for a 5.3 cm
    shift."""
    w = min(1.0, max(0.0, float(filter_ratio)))
    if w < 1.0 or estimate_var <= fix_var:
        return w
    return 2.0 * float(fix_var) / (float(fix_var) + float(estimate_var))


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
    3×3 (m²), stamp (s, sim time), ``tracking`` false when the tracker has lost it; the cube's
    attitude, if estimated, with its σ (rad; the plan takes it as its faces below
    ``estimate.orientation_max_std_rad``)."""

    position: np.ndarray
    covariance: np.ndarray
    stamp: float
    tracking: bool = True
    orientation: Optional[np.ndarray] = None   # quaternion x y z w in base_link, if estimated
    orientation_std: float = 0.0               # rad, σ of that attitude (0: as given)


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
        # the first scan's waypoints: a light base rises first (scan.light_base_max_kg)
        light = self.base_mass <= config.scan.light_base_max_kg
        self.scan_waypoints = config.scan.light_waypoints if light else config.scan.waypoints
        self.scan_gain = config.scan.light_gain if light else config.scan.gain   # 1/s, every scan's
        # the approach plan, the retraction and the free-floating predictions
        self.motion_planner = MotionPlanner(robot, config, base_mass, self.model)
        # plans in a worker thread (real time: the cycle goes on, holding, while a plan takes
        # seconds); inline (lock-step, tests): the cycle waits and runs are deterministic
        self.background_planner = BackgroundPlanner(self.motion_planner) if background_planning else None
        self.restarts = 0     # times the clock went back and the controller started over (step)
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
        self.plan_target: Optional[np.ndarray] = None    # the target last planned (or re-planned) for
        self.plan_origin: Optional[np.ndarray] = None    # the target the plan being followed was made for
        self.d_ref = 0.0
        self.advance_realised = None   # SERVO: the last cycle's advance towards the target (m/s along the approach axis) where the speed caps bound it
        self.arrived_at: Optional[float] = None      # SERVO: when the approach reached the pre-capture pose (s)
        self.rel_velocity: Optional[np.ndarray] = None   # SERVO: low-passed TCP-target velocity (m/s, world)
        self.pid = _Pid()
        self.scan_index = 0
        self.rescan = False                          # SCAN after a lost track: scan.rescan_* waypoints
        self.backoff_best: Optional[Tuple[float, float]] = None   # (farthest distance m, when)
        self.backoff_blocked = False                 # the back-off stopped gaining: sweep from here
        self.settle_since: Optional[float] = None   # SCAN: since when a fresh track has been settling
        self.reposition_goal: Optional[np.ndarray] = None   # SCAN: joints the arm goes back to, to plan there
        self.reposition_vias: List[np.ndarray] = []          # ... through these first (the rise retraced)
        self.reposition_retraced = False                     # ... the way there retraces the rise
        self.reposition_look_until: Optional[float] = None  # ... then looks at the target until then
        self.reposition_since = 0.0                 # ... since when (s; approach.timeout_s bounds the line)
        self.repositioned = False                   # ... once a track (a second plan failing aborts)
        self.orientation_known = False              # the last estimate taken carried the cube's attitude
        # ... or one less certain (σ below estimate.orientation_fallback_std_rad): its face axes
        # (columns, world), for one more plan where the world axes give none
        self.fallback_axes: Optional[np.ndarray] = None
        self.fallback_std = float("inf")            # rad, that attitude's σ
        self.planning_fallback: Optional[np.ndarray] = None   # SCAN: the axes of the plan asked along it
        self.attitude_refit = False   # SERVO: the cube's axes changed (is it still fit for the plan?)
        self.cage_fit = None      # SERVO: ((plan direction, plan rotation, cube axes), cage rotation, half width)
        self.dwell_since: Optional[float] = None
        self.close_time: Optional[float] = None
        self.attempts = 0
        self.best_error = float("inf")
        self.best_time: Optional[float] = None
        self.com_world: Optional[np.ndarray] = None
        self.events: List[Tuple[float, str, str]] = []
        self.retract_via: Optional[List[np.ndarray]] = None
        self.retract_goal: Optional[np.ndarray] = None
        self.plan_rejections: Dict[str, int] = {}    # the last plan's, by reason
        if self.background_planner is not None:
            self.background_planner.discard()
        # the cube's face axes (columns, world): the world axes unless the estimate has an orientation
        self.target_axes = np.eye(3)

    def _enter(self, phase: Phase, now: float, reason: str) -> None:
        if phase != self.phase:
            self.events.append((now, phase.value, reason))
        self.phase, self.phase_since, self.reason = phase, now, reason
        self.dwell_since = None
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
        axes, ori_std = None, float(inp.estimate.orientation_std)
        if inp.estimate.orientation is not None and math.isfinite(ori_std):
            o = np.asarray(inp.estimate.orientation, dtype=float).reshape(-1)
            if o.shape == (4,) and np.all(np.isfinite(o)) and np.linalg.norm(o) > 1e-6:
                axes = rot @ pin.Quaternion(o / np.linalg.norm(o)).toRotationMatrix()
        self.orientation_known = axes is not None and ori_std < est.orientation_max_std_rad
        fallback = axes is not None and ori_std < est.orientation_fallback_std_rad
        if self.orientation_known:
            if self.plan is not None and self.phase in (Phase.APPROACH, Phase.SERVO, Phase.CAPTURE) \
                    and not inp.captured and not np.array_equal(axes, self.target_axes):
                self.attitude_refit = True
            self.target_axes = axes
        elif fallback and self.phase in (Phase.SERVO, Phase.CAPTURE) and not inp.captured:
            off = attitude_difference(self.target_axes, axes)
            if off > est.orientation_reject_sigma * ori_std:
                # the cube is not where the plan took its faces to be: the cage's roll follows
                # the attitude seen from close by (its roll, _cage_fit; the clear depth)
                self.target_axes = axes
                self.attitude_refit = True
                self.events.append((inp.time, self.phase.value, f"the cube's attitude {math.degrees(off):.0f}° "
                                                                f"off its axes (σ {math.degrees(ori_std):.1f}°): "
                                                                "taken"))
        self.fallback_axes, self.fallback_std = (axes, ori_std) if fallback else (None, float("inf"))
        if self.target_world is not None and self.fix_stamp is not None and stamp > self.fix_stamp:
            dt = stamp - self.fix_stamp
            # as _target_now: extrapolated for at most max_extrapolation_s (after a long gap the
            # fix may keep most of its prediction, fix_weight)
            reach = min(dt, est.max_extrapolation_s)
            predicted = self.target_world + self.target_velocity * reach
            # first-order smoothing of the fix (noise at the TCP scale; after a gap, by certainty)
            prior_var = self.fix_var + (est.jump_growth_m_s * reach) ** 2
            smoothing = min(1.0, dt / est.position_filter_s)
            w = fix_weight(smoothing, prior_var, var)
            p_world = predicted + w * (p_world - predicted)
            if math.sqrt(max(var, self.fix_var)) <= est.velocity_max_std_m:
                raw = (p_world - self.target_world) / dt
                alpha = min(1.0, dt / est.velocity_filter_s)
                self.target_velocity = (1 - alpha) * self.target_velocity + alpha * raw
            if w < smoothing:   # partly taken by its certainty: so is its σ
                var = (1 - w) * prior_var + w * var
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

    def make_plan(self, target_world: np.ndarray, inp: ControlInput,
                  axes: Optional[np.ndarray] = None) -> Optional[Plan]:
        """The approach plan for a target at ``target_world`` (m, world) from the measurements
        ``inp`` (:meth:`procan_ros.motion_planner.MotionPlanner.make_plan`, the cube's faces
        along ``axes``, default :attr:`target_axes`); its rejection counts in
        :attr:`plan_rejections`."""
        axes = self.target_axes if axes is None else axes
        plan = self.motion_planner.make_plan(target_world, axes, *self._plan_inputs(inp))
        self.plan_rejections = self.motion_planner.plan_rejections
        return plan

    def _plan_inputs(self, inp: ControlInput) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q0 (13,), joints rad, speed limits rad/s) of a plan from ``inp``."""
        return self._q(inp), np.asarray(inp.joint_position, float), self._speed_limit(inp.captured)

    def _plan(self, target_world: np.ndarray, inp: ControlInput,
              axes: Optional[np.ndarray] = None) -> Tuple[bool, Optional[Plan]]:
        """(ready, plan) for ``target_world`` (the faces along ``axes``, default
        :attr:`target_axes`): inline, :meth:`make_plan` now; with a background planner, (False,
        None) while the worker plans (the caller holds), then its result. A result is for the
        phase it was asked in, and for the world axes or others: one asked before a phase change
        is dropped, and one asked from joints further than ``approach.via_tolerance_rad`` from
        the current ones is asked again. A planner that raises gives no plan, the error as its
        rejection (the run aborts with it)."""
        try:
            if self.background_planner is None:
                return True, self.make_plan(target_world, inp, axes)
            key = (self.phase, self.phase_since, axes is not None)
            args = (key, target_world, self.target_axes if axes is None else axes) + self._plan_inputs(inp)
            ready, plan = self.background_planner.poll(*args)
            if ready and plan is not None and np.max(np.abs(np.asarray(inp.joint_position, float)
                                                            - self.background_planner.asked_joints)) \
                    > self.cfg.approach.via_tolerance_rad:
                # made from where the arm was when it was asked (it moved on since: a sweep or a
                # back-off without a fresh fix, a look while the track settled): ask again from here
                return self.background_planner.poll(*args)
        except Exception as exc:    # noqa: BLE001 - a planner bug ends the run with its reason, not the node
            self.plan_rejections = {f"planner error ({type(exc).__name__}: {exc})": 1}
            return True, None
        if ready:
            self.plan_rejections = self.background_planner.rejections
        return ready, plan

    def clearance(self, q, target_world) -> float:
        """:meth:`procan_ros.motion_planner.MotionPlanner.clearance` (m) to the cube at
        ``target_world`` with its faces along :attr:`target_axes` (the cycle's thread is the
        inline planner's)."""
        return self.motion_planner.clearance(q, target_world, self.target_axes)

    # ------------------------------------------------------------------ the cycle
    def clock_back(self, now: float) -> float:
        """How far (s) ``now`` lies before the last cycle's time (0 when it does not)."""
        return 0.0 if self.last_time is None else max(0.0, self.last_time - float(now))

    def restarts_at(self, now: float) -> bool:
        """Whether a cycle at ``now`` starts the controller over (:meth:`step`): the clock went
        back more than ``clock_back_restart_s``."""
        return self.clock_back(now) > self.cfg.clock_back_restart_s

    def step(self, inp: ControlInput) -> ControlOutput:
        now = float(inp.time)
        back = self.clock_back(now)
        if back > 1e-9:
            if not self.restarts_at(now):
                # a state re-sent with an older stamp: not a new cycle (the timers stay as they are)
                return ControlOutput(self.prev_rates.copy(), bool(self.tool_close), self.phase.value,
                                     self.reason, {"clock_back_s": back})
            # the clock went back (a bag replayed in a loop, a world restarted): every stamp and
            # timer of the run so far is ahead of it, so start over from SCAN (a held payload stays
            # held)
            self.reset()
            self.tool_close = bool(inp.captured)
            self.restarts += 1
            self.events.append((now, self.phase.value, f"time went back {back:.2f} s: restarted"))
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
            ready, plan = self._plan(target, inp, self.planning_fallback)
            if ready and plan is None and self.planning_fallback is None and not self.orientation_known \
                    and self.fallback_axes is not None:
                off = attitude_difference(self.target_axes, self.fallback_axes)
                if off > self.cfg.estimate.orientation_reject_sigma * self.fallback_std:
                    # nothing along the axes taken so far (the world axes), the cube's attitude not
                    # yet certain but elsewhere: once more along it (estimate.orientation_fallback_std_rad)
                    self.planning_fallback = self.fallback_axes.copy()
                    self.events.append((now, self.phase.value, "no feasible approach along the axes taken "
                                                               "so far: planning along the cube's attitude of σ "
                                                               f"{math.degrees(self.fallback_std):.1f}° "
                                                               f"({math.degrees(off):.0f}° from them)"))
                    ready, plan = self._plan(target, inp, self.planning_fallback)
            if not ready:
                self.reason = "target found: planning the approach (holding)"
                return np.zeros(N_JOINTS), {}
            if self.planning_fallback is not None:
                if plan is not None:   # the cube is taken along them from now (until a certain attitude)
                    self.target_axes = self.planning_fallback
                self.planning_fallback = None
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
            self.plan, self.plan_target, self.plan_origin = plan, target.copy(), target.copy()
            note = "" if margin >= self.cfg.abort.reach_margin_m else \
                f"; target {-margin:.3f} m outside the reach bound: going to the bound"
            self._enter(Phase.APPROACH, now, f"target found; approach along {plan.label}, predicted base "
                                             f"rotation {plan.predicted_rotation:.3f} rad{note}")
            return self._approach(inp, q, qd, rot, None)
        self.settle_since = None
        self.planning_fallback = None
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
            (list(sc.joints), self.scan_waypoints)
        goal = np.asarray(waypoints[self.scan_index % len(waypoints)])
        if np.max(np.abs(joints[idx] - goal)) < sc.waypoint_tolerance_rad:
            self.scan_index += 1
            goal = np.asarray(waypoints[self.scan_index % len(waypoints)])
        full_goal = joints.copy()
        full_goal[idx] = goal
        rates = rmrc.joint_space_rates(joints, full_goal, self._speed_limit(inp.captured),
                                       sc.speed_fraction, self.scan_gain, self.robot.joint_limit,
                                       self.cfg.rmrc.limit_stop_margin_rad)
        if self.reason.startswith("track lost near the target: backing off ("):
            self.reason = "track lost: scanning"
        return rates, {"scan_waypoint": self.scan_index % len(waypoints)}

    def _look_goal(self, q, target_world, captured: bool) -> np.ndarray:
        """Joints (rad): j1-j3 of ``scan.reposition_pose`` with the wrist turned so that the
        laser's beam points at ``target_world`` from there (the base where the joints' line there
        is predicted to leave it)."""
        limit = self._speed_limit(captured)
        at, _, _, _ = self.motion_planner.simulate_path(q, [self.reposition_pose.copy()], limit)
        for _ in range(200):      # the look's own law, run to rest (its rates are capped, 0.05 s steps)
            rates = self._look_at_rates(at, target_world, captured)
            if np.max(np.abs(rates)) < 1e-3:
                break
            at[7:] += 0.05 * rates
        return at[7:].copy()

    def _reposition_goal(self, q, target_world, captured: bool) -> Optional[np.ndarray]:
        """Where SCAN may take the arm to plan again (None: it may not): the straight line to
        :meth:`_look_goal`; where that line comes within ``approach.clearance_m`` of the cube,
        the rise retraced (:attr:`reposition_vias`: the wrist to the pose's first, all at once or,
        where that comes too close, its joints one at a time; then the arm) to
        ``scan.reposition_pose`` itself, from where the first scan goes on. Once a track; not
        when the arm is there already, when neither way clears the cube, or when it is not
        predicted to turn the base back."""
        if self.reposition_pose is None or self.repositioned:
            return None
        limit = self._speed_limit(captured)
        goal = self._look_goal(q, target_world, captured)
        if np.max(np.abs(goal - q[7:])[:3]) < self.cfg.approach.via_tolerance_rad:
            return None
        # the straight line; where it comes too close to the cube, the way the scan rose retraced:
        # the wrist back to the pose's first, then the arm (exp2's light base, found on the rise)
        # (there the first scan goes on from the pose, its wrist sweep finds the target again);
        # where turning the whole wrist at once comes too close, its joints one at a time
        # (exp2 with the body mask, found 0.26 s further up the rise: all at once 1.25 cm, j5
        # first 1.85 cm)
        pose = self.reposition_pose.copy()
        wrist_back = np.concatenate([q[7:10], pose[3:]])
        ways = [([], goal), ([wrist_back], pose)]
        moving = [j for j in range(3, N_JOINTS) if abs(q[7 + j] - pose[j]) >= self.cfg.approach.via_tolerance_rad]
        if len(moving) > 1:
            for order in itertools.permutations(moving):
                joints, vias = q[7:].copy(), []
                for j in order[:-1]:
                    joints[j] = pose[j]
                    vias.append(joints.copy())
                ways.append((vias + [wrist_back], pose))
        for vias, end in ways:
            there, _, clear, _ = self.motion_planner.simulate_path(q, vias + [end], limit, target_world,
                                                                   target_axes=self.target_axes)
            if clear >= self.cfg.approach.clearance_m and \
                    rmrc.base_rotation_angle(there) < rmrc.base_rotation_angle(q):
                self.reposition_vias = [v.copy() for v in vias]
                self.reposition_retraced = bool(vias)
                return end
        return None

    def _reposition(self, inp, q) -> Tuple[np.ndarray, dict]:
        """SCAN after a failed plan: the joints' straight line to :attr:`reposition_goal`
        (approach gains and speed; zero momentum: retracing the scan's rise turns the base back),
        then the wrist keeps the laser on the fix (:meth:`_look_at_rates`) for up to
        ``scan.reposition_look_s`` or until a fresh estimate carries the cube's attitude; the next
        fresh estimate is then planned on."""
        now, ap, sc = inp.time, self.cfg.approach, self.cfg.scan
        joints = np.asarray(inp.joint_position, float)
        if self.reposition_goal is not None and self.reposition_vias and \
                np.max(np.abs(self.reposition_vias[0] - joints)) < ap.via_tolerance_rad:
            self.reposition_vias.pop(0)
        if self.reposition_goal is not None and not self.reposition_vias and \
                np.max(np.abs(self.reposition_goal - joints)) < ap.via_tolerance_rad:
            self.reposition_goal = None
            turned = rmrc.base_rotation_angle(q)
            if self.reposition_retraced:
                # the rise retraced: the first scan goes on after the pose (its front sweep)
                idx = list(sc.joints)
                at = [k for k, w in enumerate(self.scan_waypoints)
                      if np.max(np.abs(np.asarray(w) - self.reposition_pose[idx])) < sc.waypoint_tolerance_rad]
                self.scan_index, self.rescan = (at[0] + 1 if at else 0), False
                self.settle_since = None
                self.events.append((now, self.phase.value, f"at {sc.reposition_pose} (the rise retraced), the "
                                    f"base turned {turned:.3f} rad: scanning on from there"))
                return np.zeros(N_JOINTS), {"repositioning": True}
            self.reposition_look_until = now + sc.reposition_look_s
            self.events.append((now, self.phase.value, f"at {sc.reposition_pose}, the base turned "
                                f"{turned:.3f} rad: looking at the target"))
        if self.reposition_goal is not None and now - self.reposition_since > ap.timeout_s:
            self.reposition_goal = None
            self._enter(Phase.ABORT, now, f"the arm did not reach {sc.reposition_pose} within "
                                          f"{ap.timeout_s:g} s (no feasible approach from where the target was found)")
            return np.zeros(N_JOINTS), {}
        if self.reposition_goal is not None:
            towards = self.reposition_vias[0] if self.reposition_vias else self.reposition_goal
            self.reason = f"no feasible approach from here: the arm back to {sc.reposition_pose}"
            return self._transit_rates(joints, towards, self._speed_limit(inp.captured)), \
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
        ``approach.clearance_m`` of the cube there (where it is that close already: unless it
        takes the robot away from the cube)."""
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
        # approach.predict_step_s ahead; where it is that close already, only away from it)
        ahead = q.copy()
        ahead[7:] = q[7:] + rates * self.cfg.approach.predict_step_s
        clear = self.clearance(ahead, target_world)
        if clear < self.cfg.approach.clearance_m and clear <= self.clearance(q, target_world):
            return np.zeros(N_JOINTS)
        return rates

    def _hold_or_scan(self, inp, problem) -> Tuple[np.ndarray, dict]:
        """No fresh fix: hold still; after ``lost_after_s`` go back to SCAN (never a jump).

        In SERVO that time counts from the arrival at the pre-capture pose when the fix is
        older: a blind transit (the camera looking away, ``approach.blind_s``) ends where the
        camera looks at the target again, and the view from there gets its chance before the
        scan (exp1, world seed 3: the arm arrived with the fix 3.9 s old and went to SCAN in
        the same cycle; the rescan's new track settled 1 cm off and the re-plan grazed the cube)."""
        now = inp.time
        lost_after = self.cfg.estimate.lost_after_s
        silent = self._fix_age(now)
        if self.phase == Phase.APPROACH:
            lost_after += self._approach_blind_s(now)
        elif self.phase in (Phase.SERVO, Phase.CAPTURE) and self.arrived_at is not None:
            silent = min(silent, now - self.arrived_at)
        if silent > lost_after:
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

    def _keeps_plan_for_shift(self, plan: Plan, target: np.ndarray, inp: ControlInput,
                              moved: float) -> Optional[str]:
        """Why the plan being followed is kept although ``plan`` was found for the target's new
        estimate ``target`` (m, world), which has moved ``moved`` (m) from where that plan was
        made for; None: take ``plan``. Kept for a shift within ``approach.replan_abort_shift_m``
        when ``plan``'s predicted base rotation is more than ``approach.replan_rotation_margin_rad``
        above the current plan's (its prediction, or what the rest of its path is predicted to
        turn from here, whichever is larger) and the rest of its path keeps ``approach.clearance_m``
        from the cube at ``target``: SERVO corrects the shift, as after a failed re-plan (exp1,
        world seed 1: a 2.0 cm shift 1.1 s into the transit re-planned 1.204 -> 1.708 rad)."""
        ap = self.cfg.approach
        if moved > ap.replan_abort_shift_m or \
                plan.predicted_rotation <= self.plan.predicted_rotation + ap.replan_rotation_margin_rad:
            return None
        q0, _, limit = self._plan_inputs(inp)
        rest = list(self.plan.via) + [self.plan.pre_joints]
        _, rot, clear, _ = self.motion_planner.simulate_path(q0, rest, limit, target, target_axes=self.target_axes)
        current = max(self.plan.predicted_rotation, rot)
        if clear < ap.clearance_m or plan.predicted_rotation <= current + ap.replan_rotation_margin_rad:
            return None
        return (f"would turn the base {plan.predicted_rotation:.3f} rad (the plan {current:.3f}; "
                f"its path clears the cube by {clear * 100:.1f} cm)")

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
        if self._unfit_after_refit(now):
            return np.zeros(N_JOINTS), {}
        shift = np.linalg.norm(target - self.plan_target) if self.plan_target is not None else 0.0
        if shift > ap.replan_shift_m and math.sqrt(self.fix_var) <= ap.plan_max_std_m:
            # the target moved (or its estimate converged; an uncertain estimate from an odd view
            # does not re-plan: the pre-capture pose looks at the target again): plan again
            ready, plan = self._plan(target, inp)
            if not ready:
                self.reason = f"re-planning for a {shift * 100:.1f} cm shift (holding)"
                return np.zeros(N_JOINTS), {}
            # the drift from the target the plan being followed was made for (failed re-plans in
            # between do not reset it)
            drift = float(np.linalg.norm(target - self.plan_origin)) if self.plan_origin is not None else shift
            if plan is None and max(shift, drift) > ap.replan_abort_shift_m:
                self._enter(Phase.ABORT, now, f"no feasible approach after the target moved "
                                              f"{max(shift, drift) * 100:.1f} cm")
                return np.zeros(N_JOINTS), {}
            kept = None if plan is None else self._keeps_plan_for_shift(plan, target, inp, max(shift, drift))
            if plan is None:  # a small shift: the old plan still ends near it, SERVO corrects the rest
                self.events.append((now, self.phase.value, f"re-plan for a {shift * 100:.1f} cm shift failed: keeping the plan"))
            elif kept is not None:
                self.events.append((now, self.phase.value, f"re-plan for a {shift * 100:.1f} cm shift {kept}: keeping the plan"))
            else:
                self.plan, self.plan_origin = plan, target.copy()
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
            self.arrived_at = now
            self.d_ref = self.plan.standoff
            self.advance_realised = None
            self.pid.reset()
            self.rel_velocity = None
            return self._servo(inp, q, qd, rot, problem)
        goal = self.plan.via[0] if self.plan.via else self.plan.pre_joints
        rates = self._transit_rates(joints, goal, limit)
        info["via_left"] = len(self.plan.via)
        return rates, info

    # SERVO / CAPTURE ----------------------------------------------------
    def _cage_fit(self) -> Tuple[np.ndarray, float]:
        """The cage's rotation (world) for the plan's approach direction, its roll fitted to the
        cube's current attitude estimate (it can have moved 10° since the plan: exp5_1), nearest
        the plan's roll, and the cube's half width across the cage then (m); recomputed only
        when that estimate changes."""
        key = (self.plan.direction.tobytes(), self.plan.rotation.tobytes(), self.target_axes.tobytes())
        if self.cage_fit is None or self.cage_fit[0] != key:
            rot, half = rmrc.cage_rotation(self.plan.direction, self.plan.rotation[:, 1], self.target_axes,
                                           self.robot.cubesat_edge / 2)
            self.cage_fit = (key, rot, half)
        return self.cage_fit[1], self.cage_fit[2]

    def _clear_depth(self) -> float:
        """Depth to go (m, TCP to the target along the plan's direction) above which the cage's
        mouth cannot reach the cube: ``servo.clear_depth_m`` for a cube met face-on, more by as
        far as the cube reaches further along the direction when it is leant (its faces along
        :attr:`target_axes`)."""
        half = self.robot.cubesat_edge / 2
        extent = half * float(np.sum(np.abs(self.target_axes.T @ self.plan.direction)))
        return self.cfg.servo.clear_depth_m + max(0.0, extent - half)

    def _unfit_after_refit(self, now: float) -> bool:
        """After a change of the cube's axes (:attr:`attitude_refit`): where the cube along the
        plan's direction leaves less than ``approach.refit_margin_m`` inside the cage at any
        roll, back to SCAN (it plans again at once on a fresh fix); True then."""
        if not self.attitude_refit:
            return False
        self.attitude_refit = False
        room = self.robot.tool_cage["inner_width_m"] / 2 - self.cfg.approach.refit_margin_m
        _, half = self._cage_fit()
        if half <= room:
            return False
        self.tool_close = False
        self._enter(Phase.SCAN, now, f"the cube at its attitude does not fit the cage along {self.plan.label} "
                                     f"({half * 100:.1f} cm half width across it): planning again")
        self.scan_index, self.rescan = 0, True
        self.backoff_best, self.backoff_blocked = None, False
        return True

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
        if self._unfit_after_refit(now):
            return np.zeros(N_JOINTS), {}
        if age > self.cfg.estimate.stale_after_s and not blind_ok:
            self.tool_close = False
            self.dwell_since = None         # the dwell starts again once the fix is fresh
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
        cage_rot, _ = self._cage_fit()
        ang = rmrc.rotation_error(trot, cage_rot)

        # depth reference: align laterally first, then advance along the tool axis while the
        # cage stays clear of the cube (for a target outside the bound the TCP ends at the bound,
        # which need not be on the cube's axis)
        clear = self.clearance(q, target) if depth < clear_depth and not outside else float("inf")
        d_ref_before = self.d_ref
        # the nominal speed, or the plan's slow-leg speed (servo.follow_plan_leg_speed): the
        # governed ramp below slows a leg whose joints cannot keep up by itself (exp5_1 and exp1,
        # planned at 3 cm/s: 15.3 and 21.8 s at it, 14.4 and 19.9 s governed from 6 cm/s)
        advance_speed = self.plan.advance_speed if sv.follow_plan_leg_speed and \
            self.plan.advance_speed is not None else sv.advance_speed_m_s
        # where the speed caps bound the last cycle, the advance the RMRC realised then: a ramp
        # that runs ahead of a speed-limited arm adds its lead to the depth command (exp1 world
        # seed 1 at 6 cm/s: the arm at 4.5 cm/s, the reference 2.5 cm ahead). (The nominal speed
        # times the realised share of the commanded advance, which holds the lead's own command,
        # settled 2 cm ahead in the 0.2 ω test from 6 cm/s.) At least servo.advance_min_scale of
        # the nominal speed, so that the ramp still ends where the alignment alone takes every cap
        if self.advance_realised is not None:
            advance_speed = float(np.clip(self.advance_realised, sv.advance_min_scale * advance_speed,
                                          advance_speed))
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
        # the advance gives way first where the joints' speed caps bind: the alignment across
        # the approach axis keeps its speed (the uniform scaling starved it: exp1 world seed 1)
        res, _ = rmrc.resolve_rates_advance_last(
            self.model, self.data, q, v, w, a, settings=self.cfg.rmrc,
            speed_limit=self._speed_limit(inp.captured), joint_limit=self.robot.joint_limit, mode="full")
        # the ramp waits for an arm its speed caps hold back, by its advance relative to the
        # target as the depth reference is (a drifting target's velocity is in v); not in the
        # GJM's slow-down, where the arm is meant to stop short and the ramp at the cube lets the
        # stationary test close (exp1 at λ 0.01: 1.0 s later to the capture slowed there too)
        self.advance_realised = float(np.dot(res.tcp_twist[:3] - self.target_velocity, a)) \
            if res.status == "speed_limited" else None
        # the relative velocity low-passed as a vector, then its norm: the servos move the joints
        # in PWM steps, so the measured rates jump between 0 and a few tenths of a rad/s, and
        # joints that step in turn while their TCP motions cancel (J1 against J4 in exp5_1's leg)
        # read 3-6 cm/s at the TCP where it closes on the cube at ~1 cm/s; the filtered norm kept
        # that bias and held the dwell off ~1 s (whole graph)
        gjm = dyn.generalized_jacobian(self.model, self.data, q, "tcp")
        rel_velocity = gjm[:3] @ qd - self.target_velocity
        alpha = min(1.0, dt / cp.velocity_filter_s) if cp.velocity_filter_s > 0 else 1.0
        self.rel_velocity = rel_velocity if self.rel_velocity is None else \
            (1 - alpha) * self.rel_velocity + alpha * rel_velocity
        distance = float(np.linalg.norm(aim - tcp))
        info = {"tcp_error_m": distance, "lateral_m": lateral, "depth_m": depth, "axis_error_rad": ang,
                "d_ref_m": self.d_ref, "clearance_m": clear, "condition": res.condition,
                "rmrc_status": res.status,
                "relative_speed_m_s": float(np.linalg.norm(self.rel_velocity))}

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
            still = not outside and self.d_ref == 0.0 and info["relative_speed_m_s"] < cp.velocity_tolerance_m_s
            # the error stationary near the capture pose (stopped short by the GJM's conditioning
            # or a joint's margin): close there (capture.stationary_tolerance_m)
            within = distance < cp.position_tolerance_m
            stationary = distance < cp.stationary_tolerance_m and now - self.best_time >= cp.stationary_s
            ready = still and (within or stationary)
            if ready:
                if self.dwell_since is None:
                    self.dwell_since = now
                if now - self.dwell_since >= cp.dwell_s:
                    self.attempts += 1
                    self.tool_close = True
                    self.close_time = now
                    how = "" if within else \
                        f", stationary for {now - self.best_time:.1f} s ({res.status})"
                    self._enter(Phase.CAPTURE, now, f"closing the tool (attempt {self.attempts}), "
                                                    f"TCP error {distance * 100:.1f} cm{how}")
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
            self.retract_via, self.retract_goal = self.motion_planner.plan_retract(q, self.retract_pose)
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
