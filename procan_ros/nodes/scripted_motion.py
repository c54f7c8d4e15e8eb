"""``scripted_motion``: a tiny commander that exercises the graph without the capture controller.

On every /joint_states it publishes one joint-rate command on /controller/commands (so lock-step
runs are deterministic): smooth sines within ``amplitude`` × ω for ``duration_s`` of sim time,
then zero rates for ``hold_s``; then /controller/phase DONE. With ``stop_commands_at_s`` > 0 it
stops commanding at that time (to exercise the servo driver's watchdog) while still ending at
``duration_s + hold_s``. Phase messages: SCRIPTED, then DONE (transient-local).
"""
from __future__ import annotations

import sys

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from procan_ros.nodes.node_runtime import declare, positive, probability, run, seconds_from_stamp
from procan_ros.robot_config import load_robot_config

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
FREQ_HZ = np.array([0.11, 0.13, 0.17, 0.19, 0.23, 0.29])


def scripted_rates(t: float, amplitude: np.ndarray, duration: float) -> np.ndarray:
    """Joint rates (rad/s) at sim time t: sines ramped in and out over 1 s, zero after ``duration``."""
    if t >= duration or t < 0:
        return np.zeros(6)
    envelope = min(1.0, t, duration - t)
    return envelope * amplitude * np.sin(2 * np.pi * FREQ_HZ * t + np.arange(6))


class ScriptedMotion(Node):
    def __init__(self):
        super().__init__("scripted_motion")
        self.duration = positive("duration_s", declare(self, "duration_s", 6.0, "motion length (s, sim)"))
        self.hold = positive("hold_s", declare(self, "hold_s", 1.0, "zero-rate hold after it (s)"), True)
        scale = probability("amplitude", declare(self, "amplitude", 0.8, "rate amplitude as a fraction of ω"))
        self.stop_at = positive("stop_commands_at_s", declare(
            self, "stop_commands_at_s", 0.0, "stop commanding at this time (0: never)"), True)
        self.amplitude = scale * np.minimum(load_robot_config().velocity_limit, 2.0)
        self.pub_cmd = self.create_publisher(Float64MultiArray, "/controller/commands", RELIABLE)
        self.pub_phase = self.create_publisher(String, "/controller/phase", LATCHED)
        self.create_subscription(JointState, "/joint_states", self._on_joints, RELIABLE)
        self.phase = None
        self._set_phase("SCRIPTED")

    def _set_phase(self, phase: str) -> None:
        if phase != self.phase:
            self.phase = phase
            self.pub_phase.publish(String(data=phase))
            self.get_logger().info(f"phase {phase}")

    def _on_joints(self, msg: JointState) -> None:
        t = seconds_from_stamp(msg.header.stamp)
        if t >= self.duration + self.hold:
            self._set_phase("DONE")
        if self.stop_at > 0 and t >= self.stop_at:
            return
        rates = scripted_rates(t, self.amplitude, self.duration)
        self.pub_cmd.publish(Float64MultiArray(data=rates.tolist()))


def main(args=None) -> int:
    return run(ScriptedMotion, args)


if __name__ == "__main__":
    sys.exit(main())
