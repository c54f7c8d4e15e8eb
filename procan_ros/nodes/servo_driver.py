"""``servo_driver`` node: /controller/commands (joint rates) -> /servo/pulse_us, plus the power model.

Subscribes /controller/commands (std_msgs/Float64MultiArray, j1..j6 rad/s), /joint_states (start
angles; measured torque and speed for the power model), /tool/captured (ω40 while true).
Publishes /servo/pulse_us (one pulse width per channel, µs, the PCA9685-style interface; on every
accepted command and once when the watchdog trips), /power/battery (sensor_msgs/BatteryState:
current < 0 while discharging, charge = capacity − used, Ah) and /diagnostics. See
:mod:`procan_ros.servo_driver_core` for the limits and the watchdog.
"""
from __future__ import annotations

import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import BatteryState, JointState
from std_msgs.msg import Bool, Float64MultiArray, Header

from procan_ros.nodes.node_runtime import declare, positive, run, seconds_from_stamp
from procan_ros.robot_config import JOINT_NAMES, load_robot_config
from procan_ros.servo_driver_core import ServoDriverCore
from procan_ros.servo_model import load_servo_config

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


class ServoDriverNode(Node):
    def __init__(self):
        super().__init__("servo_driver")
        timeout = positive("watchdog_timeout_s", declare(
            self, "watchdog_timeout_s", 0.2, "hold the arm when no valid command arrived for this long (s)"))
        period = positive("command_period_s", declare(
            self, "command_period_s", 0.02, "nominal command period (s), used after a hold"))
        margin = positive("joint_margin_rad", declare(
            self, "joint_margin_rad", 0.02, "targets stay this far inside the joint limits (rad)"), True)
        fixed = bool(declare(self, "fixed_period", False,
                             "integrate every command over command_period_s (lock-step: one command per period)"))
        self.battery_period = 1.0 / positive("battery_rate_hz", declare(
            self, "battery_rate_hz", 10.0, "rate of /power/battery (Hz, sim time)"))
        self.core = ServoDriverCore(load_robot_config(), load_servo_config(), timeout, period, margin, fixed)
        self.pub_pulses = self.create_publisher(Float64MultiArray, "/servo/pulse_us", RELIABLE)
        self.pub_battery = self.create_publisher(BatteryState, "/power/battery", RELIABLE)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE)
        self.create_subscription(Float64MultiArray, "/controller/commands", self._on_command, RELIABLE)
        self.create_subscription(JointState, "/joint_states", self._on_joints, RELIABLE)
        self.create_subscription(Bool, "/tool/captured", self._on_captured, LATCHED)
        self.bad_joint_states = 0
        self.early_command = None     # the latest command received before the start angles
        self.next_battery = 0.0
        self.next_diag = 0.0
        self._last_warn = -1e9

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _warn(self, text: str) -> None:
        if time.monotonic() - self._last_warn > 2.0:
            self.get_logger().warning(text)
            self._last_warn = time.monotonic()

    def _publish_pulses(self, pulses) -> None:
        self.pub_pulses.publish(Float64MultiArray(data=[float(p) for p in pulses]))

    def _on_command(self, msg: Float64MultiArray) -> None:
        if not self.core.ready:
            # before the start angles (a command can overtake the first /joint_states): kept,
            # and applied when they come, so the first command of a lock-step run is not lost
            self.early_command = msg
            return
        try:
            pulses = self.core.command(msg.data, self.now())
        except ValueError as exc:
            self._warn(f"/controller/commands dropped ({self.core.rejected} so far): {exc}")
            return
        if self.core.accepted == 1:
            self.get_logger().info("first command received: driving the servos")
        self._publish_pulses(pulses)

    def _on_captured(self, msg: Bool) -> None:
        if bool(msg.data) != self.core.payload:
            self.core.payload = bool(msg.data)
            self.get_logger().info(f"payload {'held: speed limit ω40' if msg.data else 'released: speed limit ω'}")

    def _on_joints(self, msg: JointState) -> None:
        if (list(msg.name) != list(JOINT_NAMES) or len(msg.position) != 6
                or not all(math.isfinite(x) for x in msg.position)):
            self.bad_joint_states += 1
            self._warn(f"/joint_states dropped ({self.bad_joint_states} so far): "
                       "expected j1..j6 with finite positions")
            return
        now = seconds_from_stamp(msg.header.stamp)
        if not self.core.ready:
            self.core.initialize(msg.position)
            self.get_logger().info("initial joint angles received; waiting for commands")
            if self.early_command is not None:
                command, self.early_command = self.early_command, None
                self._on_command(command)
        if self.core.watchdog(now):
            self.get_logger().warning(
                f"watchdog: no valid command for {self.core.watchdog_timeout:g} s: holding the arm")
            self._publish_pulses(self.core.pulses())
        if len(msg.effort) == 6 and len(msg.velocity) == 6:
            try:
                self.core.meter_power(msg.effort, msg.velocity, now)
            except ValueError as exc:
                self.bad_joint_states += 1
                self._warn(f"/joint_states effort/velocity ignored by the power model: {exc}")
        if now + 1e-9 >= self.next_battery:
            self.next_battery = now + self.battery_period
            self._publish_battery(msg.header.stamp)
        if now + 1e-9 >= self.next_diag:
            self.next_diag = now + 1.0
            self._publish_diagnostics(msg.header.stamp)

    def _publish_battery(self, stamp) -> None:
        cfg = self.core.servo
        b = BatteryState()
        b.header.stamp = stamp
        b.voltage = cfg.battery_nominal_v
        b.current = -self.core.current_a
        b.capacity = cfg.battery_capacity_ah
        b.design_capacity = cfg.battery_capacity_ah
        b.charge = cfg.battery_capacity_ah - self.core.meter.charge_ah
        b.percentage = b.charge / b.capacity
        b.power_supply_status = BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
        b.power_supply_technology = BatteryState.POWER_SUPPLY_TECHNOLOGY_LION
        b.present = True
        b.location = "base"
        self.pub_battery.publish(b)

    def _publish_diagnostics(self, stamp) -> None:
        c = self.core
        level = DiagnosticStatus.WARN if c.rejected or c.holding and c.accepted else DiagnosticStatus.OK
        status = DiagnosticStatus(level=level, name="servo_driver", hardware_id="pca9685",
                                  message="holding (watchdog)" if c.holding else "driving")
        values = {"commands_accepted": c.accepted, "commands_rejected": c.rejected,
                  "commands_rate_scaled": c.scaled, "watchdog_trips": c.watchdog_trips,
                  "joint_states_rejected": self.bad_joint_states,
                  "payload_limit": c.payload, "current_a": round(c.current_a, 4),
                  "charge_used_mah": round(c.meter.charge_mah, 4), "energy_j": round(c.meter.energy_j, 3)}
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        self.pub_diag.publish(DiagnosticArray(header=Header(stamp=stamp), status=[status]))

    def stop(self) -> None:
        """On shutdown: hold the last targets (a final pulse message)."""
        if self.core.ready:
            self._publish_pulses(self.core.pulses())


def main(args=None) -> int:
    return run(ServoDriverNode, args, on_shutdown=lambda node: node.stop())


if __name__ == "__main__":
    sys.exit(main())
