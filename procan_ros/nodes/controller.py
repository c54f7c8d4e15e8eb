"""``controller`` node: the hybrid capture state machine (:mod:`procan_ros.capture_phases`) on topics.

Subscribes ``/joint_states`` and ``/base/odom`` (one control cycle per world period: the step runs
when both of a stamp have arrived), ``/target/estimate`` (PoseWithCovarianceStamped in
``base_link``, from ``range_fusion``), ``/target/status`` (DiagnosticStatus: TRACKING / LOST /
NO_TRACK / HELD), ``/tool/captured``, ``/servo/pulse_us`` (only to know that a command was
answered). Publishes ``/controller/commands`` (Float64MultiArray, j1..j6 rad/s,
one per cycle — lock-step runs rely on it), ``/tool/command`` (Bool, on change),
``/controller/phase`` (String, transient-local, on change) and ``/diagnostics`` (status
``controller``: phase, reason, the reach bound of the scenario and the target's margin).

Planning takes seconds: with ``background_planning`` (default) it runs in a worker thread and the
cycle goes on commanding a hold; ``procan run`` in lock-step turns it off, so the world waits for
the plan and runs stay deterministic. ``estimate_min_age_s`` (0: the latest estimate to arrive;
lock-step runs: 1.5 control periods) has a cycle take its estimate and track flag by their stamps
(:class:`PerceptionInputs`), whatever order range_fusion's messages and the world's next state
arrive in. A state offered again (lock-step start-up) is not stepped twice; its command is sent
again only when it or its answer may have been lost: no subscriber at all when it went out, or
the state still offered ``command_repeat_after_s`` after the command or, once a
``/servo/pulse_us`` came, after that answer (the world did not get it). A servo driver slow to
start had applied the first command when a repeat 2 s after it came, and integrated the repeat as
one more period.

Never reads ``/target/ground_truth``. An estimate with NaN values or a non-``base_link`` frame
is dropped and counted (the core then holds or scans; it also ignores stale estimates).
"""
from __future__ import annotations

import math
import sys
import time
from typing import Optional, Tuple

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, Header, String

from procan_ros import dynamics
from procan_ros.capture_phases import CaptureController, ControlInput, TargetEstimate
from procan_ros.controller_config import load_controller_config
from procan_ros.nodes.node_runtime import ParameterError, declare, positive, run, seconds_from_stamp
from procan_ros.robot_config import JOINT_NAMES, ConfigError, load_robot_config

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def estimate_from_message(msg: PoseWithCovarianceStamped) -> Optional[TargetEstimate]:
    """``/target/estimate`` → :class:`TargetEstimate` (centre m and covariance m² in
    ``base_link``, stamp s, the cube's attitude with its σ: rad, the largest of the rotation
    block's diagonal; the controller decides what it takes of it,
    ``estimate.orientation_max_std_rad``). None for a message with non-finite values of the centre
    or another frame; an attitude with non-finite values or variances is left out."""
    p = msg.pose.pose.position
    o = msg.pose.pose.orientation
    cov = np.array(msg.pose.covariance, dtype=float).reshape(6, 6) if len(msg.pose.covariance) == 36 else None
    pos = np.array([p.x, p.y, p.z])
    stamp = seconds_from_stamp(msg.header.stamp)
    if cov is None or msg.header.frame_id != "base_link" or not np.all(np.isfinite(pos)) \
            or not np.all(np.isfinite(cov[:3, :3])) or not math.isfinite(stamp):
        return None
    quat = np.array([o.x, o.y, o.z, o.w])
    rot_var = np.diag(cov[3:, 3:])
    if not (np.all(np.isfinite(quat)) and np.all(np.isfinite(rot_var)) and np.linalg.norm(quat) > 1e-6):
        return TargetEstimate(pos, cov[:3, :3], stamp, True)
    return TargetEstimate(pos, cov[:3, :3], stamp, True, quat, float(np.sqrt(max(np.max(rot_var), 0.0))))


def control_input(joints: JointState, odom: Odometry, estimate: Optional[TargetEstimate], tracking: bool,
                  captured: bool) -> ControlInput:
    """One cycle's input from ``/joint_states`` and ``/base/odom`` of a stamp, the latest estimate
    (its ``tracking`` from ``/target/status``) and ``/tool/captured``."""
    b = odom.pose.pose
    if estimate is not None:
        estimate = TargetEstimate(estimate.position, estimate.covariance, estimate.stamp, tracking,
                                  estimate.orientation, estimate.orientation_std)
    return ControlInput(
        time=seconds_from_stamp(joints.header.stamp), joint_position=np.array(joints.position),
        joint_velocity=np.array(joints.velocity),
        base_position=np.array([b.position.x, b.position.y, b.position.z]),
        base_quaternion=np.array([b.orientation.x, b.orientation.y, b.orientation.z, b.orientation.w]),
        estimate=estimate, captured=captured)


def status_stamp(msg: DiagnosticStatus) -> float:
    """The newest measurement stamp (s) a ``/target/status`` says range_fusion is done with
    (its ``image_stamp``/``laser_stamp``; -1 when none yet)."""
    newest = -1.0
    for kv in msg.values:
        if kv.key in ("image_stamp", "laser_stamp") and kv.value:
            try:
                newest = max(newest, float(kv.value))
            except ValueError:
                pass
    return newest


class PerceptionInputs:
    """The estimate and the track flag a control cycle at time ``t`` sees.

    ``min_age_s`` 0 (real time): the latest to arrive. Above 0 (lock-step runs): the newest
    estimate stamped at least ``min_age_s`` before ``t`` and the track flag of the newest status
    for measurements that old, so a cycle's inputs are set by the stamps alone, not by whether an
    estimate from range_fusion or the next state from the world reached the node first (two
    processes: either order happens). The world publishes a period's state only after
    range_fusion has reported the measurements before it, so with ``min_age_s`` between one and
    two control periods every estimate a cycle may take has been published a whole period
    earlier. Costs one period of latency."""

    def __init__(self, min_age_s: float = 0.0, keep: int = 50):
        self.min_age_s = float(min_age_s)
        self.keep = keep
        self.estimates: list = []     # TargetEstimate, in arrival order
        self.statuses: list = []      # (measurement stamp s, tracking), in arrival order

    def add_estimate(self, est: TargetEstimate) -> None:
        self.estimates.append(est)
        del self.estimates[:-self.keep]

    def add_status(self, msg: DiagnosticStatus) -> None:
        self.statuses.append((status_stamp(msg), msg.message == "TRACKING"))
        del self.statuses[:-self.keep]

    def drop_after(self, t: float) -> None:
        """Forget what is stamped after ``t`` (s): the clock went back, those are another run's."""
        self.estimates = [e for e in self.estimates if e.stamp <= t + 1e-9]
        self.statuses = [s for s in self.statuses if s[0] <= t + 1e-9]

    def at(self, t: float) -> Tuple[Optional[TargetEstimate], bool]:
        """(estimate, tracking) for the cycle at ``t`` (s)."""
        if self.min_age_s <= 0.0:
            return (self.estimates[-1] if self.estimates else None,
                    self.statuses[-1][1] if self.statuses else False)
        cutoff = t - self.min_age_s + 1e-9
        estimate, tracking = None, False
        best = -math.inf
        for e in self.estimates:     # the newest stamp; of equal stamps the last one published
            if best <= e.stamp <= cutoff:     # (range_fusion's laser update, then the image's)
                estimate, best = e, e.stamp
        best = -math.inf
        for stamp, flag in self.statuses:
            if best <= stamp <= cutoff:
                tracking, best = flag, stamp
        return estimate, tracking


class ControllerNode(Node):
    def __init__(self):
        super().__init__("controller")
        preset = declare(self, "preset", "default", "gains preset of config/controller.yaml (default, study)")
        config_file = declare(self, "config_file", "", "controller YAML (empty: the shipped config/controller.yaml)")
        base_mass = declare(self, "base_mass", "heavy", "base mass: a preset of config/robot.yaml or kg")
        background = declare(self, "background_planning", True,
                             "plan the approach in a worker thread, holding meanwhile (real time); "
                             "false: the cycle waits for the plan (lock-step runs, deterministic)")
        min_age = positive("estimate_min_age_s", declare(
            self, "estimate_min_age_s", 0.0,
            "a cycle at t takes the newest estimate stamped this long before t and the track flag for "
            "measurements that old (s; 0: the latest to arrive). Lock-step runs: 1.5 control periods, "
            "so the cycle's inputs do not depend on arrival order"), allow_zero=True)
        self.perception = PerceptionInputs(min_age)
        self.diag_period = positive("diagnostics_period_s", declare(
            self, "diagnostics_period_s", 1.0, "period of /diagnostics (s, wall)"))
        self.repeat_after = positive("command_repeat_after_s", declare(
            self, "command_repeat_after_s", 5.0,
            "a state still offered this long (s, wall) after its command went out, or after the "
            "/servo/pulse_us that answered it, gets the command again (it or the answer was lost)"))
        robot = load_robot_config()
        try:
            cfg = load_controller_config(config_file or None, preset=preset or None)
        except (ConfigError, OSError) as exc:
            raise ParameterError("config_file" if config_file else "preset", str(exc)) from None
        try:
            mass = robot.base_mass(float(base_mass) if _is_number(base_mass) else base_mass)
        except (ConfigError, ValueError) as exc:
            raise ParameterError("base_mass", str(exc)) from None
        t0 = time.monotonic()
        self.core = CaptureController(robot, cfg, mass, background_planning=bool(background))
        self.get_logger().info(
            f"preset '{preset}', base {mass:g} kg; free-floating reach of |TCP - CoM| "
            f"[{self.core.reach.r_min:.3f}, {self.core.reach.r_max:.3f}] m ({time.monotonic() - t0:.1f} s)")
        self.joints: Optional[JointState] = None
        self.odom: Optional[Odometry] = None
        self.captured = False
        self.last_step_stamp: Optional[float] = None
        self.phase: Optional[str] = None
        self.tool_close: Optional[bool] = None
        self.counts = {"estimates": 0, "estimates_rejected": 0, "joint_states_rejected": 0,
                       "odom_rejected": 0, "cycles": 0}
        self.last_out = None
        self.command_unmatched = False    # no subscriber when the last command went out
        self.command_sent = 0.0           # when it went out (wall, monotonic s)
        self.answered_at: Optional[float] = None   # when a /servo/pulse_us came after it (monotonic s)
        self.events_logged = 0
        self.events_seen = None           # the core's event list those were logged from
        self.step_ms = []
        self._last_warn = {}
        self.pub_cmd = self.create_publisher(Float64MultiArray, "/controller/commands", RELIABLE)
        self.pub_tool = self.create_publisher(Bool, "/tool/command", RELIABLE)
        self.pub_phase = self.create_publisher(String, "/controller/phase", LATCHED)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE)
        # estimate, status and tool first: when they are ready together with a joint state, the
        # executor takes them in this order, so a cycle sees everything that came before it
        self.create_subscription(PoseWithCovarianceStamped, "/target/estimate", self._on_estimate, RELIABLE)
        self.create_subscription(DiagnosticStatus, "/target/status", self._on_status, LATCHED)
        self.create_subscription(Bool, "/tool/captured", self._on_captured, LATCHED)
        # the servo driver's answer before a state offered again (both ready: this one first)
        self.create_subscription(Float64MultiArray, "/servo/pulse_us", self._on_pulses, RELIABLE)
        self.create_subscription(JointState, "/joint_states", self._on_joints, RELIABLE)
        self.create_subscription(Odometry, "/base/odom", self._on_odom, RELIABLE)
        self.create_timer(self.diag_period, self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._set_phase(self.core.phase.value, self.core.reason)

    def _warn(self, key: str, text: str) -> None:
        now = time.monotonic()
        if now - self._last_warn.get(key, -1e9) > 2.0:
            self.get_logger().warning(f"{text} ({self.counts.get(key, 0)} so far)")
            self._last_warn[key] = now

    # --- inputs -------------------------------------------------------------------------------
    def _on_estimate(self, msg: PoseWithCovarianceStamped) -> None:
        est = estimate_from_message(msg)
        if est is None:
            self.counts["estimates_rejected"] += 1
            self._warn("estimates_rejected", "/target/estimate dropped: needs finite values in base_link")
            return
        self.perception.add_estimate(est)
        self.counts["estimates"] += 1

    def _on_status(self, msg: DiagnosticStatus) -> None:
        self.perception.add_status(msg)

    def _on_captured(self, msg: Bool) -> None:
        self.captured = bool(msg.data)

    def _on_pulses(self, msg: Float64MultiArray) -> None:
        if self.answered_at is None:
            self.answered_at = time.monotonic()

    def _on_joints(self, msg: JointState) -> None:
        if list(msg.name) != list(JOINT_NAMES) or len(msg.position) != 6 or len(msg.velocity) != 6 \
                or not all(math.isfinite(x) for x in list(msg.position) + list(msg.velocity)):
            self.counts["joint_states_rejected"] += 1
            self._warn("joint_states_rejected", "/joint_states dropped: expected finite j1..j6 positions and velocities")
            return
        self.joints = msg
        self._maybe_step()

    def _on_odom(self, msg: Odometry) -> None:
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        try:   # the core's own check of a base pose
            dynamics.configuration((p.x, p.y, p.z), (o.x, o.y, o.z, o.w))
        except dynamics.ModelError:
            # counted; its cycle still steps, and the core holds (zero rates through the
            # acceleration limiter), so the cycle gets its command and a lock-step world goes on
            self.counts["odom_rejected"] += 1
            self._warn("odom_rejected", "/base/odom without a finite pose and a non-zero quaternion: "
                                        "holding for its cycle")
        self.odom = msg
        self._maybe_step()

    # --- cycle ----------------------------------------------------------------------------------
    def _maybe_step(self) -> None:
        if self.joints is None or self.odom is None:
            return
        t = seconds_from_stamp(self.joints.header.stamp)
        if abs(seconds_from_stamp(self.odom.header.stamp) - t) > 1e-6:
            return
        if t == self.last_step_stamp:
            # the same state offered again (lock-step start-up): do not step the state machine
            # twice; repeat the command only when it or its answer may have been lost (module
            # doc): a repeat that arrives is integrated as one more period (fixed_period), so the
            # answer restarts the wait
            since = self.command_sent if self.answered_at is None else self.answered_at
            if self.last_out is not None and (
                    (self.command_unmatched and self.answered_at is None)
                    or time.monotonic() - since > self.repeat_after):
                self._publish_command(self.last_out.rates)
            return
        if self.core.restarts_at(t):
            # the clock went back (a looped bag, a restarted world): the core starts over from
            # SCAN, and the estimates stamped after t are another run's
            self.get_logger().warn(f"time went back from {self.core.last_time:.2f} s to {t:.2f} s: "
                                   "the controller starts over")
            self.perception.drop_after(t)
        self.last_step_stamp = t
        inp = control_input(self.joints, self.odom, *self.perception.at(t), self.captured)
        t0 = time.monotonic()
        out = self.core.step(inp)
        self.step_ms.append(1e3 * (time.monotonic() - t0))
        del self.step_ms[:-500]
        self.last_out = out
        self.counts["cycles"] += 1
        # the tool first: it goes straight to the world, the rates through the servo driver, and
        # the lock-step world steps on the pulses: so it closes the tool in this period, every run
        if out.tool_close != self.tool_close:
            self.tool_close = out.tool_close
            self.pub_tool.publish(Bool(data=bool(out.tool_close)))
        self._publish_command(out.rates)
        self._set_phase(out.phase, out.reason, t)
        # events inside a phase (re-plans and the like); phase changes are logged by _set_phase
        events = self.core.events
        if events is not self.events_seen:       # the core started over (time went back): a new list
            self.events_seen, self.events_logged = events, 0
        for i in range(self.events_logged, len(events)):
            when, phase, text = events[i]
            before = events[i - 1][1] if i > 0 else "SCAN"
            if phase == before:
                self.get_logger().info(f"t={when:.2f} s {phase}: {text}")
        self.events_logged = len(events)

    def _publish_command(self, rates) -> None:
        self.command_unmatched = self.pub_cmd.get_subscription_count() == 0
        self.command_sent = time.monotonic()
        self.answered_at = None
        self.pub_cmd.publish(Float64MultiArray(data=[float(r) for r in rates]))

    def _set_phase(self, phase: str, reason: str, t: float = 0.0) -> None:
        if phase != self.phase:
            self.phase = phase
            self.pub_phase.publish(String(data=phase))
            text = f"t={t:.2f} s phase {phase}: {reason}"
            if phase == "ABORT":
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        core = self.core
        reach = core.reach
        values = dict(self.counts)
        values.update(phase=self.phase, reason=core.reason, reach_min_m=round(reach.r_min, 4),
                      reach_max_m=round(reach.r_max, 4), capture_attempts=core.attempts)
        if core.com_world is not None and core.target_world is not None:
            d = float(np.linalg.norm(core.target_world - core.com_world))
            values.update(target_com_distance_m=round(d, 4),
                          reach_margin_m=round(min(d - reach.r_min, reach.r_max - d), 4))
        if self.step_ms:
            values.update(step_median_ms=round(float(np.median(self.step_ms)), 2),
                          step_max_ms=round(float(np.max(self.step_ms)), 1))
        level = DiagnosticStatus.ERROR if self.phase == "ABORT" else DiagnosticStatus.OK
        status = DiagnosticStatus(level=level, name="controller", hardware_id="procan", message=str(self.phase))
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        self.pub_diag.publish(DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()), status=[status]))

    def stop(self) -> None:
        """On shutdown: a last zero-rate command (the servo driver then holds)."""
        self.pub_cmd.publish(Float64MultiArray(data=[0.0] * 6))
        self._publish_diagnostics()
        if self.core.background_planner is not None:
            self.core.background_planner.close()


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def main(args=None) -> int:
    return run(ControllerNode, args, on_shutdown=lambda node: node.stop())


if __name__ == "__main__":
    sys.exit(main())
